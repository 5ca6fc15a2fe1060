"""What the loop's control step calls: the sensing model (who sees what) and the controller.

Both are passed in, so a test, the fault injector or a benchmark wraps or replaces them without touching
the loop: a controller is any callable with the `Controller` signature; the default is the mission's own
controller (any registered one: SPC, PFC, Reynolds, Olfati-Saber, a plug-in) behind `RegisteredController`.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from cfflock.controller import Observation, VelocityEstimator
from cfflock.errors import UsageError
from cfflock.mission import Mission

#: bandwidth (rad/s) of the shared velocity estimator for controllers whose Params have no `vel_wn`
DEFAULT_VEL_WN = 4.0


class Controller(Protocol):
    def __call__(self, t: float, idx: np.ndarray, views: np.ndarray, target: np.ndarray,
                 obstacles: np.ndarray) -> np.ndarray:
        """Set-points (m, 3) for the flock members `idx` (mission indices, the rows of `views` and of the
        result) at mission time `t`; `views` is (m, 3) or (m, m, 3) as in `cfflock.controller.spc_batch`.
        Raising is allowed: the loop lands the flock."""
        ...


class RegisteredController:
    """A registered controller class as the loop's `Controller`: one instance per run (its state starts
    fresh, so a run is a function of mission, seed and flags), the time step since its previous tick, the
    shared velocity estimator when the class asks for velocities (the loop runs it as a guest,
    `cfflock.flight.guest`: under a deadline, on read-only copies, its answer's shape checked)."""

    def __init__(self, mission: Mission) -> None:
        cls = mission.controller_class
        self.name = mission.controller
        try:
            self.ctl: Any = cls(mission.params, mission.n)
        except (Exception, SystemExit) as exc:  # a plug-in's constructor: a mistake in it, not a flight to fly
            raise UsageError(f"controller {self.name!r}: its constructor raised {type(exc).__name__}: "
                             f"{str(exc).splitlines()[0] if str(exc) else '(no message)'}") from None
        self.period = 1.0 / mission.rate_hz
        self.t_prev: float | None = None
        self.velocities: VelocityEstimator | None = None
        if getattr(cls, "needs_velocities", False):
            wn = float(getattr(mission.params, "vel_wn", DEFAULT_VEL_WN))
            self.velocities = VelocityEstimator(mission.n, wn=wn)

    def __call__(self, t: float, idx: np.ndarray, views: np.ndarray, target: np.ndarray,
                 obstacles: np.ndarray) -> np.ndarray:
        dt = self.period if self.t_prev is None or not t > self.t_prev else t - self.t_prev
        self.t_prev = t
        vel = None if self.velocities is None else self.velocities.update(t, idx, views)
        return self.ctl.step(Observation(t, dt, idx, views, target, obstacles, vel))


def mission_controller(mission: Mission) -> Controller:
    """The mission's controller with its parameters, as one batched call per tick."""
    return RegisteredController(mission)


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
