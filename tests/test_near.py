"""cfflock.near: the grid's candidate pairs are exactly the pairs within r (each once), whatever the flock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cfflock.metrics import _min_pair_d2, closest_pair, dist_min
from cfflock.near import MARGIN, pairs_within


def _brute(p: np.ndarray, r: float) -> set[tuple[int, int]]:
    p = np.asarray(p, float)
    with np.errstate(over="ignore", invalid="ignore"):  # the 1e300 straggler
        d = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(axis=2))
    i, j = np.nonzero(np.triu(d <= r * (1.0 + MARGIN), k=1))
    return set(zip(i.tolist(), j.tolist(), strict=True))


def _got(p: np.ndarray, r: float) -> set[tuple[int, int]]:
    out = pairs_within(p, r)
    assert out.dtype == np.int64 and out.shape[1] == 2
    assert (out[:, 0] < out[:, 1]).all()
    pairs = set(map(tuple, out.tolist()))
    assert len(pairs) == len(out), "a pair came twice"
    return pairs


@pytest.mark.parametrize("n,side,r", [(2, 1.0, 0.5), (50, 3.0, 0.8), (300, 10.0, 1.5), (1000, 30.0, 0.5),
                                      (1000, 30.0, 3.0), (400, 2.0, 0.3)])
def test_pairs_are_the_brute_force_pairs(n, side, r):
    rng = np.random.default_rng(n)
    p = rng.uniform(0.0, side, (n, 3)) * [1.0, 1.0, 0.3]
    assert _got(p, r) == _brute(p, r)


def test_pairs_in_the_plane_coincident_and_exactly_r_apart():
    g = np.arange(64)
    p = np.stack([g % 8, g // 8], axis=1) * 0.5  # a lattice: every neighbour exactly r away
    assert _got(p, 0.5) == _brute(p, 0.5) and len(_got(p, 0.5)) == 2 * 8 * 7
    p3 = np.concatenate([p, np.zeros((64, 1))], axis=1)
    assert _got(p, 0.5) == _got(p3, 0.5)
    same = np.zeros((5, 3))
    assert _got(same, 0.0) == {(i, j) for i in range(5) for j in range(i + 1, 5)}


def test_non_finite_rows_pair_with_nothing_and_an_outlier_does_not_blow_the_grid():
    rng = np.random.default_rng(7)
    p = rng.uniform(0.0, 5.0, (200, 3))
    p[3] = np.nan
    p[10, 1] = np.inf
    p[20] = [1e300, -1e300, 0.0]  # a drone flown off: the grid widens its cells, it does not overflow
    got = _got(p, 1.0)
    assert not any(k in (3, 10) for pair in got for k in pair)
    finite = [k for k in range(200) if k not in (3, 10)]
    want = {(finite[a], finite[b]) for a, b in _brute(p[finite], 1.0)}
    assert got == want
    assert _got(p[:1], 1.0) == set() and _got(np.full((4, 3), np.nan), 1.0) == set()
    far = np.zeros((5, 3))
    far[2:, 0] = [0.1, 0.2, 5.0]
    far[0, 0], far[1, 0] = 1.7e308, -1.7e308  # their span overflows to inf: one cell, not an endless widening
    assert _got(far, 0.5) == {(2, 3)}
    with pytest.raises(ValueError, match="shape"):
        pairs_within(np.zeros((4, 4)), 1.0)


def test_closest_pair_of_a_flat_flock_with_a_straggler_and_few_airborne():
    rng = np.random.default_rng(3)
    g = np.arange(900)
    p = np.stack([g % 30, g // 30, np.zeros(900)], axis=1) * 0.9 + rng.normal(0.0, 0.01, (900, 3))
    p[899] = [500.0, 500.0, 30.0]  # far off: the spacing estimate is large, the pairs still exact
    air = np.zeros(900, bool)
    air[[5, 899]] = True  # two airborne drones far apart: the radius doubles until it reaches a neighbour
    d, i, j = closest_pair(p, air)
    nb = np.linalg.norm(p - p[5], axis=1)
    nb[5] = math.inf
    assert (i, j) == tuple(sorted((5, int(np.argmin(nb))))) and d == float(nb.min())
    assert dist_min(p) == math.sqrt(_min_pair_d2(np.ascontiguousarray(p)))  # bit for bit the all-pairs value
    spread = np.zeros((201, 3))
    spread[:, 0] = (np.arange(201) - 100) * 1.6e306  # every squared distance overflows: no pair, no endless loop
    assert closest_pair(spread) == (math.inf, -1, -1)
