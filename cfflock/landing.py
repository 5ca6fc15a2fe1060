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
                  layer: float = SIDESTEP_LAYER_M, prefer: np.ndarray | None = None,
                  everywhere: np.ndarray | None = None) -> np.ndarray:
    """Where each waiting drone should touch down.

    Its own xy when that is at least `clearance` from every drone on (or about to reach) the ground;
    otherwise a side-step target, chosen lowest drone first: last tick's target (`prefer`, (n, 2), NaN: none)
    while it stays free, else the first free point of rings of radius 0.5–5 m around the drone. Free means:
    `clearance` from the ground spots and the spots already given to other waiting drones; inside `bounds`
    (xy min, xy max: the fence shrunk by its margin); at least `sep` in xy from every `descending` drone and
    from every other airborne drone within `layer` of its height; and the straight way there keeps `sep`
    (or the distance the two have now, if smaller) from those drones at its height and from the side-steps
    already granted this tick at that height. The way also keeps `sep` (or the distance now) from every
    `descending` drone, whatever its height: a drone coming down passes through the side-stepper's altitude
    (a loop stall at take-off: a side-step 0.55 m toward a descending neighbour came to 0.122 m in ground
    truth). Drones marked `everywhere` (lost: height unknown, a cylinder) count as airborne at every height.
    With no free point the drone gets NaN and waits where it is (it is not at a clear spot, so it does not
    descend).

    Why each part (measured over 66 dense 30-drone landings, docs/safety.md): targets re-chosen every tick
    swung with the moving flock, so two side-stepping drones crossed paths (0.015 m) and a lone drone could
    chase a target that moved with it until the landing timed out; rings up to 1.25 m found no free point
    beside 29 landed drones (battery landings after 2 minutes of waiting).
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
    pref = np.full((n, 2), np.nan) if prefer is None else np.ascontiguousarray(prefer, dtype=np.float64)
    every = np.zeros(n, bool) if everywhere is None else np.ascontiguousarray(everywhere, bool)
    spots = pos[:, :2].copy()
    _spots(pos, finite, order, grounded, np.ascontiguousarray(airborne, bool), desc, descending is not None,
           every, has_bounds, np.ascontiguousarray(lo), np.ascontiguousarray(hi), _RING, float(clearance),
           float(sep), float(layer), pref, spots)
    return spots


_RING = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 24, endpoint=False)])
_RADII = (0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)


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
      "float64[:, ::1], float64[:, ::1])", cache=True, nogil=True)  # compiled at import: never mid-landing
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
            for radius in _RADII:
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


KEEP_APART_M = 0.45  # queued drones closer than this (3-D) to an airborne drone are pushed apart
KEEP_APART_FLOOR_M = 0.5  # ... never below this height (or their held height, if lower)


@njit(cache=True, nogil=True, inline="always")
def _finite_row(a, i):  # pragma: no cover - compiled
    return math.isfinite(a[i, 0]) and math.isfinite(a[i, 1]) and math.isfinite(a[i, 2])


@njit("void(float64[:, ::1], float64[:, ::1], boolean[::1], boolean[::1], float64, float64, float64[:, ::1])",
      cache=True, nogil=True)
def _keep_apart(pos, hold, active, others, radius, floor, out):  # pragma: no cover - compiled
    n = pos.shape[0]
    for i in range(n):
        out[i, 0], out[i, 1], out[i, 2] = hold[i, 0], hold[i, 1], hold[i, 2]
        if not active[i] or not _finite_row(pos, i) or not _finite_row(hold, i):
            continue
        px = py = pz = 0.0
        for j in range(n):
            if j == i or not others[j] or not _finite_row(pos, j):
                continue
            dx, dy, dz = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2]
            d = math.sqrt(dx * dx + dy * dy + dz * dz)
            if d < radius:
                if d > 1e-9:
                    k = (radius - d) / d
                    px, py, pz = px + k * dx, py + k * dy, pz + k * dz
                else:  # on top of each other: the higher index goes up
                    pz = pz + (radius if i > j else -radius)
        m = math.sqrt(px * px + py * py + pz * pz)
        if m > radius:
            px, py, pz = px * radius / m, py * radius / m, pz * radius / m
        out[i, 0], out[i, 1] = hold[i, 0] + px, hold[i, 1] + py
        out[i, 2] = max(hold[i, 2] + pz, min(hold[i, 2], floor))



def keep_apart(pos: np.ndarray, hold: np.ndarray, active: np.ndarray, others: np.ndarray,
               radius: float = KEEP_APART_M, floor: float = KEEP_APART_FLOOR_M) -> np.ndarray:
    """Held set-points of the `active` (queued) drones, each pushed away from every drone of `others` (the
    airborne: queued, side-stepping, descending) closer than `radius` in 3-D, by `radius − d` along the line
    between them (summed, at most `radius` long), and never below `floor` (or the held height if lower).

    Why (docs/safety.md): a queued drone used to hold its last flock set-point, which SPC puts up to N·ε
    (0.9 m) from the drone, so two queued drones still closed in on each other (0.16 m in ground truth)
    while nobody steered them: SPC's separation term no longer applied once they left the flock. This is
    that term for drones waiting to land: a spring with the hold as its rest point, so two drones whose
    holds coincide settle 2/3 `radius` apart. Drones not active keep their hold (rows copied)."""
    pos = np.ascontiguousarray(pos, dtype=np.float64).reshape(-1, 3)
    hold = np.ascontiguousarray(hold, dtype=np.float64).reshape(-1, 3)
    out = np.empty_like(hold)
    _keep_apart(pos, hold, np.ascontiguousarray(active, bool), np.ascontiguousarray(others, bool), float(radius),
                float(floor), out)
    return out
