"""Pairs of points within a distance, from a compiled cell grid: the candidate pairs of large flocks.

The controller's neighbourhoods, the landing rules and the whole-flight closest pair ask, each tick, which
drones may be within r of each other. All pairs are n² tests (10⁶ at 1000 drones); a grid of r-sized cells
finds them in O(n + pairs). A scipy KD-tree did this before; the grid answers 2-3x sooner at 100-1000 drones
(one compiled call, no tree objects) and a flight no longer imports scipy.spatial (docs/performance.md).

The pairs only pre-select: each caller decides membership with its own exact formula, so the radius is
inflated by a relative MARGIN to cover rounding, and the answer never depends on the pairs' order.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["pairs_within", "MARGIN"]

MARGIN = 1e-9  # relative: a caller's own distance formula may round differently from the grid's squared test
_CELLS_PER_POINT = 2  # the grid has at most this many cells per point (and at least 64): bounded memory
_EMPTY = np.zeros((0, 2), np.int64)


def pairs_within(points: np.ndarray, r: float) -> np.ndarray:
    """(k, 2) int64 pairs (i < j), each once, in no promised order, of the rows of `points` (n, 2) or (n, 3)
    whose distance is at most r (slightly inflated). Rows with a non-finite coordinate pair with nothing."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"points must be (n, 2) or (n, 3), got shape {p.shape}")
    if len(p) < 2 or not r >= 0.0:
        return _EMPTY
    if p.shape[1] == 2:
        p = np.concatenate([p, np.zeros((len(p), 1))], axis=1)
    return _pairs(np.ascontiguousarray(p), float(r) * (1.0 + MARGIN) + 1e-300, _FORWARD)


# the 13 neighbour cells "after" a cell (dz, dy, dx) > (0, 0, 0) lexicographically: each unordered pair of
# cells is visited once, from its lower cell
_FORWARD = np.array([(dz, dy, dx) for dz in (-1, 0, 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1)
                     if (dz, dy, dx) > (0, 0, 0)], np.int64)


@njit("int64[:, ::1](float64[:, ::1], boolean[::1], float64, float64[::1], float64, int64, int64, int64, "
      "int64[:, ::1])", cache=True, nogil=True)
def _grid_pairs(p, ok, reach2, lo, cell, nx, ny, nz, forward):  # pragma: no cover - compiled
    n = p.shape[0]
    ncell = nx * ny * nz
    key = np.full(n, -1, np.int64)
    start = np.zeros(ncell + 1, np.int64)
    for i in range(n):
        if ok[i]:
            cx = min(max(int(math.floor((p[i, 0] - lo[0]) / cell)), 0), nx - 1)  # inf / inf (one cell): NaN -> 0
            cy = min(max(int(math.floor((p[i, 1] - lo[1]) / cell)), 0), ny - 1)
            cz = min(max(int(math.floor((p[i, 2] - lo[2]) / cell)), 0), nz - 1)
            key[i] = (cz * ny + cy) * nx + cx
            start[key[i] + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    m = start[ncell]
    idx = np.empty(m, np.int64)  # the points of cell c: idx[start[c]:start[c + 1]], coordinates in q
    q = np.empty((m, 3))
    fill = start[:-1].copy()
    for i in range(n):
        k = key[i]
        if k >= 0:
            s = fill[k]
            idx[s] = i
            q[s, 0] = p[i, 0]
            q[s, 1] = p[i, 1]
            q[s, 2] = p[i, 2]
            fill[k] = s + 1
    out = np.empty((max(16, 4 * n), 2), np.int64)
    e = 0
    for c in range(ncell):
        a0, a1 = start[c], start[c + 1]
        if a0 == a1:
            continue
        cx = c % nx
        cy = (c // nx) % ny
        cz = c // (nx * ny)
        for f in range(-1, forward.shape[0]):
            if f < 0:
                c2 = c
            else:
                z, y, x = cz + forward[f, 0], cy + forward[f, 1], cx + forward[f, 2]
                if z < 0 or z >= nz or y < 0 or y >= ny or x < 0 or x >= nx:
                    continue
                c2 = (z * ny + y) * nx + x
            b1 = start[c2 + 1]
            for s in range(a0, a1):
                b0 = s + 1 if f < 0 else start[c2]
                for u in range(b0, b1):
                    dx = q[u, 0] - q[s, 0]
                    dy = q[u, 1] - q[s, 1]
                    dz = q[u, 2] - q[s, 2]
                    if dx * dx + dy * dy + dz * dz <= reach2:
                        if e == out.shape[0]:
                            grown = np.empty((2 * e, 2), np.int64)
                            grown[:e] = out
                            out = grown
                        i, j = idx[s], idx[u]
                        out[e, 0] = min(i, j)
                        out[e, 1] = max(i, j)
                        e += 1
    return out[:e].copy()


@njit("int64[:, ::1](float64[:, ::1], float64, int64[:, ::1])", cache=True, nogil=True)  # at import: never mid-flight
def _pairs(p, reach, forward):  # pragma: no cover - compiled
    """Cells at least `reach` wide (a pair within reach is in one cell or two adjacent ones), as many as
    max(64, n * _CELLS_PER_POINT): wider cells where the points spread out."""
    n = p.shape[0]
    ok = np.empty(n, np.bool_)
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(n):
        ok[i] = math.isfinite(p[i, 0]) and math.isfinite(p[i, 1]) and math.isfinite(p[i, 2])
        if ok[i]:
            for d in range(3):
                lo[d] = min(lo[d], p[i, d])
                hi[d] = max(hi[d], p[i, d])
    if not ok.any():
        return np.zeros((0, 2), np.int64)
    cap = max(64.0, _CELLS_PER_POINT * n)
    cell = max(reach, 1e-12)
    sx = sy = sz = 1.0
    if not (math.isfinite(hi[0] - lo[0]) and math.isfinite(hi[1] - lo[1]) and math.isfinite(hi[2] - lo[2])):
        cell = math.inf  # drones 1e308 m apart: the span overflows; one cell (all pairs) rather than none
    while math.isfinite(cell):  # floats: a drone flown off to 1e300 m must not overflow the cell count
        sx = math.floor((hi[0] - lo[0]) / cell) + 1.0
        sy = math.floor((hi[1] - lo[1]) / cell) + 1.0
        sz = math.floor((hi[2] - lo[2]) / cell) + 1.0
        if sx * sy * sz <= cap:
            break
        cell *= 1.25
    return _grid_pairs(p, ok, reach * reach, lo, cell, int(sx), int(sy), int(sz), forward)
