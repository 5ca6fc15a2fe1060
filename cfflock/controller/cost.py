"""The SPC cost (cohesion, separation, target, obstacle) and its analytic gradient.

Formulas: spc-notes §3.1-3.2 (the paper's, without 1/|K| unless `normalize_obstacles`). Clipping follows
§3.4 item 4: cost denominators are `max(s, hat0)**2`; gradient denominators are
`max(s**3, hat0) * max(d, hat0)`, so an overlapped pair (s <= 0) contributes `(p_j - p_i) / (hat0 * d)`:
the true gradient there is zero (flat clipped cost), but overlapping drones must still push apart.
The clip is continuous (it engages at s = hat0**(1/3) = 1 cm for hat0 = 1e-6).

Exactly coincident points (distance < hat0) have no direction. We then use a deterministic unit vector
in the xy-plane (never NaN): for a drone pair with ids a < b, u = (cos phi, sin phi, 0) with
phi = golden_angle * (a + b); the lower id is pushed along -u, the higher along +u, so they separate.
Without ids (plain per-drone call) the neighbour is taken to lie at +x. A drone exactly on an obstacle
axis is pushed towards +x.

The `_`-prefixed helpers work on a leading drone axis and are shared with the batched controller, so
the per-drone and batched paths evaluate literally the same local formulas.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .params import SPCParams

__all__ = ["cost", "cost_terms", "gradient", "gradient_terms", "candidate_costs", "TERMS"]

TERMS = ("coh", "sep", "tar", "obs")
GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))

Array = NDArray[np.float64]


# ----------------------------------------------------------------------------- shared helpers
def _norm(diff: Array) -> Array:
    """Euclidean norm over the last axis (one formula everywhere, so both paths agree bitwise)."""
    return np.sqrt((diff * diff).sum(-1))


def as_points(a: ArrayLike | None) -> Array:
    """(m,3) float array; None or empty -> (0,3)."""
    if a is None:
        return np.zeros((0, 3))
    arr = np.asarray(a, dtype=float)
    return arr.reshape(-1, 3)


def as_obstacles(obstacles: ArrayLike | None) -> Array:
    """(k,3) rows [x, y, radius]; None or empty -> (0,3)."""
    return as_points(obstacles)


def as_target(target: ArrayLike | None) -> Array | None:
    return None if target is None else np.asarray(target, dtype=float).reshape(3)


def coincident_dirs(self_ids: ArrayLike | None, nbr_ids: ArrayLike | None, shape: tuple[int, ...]) -> Array:
    """Deterministic unit 'towards the neighbour' vectors for coincident pairs (see module doc)."""
    if self_ids is None or nbr_ids is None:
        out = np.zeros((*shape, 3))
        out[..., 0] = 1.0
        return out
    a = np.broadcast_to(np.asarray(self_ids, dtype=float), shape)
    b = np.broadcast_to(np.asarray(nbr_ids, dtype=float), shape)
    phi = GOLDEN_ANGLE * (a + b)
    sign = np.where(b > a, 1.0, -1.0)
    return np.stack([sign * np.cos(phi), sign * np.sin(phi), np.zeros(shape)], axis=-1)


def _sep_vectors(
    diff: Array, d: Array, params: SPCParams, cdir: Callable[[], Array], mask: np.ndarray | None = None
) -> Array:
    """Per-pair separation gradient vectors (p_j - p_i)/(max(s^3,hat0) max(d,hat0)), coincident fixed.

    `cdir()` is only called (it allocates) when some pair is coincident.
    """
    h = params.hat0
    s = d - 2.0 * params.r_drone
    den = np.maximum(s * s * s, h)
    vec = diff * (1.0 / (den * np.maximum(d, h)))[..., None]
    co = d < h
    if mask is not None:
        co &= mask
    if co.any():
        vec = np.where(co[..., None], cdir() / den[..., None], vec)
    return vec


def _obs_weight(obs: Array, params: SPCParams) -> float:
    if params.normalize_obstacles and len(obs):
        return params.w_obs / len(obs)
    return params.w_obs


def _obs_grad(P: Array, obs: Array, params: SPCParams) -> Array:
    """Obstacle gradient for drones P (n,3) -> (n,3), z = 0 (infinitely tall cylinders)."""
    out = np.zeros_like(P)
    if len(obs) == 0 or params.w_obs == 0.0:
        return out
    h = params.hat0
    v = obs[None, :, :2] - P[:, None, :2]  # towards the obstacle centre, (n,k,2)
    D = _norm(v)
    t = D - obs[None, :, 2] - params.r_drone
    den = np.maximum(t * t * t, h)
    vec = v * (1.0 / (den * np.maximum(D, h)))[..., None]
    on_axis = D < h
    if on_axis.any():
        vec = np.where(on_axis[..., None], np.array([-1.0, 0.0]) / den[..., None], vec)
    out[:, :2] = (2.0 * _obs_weight(obs, params)) * vec.sum(1)
    return out


def _obs_cost(X: Array, obs: Array, params: SPCParams) -> Array:
    """Obstacle cost at points X (...,3) -> (...)."""
    if len(obs) == 0 or params.w_obs == 0.0:
        return np.zeros(X.shape[:-1])
    v = X[..., None, :2] - obs[:, :2]
    t = np.maximum(_norm(v) - obs[:, 2] - params.r_drone, params.hat0)
    return _obs_weight(obs, params) * (1.0 / (t * t)).sum(-1)


def _grad_terms_from_sums(
    P: Array, Sq: Array, sep_vec: Array, m: Array, target: Array | None, obs: Array, params: SPCParams
) -> dict[str, Array]:
    """Gradient terms for drones P (n,3) from their neighbour sums: Sq = sum p_j, sep_vec = sum vectors."""
    mf = m.astype(float)
    has = (m > 0)[:, None]
    ms = np.maximum(mf, 1.0)[:, None]
    coh = np.where(has, (2.0 * params.w_coh) * (P - Sq / ms), 0.0)
    sep = np.where(has, ((2.0 * params.w_sep) / ms) * sep_vec, 0.0)
    if target is None:
        tar = np.zeros_like(P)
    else:
        m1 = (mf + 1.0)[:, None]
        tar = ((2.0 * params.w_tar) / m1) * ((P + Sq) / m1 - target)
    return {"coh": coh, "sep": sep, "tar": tar, "obs": _obs_grad(P, obs, params)}


def _sum_terms(terms: dict[str, Array]) -> Array:
    return terms["coh"] + terms["sep"] + terms["tar"] + terms["obs"]


def _cand_terms_from_sums(
    X: Array, coh_sum: Array, sep_sum: Array, Sq: Array, m: Array, target: Array | None, obs: Array,
    params: SPCParams,
) -> dict[str, Array]:
    """Cost terms for candidates X (n,K,3) given per-candidate neighbour sums (n,K) of d^2 and 1/s^2."""
    mf = m.astype(float)
    ms = np.maximum(mf, 1.0)[:, None]  # empty neighbourhood: sums are 0, so the terms are 0
    out = {"coh": (params.w_coh / ms) * coh_sum, "sep": (params.w_sep / ms) * sep_sum}
    if target is None:
        out["tar"] = np.zeros(X.shape[:-1])
    else:
        c = (X + Sq[:, None, :]) / (mf + 1.0)[:, None, None]
        e = target - c
        out["tar"] = params.w_tar * (e * e).sum(-1)
    out["obs"] = _obs_cost(X, obs, params)
    return out


def _nbr_cand_sums(xs: Array, q: Array, params: SPCParams) -> tuple[Array, Array]:
    """Sum over neighbours q (m,3) of d^2 and 1/max(d-2r,hat0)^2 for candidates xs (K,3)."""
    diff = xs[:, None, :] - q[None, :, :]
    d2 = (diff * diff).sum(-1)
    s = np.maximum(np.sqrt(d2) - 2.0 * params.r_drone, params.hat0)
    return d2.sum(1), (1.0 / (s * s)).sum(1)


# ----------------------------------------------------------------------------- per-drone public API
def candidate_costs(
    xs: ArrayLike, nbrs: ArrayLike | None, target: ArrayLike | None, obstacles: ArrayLike | None,
    params: SPCParams, *, terms: bool = False,
) -> Array | dict[str, Array]:
    """Cost of each candidate position xs (K,3) with the neighbourhood held fixed -> (K,)."""
    X = as_points(xs)
    q = as_points(nbrs)
    t = as_target(target)
    obs = as_obstacles(obstacles)
    coh_sum, sep_sum = _nbr_cand_sums(X, q, params)
    m = np.array([len(q)])
    d = _cand_terms_from_sums(
        X[None], coh_sum[None], sep_sum[None], q.sum(0)[None], m, t, obs, params
    )
    d = {k: v[0] for k, v in d.items()}
    if terms:
        return d
    return _sum_terms(d)


def cost_terms(
    p_i: ArrayLike, nbrs: ArrayLike | None, target: ArrayLike | None, obstacles: ArrayLike | None,
    params: SPCParams,
) -> dict[str, float]:
    """The four cost terms at p_i (keys coh, sep, tar, obs); empty neighbourhood -> coh = sep = 0."""
    x = np.asarray(p_i, dtype=float).reshape(1, 3)
    d = candidate_costs(x, nbrs, target, obstacles, params, terms=True)
    return {k: float(v[0]) for k, v in d.items()}


def cost(
    p_i: ArrayLike, nbrs: ArrayLike | None, target: ArrayLike | None, obstacles: ArrayLike | None,
    params: SPCParams,
) -> float:
    """Total cost c(p_i, p_H) of drone i with neighbour positions nbrs (m,3)."""
    x = np.asarray(p_i, dtype=float).reshape(1, 3)
    return float(candidate_costs(x, nbrs, target, obstacles, params)[0])


def gradient_terms(
    p_i: ArrayLike, nbrs: ArrayLike | None, target: ArrayLike | None, obstacles: ArrayLike | None,
    params: SPCParams, *, self_id: int | None = None, nbr_ids: ArrayLike | None = None,
) -> dict[str, Array]:
    """Analytic gradient of each term w.r.t. p_i (dict of (3,)); ids only break coincident-pair symmetry."""
    p = np.asarray(p_i, dtype=float).reshape(3)
    q = as_points(nbrs)
    diff = q - p
    d = _norm(diff)
    ids = None if nbr_ids is None else np.asarray(nbr_ids).reshape(len(q))
    with np.errstate(invalid="ignore", over="ignore"):  # non-finite input -> non-finite g -> caller holds
        sep_vec = _sep_vectors(diff, d, params, lambda: coincident_dirs(self_id, ids, (len(q),))).sum(0)
    terms = _grad_terms_from_sums(
        p[None], q.sum(0)[None], sep_vec[None], np.array([len(q)]), as_target(target),
        as_obstacles(obstacles), params,
    )
    return {k: v[0] for k, v in terms.items()}


def gradient(
    p_i: ArrayLike, nbrs: ArrayLike | None, target: ArrayLike | None, obstacles: ArrayLike | None,
    params: SPCParams, *, self_id: int | None = None, nbr_ids: ArrayLike | None = None,
) -> Array:
    """Analytic gradient of the total cost w.r.t. p_i, (3,), finite for any finite input."""
    return _sum_terms(gradient_terms(p_i, nbrs, target, obstacles, params, self_id=self_id, nbr_ids=nbr_ids))
