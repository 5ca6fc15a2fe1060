"""A run's result and its verdict: completed or aborted, and why."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from cfflock.vocab import METRIC_RULES, Fate


@dataclass
class RunResult:
    outcome: str  # crashed | lost | aborted | completed (cfflock.vocab.OUTCOMES)
    reason: str
    ticks: int
    missed_ticks: int
    late_ticks: int
    mission_time: float
    wall_time: float
    window: tuple[float, float]
    worst: dict[str, float]  # min dist_min, max comp_max, min clear_obj over the metric window
    violations: dict[str, int]  # ticks violating each threshold in the window
    final_states: list[str]
    events: list[dict[str, Any]] = field(default_factory=list)
    lateness_p50: float = 0.0
    lateness_p99: float = 0.0
    log_path: str | None = None
    log_complete: bool = True
    log_note: str | None = None  # the log is finished and complete but its rename failed: where and why
    log_problem: str | None = None  # why the log is incomplete (disk full, a write failed, records dropped)
    flight: dict[str, Any] = field(default_factory=dict)  # whole-flight truth (cfflock.flight.truth)
    fates: list[dict[str, Any]] = field(default_factory=list)  # per drone: state, fate, z, t, why (ending.fates)

    @property
    def realtime_factor(self) -> float:
        return self.mission_time / self.wall_time if self.wall_time > 0 else math.inf

    def to_json(self) -> dict[str, Any]:
        worst = {r.summary_key: _finite(self.worst[r.metric]) for r in METRIC_RULES}
        return {
            "outcome": self.outcome,
            "reason": self.reason,
            **worst,
            "violations": self.violations,
            "window": list(self.window),
            "ticks": self.ticks,
            "missed_ticks": self.missed_ticks,
            "late_ticks": self.late_ticks,
            "mission_time_s": round(self.mission_time, 6),
            "wall_time_s": round(self.wall_time, 4),
            "realtime_factor": round(self.realtime_factor, 2),
            "final_states": self.final_states,
            "fates": self.fates,
            "log": self.log_path,
            "log_complete": self.log_complete,
            **({"log_note": self.log_note} if self.log_note else {}),
            **({"log_problem": self.log_problem} if self.log_problem else {}),
            **self.flight,
        }


@dataclass
class Ticks:
    """The loop's schedule counters: the next tick's index on the schedule, ticks run, missed and late, and
    each tick's lateness."""

    k: int = 0
    ticks: int = 0
    missed: int = 0
    late: int = 0
    lateness: list[float] = field(default_factory=list)


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def judge(events: list[dict[str, Any]], fates: list[dict[str, Any]], abort: str | None, early: str | None = None,
          ended: str | None = None) -> tuple[str, str]:
    """The verdict is a claim about the drones, on evidence (`fates`, cfflock.flight.ending.fates):

    * `crashed` if a drone fell (its motors were cut in the air: its firmware, an emergency stop, a crash),
    * `lost` if a drone's fate is unknown (no word from it since it was in the air),
    * `aborted` if every drone is down but the flight ended early: the operator (`abort`), a flock-wide safety
      landing, the loop itself (`ended`: a landing that timed out, an exception), every drone down before the
      timeline's land event (`early`), or a drone stopped on the ground by its firmware;
    * else `completed`, with a note for single safety landings and drones that did not take off.

    A crashed or lost verdict names each drone with what is known of it (height, time) and, after it, why the
    flight ended early if it did."""
    fell = [f for f in fates if f["fate"] == Fate.FELL]
    unknown = [f for f in fates if f["fate"] == Fate.UNKNOWN]
    landings = [e for e in events if e["action"] in ("land", "land_all", "emergency_stop", "no_go")]
    flock_wide = [e for e in landings if e["drone"] is None]
    early_why = ended or abort or (f"{flock_wide[0]['kind']}: {flock_wide[0]['reason']}" if flock_wide else None)
    if fell or unknown:
        parts = ([_named("fell", fell)] if fell else []) + ([_named("fate unknown", unknown)] if unknown else [])
        tail = f" (the flight ended early: {early_why})" if early_why else ""
        return ("crashed" if fell else "lost"), "; ".join(parts) + tail
    if ended:
        return "aborted", ended
    if abort:
        return "aborted", abort
    if flock_wide:
        return "aborted", early_why or ""
    stopped = [f for f in fates if f["fate"] == Fate.STOPPED]
    if stopped:
        return "aborted", _named("stopped by its firmware on the ground", stopped)
    notes = [f"{e['drone']} ({e['kind']})" for e in landings]
    if early:
        return "aborted", f"every drone down before {early}" + (": safety landed " + "; ".join(notes) if notes else "")
    stayed = [f"{f['drone']} did not take off" for f in fates if f["fate"] == Fate.GROUND]
    if landings or stayed:
        return "completed", "; ".join(([("safety landed " + "; ".join(notes))] if notes else []) + stayed)
    return "completed", ""


def _named(what: str, fates: list[dict[str, Any]], most: int = 6) -> str:
    """"fell: cf02 (from z 1.21 m at 2.5 s ...), ..." with at most `most` drones named."""
    names = ", ".join(f"{f['drone']} ({f['why']})" if f.get("why") else f["drone"] for f in fates[:most])
    return f"{what}: {names}" + (f" and {len(fates) - most} more" if len(fates) > most else "")
