"""A loaded mission: the validated file resolved into arrays, as the loop, the radios and the recorder use it."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from cfflock.controller import SPCParams
from cfflock.metrics import Thresholds
from cfflock.mission.schema import Event, MissionFile


@dataclasses.dataclass(frozen=True)
class Drone:
    id: str
    uri: str
    spawn: np.ndarray  # (3,) ground position
    hover: np.ndarray  # (3,) start (hover) position


@dataclasses.dataclass(frozen=True)
class Mission:
    """A validated mission, resolved into arrays: what the loop, the radios and the recorder use."""

    path: Path
    text: str
    spec: MissionFile
    drones: tuple[Drone, ...]
    params: SPCParams
    thresholds: Thresholds
    obstacles: np.ndarray  # (k, 3) [x, y, r]
    fence_min: np.ndarray
    fence_max: np.ndarray
    timeline: tuple[Event, ...]

    @property
    def name(self) -> str:
        return self.spec.mission.name

    @property
    def n(self) -> int:
        return len(self.drones)

    @property
    def rate_hz(self) -> float:
        return self.spec.controller.rate_hz

    @property
    def controller(self) -> str:
        return self.spec.controller.type

    @property
    def llc(self) -> str:
        return self.spec.sim.llc

    @property
    def seed(self) -> int:
        return self.spec.sim.seed

    @property
    def end_time(self) -> float:
        """Last timeline event plus the landing time: after this the loop waits only for touchdown."""
        last = self.timeline[-1]
        return last.t + (last.duration if last.action in ("land", "takeoff", "goto_start") else 0.0)

    def metrics_window(self) -> tuple[float, float]:
        if self.spec.metrics_window is not None:
            return self.spec.metrics_window
        start = next((e.t for e in self.timeline if e.action == "metrics_start"), None)
        stop = next((e.t for e in self.timeline if e.action == "metrics_stop"), None)
        flock = next((e.t for e in self.timeline if e.action == "enable_controller"), 0.0)
        land = next((e.t for e in self.timeline if e.action == "land"), math.inf)
        return (start if start is not None else flock, stop if stop is not None else land)

    def summary_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "path": str(self.path),
            "controller": self.controller,
            "llc": self.llc,
            "seed": self.seed,
            "rate_hz": self.rate_hz,
            "drones": [{"id": d.id, "uri": d.uri} for d in self.drones],
            "fence": {"min": self.fence_min.tolist(), "max": self.fence_max.tolist()},
            "obstacles": self.obstacles.tolist(),
            "thresholds": dataclasses.asdict(self.thresholds),
        }
