"""The all-pairs landing-spot search as it was before issue 15 (every test against every drone), kept as the
reference the grid search (cfflock/landing_spots.py) must match bit for bit. Compiled on first use."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

RING = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 24, endpoint=False)])
RADII = (0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)


@njit(cache=True, inline="always")
def _pt_seg(qx, qy, ax, ay, bx, by):  # pragma: no cover - compiled: distance of q from segment a-b
    vx, vy = bx - ax, by - ay
    L2 = vx * vx + vy * vy
    u = 0.0 if L2 <= 0.0 else min(1.0, max(0.0, ((qx - ax) * vx + (qy - ay) * vy) / L2))
    dx, dy = ax + u * vx - qx, ay + u * vy - qy
    return math.sqrt(dx * dx + dy * dy)


@njit(cache=True, inline="always")
def _seg_seg(ax, ay, bx, by, cx, cy, dx, dy):  # pragma: no cover - compiled: distance of segments a-b, c-d
    d1 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    d2 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
    d3 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
    d4 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
    if ((d1 > 0 and d2 < 0) or (d1 < 0 and d2 > 0)) and ((d3 > 0 and d4 < 0) or (d3 < 0 and d4 > 0)):
        return 0.0
    return min(min(_pt_seg(ax, ay, cx, cy, dx, dy), _pt_seg(bx, by, cx, cy, dx, dy)),
               min(_pt_seg(cx, cy, ax, ay, bx, by), _pt_seg(dx, dy, ax, ay, bx, by)))


@njit(cache=True, inline="always")
def _free(cx, cy, i, pos, finite, taken, nt, airborne, desc, use_desc, every, has_bounds, lo, hi, clearance, sep,
          layer, paths, npth):  # pragma: no cover - compiled: may drone i side-step to (cx, cy)?
    for k in range(nt):
        dx, dy = cx - taken[k, 0], cy - taken[k, 1]
        if not (math.sqrt(dx * dx + dy * dy) >= clearance):
            return False
    if has_bounds and not (cx >= lo[0] and cy >= lo[1] and cx <= hi[0] and cy <= hi[1]):
        return False
    for j in range(pos.shape[0]):
        if j == i or not finite[j]:
            continue
        # at its height (or lost: at any height), or descending through it
        near = (airborne[j] and abs(pos[j, 2] - pos[i, 2]) < layer) or every[j] or (use_desc and desc[j])
        if not near:
            continue
        dx, dy = cx - pos[j, 0], cy - pos[j, 1]
        if not (math.sqrt(dx * dx + dy * dy) >= sep):
            return False
        # the way there too: never closer than sep, or than the two are now
        now = math.sqrt((pos[i, 0] - pos[j, 0]) ** 2 + (pos[i, 1] - pos[j, 1]) ** 2)
        if not (_pt_seg(pos[j, 0], pos[j, 1], pos[i, 0], pos[i, 1], cx, cy) >= min(sep, now)):
            return False
    for q in range(npth):  # and clear of the side-steps already granted this tick at this altitude
        j = int(paths[q, 4])
        if abs(pos[j, 2] - pos[i, 2]) >= layer:
            continue
        now = math.sqrt((pos[i, 0] - pos[j, 0]) ** 2 + (pos[i, 1] - pos[j, 1]) ** 2)
        if not (_seg_seg(pos[i, 0], pos[i, 1], cx, cy, paths[q, 0], paths[q, 1], paths[q, 2], paths[q, 3])
                >= min(sep, now)):
            return False
    return True


@njit("void(float64[:, ::1], boolean[::1], int64[::1], float64[:, ::1], boolean[::1], boolean[::1], boolean, "
      "boolean[::1], boolean, float64[::1], float64[::1], float64[:, ::1], float64, float64, float64, "
      "float64[:, ::1], float64[:, ::1])", cache=True)
def _spots(pos, finite, order, grounded, airborne, desc, use_desc, every, has_bounds, lo, hi, ring, clearance, sep,
           layer, prefer, spots):  # pragma: no cover - compiled; the waiting drones, lowest first
    taken = np.empty((grounded.shape[0] + order.shape[0], 2))
    nt = grounded.shape[0]
    taken[:nt] = grounded
    paths = np.empty((order.shape[0], 5))  # side-steps granted this tick: x0, y0, x1, y1, drone
    npth = 0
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
        cx, cy = prefer[i, 0], prefer[i, 1]
        if math.isfinite(cx) and math.isfinite(cy):  # keep last tick's target while it stays free
            found = _free(cx, cy, i, pos, finite, taken, nt, airborne, desc, use_desc, every, has_bounds, lo, hi,
                          clearance, sep, layer, paths, npth)
        if not found:
            for radius in RADII:
                for r in range(ring.shape[0]):
                    cx, cy = px + radius * ring[r, 0], py + radius * ring[r, 1]
                    if _free(cx, cy, i, pos, finite, taken, nt, airborne, desc, use_desc, every, has_bounds, lo,
                             hi, clearance, sep, layer, paths, npth):
                        found = True
                        break
                if found:
                    break
        if found:
            spots[i, 0], spots[i, 1] = cx, cy
            taken[nt, 0], taken[nt, 1] = cx, cy
            nt += 1
            paths[npth, 0], paths[npth, 1], paths[npth, 2], paths[npth, 3] = px, py, cx, cy
            paths[npth, 4] = i
            npth += 1
        else:
            spots[i, 0] = spots[i, 1] = np.nan  # no clear spot yet: hold and wait


def landing_spots_all_pairs(pos, waiting, grounded_xy, airborne, descending=None, bounds=None, clearance=0.5,
                            sep=0.45, layer=0.5, prefer=None, everywhere=None):
    """`cfflock.landing.landing_spots` with the all-pairs kernel above."""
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
    pref = np.full((n, 2), np.nan) if prefer is None else np.ascontiguousarray(prefer, dtype=np.float64)
    every = np.zeros(n, bool) if everywhere is None else np.ascontiguousarray(everywhere, bool)
    spots = pos[:, :2].copy()
    _spots(pos, finite, order, grounded, np.ascontiguousarray(airborne, bool), desc, descending is not None,
           every, has_bounds, np.ascontiguousarray(lo), np.ascontiguousarray(hi), RING, float(clearance),
           float(sep), float(layer), pref, spots)
    return spots
