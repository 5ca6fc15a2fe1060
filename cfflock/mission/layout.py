"""Where a generated flock starts: the paper's grids for the sizes it names, a generated grid for any other.

A generated grid serves both the ground (spawn) and the hover (start) positions, so every take-off is
vertical. Its spacing keeps two neighbours at least dist_thr apart after the hover jitter has moved both
(the worst case of two uniform offsets of `jitter` per axis is 2·√2·jitter), and never below 0.5 m
unless the mission sets `flock.spacing`. The grid is centred on the flock's first target (else the fence's
centre), shifted to lie inside the fence's margin by the jitter (so a jittered hover position stays
inside), and skips every cell too close to an obstacle; a flock
that cannot fit is refused with the sizes that do not match.
"""

from __future__ import annotations

import math

import numpy as np

from cfflock.errors import MissionError
from cfflock.mission.schema import FlockGenerator, GridLayout

MIN_SPACING_M = 0.5
JITTER_SLACK_M = 0.02  # on top of the jitter's worst case, so rounding never lands on dist_thr exactly
OBSTACLE_SLACK_M = 0.1  # a generated cell keeps this much beyond clear_thr from every obstacle


def paper_grid(layout: GridLayout, n: int) -> np.ndarray:
    i = np.arange(n)
    return np.stack([(i % layout.columns) * layout.spacing + layout.origin[0],
                     (i // layout.columns) * layout.spacing + layout.origin[1]], axis=1)


def generated_spacing(f: FlockGenerator, dist_thr: float) -> float:
    if f.spacing is not None:
        return f.spacing
    return max(MIN_SPACING_M, dist_thr + 2.0 * math.sqrt(2.0) * f.jitter + JITTER_SLACK_M)


def flock_grid(f: FlockGenerator, lo: np.ndarray, hi: np.ndarray, centre: np.ndarray, obstacles: np.ndarray,
               clear: float, dist_thr: float, where: str) -> tuple[np.ndarray, np.ndarray]:
    """(spawn xy, hover xy) of the flock's `size` drones, both (n, 2); `lo`/`hi` are the fence's xy inside its
    margin, `clear` the distance a drone keeps from an obstacle's edge (r_drone + r_safety)."""
    n = f.size
    if n in f.layouts:
        lay = f.layouts[n]
        return paper_grid(lay.spawn, n), paper_grid(lay.hover, n)
    s = generated_spacing(f, dist_thr)
    lo, hi = lo + f.jitter, hi - f.jitter  # a jittered hover position stays inside the fence's margin too
    room = hi - lo
    fit = np.floor(room / s).astype(int) + 1  # cells that fit along x and y
    keep_out = obstacles[:, 2] + clear + OBSTACLE_SLACK_M + math.sqrt(2.0) * f.jitter
    cols = int(min(fit[0], max(1, math.ceil(math.sqrt(n)))))
    for rows in range(math.ceil(n / cols), int(fit[1]) + 1):
        size = np.array([(cols - 1) * s, (rows - 1) * s])
        origin = np.clip(centre - size / 2.0, lo, hi - size)
        j = np.arange(cols * rows)
        cells = origin + np.stack([j % cols, j // cols], axis=1) * s
        if len(obstacles):
            d = np.hypot(cells[:, None, 0] - obstacles[None, :, 0], cells[:, None, 1] - obstacles[None, :, 1])
            cells = cells[(d >= keep_out[None, :]).all(axis=1)]
        if len(cells) >= n:
            return cells[:n].copy(), cells[:n].copy()
    need = math.ceil(n / cols)
    raise MissionError(f"{where}: {n} drones at {s:.2f} m spacing need a {cols} x {need} grid "
                       f"({(cols - 1) * s:.1f} m x {(need - 1) * s:.1f} m) clear of the obstacles; the geofence "
                       f"inside its margin and the jitter is {room[0]:.1f} m x {room[1]:.1f} m: enlarge geofence, "
                       "lower the flock size or set flock.spacing")
