"""The fault matrix: inject faults into a simulated flight and judge the run against ground truth.

Shared by tests/test_faults.py and scripts/fault_matrix.py so the table in docs/safety.md and the tests
prove the same thing. A `TruthSpy` observer records the closest pair of drones and the largest fence
excursion in each tick's ground truth (and in the settling after the run); `expect()` states what the
safety rules promise for each fault, and `check()` compares a run with it. The run is wired by
`cfflock.flight.session.wire`, as every run is; scenarios act only through its public seams (an
observer, a wrapped controller, the operator's abort).

A case is one fault kind, or two at once (`COMBOS`, "a+b": the first on the phase's drone, the second on
its neighbour or the ground station), in a phase: hovering, in transit, passing obstacles, during the
take-off and during the landing. Whatever the case, ground truth must show no airborne pair under
2 r_drone (0.14 m), no fence excursion over `FENCE_LIMIT_M`, every healthy drone landed, and an event for
every drone that does not end `landed`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cfflock.flight.control import Controller
from cfflock.flight.observers import Observer, TickRecord
from cfflock.lab.phases import HOVER9, HOVER9_TIMELINE, OBS3, OBS3_TIMELINE, PHASES, ROOT, Phase, hover9_timeline
from cfflock.vocab import FAULT_KINDS, GROUND, LANDED

__all__ = ["HOVER9", "HOVER9_TIMELINE", "OBS3", "OBS3_TIMELINE", "PHASES", "ROOT", "Phase", "hover9_timeline"]

#: ground-station scenarios that are not FaultInjector kinds
EXTRA_KINDS = ("battery_critical", "dead_man", "operator_abort", "operator_abort_twice", "nonfinite_controller")
ALL_KINDS = FAULT_KINDS + EXTRA_KINDS
FLIGHT_Z = 0.3  # m: below this a drone is taking off, touching down or on the ground (see docs/safety.md)
SETTLE_S = 2.5  # simulated time after the run for commands in flight and falls to finish
FENCE_LIMIT_M = 0.1  # the deepest ground-truth excursion outside the fence a run may show
FALL_SPEED = 2.5  # m/s: a drone whose true height drops faster than this fell (an HL land peaks below 1 m/s)
FALL_BASE_S = 0.1  # ... over this long (a fall from 1 m passes 2.5 m/s after 0.25 s)
SNAP_Z = 0.05  # the mock snaps a touching-down drone to the ground from this height (sim.planner.LANDED_Z)
OUTCOME_ORDER = ("completed", "aborted", "lost", "crashed")

#: two faults at once: the first kind on the phase's drone, the second on `Phase.second` (a drone fault) or on
#: the ground station
COMBOS = ("link_drop+battery_sag", "silent_link+estimate_freeze", "estimate_outliers+packet_loss",
          "latency_spike+nonfinite_estimate", "loop_stall+link_drop", "controller_exception+silent_link")
COMBO_PHASES = ("hover", "transit", "takeoff", "landing")
CONTROLLER_KINDS = ("controller_exception", "nonfinite_controller")


@dataclass(frozen=True)
class Expect:
    """What the safety rules promise for one fault."""

    scope: str  # drone: the others fly on | flock: everyone lands | none: nobody is landed early
    events: tuple[str, ...]  # at least one safety event of one of these kinds
    faulty_final: tuple[str, ...]  # allowed ground-station final states of the faulty drone(s)
    locked: bool = False  # the faulty drone(s) must be LOCKED in ground truth (stopped by the firmware)
    outcome: str = "aborted"  # a flock-wide fault's verdict: aborted, or crashed where the drones are stopped
    hovers: bool = False  # the faulty drone may still hold in the air in truth (no dead-man, never heard again)


def expect(kind: str, watchdog: bool = True) -> Expect:
    """The rule for each fault (docs/safety.md explains why); `watchdog`: the mission arms the firmware's 1 s
    emergency-stop watchdog (the paper missions), or flies without it (the lab's missions: go_to moves)."""
    if not watchdog and kind in ("link_drop", "silent_link"):
        # no dead-man: a drone that hears nothing more holds where its last move ended, its fate unknown
        return Expect("drone", ("link",), ("lost", "landed"), hovers=True)
    if not watchdog and kind == "dead_man":  # a 3 s hang: everyone holds, then the overrun rule lands them
        return Expect("flock", ("overrun",), ("landed",))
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
        "dead_man": Expect("flock", ("overrun",), ("estop",), locked=True, outcome="crashed"),
        "battery_critical": Expect("flock", ("battery_critical",), ("landed",)),
        "none": Expect("none", (), ("landed",)),
        "operator_abort": Expect("flock", ("abort",), ("landed",)),
        "operator_abort_twice": Expect("flock", ("abort", "estop"), ("estop", "landed"), outcome="crashed"),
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


class TruthSpy(Observer):
    """The closest pair and the worst fence excursion over every tick, in ground truth."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, on_tick: Callable[[TickRecord], None] | None = None) -> None:
        self.lo, self.hi = lo, hi
        self.on_tick_cb = on_tick
        self.min_pair = math.inf  # pairs with at least one drone in flight (above FLIGHT_Z)
        self.min_pair_t = math.nan  # mission time of min_pair (NaN: after the run, while settling)
        self.min_ground_pair = math.inf  # both below FLIGHT_Z: landing, touchdown, on the ground
        self.max_excursion = 0.0
        self.ticks = 0
        self.fall_speed: np.ndarray | None = None  # per drone, the fastest true descent seen (m/s)
        self._hist: deque[tuple[float, np.ndarray]] = deque()

    def on_tick(self, rec: TickRecord) -> None:
        if rec.truth is not None:
            self.see(rec.truth, rec.truth_t if rec.truth_t == rec.truth_t else rec.t)
        if self.on_tick_cb is not None:
            self.on_tick_cb(rec)

    def see(self, p: np.ndarray, t: float = math.nan) -> None:
        self.ticks += 1
        if self.fall_speed is None:
            self.fall_speed = np.zeros(len(p))
        if t == t:  # the descent over FALL_BASE_S, above the touchdown snap (the mock's last 5 cm are at once)
            self._hist.append((t, np.maximum(p[:, 2], SNAP_Z)))
            while len(self._hist) > 2 and t - self._hist[1][0] >= FALL_BASE_S:
                self._hist.popleft()
            t0, z0 = self._hist[0]
            if t - t0 >= FALL_BASE_S:
                np.maximum(self.fall_speed, (z0 - self._hist[-1][1]) / (t - t0), out=self.fall_speed)
        d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
        d[np.diag_indices(len(p))] = np.inf
        air = p[:, 2] > FLIGHT_Z
        both_down = ~air[:, None] & ~air[None, :]
        self.min_ground_pair = min(self.min_ground_pair, float(np.where(both_down, d, np.inf).min()))
        m = float(np.where(both_down, np.inf, d).min()) if len(p) > 1 else math.inf
        if m < self.min_pair:
            self.min_pair, self.min_pair_t = m, t
        out = np.maximum(self.lo - p, p - self.hi).max()
        self.max_excursion = max(self.max_excursion, float(out), 0.0)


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
    fall_speed: list[float] = field(default_factory=list)  # per drone, its fastest true descent (m/s)
    crashes: list[int] = field(default_factory=list)  # per drone, hard ground contacts in truth (> 0.5 m/s)
    problems: list[str] = field(default_factory=list)

    def fell(self) -> list[int]:
        """Drones that fell in truth: a descent faster than FALL_SPEED, or a hard ground contact (a drone cut
        low reaches the ground before its fall is that fast)."""
        return [i for i, v in enumerate(self.fall_speed) if v > FALL_SPEED or (self.crashes and self.crashes[i])]

    @property
    def ok(self) -> bool:
        return not self.problems

    def event_kinds(self) -> list[str]:
        return sorted({e["kind"] for e in self.events})


@dataclass(frozen=True)
class Case:
    """What one case promises: its scope, each faulty drone's rule, and the events that must show."""

    scope: str  # flock | drone | none, the widest of its faults
    faulty: dict[int, Expect]  # drone index -> the rule of the fault that hit it
    events: tuple[str, ...]


def case(kind: str, ph: Phase, ids: list[str], watchdog: bool = True) -> Case:
    """The promises of `kind` ("a" or "a+b") in phase `ph` (see `COMBOS`)."""
    parts = [(k, ph.drone if n == 0 else ph.second) for n, k in enumerate(kind.split("+"))]
    idle = Expect("none", (), ("landed",))  # a controller fault while no controller runs changes nothing
    rules = [(idle if k in CONTROLLER_KINDS and not ph.controller else expect(k, watchdog), ids.index(d))
             for k, d in parts]
    faulty: dict[int, Expect] = {}
    for e, _ in rules:  # a flock-wide fault hits every drone; a drone's own fault refines its rule
        if e.scope == "flock":
            faulty.update({i: e for i in range(len(ids)) if i not in faulty})
    for e, i in rules:
        if e.scope != "flock":
            faulty[i] = e
    scope = next((s for s in ("flock", "drone", "none") if any(e.scope == s for e, _ in rules)), "none")
    events = tuple(w for e, _ in rules if e.scope == "flock" or ph.events for w in e.events)
    return Case(scope, faulty, events)


def run_case(kind: str, phase: str, seed: int, *, wrap: Callable[[Controller], Controller] | None = None,
             overrides: dict[str, Any] | None = None) -> CaseResult:
    """Fly `phase` with `kind` ("a" or "a+b") injected and judge it; `wrap(controller)` may wrap the run's
    controller."""
    from cfflock.flight.control import mission_controller
    from cfflock.flight.session import RunOptions, wire
    from cfflock.mission import FaultSpec, load_mission
    from cfflock.sim.fleet import DroneMode

    ph = PHASES[phase]
    mission = load_mission(ph.mission, drones=ph.drones, seed=seed,
                           overrides={"timeline": ph.timeline, **(overrides or {})})
    kinds = kind.split("+")
    drones = [ph.drone, ph.second]
    specs = [FaultSpec(**f) for n, k in enumerate(kinds) for f in fault_specs(k, ph.t, drones[n])]
    ids = [d.id for d in mission.drones]
    promise = case(kind, ph, ids, mission.spec.safety.watchdog)
    controller = mission_controller(mission)
    for n, k in enumerate(kinds):
        if k == "nonfinite_controller":
            controller = nan_controller(controller, ids.index(drones[n]), ph.t, ph.t + 2.0)
    if wrap is not None:
        controller = wrap(controller)
    abort = next((k for k in kinds if k.startswith("operator_abort")), "")
    presses = {"operator_abort": (ph.t,), "operator_abort_twice": (ph.t, ph.t + 1.0)}.get(abort, ())

    def operator(rec: TickRecord) -> None:  # Ctrl-C at the phase's fault time (and again 1 s later)
        if len(presses) > run.loop.abort_requested and rec.t >= presses[run.loop.abort_requested]:
            run.loop.request_abort()

    spy = TruthSpy(mission.fence_min, mission.fence_max, operator)
    run = wire(mission, RunOptions(mode="sim", log_dir=None, faults=specs, controller=controller, observers=[spy]))
    res = run.loop.run()
    settle(run, spy)
    modes = [DroneMode(int(m)).name for m in run.radio.fleet.mode]
    out = CaseResult(kind, phase, seed, res.outcome, res.reason, spy.min_pair, spy.min_ground_pair, spy.max_excursion,
                     res.final_states, modes, res.events, sorted(promise.faulty), mission.r_drone,
                     mission.spec.geofence.outside_tolerance, spy.fall_speed.tolist(),
                     run.radio.fleet.crashes.tolist())
    out.problems = check(out, promise, ids)
    return out


def settle(run: Any, spy: TruthSpy) -> None:
    """Let SETTLE_S of simulated time pass after the run, the ground station still keeping landed drones
    alive, so commands still in flight (the second abort's e-stops) and falls end before truth is judged."""
    loop, radio = run.loop, run.radio
    period = 1.0 / loop.m.rate_hz
    for _ in range(int(SETTLE_S / period)):
        run.clock.advance(period)
        for i in range(loop.n):
            if loop.fleet.state[i] == LANDED or (loop.fleet.state[i] == GROUND and loop.fleet.flown[i]):
                radio.keepalive(i)
        radio.poll()
        spy.see(radio.truth(), run.clock.now() - loop.t_start)


def nan_controller(inner: Controller, i: int, t0: float, t1: float) -> Controller:
    """`inner`, but NaN for drone `i` during [t0, t1)."""

    def nan_batch(t: float, idx: np.ndarray, views: np.ndarray, target: np.ndarray,
                  obstacles: np.ndarray) -> np.ndarray:
        out = inner(t, idx, views, target, obstacles)
        if t0 <= t < t1:
            out[idx == i] = np.nan
        return out

    return nan_batch


def check(r: CaseResult, c: Case, ids: list[str]) -> list[str]:
    """Every promise of the safety layer that this run broke (empty: the run proves the rule)."""
    bad = []
    # ground truth, whatever the faults
    if r.min_pair < 2 * r.r_drone:
        bad.append(f"drones {r.min_pair:.3f} m apart in ground truth (< 2 r_drone = {2 * r.r_drone} m)")
    if r.max_excursion > FENCE_LIMIT_M:
        bad.append(f"a drone {r.max_excursion:.2f} m outside the fence (limit {FENCE_LIMIT_M} m)")
    for i, m in enumerate(r.truth_modes):
        if m not in ("LANDED", "LOCKED") and not (i in c.faulty and c.faulty[i].hovers and m == "HL"):
            bad.append(f"{ids[i]} ends {m} in ground truth")
    named = {ev["drone"] for ev in r.events}
    for i, s in enumerate(r.final_states):
        if s != "landed" and ids[i] not in named:
            bad.append(f"{ids[i]} ends {s} without an event naming it")
    # the faults' own promises
    kinds = {ev["kind"] for ev in r.events}
    for want in dict.fromkeys(c.events):
        if want not in kinds:
            bad.append(f"no {want!r} safety event (got {sorted(kinds)})")
    for i, e in c.faulty.items():
        if r.final_states[i] not in e.faulty_final:
            bad.append(f"{ids[i]} ends {r.final_states[i]}, expected one of {e.faulty_final}")
        if e.locked and r.truth_modes[i] != "LOCKED":
            bad.append(f"{ids[i]} is {r.truth_modes[i]}, expected LOCKED (stopped by its firmware)")
    others = [i for i in range(len(ids)) if i not in c.faulty]
    for i in others:
        if r.final_states[i] != "landed" or r.truth_modes[i] != "LANDED":
            bad.append(f"{ids[i]} (not faulty) ends {r.final_states[i]} / {r.truth_modes[i]}")
    # the verdict against truth: a fall is never completed nor aborted, and a crash is never claimed without one
    fell = [ids[i] for i in r.fell()]
    if fell and r.outcome not in ("crashed", "lost"):
        bad.append(f"{', '.join(fell)} fell in ground truth, the verdict says {r.outcome}")
    if r.outcome == "crashed" and not any(m == "LOCKED" for m in r.truth_modes):
        bad.append("the verdict says crashed, but no drone was stopped in ground truth")
    # drones their firmware stopped (a fall, or a lock after a dead link): each one's fate is its fault's
    stopped = sorted({i for i in range(len(ids)) if r.truth_modes[i] == "LOCKED"} | set(r.fell()))
    own = bool(stopped) and all(i in c.faulty and c.faulty[i].locked for i in stopped)
    if c.scope == "flock":
        want = max((e.outcome for e in c.faulty.values() if e.scope == "flock"), key=OUTCOME_ORDER.index,
                   default="aborted")
        if r.outcome != want and not (want == "aborted" and r.outcome in ("crashed", "lost") and own):
            bad.append(f"outcome {r.outcome}, expected {want} (flock-wide landing)")
        return bad
    flock_wide = [ev for ev in r.events if ev["drone"] is None and ev["action"] in ("land", "land_all")]
    if flock_wide:
        bad.append(f"flock landed early: {flock_wide[0]['reason']}")
    early = [ev for ev in r.events if ev["action"] == "land" and ev["drone"] in [ids[i] for i in others]]
    if early:
        bad.append(f"a healthy drone was landed: {early[0]}")
    # completed, unless a faulty drone fell or was lost (its own dead-man switch): then crashed / lost for it alone
    down = [i for i, s in enumerate(r.final_states) if s in ("estop", "lost")]
    if r.outcome != "completed" and not (down and all(i in c.faulty for i in down)):
        bad.append(f"outcome {r.outcome} ({r.reason}), expected completed")
    if c.scope == "none" and any(ev["action"] == "land" for ev in r.events):
        bad.append("a drone was landed although the rule is to ride the fault out")
    return bad
