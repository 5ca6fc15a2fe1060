"""The fault matrix: inject one fault into a simulated flight and judge the run against ground truth.

Shared by tests/test_faults.py and scripts/fault_matrix.py so the table in docs/safety.md and the tests
prove the same thing. A `TruthSpy` wraps the mock radio's `truth()` (the loop calls it once per tick) and
records the closest pair of drones and the largest fence excursion in ground truth; `expect()` states
what the safety rules promise for each fault, and `check()` compares a run with it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from unittest.mock import patch

import numpy as np

from cfflock.sim.faults import FAULT_KINDS

ROOT = Path(__file__).resolve().parents[2]
HOVER9 = ROOT / "missions" / "hover9.yaml"
OBS3 = ROOT / "missions" / "paper_obs3.yaml"

#: ground-station scenarios that are not FaultInjector kinds
EXTRA_KINDS = ("battery_critical", "dead_man", "operator_abort", "operator_abort_twice", "nonfinite_controller")
ALL_KINDS = FAULT_KINDS + EXTRA_KINDS
FLIGHT_Z = 0.3  # m: below this a drone is taking off, touching down or on the ground (see docs/safety.md)
SETTLE_S = 2.5  # simulated time after the run for commands in flight and falls to finish
FENCE_SLACK_M = 0.05  # ground truth may exceed the fence tolerance by this much (LLC overshoot)

# Each phase: mission, the time the fault starts, the drone it hits, and a shortened timeline (land a few
# seconds after the fault) so a case runs in about a second.
HOVER9_TIMELINE = [
    {"t": 0.0, "action": "takeoff", "height": 1.2, "duration": 3.0},
    {"t": 4.0, "action": "enable_controller"},
    {"t": 4.0, "action": "set_target", "target": [0.0, 0.0, 1.4]},
    {"t": 6.0, "action": "metrics_start"},
    {"t": 12.0, "action": "set_target", "target": [0.0, 1.0, 1.4]},
    {"t": 22.0, "action": "metrics_stop"},
    {"t": 22.0, "action": "land", "duration": 3.0},
]
OBS3_TIMELINE = [
    {"t": 0.0, "action": "takeoff", "height": 2.0, "duration": 4.0},
    {"t": 5.0, "action": "goto_start", "duration": 2.5},
    {"t": 8.0, "action": "enable_controller"},
    {"t": 9.0, "action": "set_target", "target": [0.0, 5.0, 2.0]},
    {"t": 12.0, "action": "metrics_start"},
    {"t": 24.0, "action": "metrics_stop"},
    {"t": 24.0, "action": "land", "duration": 4.0},
]


@dataclass(frozen=True)
class Phase:
    name: str
    mission: Path
    t: float
    drone: str
    drones: int | None
    timeline: list[dict[str, Any]]


PHASES = {
    # hover9: flocking on the start target, before the first target move at 12 s
    "hover": Phase("hover", HOVER9, 8.0, "cf05", None, HOVER9_TIMELINE),
    # hover9: 1 s into the move to (0, 1, 1.4)
    "transit": Phase("transit", HOVER9, 13.0, "cf02", None, HOVER9_TIMELINE),
    # paper_obs3 with 4 drones heading for (0, 5, 2): the flock passes the obstacle at (0, 3) at 12-15 s
    "obstacles": Phase("obstacles", OBS3, 12.5, "cf01", 4, OBS3_TIMELINE),
}


@dataclass(frozen=True)
class Expect:
    """What the safety rules promise for one fault."""

    scope: str  # drone: the others fly on | flock: everyone lands | none: nobody is landed early
    events: tuple[str, ...]  # at least one safety event of one of these kinds
    faulty_final: tuple[str, ...]  # allowed ground-station final states of the faulty drone(s)
    locked: bool = False  # the faulty drone(s) must be LOCKED in ground truth (stopped by the firmware)


def expect(kind: str) -> Expect:
    """The rule for each fault (docs/safety.md explains why)."""
    return {
        # longer than the 1 s e-stop watchdog: the drone's own dead-man switch stops it
        "link_drop": Expect("drone", ("link",), ("estop", "lost", "landed"), locked=True),
        "silent_link": Expect("drone", ("link",), ("estop", "lost", "landed"), locked=True),
        "estimate_freeze": Expect("drone", ("estimate",), ("landed",)),
        "estimate_outliers": Expect("none", (), ("landed",)),
        "nonfinite_estimate": Expect("drone", ("estimate",), ("landed",)),
        "latency_spike": Expect("drone", ("link",), ("landed",)),
        "packet_loss": Expect("drone", (), ("landed",)),  # rides it out, or a >0.3 s gap lands it (link)
        "battery_sag": Expect("drone", ("battery",), ("landed",)),
        "controller_exception": Expect("flock", ("exception",), ("landed",)),
        "loop_stall": Expect("flock", ("overrun",), ("landed",)),
        "dead_man": Expect("flock", ("overrun",), ("estop",), locked=True),
    "battery_critical": Expect("flock", ("battery_critical",), ("landed",)),
    "none": Expect("none", (), ("landed",)),
        "operator_abort": Expect("flock", ("abort",), ("landed",)),
        "operator_abort_twice": Expect("flock", ("abort", "estop"), ("estop", "landed")),
        "nonfinite_controller": Expect("none", ("setpoint",), ("landed",)),
    }[kind]


def fault_specs(kind: str, t: float, drone: str) -> list[dict[str, Any]]:
    """The FaultSpec fields injecting `kind` at mission time `t` (empty for ground-station scenarios)."""
    spec: dict[str, Any] = {
        "link_drop": {"drone": drone, "duration": 2.0},
        "silent_link": {"drone": drone, "duration": 2.0},
        "estimate_freeze": {"drone": drone, "duration": 3.0},
        "estimate_outliers": {"drone": drone, "duration": 3.0, "rate": 0.3, "magnitude": 1.5},
        "nonfinite_estimate": {"drone": drone, "duration": 2.0},
        "latency_spike": {"drone": drone, "duration": 2.0, "magnitude": 0.6},
        "packet_loss": {"drone": drone, "duration": 3.0, "rate": 0.3},
        "battery_sag": {"drone": drone, "magnitude": 0.6},  # 3.87 V in hover -> 3.27 V: below land, above critical
        "battery_critical": {"drone": drone, "magnitude": 0.9},  # -> 2.97 V: below critical
        "controller_exception": {"duration": 0.5},
        "loop_stall": {"magnitude": 0.5},
        "dead_man": {"magnitude": 3.0},
    }.get(kind)
    if spec is None:
        return []
    real = {"dead_man": "loop_stall", "battery_critical": "battery_sag"}.get(kind, kind)
    return [{"kind": real, "t": t, **spec}]


class TruthSpy:
    """Wraps `radio.truth`: the closest pair and the worst fence excursion over every tick, in ground truth."""

    def __init__(self, radio: Any, lo: np.ndarray, hi: np.ndarray,
                 on_tick: Callable[[np.ndarray], None] | None = None) -> None:
        self.radio, self.lo, self.hi = radio, lo, hi
        self.inner = radio.truth
        self.on_tick = on_tick
        self.min_pair = math.inf  # pairs with at least one drone in flight (above FLIGHT_Z)
        self.min_pair_t = math.nan
        self.min_ground_pair = math.inf  # both below FLIGHT_Z: landing, touchdown, on the ground
        self.max_excursion = 0.0
        self.ticks = 0
        radio.truth = self

    def __call__(self) -> np.ndarray:
        p = self.inner()
        self.ticks += 1
        d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
        d[np.diag_indices(len(p))] = np.inf
        air = p[:, 2] > FLIGHT_Z
        both_down = ~air[:, None] & ~air[None, :]
        self.min_ground_pair = min(self.min_ground_pair, float(np.where(both_down, d, np.inf).min()))
        m = float(np.where(both_down, np.inf, d).min()) if len(p) > 1 else math.inf
        if m < self.min_pair:
            self.min_pair, self.min_pair_t = m, self.radio.fleet.t
        out = np.maximum(self.lo - p, p - self.hi).max()
        self.max_excursion = max(self.max_excursion, float(out), 0.0)
        if self.on_tick is not None:
            self.on_tick(p)
        return p


@dataclass
class CaseResult:
    kind: str
    phase: str
    seed: int
    outcome: str
    reason: str
    min_pair: float
    min_ground_pair: float
    max_excursion: float
    final_states: list[str]
    truth_modes: list[str]
    events: list[dict[str, Any]]
    faulty: list[int]
    r_drone: float
    tolerance: float
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def event_kinds(self) -> list[str]:
        return sorted({e["kind"] for e in self.events})


def build(mission: Any, extra_faults: list[Any]) -> tuple[Any, Any, Any]:
    """Wire clock, injector, radio and loop exactly as `cfflock.flight.session.run_mission` does in sim mode."""
    from cfflock.clock import SimClock
    from cfflock.flight.loop import FlightLoop
    from cfflock.flight.session import PaperObserver, make_radio
    from cfflock.sim.faults import FaultInjector

    clock = SimClock()
    faults = list(mission.spec.faults) + list(extra_faults)
    injector = FaultInjector(mission, faults, clock) if faults else None
    radio = make_radio(mission, "sim", clock, injector)
    observer = PaperObserver(mission, mission.seed) if mission.spec.sim.noise.mode == "paper" else None
    loop = FlightLoop(mission, radio, clock, observer=observer, injector=injector, mode="sim")
    return loop, radio, clock


def run_case(kind: str, phase: str, seed: int, *, tweak: Callable[[Any], None] | None = None,
             overrides: dict[str, Any] | None = None) -> CaseResult:
    """Fly `phase` with `kind` injected and judge it; `tweak(loop)` may patch the loop before it runs."""
    from cfflock.mission import FaultSpec, load_mission
    from cfflock.sim.fleet import DroneMode

    ph = PHASES[phase]
    mission = load_mission(ph.mission, drones=ph.drones, seed=seed,
                           overrides={"timeline": ph.timeline, **(overrides or {})})
    specs = [FaultSpec(**f) for f in fault_specs(kind, ph.t, ph.drone)]
    loop, radio, _ = build(mission, specs)
    ids = [d.id for d in mission.drones]
    faulty = [ids.index(ph.drone)] if expect(kind).scope == "drone" else list(range(mission.n))

    def on_tick(_: np.ndarray) -> None:
        t = loop._t
        if kind.startswith("operator_abort") and t >= ph.t and loop.abort_requested == 0:
            loop.request_abort()
        if kind == "operator_abort_twice" and t >= ph.t + 1.0 and loop.abort_requested == 1:
            loop.request_abort()

    if tweak is not None:
        tweak(loop)
    spy = TruthSpy(radio, mission.fence_min, mission.fence_max, on_tick)
    if kind == "nonfinite_controller":
        with patch("cfflock.flight.loop.controller_batch", _nan_controller(loop, ids.index(ph.drone), ph.t, ph.t + 2.0)):
            res = loop.run()
    else:
        res = loop.run()
    settle(loop, radio)
    modes = [DroneMode(int(m)).name for m in radio.fleet.mode]
    out = CaseResult(kind, phase, seed, res.outcome, res.reason, spy.min_pair, spy.min_ground_pair, spy.max_excursion,
                     res.final_states, modes, res.events, faulty, mission.params.r_drone,
                     mission.spec.geofence.outside_tolerance)
    out.problems = check(out, expect(kind), ids)
    return out


def settle(loop: Any, radio: Any) -> None:
    """Let SETTLE_S of simulated time pass after the run, the ground station still keeping landed drones
    alive, so commands still in flight (the second abort's e-stops) and falls end before truth is judged."""
    period = 1.0 / loop.m.rate_hz
    for _ in range(int(SETTLE_S / period)):
        loop.clock.advance(period)
        for i in range(loop.n):
            if loop.state[i] == "landed":
                radio.keepalive(i)
        radio.poll()
        radio.truth()


def _nan_controller(loop: Any, i: int, t0: float, t1: float) -> Callable[..., np.ndarray]:
    """A controller that outputs NaN for drone `i` during [t0, t1) (patched into cfflock.flight.loop)."""
    import cfflock.flight.loop as loop_mod

    real = loop_mod.controller_batch

    def nan_batch(*args: Any, **kw: Any) -> np.ndarray:
        out = real(*args, **kw)
        if t0 <= loop._t < t1:
            out[np.flatnonzero(np.flatnonzero(loop.members()) == i)] = np.nan
        return out

    return nan_batch


def check(r: CaseResult, e: Expect, ids: list[str]) -> list[str]:
    """Every promise of the safety layer that this run broke (empty: the run proves the rule)."""
    bad = []
    if r.min_pair < 2 * r.r_drone:
        bad.append(f"drones {r.min_pair:.3f} m apart in ground truth (< 2 r_drone = {2 * r.r_drone} m)")
    if r.max_excursion > r.tolerance + FENCE_SLACK_M:
        bad.append(f"a drone {r.max_excursion:.2f} m outside the fence (tolerance {r.tolerance} m)")
    on_ground = {"LANDED", "LOCKED"}
    for i, m in enumerate(r.truth_modes):
        if m not in on_ground:
            bad.append(f"{ids[i]} ends {m} in ground truth")
    kinds = {ev["kind"] for ev in r.events}
    for want in e.events:
        if want not in kinds:
            bad.append(f"no {want!r} safety event (got {sorted(kinds)})")
    for i in r.faulty:
        if r.final_states[i] not in e.faulty_final:
            bad.append(f"{ids[i]} ends {r.final_states[i]}, expected one of {e.faulty_final}")
        if e.locked and r.truth_modes[i] != "LOCKED":
            bad.append(f"{ids[i]} is {r.truth_modes[i]}, expected LOCKED (stopped by its firmware)")
    others = [i for i in range(len(ids)) if i not in r.faulty]
    if e.scope in ("drone", "none"):
        for i in others:
            if r.final_states[i] != "landed" or r.truth_modes[i] != "LANDED":
                bad.append(f"{ids[i]} (not faulty) ends {r.final_states[i]} / {r.truth_modes[i]}")
        flock_wide = [ev for ev in r.events if ev["drone"] is None and ev["action"] in ("land", "land_all")]
        if flock_wide:
            bad.append(f"flock landed early: {flock_wide[0]['reason']}")
        early = [ev for ev in r.events if ev["action"] == "land" and ev["drone"] in [ids[i] for i in others]]
        if early:
            bad.append(f"a healthy drone was landed: {early[0]}")
        # _judge calls any emergency stop an abort, also the faulty drone's own dead-man switch
        stopped = "emergency stop: " + ", ".join(ids[i] for i in r.faulty)
        if r.outcome != "completed" and not (e.locked and r.reason == stopped):
            bad.append(f"outcome {r.outcome} ({r.reason}), expected completed")
        if e.scope == "none" and any(ev["action"] == "land" for ev in r.events):
            bad.append("a drone was landed although the rule is to ride the fault out")
    else:
        if r.outcome != "aborted":
            bad.append(f"outcome {r.outcome}, expected aborted (flock-wide landing)")
    return bad
