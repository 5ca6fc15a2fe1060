"""Who is near whom, for the landing rules of large flocks: candidate pairs (`cfflock.near`), and a uniform grid.

The landing rules (`cfflock.landing`) compare drones pairwise; with n drones all pairs are n² tests a tick
(a 1000-drone landing queue: 10⁶ for the column test alone, and the spot search tried every drone for
every ring point). These helpers only pre-select: a pair or a grid cell that could pass a rule's distance
test. The rules then run their own exact test on the candidates, in the same order as the all-pairs loop,
so the answers are unchanged bit for bit (tests/test_landing.py holds each rule to its all-pairs form).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cfflock.near import pairs_within as _near_pairs

DENSE_MAX = 128  # up to this many drones the all-pairs loops are faster than finding candidate pairs
MAX_CELLS = 1 << 20  # a grid never has more cells than this (8 MB of heads)


def pairs_within(points: np.ndarray, rows: np.ndarray, r: float) -> np.ndarray:
    """(k, 2) int64 pairs (i < j) of `rows` (ascending indices into `points`) whose distance may be below `r`."""
    if len(rows) < 2:
        return np.zeros((0, 2), np.int64)
    local = _near_pairs(points[rows], r)
    return np.ascontiguousarray(rows[local].reshape(-1, 2), dtype=np.int64)


def neighbour_lists(n: int, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both directions of `pairs` as sorted adjacency lists: drone i's candidates are
    `nbr[start[i]:start[i + 1]]`, ascending (the order an all-pairs loop meets them)."""
    a = np.concatenate([pairs[:, 0], pairs[:, 1]])
    b = np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.lexsort((b, a))
    start = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(a, minlength=n), out=start[1:])
    return start, np.ascontiguousarray(b[order], dtype=np.int64)


@njit(cache=True, nogil=True)
def grid_build(xy, ok, lo, cell, nx, ny, cap):  # pragma: no cover - compiled
    """A linked-list grid over `cap` slots: head (nx*ny,) and next (cap,) with the points `ok` of `xy` inserted
    as slots 0..len-1 (later slots are for points added with `grid_add`). Cells clamp at the edges."""
    head = np.full(nx * ny, -1, np.int64)
    nxt = np.full(cap, -1, np.int64)
    for k in range(xy.shape[0]):
        if ok[k]:
            grid_add(head, nxt, k, xy[k, 0], xy[k, 1], lo, cell, nx, ny)
    return head, nxt


@njit(cache=True, nogil=True, inline="always")
def grid_cell(x, y, lo, cell, nx, ny):  # pragma: no cover - compiled
    cx = min(max(int(math.floor((x - lo[0]) / cell)), 0), nx - 1)
    cy = min(max(int(math.floor((y - lo[1]) / cell)), 0), ny - 1)
    return cx, cy


@njit(cache=True, nogil=True, inline="always")
def grid_add(head, nxt, k, x, y, lo, cell, nx, ny):  # pragma: no cover - compiled
    cx, cy = grid_cell(x, y, lo, cell, nx, ny)
    c = cy * nx + cx
    nxt[k] = head[c]
    head[c] = k


def grid_shape(xy: np.ndarray, cell: float) -> tuple[np.ndarray, float, int, int]:
    """(lo, cell, nx, ny): `cell`-sized squares over the finite rows of `xy` plus one cell of margin (points
    outside clamp into the edge cells: still found, only less selectively). The cell grows if the points
    spread so far that the grid would pass MAX_CELLS."""
    pts = xy.reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if not len(pts):
        return np.zeros(2), float(cell), 1, 1
    span = pts.max(axis=0) - pts.min(axis=0)
    cell = max(float(cell), float(np.sqrt(span[0] * span[1] / MAX_CELLS)), float(span.max()) / 4096.0)
    lo = pts.min(axis=0) - cell
    nx, ny = (np.floor((span + 2.0 * cell) / cell).astype(np.int64) + 1).tolist()
    return np.ascontiguousarray(lo), cell, int(nx), int(ny)
