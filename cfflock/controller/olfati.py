"""Olfati-Saber (2006), "Flocking for multi-agent dynamic systems", Algorithm 3: alpha-lattice, beta-agents
for the obstacles and the gamma (navigation) term, as a baseline flocking controller.

The paper's functions (IEEE TAC 51(3), eqs. 8-25), z scalar, x a vector:

    sigma-norm   |x|_s = (sqrt(1 + eps |x|^2) - 1) / eps,   its gradient  sigma_eps(x) = x / sqrt(1 + eps |x|^2)
    sigma_1(z)   = z / sqrt(1 + z^2)    (vectors: x / sqrt(1 + |x|^2))
    bump rho_h   = 1 on [0, h);  (1 + cos(pi (z - h) / (1 - h))) / 2 on [h, 1];  0 beyond
    phi(z)       = ((a + b) sigma_1(z + c) + (a - b)) / 2,   c = |a - b| / sqrt(4 a b)
    phi_alpha(z) = rho_{h_alpha}(z / r_alpha) phi(z - d_alpha),   r_alpha = |r|_s, d_alpha = |d|_s
    phi_beta(z)  = rho_{h_beta}(z / d_beta) (sigma_1(z - d_beta) - 1),   d_beta = |d'|_s

Per drone i (q_i its own estimate, q_j the others, p_j their estimated velocities from the shared estimator,
v_i its own reference velocity, `base.SetpointIntegrator`):

    u_alpha = c1_alpha sum_{j: |q_j - q_i| < r} phi_alpha(|q_j - q_i|_s) sigma_eps(q_j - q_i)
            + c2_alpha sum_{j: |q_j - q_i| < r} rho_{h_alpha}(|q_j - q_i|_s / r_alpha) (p_j - v_i)
    u_beta  = c1_beta sum_{k: |qh_k - q_i| < r'} phi_beta(|qh_k - q_i|_s) sigma_eps(qh_k - q_i)
            + c2_beta sum_{k: |qh_k - q_i| < r'} rho_{h_beta}(|qh_k - q_i|_s / d_beta) (ph_k - v_i)
    u_gamma = -c1_gamma sigma_1(q_i - q_target) - c2_gamma v_i            (static target: p_r = 0)

with r = r_ratio d, d' = d_obs_ratio d, r' = r_obs_ratio d' (the paper: 1.2, 0.6, 1.2).

Units: the sigma-norm, sigma_1 and phi are not scale-free, and the paper's constants (d = 7, eps = 0.1, a = b = 5)
are in its own length unit. So every length above is in paper units: positions enter as q / unit and the
positional terms (c1 ...) leave multiplied by unit (m/s^2); velocity terms (c2 ...) are unit-free. `unit`
(metres per paper unit) thus sets the lattice spacing d * unit in metres and keeps the paper's shape of
every function and the meaning of its gain rules. The beta-agent of the
infinitely tall cylinder k (axis o_k, radius R_k = r_k + r_drone so clearances are between surfaces) is the
closest point of its surface, at the drone's height (the paper's Lemma 4 for a sphere, in xy):

    a_k = (P(q_i) - o_k) / D_k,  D_k = |P(q_i) - o_k|,  mu = R_k / D_k
    qh_k - q_i = -(D_k - R_k) a_k  (xy; z 0),   ph_k = (mu (I - a_k a_k^T) v_i,xy, v_i,z)

A drone inside R_k (already touching) gets no positional beta force (distance 0) but keeps the damping; a drone
on the axis uses a_k = +x. The sum u = u_alpha + u_beta + u_gamma is integrated to the set-point. The
paper's rules are kept: c1_alpha < c1_gamma < c1_beta and c2 = 2 sqrt(c1) for each term.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import ClassVar

import numpy as np

from .base import Array, BaseController, Observation, SetpointIntegrator, neighbour_mask

__all__ = ["OlfatiSaber", "OlfatiParams", "olfati_accel", "sigma_norm", "sigma_grad", "sigma_1", "bump", "phi",
           "phi_alpha", "phi_beta"]


@dataclass(frozen=True)
class OlfatiParams:
    """Olfati-Saber Algorithm 3; defaults are the tuned baseline (docs/controllers.md "Tuning")."""

    unit: float = 0.9 / 8.4  # m per paper length unit: r = 1.2 d = 0.9 m, SPC's r_H (fixed); d = 0.75 m
    d: float = 7.0  # the paper's lattice spacing (paper units)
    r_ratio: float = 1.2  # interaction range r = r_ratio d
    d_obs_ratio: float = 0.6  # d' = d_obs_ratio d, desired clearance to an obstacle's surface
    r_obs_ratio: float = 1.2  # r' = r_obs_ratio d'
    eps: float = 0.1  # sigma-norm
    a: float = 5.0
    b: float = 5.0
    h_alpha: float = 0.2
    h_beta: float = 0.9
    c1_alpha: float = 2.0  # (tuned)
    c2_alpha: float = 2.8284271247461903  # 2 sqrt(c1_alpha)
    c1_beta: float = 20.0  # beta_gain: max(geometry rule 11.2, 2 c1_gamma)
    c2_beta: float = 8.94427190999916  # 2 sqrt(c1_beta)
    c1_gamma: float = 10.0  # (tuned)
    c2_gamma: float = 2.0  # (tuned; transit speed unit c1_gamma / c2_gamma = 0.54 m/s)
    r_drone: float = 0.07
    v_max: float = 1.0  # m/s, the firmware's default velocity limit (fixed)
    a_max: float = 3.6  # m/s^2, g tan(20 deg) (fixed)
    lead_max: float = 1.0  # m, leash of the reference to the observed position (fixed)
    vel_wn: float = 4.0  # rad/s, bandwidth of the shared velocity estimator (fixed)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{f.name} must be a finite number >= 0, got {v!r}")
        for name in ("unit", "d", "r_ratio", "d_obs_ratio", "r_obs_ratio", "eps", "a", "b", "lead_max", "vel_wn"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.a > self.b:
            raise ValueError(f"a must be <= b (phi's 0 < a <= b), got a={self.a}, b={self.b}")
        for name in ("h_alpha", "h_beta"):
            if not 0 <= getattr(self, name) < 1:
                raise ValueError(f"{name} must be in [0, 1), got {getattr(self, name)!r}")


LIMITS = MappingProxyType({
    "unit": (1e-3, 10.0), "d": (0.05, 100.0), "r_ratio": (1.0, 10.0), "d_obs_ratio": (0.01, 10.0),
    "r_obs_ratio": (1.0, 10.0),
    "eps": (1e-4, 100.0), "a": (1e-3, 1e3), "b": (1e-3, 1e3), "h_alpha": (0.0, 0.99), "h_beta": (0.0, 0.99),
    "c1_alpha": (0.0, 1e4), "c2_alpha": (0.0, 1e4), "c1_beta": (0.0, 1e4), "c2_beta": (0.0, 1e4),
    "c1_gamma": (0.0, 1e4), "c2_gamma": (0.0, 1e4), "r_drone": (0.01, 1.0), "v_max": (0.0, 10.0),
    "a_max": (0.0, 50.0), "lead_max": (0.01, 10.0), "vel_wn": (0.1, 100.0),
})


def sigma_norm(x: Array, eps: float) -> Array:
    """|x|_sigma over the last axis."""
    return (np.sqrt(1.0 + eps * (x * x).sum(-1)) - 1.0) / eps


def sigma_grad(x: Array, eps: float) -> Array:
    """sigma_eps(x) = x / sqrt(1 + eps |x|^2), the gradient of the sigma-norm."""
    return x / np.sqrt(1.0 + eps * (x * x).sum(-1))[..., None]


def sigma_1(z: Array) -> Array:
    return z / np.sqrt(1.0 + z * z)


def bump(z: Array, h: float) -> Array:
    """rho_h(z): 1 below h, a cosine fade to 0 at 1, 0 beyond (and for z < 0)."""
    z = np.asarray(z, dtype=float)
    fade = 0.5 * (1.0 + np.cos(np.pi * (z - h) / (1.0 - h)))
    return np.where((z >= 0) & (z < h), 1.0, np.where((z >= h) & (z <= 1.0), fade, 0.0))


def phi(z: Array, a: float, b: float) -> Array:
    c = abs(a - b) / math.sqrt(4.0 * a * b)
    return 0.5 * ((a + b) * sigma_1(z + c) + (a - b))


def phi_alpha(z: Array, p: OlfatiParams) -> Array:
    r_a, d_a = _snorm(p.r_ratio * p.d, p.eps), _snorm(p.d, p.eps)
    return bump(z / r_a, p.h_alpha) * phi(z - d_a, p.a, p.b)


def phi_beta(z: Array, p: OlfatiParams) -> Array:
    d_b = _snorm(p.d_obs_ratio * p.d, p.eps)
    return bump(z / d_b, p.h_beta) * (sigma_1(z - d_b) - 1.0)


def _snorm(length: float, eps: float) -> float:
    return (math.sqrt(1.0 + eps * length * length) - 1.0) / eps


def beta_gain(p: OlfatiParams) -> float:
    """The obstacle gain c1_beta, set from the geometry (the tuning scenario has no obstacles): at half the
    desired clearance (gap d'/2) the beta push equals the gamma pull's maximum plus one neighbour's strongest
    alpha push (b |sigma_eps(d)|), so the flock cannot press a drone into the cylinder. The unit cancels."""
    half = np.array([0.5 * p.d_obs_ratio * p.d, 0.0, 0.0])
    push = -float(phi_beta(sigma_norm(half, p.eps), p)) * float(np.linalg.norm(sigma_grad(half, p.eps)))
    alpha_max = p.b * float(np.linalg.norm(sigma_grad(np.array([p.d, 0.0, 0.0]), p.eps)))
    return max((p.c1_gamma + p.c1_alpha * alpha_max) / push, 2.0 * p.c1_gamma)


def with_paper_rules(p: OlfatiParams) -> OlfatiParams:
    """c2 = 2 sqrt(c1) for the alpha and beta terms (the paper's choice) and c1_beta from `beta_gain`; the
    gamma damping c2_gamma is left as given (docs/controllers.md "Tuning": with the saturating sigma_1 it sets
    the transit speed unit * c1_gamma / c2_gamma)."""
    c1b = beta_gain(p)
    return dataclasses.replace(p, c2_alpha=2.0 * math.sqrt(p.c1_alpha), c1_beta=c1b, c2_beta=2.0 * math.sqrt(c1b))


def olfati_accel(obs: Observation, v: Array, p: OlfatiParams) -> dict[str, Array]:
    """The three terms u_alpha, u_beta, u_gamma (m/s^2, (m, 3) each), for reference velocities v (m, 3) m/s."""
    L = p.unit
    Q = obs.own() / L
    D = obs.relative() / L  # q_j - q_i
    dist = np.sqrt((D * D).sum(-1))
    mask = neighbour_mask(dist, p.r_ratio * p.d)
    Dm = np.where(mask[..., None], D, 0.0)
    z = sigma_norm(Dm, p.eps)
    grad_term = np.where(mask, phi_alpha(z, p), 0.0)[..., None] * sigma_grad(Dm, p.eps)
    aij = np.where(mask, bump(z / _snorm(p.r_ratio * p.d, p.eps), p.h_alpha), 0.0)
    W = np.where(mask[..., None], np.broadcast_to(obs.velocity_rows(), D.shape), 0.0)
    cons = (aij[..., None] * (W - v[:, None, :])).sum(1)
    u_alpha = (L * p.c1_alpha) * grad_term.sum(1) + p.c2_alpha * cons

    u_beta = np.zeros_like(Q)
    K = obs.obstacles
    if len(K):
        rel = Q[:, None, :2] - K[None, :, :2] / L  # (m, k, 2)
        Dk = np.sqrt((rel * rel).sum(-1))
        R = (K[None, :, 2] + p.r_drone) / L
        with np.errstate(divide="ignore", invalid="ignore"):
            ak = np.where((Dk > 1e-9)[..., None], rel / Dk[..., None], np.array([1.0, 0.0]))
        gap = np.maximum(Dk - R, 0.0)
        near = gap < p.r_obs_ratio * p.d_obs_ratio * p.d
        dq = np.zeros(rel.shape[:2] + (3,))
        dq[..., :2] = -gap[..., None] * ak  # qh_k - q_i
        zb = sigma_norm(dq, p.eps)
        pos = np.where(near, phi_beta(zb, p), 0.0)[..., None] * sigma_grad(dq, p.eps)
        with np.errstate(divide="ignore", invalid="ignore"):
            mu = np.where(Dk > 1e-9, R / Dk, 1.0)
        vxy = v[:, None, :2]
        ph = np.zeros_like(dq)
        ph[..., :2] = mu[..., None] * (vxy - (vxy * ak).sum(-1, keepdims=True) * ak)
        ph[..., 2] = v[:, None, 2]
        bik = np.where(near, bump(zb / _snorm(p.d_obs_ratio * p.d, p.eps), p.h_beta), 0.0)
        damp = (bik[..., None] * (ph - v[:, None, :])).sum(1)
        u_beta = (L * p.c1_beta) * pos.sum(1) + p.c2_beta * damp

    if obs.target is None:
        u_gamma = -p.c2_gamma * v
    else:
        e = Q - obs.target / L
        u_gamma = -(L * p.c1_gamma) * e / np.sqrt(1.0 + (e * e).sum(-1))[:, None] - p.c2_gamma * v
    return {"alpha": u_alpha, "beta": u_beta, "gamma": u_gamma}


class OlfatiSaber(BaseController):
    """Olfati-Saber 2006 Algorithm 3 (flocking with obstacle avoidance), integrated to set-points."""

    Params: ClassVar[type] = OlfatiParams
    param_limits = LIMITS
    needs_velocities: ClassVar[bool] = True

    def __init__(self, params: OlfatiParams, n: int) -> None:
        super().__init__(params, n)
        self.integ = SetpointIntegrator(n, params.v_max, params.a_max, params.lead_max)

    def step(self, obs: Observation) -> Array:
        Q = obs.own()
        v = self.integ.velocity(obs.idx, Q)
        u = olfati_accel(obs, v, self.params)
        return self.integ.step(obs.idx, Q, u["alpha"] + u["beta"] + u["gamma"], obs.dt)
