"""What ``cfflock replay`` prints: the rich run table, the run summary and a plain playback frame. Input is
the plain data of ``summary.py`` / ``playback.py``; nothing here reads a file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cfflock.log.schema import REPORT_RULES, num
from cfflock.log.summary import RunInfo


def _f(v: Any, fmt: str = ".2f") -> str:
    return "–" if v is None else format(v, fmt)


def render_run_table(runs: list[RunInfo]):
    """rich Table of runs (``cfflock replay DIR``)."""
    from rich.table import Table

    metrics = [r.metric for r in REPORT_RULES]
    tab = Table(title="cfflock runs")
    for c in ("start", "mission", "ctrl", "drones", "duration", "outcome", *metrics, "log"):
        tab.add_column(c)
    for r in runs:
        if r.error:
            tab.add_row(r.start_time or "?", Path(r.path).name, "", "", "", "[red]unreadable[/]",
                        *[""] * len(metrics), r.error[:60])
            continue
        cells = []
        for k in metrics:
            w = r.worst.get(k, {})
            s = _f(w.get("value"))
            cells.append(f"[red]{s}[/]" if w.get("violated") else s)
        outcome = r.outcome + (f" ({r.reason})" if r.reason and r.outcome != "completed" else "")
        log = "complete" if r.complete else ("recovered" if r.recovered else "incomplete")
        tab.add_row(r.start_time or "?", r.mission or "?", r.controller or "?", str(r.drones),
                    _f(r.duration_s, ".1f") + " s", outcome, *cells, log)
    return tab


def render_summary(s: dict):
    """rich renderable for one run summary (``cfflock replay FILE``)."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    parts: list[Any] = []
    nd = len(s.get("drones") or [])
    head = (f"{s.get('mission')}  {s.get('controller')}/{s.get('mode')}  {nd} drones  "
            f"start {s.get('start_time')}  duration {_f(s.get('duration_s'), '.1f')} s\n"
            f"outcome: {s.get('outcome')}" + (f" — {s['reason']}" if s.get("reason") else "")
            + f"   log {'complete' if s.get('log_complete') else 'INCOMPLETE'}")
    parts.append(Text(head))
    if s.get("recovered"):
        parts.append(Text(s.get("note") or "recovered", style="yellow"))
    if s.get("dropped"):
        parts.append(Text(f"dropped by recorder: {s['dropped']}", style="yellow"))
    ph = Table(title="phases")
    for c in ("t [s]", "phase", "duration [s]", "detail"):
        ph.add_column(c)
    for p in s.get("phases", []):
        ph.add_row(_f(p.get("t")), str(p.get("phase")), _f(p.get("duration_s")), str(p.get("detail") or ""))
    parts.append(ph)
    ev = Table(title=f"safety events ({len(s.get('events', []))})")
    for c in ("t [s]", "drone", "kind", "action", "reason"):
        ev.add_column(c)
    for e in s.get("events", [])[:50]:
        ev.add_row(_f(num(e.get("t"))), str(e.get("drone") or "–"), str(e.get("kind")), str(e.get("action")),
                   str(e.get("reason")))
    parts.append(ev)
    mt = Table(title="metrics (evaluation window)")
    for c in ("metric", "min", "max", "threshold", "violations"):
        mt.add_column(c)
    for k, m in s.get("metrics", {}).items():
        iv = ", ".join(f"{a:.2f}–{b:.2f}" for a, b in m["violations"][:6]) + (" …" if len(m["violations"]) > 6
                                                                              else "")
        mt.add_row(k, _f(m["min"], ".3f"), _f(m["max"], ".3f"),
                   ("< " if m["violated_when"] == "below" else "> ") + _f(m["threshold"], ".3f"),
                   f"[red]{iv}[/]" if iv else "none")
    parts.append(mt)
    dt = Table(title="drones")
    for c in ("drone", "vbat min", "vbat mean", "est. rate [Hz]", "max age [s]"):
        dt.add_column(c)
    for did, d in (s.get("drone_stats") or {}).items():
        dt.add_row(did, _f(d.get("vbat_min")), _f(d.get("vbat_mean")), _f(d.get("estimate_rate_hz"), ".1f"),
                   _f(d.get("age_max_s"), ".3f"))
    parts.append(dt)
    tm = s.get("timing") or {}
    ms = 1e3
    parts.append(Text(
        f"loop: {tm.get('ticks')} ticks, {tm.get('missed')} missed, {tm.get('late')} late, lateness p50 "
        f"{_f((tm.get('lateness_p50_s') or 0) * ms)} ms, p99 {_f((tm.get('lateness_p99_s') or 0) * ms)} ms"))
    return Group(*parts)


def simple_frame(frame: dict):
    """A playback frame as one table: the fallback when the dashboard cannot draw a frame."""
    from rich.table import Table

    tab = Table(title=f"t = {frame['t']:.2f} s   phase {frame['phase']}")
    for c in ("drone", "x", "y", "z", "state", "link", "vbat"):
        tab.add_column(c)
    for d in frame["drones"]:
        p = d.get("pos") or [None] * 3
        tab.add_row(str(d.get("drone")), *(_f(num(v)) for v in p[:3]), str(d.get("state")),
                    str(d.get("link")), _f(num(d.get("vbat"))))
    m = frame.get("metrics") or {}
    tab.caption = "  ".join(f"{r.metric} {_f(num(m.get(r.metric)), '.3f')}" for r in REPORT_RULES)
    return tab


__all__ = ["render_run_table", "render_summary", "simple_frame"]
