"""SPC/PFC set-points: candidate choice, invariances, variants, batched == per drone, degenerate cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cfflock.controller import (
    controller_batch,
    cost,
    dynamic_horizon,
    gradient,
    neighbourhood,
    pfc_batch,
    pfc_setpoint,
    preset,
    spc,
    spc_batch,
    spc_setpoint,
)
from cfflock.controller.kernel import dense_tick, edges_tick
from cfflock.controller.neighbours import candidate_pairs, sparse_edges

A = preset("A")
OBS3 = np.array([[2.0, 1.5, 0.15], [3.5, 3.5, 0.15], [0.0, 3.0, 0.15]])
TGT = np.array([0.0, 5.0, 2.0])


def lattice(n: int, rng: np.random.Generator, spacing: float = 0.5, jitter: float = 0.15) -> np.ndarray:
    side = max(1, math.ceil(n ** (1 / 3)))
    g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n] * spacing
    return g + rng.uniform(-jitter, jitter, g.shape) + [0.0, 1.0, 2.0]


def per_drone(kind, views, target, obstacles, params):
    """Reference: the per-drone functions with neighbourhood(views[i], i, r)."""
    f = spc_setpoint if kind == "spc" else pfc_setpoint
    out = []
    for i in range(len(views)):
        vi = views if views.ndim == 2 else views[i]
        idx = neighbourhood(vi, i, params.r_neigh)
        out.append(f(vi[i], vi[idx], target, obstacles, params, self_id=i, nbr_ids=idx))
    return np.array(out).reshape(-1, 3)


# ----------------------------------------------------------------------------- neighbourhood
def test_neighbourhood_strict_and_global():
    v = np.array([[0, 0, 0], [0.9, 0, 0], [0.5, 0, 0], [0, 0.899, 0]], dtype=float)
    assert neighbourhood(v, 0, 0.9).tolist() == [2, 3]  # 0.9 exactly is out (strict <)
    assert neighbourhood(v, 0, math.inf).tolist() == [1, 2, 3]
    assert neighbourhood(v[:1], 0, math.inf).tolist() == []


# ----------------------------------------------------------------------------- dynamic N
def test_dynamic_horizon_values():
    d = np.array([0.0, 1 / 6, 0.5, 1.0, 1.5, 3.0])
    assert dynamic_horizon(d, A).tolist() == [5, 5, 8, 12, 15, 15]
    assert dynamic_horizon(d, preset("B")).tolist() == [3, 3, 5, 7, 9, 9]


@pytest.mark.parametrize(("dist", "n_expected"), [(0.5, 8), (1.0, 12), (2.0, 15)])
def test_single_drone_steps_full_horizon(dist, n_expected):
    p = np.array([1.0, 1.0, 2.0])
    x = spc_setpoint(p, None, p + [dist, 0, 0], None, A)
    np.testing.assert_allclose(x, p + [n_expected * 0.06, 0, 0], atol=1e-12)


def test_dynamic_n_from_local_centroid_vs_own():
    prm = preset("A", w_coh=0.0, w_sep=0.0)
    p, q, t = np.zeros(3), np.array([[0.6, 0, 0]]), np.array([1.5, 0, 0])
    # centroid (0.3,0,0): d = 1.2 -> N = 13; own: d = 1.5 -> N = 15; target cost monotone on both
    np.testing.assert_allclose(spc_setpoint(p, q, t, None, prm), [13 * 0.06, 0, 0], atol=1e-12)
    own = preset("A", w_coh=0.0, w_sep=0.0, dyn_n_from="own")
    np.testing.assert_allclose(spc_setpoint(p, q, t, None, own), [15 * 0.06, 0, 0], atol=1e-12)
    fixed = preset("A", w_coh=0.0, w_sep=0.0, dynamic_n=False)
    np.testing.assert_allclose(spc_setpoint(p, q, t, None, fixed), [5 * 0.06, 0, 0], atol=1e-12)


def test_no_target_uses_n_star():
    # two drones 1.8 m apart (inside r = 2): cohesion pulls all the way; without a target N = N* = 5
    p, q = np.zeros(3), np.array([[1.8, 0, 0]])
    x = spc_setpoint(p, q, None, None, preset("A", r_neigh=2.0))
    np.testing.assert_allclose(x, [5 * 0.06, 0, 0], atol=1e-12)


# ----------------------------------------------------------------------------- candidate choice
def _expected_spc(p, nbrs, target, obs, prm):
    """Independent re-derivation: enumerate candidates, cost each with cost(), pick min (lowest n)."""
    g = gradient(p, nbrs, target, obs, prm)
    gn = float(np.linalg.norm(g))
    if not gn >= 1e-9:
        return p
    u = g / gn
    if target is None or not prm.dynamic_n:
        N = prm.n_star
    else:
        c = (p + nbrs.sum(0)) / (len(nbrs) + 1) if prm.dyn_n_from == "local_centroid" else p
        d = float(np.linalg.norm(c - target))
        N = math.ceil(max(prm.n_star, min(3 * prm.n_star, 1.5 * prm.n_star * (d + 0.5))))
    ns = range(0 if prm.include_current else 1, N + 1)
    costs = [cost(p - n * prm.eps * u, nbrs, target, obs, prm) for n in ns]
    best = list(ns)[int(np.argmin(costs))]
    if prm.include_current and prm.deadband and best == 1:
        best = 0
    return p - best * prm.eps * u


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), literal=st.booleans(), with_obs=st.booleans(),
       with_target=st.booleans())
def test_spc_returns_min_cost_candidate(seed, literal, with_obs, with_target):
    rng = np.random.default_rng(seed)
    prm = preset("A", include_current=False, deadband=False, dyn_n_from="own") if literal else A
    pos = lattice(int(rng.integers(1, 12)), rng)
    obs = OBS3 if with_obs else None
    tgt = rng.uniform(-1, 4, 3) if with_target else None
    i = int(rng.integers(len(pos)))
    idx = neighbourhood(pos, i, prm.r_neigh)
    got = spc_setpoint(pos[i], pos[idx], tgt, obs, prm)
    np.testing.assert_allclose(got, _expected_spc(pos[i], pos[idx], tgt, obs, prm), rtol=1e-12, atol=1e-12)


def test_paper_literal_variant_and_deadband():
    p = np.array([0.0, 0.0, 2.0])
    lit = preset("A", include_current=False, deadband=False, dyn_n_from="own")
    # target 7 cm ahead: best candidate is n = 1 (6 cm)
    t = p + [0.07, 0, 0]
    np.testing.assert_allclose(spc_setpoint(p, None, t, None, A), p)  # deadband n=1 -> 0
    np.testing.assert_allclose(spc_setpoint(p, None, t, None, lit), p + [0.06, 0, 0])
    np.testing.assert_allclose(
        spc_setpoint(p, None, t, None, preset("A", deadband=False)), p + [0.06, 0, 0]
    )
    # target 2 cm ahead: n = 0 is best when included; the paper's 1..N must move 6 cm (overshoot)
    t = p + [0.02, 0, 0]
    np.testing.assert_allclose(spc_setpoint(p, None, t, None, preset("A", deadband=False)), p)
    np.testing.assert_allclose(spc_setpoint(p, None, t, None, lit), p + [0.06, 0, 0])
    # batched agrees for the literal variant too
    views = np.array([p, p + [5, 0, 0]])
    np.testing.assert_allclose(spc_batch(views, t, None, lit), per_drone("spc", views, t, None, lit))


# ----------------------------------------------------------------------------- invariances
@pytest.mark.parametrize("seed", range(5))
def test_translation_invariance(seed):
    rng = np.random.default_rng(seed)
    pos = lattice(12, rng)
    shift = np.array([1.3, -2.7, 0.4])
    obs_s = OBS3 + [shift[0], shift[1], 0.0]
    for kind in ("spc", "pfc"):
        a = controller_batch(kind, pos, TGT, OBS3, A)
        b = controller_batch(kind, pos + shift, TGT + shift, obs_s, A)
        np.testing.assert_allclose(b, a + shift, rtol=0, atol=1e-9)


def test_isolated_drone_does_not_change_others():
    rng = np.random.default_rng(3)
    pos = lattice(9, rng)
    far = np.vstack([pos, [[10.0, 10.0, 2.0]]])  # > r_neigh from everyone
    for kind in ("spc", "pfc"):
        a = controller_batch(kind, pos, TGT, OBS3, A)
        b = controller_batch(kind, far, TGT, OBS3, A)
        np.testing.assert_allclose(b[:-1], a, rtol=1e-12, atol=1e-12)
    # with a global neighbourhood it *does* matter (the test can tell the difference)
    g = preset("A", r_neigh=math.inf)
    assert not np.allclose(spc_batch(far, TGT, OBS3, g)[:-1], spc_batch(pos, TGT, OBS3, g), atol=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_mirror_symmetry(seed):
    rng = np.random.default_rng(seed)
    half = rng.uniform([0.15, -0.8, 1.6], [0.9, 0.8, 2.4], (5, 3))
    mir = half * [-1, 1, 1]
    pos = np.vstack([half, mir])
    obs = np.array([[0.0, 3.0, 0.15], [1.0, 2.0, 0.15], [-1.0, 2.0, 0.15]])
    for kind in ("spc", "pfc"):
        out = controller_batch(kind, pos, TGT, obs, A)
        np.testing.assert_allclose(out[5:], out[:5] * [-1, 1, 1], rtol=0, atol=1e-9)


# ----------------------------------------------------------------------------- batched == per drone
@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 50),
    per_observer=st.booleans(),
    with_obs=st.booleans(),
    global_r=st.booleans(),
    kind=st.sampled_from(["spc", "pfc"]),
    with_target=st.booleans(),
)
def test_batched_equals_per_drone(seed, n, per_observer, with_obs, global_r, kind, with_target):
    rng = np.random.default_rng(seed)
    prm = preset("A", r_neigh=math.inf) if global_r else A
    pos = lattice(n, rng, jitter=0.25)
    views = pos[None] + rng.normal(0, 0.1, (n, n, 3)) if per_observer else pos
    obs = OBS3 if with_obs else None
    tgt = TGT if with_target else None
    got = controller_batch(kind, views, tgt, obs, prm)
    ref = per_drone(kind, views, tgt, obs, prm)
    assert got.shape == (n, 3)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("variant", [dict(), dict(include_current=False, deadband=False, dyn_n_from="own"),
                                     dict(normalize_obstacles=True, dynamic_n=False)])
def test_batched_equals_per_drone_variants(variant):
    rng = np.random.default_rng(7)
    prm = preset("B", **variant)
    pos = lattice(20, rng)
    for views in (pos, pos[None] + rng.normal(0, 0.1, (20, 20, 3))):
        for kind in ("spc", "pfc"):
            np.testing.assert_allclose(controller_batch(kind, views, TGT, OBS3, prm),
                                       per_drone(kind, views, TGT, OBS3, prm), rtol=1e-9, atol=1e-12)


def test_large_flock_sparse_equals_dense_and_per_drone():
    rng = np.random.default_rng(11)
    pos = lattice(300, rng)
    for kind in ("spc", "pfc"):
        kd = controller_batch(kind, pos, TGT, OBS3, A, method="sparse")
        auto = controller_batch(kind, pos, TGT, OBS3, A)
        dense = controller_batch(kind, pos, TGT, OBS3, A, method="dense")
        np.testing.assert_array_equal(kd, auto)
        np.testing.assert_allclose(kd, dense, rtol=1e-9, atol=1e-12)
        sub = rng.choice(300, 25, replace=False)
        f = spc_setpoint if kind == "spc" else pfc_setpoint
        for i in sub:
            idx = neighbourhood(pos, i, A.r_neigh)
            np.testing.assert_allclose(kd[i], f(pos[i], pos[idx], TGT, OBS3, A, self_id=i, nbr_ids=idx),
                                       rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="sparse"):
        spc_batch(pos, TGT, OBS3, preset("A", r_neigh=math.inf), method="sparse")


# ----------------------------------------------------------------------------- degenerate cases
@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_coincident_pair_pushes_apart(method):
    p = np.array([1.0, 1.0, 2.0])
    views = np.array([p, p])
    for kind in ("spc", "pfc"):
        out = controller_batch(kind, views, None, None, A, method=method)
        assert np.all(np.isfinite(out))
        assert np.linalg.norm(out[0] - out[1]) > 0.1  # moved apart
        np.testing.assert_allclose(out[0] - p, -(out[1] - p), atol=1e-12)  # symmetric, deterministic
        np.testing.assert_array_equal(out, controller_batch(kind, views, None, None, A, method=method))
        np.testing.assert_allclose(out[:, 2], 2.0)  # horizontal push (no vertical stacking)
        np.testing.assert_allclose(out, per_drone(kind, views, None, None, A), atol=1e-12)
    out = spc_batch(views, None, None, A)
    np.testing.assert_allclose(np.linalg.norm(out[0] - p), 5 * 0.06, rtol=1e-9)


def test_three_coincident_drones_all_separate():
    p = np.array([0.0, 0.0, 2.0])
    out = spc_batch(np.array([p, p, p]), TGT, None, A)
    assert np.all(np.isfinite(out))
    d = np.linalg.norm(out[:, None] - out[None], axis=-1)
    assert d[np.triu_indices(3, 1)].min() > 0.05


def test_coincident_per_observer_views():
    p = np.array([0.0, 0.0, 2.0])
    views = np.broadcast_to(p, (3, 3, 3)).copy()
    for kind in ("spc", "pfc"):
        out = controller_batch(kind, views, TGT, OBS3, A)
        assert np.all(np.isfinite(out))
        np.testing.assert_allclose(out, per_drone(kind, views, TGT, OBS3, A), atol=1e-12)


def test_drone_inside_obstacle_moves_out():
    obs = np.array([[0.0, 0.0, 0.15]])
    p = np.array([0.1, 0.05, 2.0])  # centre distance 0.11 < r_k + r_d = 0.22
    for f in (spc_setpoint, pfc_setpoint):
        x = f(p, None, TGT, obs, A)
        assert np.all(np.isfinite(x))
        assert np.hypot(*x[:2]) > np.hypot(*p[:2]) + 0.05
        step = (x - p)[:2]
        assert step @ p[:2] / (np.linalg.norm(step) * np.linalg.norm(p[:2])) > 0.999  # radially out
    x = spc_setpoint(np.array([0.0, 0.0, 2.0]), None, None, obs, A)  # exactly on the axis
    assert np.all(np.isfinite(x)) and x[0] > 0.2 and x[1] == 0


def test_zero_gradient_holds():
    p = np.array([0.3, 0.4, 2.0])
    np.testing.assert_array_equal(spc_setpoint(p, None, p, None, A), p)
    np.testing.assert_array_equal(pfc_setpoint(p, None, p, None, A), p)
    np.testing.assert_array_equal(spc_setpoint(p, None, None, None, A), p)
    np.testing.assert_array_equal(spc_batch(p[None], p, None, A), p[None])


def test_nonfinite_gradient_holds():
    p = np.array([0.3, 0.4, 2.0])
    q = np.array([[0.3, 0.4, np.inf]])
    np.testing.assert_array_equal(spc_setpoint(p, q, TGT, None, A), p)
    np.testing.assert_array_equal(pfc_setpoint(p, q, TGT, None, A), p)


def test_nan_estimate_of_a_non_neighbour_is_ignored():
    rng = np.random.default_rng(5)
    pos = lattice(6, rng)
    views = np.broadcast_to(pos, (6, 6, 3)).copy()
    views[0, 5] = np.nan  # observer 0 lost drone 5
    out = spc_batch(views, TGT, OBS3, A)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out, per_drone("spc", views, TGT, OBS3, A), rtol=1e-9, atol=1e-12)


def test_empty_and_single():
    for f in (spc_batch, pfc_batch):
        assert f(np.zeros((0, 3)), TGT, OBS3, A).shape == (0, 3)
        assert f(np.zeros((0, 0, 3)), TGT, OBS3, A).shape == (0, 3)
        one = f(np.array([[0.0, 0.0, 2.0]]), TGT, OBS3, A)
        assert one.shape == (1, 3) and np.all(np.isfinite(one)) and one[0, 1] > 0  # seeks the target


def test_pfc_formula_and_step_cap():
    p = np.array([0.0, 0.0, 2.0])
    t = np.array([1.0, 0.0, 2.0])
    # single drone: grad = 2 w_tar (p - t) -> x = p - 0.007 * 300 * (p - t) = p + 2.1 (t - p)
    np.testing.assert_allclose(pfc_setpoint(p, None, t, None, A), p + [2.1, 0, 0], atol=1e-12)
    x = pfc_setpoint(p, [[0.05, 0.0, 2.0]], None, None, A)  # overlapped: huge push, capped at 3 m
    np.testing.assert_allclose(x, p - [3.0, 0, 0], atol=1e-9)


def test_bad_inputs():
    with pytest.raises(ValueError, match="views"):
        spc_batch(np.zeros((3, 2, 3)), TGT, None, A)
    with pytest.raises(ValueError, match="kind"):
        controller_batch("mpc", np.zeros((2, 3)), TGT, None, A)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- compiled kernels (numba)
OBS11 = np.column_stack([np.linspace(-1.5, 3.5, 11), np.linspace(3.0, -0.5, 11), np.full(11, 0.12)])
LITERAL = dict(include_current=False, deadband=False, dyn_n_from="own", normalize_obstacles=True)


def run_dense_kernel(kind, views, target, obs, prm):
    """Call kernel.dense_tick as spc._dense does; returns (ok, out)."""
    V = np.asarray(views, dtype=float)
    out = np.full((V.shape[0], 3), np.nan)
    t = spc._NO_TARGET if target is None else np.asarray(target, dtype=float)
    ok = dense_tick(V[None] if V.ndim == 2 else V, t, target is not None, np.asarray(obs, dtype=float).reshape(-1, 3),
                    kind == "pfc", out, *spc._kernel_args(prm))
    return ok, out


def run_edges_kernel(kind, P, target, obs, prm):
    out = np.full((len(P), 3), np.nan)
    t = spc._NO_TARGET if target is None else np.asarray(target, dtype=float)
    ok = edges_tick(P, candidate_pairs(P, prm.r_neigh), t, target is not None,
                    np.asarray(obs, dtype=float).reshape(-1, 3), kind == "pfc", out, *spc._kernel_args(prm))
    return ok, out


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("n_obs", [0, 3, 11])
@pytest.mark.parametrize("with_target", [True, False])
@pytest.mark.parametrize("per_observer", [False, True])
@pytest.mark.parametrize("variant", ["A", "literal", "global", "literal_global"])
def test_dense_kernel_equals_per_drone(seed, n_obs, with_target, per_observer, variant):
    rng = np.random.default_rng(100 + seed)
    prm = preset("A", **(LITERAL if "literal" in variant else {}),
                 **({"r_neigh": math.inf} if "global" in variant else {}))
    n = (9, 14, 30)[seed]
    pos = lattice(n, rng, jitter=0.2)
    views = pos[None] + rng.normal(0, 0.1, (n, n, 3)) if per_observer else pos
    obs = OBS11[:n_obs]
    tgt = rng.uniform([-1, 2, 1], [1, 6, 3]) if with_target else None
    for kind in ("spc", "pfc"):
        ok, out = run_dense_kernel(kind, views, tgt, obs, prm)
        assert ok  # the compiled path really ran
        ref = per_drone(kind, views, tgt, obs, prm)
        np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(controller_batch(kind, views, tgt, obs, prm), out)
        own = views if views.ndim == 2 else views[np.arange(n), np.arange(n)]
        assert np.linalg.norm(out - own, axis=1).max() > 0.01  # non-trivial: drones move


@pytest.mark.parametrize("n_obs", [0, 3, 11])
@pytest.mark.parametrize("variant", [dict(), LITERAL, dict(dynamic_n=False, w_obs=0.0)])
def test_edges_kernel_equals_per_drone_and_numpy_edges(variant, n_obs):
    rng = np.random.default_rng(21)
    prm = preset("B", **variant)
    pos = lattice(150, rng)  # > DENSE_MAX: the sparse path
    obs = OBS11[:n_obs]
    src, dst = sparse_edges(pos, prm.r_neigh)
    for tgt in (TGT, None):
        for kind in ("spc", "pfc"):
            ok, out = run_edges_kernel(kind, pos, tgt, obs, prm)
            assert ok
            np.testing.assert_array_equal(controller_batch(kind, pos, tgt, obs, prm), out)
            np.testing.assert_allclose(out, spc._edges_rows(pos, src, dst, tgt, obs, prm, kind), rtol=1e-12,
                                       atol=1e-12)
            f = spc_setpoint if kind == "spc" else pfc_setpoint
            for i in rng.choice(150, 20, replace=False):
                idx = neighbourhood(pos, i, prm.r_neigh)
                np.testing.assert_allclose(out[i], f(pos[i], pos[idx], tgt, obs, prm), rtol=1e-12, atol=1e-12)
            assert np.linalg.norm(out - pos, axis=1).max() > 0.01


def test_kernel_accepts_any_layout_without_recompiling():
    rng = np.random.default_rng(4)
    pos = lattice(9, rng)
    V = pos[None] + rng.normal(0, 0.1, (9, 9, 3))
    ref = spc_batch(V, TGT, OBS3, A)
    ro = V.copy()
    ro.flags.writeable = False
    sliced = np.concatenate([V, np.zeros((9, 9, 1))], axis=2)[:, :, :3]  # non-contiguous, as loop.py may pass
    for views in (np.asfortranarray(V), ro, sliced, V[::-1, ::-1][::-1, ::-1]):
        np.testing.assert_array_equal(spc_batch(views, TGT, OBS3, A), ref)
    shared = spc_batch(pos, TGT, OBS3, A)
    np.testing.assert_array_equal(spc_batch(np.broadcast_to(pos, (9, 9, 3)), TGT, OBS3, A), shared)
    np.testing.assert_array_equal(spc_batch(np.asfortranarray(pos), TGT.tolist(), OBS3.tolist(), A), shared)
    assert len(dense_tick.signatures) == 1 and len(edges_tick.signatures) == 1  # eager, nothing compiled on a tick


def _dense_general(kind, views, target, obs, prm):
    V = np.asarray(views, dtype=float)
    t = None if target is None else np.asarray(target, dtype=float)
    return spc._dense_rows(V, V.ndim == 2, 0, len(V), t, np.asarray(obs, dtype=float).reshape(-1, 3), prm, kind)


def _bailout_cases():
    rng = np.random.default_rng(8)
    pos = lattice(9, rng)
    co = pos.copy()
    co[4] = co[3]  # coincident pair
    axis = pos.copy()
    axis[2, :2] = OBS3[1, :2]  # drone exactly on an obstacle axis
    nan_views = np.broadcast_to(pos, (9, 9, 3)).copy()
    nan_views[0, 8] = np.nan  # observer 0 lost drone 8 (a non-neighbour estimate)
    at_target = np.vstack([pos, [[8.0, 8.0, 2.0]]])  # isolated drone exactly at the target: g = 0
    co_views = pos[None] + rng.normal(0, 0.05, (9, 9, 3))
    co_views[5, 6] = co_views[5, 5]  # observer 5 sees drone 6 exactly at its own position
    return [
        ("coincident", co, TGT, OBS3, ("spc", "pfc")),
        ("coincident_views", co_views, TGT, OBS3, ("spc", "pfc")),
        ("obstacle_axis", axis, TGT, OBS3, ("spc", "pfc")),
        ("nan_view", nan_views, TGT, OBS3, ("spc", "pfc")),
        ("zero_gradient", at_target, np.array([8.0, 8.0, 2.0]), OBS3[:0], ("spc",)),
        ("zero_gradient_no_target", pos[:1], None, None, ("spc",)),
    ]


@pytest.mark.parametrize("case", _bailout_cases(), ids=lambda c: c[0])
def test_kernel_bails_out_to_the_general_path(case):
    _, views, tgt, obs, kinds = case
    obs = np.zeros((0, 3)) if obs is None else obs
    for kind in kinds:
        ok, _ = run_dense_kernel(kind, views, tgt, obs, A)
        assert not ok
        got = controller_batch(kind, views, tgt, obs, A)
        np.testing.assert_array_equal(got, _dense_general(kind, views, tgt, obs, A))
        assert np.all(np.isfinite(got))
        np.testing.assert_allclose(got, per_drone(kind, views, tgt, obs, A), rtol=1e-12, atol=1e-12)


def test_zero_gradient_bailout_holds_only_that_drone():
    rng = np.random.default_rng(8)
    pos = np.vstack([lattice(9, rng), [[8.0, 8.0, 2.0]]])
    tgt = np.array([8.0, 8.0, 2.0])
    out = spc_batch(pos, tgt, None, A)
    np.testing.assert_array_equal(out[-1], pos[-1])  # held
    assert np.linalg.norm(out[:-1] - pos[:-1], axis=1).min() > 0.01  # the others still move
    np.testing.assert_allclose(out, per_drone("spc", pos, tgt, None, A), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("case", ["coincident", "obstacle_axis"])
def test_edges_kernel_bails_out_to_numpy_edges(case):
    rng = np.random.default_rng(12)
    pos = lattice(120, rng)
    if case == "coincident":
        pos[11] = pos[10]
    else:
        pos[7, :2] = OBS3[0, :2]
    for kind in ("spc", "pfc"):
        ok, _ = run_edges_kernel(kind, pos, TGT, OBS3, A)
        assert not ok
        got = controller_batch(kind, pos, TGT, OBS3, A)
        np.testing.assert_array_equal(got, spc._edges_rows(pos, *sparse_edges(pos, A.r_neigh), TGT, OBS3, A, kind))
        np.testing.assert_allclose(got, per_drone(kind, pos, TGT, OBS3, A), rtol=1e-12, atol=1e-12)
