"""The flight loop's public seams: observers, the controller, the tick's named steps, faults that wrap, the LLC.

Every test flies a short hover9 (take-off, flocking on two targets, land: about 8 s simulated, 0.2 s wall).
The controller comes on at 2.0 s, 0.5 s after the take-off's duration: a drone joins the flock once its
take-off is confirmed near the commanded height, and at 20 Hz with the LLC's 1 m/s climb that takes ~1.8 s.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cfflock.errors import UsageError
from cfflock.flight.control import mission_controller
from cfflock.flight.observers import Observer
from cfflock.flight.session import RunOptions, run_mission, wire
from cfflock.lab.matrix import HOVER9
from cfflock.mission import load_mission
from cfflock.sim.faults import parse_fault_option
from cfflock.sim.llc import LLC_MODELS

TIMELINE = [
    {"t": 0.0, "action": "takeoff", "height": 1.2, "duration": 1.5},
    {"t": 2.0, "action": "enable_controller"},
    {"t": 2.0, "action": "set_target", "target": [0.0, 0.0, 1.4]},
    {"t": 2.7, "action": "set_target", "target": [0.3, 0.0, 1.4]},
    {"t": 3.5, "action": "land", "duration": 1.5},
]
STEPS = ["ingest", "states", "timeline", "operator", "safety", "control", "landings", "holds", "keepalive", "measure"]


@pytest.fixture
def mission():
    return load_mission(HOVER9, overrides={"timeline": TIMELINE, "metrics_window": [2.0, 3.5]})


class Tape(Observer):
    """Keeps a copy of what each tick's record said."""

    def __init__(self) -> None:
        self.starts: list[float] = []
        self.rows: list[dict] = []

    def on_start(self, t_start: float) -> None:
        self.starts.append(t_start)

    def on_tick(self, rec) -> None:
        self.rows.append({"tick": rec.tick, "t": rec.t, "phase": rec.phase, "states": rec.states,
                          "metrics": dict(rec.metrics), "raw": rec.raw.copy(), "members": rec.members.copy(),
                          "truth": rec.truth.copy(), "n_est": len(rec.estimates), "step_s": rec.step_s,
                          "lag": rec.lag, "missed": rec.missed})


def test_observers_receive_every_ticks_record(mission):
    tape = Tape()
    res = run_mission(mission, RunOptions(log_dir=None, observers=[tape]))
    assert res.outcome == "completed", res.reason
    assert len(tape.starts) == 1 and tape.starts[0] > 0  # after preflight, on the loop's clock
    rows = tape.rows
    assert [r["tick"] for r in rows] == list(range(1, res.ticks + 1))
    np.testing.assert_allclose(np.diff([r["t"] for r in rows]), 1 / mission.rate_hz, atol=1e-9)
    assert rows[-1]["t"] == res.mission_time and list(rows[-1]["states"]) == res.final_states
    assert [rows[k]["phase"] for k in (0, 39, 40, 69, 70)] == ["takeoff", "takeoff", "flock", "flock", "land"]
    assert sum(r["n_est"] for r in rows) >= 9 * 20 * 7  # 20 Hz per drone for most of the ~8 s
    # the run's verdict numbers are the observed window's: worst values and violation counts
    win = [r["metrics"] for r in rows if r["metrics"]["in_window"]]
    assert len(win) == 30  # 20 Hz from 2.0 s until the land event at 3.5 s queues the flock
    assert res.worst["dist_min"] == min(m["dist_min"] for m in win)
    assert res.worst["comp_max"] == max(m["comp_max"] for m in win)
    assert res.violations["dist_thr"] == sum(m["dist_min"] < mission.thresholds.dist_thr for m in win) == 0
    # the metrics are the members' ground truth
    r = next(r for r in rows if r["metrics"]["in_window"])
    p = r["truth"][r["members"]]
    d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p)) * 1e9
    assert r["metrics"]["dist_min"] == pytest.approx(d.min(), abs=1e-12)


def test_an_injected_controller_is_called_and_its_output_flown(mission):
    calls = []
    inner = mission_controller(mission)

    def controller(t, idx, views, target, obstacles):
        calls.append((t, idx.tolist(), target.tolist()))
        return inner(t, idx, views, target, obstacles) + [0.0, 0.0, 0.001]  # 1 mm higher than SPC wants

    tape = Tape()
    res = run_mission(mission, RunOptions(log_dir=None, controller=controller, observers=[tape]))
    assert res.outcome == "completed", res.reason
    flocking = [r for r in tape.rows if r["members"].any()]
    assert len(calls) == len(flocking) == 30  # every flocking tick, 2.0 s .. 3.5 s (the land tick lands them)
    assert calls[0][0] == pytest.approx(2.0) and calls[0][1] == list(range(9)) and calls[0][2] == [0.0, 0.0, 1.4]
    assert calls[-1][2] == [0.3, 0.0, 1.4]
    ref = run_mission(mission, RunOptions(log_dir=None))
    assert res.worst["dist_min"] != ref.worst["dist_min"]  # the 1 mm changed the flight


def test_a_wrapped_controller_raising_lands_the_flock(mission):
    inner = mission_controller(mission)

    def flaky(t, idx, views, target, obstacles):
        if t >= 2.5:
            raise RuntimeError("lost the plot")
        return inner(t, idx, views, target, obstacles)

    tape = Tape()
    res = run_mission(mission, RunOptions(log_dir=None, controller=flaky, observers=[tape]))
    assert res.outcome == "aborted"
    assert res.reason == "exception: controller raised RuntimeError: lost the plot"
    assert res.final_states == ["landed"] * 9
    ev = [e for e in res.events if e["kind"] == "exception"]
    assert ev[0] == {"t": 2.5, "drone": None, "kind": "exception", "action": "land_all",
                     "reason": "controller raised RuntimeError: lost the plot"}
    after = [r for r in tape.rows if r["t"] >= 2.5]
    assert not any(r["members"].any() for r in after)  # nobody flocks after the failure


def test_the_tick_is_named_steps_and_times_them(mission):
    tape = Tape()
    run_mission(mission, RunOptions(log_dir=None, observers=[tape], time_steps=True))
    assert all(list(r["step_s"]) == STEPS for r in tape.rows)
    assert all(v >= 0.0 for r in tape.rows for v in r["step_s"].values())
    untimed = Tape()
    run = wire(mission, RunOptions(log_dir=None, observers=[untimed]))
    assert [name for name, _ in run.loop.steps] == STEPS
    run.loop.run()
    assert untimed.rows[0]["step_s"] is None


def test_loop_stall_is_a_step_at_the_end_of_the_tick(mission):
    fault = parse_fault_option("loop_stall@3.0:magnitude=0.6")
    run = wire(mission, RunOptions(log_dir=None, faults=[fault]))
    assert [name for name, _ in run.loop.steps] == [*STEPS[:-1], "loop_stall", "measure"]
    tape = Tape()
    res = run_mission(mission, RunOptions(log_dir=None, faults=[fault], observers=[tape]))
    k = next(i for i, r in enumerate(tape.rows) if r["t"] >= 3.0)
    stalled, after = tape.rows[k], tape.rows[k + 1]
    assert stalled["t"] == pytest.approx(3.0) and stalled["missed"] == 0
    assert after["t"] == pytest.approx(3.6) and after["lag"] == pytest.approx(0.55)  # 0.6 s after the stalled tick
    assert after["missed"] == int(after["lag"] // (1 / mission.rate_hz)) >= 10  # the ticks it slept through
    assert res.outcome == "aborted" and res.reason.startswith("overrun: control loop stalled for 0.50 s")


def test_controller_exception_fault_wraps_the_controller(mission):
    calls = []
    inner = mission_controller(mission)

    def counting(t, idx, views, target, obstacles):
        calls.append(t)
        return inner(t, idx, views, target, obstacles)

    fault = parse_fault_option("controller_exception@2.5:duration=0.5")
    res = run_mission(mission, RunOptions(log_dir=None, faults=[fault], controller=counting))
    assert res.outcome == "aborted" and "InjectedFault: injected controller exception at t = 2.50 s" in res.reason
    assert calls and max(calls) < 2.5  # the fault raised before the controller it wraps ran
    assert res.final_states == ["landed"] * 9


def test_llc_model_replaces_the_missions_llc(mission):
    base = run_mission(mission, RunOptions(log_dir=None)).to_json()
    same = run_mission(mission, RunOptions(log_dir=None, llc_model=LLC_MODELS["A"])).to_json()
    soft = replace(LLC_MODELS["A"], zeta_xy=0.35)
    other = run_mission(mission, RunOptions(log_dir=None, llc_model=soft)).to_json()
    for d in (base, same, other):
        d.pop("wall_time_s")
        d.pop("realtime_factor")
    assert same == base
    assert other["min_dist_min"] != base["min_dist_min"]


@pytest.mark.parametrize("spec, words", [
    ("meteor@3", "unknown kind 'meteor'"),
    ("link_drop@soon", "expected kind@t[:drone][:key=value,...]"),
    ("link_drop@2:cf01:size=3", "unknown key 'size'"),
    ("packet_loss@2:rate=2", "rate"),
    ("link_drop@-1", "t"),
])
def test_fault_option_mistakes_are_one_line_usage_errors(spec, words):
    with pytest.raises(UsageError) as e:
        parse_fault_option(spec)
    assert words in str(e.value) and "\n" not in str(e.value) and str(e.value).startswith(f"--fault {spec!r}")


def test_fault_option_fields():
    f = parse_fault_option("latency_spike@20:cf05:magnitude=0.3,duration=3")
    assert (f.kind, f.t, f.drone, f.magnitude, f.duration, f.rate) == ("latency_spike", 20.0, "cf05", 0.3, 3.0, None)


class Broken(Observer):
    """An observer that raises from 2.5 s on, as a dashboard does on a terminal that closed (SIGHUP)."""

    def __init__(self) -> None:
        self.calls = 0

    def on_tick(self, rec) -> None:
        self.calls += 1
        if rec.t >= 2.5:
            raise OSError(5, "Input/output error")


def test_an_observer_that_raises_is_dropped_and_the_flight_goes_on(mission):
    broken, tape = Broken(), Tape()
    run = wire(mission, RunOptions(log_dir=None, observers=[broken, tape]))
    res = run.loop.run()
    assert res.outcome == "completed" and res.final_states == ["landed"] * 9  # the landing was the queue's own
    assert not [e for e in res.events if e["kind"] == "exception"]
    assert broken.calls == 51  # 2.5 s at 20 Hz, then the tick it raised on; never called again
    assert len(tape.rows) == res.ticks  # the observers after it still saw every tick
    assert run.loop.observer_errors == ["Broken: OSError: [Errno 5] Input/output error"]
