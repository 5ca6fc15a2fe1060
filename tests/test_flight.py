"""Whole flights through the loop on the mock radio: hover9, the paper scenarios, determinism, Ctrl-C."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cfflock.cli import main
from cfflock.flight.loop import FlightLoop
from cfflock.flight.session import RunOptions, run_mission
from cfflock.mission import load_mission
from cfflock.sim.fleet import DroneMode

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"


class TruthSpy(FlightLoop):
    """Records the ground-truth minimum pair distance of airborne drones every tick (take-off to touchdown)."""

    pair_min = np.inf

    def _update_states(self, t):
        super()._update_states(t)
        truth = self.radio.truth()
        air = truth[:, 2] > 0.3
        if air.sum() >= 2:
            p = truth[air]
            d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p)) * 1e9
            self.pair_min = min(self.pair_min, float(d.min()))


def _run_spy(mission):
    import cfflock.flight.session as session

    spy: dict = {}
    orig = session.FlightLoop

    class Capture(TruthSpy):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            spy["loop"] = self

    session.FlightLoop = Capture
    try:
        res = run_mission(mission, RunOptions(mode="sim", log_dir=None))
    finally:
        session.FlightLoop = orig
    return res, spy["loop"]


def test_hover9_flies_and_lands_without_violation():
    m = load_mission(MISSIONS / "hover9.yaml")
    res, loop = _run_spy(m)
    assert res.outcome == "completed", res.reason
    assert res.final_states == ["landed"] * 9
    assert res.violations["dist_thr"] == 0
    assert res.worst["dist_min"] > m.thresholds.dist_thr
    assert loop.pair_min > m.thresholds.dist_thr  # ground truth, not just estimates
    fleet = loop.radio.fleet
    assert np.all(fleet.mode == int(DroneMode.LANDED))
    assert np.all(np.abs(fleet.pos[:, 2]) < 0.02)
    assert not fleet.locked.any() and not np.any(fleet.crashes)
    # the flock followed the last target: it landed around (0, 0)
    assert np.linalg.norm(fleet.pos[:, :2].mean(axis=0)) < 0.5
    assert res.missed_ticks == 0


@pytest.mark.slow
@pytest.mark.parametrize("obstacles", [0, 3, 11])
@pytest.mark.parametrize("drones", [4, 9, 15, 30])
def test_paper_scenarios_run_at_every_size(obstacles, drones):
    m = load_mission(MISSIONS / f"paper_obs{obstacles}.yaml", drones=drones)
    res = run_mission(m, RunOptions(mode="sim", log_dir=None))
    assert res.outcome == "completed", res.reason
    assert res.final_states == ["landed"] * drones
    assert res.window == (19.0, 85.0)
    assert np.isfinite(res.worst["dist_min"]) and res.worst["comp_max"] > 0
    # no two drones ever touch (2 r_drone); whether dist_thr holds on the median over seeds is the
    # paper's claim 1, checked by `cfflock bench` (docs/results.md), not per seed here
    assert res.worst["dist_min"] > 2 * m.params.r_drone
    assert res.worst["comp_max"] < m.thresholds.comp_thr
    if obstacles:
        assert np.isfinite(res.worst["clear_obj"])


def test_paper_flock_reaches_the_last_target():
    m = load_mission(MISSIONS / "paper_obs3.yaml", drones=4)
    res, loop = _run_spy(m)
    assert res.outcome == "completed"
    centroid = loop.radio.fleet.pos[:, :2].mean(axis=0)
    assert np.linalg.norm(centroid - [5.0, 0.0]) < 0.6


def test_sim_is_deterministic(capsys):
    base = ["sim", str(MISSIONS / "paper_obs3.yaml"), "--drones", "4", "--json", "--no-log"]
    args = base + ["--seed", "3"]
    outs = []
    for _ in range(2):
        assert main(args) == 0
        d = json.loads(capsys.readouterr().out)
        d.pop("wall_time_s")
        d.pop("realtime_factor")
        outs.append(d)
    assert outs[0] == outs[1]
    assert main(base + ["--seed", "4"]) == 0
    other = json.loads(capsys.readouterr().out)
    assert other["min_dist_min"] != outs[0]["min_dist_min"]  # the seed matters


def test_pfc_and_llc_b_flags_change_the_run(capsys):
    base = ["sim", str(MISSIONS / "paper_obs0.yaml"), "--drones", "4", "--json", "--no-log"]
    results = {}
    for extra in ([], ["--controller", "pfc"], ["--llc", "B"]):
        assert main(base + extra) == 0
        results[tuple(extra)] = json.loads(capsys.readouterr().out)["min_dist_min"]
    assert len(set(results.values())) == 3


def _short_mission(tmp_path: Path, rate: float = 20.0) -> Path:
    text = (MISSIONS / "hover9.yaml").read_text()
    head = text.split("timeline:")[0]
    tail = "geofence:" + text.split("geofence:")[1]
    timeline = """timeline:
  - {t: 0.0, action: takeoff, height: 1.2, duration: 2.0}
  - {t: 2.5, action: enable_controller}
  - {t: 2.5, action: set_target, target: [0.0, 0.0, 1.4]}
  - {t: 5.0, action: set_target, target: [0.3, 0.0, 1.4]}
  - {t: 7.0, action: land, duration: 2.0}

"""
    p = tmp_path / "short9.yaml"
    p.write_text((head + timeline + tail).replace("name: hover9", "name: short9").replace(
        "rate_hz: 20 ", f"rate_hz: {rate:g} "))
    return p


@pytest.mark.slow
def test_fly_mock_real_time_lands_and_logs(tmp_path):
    mission = _short_mission(tmp_path)
    logs = tmp_path / "logs"
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "cfflock.cli", "fly", str(mission), "--mock", "--no-dashboard",
                          "--log-dir", str(logs)], capture_output=True, text=True, timeout=120, cwd=ROOT)
    wall = time.monotonic() - t0
    assert out.returncode == 0, out.stderr
    assert 9.0 < wall < 60.0  # real time: the mission takes ~10 s of wall clock
    files = list(logs.glob("*.mcap"))
    assert len(files) == 1 and not list(logs.glob("*.part"))
    from cfflock.log.reader import summarize

    s = summarize(files[0])
    assert s["outcome"] == "completed" and s["log_complete"]
    # wall clock on a shared 2-core CI machine: a scheduler hiccup may cost a tick, but never a stall that
    # trips the overrun rule (that would have landed the flock and failed the outcome above)
    assert s["timing"]["missed"] <= 0.02 * s["timing"]["ticks"]
    assert s["timing"]["lateness_p99_s"] < 1.0 / 20.0


@pytest.mark.slow
def test_ctrl_c_lands_everyone_and_finishes_the_log(tmp_path):
    mission = _short_mission(tmp_path)
    logs = tmp_path / "logs"
    proc = subprocess.Popen([sys.executable, "-m", "cfflock.cli", "fly", str(mission), "--mock", "--no-dashboard",
                             "--log-dir", str(logs)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    time.sleep(4.5)  # flocking by now
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err  # aborted, not a crash
    assert "Traceback" not in err
    files = list(logs.glob("*.mcap"))
    assert len(files) == 1
    from cfflock.log.reader import summarize

    s = summarize(files[0])
    assert s["outcome"] == "aborted" and "operator abort" in s["reason"]
    assert any(e["kind"] == "abort" for e in s["events"])
