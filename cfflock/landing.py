"""Staggered landing: a drone descends only when no airborne drone is below it in its column.

SPC's cohesion and separation are 3-D, so a flock spreads vertically too (hover9: about 0.3–2.4 m) and
two drones can share nearly the same xy at different heights. Landing everyone at once would close
that vertical gap to zero at touchdown; landing the lowest of each column first avoids it. Pure.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Both margins cover 2 r_drone plus the positioning error of two drones (LPS: σ ≈ 0.1 m per axis and a
# per-drone bias; decisions use smoothed estimates). Measured in ground truth: docs/safety.md.
COLUMN_RADIUS_M = 0.6  # xy distance within which drones share a column
Z_MARGIN_M = 0.05
SPOT_CLEARANCE_M = 0.5  # a landing spot keeps this xy distance from drones on (or about to reach) the ground
SPOT_TOLERANCE_M = 0.08  # how close to its spot a drone must be before it descends
SIDESTEP_SEP_M = 0.45  # a side-step target keeps this xy distance from airborne drones at that height
SIDESTEP_LAYER_M = 0.5  # "at that height": within this vertical distance


def may_descend(pos: np.ndarray, waiting: np.ndarray, airborne: np.ndarray,
                r_xy: float = COLUMN_RADIUS_M) -> np.ndarray:
    """Which waiting drones may start landing now.

    `pos` (n, 3) estimates; `waiting` drones want to land; `airborne` drones (waiting, flying or already
    descending) block the drones above them within `r_xy`. Ties in height release the lower index first.
    """
    pos = np.asarray(pos, float)
    n = len(pos)
    if n == 0:
        return np.zeros(0, bool)
    dxy = np.linalg.norm(pos[:, None, :2] - pos[None, :, :2], axis=-1)
    dz = pos[:, 2][:, None] - pos[:, 2][None, :]  # dz[i, j] > 0: j is below i
    idx = np.arange(n)
    below = (dz > Z_MARGIN_M) | ((np.abs(dz) <= Z_MARGIN_M) & (idx[None, :] < idx[:, None]))
    blocks = (dxy < r_xy) & below & airborne[None, :] & (idx[None, :] != idx[:, None])
    return waiting & ~blocks.any(axis=1)


def landing_spots(pos: np.ndarray, waiting: np.ndarray, grounded_xy: np.ndarray, airborne: np.ndarray,
                  descending: np.ndarray | None = None, bounds: tuple[np.ndarray, np.ndarray] | None = None,
                  clearance: float = SPOT_CLEARANCE_M, sep: float = SIDESTEP_SEP_M,
                  layer: float = SIDESTEP_LAYER_M) -> np.ndarray:
    """Where each waiting drone should touch down.

    Its own xy when that is at least `clearance` from every drone on (or about to reach) the ground;
    otherwise the nearest of a ring of candidate points that is clear of the ground spots, of the spots
    already given to other waiting drones, and (because the drone side-steps at its altitude) at least
    `sep` in xy from every other airborne drone within `layer` of its height and from every
    `descending` drone at any height (it will pass through that layer). With no such point the drone
    keeps its own xy and waits (it is not at a clear spot, so it does not descend). Side-step targets
    stay inside `bounds` (xy min, xy max: the fence shrunk by its margin). Lowest first.
    """
    pos = np.ascontiguousarray(pos, dtype=np.float64).reshape(-1, 3)
    n = len(pos)
    grounded = np.asarray(grounded_xy, float).reshape(-1, 2)
    grounded = np.ascontiguousarray(grounded[np.isfinite(grounded).all(-1)])
    finite = np.isfinite(pos).all(-1)
    order = np.array([i for i in np.argsort(pos[:, 2], kind="stable") if waiting[i] and finite[i]], np.int64)
    desc = np.zeros(n, bool) if descending is None else np.ascontiguousarray(descending, bool)
    has_bounds = bounds is not None
    lo = np.asarray(bounds[0], float) if has_bounds else np.zeros(2)
    hi = np.asarray(bounds[1], float) if has_bounds else np.zeros(2)
    spots = pos[:, :2].copy()
    _spots(pos, finite, order, grounded, np.ascontiguousarray(airborne, bool), desc, descending is not None,
           has_bounds, np.ascontiguousarray(lo), np.ascontiguousarray(hi), _RING, float(clearance), float(sep),
           float(layer), spots)
    return spots


_RING = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 24, endpoint=False)])
_RADII = (0.5, 0.75, 1.0, 1.25)


@njit("void(float64[:, ::1], boolean[::1], int64[::1], float64[:, ::1], boolean[::1], boolean[::1], boolean, "
      "boolean, float64[::1], float64[::1], float64[:, ::1], float64, float64, float64, float64[:, ::1])",
      cache=True, nogil=True)  # compiled at import: never in the middle of a landing
def _spots(pos, finite, order, grounded, airborne, desc, use_desc, has_bounds, lo, hi, ring, clearance, sep,
           layer, spots):  # pragma: no cover - compiled; the loop over waiting drones, lowest first
    n = pos.shape[0]
    taken = np.empty((grounded.shape[0] + order.shape[0], 2))
    nt = grounded.shape[0]
    taken[:nt] = grounded
    cand = np.empty(2)
    for i in order:
        px, py = pos[i, 0], pos[i, 1]
        clear = True
        for k in range(nt):
            dx, dy = taken[k, 0] - px, taken[k, 1] - py
            if not (math.sqrt(dx * dx + dy * dy) >= clearance):
                clear = False
                break
        if clear:
            taken[nt, 0], taken[nt, 1] = px, py
            nt += 1
            continue
        found = False
        for radius in _RADII:
            for r in range(ring.shape[0]):
                cx, cy = px + radius * ring[r, 0], py + radius * ring[r, 1]
                ok = True
                for k in range(nt):
                    dx, dy = cx - taken[k, 0], cy - taken[k, 1]
                    if not (math.sqrt(dx * dx + dy * dy) >= clearance):
                        ok = False
                        break
                if ok and has_bounds:
                    ok = cx >= lo[0] and cy >= lo[1] and cx <= hi[0] and cy <= hi[1]
                if ok:
                    for j in range(n):
                        if j == i or not finite[j]:
                            continue
                        near = airborne[j] and abs(pos[j, 2] - pos[i, 2]) < layer
                        if near or (use_desc and desc[j]):
                            dx, dy = cx - pos[j, 0], cy - pos[j, 1]
                            if not (math.sqrt(dx * dx + dy * dy) >= sep):
                                ok = False
                                break
                if ok:
                    cand[0], cand[1] = cx, cy
                    found = True
                    break
            if found:
                break
        if found:
            spots[i, 0], spots[i, 1] = cand[0], cand[1]
            taken[nt, 0], taken[nt, 1] = cand[0], cand[1]
            nt += 1
        else:
            spots[i, 0] = spots[i, 1] = np.nan  # no clear spot yet: hold and wait
