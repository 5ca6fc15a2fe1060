"""What the loop's control step calls: the sensing model (who sees what) and the controller.

Both are passed in, so a test, the fault injector or a benchmark wraps or replaces them without touching
the loop: a controller is any callable with the `Controller` signature; the default is the mission's own
SPC or PFC batch call.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from cfflock.controller import controller_batch
from cfflock.mission import Mission


class Controller(Protocol):
    def __call__(self, t: float, idx: np.ndarray, views: np.ndarray, target: np.ndarray,
                 obstacles: np.ndarray) -> np.ndarray:
        """Set-points (m, 3) for the flock members `idx` (mission indices, the rows of `views` and of the
        result) at mission time `t`; `views` is (m, 3) or (m, m, 3) as in `cfflock.controller.spc_batch`.
        Raising is allowed: the loop lands the flock."""
        ...


def mission_controller(mission: Mission) -> Controller:
    """The mission's controller (spc | pfc) with its parameters, as one batched call per tick."""
    kind, params = mission.controller, mission.params

    def batch(t: float, idx: np.ndarray, views: np.ndarray, target: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
        return controller_batch(kind, views, target, obstacles, params)

    return batch


class Views(Protocol):
    def views(self, est: np.ndarray, t: float) -> np.ndarray:
        """What the drones see of each other: (n, 3) (all alike) or (n, n, 3) (`[i, j]`: j as seen by i)."""
        ...


class SharedViews:
    """Every drone sees the estimates the radio delivered (real flights, LPS noise in the simulation)."""

    def views(self, est: np.ndarray, t: float) -> np.ndarray:
        return est


class PaperViews:
    """The paper's sensing: each drone sees every other with its own clipped Gaussian offset."""

    def __init__(self, mission: Mission, seed: int) -> None:
        from cfflock.sim.noise import PaperNoise

        nz = mission.spec.sim.noise
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5EC]))
        self.noise = PaperNoise(mission.n, sigma=nz.sigma, clip_sigma=nz.clip_sigma, hold_s=nz.hold_s, rng=rng)

    def views(self, est: np.ndarray, t: float) -> np.ndarray:
        return self.noise.views(est, t)
