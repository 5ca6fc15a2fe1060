"""What ``cfflock replay`` prints: the rich run table, the run summary and a plain playback frame. Input is
the plain data of ``summary.py`` / ``playback.py``; nothing here reads a file.

Widths: every table must fit the terminal (80 columns included) without cutting a cell short. Text cells fold
(wrap, at a character if need be) instead of ending in an ellipsis; the run table drops its least needed
columns until it fits (the start time first: the file name holds it), and never drops or shortens the file
name, the outcome or the log state. Cell text is never read as rich markup (a file name may hold ``[``).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

from cfflock.log.schema import REPORT_RULES, num
from cfflock.log.summary import RunInfo

MAX_LINES = 8  # damage lines shown in a summary before "... and N more"
MAX_EVENTS = 50  # safety-event rows; a longer list gets a count per kind and action below the table
MAX_DRONE_ROWS = 24  # drone rows; a larger flock shows its worst drones (--json lists all)


def _flight_line(fl: dict) -> str:
    """The whole flight in truth (take-off and landing included), as `sim` prints it after the run."""
    pair = fl.get("flight_min_pair_m")
    who = "–".join(fl.get("flight_min_pair_drones") or [])
    line = (f"whole flight ({fl.get('flight_truth') or 'truth'}): closest airborne pair "
            + (f"{pair:.3f} m ({who} at {_f(fl.get('flight_min_pair_t'), '.1f')} s)" if pair is not None else "–"))
    fence = fl.get("flight_max_fence_excursion_m")
    if fence is not None:
        line += f"; deepest fence excursion {fence:.3f} m"
    obst = fl.get("flight_max_obstacle_excursion_m")
    if obst is not None:
        line += f"; deepest obstacle excursion {obst:.3f} m"
    return line


def _f(v: Any, fmt: str = ".2f") -> str:
    return "–" if v is None else format(v, fmt)


def _table(title: str | None, *cols: str | tuple[str, dict]):
    from rich.markup import escape
    from rich.table import Table

    tab = Table(title=title)
    for c in cols:
        name, kw = (c, {}) if isinstance(c, str) else c
        tab.add_column(escape(name), **{"overflow": "fold", **kw})
    return tab


def _log_state(r: RunInfo) -> str:
    d = r.damage or {}
    if r.error:
        return "unreadable"
    if d and not (d.get("unfinished") and len(d.get("problems", [])) == 1 and not d.get("doubts")):
        return "damaged"
    if d:
        return "unfinished"
    return "complete" if r.complete else "dropped"


# (key, header, drop rank: lower is dropped first, None never): the worst metrics are what a run table is for
_RUN_COLUMNS = [("file", "file", None), ("start", "start", 0), ("mission", "mission", 3), ("ctrl", "ctrl", 1),
                ("drones", "drones", 2), ("duration", "duration", 5), ("outcome", "outcome", None),
                *[(r.metric, r.metric, rank) for r, rank in zip(REPORT_RULES, (7, 6, 4), strict=True)],
                ("log", "log", None)]


def _run_cells(r: RunInfo) -> dict[str, Any]:
    from rich.text import Text

    name = Path(r.path).name
    if r.error:
        why = r.error.removeprefix(f"{r.path}: ")
        return {"file": Text(name), "start": Text(r.start_time or "?"), "outcome": Text(f"unreadable: {why}",
                                                                                          style="red"),
                "log": Text("unreadable", style="red")}
    cells: dict[str, Any] = {
        "file": Text(name), "start": Text(r.start_time or "?"), "mission": Text(r.mission or "?"),
        "ctrl": Text(r.controller or "?"), "drones": Text(str(r.drones)),
        "duration": Text(_f(r.duration_s, ".1f") + " s"),
        "outcome": Text(r.outcome + (f" ({r.reason})" if r.reason and r.outcome != "completed" else ""))}
    for rule in REPORT_RULES:
        w = r.worst.get(rule.metric, {})
        cells[rule.metric] = Text(_f(w.get("value")), style="red" if w.get("violated") else "")
    state = _log_state(r)
    cells["log"] = Text(state, style="" if state == "complete" else "yellow")
    return cells


def render_run_table(runs: list[RunInfo], width: int | None = None):
    """rich Table of runs (``cfflock replay DIR``), one row per file. With ``width`` (the terminal's), columns
    are dropped by rank until the table fits."""
    import io

    from rich.console import Console

    rows = [_run_cells(r) for r in runs]
    keep = list(_RUN_COLUMNS)
    caps = {"outcome": 24}  # wider cells fold
    if width:  # at 80 columns: a 30-character file name (stamp and mission) and an 18-character outcome per line
        caps = {"file": max(20, min(40, width * 3 // 8)), "outcome": max(12, min(28, width * 9 // 40))}

    def build(cols):
        tab = _table("cfflock runs", *[(h, {"max_width": caps[k]} if k in caps else {}) for k, h, _ in cols])
        for cells in rows:
            tab.add_row(*[cells.get(k, "") for k, _, _ in cols])
        return tab

    tab = build(keep)
    if width is not None:
        con = Console(width=10_000, file=io.StringIO())
        for _, key in sorted((rank, k) for k, _, rank in _RUN_COLUMNS if rank is not None):
            if con.measure(tab).maximum <= width:
                break
            keep = [c for c in keep if c[0] != key]
            tab = build(keep)
        if len(keep) < len(_RUN_COLUMNS):
            tab.caption = "narrow terminal: left out " + ", ".join(
                k for k, _, _ in _RUN_COLUMNS if k not in {c[0] for c in keep})
    return tab


def _damage_lines(s: dict) -> list[str]:
    d = s.get("damage") or {}
    lines = [f"problem: {p}" for p in d.get("problems", [])] + [f"doubt: {p}" for p in d.get("doubts", [])]
    if len(lines) > MAX_LINES:
        lines = [*lines[:MAX_LINES - 1], f"... and {len(lines) - MAX_LINES + 1} more (--json lists all)"]
    for a, b in d.get("missing_s", []):
        lines.append("no data " + ("from the start" if a is None else f"after t = {a:.2f} s")
                     + (" to the end" if b is None else f" until t = {b:.2f} s"))
    if d.get("missing_messages"):
        lines.append("messages lost: " + ", ".join(f"{k} {v}" for k, v in sorted(d["missing_messages"].items())))
    if d.get("skipped_bytes"):
        lines.append(f"{d['skipped_bytes']} bytes unreadable")
    return lines


def _worst_drones(stats: dict[str, dict], k: int) -> dict[str, dict]:
    """At most k drones of `stats`, in their order: by turns the lowest battery, the lowest estimate rate and
    the oldest estimate, so a 1000-drone table is the drones worth a look."""
    if len(stats) <= k:
        return stats
    inf = float("inf")
    keys = (lambda d: d.get("vbat_min") if d.get("vbat_min") is not None else inf,
            lambda d: d.get("estimate_rate_hz") if d.get("estimate_rate_hz") is not None else inf,
            lambda d: -(d.get("age_max_s") or 0.0))
    ranked = [sorted(stats, key=lambda did, f=f: f(stats[did])) for f in keys]
    chosen: set[str] = set()
    for r in range(len(stats)):
        for order in ranked:
            if len(chosen) < k:
                chosen.add(order[r])
    return {did: d for did, d in stats.items() if did in chosen}


def window_words(window: tuple[float, float] | list[float], ended: float) -> str:
    """The metrics window as the flight had it: whole, cut short by an early end, or never reached."""
    a, b = float(window[0]), float(window[1])
    if ended < a:
        return f"metrics window {a:g}–{b:g} s not reached (the flight ended at {ended:.1f} s)"
    if ended < b:
        return f"metrics window {a:g}–{b:g} s, cut at {ended:.1f} s (the flight ended early)"
    return f"metrics window {a:g}–{b:g} s"


def events_table(events: list[dict[str, Any]], limit: int = MAX_EVENTS):
    """The safety events, one row each (the first `limit`, then a count of all by kind and action)."""
    from rich.text import Text

    ev = _table(f"safety events ({len(events)}" + (f", the first {limit}" if len(events) > limit else "") + ")",
                "t [s]", "drone", "kind", "action", "reason")
    for e in events[:limit]:
        ev.add_row(_f(num(e.get("t"))), *(Text(str(v)) for v in (e.get("drone") or "–", e.get("kind"),
                                                                   e.get("action"), e.get("reason"))))
    if len(events) > limit:
        counts = Counter(f"{e.get('kind')} {e.get('action')}" for e in events)
        ev.caption = "all: " + ", ".join(f"{k} {v}" for k, v in counts.most_common())
    return ev


def fates_table(fates: list[dict]):
    """The drones that did not simply land, with what is known of each (cfflock.vocab.Fate), or None."""
    from rich.text import Text

    odd = [f for f in fates if f.get("fate") != "landed"]
    if not odd:
        return None
    tab = _table(f"drones not landed ({len(odd)} of {len(fates)})", "drone", "state", "fate", "last z [m]",
                 "at t [s]", "what is known")
    for f in odd[:MAX_EVENTS]:
        tab.add_row(Text(str(f.get("drone"))), Text(str(f.get("state"))), Text(str(f.get("fate"))),
                    _f(f.get("z")), _f(f.get("t"), ".1f"), Text(str(f.get("why") or "")))
    return tab


def render_summary(s: dict):
    """rich renderable for one run summary (``cfflock replay FILE``)."""
    from rich.console import Group
    from rich.text import Text

    parts: list[Any] = []
    nd = len(s.get("drones") or [])
    damage = s.get("damage")
    lacking = damage and (damage.get("missing_s") or damage.get("missing_messages"))
    state = ("UNFINISHED" if damage and damage.get("unfinished") else
             "DAMAGED, partly recovered" if lacking else "DAMAGED, nothing found missing" if damage else
             "complete" if s.get("log_complete") else "INCOMPLETE")
    head = (f"{s.get('mission')}  {s.get('controller')}/{s.get('mode')}  {nd} drones  "
            f"start {s.get('start_time')}  duration {_f(s.get('duration_s'), '.1f')} s\n"
            f"outcome: {s.get('outcome')}" + (f" — {s['reason']}" if s.get("reason") else "")
            + f"   log {state}")
    parts.append(Text(head))
    if damage:
        up_to = s.get("recovered_up_to_s")
        parts.append(Text("\n".join(_damage_lines(s) + ([f"recovered up to t = {up_to:.2f} s"]
                                                         if up_to is not None else [])), style="yellow"))
    elif s.get("recovered") or s.get("note"):
        parts.append(Text(s.get("note") or "recovered", style="yellow"))
    if s.get("dropped"):
        parts.append(Text(f"dropped by recorder: {s['dropped']}", style="yellow"))
    if s.get("flight"):
        parts.append(Text(_flight_line(s["flight"])))
    if (fates := fates_table(s.get("fates") or [])) is not None:
        parts.append(fates)
    ph = _table("phases", "t [s]", "phase", "duration [s]", "detail")
    for p in s.get("phases", []):
        ph.add_row(_f(p.get("t")), Text(str(p.get("phase"))), _f(p.get("duration_s")),
                   Text(str(p.get("detail") or "")))
    parts.append(ph)
    parts.append(events_table(s.get("events", [])))
    mt = _table("metrics (evaluation window)", "metric", "min", "max", "threshold", "violations")
    for k, m in s.get("metrics", {}).items():
        iv = ", ".join(f"{a:.2f}–{b:.2f}" for a, b in m["violations"][:6]) + (
            f" (+{len(m['violations']) - 6} more)" if len(m["violations"]) > 6 else "")
        mt.add_row(k, _f(m["min"], ".3f"), _f(m["max"], ".3f"),
                   ("< " if m["violated_when"] == "below" else "> ") + _f(m["threshold"], ".3f"),
                   Text(iv, style="red") if iv else "none")
    parts.append(mt)
    stats = s.get("drone_stats") or {}
    shown = _worst_drones(stats, MAX_DRONE_ROWS)
    dt = _table("drones" if len(shown) == len(stats) else f"drones: the {len(shown)} of {len(stats)} with the lowest "
                "battery, the lowest estimate rate or the oldest estimate (--json lists all)",
                "drone", "vbat min", "vbat mean", "est. rate [Hz]", "max age [s]")
    for did, d in shown.items():
        dt.add_row(Text(did), _f(d.get("vbat_min")), _f(d.get("vbat_mean")), _f(d.get("estimate_rate_hz"), ".1f"),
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
    tab = _table(f"t = {frame['t']:.2f} s   phase {frame['phase']}", "drone", "x", "y", "z", "state", "link",
                 "vbat")
    for d in frame["drones"]:
        p = d.get("pos") or [None] * 3
        tab.add_row(str(d.get("drone")), *(_f(num(v)) for v in p[:3]), str(d.get("state")),
                    str(d.get("link")), _f(num(d.get("vbat"))))
    m = frame.get("metrics") or {}
    tab.caption = "  ".join(f"{r.metric} {_f(num(m.get(r.metric)), '.3f')}" for r in REPORT_RULES)
    return tab


__all__ = ["render_run_table", "render_summary", "simple_frame"]
