"""Sensing-error models for the simulation (spc-notes Decision 4, §2.2, §3.4 item 8, §4.5).

* ``PaperNoise``: the authors' model. Every observer i sees every drone j (itself included) with its own
  clipped Gaussian offset, redrawn every control step unless a hold time is given.
* ``LpsNoise``: what a ground station sees with Loco-Positioning. One estimate per drone, shared by every
  observer: AR(1) coloured error, a constant per-drone bias and rare one-sample outliers.

Both take an explicit generator; give each model its own (e.g. ``rng.spawn``) so that adding a sensor
does not change the draws of the dynamics.
"""

from __future__ import annotations

import numpy as np


def _default_rng(rng: np.random.Generator | None) -> np.random.Generator:
    # None stays deterministic (seed 0) rather than silently drawing from OS entropy.
    return rng if rng is not None else np.random.default_rng(0)


class PaperNoise:
    """Per-(observer, observed) offsets: ``views(truth, t)[i, j] = truth[j] + offset[i, j]``."""

    def __init__(
        self,
        n: int,
        sigma: float = 0.10,
        clip_sigma: float = 5.0,
        hold_s: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.n = int(n)
        self.sigma = float(sigma)
        self.clip_sigma = float(clip_sigma)
        self.hold_s = float(hold_s)
        self.rng = _default_rng(rng)
        self.offsets = np.zeros((self.n, self.n, 3))
        self.last_draw: float | None = None

    def _draw(self) -> None:
        # same draws and values as clip(sigma * standard_normal((n, n, 3)), -lim, lim), without temporaries
        lim = self.clip_sigma * self.sigma
        z = self.rng.standard_normal((self.n, self.n, 3))
        z *= self.sigma
        np.minimum(z, lim, out=z)
        np.maximum(z, -lim, out=z)
        self.offsets = z

    def views(self, truth: np.ndarray, t: float) -> np.ndarray:
        """(n,n,3) noisy views of ``truth`` (n,3) at time ``t``; redraws per call or every ``hold_s``."""
        truth = np.asarray(truth, dtype=float)
        if truth.shape != (self.n, 3):
            raise ValueError(f"truth must be ({self.n}, 3), got {truth.shape}")
        if self.hold_s <= 0.0 or self.last_draw is None or t - self.last_draw >= self.hold_s:
            self._draw()
            self.last_draw = float(t)
        return truth[None, :, :] + self.offsets


class LpsNoise:
    """Shared per-drone estimate error: AR(1) + constant bias + one-sample outliers.

    The AR(1) update uses the exact discretisation of an Ornstein–Uhlenbeck process for the time elapsed
    since the previous sample, so the statistics (stationary std ``sigma``/``sigma_z``, correlation
    e^(−Δt/tau)) do not depend on how often, or how regularly, it is sampled. Calls at the same ``t``
    return the same error, so every consumer of one tick sees one estimate per drone.
    """

    def __init__(
        self,
        n: int,
        sigma: float = 0.10,
        tau: float = 0.3,
        outlier_rate: float = 0.007,
        outlier_mag: tuple[float, float] = (0.3, 1.0),
        bias: float = 0.04,
        rng: np.random.Generator | None = None,
        *,
        sigma_z: float = 0.12,
    ) -> None:
        self.n = int(n)
        self.sigma_axes = np.array([sigma, sigma, sigma_z], dtype=float)
        self.tau = float(tau)
        self.outlier_rate = float(outlier_rate)
        self.outlier_mag = (float(outlier_mag[0]), float(outlier_mag[1]))
        self.rng = _default_rng(rng)
        self.bias = self.rng.uniform(-bias, bias, size=(self.n, 3)) if bias > 0 else np.zeros((self.n, 3))
        self.state = np.zeros((self.n, 3))  # the AR(1) part
        self.last_t: float | None = None
        self._last_out = np.zeros((self.n, 3))
        self.outliers = np.zeros(self.n, dtype=bool)  # which drones had an outlier in the last sample

    def sample(self, t: float) -> np.ndarray:
        """(n,3) estimate error at time ``t`` (non-decreasing between calls)."""
        t = float(t)
        if self.last_t is not None and t == self.last_t:
            return self._last_out.copy()
        if self.last_t is not None and t < self.last_t:
            raise ValueError(f"LpsNoise.sample: time went backwards ({t} < {self.last_t})")
        z = self.rng.standard_normal((self.n, 3))
        if self.last_t is None:
            self.state = self.sigma_axes * z  # start stationary
        else:
            phi = np.exp(-(t - self.last_t) / self.tau)
            self.state = phi * self.state + np.sqrt(1.0 - phi * phi) * self.sigma_axes * z
        self.last_t = t
        # outlier draws are taken every sample so the stream of draws does not depend on the outcome
        hit = self.rng.random(self.n) < self.outlier_rate
        direction = self.rng.standard_normal((self.n, 3))
        direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
        mag = self.rng.uniform(*self.outlier_mag, size=self.n)
        self.outliers = hit
        out = self.state + self.bias + np.where(hit[:, None], direction * mag[:, None], 0.0)
        self._last_out = out
        return out.copy()
