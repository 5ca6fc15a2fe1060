"""The landing-spot search of `cfflock.landing.landing_spots`, compiled, on uniform grids.

Each waiting drone (lowest first) keeps its own xy if no spot on the ground is within `clearance`, else
takes last tick's side-step target while it stays free, else the first free point of the rings around it.
"Free" is a conjunction of distance tests against the ground spots, the airborne drones and the side-steps
granted this tick. The all-pairs version ran every test against every drone: a 1000-drone queue meant
10⁹ tests on the tick the queue formed. Here the ground spots and the drones sit in linked-list grids
(`cfflock.landing_grid`) and a test looks only at the cells a failing item could be in (within the test's
distance of the point or of the way there, plus a margin for rounding); an item outside passes the test by
construction. The verdicts, and so the spots, are the all-pairs ones (tests/test_landing.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cfflock.landing_grid import grid_add, grid_build, grid_cell

RING = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 24, endpoint=False)])
RADII = np.array([0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0])
SLACK = 1e-6  # m: a grid query reaches this much beyond the test's distance


@njit(cache=True, nogil=True, inline="always")
def _pt_seg(qx, qy, ax, ay, bx, by):  # pragma: no cover - compiled: distance of q from segment a-b
    vx, vy = bx - ax, by - ay
    L2 = vx * vx + vy * vy
    u = 0.0 if L2 <= 0.0 else min(1.0, max(0.0, ((qx - ax) * vx + (qy - ay) * vy) / L2))
    dx, dy = ax + u * vx - qx, ay + u * vy - qy
    return math.sqrt(dx * dx + dy * dy)


@njit(cache=True, nogil=True, inline="always")
def _seg_seg(ax, ay, bx, by, cx, cy, dx, dy):  # pragma: no cover - compiled: distance of segments a-b, c-d
    d1 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    d2 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
    d3 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
    d4 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
    if ((d1 > 0 and d2 < 0) or (d1 < 0 and d2 > 0)) and ((d3 > 0 and d4 < 0) or (d3 < 0 and d4 > 0)):
        return 0.0
    return min(min(_pt_seg(ax, ay, cx, cy, dx, dy), _pt_seg(bx, by, cx, cy, dx, dy)),
               min(_pt_seg(cx, cy, ax, ay, bx, by), _pt_seg(dx, dy, ax, ay, bx, by)))


@njit(cache=True, nogil=True, inline="always")
def _any_taken_near(x, y, taken, thead, tnext, tlo, tcell, tnx, tny, clearance):  # pragma: no cover - compiled
    """Is a taken spot closer than `clearance` to (x, y)?"""
    r = clearance + SLACK
    x0, y0 = grid_cell(x - r, y - r, tlo, tcell, tnx, tny)
    x1, y1 = grid_cell(x + r, y + r, tlo, tcell, tnx, tny)
    for cy in range(y0, y1 + 1):
        for cx in range(x0, x1 + 1):
            k = thead[cy * tnx + cx]
            while k >= 0:
                dx, dy = x - taken[k, 0], y - taken[k, 1]
                if not (math.sqrt(dx * dx + dy * dy) >= clearance):
                    return True
                k = tnext[k]
    return False


@njit(cache=True, nogil=True, inline="always")
def _near(i, j, pos, airborne, every, desc, use_desc, layer):  # pragma: no cover - compiled
    """Does drone j count for drone i's side-step: at its height (or lost: at any height), or descending?"""
    return (airborne[j] and abs(pos[j, 2] - pos[i, 2]) < layer) or every[j] or (use_desc and desc[j])


@njit(cache=True, nogil=True)
def _free(cx, cy, i, pos, airborne, desc, use_desc, every, has_bounds, lo, hi, clearance, sep, layer, paths, npth,
          taken, thead, tnext, tlo, tcell, tnx, tny, dhead, dnext, dlo, dcell, dnx, dny):  # pragma: no cover
    """May drone i side-step to (cx, cy)? (compiled; see the module docstring)"""
    if _any_taken_near(cx, cy, taken, thead, tnext, tlo, tcell, tnx, tny, clearance):
        return False
    if has_bounds and not (cx >= lo[0] and cy >= lo[1] and cx <= hi[0] and cy <= hi[1]):
        return False
    px, py = pos[i, 0], pos[i, 1]
    r = sep + SLACK  # a drone further than sep from the whole way there passes both tests below
    # first the drones near the point itself (the usual reason a point is not free: a cheap, early no)
    x0, y0 = grid_cell(cx - r, cy - r, dlo, dcell, dnx, dny)
    x1, y1 = grid_cell(cx + r, cy + r, dlo, dcell, dnx, dny)
    for gy in range(y0, y1 + 1):
        for gx in range(x0, x1 + 1):
            j = dhead[gy * dnx + gx]
            while j >= 0:
                if j != i and _near(i, j, pos, airborne, every, desc, use_desc, layer):
                    dx, dy = cx - pos[j, 0], cy - pos[j, 1]
                    if not (math.sqrt(dx * dx + dy * dy) >= sep):
                        return False
                j = dnext[j]
    # then the way there: only the cells a drone within sep of the segment can be in
    x0, y0 = grid_cell(min(px, cx) - r, min(py, cy) - r, dlo, dcell, dnx, dny)
    x1, y1 = grid_cell(max(px, cx) + r, max(py, cy) + r, dlo, dcell, dnx, dny)
    reach = r + dcell * 0.7072  # a cell's centre to its farthest point, rounded up
    for gy in range(y0, y1 + 1):
        for gx in range(x0, x1 + 1):
            if _pt_seg(dlo[0] + (gx + 0.5) * dcell, dlo[1] + (gy + 0.5) * dcell, px, py, cx, cy) > reach:
                continue
            j = dhead[gy * dnx + gx]
            while j >= 0:
                if j != i:
                    if _near(i, j, pos, airborne, every, desc, use_desc, layer):
                        dx, dy = cx - pos[j, 0], cy - pos[j, 1]
                        if not (math.sqrt(dx * dx + dy * dy) >= sep):
                            return False
                        # the way there too: never closer than sep, or than the two are now
                        now = math.sqrt((px - pos[j, 0]) ** 2 + (py - pos[j, 1]) ** 2)
                        if not (_pt_seg(pos[j, 0], pos[j, 1], px, py, cx, cy) >= min(sep, now)):
                            return False
                j = dnext[j]
    for q in range(npth):  # and clear of the side-steps already granted this tick at this altitude
        j = int(paths[q, 4])
        if abs(pos[j, 2] - pos[i, 2]) >= layer:
            continue
        # segments whose boxes are more than sep apart are more than sep apart
        if (min(px, cx) - r > max(paths[q, 0], paths[q, 2]) or max(px, cx) + r < min(paths[q, 0], paths[q, 2])
                or min(py, cy) - r > max(paths[q, 1], paths[q, 3]) or max(py, cy) + r < min(paths[q, 1], paths[q, 3])):
            continue
        now = math.sqrt((px - pos[j, 0]) ** 2 + (py - pos[j, 1]) ** 2)
        if not (_seg_seg(px, py, cx, cy, paths[q, 0], paths[q, 1], paths[q, 2], paths[q, 3]) >= min(sep, now)):
            return False
    return True


@njit("void(float64[:, ::1], boolean[::1], int64[::1], float64[:, ::1], boolean[::1], boolean[::1], boolean, "
      "boolean[::1], boolean, float64[::1], float64[::1], float64[:, ::1], float64[::1], float64, float64, float64, "
      "float64[:, ::1], float64[::1], float64, int64, int64, float64[::1], float64, int64, int64, float64[:, ::1])",
      cache=True, nogil=True)  # compiled at import: never mid-landing
def search(pos, finite, order, grounded, airborne, desc, use_desc, every, has_bounds, lo, hi, ring, radii, clearance,
           sep, layer, prefer, tlo, tcell, tnx, tny, dlo, dcell, dnx, dny, spots):  # pragma: no cover - compiled
    """Fill `spots` for the waiting drones `order` (lowest first); see the module docstring."""
    ng = grounded.shape[0]
    taken = np.empty((ng + order.shape[0], 2))
    taken[:ng] = grounded
    ok_g = np.ones(ng, np.bool_)
    thead, tnext = grid_build(grounded, ok_g, tlo, tcell, tnx, tny, taken.shape[0])
    dhead, dnext = grid_build(pos[:, :2], finite, dlo, dcell, dnx, dny, pos.shape[0])
    nt = ng
    paths = np.empty((order.shape[0], 5))  # side-steps granted this tick: x0, y0, x1, y1, drone
    npth = 0
    for i in order:
        px, py = pos[i, 0], pos[i, 1]
        if not _any_taken_near(px, py, taken, thead, tnext, tlo, tcell, tnx, tny, clearance):
            taken[nt, 0], taken[nt, 1] = px, py
            grid_add(thead, tnext, nt, px, py, tlo, tcell, tnx, tny)
            nt += 1
            continue
        found = False
        cx, cy = prefer[i, 0], prefer[i, 1]
        if math.isfinite(cx) and math.isfinite(cy):  # keep last tick's target while it stays free
            found = _free(cx, cy, i, pos, airborne, desc, use_desc, every, has_bounds, lo, hi, clearance, sep, layer,
                          paths, npth, taken, thead, tnext, tlo, tcell, tnx, tny, dhead, dnext, dlo, dcell, dnx, dny)
        if not found:
            for radius in radii:
                for r in range(ring.shape[0]):
                    cx, cy = px + radius * ring[r, 0], py + radius * ring[r, 1]
                    if _free(cx, cy, i, pos, airborne, desc, use_desc, every, has_bounds, lo, hi, clearance, sep,
                             layer, paths, npth, taken, thead, tnext, tlo, tcell, tnx, tny, dhead, dnext, dlo, dcell,
                             dnx, dny):
                        found = True
                        break
                if found:
                    break
        if found:
            spots[i, 0], spots[i, 1] = cx, cy
            taken[nt, 0], taken[nt, 1] = cx, cy
            grid_add(thead, tnext, nt, cx, cy, tlo, tcell, tnx, tny)
            nt += 1
            paths[npth, 0], paths[npth, 1], paths[npth, 2], paths[npth, 3] = px, py, cx, cy
            paths[npth, 4] = i
            npth += 1
        else:
            spots[i, 0] = spots[i, 1] = np.nan  # no clear spot yet: hold and wait
