"""A loaded mission: the validated file resolved into arrays, as the loop, the radios and the recorder use it."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from cfflock.controller import SPC, SPCParams, params_dict
from cfflock.metrics import Thresholds
from cfflock.mission.schema import Event, MissionFile

#: a Crazyflie 2.1's radius (m) for the thresholds when a controller has no r_drone parameter (spc-notes §5.1)
R_DRONE = SPCParams.r_drone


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
    params: SPCParams | Any  # the controller's Params instance (SPCParams for SPC and PFC)
    thresholds: Thresholds
    obstacles: np.ndarray  # (k, 3) [x, y, r]
    fence_min: np.ndarray
    fence_max: np.ndarray
    timeline: tuple[Event, ...]
    controller_class: type = SPC  # resolved from spec.controller.type (cfflock.controllers_registry)
    controller_preset: str | None = None  # the preset `params` started from (None: the Params defaults)
    controller_source: str = "builtin"  # builtin | entry point <dist> <version> | module <file>
    notes: tuple[str, ...] = ()  # what loading left out or does not use, said by `check` (a Crazyswarm2 file's)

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
    def r_drone(self) -> float:
        """The drone radius of the thresholds: the controller's `r_drone` parameter if it has one."""
        return float(getattr(self.params, "r_drone", R_DRONE))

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
            "controller_preset": self.controller_preset,
            "controller_source": self.controller_source,
            "controller_params": params_dict(self.params),
            "llc": self.llc,
            "seed": self.seed,
            "rate_hz": self.rate_hz,
            "drones": [{"id": d.id, "uri": d.uri} for d in self.drones],
            "fence": {"min": self.fence_min.tolist(), "max": self.fence_max.tolist()},
            "obstacles": self.obstacles.tolist(),
            "thresholds": dataclasses.asdict(self.thresholds),
        }
