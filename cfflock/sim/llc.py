"""Mock low-level (position) controllers: per-axis second-order models with limits.

Why a model and not a copy of the firmware PID: the authors' LLCs cannot be re-created exactly
(spc-notes §4.3), and what the flocking results depend on is the closed-loop bandwidth, damping and
saturation. Each axis follows x'' = wn²(r − x) − 2·zeta·wn·x', with |x''| ≤ a_max and |x'| ≤ v_max
(spc-notes §4.4). The x and y limits are applied per axis (a box, not a disc); the difference is at
most √2 on diagonal moves and does not matter for the benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Integration step at which ``accel_noise`` is the RMS of the sampled acceleration noise. The noise is
#: white in continuous time (constant spectral density ``accel_noise² · NOISE_DT_REF``), so the position and
#: velocity jitter it causes does not depend on the integration step.
NOISE_DT_REF = 0.005


@dataclass(frozen=True)
class LLCModel:
    """One LLC: xy and z second-order parameters, limits and process noise (m, s)."""

    wn_xy: float
    zeta_xy: float
    vmax_xy: float
    amax_xy: float
    wn_z: float
    zeta_z: float
    vmax_z: float
    amax_z: float
    accel_noise: float = 0.3  # m/s² RMS at NOISE_DT_REF

    @property
    def kp(self) -> np.ndarray:
        """Per-axis stiffness wn² (1/s²), shape (3,)."""
        return np.array([self.wn_xy**2, self.wn_xy**2, self.wn_z**2])

    @property
    def kd(self) -> np.ndarray:
        """Per-axis damping 2·zeta·wn (1/s), shape (3,)."""
        d = 2.0 * self.zeta_xy * self.wn_xy
        return np.array([d, d, 2.0 * self.zeta_z * self.wn_z])

    @property
    def amax(self) -> np.ndarray:
        return np.array([self.amax_xy, self.amax_xy, self.amax_z])

    @property
    def vmax(self) -> np.ndarray:
        return np.array([self.vmax_xy, self.vmax_xy, self.vmax_z])

    def noise_std(self, dt: float) -> float:
        """Per-sample std of the acceleration noise for step ``dt`` (white noise: ∝ 1/√dt)."""
        return self.accel_noise * float(np.sqrt(NOISE_DT_REF / dt))

    def without_noise(self) -> LLCModel:
        """The same LLC with the process noise off (for deterministic step responses)."""
        return LLCModel(**{**self.__dict__, "accel_noise": 0.0})

    def step(
        self,
        pos: np.ndarray,
        vel: np.ndarray,
        ref: np.ndarray,
        dt: float,
        rng: np.random.Generator | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance (n,3) states by ``dt`` towards ``ref`` (held constant); returns new (pos, vel).

        Semi-implicit Euler (velocity first, then position with the new velocity): stable for
        wn·dt ≪ 1 and cheap. ``rng=None`` or ``accel_noise=0`` gives the noiseless response.
        """
        pos = np.asarray(pos, dtype=float)
        vel = np.asarray(vel, dtype=float)
        amax, vmax = self.amax, self.vmax
        a = self.kp * (np.asarray(ref, dtype=float) - pos) - self.kd * vel
        a = np.clip(a, -amax, amax)
        if rng is not None and self.accel_noise > 0.0:
            a = a + self.noise_std(dt) * rng.standard_normal(a.shape)
        vel = np.clip(vel + a * dt, -vmax, vmax)
        return pos + vel * dt, vel


_Z = {"wn_z": 3.5, "zeta_z": 0.8, "vmax_z": 1.0, "amax_z": 5.0}

#: The two LLCs of the paper: A (slow, firmware-PID-like) and B (fast "explicit"), identical in z.
LLC_MODELS: dict[str, LLCModel] = {
    "A": LLCModel(wn_xy=2.2, zeta_xy=0.60, vmax_xy=1.0, amax_xy=3.6, accel_noise=0.3, **_Z),
    "B": LLCModel(wn_xy=4.8, zeta_xy=0.527, vmax_xy=2.5, amax_xy=8.0, accel_noise=0.3, **_Z),
}
