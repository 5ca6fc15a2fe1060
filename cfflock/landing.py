"""Staggered landing: a drone descends only when no airborne drone is below it in its column.

SPC's cohesion and separation are 3-D, so a flock spreads vertically too (hover9: about 0.3–2.4 m) and
two drones can share nearly the same xy at different heights. Landing everyone at once would close
that vertical gap to zero at touchdown; landing the lowest of each column first avoids it. Pure.
"""

from __future__ import annotations

import numpy as np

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
    pos = np.asarray(pos, float).reshape(-1, 3)
    spots = pos[:, :2].copy()
    taken = [np.asarray(grounded_xy, float).reshape(-1, 2)]
    taken[0] = taken[0][np.all(np.isfinite(taken[0]), axis=1)]
    order = [int(i) for i in np.argsort(pos[:, 2], kind="stable") if waiting[i] and np.all(np.isfinite(pos[i]))]
    ring = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 24, endpoint=False)])
    for i in order:
        occupied = np.vstack(taken)
        p = pos[i, :2]
        if not len(occupied) or np.min(np.linalg.norm(occupied - p, axis=1)) >= clearance:
            taken.append(p[None])
            continue
        others = airborne.copy()
        others[i] = False
        same_layer = others & (np.abs(pos[:, 2] - pos[i, 2]) < layer)
        if descending is not None:
            same_layer |= descending & (np.arange(len(pos)) != i)
        same_layer &= np.all(np.isfinite(pos), axis=1)
        best = None
        for radius in (0.5, 0.75, 1.0, 1.25):
            cand = p + radius * ring
            ok = np.all(np.linalg.norm(cand[:, None] - occupied[None], axis=-1) >= clearance, axis=1)
            if bounds is not None:
                ok &= np.all((cand >= bounds[0]) & (cand <= bounds[1]), axis=1)
            if same_layer.any():
                ok &= np.all(np.linalg.norm(cand[:, None] - pos[same_layer, None, :2].transpose(1, 0, 2),
                                            axis=-1) >= sep, axis=1)
            if ok.any():
                best = cand[np.flatnonzero(ok)[0]]
                break
        if best is not None:
            spots[i] = best
            taken.append(best[None])
        else:
            spots[i] = np.nan  # no clear spot yet: hold and wait
    return spots
