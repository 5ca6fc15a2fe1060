"""Any flock size: every mission with a `flock:` section takes `--drones N` for N from 1 up to what its fence
holds (generated grids), refuses a larger N in one line naming the geofence, and keeps the paper's layouts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial import cKDTree

from cfflock.cli import main
from cfflock.errors import MissionError
from cfflock.flight.session import RunOptions, run_mission
from cfflock.mission import load_mission
from cfflock.mission.layout import MIN_SPACING_M, flock_grid, generated_spacing

ROOT = Path(__file__).resolve().parents[1]
FLOCK_MISSIONS = sorted(p.name for p in (ROOT / "missions").glob("*.yaml")
                        if "flock" in (yaml.safe_load(p.read_text()) or {}))
SIZES = (1, 2, 3, 5, 7, 8, 12, 20, 31, 50, 64, 100, 127, 128, 200, 250, 300, 500, 1000)


def _min_pair(p: np.ndarray) -> float:
    return math.inf if len(p) < 2 else float(cKDTree(p).query(p, k=2)[0][:, 1].min())


def test_the_flock_missions_are_the_paper_ones_and_swarm():
    assert FLOCK_MISSIONS == ["paper_obs0.yaml", "paper_obs11.yaml", "paper_obs3.yaml", "swarm.yaml"]


@pytest.mark.parametrize("name", FLOCK_MISSIONS)
def test_every_size_flies_from_a_valid_grid_or_is_refused_naming_the_fence(name):
    spec = yaml.safe_load((ROOT / "missions" / name).read_text())
    paper = set(spec["flock"].get("layouts", {}))
    refused = []
    for n in SIZES:
        try:
            m = load_mission(ROOT / "missions" / name, drones=n)
        except MissionError as exc:
            msg = str(exc)
            assert "\n" not in msg and "geofence" in msg and f"{n} drones" in msg, msg
            refused.append(n)
            continue
        spawn, hover = np.array([d.spawn for d in m.drones]), np.array([d.hover for d in m.drones])
        assert len(spawn) == n and len({d.id for d in m.drones}) == n and len({d.uri for d in m.drones}) == n
        lo, hi = m.fence_min + spec["geofence"]["margin"], m.fence_max - spec["geofence"]["margin"]
        assert (hover >= lo).all() and (hover <= hi).all() and (spawn[:, :2] >= lo[:2]).all()
        assert (spawn[:, :2] <= hi[:2]).all() and (spawn[:, 2] == 0).all()
        assert _min_pair(hover) >= m.thresholds.dist_thr
        if n not in paper:
            assert _min_pair(spawn) >= MIN_SPACING_M - 1e-9
            assert (np.abs(hover[:, :2] - spawn[:, :2]) <= spec["flock"]["jitter"] + 1e-12).all()  # vertical take-off
        clear = m.r_drone + m.spec.safety.r_safety
        for x, y, r in m.obstacles:
            assert (np.hypot(hover[:, 0] - x, hover[:, 1] - y) >= r + clear).all()
    # refusals are the sizes above what the fence holds, never a size in between
    assert refused == [n for n in SIZES if n >= (refused[0] if refused else math.inf)]
    if name == "swarm.yaml":
        assert refused == []
    else:
        assert refused and refused[0] > 128  # the 11 m x 11.5 m paper arena holds a couple of hundred


@pytest.mark.parametrize("name", [n for n in FLOCK_MISSIONS if n.startswith("paper_")])
def test_the_paper_layouts_stay(name):
    spec = yaml.safe_load((ROOT / "missions" / name).read_text())
    for n, lay in spec["flock"]["layouts"].items():
        m = load_mission(ROOT / "missions" / name, drones=n)
        i = np.arange(n)
        for kind, got in (("spawn", [d.spawn[:2] for d in m.drones]), ("hover", [d.hover[:2] for d in m.drones])):
            g = lay[kind]
            want = np.stack([(i % g["columns"]) * g["spacing"] + g["origin"][0],
                             (i // g["columns"]) * g["spacing"] + g["origin"][1]], axis=1)
            if kind == "hover":  # the seeded start jitter on top of the paper grid
                assert np.abs(np.array(got) - want).max() <= spec["flock"]["jitter"]
            else:
                np.testing.assert_array_equal(got, want)


def test_generated_spacing_keeps_dist_thr_after_the_worst_jitter():
    class F:
        spacing, jitter = None, 0.15

    s = generated_spacing(F, 0.2)  # type: ignore[arg-type]
    assert s >= 0.2 + 2 * math.sqrt(2) * 0.15 and s >= MIN_SPACING_M
    F.jitter = 0.0
    assert generated_spacing(F, 0.2) == MIN_SPACING_M  # type: ignore[arg-type]


def test_cells_near_an_obstacle_are_skipped():
    class F:
        size, layouts, spacing, jitter = 25, {}, 0.5, 0.0

    obstacles = np.array([[0.0, 0.0, 0.3]])
    spawn, _ = flock_grid(F, np.array([-5.0, -5.0]), np.array([5.0, 5.0]), np.zeros(2), obstacles,  # type: ignore
                          clear=0.13, dist_thr=0.2, where="m.yaml:1: flock.size")
    assert len(spawn) == 25 and np.hypot(*spawn.T).min() >= 0.3 + 0.13
    with pytest.raises(MissionError, match="m.yaml:1: flock.size: 500 drones .* geofence"):
        F.size = 500
        flock_grid(F, np.array([-5.0, -5.0]), np.array([5.0, 5.0]), np.zeros(2), obstacles,  # type: ignore
                   clear=0.13, dist_thr=0.2, where="m.yaml:1: flock.size")


def test_a_size_without_a_paper_layout_flies(capsys):
    m = load_mission(ROOT / "missions" / "paper_obs3.yaml", drones=12)
    r = run_mission(m, RunOptions(log_dir=None))
    assert r.outcome == "completed" and r.final_states == ["landed"] * 12
    assert main(["sim", "missions/paper_obs3.yaml", "--drones", "400", "--no-log"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "geofence" in err and "Traceback" not in err


def test_every_seed_of_a_paper_mission_starts_clear_of_its_obstacles():
    """Issue 26: the seeded hover jitter put a start inside an obstacle's clearance for 35 of the first 200 seeds
    of paper_obs3 at 15 drones (seed 102: cf13 0.21 m from obstacle 0), so the seed decided whether the scenario
    ran. Now every seed loads, and only the drones that were inside moved: a seed that flew flies the same."""
    from cfflock.mission.drones import _clear_of_obstacles

    for name in ("paper_obs3", "paper_obs11"):
        for seed in (*range(0, 200, 7), 102):
            m = load_mission(ROOT / "missions" / f"{name}.yaml", drones=15, seed=seed)
            need = m.obstacles[:, 2] + m.r_drone + m.spec.safety.r_safety
            hover = np.array([d.hover for d in m.drones])
            d = np.hypot(hover[:, None, 0] - m.obstacles[None, :, 0], hover[:, None, 1] - m.obstacles[None, :, 1])
            assert (d >= need).all(), (name, seed)
    obstacles = np.array([[0.0, 0.0, 0.15]])
    grid = np.array([[0.0, 0.5], [0.0, -0.6], [3.0, 3.0]])
    jitter = np.array([[0.0, -0.2, 0.01], [0.05, 0.05, -0.02], [0.3, -0.3, 0.0]])
    out = _clear_of_obstacles(grid, jitter, obstacles, clear=0.32)  # 0.47 m from the obstacle's centre
    assert np.array_equal(out[1:], jitter[1:]) and np.array_equal(out[0], [0.0, -0.025, 0.01])  # 0.475 m: clear
