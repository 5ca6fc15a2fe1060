"""Spatial Predictive Control (spc-notes §2.4, §3.4): per drone and vectorised over the whole flock.

One SPC step for drone i: gradient g at its observed position with H_i fixed, u = g/||g||, candidates
x_n = p_i - n*eps*u for n = 0..N (or 1..N), pick the cheapest (lowest n on ties), deadband n = 1 -> 0.
The batched functions evaluate every drone and every candidate at once and must agree with the
per-drone functions (tests/test_spc.py checks this). They first try the compiled numba kernels
(`kernel.dense_tick` for one dense chunk, `kernel.edges_tick` on grid candidate pairs); when those decline
(non-finite views, coincident pairs, a drone on an obstacle axis, an undefined descent direction) the
numpy general paths `_dense_rows` / `_edges_rows` handle the tick.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .cost import (
    _cand_terms_from_sums,
    _grad_terms_from_sums,
    _norm,
    _sep_vectors,
    _sum_terms,
    as_obstacles,
    as_points,
    as_target,
    candidate_costs,
    coincident_dirs,
    gradient,
)
from .kernel import dense_tick, edges_tick
from .neighbours import candidate_pairs, dense_mask, sparse_edges
from .params import SPCParams
from .pfc import pfc_from_gradient

__all__ = ["spc_setpoint", "spc_batch", "pfc_batch", "controller_batch", "dynamic_horizon", "G_MIN"]

Array = NDArray[np.float64]
Method = Literal["auto", "dense", "sparse"]

G_MIN = 1e-9  # ||g|| below this (or non-finite) -> hold the observed position
DENSE_MAX = 96  # shared views with more drones (and finite r_neigh) use the sparse edge path
_CHUNK_ELEMS = 1 << 20  # observers x candidates x drones per dense chunk (bounds memory)


def dynamic_horizon(d: ArrayLike, params: SPCParams) -> NDArray[np.int64]:
    """N = ceil(max(N*, min(3N*, 1.5 N* (d + 0.5)))) for distance(s) d to the target."""
    ns = float(params.n_star)
    v = np.ceil(np.maximum(ns, np.minimum(3.0 * ns, 1.5 * ns * (np.asarray(d, dtype=float) + 0.5))))
    return v.astype(np.int64)


def _horizons(P: Array, Sq: Array, m: np.ndarray, target: Array | None, params: SPCParams) -> np.ndarray:
    if target is None or not params.dynamic_n:
        return np.full(len(P), int(params.n_star), dtype=np.int64)
    if params.dyn_n_from == "own":
        ref = P
    else:  # local observed centroid: own position plus neighbours
        ref = (P + Sq) / (m.astype(float) + 1.0)[:, None]
    d = _norm(ref - target)
    return dynamic_horizon(np.where(np.isfinite(d), d, 0.0), params)


def _directions(g: Array) -> tuple[Array, np.ndarray]:
    gn = _norm(g)
    ok = np.isfinite(gn) & (gn >= G_MIN)
    with np.errstate(divide="ignore", invalid="ignore"):
        U = np.where(ok[:, None], g / gn[:, None], 0.0)
    return U, ok


def _candidates(P: Array, U: Array, K: int, params: SPCParams) -> Array:
    steps = np.arange(K) * params.eps
    return P[:, None, :] - steps[None, :, None] * U[:, None, :]


def _select(P: Array, X: Array, C: Array, N: np.ndarray, ok: np.ndarray, params: SPCParams) -> Array:
    """argmin over valid candidates (first = lowest n on ties), deadband, hold where u undefined."""
    K = C.shape[1]
    invalid = np.arange(K)[None, :] > N[:, None]
    if not params.include_current:
        invalid[:, 0] = True
    C = np.where(invalid | np.isnan(C), np.inf, C)
    best = np.argmin(C, axis=1)
    if params.include_current and params.deadband:
        best = np.where(best == 1, 0, best)
    out = X[np.arange(len(P)), best]
    return np.where(ok[:, None], out, P)


# ----------------------------------------------------------------------------- per drone
def spc_setpoint(
    p_i: ArrayLike, nbrs: ArrayLike | None, target: ArrayLike | None, obstacles: ArrayLike | None,
    params: SPCParams, *, self_id: int | None = None, nbr_ids: ArrayLike | None = None,
) -> Array:
    """SPC set-point (3,) for one drone with its neighbourhood fixed (ids only matter for coincidences)."""
    p = np.asarray(p_i, dtype=float).reshape(3)
    q = as_points(nbrs)
    t = as_target(target)
    g = gradient(p, q, t, obstacles, params, self_id=self_id, nbr_ids=nbr_ids)
    U, ok = _directions(g[None])
    if not ok[0]:
        return p.copy()
    N = _horizons(p[None], q.sum(0)[None], np.array([len(q)]), t, params)
    X = _candidates(p[None], U, int(N[0]) + 1, params)
    C = candidate_costs(X[0], q, t, obstacles, params)
    return _select(p[None], X, C[None], N, ok, params)[0]


# ----------------------------------------------------------------------------- batched
def _dense_rows(
    V: Array, shared: bool, lo: int, hi: int, target: Array | None, obs: Array, params: SPCParams, kind: str
) -> Array:
    """Observers lo..hi; V is (n,3) shared or (n,n,3) per observer."""
    own = np.arange(lo, hi)
    if shared:
        Pc = V[lo:hi]
        Vq = V[None, :, :]
    else:
        Vq = V[lo:hi]
        Pc = Vq[np.arange(hi - lo), own]
    diff = Vq - Pc[:, None, :]
    mask, d = dense_mask(diff, own, params.r_neigh)
    if not np.isfinite(Vq).all():  # keep NaN/inf estimates of non-neighbours out of the sums
        Vq = np.where(mask[..., None], Vq, 0.0)
        diff = np.where(mask[..., None], diff, 1.0)
        d = np.where(mask, d, 1.0)
    m = mask.sum(1)
    Mf = mask.astype(float)
    if shared:
        Sq = Mf @ V
    else:
        Sq = np.einsum("cn,cnk->ck", Mf, Vq)
    n = V.shape[0]
    vec = _sep_vectors(diff, d, params, lambda: coincident_dirs(own[:, None], np.arange(n)[None, :],
                                                                 d.shape), mask)
    sep_vec = np.matmul(Mf[:, None, :], vec)[:, 0, :]
    g = _sum_terms(_grad_terms_from_sums(Pc, Sq, sep_vec, m, target, obs, params))
    if kind == "pfc":
        return pfc_from_gradient(Pc, g, params)
    U, ok = _directions(g)
    N = _horizons(Pc, Sq, m, target, params)
    X = _candidates(Pc, U, int(N.max()) + 1, params)
    dX = X[:, :, None, :] - Vq[:, None, :, :]
    d2 = (dX * dX).sum(-1)
    s = np.maximum(np.sqrt(d2) - 2.0 * params.r_drone, params.hat0)
    Mc = Mf[:, :, None]  # neighbour sums as batched mat-vec products (fewer, faster calls than reduce)
    coh_sum = np.matmul(d2, Mc)[..., 0]
    sep_sum = np.matmul(1.0 / (s * s), Mc)[..., 0]
    C = _sum_terms(_cand_terms_from_sums(X, coh_sum, sep_sum, Sq, m, target, obs, params))
    return _select(Pc, X, C, N, ok, params)


# ----------------------------------------------------------------------------- compiled kernels (kernel.py)
_NO_TARGET = np.zeros(3)
_NO_TARGET.flags.writeable = False
_KARGS: list[tuple] = [(None, ())]  # (last params object, its kernel arguments): the loop reuses one object


def _kernel_args(params: SPCParams) -> tuple:
    """SPCParams as the kernels' plain scalar arguments (cached for the last params object)."""
    last, args = _KARGS[0]
    if last is params:
        return args
    p = params
    args = (
        float(p.w_coh), float(p.w_sep), float(p.w_tar), float(p.w_obs), bool(p.normalize_obstacles),
        float(p.r_drone), float(p.r_neigh), float(p.eps), int(p.n_star), float(p.hat0),
        bool(p.include_current), bool(p.deadband), p.dyn_n_from == "own", bool(p.dynamic_n),
        float(p.pfc_gain), float(p.pfc_max_step), G_MIN,
    )
    _KARGS[0] = (params, args)
    return args


def _tick(V: Array, shared: bool, target: Array | None, obs: Array, params: SPCParams, kind: str) -> Array | None:
    """All observers in one compiled call (`kernel.dense_tick`); None -> degenerate input, use `_dense_rows`."""
    out = np.empty((V.shape[0], 3))
    ok = dense_tick(V[None] if shared else V, _NO_TARGET if target is None else target, target is not None, obs,
                    kind == "pfc", out, *_kernel_args(params))
    return out if ok else None


def _dense(V: Array, shared: bool, target: Array | None, obs: Array, params: SPCParams, kind: str) -> Array:
    n = V.shape[0]
    per_row = n * (3 * params.n_star + 1 if kind == "spc" else 1)
    c = max(1, _CHUNK_ELEMS // max(per_row, 1))
    if c >= n:
        out = _tick(V, shared, target, obs, params, kind)
        if out is not None:
            return out
        return _dense_rows(V, shared, 0, n, target, obs, params, kind)
    return np.concatenate(
        [_dense_rows(V, shared, lo, min(n, lo + c), target, obs, params, kind) for lo in range(0, n, c)]
    )


def _edges(P: Array, target: Array | None, obs: Array, params: SPCParams, kind: str) -> Array:
    """Shared views, finite r_neigh: grid candidate pairs, then the compiled edge kernel (or numpy)."""
    pairs = candidate_pairs(P, params.r_neigh)
    out = np.empty((len(P), 3))
    if edges_tick(P, pairs, _NO_TARGET if target is None else target, target is not None, obs, kind == "pfc", out,
                  *_kernel_args(params)):
        return out
    return _edges_rows(P, *sparse_edges(P, params.r_neigh, pairs), target, obs, params, kind)


def _edges_rows(
    P: Array, src: np.ndarray, dst: np.ndarray, target: Array | None, obs: Array, params: SPCParams, kind: str
) -> Array:
    """Sparse neighbour edges (sorted by src, then dst), segment sums per drone; handles degenerate inputs."""
    n = len(P)
    E = len(src)
    m = np.bincount(src, minlength=n)
    starts = np.zeros(n, dtype=np.intp)
    np.cumsum(m[:-1], out=starts[1:])
    empty = m == 0

    def seg(a: Array) -> Array:
        if E == 0:
            return np.zeros((n, *a.shape[1:]))
        pad = np.concatenate([a, np.zeros((1, *a.shape[1:]))])
        res = np.add.reduceat(pad, starts, axis=0)
        res[empty] = 0.0
        return res

    Q = P[dst]
    diff = Q - P[src]
    d = _norm(diff)
    Sq = seg(Q)
    sep_vec = seg(_sep_vectors(diff, d, params, lambda: coincident_dirs(src, dst, (E,))))
    g = _sum_terms(_grad_terms_from_sums(P, Sq, sep_vec, m, target, obs, params))
    if kind == "pfc":
        return pfc_from_gradient(P, g, params)
    U, ok = _directions(g)
    N = _horizons(P, Sq, m, target, params)
    X = _candidates(P, U, int(N.max()) + 1, params)
    dX = X[src] - Q[:, None, :]
    d2 = (dX * dX).sum(-1)
    s = np.maximum(np.sqrt(d2) - 2.0 * params.r_drone, params.hat0)
    C = _sum_terms(_cand_terms_from_sums(X, seg(d2), seg(1.0 / (s * s)), Sq, m, target, obs, params))
    return _select(P, X, C, N, ok, params)


def controller_batch(
    kind: Literal["spc", "pfc"], views: ArrayLike, target: ArrayLike | None, obstacles: ArrayLike | None,
    params: SPCParams, *, method: Method = "auto",
) -> Array:
    """Set-points (n,3) for every drone; views (n,3) shared or (n,n,3) with views[i, j] = j as seen by i.

    method: "auto" (sparse edges for large shared flocks with finite r_neigh, else dense), "dense",
    or "sparse" (shared views and finite r_neigh only). All methods give the same result.
    """
    if kind not in ("spc", "pfc"):
        raise ValueError(f"kind must be 'spc' or 'pfc', got {kind!r}")
    V = np.asarray(views, dtype=float)
    if V.ndim == 2 and V.shape[-1] == 3:
        shared = True
    elif V.ndim == 3 and V.shape[0] == V.shape[1] and V.shape[2] == 3:
        shared = False
    elif V.size == 0:
        return np.zeros((0, 3))
    else:
        raise ValueError(f"views must be (n,3) or (n,n,3), got shape {V.shape}")
    n = V.shape[0]
    if n == 0:
        return np.zeros((0, 3))
    t = as_target(target)
    obs = as_obstacles(obstacles)
    finite_r = math.isfinite(params.r_neigh)
    if method == "sparse" and not (shared and finite_r):
        raise ValueError("method='sparse' needs shared (n,3) views and a finite r_neigh")
    if method == "sparse" or (method == "auto" and shared and finite_r and n > DENSE_MAX):
        return _edges(V, t, obs, params, kind)
    if method not in ("auto", "dense", "sparse"):
        raise ValueError(f"method must be 'auto', 'dense' or 'sparse', got {method!r}")
    return _dense(V, shared, t, obs, params, kind)


def spc_batch(
    views: ArrayLike, target: ArrayLike | None, obstacles: ArrayLike | None, params: SPCParams,
    *, method: Method = "auto",
) -> Array:
    """SPC set-points (n,3) for the whole flock; equals spc_setpoint per drone."""
    return controller_batch("spc", views, target, obstacles, params, method=method)


def pfc_batch(
    views: ArrayLike, target: ArrayLike | None, obstacles: ArrayLike | None, params: SPCParams,
    *, method: Method = "auto",
) -> Array:
    """PFC set-points (n,3) for the whole flock; equals pfc_setpoint per drone."""
    return controller_batch("pfc", views, target, obstacles, params, method=method)
