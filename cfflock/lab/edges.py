"""The take-off-window and pause matrix (issue 20): short link faults in the first seconds of a flight, and the
ground station's own pauses in every phase, judged on ground truth.

Why apart from `cfflock.lab.matrix`: that matrix injects each fault once per phase, long and well after the
take-off; a flight could still end with drones that fell while the verdict said `completed`, from a 0.4 s
link gap in the first second, or a 1 s pause of a loaded ground station. Here each of `KINDS` starts at every
time of `STARTS` for every duration of `DURATIONS`, on hover9 and on a 15-drone paper flock, and `loop_stall`
freezes the ground station in every phase. The promise, in truth (`check`):

* no drone falls (its true height never drops faster than 2.5 m/s, no hard ground contact);
* every healthy drone lands; a faulty one lands or is reported with its fate, and an event names it;
* the verdict agrees with truth (a fall is never `completed` nor `aborted`);
* the closest true airborne pair stays at or above 2 r_drone (0.14 m), no fence excursion over 0.1 m.

`STREAMED` flies hover9 as it flew before (streamed set-points, the 1 s dead-man switch): there drones do
fall, and the promise is only that the verdict tells the truth about each one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from cfflock.lab.matrix import FALL_SPEED, FENCE_LIMIT_M, HOVER9, ROOT, SETTLE_S, TruthSpy, settle

KINDS = ("silent_link", "link_drop", "latency_spike", "packet_loss")
STARTS = (0.0, 0.1, 0.3, 0.5, 0.8, 1.0, 1.5)
DURATIONS = (0.2, 0.4, 0.6, 0.8, 1.0)
#: the CI slice (tests/test_edges.py): the earliest, a middle and a late start, a short and the longest gap
CI_STARTS, CI_DURATIONS = (0.0, 0.3, 0.8), (0.4, 1.0)
#: ground-station pauses (loop_stall, seconds) and the phase each starts in
STALLS = (0.25, 0.6, 1.0, 3.0)
STALL_PHASES = {"takeoff": 0.5, "climb": 1.5, "hover": 6.0, "landing": 9.0}
OBS11 = ROOT / "missions" / "paper_obs11.yaml"
#: the lab's flight (HL go_to moves, no dead-man: the missions' default), and the one before issue 20
LAB = {"radio.setpoints": "go_to", "radio.go_to_s": 0.25, "safety.watchdog": False}
STREAMED = {"radio.setpoints": "stream", "safety.watchdog": True}


@dataclass(frozen=True)
class Flight:
    mission: Any
    drones: int | None
    timeline: list[dict[str, Any]]
    drone: str  # the drone a link fault hits


FLIGHTS = {
    "hover9": Flight(HOVER9, None, [
        {"t": 0.0, "action": "takeoff", "height": 1.2, "duration": 3.0},
        {"t": 4.0, "action": "enable_controller"},
        {"t": 4.0, "action": "set_target", "target": [0.0, 0.0, 1.4]},
        {"t": 8.5, "action": "land", "duration": 3.0}], "cf05"),
    "obs11-15": Flight(OBS11, 15, [
        {"t": 0.0, "action": "takeoff", "height": 2.0, "duration": 4.0},
        {"t": 5.0, "action": "enable_controller"},
        {"t": 5.0, "action": "set_target", "target": [0.0, 0.0, 2.0]},
        {"t": 9.0, "action": "land", "duration": 4.0}], "cf07"),
}


@dataclass
class EdgeResult:
    flight: str
    kind: str
    t: float
    duration: float
    config: str  # lab | streamed
    outcome: str
    reason: str
    final_states: list[str]
    truth_modes: list[str]
    fates: list[dict[str, Any]]
    events: list[dict[str, Any]]
    faulty: list[int]
    min_pair: float
    max_excursion: float
    fall_speed: list[float]
    crashes: list[int]
    problems: list[str] = field(default_factory=list)

    def fell(self) -> list[int]:
        return [i for i, v in enumerate(self.fall_speed) if v > FALL_SPEED or self.crashes[i]]

    @property
    def ok(self) -> bool:
        return not self.problems


def cases(full: bool = True) -> list[tuple[str, str, float, float, str]]:
    """(flight, kind, start, duration or stall, config) of the matrix, or of its CI slice."""
    starts, durs = (STARTS, DURATIONS) if full else (CI_STARTS, CI_DURATIONS)
    flights = tuple(FLIGHTS) if full else ("hover9",)
    out = [(f, k, t, d, "lab") for f in flights for k in KINDS for t in starts for d in durs]
    stalls = STALLS if full else (0.6, 3.0)
    out += [("hover9", "loop_stall", t, m, "lab") for t in STALL_PHASES.values() for m in stalls]
    out += [("hover9", k, t, d, "streamed") for k in ("silent_link", "link_drop") for t in starts[:2] for d in durs]
    return out


def run(flight: str, kind: str, t: float, duration: float, config: str = "lab", seed: int = 0) -> EdgeResult:
    """Fly one case and judge it (`check`)."""
    from cfflock.flight.session import RunOptions, wire
    from cfflock.mission import FaultSpec, load_mission
    from cfflock.sim.fleet import DroneMode

    fl = FLIGHTS[flight]
    conf = LAB if config == "lab" else STREAMED
    m = load_mission(fl.mission, drones=fl.drones, seed=seed,
                     overrides={"timeline": fl.timeline, **conf})
    if kind == "loop_stall":
        spec = FaultSpec(kind=kind, t=t, magnitude=duration)
    else:
        spec = FaultSpec(kind=kind, t=t, drone=fl.drone, duration=duration,
                         **({"magnitude": 0.6} if kind == "latency_spike" else {}))
    spy = TruthSpy(m.fence_min, m.fence_max)
    r = wire(m, RunOptions(mode="sim", log_dir=None, faults=[spec], observers=[spy]))
    res = r.loop.run()
    settle(r, spy)
    ids = [d.id for d in m.drones]
    faulty = list(range(len(ids))) if kind == "loop_stall" else [ids.index(fl.drone)]
    out = EdgeResult(flight, kind, t, duration, config, res.outcome, res.reason, res.final_states,
                     [DroneMode(int(x)).name for x in r.radio.fleet.mode], res.fates, res.events, faulty,
                     spy.min_pair, spy.max_excursion, spy.fall_speed.tolist(), r.radio.fleet.crashes.tolist())
    out.problems = check(out, ids, 2 * m.r_drone)
    return out


def check(r: EdgeResult, ids: list[str], min_pair: float) -> list[str]:
    """Every promise (module docstring) this run broke; the streamed configuration promises a true verdict only."""
    bad = []
    fell = r.fell()
    if fell and r.config == "lab":
        bad.append(f"{', '.join(ids[i] for i in fell)} fell in ground truth")
    if fell and r.outcome not in ("crashed", "lost"):
        bad.append(f"{', '.join(ids[i] for i in fell)} fell, the verdict says {r.outcome}")
    for i in fell:
        if r.fates[i]["fate"] not in ("fell", "unknown"):
            bad.append(f"{ids[i]} fell, its fate says {r.fates[i]['fate']}")
    if r.outcome == "crashed" and not fell:
        bad.append("the verdict says crashed, but no drone fell in ground truth")
    if r.min_pair < min_pair:
        bad.append(f"true airborne pair {r.min_pair:.3f} m (< {min_pair} m)")
    if r.max_excursion > FENCE_LIMIT_M:
        bad.append(f"a drone {r.max_excursion:.2f} m outside the fence")
    named = {e["drone"] for e in r.events}
    for i, name in enumerate(ids):
        landed = r.final_states[i] == "landed" and r.truth_modes[i] == "LANDED"
        if i not in r.faulty and not landed:
            bad.append(f"{name} (healthy) ends {r.final_states[i]} / {r.truth_modes[i]}")
        if r.final_states[i] != "landed" and name not in named:
            bad.append(f"{name} ends {r.final_states[i]} without an event naming it")
        if r.final_states[i] == "landed" and r.truth_modes[i] != "LANDED":
            bad.append(f"{name} is called landed, truth says {r.truth_modes[i]}")
    return bad


def summary(results: list[EdgeResult]) -> dict[str, Any]:
    """The figures docs/safety.md gives."""
    lab = [r for r in results if r.config == "lab"]
    return {"runs": len(results), "lab_runs": len(lab), "broken": sum(not r.ok for r in results),
            "lab_falls": sum(len(r.fell()) for r in lab),
            "streamed_falls": sum(len(r.fell()) for r in results if r.config == "streamed"),
            "min_pair_m": min((r.min_pair for r in results), default=math.inf),
            "max_excursion_m": max((r.max_excursion for r in results), default=0.0),
            "settle_s": SETTLE_S}
