"""The flocking-controller interface: what every controller gets each tick and what it must return.

Why one small batched interface: the ground station (safety layer, flight loop, recorder, replay, bench) only
ever sees position set-points, so any middle-level controller that maps the flock's observed positions to
set-points can be flown, simulated and benchmarked on equal terms with SPC (docs/controllers.md).

A controller is a class with

* ``Params``: a frozen dataclass; the mission's ``controller.params`` are its fields (same one-line errors as
  every other mission key), a preset or the dataclass defaults give the rest;
* ``__init__(self, params, n)``: ``n`` drones in the mission (state arrays are indexed by mission index, since
  the flock's membership shrinks when a drone lands or is lost);
* ``step(self, obs: Observation) -> (m, 3)``: the set-points of the ``m`` flock members, row for row;
* optional class attributes ``needs_velocities`` (the harness then runs the shared `velocity.VelocityEstimator`
  and fills ``obs.velocities``), ``presets`` / ``auto_preset`` and ``param_limits`` / ``param_inf``.

`BaseController` supplies the defaults. The module is pure: arrays in, arrays out, no clock (time comes in
the observation), no I/O.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

__all__ = ["Observation", "FlockController", "BaseController", "NoParams", "SetpointIntegrator", "clip_norm",
           "neighbour_mask", "params_dict"]

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Observation:
    """One control tick as a controller sees it (the harness builds it; the controller must not mutate it).

    ``views`` is ``(m, 3)`` when every drone sees the same estimates (real flights, LPS noise) or ``(m, m, 3)``
    with ``views[i, j]`` = drone j as seen by drone i (the paper's per-observer noise). ``velocities`` has the
    shape of ``views`` (from the shared estimator, never ground truth) or is None for controllers that did not
    ask for them. Rows are the flock members ``idx`` (mission indices), in that order.
    """

    t: float  # mission time (s)
    dt: float  # s since this controller's previous tick (1 / rate on the first)
    idx: NDArray[np.intp]  # (m,) mission indices of the members
    views: Array  # (m, 3) or (m, m, 3)
    target: Array | None  # (3,) flock target, None = no target term
    obstacles: Array  # (k, 3) rows [x, y, radius], infinitely tall cylinders
    velocities: Array | None = None  # like views; None unless the controller needs_velocities

    @property
    def m(self) -> int:
        return int(self.views.shape[0])

    @property
    def shared(self) -> bool:
        return self.views.ndim == 2

    def own(self) -> Array:
        """(m, 3): each drone's own position estimate (as it sees itself)."""
        if self.shared:
            return self.views
        r = np.arange(self.m)
        return self.views[r, r]

    def relative(self) -> Array:
        """(m, m, 3): ``[i, j]`` = drone j minus drone i, both as drone i sees them."""
        if self.shared:
            return self.views[None, :, :] - self.views[:, None, :]
        return self.views - self.own()[:, None, :]

    def own_velocity(self) -> Array:
        """(m, 3): each drone's estimated velocity of itself (None-safe: zeros without velocities)."""
        if self.velocities is None:
            return np.zeros((self.m, 3))
        if self.velocities.ndim == 2:
            return self.velocities
        r = np.arange(self.m)
        return self.velocities[r, r]

    def velocity_rows(self) -> Array:
        """(m or 1, m, 3): velocities as each observer sees them (shared velocities broadcast)."""
        if self.velocities is None:
            return np.zeros((1, self.m, 3))
        return self.velocities[None] if self.velocities.ndim == 2 else self.velocities


@runtime_checkable
class FlockController(Protocol):
    """What the registry accepts (constructor convention: ``cls(params, n)``)."""

    Params: ClassVar[type]

    def step(self, obs: Observation) -> Array: ...


@dataclass(frozen=True)
class NoParams:
    """Parameters of a controller that has none."""


class BaseController:
    """Defaults for a controller class: no parameters, no presets, no velocities, keeps ``params`` and ``n``."""

    Params: ClassVar[type] = NoParams
    #: preset name -> Params instance (the mission's controller.preset)
    presets: ClassVar[Mapping[str, Any]] = MappingProxyType({})
    #: field -> (lowest, highest) accepted in the mission file
    param_limits: ClassVar[Mapping[str, tuple[float, float]]] = MappingProxyType({})
    #: fields that may also be .inf in the mission file
    param_inf: ClassVar[frozenset[str]] = frozenset()
    needs_velocities: ClassVar[bool] = False

    def __init__(self, params: Any, n: int) -> None:
        self.params = params
        self.n = n

    @classmethod
    def auto_preset(cls, llc: str) -> str | None:
        """The preset `preset: auto` means for the mission's LLC; None = the Params defaults."""
        return None

    def step(self, obs: Observation) -> Array:  # pragma: no cover - interface
        raise NotImplementedError


def clip_norm(x: Array, limit: float) -> Array:
    """Rows of x (..., 3) scaled down to length <= limit (direction kept); limit = inf leaves them."""
    if not np.isfinite(limit):
        return x
    n = np.sqrt((x * x).sum(-1))
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(n > limit, limit / n, 1.0)
    return x * s[..., None]


def neighbour_mask(dist: Array, r: float) -> NDArray[np.bool_]:
    """(m, m) neighbours: strictly closer than r, never oneself, never a non-finite view (NaN compares False)."""
    mask = dist < r
    np.fill_diagonal(mask, False)
    return mask


class SetpointIntegrator:
    """Turns the accelerations of a double-integrator flocking law into position set-points.

    Reynolds boids and Olfati-Saber's algorithms command accelerations; the Crazyflie takes positions. Each
    drone keeps a reference r and its velocity v (the controller's own state, by mission index):
    a <- clip(a, a_max); v <- clip(v + a dt, v_max); r <- r + v dt; r <- p + clip(r - p, lead_max). The LLC
    tracks the moving reference with zero steady-state velocity error whatever its gains, so v is the
    velocity the drone flies (the lag of the LLC aside) and the law needs no model of the LLC. The leash
    lead_max keeps r near the observed position p when the drone cannot follow (a clamp, an obstacle), so
    the reference never winds up. A drone seen for the first time starts at r = p, v = 0.
    """

    def __init__(self, n: int, v_max: float, a_max: float, lead_max: float) -> None:
        self.r = np.zeros((n, 3))
        self.v = np.zeros((n, 3))
        self.seen = np.zeros(n, bool)
        self.v_max, self.a_max, self.lead_max = v_max, a_max, lead_max

    def velocity(self, idx: NDArray[np.intp], p: Array) -> Array:
        """(m, 3) the members' current reference velocities (zero for drones not seen yet)."""
        return np.where(self.seen[idx, None], self.v[idx], 0.0)

    def step(self, idx: NDArray[np.intp], p: Array, a: Array, dt: float) -> Array:
        """Integrate accelerations a (m, 3) of the members idx observed at p (m, 3); returns the references."""
        new = ~self.seen[idx]
        r = np.where(new[:, None], p, self.r[idx])
        v = np.where(new[:, None], 0.0, self.v[idx])
        v = clip_norm(v + clip_norm(a, self.a_max) * dt, self.v_max)
        r = p + clip_norm(r + v * dt - p, self.lead_max)
        ok = np.isfinite(r).all(1) & np.isfinite(v).all(1)  # a non-finite view keeps the old state
        self.r[idx[ok]] = r[ok]
        self.v[idx[ok]] = v[ok]
        self.seen[idx[ok]] = True
        return r


def params_dict(params: Any) -> dict[str, Any]:
    """A controller's parameters as a plain dict (the log's /mission payload, the bench)."""
    if dataclasses.is_dataclass(params) and not isinstance(params, type):
        return dataclasses.asdict(params)
    return {}
