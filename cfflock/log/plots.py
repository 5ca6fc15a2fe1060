"""``cfflock replay FILE --plot OUT.png``: metrics over time (threshold lines, phase shading, like the
paper's metric plots), each drone's height over time (SPC spreads the flock in 3-D), and a top view of the
trajectories with obstacles and fence.

What a reader needs to read it right: the phases have a legend; the metric window (where the thresholds are
judged) and every target move are marked; a metric is drawn only where it is defined (compactness and
distances only with a flock, the clearance only with obstacles)."""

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
    """Write the figure; raises LogError on unreadable input."""
    import matplotlib.pyplot as plt

    fig = figure(path)
    out = Path(out_png)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _targets(data, start_ns: int) -> list[tuple[float, str]]:
    """(mission time, "x, y, z") of each flock target move, from the journal's lines in /log."""
    out = []
    for m in data.payloads("/log"):
        msg = str(m.get("message", ""))
        ts = m.get("timestamp") or {}
        if msg.startswith("flock target") and start_ns:
            t = (int(ts.get("sec", 0)) * 10**9 + int(ts.get("nsec", 0)) - start_ns) / 1e9
            out.append((t, msg.removeprefix("flock target").strip().strip("[]")))
    return out


def figure(path: str | Path):
    """The figure (matplotlib, Agg): metric panels, a height panel, the top view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Patch, Rectangle

    data = load(path, ("/metrics", "/phase", "/fleet", "/truth", "/drone/state", "/log"))
    mission = (data.payloads("/mission") or [{}])[0]
    thr = {**REPORT_THRESHOLDS, **(mission.get("thresholds") or {})}
    met = data.payloads("/metrics")
    if not met and not data.payloads("/drone/state") and not data.payloads("/fleet"):
        raise LogError(f"{path}: nothing to plot (no metrics, no drone states)")

    rules = [r for r in REPORT_RULES if r.metric != "clear_obj" or mission.get("obstacles")]  # no obstacles: none
    fig = plt.figure(figsize=(13, 7.5))
    gs = fig.add_gridspec(len(rules) + 1, 2, width_ratios=[1.6, 1.0])
    axes = [fig.add_subplot(gs[i, 0]) for i in range(len(rules))]
    height = fig.add_subplot(gs[len(rules), 0], sharex=axes[0])
    top = fig.add_subplot(gs[:, 1])
    t = np.array([num(m.get("t")) or np.nan for m in met], dtype=float)
    t_end = float(np.nanmax(t)) if t.size and np.isfinite(t).any() else 0.0
    flock = np.array([(num(m.get("n_members")) or 0) > 0 for m in met], bool)  # the metrics exist with a flock
    window = t[np.array([bool(m.get("in_window")) for m in met], bool)] if met else t
    targets = _targets(data, data.start_ns or 0)
    phases = sorted((num(p.get("t")) or 0.0, str(p.get("phase"))) for p in data.payloads("/phase"))
    for ax in [*axes, height]:
        for k, (t0, ph) in enumerate(phases):
            t1 = phases[k + 1][0] if k + 1 < len(phases) else t_end
            ax.axvspan(t0, t1, color=_PHASE_COLORS.get(ph, "#f4f4f4"), alpha=0.8, lw=0, zorder=0)
        if window.size:
            for tw in (window.min(), window.max()):
                ax.axvline(tw, color="tab:green", ls="-.", lw=1.0, zorder=1)
        for tt, _ in targets:
            ax.axvline(tt, color="0.4", ls=":", lw=0.9, zorder=1)
        ax.grid(alpha=0.3)
    for ax, rule in zip(axes, rules, strict=True):
        name = rule.metric
        y = np.array([np.nan if num(m.get(name)) is None else num(m.get(name)) for m in met], dtype=float)
        y[~flock] = np.nan  # a compactness of 0 with no flock is no measurement
        ax.plot(t, y, lw=1.0, color="tab:blue", zorder=2)
        th = num(thr.get(rule.threshold))
        if th is not None:
            ax.axhline(th, color="tab:red", ls="--", lw=1.0, zorder=3)
        ax.set_ylabel(_YLABEL[name], fontsize=8)
    for tt, where in targets:
        axes[0].annotate(f"target {where}", (tt, 1.0), xycoords=("data", "axes fraction"), fontsize=6,
                         rotation=90, va="top", ha="right", color="0.3")
    height.set_ylabel("height [m]", fontsize=8)
    height.set_xlabel("mission time [s]")
    seen = list(dict.fromkeys(p for _, p in phases))
    handles = [Patch(color=_PHASE_COLORS.get(p, "#f4f4f4"), label=p) for p in seen]
    if window.size:
        handles.append(matplotlib.lines.Line2D([], [], color="tab:green", ls="-.", label="metric window"))
    if targets:
        handles.append(matplotlib.lines.Line2D([], [], color="0.4", ls=":", label="target move"))
    handles.append(matplotlib.lines.Line2D([], [], color="tab:red", ls="--", label="threshold"))
    axes[0].legend(handles=handles, fontsize=6, loc="lower right", ncol=min(4, len(handles)), framealpha=0.9)

    names = [str(d.get("id")) for d in mission.get("drones") or [] if isinstance(d, dict)]
    truth = data.payloads("/truth")
    fleet = data.payloads("/fleet")
    tracks: dict[str, list] = {}
    times: dict[str, list[float]] = {}
    if fleet:  # format 2: columns, ground truth when the run had it
        key = "truth" if any(isinstance(f.get("truth"), dict) for f in fleet) else "est"
        for f in fleet:
            for row in drone_rows(f, names):
                tracks.setdefault(row["drone"], []).append(row["truth" if key == "truth" else "pos"])
                times.setdefault(row["drone"], []).append(num(f.get("t")) or np.nan)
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
        a = np.array([p[:3] if isinstance(p, list) and len(p) >= 3 else [np.nan] * 3 for p in pts], dtype=float)
        line = top.plot(a[:, 0], a[:, 1], lw=0.8, label=name)[0]
        if len(a):
            top.plot(a[-1, 0], a[-1, 1], "o", ms=3, color="k")
        if name in times and len(times[name]) == len(a):
            height.plot(times[name], a[:, 2], lw=0.7, color=line.get_color())
    height.set_title(f"height ({'ground truth' if 'truth' in title else 'estimates'})", fontsize=8)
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
    return fig
