"""The analysis of one run, from its log: what ``cfflock replay FILE`` shows (phases, safety events, metric
extremes and threshold violations, per-drone battery and link, loop timing) and the one-row-per-run table of
``cfflock replay DIR``, as plain JSON-able data. Rendering is in ``render.py``.

A finished log is summarised from its light topics only: the writer already put the per-drone figures in
``/summary``. Without them (an unfinished or damaged log) the per-drone messages are read and the same
:class:`~cfflock.log.schema.DroneStats` recomputes them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from cfflock.errors import LogError
from cfflock.log.fleet import drone_stats
from cfflock.log.reader import LogData, guard, load
from cfflock.log.schema import REPORT_RULES, REPORT_THRESHOLDS, DroneStats, num

LIGHT_TOPICS = ("/mission", "/summary", "/phase", "/safety/event", "/metrics", "/loop/timing")
HEAVY_TOPICS = ("/drone/state", "/estimate", "/fleet", "/estimates")  # 1.x and 2.x per-drone topics


def _intervals(ts: list[float], bad: list[bool]) -> list[list[float]]:
    out: list[list[float]] = []
    start = prev = None
    for t, b in zip(ts, bad, strict=False):
        if b:
            if start is None:
                start = t
            prev = t
        elif start is not None:
            out.append([start, prev])
            start = None
    if start is not None:
        out.append([start, prev])
    return out


def _metric_stats(metrics: list[dict], thr: dict) -> dict:
    """Min/max and violation intervals per metric. Only samples with in_window=True count when the
    flag is present (the mission's evaluation window); null (= infinite) values never violate."""
    rows = [m for m in metrics if m.get("in_window", True) is True] or metrics
    out = {}
    for rule in REPORT_RULES:
        ts, vals = [], []
        for m in rows:
            t, v = num(m.get("t")), num(m.get(rule.metric))
            if t is None:
                continue
            ts.append(t)
            vals.append(v)
        limit = num(thr.get(rule.threshold))
        bad = [rule.violated(v, limit) for v in vals]
        finite = [(v, t) for v, t in zip(vals, ts, strict=False) if v is not None]
        iv = _intervals(ts, bad)
        out[rule.metric] = {
            "min": min(finite)[0] if finite else None, "t_min": min(finite)[1] if finite else None,
            "max": max(finite)[0] if finite else None, "t_max": max(finite)[1] if finite else None,
            "threshold": limit, "violated_when": rule.bad_when, "samples": len(ts),
            "violations": iv, "violation_samples": int(sum(bad)),
            "worst": (min(finite)[0] if rule.below_is_bad else max(finite)[0]) if finite else None,
        }
    return out


def _timing(rows: list[dict]) -> dict:
    lat = np.array([v for v in (num(r.get("lateness_s")) for r in rows) if v is not None])
    dur = np.array([v for v in (num(r.get("duration_s")) for r in rows) if v is not None])
    last = rows[-1] if rows else {}

    def pct(a, q):
        return float(np.percentile(a, q)) if a.size else None
    return {"ticks": len(rows), "missed": last.get("missed_total"), "late": last.get("late_total"),
            "lateness_p50_s": pct(lat, 50), "lateness_p99_s": pct(lat, 99),
            "lateness_max_s": float(lat.max()) if lat.size else None,
            "duration_p50_s": pct(dur, 50), "duration_p99_s": pct(dur, 99)}


def analyse(data: LogData, light: bool = False) -> dict:
    """The summary of a loaded log; ``light`` leaves out what needs the per-drone topics."""
    mission = (data.payloads("/mission") or [{}])[0]
    summ = (data.payloads("/summary") or [None])[-1]
    thr = {**REPORT_THRESHOLDS, **{k: v for k, v in (mission.get("thresholds") or {}).items()
                                    if num(v) is not None}}
    phases = sorted(({"t": num(p.get("t")), "phase": p.get("phase"), "detail": p.get("detail")}
                     for p in data.payloads("/phase")), key=lambda p: p["t"] or 0.0)
    for a, b in zip(phases, phases[1:] + [None], strict=False):
        end = b["t"] if b else (data.t(data.last_ns) if data.last_ns is not None else None)
        a["duration_s"] = end - a["t"] if end is not None and a["t"] is not None else None
    events = sorted(data.payloads("/safety/event"), key=lambda e: num(e.get("t")) or 0.0)
    metrics = _metric_stats(data.payloads("/metrics"), thr)
    t_last = data.t(data.last_ns) if data.last_ns is not None and data.start_ns is not None else None
    duration = num(summ.get("duration_s")) if summ else None
    if duration is None:
        duration = t_last
    drones = [str(d.get("id")) for d in mission.get("drones") or [] if isinstance(d, dict)]
    name = mission.get("name")
    if name is None and "/mission" not in data.messages:  # the /mission message lost: the metadata names it
        name = (data.metadata.get("cfflock") or {}).get("mission")
    out: dict[str, Any] = {
        "path": str(data.path),
        "mission": name, "controller": mission.get("controller"), "mode": mission.get("mode"),
        "llc": mission.get("llc"), "seed": mission.get("seed"), "rate_hz": mission.get("rate_hz"),
        "drones": drones, "thresholds": thr,
        "start_unix_ns": data.start_ns,
        "start_time": datetime.fromtimestamp(data.start_ns / 1e9).isoformat(timespec="seconds")
        if data.start_ns else None,
        "duration_s": duration,
        "outcome": summ.get("outcome") if summ else "unfinished",
        "reason": (summ.get("reason") if summ else data.note) or "",
        "log_complete": bool(summ.get("complete")) if summ else False,
        "dropped": summ.get("dropped", {}) if summ else {},
        "recorder_errors": summ.get("errors", []) if summ else [],
        "finished": data.finished, "recovered": data.recovered, "note": data.note,
        "recovered_up_to_s": t_last if data.recovered else None,
        "phases": phases, "events": events, "metrics": metrics,
    }
    if summ and isinstance(summ.get("fates"), list):  # each drone's final state and what is known of it
        out["final_states"] = summ.get("final_states")
        out["fates"] = summ["fates"]
    flight = {k: v for k, v in (summ or {}).items() if k.startswith("flight_")}
    if flight:  # the whole flight's truth (simulation only: closest airborne pair, deepest excursions)
        out["flight"] = flight
    if data.damage is not None:
        out["damage"] = damage_report(data)
        if not summ and not data.damage.unfinished:
            out["outcome"] = "unknown"  # a finished file whose /summary message was lost
    if not light:
        raw = (summ or {}).get("drone_stats") if data.finished else None
        if not isinstance(raw, dict):
            raw = drone_stats(data.payloads("/drone/state"), data.payloads("/estimate"), data.payloads("/fleet"),
                              data.payloads("/estimates"), drones)
        out["drone_stats"] = {did: DroneStats.report(s) for did, s in raw.items()}
        if not out["drones"]:  # no /mission: the drones the log has messages of
            out["drones"] = sorted(out["drone_stats"])
        out["timing"] = _timing(data.payloads("/loop/timing"))
    return out


def damage_report(data: LogData) -> dict:
    """The ``damage`` block of a report (only a damaged or unfinished log has one): what was wrong with the file
    (``problems``), which values were not believed (``doubts``), the mission-time spans without data
    (``missing_s``: [from, to], null = unknown), the messages known lost per topic, and the bytes skipped."""
    d = data.damage
    assert d is not None

    def t(ns: int | None) -> float | None:
        return None if ns is None or data.start_ns is None else round(data.t(ns), 6)
    return {"problems": list(d.problems), "doubts": list(d.doubts),
            "missing_s": [[t(a), t(b)] for a, b in d.missing_ns], "missing_messages": dict(d.missing_messages),
            "skipped_bytes": d.skipped_bytes, "unfinished": d.unfinished}


@guard
def summarize(path: str | Path) -> dict:
    """Everything ``cfflock replay FILE`` shows, as plain JSON-able data."""
    data = load(path, LIGHT_TOPICS)
    summ = (data.payloads("/summary") or [{}])[-1]
    if not (data.finished and isinstance(summ.get("drone_stats"), dict)):
        data = load(path, LIGHT_TOPICS + HEAVY_TOPICS)  # no recorder aggregates: scan the states
    return analyse(data)


@dataclass
class RunInfo:
    """One row of ``cfflock replay DIR``."""

    path: str
    start_time: str | None = None
    mission: str | None = None
    controller: str | None = None
    drones: int = 0
    duration_s: float | None = None
    outcome: str = "unreadable"
    reason: str = ""
    worst: dict[str, dict] = field(default_factory=dict)  # metric -> {value, threshold, violated}
    complete: bool = False
    recovered: bool = False
    error: str | None = None
    damage: dict | None = None  # the report's damage block, for a damaged or unfinished log

    def as_dict(self) -> dict:
        """Plain data; ``damage`` only when there is any (an intact run's row keeps its keys)."""
        d = asdict(self)
        if d["damage"] is None:
            del d["damage"]
        return d


def list_runs(directory: str | Path) -> list[RunInfo]:
    """One RunInfo per ``*.mcap`` / ``*.mcap.part`` in ``directory`` (unreadable files included)."""
    d = Path(directory)
    if not d.is_dir():
        raise LogError(f"{d}: not a directory")
    files = sorted(p for p in d.iterdir() if p.is_file() and (p.name.endswith(".mcap")
                                                              or p.name.endswith(".mcap.part")))
    runs = []
    for p in files:
        try:
            s = _light_summary(p)
        except LogError as e:
            runs.append(RunInfo(path=str(p), error=str(e)))
            continue
        worst = {k: {"value": m["worst"], "threshold": m["threshold"], "violated": bool(m["violations"])}
                 for k, m in s["metrics"].items()}
        runs.append(RunInfo(path=str(p), start_time=s["start_time"], mission=s["mission"],
                            controller=s["controller"], drones=len(s["drones"]), duration_s=s["duration_s"],
                            outcome=s["outcome"], reason=s["reason"], worst=worst,
                            complete=s["log_complete"], recovered=s["recovered"], damage=s.get("damage")))
    return runs


@guard
def _light_summary(path: Path) -> dict:
    return analyse(load(path, LIGHT_TOPICS), light=True)


__all__ = ["LIGHT_TOPICS", "HEAVY_TOPICS", "RunInfo", "analyse", "damage_report", "summarize", "list_runs"]
