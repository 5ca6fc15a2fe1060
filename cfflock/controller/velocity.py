"""The shared velocity estimator: filtered finite differences of the position estimates, never ground truth.

Why a filter: the paper's sensing noise is sigma = 0.10 m redrawn every tick, so a raw finite difference at
50 Hz has a standard deviation of sigma * sqrt(2) * 50 = 7 m/s per axis. Each observed track (drone j as
seen by everyone for shared views, or as seen by drone i for per-observer views) runs a critically damped
alpha-beta tracker:

    predict  x' = x + v dt
    correct  e = z - x';  x = x' + alpha e;  v = v + (beta / dt) e
    alpha = 1 - rho**2,  beta = (1 - rho)**2,  rho = exp(-wn dt)

This puts the tracker's two poles at z = rho, the exact image of a double pole at s = -wn, so the filter
behaves the same at 10, 20 or 50 Hz (and becomes the raw finite difference as wn dt -> inf). With the default
wn = 4 rad/s at 50 Hz the velocity noise is about 0.06 m/s per axis for sigma = 0.10 m, and the estimate
lags a velocity change by about 2 / wn = 0.5 s. A track seen for the first time, or not updated for more than
`reset_after_s`, starts at rest at its measurement; a non-finite measurement leaves its track untouched and
reads NaN.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["VelocityEstimator", "alpha_beta"]

Array = NDArray[np.float64]


def alpha_beta(wn: float, dt: Array | float) -> tuple[Array, Array]:
    """The tracker gains (alpha, beta) for bandwidth wn (rad/s) and step(s) dt (s)."""
    rho = np.exp(-wn * np.asarray(dt, dtype=float))
    return 1.0 - rho * rho, (1.0 - rho) ** 2


class VelocityEstimator:
    """Velocities of every observed track, by mission index (the flock's membership may shrink)."""

    def __init__(self, n: int, wn: float = 4.0, reset_after_s: float = 0.5) -> None:
        if not (wn > 0 and math.isfinite(wn)):
            raise ValueError(f"wn must be a positive number, got {wn!r}")
        self.n, self.wn, self.reset_after_s = n, wn, reset_after_s
        self._x: Array | None = None  # (tracks, 3) filtered positions
        self._v: Array | None = None  # (tracks, 3) velocities
        self._t: Array | None = None  # (tracks,) time of the last update, NaN = never
        self._per_observer: bool | None = None

    def _tracks(self, idx: NDArray[np.intp], per_observer: bool) -> NDArray[np.intp] | slice:
        if self._per_observer is None or self._per_observer != per_observer:  # first call, or the mode changed
            size = self.n * self.n if per_observer else self.n
            self._x, self._v = np.zeros((size, 3)), np.zeros((size, 3))
            self._t = np.full(size, np.nan)
            self._per_observer = per_observer
        if len(idx) == self.n and (idx == np.arange(self.n)).all():
            return slice(None)  # the whole flock in mission order (the common case): no gather, no scatter
        if per_observer:
            return (idx[:, None] * self.n + idx[None, :]).ravel()
        return idx

    def update(self, t: float, idx: NDArray[np.intp], views: Array) -> Array:
        """Fold in the members' views at mission time t; returns velocities shaped like views."""
        per_observer = views.ndim == 3
        tr = self._tracks(np.asarray(idx, dtype=np.intp), per_observer)
        assert self._x is not None and self._v is not None and self._t is not None
        z = views.reshape(-1, 3)
        finite = np.isfinite(z).all(1)
        last = self._t[tr]
        dt = t - last
        with np.errstate(invalid="ignore"):
            fresh = finite & (np.isnan(last) | (dt > self.reset_after_s))
            upd = finite & ~fresh & (dt > 0)
        x, v = self._x[tr], self._v[tr]  # copies for an index array, views for the slice
        if upd.all():  # every track advances (no NaN, no newcomer): whole-array arithmetic
            a, b = alpha_beta(self.wn, dt)
            pred = x + v * dt[:, None]
            e = z - pred
            x = pred + a[:, None] * e
            v = v + (b / dt)[:, None] * e
        else:
            if upd.any():
                d = dt[upd]
                a, b = alpha_beta(self.wn, d)
                pred = x[upd] + v[upd] * d[:, None]
                e = z[upd] - pred
                x[upd] = pred + a[:, None] * e
                v[upd] = v[upd] + (b / d)[:, None] * e
            x[fresh] = z[fresh]
            v[fresh] = 0.0
        self._x[tr], self._v[tr] = x, v
        self._t[tr] = np.where(upd | fresh, t, last)
        out = v if finite.all() else np.where(finite[:, None], v, np.nan)
        return out.reshape(views.shape)
