"""Staggered landing: a drone descends only when no airborne drone is below it in its column.

SPC's cohesion and separation are 3-D, so a flock spreads vertically too (hover9: about 0.3–2.4 m) and
two drones can share nearly the same xy at different heights. Landing everyone at once would close
that vertical gap to zero at touchdown; landing the lowest of each column first avoids it. Pure.
"""

from __future__ import annotations

import numpy as np

COLUMN_RADIUS_M = 0.5  # xy distance within which drones share a column (2 r_drone + downwash margin)
Z_MARGIN_M = 0.05
SPOT_CLEARANCE_M = 0.4  # a landing spot keeps this xy distance from drones already on the ground
SPOT_TOLERANCE_M = 0.08  # how close to its spot a drone must be before it descends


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


def landing_spots(xy: np.ndarray, waiting: np.ndarray, grounded_xy: np.ndarray,
                  clearance: float = SPOT_CLEARANCE_M) -> np.ndarray:
    """Where each waiting drone should touch down: its own xy unless that is within `clearance` of a
    drone already on the ground, else the nearest point `clearance` away from it (a few relaxation
    passes handle several neighbours). Non-waiting rows are returned unchanged."""
    spots = np.array(xy, float).reshape(-1, 2).copy()
    g = np.asarray(grounded_xy, float).reshape(-1, 2)
    g = g[np.all(np.isfinite(g), axis=1)]
    if not len(g) or not waiting.any():
        return spots
    for i in np.flatnonzero(waiting & np.all(np.isfinite(spots), axis=1)):
        p = spots[i]
        for _ in range(6):
            d = p - g
            dist = np.linalg.norm(d, axis=1)
            k = int(np.argmin(dist))
            if dist[k] >= clearance:
                break
            u = d[k] / dist[k] if dist[k] > 1e-9 else np.array([1.0, 0.0])
            p = g[k] + u * (clearance + 1e-3)
        spots[i] = p
    return spots
