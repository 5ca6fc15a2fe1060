"""Staggered landing: a drone descends only when no airborne drone is below it in its column.

SPC's cohesion and separation are 3-D, so a flock spreads vertically too (hover9: about 0.3–2.4 m) and
two drones can share nearly the same xy at different heights. Landing everyone at once would close
that vertical gap to zero at touchdown; landing the lowest of each column first avoids it. Pure.
"""

from __future__ import annotations

import numpy as np

COLUMN_RADIUS_M = 0.5  # xy distance within which drones share a column (2 r_drone + downwash margin)
Z_MARGIN_M = 0.05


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
