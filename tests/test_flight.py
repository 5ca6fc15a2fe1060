"""Whole flights through the loop on the mock radio: hover9, the paper scenarios, determinism, Ctrl-C."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import cli_env, grid, run_cli

from cfflock.cli import main
from cfflock.clock import SimClock
from cfflock.flight.observers import Observer
from cfflock.flight.session import RunOptions, run_mission
from cfflock.mission import load_mission
from cfflock.sim.fleet import DroneMode
from cfflock.sim.radio import MockRadio

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"
#: a paper mission's first target in short (take-off, the start, 12 s of flocking, land): for the tests that
#: compare runs with each other, not the mission's route
PAPER_SHORT = ["--set", "timeline=" + json.dumps([
    {"t": 0.0, "action": "takeoff", "height": 2.0, "duration": 4.0},
    {"t": 5.0, "action": "goto_start", "duration": 2.5},
    {"t": 8.0, "action": "enable_controller"},
    {"t": 9.0, "action": "set_target", "target": [0.0, 5.0, 2.0]},
    {"t": 12.0, "action": "metrics_start"}, {"t": 20.0, "action": "metrics_stop"},
    {"t": 20.0, "action": "land", "duration": 4.0}])]


class TruthSpy(Observer):
    """The ground-truth minimum pair distance of airborne drones over every tick (take-off to touchdown)."""

    pair_min = np.inf

    def on_tick(self, rec):
        air = rec.truth[:, 2] > 0.3
        if air.sum() >= 2:
            p = rec.truth[air]
            d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p)) * 1e9
            self.pair_min = min(self.pair_min, float(d.min()))


def _run_spy(mission):
    """Fly `mission` in simulated time on a mock radio built here, so its simulated drones can be inspected."""
    clock = SimClock()
    radio = MockRadio(mission, clock)
    spy = TruthSpy()
    res = run_mission(mission, RunOptions(mode="sim", log_dir=None, radio=radio, clock=clock, observers=[spy]))
    return res, spy, radio


def test_hover9_flies_and_lands_without_violation():
    m = load_mission(MISSIONS / "hover9.yaml")
    res, spy, radio = _run_spy(m)
    assert res.outcome == "completed", res.reason
    assert res.final_states == ["landed"] * 9
    assert res.violations["dist_thr"] == 0
    assert res.worst["dist_min"] > m.thresholds.dist_thr
    assert spy.pair_min > m.thresholds.dist_thr  # ground truth, not just estimates
    fleet = radio.fleet
    assert np.all(fleet.mode == int(DroneMode.LANDED))
    assert np.all(np.abs(fleet.pos[:, 2]) < 0.02)
    assert not fleet.locked.any() and not np.any(fleet.crashes)
    # the flock followed the last target: it landed around (0, 0)
    assert np.linalg.norm(fleet.pos[:, :2].mean(axis=0)) < 0.5
    assert res.missed_ticks == 0


#: every size and every obstacle layout flies in CI, each size once (the pairing walks the layouts); the 12
#: pairs: CFFLOCK_FULL_GRIDS=1, and the paper's grid on 10 seeds: `cfflock bench` (docs/results.md)
PAPER_SIZES = grid([(d, o) for d in (4, 9, 15, 30) for o in (0, 3, 11)], [(4, 11), (9, 3), (15, 0), (30, 11)])


@pytest.mark.slow
@pytest.mark.parametrize("drones, obstacles", PAPER_SIZES)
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
    res, _, radio = _run_spy(m)
    assert res.outcome == "completed"
    centroid = radio.fleet.pos[:, :2].mean(axis=0)
    assert np.linalg.norm(centroid - [5.0, 0.0]) < 0.6


def test_sim_is_deterministic(capsys):
    base = ["sim", str(MISSIONS / "paper_obs3.yaml"), "--drones", "4", "--json", "--no-log", *PAPER_SHORT]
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
    base = ["sim", str(MISSIONS / "paper_obs0.yaml"), "--drones", "4", "--json", "--no-log", *PAPER_SHORT]
    results = {}
    for extra in ([], ["--controller", "pfc"], ["--llc", "B"]):
        assert main(base + extra) == 0
        results[tuple(extra)] = json.loads(capsys.readouterr().out)["min_dist_min"]
    assert len(set(results.values())) == 3


def _short_mission(tmp_path: Path, land_at: float = 3.0) -> Path:
    """hover9 in short: take-off, flocking on two targets, land at `land_at` (about 5 s to land all nine)."""
    text = (MISSIONS / "hover9.yaml").read_text()
    head = text.split("timeline:")[0]
    tail = "geofence:" + text.split("geofence:")[1]
    timeline = f"""timeline:
  - {{t: 0.0, action: takeoff, height: 1.2, duration: 1.5}}
  - {{t: 1.5, action: enable_controller}}
  - {{t: 1.5, action: set_target, target: [0.0, 0.0, 1.4]}}
  - {{t: 2.2, action: set_target, target: [0.3, 0.0, 1.4]}}
  - {{t: {land_at:g}, action: land, duration: 1.5}}

"""
    p = tmp_path / "short9.yaml"
    p.write_text((head + timeline + tail).replace("name: hover9", "name: short9"))
    return p


@pytest.mark.slow
def test_fly_mock_real_time_lands_and_logs(tmp_path):
    mission = _short_mission(tmp_path)
    logs = tmp_path / "logs"
    t0 = time.monotonic()
    env = {k: v for k, v in cli_env().items() if k != "COLUMNS"}  # xdist's workers export COLUMNS=80
    out = run_cli("fly", str(mission), "--mock", "--no-dashboard", "--log-dir", str(logs), "--json", env=env)
    wall = time.monotonic() - t0
    assert out.returncode == 0, out.stderr
    # --json: stdout is the result alone, as `sim --json` prints it; the preflight table went to stderr, off a
    # terminal one full line a drone (no header cut short)
    j = json.loads(out.stdout)
    assert j["outcome"] == "completed" and j["final_states"] == ["landed"] * 9
    assert [f["fate"] for f in j["fates"]] == ["landed"] * 9
    rows = [ln for ln in out.stderr.splitlines() if ln.startswith("│ cf")]
    assert len(rows) == 9 and all("radio://" in r and r.rstrip().endswith("│") for r in rows), out.stderr
    assert "…" not in out.stderr and "battery" in out.stderr
    files = list(logs.glob("*.mcap"))
    assert len(files) == 1 and not list(logs.glob("*.part"))
    from cfflock.log.reader import summarize

    s = summarize(files[0])
    assert s["outcome"] == "completed" and s["log_complete"]
    mission_s = s["duration_s"]
    assert mission_s > 3.0 + 1.5  # take-off, flocking and landing: the whole timeline ran
    assert mission_s < wall < mission_s + 60.0  # real time: the wall clock took at least the mission's time
    # how many ticks a loaded machine misses is a figure (`python benchmarks/sim.py`, the log's /loop/timing),
    # not an assertion: the behaviour is that no stall tripped the overrun rule (the outcome above) and that the
    # timing was recorded
    assert s["timing"]["ticks"] > 20 * 3.0 and s["timing"]["missed"] < s["timing"]["ticks"]


def fly_mock_until_flocking(tmp_path) -> tuple[subprocess.Popen, Path]:
    """`cfflock fly --mock` of a mission whose own landing comes at 30 s, returned once the flock flies
    (not a terminal, no --no-dashboard: one status line a second, so the caller's signal comes in flight)."""
    mission = _short_mission(tmp_path, land_at=30.0)  # only the caller's signal ends it early
    logs = tmp_path / "logs"
    proc = subprocess.Popen([sys.executable, "-m", "cfflock.cli", "fly", str(mission), "--mock",
                             "--set", "safety.land_duration_s=1.5", "--log-dir", str(logs)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            env=cli_env(PYTHONUNBUFFERED="1"))
    for line in proc.stdout:
        if "phase=flock" in line:
            break
    return proc, logs


@pytest.mark.slow
def test_ctrl_c_lands_everyone_and_finishes_the_log(tmp_path):
    proc, logs = fly_mock_until_flocking(tmp_path)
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
    assert s["duration_s"] < 30.0  # it ended before the timeline's own landing
