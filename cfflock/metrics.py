"""Flock-formation quality metrics (paper §III-D, spc-notes §5.1/§5.3): pure functions of positions."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from cfflock.vocab import DEFAULT_THRESHOLDS, METRIC_RULES

__all__ = [
    "Metrics", "Thresholds", "dist_min", "comp_max", "clear_obj", "flock_metrics", "violations",
    "comp_thr_size_aware",
]

_KDTREE_MIN = 200  # above this many drones dist_min uses a KD-tree instead of all pairs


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


def _c(a: np.ndarray) -> np.ndarray:
    return a if a.flags.c_contiguous else np.ascontiguousarray(a)


def dist_min(pos: ArrayLike) -> float:
    """Minimum centre distance over all drone pairs; inf with fewer than 2 drones."""
    p = _pos(pos)
    if len(p) < 2:
        return math.inf
    if len(p) <= _KDTREE_MIN:
        return math.sqrt(_min_pair_d2(_c(p)))
    d, _ = cKDTree(p).query(p, k=2)  # nearest other point of each drone (coincident -> 0)
    return float(d[:, 1].min())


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
