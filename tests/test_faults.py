"""Every fault kind, in hover, in transit, passing obstacles, during the take-off and during the landing, and
pairs of faults at once, judged on ground truth: each case on one seed here (the seeds only redraw the noise of
the same case); `python scripts/fault_matrix.py` flies the whole matrix on 3 seeds and writes docs/safety.md.

The scenarios and the promises live in cfflock.lab.matrix (shared with scripts/fault_matrix.py, which
writes the table in docs/safety.md): no pair of flying drones closer than 2 r_drone, no drone beyond the
fence tolerance, every drone on the ground at the end (LOCKED only where an emergency stop is the rule),
the right safety event, and the other drones fly on or land as the rule says.
"""

from __future__ import annotations

import numpy as np
import pytest

from cfflock.flight.session import RunOptions, run_mission, wire
from cfflock.lab import matrix as M
from cfflock.mission import load_mission
from cfflock.sim.faults import FAULT_KINDS, parse_fault_option

KINDS = M.FAULT_KINDS + M.EXTRA_KINDS + ("none",)


def _case(kind: str, phase: str, seed: int):
    r = M.run_case(kind, phase, seed)
    assert r.ok, f"{kind} in {phase}, seed {seed}: " + "; ".join(r.problems)
    return r


#: one seed per case, a different one per phase (the full matrix: scripts/fault_matrix.py, seeds 0-2)
SEED = {"hover": 0, "transit": 1, "obstacles": 2, "takeoff": 1, "landing": 0}


@pytest.mark.parametrize("phase", ["hover", "transit"])
@pytest.mark.parametrize("kind", KINDS)
def test_fault_hover9(kind, phase):
    _case(kind, phase, SEED[phase])


@pytest.mark.parametrize("kind", KINDS)
def test_fault_passing_obstacles(kind):
    _case(kind, "obstacles", SEED["obstacles"])


@pytest.mark.parametrize("phase", ["takeoff", "landing"])
@pytest.mark.parametrize("kind", KINDS)
def test_fault_during_takeoff_and_landing(kind, phase):
    _case(kind, phase, SEED[phase])


@pytest.mark.parametrize("phase", M.COMBO_PHASES)
@pytest.mark.parametrize("kind", M.COMBOS)
def test_two_faults_at_once(kind, phase):
    r = _case(kind, phase, (SEED[phase] + 1) % 3)
    assert len(r.faulty) >= 2  # both faults hit a drone (or the whole flock)


def test_a_case_judges_ground_truth_whatever_the_fault():
    """The promises every case keeps, checked on a made-up run that breaks each of them."""
    ids = [f"cf0{i}" for i in range(1, 10)]
    c = M.case("none", M.PHASES["hover"], ids)
    states, modes = ["landed"] * 9, ["LANDED"] * 9
    states[1], modes[1] = "lost", "STREAM"
    falls = [0.0] * 9
    falls[1] = 4.4  # cf02 fell at 4.4 m/s in truth (issue 20's first row)
    r = M.CaseResult("none", "hover", 0, "completed", "", 0.13, 0.5, 0.11, states, modes, [], [], 0.07, 0.3, falls)
    problems = " | ".join(M.check(r, c, ids))
    for words in ("0.130 m apart", "0.11 m outside the fence", "cf02 ends STREAM in ground truth",
                  "cf02 ends lost without an event naming it", "cf02 (not faulty) ends lost",
                  "cf02 fell in ground truth, the verdict says completed"):
        assert words in problems, problems
    # and a crash the truth does not show is a broken promise too
    r = M.CaseResult("none", "hover", 0, "crashed", "", 0.5, 0.5, 0.0, ["landed"] * 9, ["LANDED"] * 9, [], [], 0.07,
                     0.3, [0.0] * 9)
    assert "the verdict says crashed, but no drone was stopped in ground truth" in " | ".join(M.check(r, c, ids))


def test_every_injector_kind_is_covered():
    assert set(FAULT_KINDS) <= set(KINDS)
    for k in FAULT_KINDS:
        M.expect(k)


def test_dead_man_switch_stops_drones_when_the_ground_station_hangs():
    r = _case("dead_man", "obstacles", 0)  # paper_obs3 arms the watchdog, as the published grid was flown
    assert r.truth_modes == ["LOCKED"] * 4  # the firmware stopped them: no keep-alive for 3 s
    assert not any(e["kind"] == "estop" for e in r.events)  # ...not the ground station
    assert r.outcome == "crashed"  # and the verdict says so


def test_without_the_dead_man_a_hung_ground_station_leaves_the_flock_holding():
    r = _case("dead_man", "hover", 0)  # hover9: go_to moves, no watchdog (issue 20, item 10)
    assert r.truth_modes == ["LANDED"] * 9 and r.outcome == "aborted" and r.ok, r.problems
    assert max(r.fall_speed) < M.FALL_SPEED and not any(r.crashes)


def test_operator_abort_once_lands_twice_estops():
    once = _case("operator_abort", "transit", 0)
    assert set(once.truth_modes) == {"LANDED"} and once.reason == "operator abort"
    twice = _case("operator_abort_twice", "transit", 0)
    assert set(twice.truth_modes) == {"LOCKED"}
    assert [e["action"] for e in twice.events].count("emergency_stop") >= 1


def test_controller_exception_lands_all():
    r = _case("controller_exception", "hover", 0)
    assert r.outcome == "aborted" and "InjectedFault" in r.reason
    assert any(e["kind"] == "exception" and e["drone"] is None for e in r.events)


def test_nonfinite_controller_output_is_held():
    r = _case("nonfinite_controller", "hover", 1)
    held = [e for e in r.events if e["kind"] == "setpoint"]
    assert held and all(e["drone"] == M.PHASES["hover"].drone for e in held)
    assert r.outcome == "completed" and set(r.truth_modes) == {"LANDED"}


def test_lost_drone_becomes_a_cylinder_for_the_others():
    base = len(load_mission(M.HOVER9).obstacles)
    seen = []

    def counting(inner):  # the controller sees the mission's obstacles plus one cylinder per lost drone
        def controller(t, idx, views, target, obstacles):
            seen.append(len(obstacles) - base)
            return inner(t, idx, views, target, obstacles)

        return controller

    r = M.run_case("link_drop", "hover", 0, wrap=counting)
    assert r.ok and max(seen) == 1 and seen[0] == 0


def test_battery_sag_reads_lower():
    # regression: the injector used to set a negative offset, so a sag read as a higher voltage
    m = load_mission(M.HOVER9)
    run = wire(m, RunOptions(log_dir=None, faults=[parse_fault_option("battery_sag@0:cf01:magnitude=0.5")]))
    run.injector.on_start(0.0)
    run.radio.open(1.0)
    run.radio.poll()
    v = run.radio.fleet.vbats()
    assert v[0] == pytest.approx(v[1] - 0.5)


def test_cli_fault_option_runs_through_run_mission():
    m = load_mission(M.HOVER9, overrides={"timeline": M.HOVER9_TIMELINE})
    fault = parse_fault_option("nonfinite_estimate@8:cf03:duration=1")
    res = run_mission(m, RunOptions(mode="sim", log_dir=None, faults=[fault]))
    assert res.outcome == "completed"
    assert any(e["kind"] == "estimate" and e["drone"] == "cf03" for e in res.events)
    assert np.all(np.array(res.final_states) == "landed")
