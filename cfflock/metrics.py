"""Flock-formation quality metrics (paper §III-D, spc-notes §5.1/§5.3): pure functions of positions."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

__all__ = [
    "Metrics", "Thresholds", "dist_min", "comp_max", "clear_obj", "flock_metrics", "violations",
    "comp_thr_size_aware",
]

_KDTREE_MIN = 200  # above this many drones dist_min uses a KD-tree instead of all pairs


def _pos(pos: ArrayLike) -> np.ndarray:
    return np.asarray(pos, dtype=float).reshape(-1, 3)


def dist_min(pos: ArrayLike) -> float:
    """Minimum centre distance over all drone pairs; inf with fewer than 2 drones."""
    p = _pos(pos)
    if len(p) < 2:
        return math.inf
    if len(p) <= _KDTREE_MIN:
        # all pairs in numpy (pdist's wrapper costs ~100 µs per call at 9 drones); same sums as pdist
        d = p[:, None, :] - p[None, :, :]
        d2 = np.multiply(d, d).sum(-1)
        np.fill_diagonal(d2, math.inf)
        return math.sqrt(float(d2.min()))
    d, _ = cKDTree(p).query(p, k=2)  # nearest other point of each drone (coincident -> 0)
    return float(d[:, 1].min())


def comp_max(pos: ArrayLike) -> float:
    """Maximum distance of a drone from the flock centroid; 0 for an empty flock."""
    p = _pos(pos)
    if len(p) == 0:
        return 0.0
    return float(np.sqrt(((p - p.mean(0)) ** 2).sum(1)).max())


def clear_obj(pos: ArrayLike, obstacles: ArrayLike | None) -> float:
    """Minimum xy distance from any drone to any obstacle *centre*; inf without obstacles or drones."""
    p = _pos(pos)
    obs = np.zeros((0, 3)) if obstacles is None else np.asarray(obstacles, dtype=float).reshape(-1, 3)
    if len(p) == 0 or len(obs) == 0:
        return math.inf
    v = p[:, None, :2] - obs[None, :, :2]
    return float(np.sqrt((v * v).sum(-1)).min())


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

    dist_thr: float = 0.20
    clear_thr: float = 0.28
    comp_thr: float = 4.0

    @classmethod
    def from_radii(
        cls, r_drone: float = 0.07, r_obstacle: float = 0.15, r_safety: float = 0.06, comp_thr: float = 4.0
    ) -> Thresholds:
        """dist_thr = 2 r_drone + r_safety; clear_thr = r_drone + r_k + r_safety (on centre distance)."""
        return cls(2.0 * r_drone + r_safety, r_drone + r_obstacle + r_safety, comp_thr)


def violations(m: Metrics, thr: Thresholds) -> dict[str, bool]:
    """Which metrics break their threshold (strictly); keys dist_min, comp_max, clear_obj."""
    return {
        "dist_min": m.dist_min < thr.dist_thr,
        "comp_max": m.comp_max > thr.comp_thr,
        "clear_obj": m.clear_obj < thr.clear_thr,
    }


def comp_thr_size_aware(n: int) -> float:
    """Diagnostic size-aware compactness level 0.6 * sqrt(n) m (spc-notes §5.3)."""
    return 0.6 * math.sqrt(n)
