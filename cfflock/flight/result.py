"""A run's result and its verdict: completed or aborted, and why."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from cfflock.vocab import ESTOP, LOST, METRIC_RULES, DroneState


@dataclass
class RunResult:
    outcome: str  # completed | aborted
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
    flight: dict[str, Any] = field(default_factory=dict)  # whole-flight truth (cfflock.flight.truth)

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
            "log": self.log_path,
            "log_complete": self.log_complete,
            **({"log_note": self.log_note} if self.log_note else {}),
            **self.flight,
        }


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def judge(events: list[dict[str, Any]], states: list[DroneState], ids: list[str], abort: str | None,
          early: str | None = None) -> tuple[str, str]:
    """A run is aborted if a drone was emergency-stopped (by the ground station or its firmware) or lost, if
    the operator aborted (`abort`: the reason), if the flock was landed early by a safety rule, or if every
    drone came down before the timeline's land event (`early`: that event, e.g. single battery landings of
    every drone); it completed (with a note) if only single drones were landed by a safety rule or did not
    take off."""
    landings = [e for e in events if e["action"] in ("land", "land_all", "emergency_stop", "no_go")]
    stopped = [ids[i] for i, s in enumerate(states) if s == ESTOP]
    lost = [ids[i] for i, s in enumerate(states) if s == LOST]
    if stopped or lost:
        return "aborted", "; ".join(f"{what}: {', '.join(who)}" for what, who in
                                    (("emergency stop", stopped), ("lost", lost)) if who)
    if abort:
        return "aborted", abort
    flock_wide = [e for e in landings if e["drone"] is None]
    if flock_wide:
        return "aborted", f"{flock_wide[0]['kind']}: {flock_wide[0]['reason']}"
    notes = [f"{e['drone']} ({e['kind']})" for e in landings]
    if early:
        return "aborted", f"every drone down before {early}" + (": safety landed " + "; ".join(notes) if notes else "")
    stayed = [f"{e['drone']} did not take off" for e in events if e["action"] == "stay_on_ground" and e["drone"]]
    if landings or stayed:
        return "completed", "; ".join(([("safety landed " + "; ".join(notes))] if notes else []) + stayed)
    return "completed", ""
