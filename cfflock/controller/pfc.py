"""Potential-field control (the paper's baseline, spc-notes §2.5): x_r = p - k * grad c."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .cost import _norm, gradient
from .params import SPCParams

__all__ = ["pfc_setpoint", "pfc_from_gradient"]


def pfc_from_gradient(
    P: NDArray[np.float64], g: NDArray[np.float64], params: SPCParams
) -> NDArray[np.float64]:
    """Set-points for drones P (n,3) with gradients g (n,3); step capped, non-finite gradient -> hold."""
    step = params.pfc_gain * g
    L = _norm(step)
    ok = np.isfinite(L)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(L > params.pfc_max_step, params.pfc_max_step / L, 1.0)
    out = P - step * scale[:, None]
    return np.where(ok[:, None], out, P)


def pfc_setpoint(
    p_i: ArrayLike, nbrs: ArrayLike | None, target: ArrayLike | None, obstacles: ArrayLike | None,
    params: SPCParams, *, self_id: int | None = None, nbr_ids: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """PFC set-point (3,) of one drone with its neighbourhood fixed."""
    p = np.asarray(p_i, dtype=float).reshape(1, 3)
    g = gradient(p[0], nbrs, target, obstacles, params, self_id=self_id, nbr_ids=nbr_ids)
    return pfc_from_gradient(p, g[None], params)[0]
