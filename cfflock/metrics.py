"""Flock-formation quality metrics (paper §III-D, spc-notes §5.1/§5.3): pure functions of positions."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from cfflock.near import pairs_within
from cfflock.vocab import DEFAULT_THRESHOLDS, METRIC_RULES

__all__ = [
    "Metrics", "Thresholds", "dist_min", "comp_max", "clear_obj", "flock_metrics", "violations",
    "comp_thr_size_aware", "closest_pair",
]

_SPARSE_MIN = 200  # above this many drones dist_min and closest_pair test grid candidate pairs, not all pairs


def _pos(pos: ArrayLike) -> np.ndarray:
    return np.asarray(pos, dtype=float).reshape(-1, 3)


# Compiled loops: the flight loop evaluates all three metrics every tick, and at flock sizes the numpy
# versions were ~12 µs each of call overhead. Same sums in the same order (sequential over 3 coordinates,
# the centroid as a running sum over drones), so the values are the numpy ones bit for bit. NaN rows
# propagate as they did with numpy (the loop only passes finite ground truth or accepted estimates).
@njit("float64(float64[:, ::1])", cache=True, nogil=True)
def _min_pair_d2(p):  # pragma: no cover - compiled
    best = math.inf
    n = p.shape[0]
    for i in range(n):
        for j in range(n):
            if i != j:
                dx = p[i, 0] - p[j, 0]
                dy = p[i, 1] - p[j, 1]
                dz = p[i, 2] - p[j, 2]
                d2 = dx * dx + dy * dy + dz * dz
                if d2 < best or d2 != d2:
                    best = d2
    return best


@njit("float64(float64[:, ::1])", cache=True, nogil=True)
def _max_centroid_dist(p):  # pragma: no cover - compiled
    n = p.shape[0]
    cx = cy = cz = 0.0
    for i in range(n):
        cx += p[i, 0]
        cy += p[i, 1]
        cz += p[i, 2]
    cx /= n
    cy /= n
    cz /= n
    best = -math.inf
    for i in range(n):
        dx = p[i, 0] - cx
        dy = p[i, 1] - cy
        dz = p[i, 2] - cz
        d2 = dx * dx + dy * dy + dz * dz
        if d2 > best or d2 != d2:
            best = d2
    return math.sqrt(best)


@njit("float64(float64[:, ::1], float64[:, ::1])", cache=True, nogil=True)
def _min_centre_d2(p, obs):  # pragma: no cover - compiled
    best = math.inf
    for i in range(p.shape[0]):
        for k in range(obs.shape[0]):
            dx = p[i, 0] - obs[k, 0]
            dy = p[i, 1] - obs[k, 1]
            d2 = dx * dx + dy * dy
            if d2 < best or d2 != d2:
                best = d2
    return best


@njit("Tuple((float64, int64, int64))(float64[:, ::1], boolean[::1], int64[::1])", cache=True, nogil=True)
def _closest_pair(p, air, cand):  # pragma: no cover - compiled
    """All pairs (i < j) of the rows `cand` (ascending), at least one of the two in `air`; the first pair in
    (i, j) order wins a tie, as numpy's argmin over the flattened distance matrix does."""
    best, bi, bj = math.inf, -1, -1
    m = cand.shape[0]
    for a in range(m):
        i = cand[a]
        for b in range(a + 1, m):
            j = cand[b]
            if not (air[i] or air[j]):
                continue
            dx = p[i, 0] - p[j, 0]
            dy = p[i, 1] - p[j, 1]
            dz = p[i, 2] - p[j, 2]
            d = math.sqrt(dx * dx + dy * dy + dz * dz)  # np.linalg.norm's sum order: (x² + y²) + z²
            if d < best:
                best, bi, bj = d, i, j
    return best, bi, bj


@njit("Tuple((float64, int64, int64))(float64[:, ::1], boolean[::1], int64[:, ::1])", cache=True, nogil=True)
def _closest_of_pairs(p, air, pairs):  # pragma: no cover - compiled
    """The closest of the candidate pairs (i < j), ties to the lowest (i, j)."""
    best, bi, bj = math.inf, -1, -1
    for k in range(pairs.shape[0]):
        i, j = pairs[k, 0], pairs[k, 1]
        if not (air[i] or air[j]):
            continue
        dx = p[i, 0] - p[j, 0]
        dy = p[i, 1] - p[j, 1]
        dz = p[i, 2] - p[j, 2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        if d < best or (d == best and (i < bi or (i == bi and j < bj))):
            best, bi, bj = d, i, j
    return best, bi, bj


def closest_pair(pos: ArrayLike, air: ArrayLike | None = None) -> tuple[float, int, int]:
    """(distance, i, j), i < j: the closest pair of drones of which at least one is in `air` (default: all),
    over the rows with finite positions; (inf, -1, -1) without such a pair.

    The value is `np.linalg.norm(p[i] - p[j])` bit for bit and a tie goes to the lowest (i, j), as the
    all-pairs argmin it replaces (tests/test_metrics.py holds it to that on random flocks). Above
    `_SPARSE_MIN` rows only the pairs within a radius h are compared exactly (`cfflock.near`: O(n + pairs)
    instead of n² distances per tick), h doubling from about half the flock's mean spacing until one of them
    has an airborne member: every closer pair is then among them, ties included.
    """
    p = _c(_pos(pos))
    n = len(p)
    a = np.ones(n, bool) if air is None else np.ascontiguousarray(air, bool)
    ok = np.isfinite(p).all(axis=1)
    if not (a & ok).any() or ok.sum() < 2:
        return math.inf, -1, -1
    if n <= _SPARSE_MIN:
        d, i, j = _closest_pair(p, a, np.flatnonzero(ok).astype(np.int64))
        return float(d), int(i), int(j)
    rows = np.flatnonzero(ok)
    q = p[rows]
    qa = a[rows]
    h = max(_spacing(q) / 2.0, 1e-9)
    while True:  # ends: once h spans the flock every pair is a candidate (h = inf: all of them)
        d, i, j = _closest_of_pairs(q, qa, pairs_within(q, h))
        if i >= 0:
            return float(d), int(rows[i]), int(rows[j])
        if not math.isfinite(h):
            return math.inf, -1, -1  # positions so far apart that every distance overflows
        h *= 2.0


def _spacing(q: np.ndarray) -> float:
    """The mean spacing of points spread evenly over their bounding box, in the axes they spread along (a
    flock in one layer: over its area)."""
    with np.errstate(over="ignore"):  # a span past 1.8e308 m is inf: no axis counts as wide, spacing 1
        span = q.max(axis=0) - q.min(axis=0)
    wide = span[span > 0.01 * span.max()]
    if not len(wide):
        return 1.0  # every point on one spot: the first radius finds them
    return float(np.prod(wide) / len(q)) ** (1.0 / len(wide))


def _c(a: np.ndarray) -> np.ndarray:
    return a if a.flags.c_contiguous else np.ascontiguousarray(a)


def dist_min(pos: ArrayLike) -> float:
    """Minimum centre distance over all drone pairs; inf with fewer than 2 drones."""
    p = _pos(pos)
    if len(p) < 2:
        return math.inf
    if len(p) <= _SPARSE_MIN or not np.isfinite(p).all():
        return math.sqrt(_min_pair_d2(_c(p)))  # all pairs: also how a non-finite row propagates
    return closest_pair(p)[0]  # the same distance formula, so the same value bit for bit


def comp_max(pos: ArrayLike) -> float:
    """Maximum distance of a drone from the flock centroid; 0 for an empty flock."""
    p = _pos(pos)
    if len(p) == 0:
        return 0.0
    return _max_centroid_dist(_c(p))


def clear_obj(pos: ArrayLike, obstacles: ArrayLike | None) -> float:
    """Minimum xy distance from any drone to any obstacle *centre*; inf without obstacles or drones."""
    p = _pos(pos)
    obs = np.zeros((0, 3)) if obstacles is None else np.asarray(obstacles, dtype=float).reshape(-1, 3)
    if len(p) == 0 or len(obs) == 0:
        return math.inf
    return math.sqrt(_min_centre_d2(_c(p), _c(obs)))


@dataclass(frozen=True)
class Metrics:
    dist_min: float
    comp_max: float
    clear_obj: float


def flock_metrics(pos: ArrayLike, obstacles: ArrayLike | None) -> Metrics:
    """All three metrics for one sample of (ground-truth) positions."""
    return Metrics(dist_min(pos), comp_max(pos), clear_obj(pos, obstacles))


@dataclass(frozen=True)
class Thresholds:
    """dist_min must stay >= dist_thr, clear_obj >= clear_thr, comp_max <= comp_thr (spc-notes §5)."""

    dist_thr: float = DEFAULT_THRESHOLDS["dist_thr"]
    clear_thr: float = DEFAULT_THRESHOLDS["clear_thr"]
    comp_thr: float = DEFAULT_THRESHOLDS["comp_thr"]

    @classmethod
    def from_radii(
        cls, r_drone: float = 0.07, r_obstacle: float = 0.15, r_safety: float = 0.06,
        comp_thr: float = DEFAULT_THRESHOLDS["comp_thr"]
    ) -> Thresholds:
        """dist_thr = 2 r_drone + r_safety; clear_thr = r_drone + r_k + r_safety (on centre distance)."""
        return cls(2.0 * r_drone + r_safety, r_drone + r_obstacle + r_safety, comp_thr)


def violations(m: Metrics, thr: Thresholds) -> dict[str, bool]:
    """Which metrics break their threshold (strictly); keys dist_min, comp_max, clear_obj."""
    return {r.metric: r.violated(getattr(m, r.metric), getattr(thr, r.threshold)) for r in METRIC_RULES}


def comp_thr_size_aware(n: int) -> float:
    """Diagnostic size-aware compactness level 0.6 * sqrt(n) m (spc-notes §5.3)."""
    return 0.6 * math.sqrt(n)
