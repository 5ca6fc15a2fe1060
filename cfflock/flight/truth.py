"""Whole-flight truth: the closest airborne pair and the deepest fence and obstacle excursions over every tick.

The metric window (`MetricsWindow`) judges the flock while it flocks, as the paper does; the bench keeps
those numbers. A user asking "did two drones ever come close, did one ever leave the fence" needs the whole
flight, take-off and landing included, and all drones, flock members or not. `FlightTruth` keeps that on
ground truth where the radio has it (simulation) and on the accepted estimates otherwise (hardware),
saying which (`flight_truth`). Its figures are new keys of `RunResult.to_json()` and so of `sim --json` and
the log's closing `/summary`. The closest pair is `metrics.closest_pair` (grid candidate pairs for large flocks); a
drone without a finite position is left out of it (the all-pairs matrix it replaced skipped the tick).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cfflock.flight.observers import Observer, TickRecord
from cfflock.metrics import closest_pair
from cfflock.mission import Mission

AIRBORNE_Z_M = 0.3  # a pair counts when one of the two is above this (take-off, touchdown and the ground excepted)


class FlightTruth(Observer):
    """See the module docstring; `see` takes one (n, 3) position array (the fault matrix feeds it after a run)."""

    def __init__(self, mission: Mission) -> None:
        self.ids = [d.id for d in mission.drones]
        self.lo, self.hi = mission.fence_min, mission.fence_max
        self.obstacles = mission.obstacles
        self.r_drone = mission.r_drone
        self.source: str | None = None
        self.min_pair, self.min_pair_t = math.inf, math.nan
        self.min_pair_ids: list[str] = []
        self.max_fence, self.max_fence_t, self.max_fence_id = 0.0, math.nan, ""
        self.min_clear, self.max_obstacle, self.max_obstacle_t = math.inf, 0.0, math.nan

    def on_tick(self, rec: TickRecord) -> None:
        if rec.truth is not None:
            self.source = "truth"
            self.see(rec.truth, rec.t)
        else:
            self.source = self.source or "estimate"
            self.see(rec.est, rec.t)

    def see(self, p: np.ndarray, t: float = math.nan) -> None:
        air = p[:, 2] > AIRBORNE_Z_M
        if air.any():
            d, i, j = closest_pair(p, air)  # O(n + pairs): grid candidates above 200 drones
            if d < self.min_pair:
                self.min_pair, self.min_pair_t, self.min_pair_ids = d, t, [self.ids[i], self.ids[j]]
            if len(self.obstacles):
                q = p[air]
                c = np.linalg.norm(q[:, None, :2] - self.obstacles[None, :, :2], axis=-1)
                self.min_clear = min(self.min_clear, float(c.min()))
                depth = float((self.obstacles[None, :, 2] + self.r_drone - c).max())
                if depth > self.max_obstacle:
                    self.max_obstacle, self.max_obstacle_t = depth, t
        out = np.maximum(self.lo - p, p - self.hi).max(axis=1)
        k = int(np.argmax(out))
        if out[k] > self.max_fence:
            self.max_fence, self.max_fence_t, self.max_fence_id = float(out[k]), t, self.ids[k]

    def to_json(self) -> dict[str, Any]:
        """The new `RunResult.to_json()` keys (None where a figure is undefined)."""

        def num(x: float, nd: int = 4) -> float | None:
            return round(float(x), nd) if math.isfinite(x) else None

        return {
            "flight_truth": self.source,  # "truth" (simulation), "estimate" (hardware) or None (no tick)
            "flight_min_pair_m": num(self.min_pair),
            "flight_min_pair_t": num(self.min_pair_t, 3),
            "flight_min_pair_drones": self.min_pair_ids or None,
            "flight_max_fence_excursion_m": num(self.max_fence),
            "flight_max_fence_excursion_drone": self.max_fence_id or None,
            "flight_max_fence_excursion_t": num(self.max_fence_t, 3),
            "flight_min_clear_obj_m": num(self.min_clear),
            "flight_max_obstacle_excursion_m": num(self.max_obstacle) if len(self.obstacles) else None,
            "flight_max_obstacle_excursion_t": num(self.max_obstacle_t, 3),
        }
