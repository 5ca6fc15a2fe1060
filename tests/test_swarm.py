"""missions/swarm.yaml at 100 drones: every drone lands and no two airborne drones come closer than 0.14 m
(2 r_drone: touching) in ground truth, through take-off, flocking and landing. The 300- and 1000-drone
flights take minutes; `python benchmarks/sim.py` flies them and docs/performance.md has their figures."""

from __future__ import annotations

from pathlib import Path

import pytest

from cfflock.flight.session import RunOptions, run_mission
from cfflock.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
TOUCH_M = 0.14


@pytest.mark.slow
def test_a_hundred_drones_fly_the_route_and_all_land_apart():
    m = load_mission(ROOT / "missions" / "swarm.yaml", drones=100)
    r = run_mission(m, RunOptions(log_dir=None))
    assert r.outcome == "completed", r.reason
    assert r.final_states == ["landed"] * 100
    f = r.flight
    assert f["flight_truth"] == "truth"
    assert f["flight_min_pair_m"] >= TOUCH_M, (f["flight_min_pair_t"], f["flight_min_pair_drones"])
    assert f["flight_max_fence_excursion_m"] == 0.0 and f["flight_max_obstacle_excursion_m"] == 0.0
    assert r.violations["clear_thr"] == 0 and r.violations["comp_thr"] == 0
    assert r.mission_time < m.end_time + 30.0  # the landing queue drains in well under half a minute
