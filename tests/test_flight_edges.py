"""Issue 12: every way a flight can end lands every healthy drone, tells the truth about each one, and keeps
them apart. Each test reproduces one line of the issue on the mock radio (simulated drones, ground truth).

Also the flight half of issue 11's take-off confirmation: a drone joins the flock only once its take-off is
confirmed (near the commanded height, supervisor flying); one that does not take off stays out and is
reported with the reason.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path

import numpy as np
import pytest

from cfflock.cli import main
from cfflock.clock import SimClock
from cfflock.flight.observers import Observer
from cfflock.flight.session import RunOptions, wire
from cfflock.lab.matrix import OBS3_TIMELINE, hover9_timeline
from cfflock.mission import load_mission
from cfflock.radio.base import HL_CMD_TAKEOFF2, HL_EBUSY
from cfflock.sim.faults import parse_fault_option
from cfflock.sim.fleet import DroneMode
from cfflock.sim.radio import MockRadio

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"
HOVER9 = MISSIONS / "hover9.yaml"
#: hover9 as it flew before issue 20: streamed set-points and the 1 s dead-man switch (cfflock.lab.edges)
STREAMED = {"radio.setpoints": "stream", "safety.watchdog": True}


def short9(land_at: float, move_at: float | None = None, **overrides) -> dict:
    """hover9 cut to the phase a test is about (cfflock.lab.matrix.hover9_timeline), with `overrides`."""
    return {"timeline": hover9_timeline(land_at, move_at), **overrides}


class Truth(Observer):
    """Independent of the loop's own FlightTruth: the closest pair with one drone above 0.3 m over every tick,
    the phases seen, and each drone's first tick as a flock member (with its estimate and supervisor bits)."""

    def __init__(self) -> None:
        self.pair = np.inf
        self.phases: list[str] = []
        self.joined: dict[int, tuple[float, float]] = {}  # drone -> (t, estimated z) of its first member tick

    def on_tick(self, rec) -> None:
        p = rec.truth
        air = p[:, 2] > 0.3
        d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p)) * 9.0
        d[~(air[:, None] | air[None, :])] = 9.0
        self.pair = min(self.pair, float(d.min()))
        if not self.phases or self.phases[-1] != rec.phase:
            self.phases.append(str(rec.phase))
        for i in np.flatnonzero(rec.members):
            self.joined.setdefault(int(i), (rec.t, float(rec.est[i, 2])))


def _fly(mission, *faults: str, radio=None, clock=None, observers=()):
    """Fly `mission` with `faults` (the injector on the run's own mock radio) or on `radio`; returns the
    result, the truth observer and the radio (its simulated drones are inspected after the run)."""
    spy = Truth()
    opts = RunOptions(mode="sim", log_dir=None, radio=radio, clock=clock, observers=[spy, *observers],
                      faults=[parse_fault_option(f) for f in faults])
    run = wire(mission, opts)
    res = run.loop.run()
    return res, spy, run.radio


def _modes(radio) -> list[str]:
    return [DroneMode(int(m)).name for m in radio.fleet.mode]


def _named(res) -> set[str]:
    return {e["drone"] for e in res.events if e["drone"]}


def _every_unlanded_drone_has_an_event(res, mission) -> None:
    ids = [d.id for d in mission.drones]
    missing = [ids[i] for i, s in enumerate(res.final_states) if s != "landed" and ids[i] not in _named(res)]
    assert missing == [], res.events


# ------------------------------------------------------------------------------------------ signals
@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_land_the_flock_like_the_first_ctrl_c(tmp_path, sig):
    from test_flight import fly_mock_until_flocking

    proc, logs = fly_mock_until_flocking(tmp_path)
    proc.send_signal(sig)
    proc.send_signal(sig)  # a second one never escalates to an emergency stop (only Ctrl-C twice does)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err  # aborted, not killed (-15 / -1)
    assert "Traceback" not in err
    assert not list(logs.glob("*.part"))
    (log,) = list(logs.glob("*.mcap"))
    from cfflock.log.reader import summarize

    s = summarize(log)
    name = signal.Signals(sig).name
    assert s["outcome"] == "aborted" and s["reason"] == f"operator abort ({name})" and s["log_complete"]
    assert [e["reason"] for e in s["events"] if e["kind"] == "abort" and e["drone"] is None] == [
        f"operator abort ({name})"]  # one flock-wide abort event, then each drone's landing in turn
    assert not [e for e in s["events"] if e["kind"] == "estop"]
    assert s["duration_s"] < 30.0


# ------------------------------------------------------------------------------------------ lost drones
@pytest.mark.parametrize("config, fate_in_truth", [("streamed", "LOCKED"), ("lab", "HL")])
def test_a_drone_lost_in_flight_never_holds_the_landing_queue(config, fate_in_truth):
    m = load_mission(HOVER9, overrides=short9(26.0, 20.0, **(STREAMED if config == "streamed" else {})))
    res, spy, radio = _fly(m, "silent_link@20:cf03")
    # streamed: cf03 fell at ~21.3 s (its dead-man switch); go_to (the lab's default): it holds where it was.
    # Before, cf04 waited above its last position until the landing timeout (45 s after the land)
    assert res.mission_time < 26.0 + 13.0, res.reason
    assert res.final_states == ["landed", "landed", "lost"] + ["landed"] * 6
    # silent both ways: the ground station cannot know what became of it, so its fate is unknown, not landed
    assert res.outcome == "lost" and res.reason.startswith("fate unknown: cf03 (lost at 20.3 s, last known z ")
    modes = _modes(radio)
    assert modes[2] == fate_in_truth and modes[:2] + modes[3:] == ["LANDED"] * 8
    assert any(e["drone"] == "cf03" and e["kind"] == "link" for e in res.events)
    assert spy.pair >= 2 * m.params.r_drone


@pytest.mark.slow
def test_a_drone_lost_while_the_flock_lands_never_holds_the_queue():
    m = load_mission(MISSIONS / "paper_obs3.yaml", drones=15, overrides={"timeline": OBS3_TIMELINE})
    res, spy, radio = _fly(m, "silent_link@16:cf07")  # silent for good: still lost when the flock lands at 19 s
    ids = [d.id for d in m.drones]
    assert res.final_states == ["lost" if i == "cf07" else "landed" for i in ids], res.reason
    assert [mo for i, mo in zip(ids, _modes(radio), strict=True) if i != "cf07"] == ["LANDED"] * 14
    assert spy.pair >= 2 * m.params.r_drone


def test_a_drone_whose_link_dies_while_it_lands_is_lost_and_reported():
    m = load_mission(HOVER9, overrides=short9(22.0, **STREAMED))
    res, _, radio = _fly(m, "link_drop@23:cf03:duration=2")  # landing started at 22 s; it falls from 0.6 m
    assert res.final_states[2] == "estop" and _modes(radio)[2] == "LOCKED"
    mine = [e for e in res.events if e["drone"] == "cf03"]
    assert [e["kind"] for e in mine] == ["link", "watchdog"], mine
    assert "fell" in mine[1]["reason"] and res.outcome == "crashed"
    _every_unlanded_drone_has_an_event(res, m)
    # without the dead-man (the lab's default) its HL land goes on on board, and it is heard again on the ground
    res, _, radio = _fly(load_mission(HOVER9, overrides=short9(22.0)), "link_drop@23:cf03:duration=2")
    assert res.final_states[2] == "landed" and _modes(radio)[2] == "LANDED" and res.outcome == "completed"
    assert [e["kind"] for e in res.events if e["drone"] == "cf03"][:1] == ["link"]


def test_every_drone_a_loop_stall_stops_has_an_event():
    m = load_mission(HOVER9, overrides=short9(14.0, **STREAMED))
    res, _, _ = _fly(m, "loop_stall@8")  # 1 s without keep-alives: the firmware stops several drones
    stopped = [i for i, s in enumerate(res.final_states) if s == "estop"]
    assert len(stopped) >= 2
    _every_unlanded_drone_has_an_event(res, m)
    assert all(any(e["drone"] == m.drones[i].id and e["kind"] == "watchdog" for e in res.events) for i in stopped)
    # the lab's default flies through the same pause: nobody is stopped, the overrun rule lands the flock
    res, _, radio = _fly(load_mission(HOVER9, overrides=short9(14.0)), "loop_stall@8")
    assert res.final_states == ["landed"] * 9 and _modes(radio) == ["LANDED"] * 9 and res.outcome == "aborted"


# ------------------------------------------------------------------------------------------ separation
@pytest.mark.slow
def test_an_aborted_takeoff_keeps_the_flocks_separation():
    m = load_mission(MISSIONS / "paper_obs3.yaml", drones=15)
    res, spy, _ = _fly(m, "loop_stall@1")  # was 0.122 m: cf06 side-stepped toward cf05 while cf05 came down
    assert res.outcome == "aborted" and res.final_states == ["landed"] * 15
    assert spy.pair >= m.thresholds.dist_thr
    assert res.flight["flight_min_pair_m"] == pytest.approx(spy.pair, abs=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [10, 14])
def test_dense_landings_keep_dist_thr(seed):
    """Two of the 66 `landing_check.py --wide` landings that came below dist_thr (0.138 and 0.160 m)."""
    m = load_mission(MISSIONS / "paper_obs3.yaml", drones=30, seed=seed)
    res, spy, _ = _fly(m)
    assert res.outcome == "completed" and res.final_states == ["landed"] * 30
    assert spy.pair >= m.thresholds.dist_thr


# ------------------------------------------------------------------------------------------ estimates
@pytest.mark.parametrize("seed", [4, 9])
def test_lps_noise_at_takeoff_is_no_fence_breach(seed):
    res, _, _ = _fly(load_mission(HOVER9, seed=seed, overrides=short9(8.0)))  # the take-off, then land
    assert res.outcome == "completed" and res.reason == "", res.reason  # no drone safety-landed
    assert not [e for e in res.events if e["action"] in ("land", "land_all")]


def test_a_frozen_estimate_cannot_block_a_landing():
    m = load_mission(HOVER9, seed=9, overrides=short9(22.0, 12.0))
    res, _, radio = _fly(m, "estimate_freeze@16:cf07")  # frozen for good: through the landing at 22 s
    assert res.outcome == "completed" and res.final_states == ["landed"] * 9, res.reason
    assert _modes(radio) == ["LANDED"] * 9
    assert res.mission_time < 22.0 + 13.0  # not the landing timeout (45 s after the land)
    told = [e for e in res.events if e["drone"] == "cf07" and e["action"] == "landed"]
    assert len(told) == 1 and told[0]["reason"].startswith("landed (estimate frozen)")


# ------------------------------------------------------------------------------------------ the end
def test_the_flight_ends_once_everyone_is_down_after_a_flock_wide_landing(tmp_path):
    m = load_mission(MISSIONS / "paper_obs3.yaml", drones=15)
    args = ["sim", str(MISSIONS / "paper_obs3.yaml"), "--drones", "15", "--fault",
            "controller_exception@12:duration=0.5", "--log-dir", str(tmp_path)]
    rcs = [main(args) for _ in range(2)]
    assert rcs == [1, 1]  # the same exit code every time: aborted, with a complete log
    from cfflock.log.reader import load

    for path in sorted(tmp_path.glob("*.mcap")):
        log = load(path, ["/phase"])
        (summary,) = log.payloads("/summary")
        phases = [p["phase"] for p in log.payloads("/phase")]
        assert phases[-2:] == ["land", "landed"], phases
        assert summary["outcome"] == "aborted" and summary["log_complete"]
        assert summary["mission_time_s"] < m.end_time  # it did not idle on to the timeline's land event
        assert summary["final_states"] == ["landed"] * 15


def test_an_early_battery_landing_of_everyone_is_not_completed():
    timeline = [{"t": 0.0, "action": "takeoff", "height": 1.2, "duration": 3.0},
                {"t": 4.0, "action": "enable_controller"},
                {"t": 4.0, "action": "set_target", "target": [0.0, 0.0, 1.4]},
                {"t": 3000.0, "action": "land", "duration": 3.0}]
    m = load_mission(HOVER9, overrides={"timeline": timeline, "metrics_window": [5.0, 3000.0]})
    res, _, _ = _fly(m, "battery_sag@10:magnitude=0.6")  # every drone reads 3.27 V: each lands by itself
    assert res.final_states == ["landed"] * 9
    assert res.outcome == "aborted", res.reason
    assert res.reason.startswith("every drone down before the land event at 3000 s")
    assert res.mission_time < 40.0


def test_a_seeded_run_gives_the_same_exit_code_every_time(tmp_path, capsys):
    args = ["sim", str(HOVER9), "--fault", "silent_link@20:cf03", "--json", "--log-dir", str(tmp_path),
            "--set", "timeline=" + json.dumps(hover9_timeline(26.0, 20.0))]
    outs = []
    for _ in range(2):
        rc = main(args)
        d = json.loads(capsys.readouterr().out)
        outs.append((rc, d["outcome"], d["reason"], d["mission_time_s"], d["log_complete"]))
    assert outs[0] == outs[1] == (5, "lost", outs[0][2], outs[0][3], True)  # 5: a drone's fate is unknown
    assert outs[0][2].startswith("fate unknown: cf03 (lost at 20.3 s")


# ------------------------------------------------------------------------------------------ whole-flight truth
class AllTicks(Observer):
    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []

    def on_tick(self, rec) -> None:
        self.rows.append(rec.truth.copy())


def test_whole_flight_truth_is_in_sim_json_and_the_log_summary(tmp_path, capsys):
    m = load_mission(MISSIONS / "paper_obs3.yaml", drones=4, overrides={"timeline": OBS3_TIMELINE})  # past (0, 3)
    tape = AllTicks()
    res, spy, _ = _fly(m, observers=[tape])
    f = res.to_json()
    assert f["flight_truth"] == "truth"
    assert f["flight_min_pair_m"] == pytest.approx(spy.pair, abs=1e-4)
    truth = np.array(tape.rows)  # (ticks, n, 3)
    out = np.maximum(m.fence_min - truth, truth - m.fence_max).max()
    assert f["flight_max_fence_excursion_m"] == pytest.approx(max(out, 0.0), abs=1e-4)
    air = truth[..., 2] > 0.3
    c = np.linalg.norm(truth[:, :, None, :2] - m.obstacles[None, None, :, :2], axis=-1)  # (ticks, n, k)
    clear = np.where(air[..., None], c, np.inf).min()
    assert f["flight_min_clear_obj_m"] == pytest.approx(clear, abs=1e-4)
    assert f["flight_max_obstacle_excursion_m"] == pytest.approx(
        max(0.0, float(np.where(air[..., None], m.obstacles[:, 2] + m.params.r_drone - c, -np.inf).max())), abs=1e-4)
    # take-off and landing count: the whole flight's closest pair is no larger than the window's
    assert f["flight_min_pair_m"] <= f["min_dist_min"] + 1e-9
    assert main(["sim", str(MISSIONS / "paper_obs3.yaml"), "--drones", "4", "--json", "--log-dir", str(tmp_path),
                 "--set", "timeline=" + json.dumps(OBS3_TIMELINE)]) == 0
    j = json.loads(capsys.readouterr().out)
    assert {k: j[k] for k in f if k.startswith("flight_")} == {k: v for k, v in f.items() if k.startswith("flight_")}
    from cfflock.log.reader import load

    (summary,) = load(next(tmp_path.glob("*.mcap")), ["/phase"]).payloads("/summary")
    assert summary["flight_min_pair_m"] == f["flight_min_pair_m"]
    assert summary["flight_max_fence_excursion_m"] == f["flight_max_fence_excursion_m"]
    log = next(tmp_path.glob("*.mcap"))
    assert main(["replay", str(log), "--json"]) == 0  # replay reports the same whole-flight truth
    assert json.loads(capsys.readouterr().out)["flight"] == {k: v for k, v in j.items() if k.startswith("flight_")}
    assert main(["replay", str(log)]) == 0
    assert f"closest airborne pair {f['flight_min_pair_m']:.3f} m" in " ".join(capsys.readouterr().out.split())


# ------------------------------------------------------------------------------------------ take-off confirmation
class Takeoffs:
    """A radio whose take-off command to drone `i` is lost (`height=None`) or asks for `height` instead."""

    def __init__(self, inner, i: int, height: float | None) -> None:
        self.inner, self.i, self.height = inner, i, height

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def takeoff(self, i: int, height: float, duration_s: float) -> None:
        if i != self.i:
            self.inner.takeoff(i, height, duration_s)
        elif self.height is not None:
            self.inner.takeoff(i, self.height, duration_s)


def test_a_drone_joins_the_flock_only_once_its_takeoff_is_confirmed():
    timeline = [{"t": 0.0, "action": "takeoff", "height": 1.2, "duration": 1.5},  # the LLC climbs at 1 m/s
                {"t": 1.5, "action": "enable_controller"},
                {"t": 1.5, "action": "set_target", "target": [0.0, 0.0, 1.4]},
                {"t": 6.0, "action": "land", "duration": 1.5}]
    m = load_mission(HOVER9, overrides={"timeline": timeline, "metrics_window": [1.5, 6.0]})
    res, spy, _ = _fly(m)
    assert res.outcome == "completed" and res.final_states == ["landed"] * 9
    assert sorted(spy.joined) == list(range(9))
    for i, (t, z) in spy.joined.items():
        assert abs(z - 1.2) <= 0.3, (i, z, t)  # near the commanded height when it joined, not at 1.5 s
    assert max(t for t, _ in spy.joined.values()) > 1.5  # some joined after the controller came on


@pytest.mark.parametrize("height, state, action", [(None, "ground", "stay_on_ground"), (0.5, "landed", "land")])
def test_a_drone_that_does_not_take_off_stays_out_and_is_reported(height, state, action):
    m = load_mission(HOVER9, overrides=short9(10.0))
    clock = SimClock()
    inner = MockRadio(m, clock)
    res, spy, _ = _fly(m, radio=Takeoffs(inner, 4, height), clock=clock)
    assert res.final_states[4] == state and res.final_states[:4] + res.final_states[5:] == ["landed"] * 8
    assert 4 not in spy.joined  # never a flock member
    told = [e for e in res.events if e["drone"] == "cf05"]
    assert [(e["kind"], e["action"]) for e in told] == [("takeoff", action)]
    assert "take-off not confirmed" in told[0]["reason"] and "commanded 1.20 m" in told[0]["reason"]
    assert res.outcome == "completed"
    assert ("cf05 did not take off" in res.reason) == (height is None)
    assert DroneMode(int(inner.fleet.mode[4])).name == "LANDED"


class RefusedTakeoff(Takeoffs):
    """Drone i's planner answers its take-off with EBUSY (supervisor blocks it), as crtp_commander_high_level.c
    does for a locked or unarmed drone; the radio passes the answer on (HlReplies)."""

    def hl_reply(self, i: int):
        return (HL_CMD_TAKEOFF2, HL_EBUSY, 0.0) if i == self.i else None


def test_a_refused_takeoff_is_reported_with_the_firmwares_answer():
    m = load_mission(HOVER9, overrides=short9(10.0))
    clock = SimClock()
    res, _, _ = _fly(m, radio=RefusedTakeoff(MockRadio(m, clock), 4, None), clock=clock)
    (told,) = [e for e in res.events if e["drone"] == "cf05"]
    assert told["action"] == "stay_on_ground" and "take-off not confirmed" in told["reason"]
    assert "take-off refused: the supervisor blocks the planner (EBUSY" in told["reason"]
    assert not [e for e in res.events if e["drone"] != "cf05" and "refused" in e["reason"]]


class LostNotifyRadio:
    """The mock radio, except that drone `k`'s first `lose` notify-setpoint-stops never arrive: its HL land is
    then planned but held by the streaming priority, and supervisor bit 8 still shows the plan."""

    def __init__(self, inner, k: int, lose: int) -> None:
        self.inner, self.k, self.lose = inner, k, lose

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def notify_setpoint_stop(self, i: int) -> None:
        if i == self.k and self.lose > 0:
            self.lose -= 1
            return
        self.inner.notify_setpoint_stop(i)


def test_a_land_held_by_a_lost_notify_is_handed_over_again() -> None:
    m = load_mission(HOVER9, overrides=short9(12.0, **STREAMED))  # only a streamed drone needs a notify
    clock = SimClock()
    radio = LostNotifyRadio(MockRadio(m, clock), k=4, lose=3)  # every copy of the first handover
    res, spy, _ = _fly(m, radio=radio, clock=clock)
    assert res.final_states[4] == "landed", res.events
    assert radio.lose == 0 and radio.inner.fleet.mode[4] == DroneMode.LANDED
    assert spy.pair >= 0.14 and res.outcome == "completed"
