"""Reynolds boids (Reynolds 1987; steering behaviours, Reynolds 1999) as a baseline flocking controller.

Per drone i, on what drone i observes (p_i its own estimate, q_j the others, w_j their estimated velocities
from the shared estimator, v_i its own reference velocity, `base.SetpointIntegrator`):

    N_i    = {j != i : |q_j - p_i| < r_perc}                                    (strict, like SPC's r_H)
    f_coh  = w_coh * (mean_{j in N_i} q_j - p_i)                                 (0 if N_i is empty)
    f_ali  = w_ali * (mean_{j in N_i} w_j - v_i)                                 (0 if N_i is empty)
    f_sep  = w_sep * sum_{j in N_i, d_j < r_sep} u_ij * (1/max(d_j, s_min) - 1/r_sep)  u_ij = (p_i - q_j) / d_j
    f_tar  = w_tar * (v_des - v_i),  v_des = v_max * e / max(|e|, r_slow),  e = p_tar - p_i   (arrival;
             without a target v_des = 0: the drone brakes)
    f_obs  = w_obs * sum_k n_k * max(0, 1/c_k - 1/r_avoid)                       in xy (tall cylinders)
             c_k = max(D_k - r_k - r_drone, s_min), D_k = |P(p_i) - o_k|, n_k = (P(p_i) - o_k) / D_k
    a_i    = f_coh + f_ali + f_sep + f_tar + f_obs  -> integrated to the set-point (SetpointIntegrator)

Separation is Reynolds's inverse-distance push (zero at r_sep, so it is continuous); the obstacle force
vanishes at r_avoid and grows without bound at contact (both clipped at s_min). Coincident drones (d < 1e-9)
separate along the same deterministic horizontal directions as SPC (`cost.coincident_dirs`); a drone on an
obstacle's axis is pushed towards +x. Parameters: tuned once on
the paper's 0-obstacle scenario (docs/controllers.md "Tuning"); the obstacle terms are set from the geometry,
not tuned, since that scenario has none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import ClassVar

import numpy as np

from .base import Array, BaseController, Observation, SetpointIntegrator, neighbour_mask
from .cost import coincident_dirs

__all__ = ["Reynolds", "ReynoldsParams", "reynolds_accel"]

COINCIDENT = 1e-9


@dataclass(frozen=True)
class ReynoldsParams:
    """Reynolds boids; defaults are the tuned baseline (docs/controllers.md "Tuning")."""

    r_perc: float = 0.9  # neighbourhood radius (m), the paper's r_H: the same sensing as SPC (fixed)
    w_coh: float = 0.1  # 1/s^2 (tuned)
    w_ali: float = 1.5  # 1/s (tuned)
    w_sep: float = 0.5  # m^2/s^2 (tuned)
    r_sep: float = 0.7  # m, separation acts closer than this (centre distance; fixed)
    w_tar: float = 4.0  # 1/s (tuned)
    r_slow: float = 3.0  # m, arrival radius (tuned)
    w_obs: float = 0.49  # m^2/s^2: 2 a_max at clear_thr's surface clearance 6 cm (geometry, not tuned)
    r_avoid: float = 0.5  # m: stopping distance v_max^2 / a_max at half the acceleration limit (geometry)
    r_drone: float = 0.07
    s_min: float = 0.01  # m, clearances are clipped here
    v_max: float = 1.25  # m/s (tuned from 1.0, the firmware's default, to 1.5)
    a_max: float = 3.6  # m/s^2, g tan(20 deg), the firmware's tilt limit (fixed)
    lead_max: float = 1.0  # m, leash of the reference to the observed position (fixed)
    vel_wn: float = 4.0  # rad/s, bandwidth of the shared velocity estimator (fixed)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (v >= 0 and (math.isfinite(v) or f.name == "r_perc")):
                raise ValueError(f"{f.name} must be a number >= 0, got {v!r}")
        for name in ("r_perc", "r_slow", "s_min", "r_avoid", "vel_wn", "lead_max"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")


LIMITS = MappingProxyType({
    "r_perc": (0.05, 1000.0), "w_coh": (0.0, 1e3), "w_ali": (0.0, 1e3), "w_sep": (0.0, 1e3), "r_sep": (0.0, 10.0),
    "w_tar": (0.0, 1e3), "r_slow": (0.01, 100.0), "w_obs": (0.0, 1e3), "r_avoid": (0.01, 10.0),
    "r_drone": (0.01, 1.0), "s_min": (1e-4, 1.0), "v_max": (0.0, 10.0), "a_max": (0.0, 50.0),
    "lead_max": (0.01, 10.0), "vel_wn": (0.1, 100.0),
})


def reynolds_accel(obs: Observation, v: Array, p: ReynoldsParams) -> dict[str, Array]:
    """The five steering terms (m, 3) each, for reference velocities v (m, 3) (module docstring)."""
    P = obs.own()
    m = obs.m
    D = obs.relative()  # q_j - p_i
    d = np.sqrt((D * D).sum(-1))
    mask = neighbour_mask(d, p.r_perc)
    cnt = mask.sum(1)
    has = (cnt > 0)[:, None]
    inv = 1.0 / np.maximum(cnt, 1)[:, None]
    Dm = np.where(mask[..., None], D, 0.0)
    coh = np.where(has, p.w_coh * Dm.sum(1) * inv, 0.0)
    W = np.where(mask[..., None], np.broadcast_to(obs.velocity_rows(), D.shape), 0.0)
    ali = np.where(has, p.w_ali * (W.sum(1) * inv - v), 0.0)

    near = mask & (d < p.r_sep)
    g = np.where(near, 1.0 / np.maximum(d, p.s_min) - 1.0 / max(p.r_sep, p.s_min), 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where((d >= COINCIDENT)[..., None], -D / d[..., None], 0.0)
    co = near & (d < COINCIDENT)
    if co.any():
        ids = obs.idx
        u = np.where(co[..., None], coincident_dirs(ids[:, None], ids[None, :], (m, m)), u)
    sep = p.w_sep * (u * g[..., None]).sum(1)

    if obs.target is None:
        v_des = np.zeros_like(P)
    else:
        e = obs.target - P
        ne = np.sqrt((e * e).sum(-1))
        v_des = p.v_max * e / np.maximum(ne, p.r_slow)[:, None]
    tar = p.w_tar * (v_des - v)

    ob = np.zeros_like(P)
    if len(obs.obstacles) and p.w_obs > 0:
        rel = P[:, None, :2] - obs.obstacles[None, :, :2]
        Dk = np.sqrt((rel * rel).sum(-1))
        c = np.maximum(Dk - obs.obstacles[None, :, 2] - p.r_drone, p.s_min)
        gk = np.maximum(1.0 / c - 1.0 / p.r_avoid, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            nk = np.where((Dk > COINCIDENT)[..., None], rel / Dk[..., None], np.array([1.0, 0.0]))
        ob[:, :2] = p.w_obs * (nk * gk[..., None]).sum(1)
    return {"coh": coh, "ali": ali, "sep": sep, "tar": tar, "obs": ob}


class Reynolds(BaseController):
    """Boids: separation, alignment, cohesion, target seeking and obstacle avoidance, integrated to set-points."""

    Params: ClassVar[type] = ReynoldsParams
    param_limits = LIMITS
    param_inf = frozenset({"r_perc"})
    needs_velocities: ClassVar[bool] = True

    def __init__(self, params: ReynoldsParams, n: int) -> None:
        super().__init__(params, n)
        self.integ = SetpointIntegrator(n, params.v_max, params.a_max, params.lead_max)

    def step(self, obs: Observation) -> Array:
        P = obs.own()
        v = self.integ.velocity(obs.idx, P)
        terms = reynolds_accel(obs, v, self.params)
        a = terms["coh"] + terms["ali"] + terms["sep"] + terms["tar"] + terms["obs"]
        return self.integ.step(obs.idx, P, a, obs.dt)
