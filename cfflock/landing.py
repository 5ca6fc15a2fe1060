"""Staggered landing: a drone descends only when no airborne drone is below it in its column.

SPC's cohesion and separation are 3-D, so a flock spreads vertically too (hover9: about 0.3–2.4 m) and
two drones can share nearly the same xy at different heights. Landing everyone at once would close
that vertical gap to zero at touchdown; landing the lowest of each column first avoids it. Pure.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cfflock.landing_grid import DENSE_MAX, grid_shape, neighbour_lists, pairs_within
from cfflock.landing_spots import RADII, RING, search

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
    A drone with a non-finite position neither blocks nor is blocked. Large flocks test only the pairs a
    grid finds within `r_xy` (cfflock.near); the answer is the all-pairs one.
    """
    pos = np.ascontiguousarray(pos, dtype=np.float64).reshape(-1, 3)
    n = len(pos)
    waiting = np.ascontiguousarray(waiting, bool)
    airborne = np.ascontiguousarray(airborne, bool)
    blocked = np.zeros(n, bool)
    if n > DENSE_MAX:
        rows = np.flatnonzero(np.isfinite(pos).all(axis=1) & (waiting | airborne))
        pairs = pairs_within(pos[:, :2], rows, r_xy)
    else:
        pairs = np.zeros((0, 2), np.int64)
    _blocked(pos, waiting, airborne, float(r_xy), float(Z_MARGIN_M), n <= DENSE_MAX, pairs, blocked)
    return waiting & ~blocked


@njit(cache=True, nogil=True, inline="always")
def _blocks(pos, i, j, r_xy, z_margin):  # pragma: no cover - compiled: does airborne j block waiting i?
    dx, dy = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1]
    dz = pos[i, 2] - pos[j, 2]  # > 0: j is below i
    below = dz > z_margin or (abs(dz) <= z_margin and j < i)
    return math.sqrt(dx * dx + dy * dy) < r_xy and below


@njit("void(float64[:, ::1], boolean[::1], boolean[::1], float64, float64, boolean, int64[:, ::1], boolean[::1])",
      cache=True, nogil=True)
def _blocked(pos, waiting, airborne, r_xy, z_margin, dense, pairs, out):  # pragma: no cover - compiled
    n = pos.shape[0]
    if dense:
        for i in range(n):
            if waiting[i]:
                for j in range(n):
                    if j != i and airborne[j] and _blocks(pos, i, j, r_xy, z_margin):
                        out[i] = True
                        break
        return
    for k in range(pairs.shape[0]):
        a, b = pairs[k, 0], pairs[k, 1]
        if waiting[a] and airborne[b] and not out[a] and _blocks(pos, a, b, r_xy, z_margin):
            out[a] = True
        if waiting[b] and airborne[a] and not out[b] and _blocks(pos, b, a, r_xy, z_margin):
            out[b] = True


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
    by_z = np.argsort(pos[:, 2], kind="stable")
    order = np.ascontiguousarray(by_z[(np.asarray(waiting, bool) & finite)[by_z]], dtype=np.int64)
    desc = np.zeros(n, bool) if descending is None else np.ascontiguousarray(descending, bool)
    has_bounds = bounds is not None
    lo = np.asarray(bounds[0], float) if has_bounds else np.zeros(2)
    hi = np.asarray(bounds[1], float) if has_bounds else np.zeros(2)
    pref = np.full((n, 2), np.nan) if prefer is None else np.ascontiguousarray(prefer, dtype=np.float64)
    every = np.zeros(n, bool) if everywhere is None else np.ascontiguousarray(everywhere, bool)
    spots = pos[:, :2].copy()
    if not len(order):
        return spots
    # the grids cover the drones and the ground spots; a candidate outside falls into an edge cell, still found
    tlo, tcell, tnx, tny = grid_shape(np.concatenate([pos[:, :2], grounded]), max(clearance, 0.05))
    dlo, dcell, dnx, dny = grid_shape(pos[:, :2], max(sep, 0.05))
    search(pos, finite, order, grounded, np.ascontiguousarray(airborne, bool), desc, descending is not None,
           every, has_bounds, np.ascontiguousarray(lo), np.ascontiguousarray(hi), RING, RADII, float(clearance),
           float(sep), float(layer), pref, tlo, tcell, tnx, tny, dlo, dcell, dnx, dny, spots)
    return spots


KEEP_APART_M = 0.45  # queued drones closer than this (3-D) to an airborne drone are pushed apart
KEEP_APART_FLOOR_M = 0.5  # ... never below this height (or their held height, if lower)


@njit(cache=True, nogil=True, inline="always")
def _finite_row(a, i):  # pragma: no cover - compiled
    return math.isfinite(a[i, 0]) and math.isfinite(a[i, 1]) and math.isfinite(a[i, 2])


@njit("void(float64[:, ::1], float64[:, ::1], boolean[::1], boolean[::1], float64, float64, boolean, int64[::1], "
      "int64[::1], float64[:, ::1])", cache=True, nogil=True)
def _keep_apart(pos, hold, active, others, radius, floor, dense, start, nbr, out):  # pragma: no cover - compiled
    n = pos.shape[0]
    for i in range(n):
        out[i, 0], out[i, 1], out[i, 2] = hold[i, 0], hold[i, 1], hold[i, 2]
        if not active[i] or not _finite_row(pos, i) or not _finite_row(hold, i):
            continue
        px = py = pz = 0.0
        m = n if dense else start[i + 1] - start[i]
        for q in range(m):  # ascending j either way: the sums below are the all-pairs ones
            j = q if dense else nbr[start[i] + q]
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
        m2 = math.sqrt(px * px + py * py + pz * pz)
        if m2 > radius:
            px, py, pz = px * radius / m2, py * radius / m2, pz * radius / m2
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
    holds coincide settle 2/3 `radius` apart. Drones not active keep their hold (rows copied). Large
    flocks sum over the neighbours a grid finds within `radius`, in the same order: the same sums."""
    pos = np.ascontiguousarray(pos, dtype=np.float64).reshape(-1, 3)
    hold = np.ascontiguousarray(hold, dtype=np.float64).reshape(-1, 3)
    active = np.ascontiguousarray(active, bool)
    others = np.ascontiguousarray(others, bool)
    n = len(pos)
    out = np.empty_like(hold)
    dense = n <= DENSE_MAX
    if dense:
        start, nbr = np.zeros(1, np.int64), np.zeros(0, np.int64)
    else:
        rows = np.flatnonzero(np.isfinite(pos).all(axis=1) & (active | others))
        start, nbr = neighbour_lists(n, pairs_within(pos, rows, radius))
    _keep_apart(pos, hold, active, others, float(radius), float(floor), dense, start, nbr, out)
    return out
