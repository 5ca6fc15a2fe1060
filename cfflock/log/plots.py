"""``cfflock replay FILE --plot OUT.png``: metrics over time (threshold lines, phase shading, like the
paper's metric plots) and a top view of the trajectories with obstacles and fence."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cfflock.errors import LogError
from cfflock.log.fleet import drone_rows
from cfflock.log.reader import guard, load
from cfflock.log.schema import REPORT_RULES, REPORT_THRESHOLDS, num

_PHASE_COLORS = {"preflight": "#dddddd", "takeoff": "#cfe8ff", "flock": "#ffffff", "land": "#ffe9c7",
                 "landed": "#eeeeee", "aborted": "#ffc9c9"}
_YLABEL = {"dist_min": "min distance [m]", "clear_obj": "obstacle clearance [m]", "comp_max": "compactness [m]"}


@guard
def plot(path: str | Path, out_png: str | Path) -> Path:
    """Write the two-panel figure; raises LogError on unreadable input."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    data = load(path, ("/metrics", "/phase", "/fleet", "/truth", "/drone/state"))
    mission = (data.payloads("/mission") or [{}])[0]
    thr = {**REPORT_THRESHOLDS, **(mission.get("thresholds") or {})}
    met = data.payloads("/metrics")
    if not met and not data.payloads("/drone/state") and not data.payloads("/fleet"):
        raise LogError(f"{path}: nothing to plot (no metrics, no drone states)")

    fig = plt.figure(figsize=(13, 6.5))
    gs = fig.add_gridspec(3, 2, width_ratios=[1.6, 1.0])
    axes = [fig.add_subplot(gs[i, 0]) for i in range(3)]
    top = fig.add_subplot(gs[:, 1])
    t = np.array([num(m.get("t")) or np.nan for m in met], dtype=float)
    t_end = float(np.nanmax(t)) if t.size and np.isfinite(t).any() else 0.0
    phases = sorted((num(p.get("t")) or 0.0, str(p.get("phase"))) for p in data.payloads("/phase"))
    for ax, rule in zip(axes, REPORT_RULES, strict=True):
        name = rule.metric
        for k, (t0, ph) in enumerate(phases):
            t1 = phases[k + 1][0] if k + 1 < len(phases) else t_end
            ax.axvspan(t0, t1, color=_PHASE_COLORS.get(ph, "#f4f4f4"), alpha=0.8, lw=0, zorder=0)
        y = np.array([np.nan if num(m.get(name)) is None else num(m.get(name)) for m in met],
                     dtype=float)
        ax.plot(t, y, lw=1.0, color="tab:blue", zorder=2)
        th = num(thr.get(rule.threshold))
        if th is not None:
            ax.axhline(th, color="tab:red", ls="--", lw=1.0, zorder=3)
        ax.set_ylabel(_YLABEL[name], fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("mission time [s]")
    if phases:
        axes[0].set_title("phases: " + " → ".join(p for _, p in phases), fontsize=8)

    names = [str(d.get("id")) for d in mission.get("drones") or [] if isinstance(d, dict)]
    truth = data.payloads("/truth")
    fleet = data.payloads("/fleet")
    tracks: dict[str, list] = {}
    if fleet:  # format 2: columns, ground truth when the run had it
        key = "truth" if any(isinstance(f.get("truth"), dict) for f in fleet) else "est"
        for f in fleet:
            for row in drone_rows(f, names):
                tracks.setdefault(row["drone"], []).append(row["truth" if key == "truth" else "pos"])
        title = "top view (ground truth)" if key == "truth" else "top view (estimates)"
    elif truth:
        for m in truth:
            for i, p in enumerate(m.get("pos") or []):
                tracks.setdefault(names[i] if i < len(names) else f"#{i}", []).append(p)
        title = "top view (ground truth)"
    else:
        for s in data.payloads("/drone/state"):
            tracks.setdefault(str(s.get("drone")), []).append(s.get("pos"))
        title = "top view (estimates)"
    for name, pts in tracks.items():
        a = np.array([p[:2] if isinstance(p, list) and len(p) >= 2 else [np.nan, np.nan] for p in pts],
                     dtype=float)
        top.plot(a[:, 0], a[:, 1], lw=0.8, label=name)
        if len(a):
            top.plot(a[-1, 0], a[-1, 1], "o", ms=3, color="k")
    for o in mission.get("obstacles") or []:
        try:
            top.add_patch(Circle((float(o[0]), float(o[1])), float(o[2]), color="tab:red", alpha=0.4))
        except (TypeError, ValueError, IndexError):
            continue
    fence = mission.get("fence") or {}
    try:
        lo, hi = fence["min"], fence["max"]
        top.add_patch(Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False, ec="goldenrod",
                                lw=1.5, ls="--"))
    except (KeyError, TypeError, IndexError):
        pass
    top.set_aspect("equal", adjustable="datalim")
    top.set_title(title, fontsize=9)
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    if 0 < len(tracks) <= 12:
        top.legend(fontsize=6, loc="best")
    fig.suptitle(f"{mission.get('name', Path(path).name)}  ({mission.get('controller', '?')})"
                 + ("  — " + data.note if data.recovered else ""), fontsize=10)
    fig.tight_layout()
    out = Path(out_png)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
