"""Issue 20: the safety promises at the edges of time, judged on the mock's ground truth.

The take-off window and pause matrix's CI slice (cfflock.lab.edges; `python scripts/fault_matrix.py --edges`
flies it whole), the first row of the issue as it was reported, landings that never re-send a land after
touchdown, the ground station's own pauses, and the ways out of a failed loop.
"""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import pytest

from cfflock.flight.handover import LAND_COPIES
from cfflock.flight.observers import Observer
from cfflock.flight.session import RunOptions, wire
from cfflock.lab import edges as E
from cfflock.lab.matrix import FALL_SPEED, TruthSpy, settle
from cfflock.mission import load_mission
from cfflock.radio.base import LinkState
from cfflock.safety.layer import SafetyLayer, Snapshot
from cfflock.sim.faults import parse_fault_option
from cfflock.sim.fleet import DroneMode
from cfflock.vocab import FLOCK, TAKEOFF

ROOT = Path(__file__).resolve().parents[1]
HOVER9 = ROOT / "missions" / "hover9.yaml"


@pytest.mark.parametrize("case", E.cases(full=False), ids=lambda c: f"{c[0]}-{c[1]}@{c[2]}+{c[3]}-{c[4]}")
def test_takeoff_window_and_pause_matrix_slice(case):
    r = E.run(*case)
    assert r.ok, (r.problems, r.reason)
    if r.config == "lab":
        assert not r.fell() and all(v <= FALL_SPEED for v in r.fall_speed)


def _fly(mission, *faults: str, **overrides):
    spy = TruthSpy(mission.fence_min, mission.fence_max)
    run = wire(mission, RunOptions(mode="sim", log_dir=None, observers=[spy],
                                   faults=[parse_fault_option(f) for f in faults]))
    res = run.loop.run()
    settle(run, spy)
    return res, spy, run, [DroneMode(int(m)).name for m in run.radio.fleet.mode]


@pytest.mark.parametrize("config", ["lab", "streamed"])
def test_the_issues_first_row_no_drone_is_called_landed_while_it_climbs(config):
    """`silent_link@0:cf02:duration=0.4`: cf02 was marked lost, then `landed` while it climbed, streamed a hold
    that pre-empted its take-off, and fell from 1.21 m at 4.4 m/s while the verdict said completed."""
    conf = E.LAB if config == "lab" else E.STREAMED
    m = load_mission(HOVER9, overrides={"timeline": E.FLIGHTS["hover9"].timeline, **conf})
    landed_in_air = []

    class Watch(Observer):
        def on_tick(self, rec):
            for i, s in enumerate(rec.states):
                if s == "landed" and rec.truth[i, 2] > 0.1:
                    landed_in_air.append((rec.t, i, float(rec.truth[i, 2])))

    spy = TruthSpy(m.fence_min, m.fence_max)
    run = wire(m, RunOptions(mode="sim", log_dir=None, observers=[spy, Watch()],
                             faults=[parse_fault_option("silent_link@0:cf02:duration=0.4")]))
    res = run.loop.run()
    settle(run, spy)
    assert landed_in_air == []
    assert spy.fall_speed.max() <= FALL_SPEED and run.radio.fleet.crashes.sum() == 0
    assert [DroneMode(int(x)).name for x in run.radio.fleet.mode] == ["LANDED"] * 9
    # its take-off command was lost in the gap: it never left the ground, and the verdict says so
    assert res.outcome == "completed" and "cf02 did not take off" in res.reason, res.reason
    assert res.fates[1]["fate"] == "did not take off"


@pytest.mark.parametrize("config", ["lab", "streamed"])
def test_a_landing_sends_its_land_once_and_never_again_after_touchdown(config):
    """The firmware keeps the flying bit 2 s after touchdown while bit 8 clears; a landing judged on that bit
    alone re-sent notify + land up to 3 times to drones on the floor."""
    conf = E.LAB if config == "lab" else E.STREAMED
    m = load_mission(HOVER9, overrides=conf)
    run = wire(m, RunOptions(mode="sim", log_dir=None))
    lands, on_floor = collections.Counter(), []
    land = run.radio.land

    def counted(i, h, d):
        lands[i] += 1
        if run.radio.fleet.mode[i] == DroneMode.LANDED and run.loop.fleet.land_t[i] < np.inf:
            on_floor.append((run.loop.journal.t, i))
        land(i, h, d)

    run.radio.land = counted
    res = run.loop.run()
    assert res.outcome == "completed" and res.final_states == ["landed"] * 9
    assert on_floor == []  # no land ever reaches a drone that has touched down
    # one handover per drone; LPS noise may have one handed over once more in mid-air (harmless: the planner
    # refuses a land while it lands), never more
    assert set(lands.values()) <= {LAND_COPIES, 2 * LAND_COPIES} and sum(lands.values()) <= 9 * LAND_COPIES + 6


def test_a_drone_silent_for_good_has_an_honest_fate_in_both_configurations():
    for conf, modes in ((E.STREAMED, "LOCKED"), (E.LAB, "HL")):
        m = load_mission(HOVER9, overrides={"timeline": E.FLIGHTS["hover9"].timeline, **conf})
        res, spy, run, truth = _fly(m, "silent_link@5:cf03")
        assert truth[2] == modes  # streamed: its dead-man dropped it; go_to: it still holds where it was
        assert res.outcome == "lost" and res.fates[2]["fate"] == "unknown", res.reason
        assert res.reason.startswith("fate unknown: cf03 (lost at 5."), res.reason
        assert "last known z" in res.reason and "no word since" in res.reason
        assert truth[:2] + truth[3:] == ["LANDED"] * 8


# ---------------------------------------------------------------------------------------- the loop's own pauses
def _layer():
    m = load_mission(HOVER9)
    s = SafetyLayer(m)
    s.t_offset = 100.0  # the flight's first tick on the loop's clock
    return m, s


def _snap(m, t, est_t):
    n = m.n
    return Snapshot(t=t, est=np.array([d.hover for d in m.drones]), est_t=np.full(n, est_t), vbat=np.full(n, 4.0),
                    sup=np.zeros(n, np.int64), states=[TAKEOFF] * n, links=[LinkState.UP] * n)


def test_silence_is_timed_from_the_first_tick_not_from_preflight():
    m, s = _layer()
    assert s.check(_snap(m, 0.0, 100.0 - 0.9)) == []  # estimates 0.9 s old at the first tick: not a silence
    assert s.check(_snap(m, 0.25, 100.0 - 0.9)) == []
    lost = s.check(_snap(m, 0.31, 100.0 - 0.9))  # but 0.31 s of silence since it is
    assert {a.drone for a in lost if a.kind == "lost"} == set(range(9))


def test_a_pause_of_the_loop_is_not_the_drones_silence_a_real_one_still_is():
    m, s = _layer()
    s.check(_snap(m, 1.0, 101.0))
    s.on_pause(101.0, 101.28)  # the ground station stalled 0.28 s (gc, a busy machine): nothing heard meanwhile
    assert s.check(_snap(m, 1.28, 101.0)) == []
    assert s.check(_snap(m, 1.30, 101.0)) == []  # 0.30 s since the packet, of which 0.28 s the loop's own
    lost = s.check(_snap(m, 1.59, 101.0))  # 0.31 s of the drones' own silence
    assert {a.drone for a in lost if a.kind == "lost"} == set(range(9))


def test_a_long_pause_counts_only_up_to_the_link_timeout():
    m, s = _layer()
    s.on_pause(101.0, 103.0)  # 2 s: the overrun rule's, and the drones may really have been silent
    lost = s.check(_snap(m, 3.0, 101.0))
    assert {a.drone for a in lost if a.kind == "lost"} == set(range(9))


# ---------------------------------------------------------------------------------------- ways out of a flight
def _failing_step(at: float, exc: BaseException):
    done = []

    def step(t):
        if t >= at and not done:
            done.append(t)
            raise exc

    return step


@pytest.mark.parametrize("exc, outcome, why", [
    (RuntimeError("a bug in a step"), "aborted", "flight loop exception: RuntimeError: a bug in a step"),
    (SystemExit(3), "aborted", "flight loop exception: SystemExit: 3"),
    (KeyboardInterrupt(), "aborted", "operator abort"),
])
def test_no_way_out_of_a_flight_cuts_motors_in_the_air(exc, outcome, why):
    m = load_mission(HOVER9, overrides={"timeline": E.FLIGHTS["hover9"].timeline})
    spy = TruthSpy(m.fence_min, m.fence_max)
    run = wire(m, RunOptions(mode="sim", log_dir=None, observers=[spy]))
    run.loop.steps.insert(-1, ("bug", _failing_step(6.0, exc)))
    res = run.loop.run()
    airborne_at_close = [i for i, z in enumerate(run.radio.truth()[:, 2]) if z > 0.05]
    run.radio.close()  # what run_mission does next: only now may links close
    settle(run, spy)
    assert airborne_at_close == []
    assert res.outcome == outcome and res.reason == why, res.reason
    assert [DroneMode(int(x)).name for x in run.radio.fleet.mode] == ["LANDED"] * 9
    assert spy.fall_speed.max() <= FALL_SPEED and res.final_states == ["landed"] * 9


def test_a_drone_still_in_the_air_at_the_end_is_stopped_on_purpose_and_said_so():
    m = load_mission(HOVER9, overrides={"timeline": E.FLIGHTS["hover9"].timeline})
    run = wire(m, RunOptions(mode="sim", log_dir=None))
    f = run.loop.fleet
    from cfflock.flight import ending

    f.state[4] = FLOCK  # as if its landing had timed out
    ending.stop_airborne(f)
    ev = run.loop.journal.events[-1]
    assert ev["kind"] == "estop" and ev["drone"] == "cf05" and "before its link is closed" in ev["reason"]


@pytest.mark.parametrize("sup, state, fate", [(0x31E, "landing", None), (0x244, "estop", "fell")])
def test_a_drone_judged_landed_but_seen_in_the_air_is_judged_again(sup, state, fate):
    """Defence in depth: packets that show a `landed` drone flying high (or locked there) are believed."""
    m = load_mission(HOVER9)
    run = wire(m, RunOptions(mode="sim", log_dir=None))
    f = run.loop.fleet
    f.t_start = 0.0
    f.state[3] = "landed"
    f.est[3] = f.est_smooth[3] = [0.0, 0.0, 1.2]
    f.est_t[3] = f.pkt_t[3] = 5.0
    f.sup[3] = sup
    run.loop.journal.t = 5.0
    f.update(5.0)
    assert f.state[3] == state
    assert f.fate[3] == fate
    assert run.loop.journal.events[-1]["drone"] == "cf04"
