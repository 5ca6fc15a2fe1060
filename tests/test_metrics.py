"""Flock metrics against hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cfflock.metrics import (
    Metrics,
    Thresholds,
    clear_obj,
    comp_max,
    comp_thr_size_aware,
    dist_min,
    flock_metrics,
    violations,
)


def test_dist_min_small():
    pos = np.array([[0, 0, 0], [3, 4, 0], [0, 0, 1.5], [10, 0, 0]], dtype=float)
    assert dist_min(pos) == pytest.approx(1.5)
    assert dist_min(pos[:1]) == math.inf
    assert dist_min(np.zeros((0, 3))) == math.inf
    assert dist_min(np.array([[1.0, 1, 1], [1.0, 1, 1]])) == 0.0


def test_dist_min_large_uses_tree_and_agrees():
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 20, (1500, 3))
    pos[700] = pos[3] + [0.0, 0.0, 0.01234]
    brute = min(np.linalg.norm(pos[i + 1:] - pos[i], axis=1).min() for i in range(len(pos) - 1))
    assert dist_min(pos) == pytest.approx(0.01234, rel=1e-9) and dist_min(pos) == pytest.approx(brute)


def test_comp_max():
    pos = np.array([[0, 0, 0], [2, 0, 0], [1, 3, 0], [1, -3, 0]], dtype=float)  # centroid (1,0,0)
    assert comp_max(pos) == pytest.approx(3.0)
    assert comp_max(pos[:1]) == 0.0


def test_clear_obj_xy_centre_distance():
    pos = np.array([[0, 0, 5.0], [1, 1, 0.0]])
    obs = np.array([[3, 0, 0.15], [1, 1.5, 0.4]])
    assert clear_obj(pos, obs) == pytest.approx(0.5)  # z ignored, radius ignored (centre distance)
    assert clear_obj(pos, None) == math.inf
    assert clear_obj(pos, np.zeros((0, 3))) == math.inf


def test_flock_metrics_and_violations():
    pos = np.array([[0, 0, 2], [0.15, 0, 2], [0, 0.3, 2]], dtype=float)
    obs = np.array([[0.0, 0.55, 0.15]])
    m = flock_metrics(pos, obs)
    assert m == Metrics(pytest.approx(0.15), pytest.approx(comp_max(pos)), pytest.approx(0.25))
    v = violations(m, Thresholds())
    assert v == {"dist_min": True, "comp_max": False, "clear_obj": True}
    v = violations(Metrics(0.2, 4.0, 0.28), Thresholds())  # on the threshold is not a violation
    assert v == {"dist_min": False, "comp_max": False, "clear_obj": False}
    assert violations(Metrics(1.0, 4.01, 1.0), Thresholds())["comp_max"] is True


def test_thresholds():
    t = Thresholds()
    assert (t.dist_thr, t.clear_thr, t.comp_thr) == (0.20, 0.28, 4.0)
    r = Thresholds.from_radii()
    assert r.dist_thr == pytest.approx(0.20) and r.clear_thr == pytest.approx(0.28) and r.comp_thr == 4.0
    r = Thresholds.from_radii(r_drone=0.1, r_obstacle=0.25, r_safety=0.05, comp_thr=3.0)
    assert (r.dist_thr, r.clear_thr, r.comp_thr) == (pytest.approx(0.25), pytest.approx(0.40), 3.0)
    assert [round(comp_thr_size_aware(n), 1) for n in (4, 9, 15, 30)] == [1.2, 1.8, 2.3, 3.3]


def _closest_pair_reference(p: np.ndarray, air: np.ndarray) -> tuple[float, int, int]:
    """The all-pairs version flight/truth.py used until issue 15: the n x n distance matrix and its argmin."""
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    d[np.eye(len(p), dtype=bool) | ~(air[:, None] | air[None, :])] = np.inf
    k = int(np.argmin(d))
    if not np.isfinite(d.flat[k]):
        return math.inf, -1, -1
    i, j = divmod(k, len(p))
    return float(d.flat[k]), i, j


@pytest.mark.parametrize("n", [2, 3, 9, 30, 100, 200, 201, 300, 1000])
def test_closest_pair_is_the_all_pairs_answer_bit_for_bit(n):
    from cfflock.metrics import closest_pair

    rng = np.random.default_rng(n)
    for trial in range(12):
        side = max(1.0, n ** (1 / 3) * 0.5)
        p = rng.uniform(-side, side, (n, 3))
        if trial % 3 == 1:  # a lattice: many exact ties
            g = np.arange(n)
            p = np.stack([g % 7, (g // 7) % 7, g // 49], axis=1) * 0.5
        if trial % 4 == 2 and n > 3:  # coincident drones, one of them airborne
            p[n - 1] = p[1]
        air = rng.random(n) < (0.0 if trial == 5 else 0.2 if trial % 2 else 1.0)
        got, want = closest_pair(p, air), _closest_pair_reference(p, air)
        assert got == want, (trial, got, want)
        if not air.any():
            assert got == (math.inf, -1, -1)


def test_closest_pair_leaves_out_unknown_positions_and_pairs_on_the_ground():
    from cfflock.metrics import closest_pair

    p = np.array([[0, 0, 0], [0.1, 0, 0], [5, 0, 2], [5, 0.3, 2], [np.nan, 0, 2]], float)
    assert closest_pair(p, p[:, 2] > 0.3) == (pytest.approx(0.3), 2, 3)  # the 0.1 m pair is on the ground
    assert closest_pair(p) == (pytest.approx(0.1), 0, 1)
    assert closest_pair(p[:1]) == (math.inf, -1, -1)
