"""The bench figure, in the spirit of the paper's "metrics-new": one column per LLC, every controller per scenario.

Rows are the three metrics (min dist_min, max comp_max, min clear_obj) because their scales differ by 10×;
markers are the median over seeds, bars span best to worst seed, dashed lines are the thresholds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cfflock.vocab import METRIC_RULES

#: one row per metric: (row key, axis label, threshold key, True if below the threshold is bad)
ROWS = [(r.summary_key, r.label, r.threshold, r.below_is_bad) for r in METRIC_RULES]
STYLE = {"spc": ("tab:blue", "o"), "pfc": ("tab:red", "s"), "reynolds": ("tab:green", "^"),
         "olfati": ("tab:purple", "D")}
EXTRA = [("tab:orange", "v"), ("tab:brown", "P"), ("tab:pink", "X"), ("tab:gray", "*"), ("tab:olive", "h")]


def _styles(controllers: list[str]) -> dict[str, tuple[str, str, float]]:
    """Colour, marker and x offset per controller (built-ins keep their colours; offsets spread the markers)."""
    k = len(controllers)
    width = 0.17 * 2 if k <= 2 else 0.7
    extra = iter(EXTRA * (1 + k // len(EXTRA)))
    out = {}
    for i, c in enumerate(controllers):
        colour, marker = STYLE.get(c) or next(extra)
        out[c] = (colour, marker, (i - (k - 1) / 2) * (width / max(k - 1, 1)))
    return out


def _scenarios(aggs: list[dict[str, Any]]) -> list[tuple]:
    seen: dict[tuple, None] = {}
    for a in aggs:
        seen.setdefault((a["variant"], a["obstacles"], a["drones"]), None)
    return list(seen)


def plot_metrics(aggs: list[dict[str, Any]], path: Path, title: str = "") -> None:
    """Write the PNG (matplotlib Agg, no display needed); one marker colour per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    llcs = sorted({a["llc"] for a in aggs})
    styles = _styles(list(dict.fromkeys(a["controller"] for a in aggs)))
    scen = _scenarios(aggs)
    multi_variant = len({s[0] for s in scen}) > 1
    labels = [(f"{v}\n" if multi_variant else "") + f"{o} obs\n{n} dr" for v, o, n in scen]
    fig, axes = plt.subplots(len(ROWS), len(llcs), figsize=(max(7.0, 0.55 * len(scen) * len(llcs) + 3), 8.5),
                             squeeze=False, sharex=True)
    by = {(a["variant"], a["obstacles"], a["drones"], a["llc"], a["controller"]): a for a in aggs}
    for col, llc in enumerate(llcs):
        for row, (metric, ylabel, thr_name, below) in enumerate(ROWS):
            ax = axes[row][col]
            thr = None
            for ctrl, (colour, marker, dx) in styles.items():
                xs, med, lo, hi = [], [], [], []
                for x, s in enumerate(scen):
                    a = by.get((*s, llc, ctrl))
                    if a is None or a[f"{metric}_median"] is None:
                        continue
                    thr = a[thr_name] if a.get(thr_name) is not None else thr
                    m, w = a[f"{metric}_median"], a[f"{metric}_worst"]
                    b = a.get(f"{metric}_best", m)
                    xs.append(x + dx)
                    med.append(m)
                    lo.append(min(m, w, b))
                    hi.append(max(m, w, b))
                if xs:
                    yerr = [[m - lo_ for m, lo_ in zip(med, lo, strict=True)],
                            [hi_ - m for m, hi_ in zip(med, hi, strict=True)]]
                    ax.errorbar(xs, med, yerr=yerr, fmt=marker, color=colour, ms=5, capsize=2, lw=1,
                                label=f"{ctrl.upper()} (median; bar: seed range)")
            if thr is not None:
                ax.axhline(thr, color="k", ls="--", lw=0.8)
                ax.annotate(f"{thr_name} {thr:g}", (1.0, thr), xycoords=("axes fraction", "data"), fontsize=7,
                            ha="right", va="bottom" if below else "top")
            ax.set_ylim(bottom=0)
            for x in range(1, len(scen)):
                if scen[x][:2] != scen[x - 1][:2]:
                    ax.axvline(x - 0.5, color="0.85", lw=0.8, zorder=0)
            ax.grid(axis="y", color="0.92")
            if col == 0:
                ax.set_ylabel(ylabel)
            if row == 0:
                ax.set_title(f"Simulations with LLC {llc}")
        axes[-1][col].set_xticks(range(len(scen)))
        axes[-1][col].set_xticklabels(labels, fontsize=7)
    axes[0][0].legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
