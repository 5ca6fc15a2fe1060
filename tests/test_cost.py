"""Cost terms, analytic gradients (vs finite differences), clipping and presets."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cfflock.controller import (
    PRESETS,
    SPCParams,
    cost,
    cost_terms,
    gradient,
    gradient_terms,
    preset,
)

P = preset("A")
OBS3 = np.array([[2.0, 1.5, 0.15], [3.5, 3.5, 0.15], [0.0, 3.0, 0.15]])


def ref_terms(p, nbrs, target, obstacles, prm: SPCParams) -> dict[str, float]:
    """Independent plain-math transcription of spc-notes §3.1 (no 1/|K| unless normalize_obstacles)."""
    m = len(nbrs)
    coh = sep = 0.0
    for q in nbrs:
        d = math.dist(p, q)
        coh += d * d
        sep += 1.0 / max(d - 2 * prm.r_drone, prm.hat0) ** 2
    out = {"coh": prm.w_coh * coh / m if m else 0.0, "sep": prm.w_sep * sep / m if m else 0.0}
    if target is None:
        out["tar"] = 0.0
    else:
        c = [(p[k] + sum(q[k] for q in nbrs)) / (m + 1) for k in range(3)]
        out["tar"] = prm.w_tar * math.dist(target, c) ** 2
    o = 0.0
    for ox, oy, r in obstacles:
        o += 1.0 / max(math.hypot(p[0] - ox, p[1] - oy) - r - prm.r_drone, prm.hat0) ** 2
    if prm.normalize_obstacles and len(obstacles):
        o /= len(obstacles)
    out["obs"] = prm.w_obs * o
    return out


# ----------------------------------------------------------------------------- presets
def test_presets_match_contract():
    a, b, hw = preset("A"), preset("B"), preset("hardware")
    assert (a.w_coh, a.w_sep, a.w_tar, a.w_obs) == (20, 9, 150, 12)
    assert (a.eps, a.n_star, a.pfc_gain, a.r_neigh, a.r_drone, a.hat0) == (0.06, 5, 0.007, 0.9, 0.07, 1e-6)
    assert a.include_current and a.deadband and a.dynamic_n and not a.normalize_obstacles
    assert a.dyn_n_from == "local_centroid" and a.pfc_max_step == 3.0
    assert dataclasses.replace(a, n_star=3, pfc_gain=0.005) == b
    assert (hw.eps, hw.n_star, hw.r_neigh, hw.w_obs, hw.pfc_gain) == (0.025, 3, math.inf, 0.0, 0.007)
    assert (hw.w_coh, hw.w_sep, hw.w_tar) == (20, 9, 150)
    assert set(PRESETS) == {"A", "B", "hardware"}
    assert preset("B", eps=0.04).eps == 0.04 and preset("B", eps=0.04).n_star == 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.eps = 1.0  # type: ignore[misc]


def test_preset_errors():
    with pytest.raises(ValueError, match="unknown SPC preset 'C'"):
        preset("C")
    with pytest.raises(ValueError, match="unknown SPCParams field.*w_foo"):
        preset("A", w_foo=1.0)
    with pytest.raises(ValueError, match="dyn_n_from"):
        preset("A", dyn_n_from="centroid")


# ----------------------------------------------------------------------------- cost values
def test_cost_terms_hand_computed():
    p = np.array([0.0, 0.0, 2.0])
    nbrs = np.array([[0.5, 0.0, 2.0], [0.0, 0.3, 2.0]])
    tgt = np.array([1.0, 0.0, 2.0])
    obs = np.array([[0.0, -1.0, 0.15]])
    t = cost_terms(p, nbrs, tgt, obs, P)
    assert t["coh"] == pytest.approx(20 * (0.25 + 0.09) / 2)
    assert t["sep"] == pytest.approx(9 * (1 / 0.36**2 + 1 / 0.16**2) / 2)
    c = np.array([0.5, 0.3, 6.0]) / 3
    assert t["tar"] == pytest.approx(150 * float(((tgt - c) ** 2).sum()))
    assert t["obs"] == pytest.approx(12 / (1.0 - 0.22) ** 2)
    assert cost(p, nbrs, tgt, obs, P) == pytest.approx(sum(t.values()))


def test_empty_neighbourhood_and_no_target():
    p = np.array([1.0, 2.0, 2.0])
    t = cost_terms(p, np.zeros((0, 3)), [1.0, 3.0, 2.0], OBS3, P)
    assert t["coh"] == 0.0 and t["sep"] == 0.0
    assert t["tar"] == pytest.approx(150.0)
    assert t["obs"] == pytest.approx(sum(ref_terms(p, [], None, OBS3, P)["obs"] for _ in [0]))
    t2 = cost_terms(p, None, None, None, P)
    assert t2 == {"coh": 0.0, "sep": 0.0, "tar": 0.0, "obs": 0.0}
    g = gradient(p, None, None, None, P)
    assert np.array_equal(g, np.zeros(3))


def test_normalize_obstacles_divides_by_k():
    p = np.array([1.0, 2.0, 2.0])
    a = cost_terms(p, None, None, OBS3, P)["obs"]
    b = cost_terms(p, None, None, OBS3, preset("A", normalize_obstacles=True))["obs"]
    assert b == pytest.approx(a / 3)
    ga = gradient_terms(p, None, None, OBS3, P)["obs"]
    gb = gradient_terms(p, None, None, OBS3, preset("A", normalize_obstacles=True))["obs"]
    np.testing.assert_allclose(gb, ga / 3, rtol=1e-12)
    assert ga[2] == 0.0  # cylinders are infinitely tall


def test_obstacle_uses_each_radius():
    p = np.array([0.0, 0.0, 1.0])
    obs = np.array([[1.0, 0.0, 0.1], [0.0, -1.0, 0.4]])
    t = cost_terms(p, None, None, obs, P)["obs"]
    assert t == pytest.approx(12 * (1 / (1 - 0.17) ** 2 + 1 / (1 - 0.47) ** 2))


def test_clipped_cost_and_gradient():
    p = np.zeros(3)
    q = np.array([[0.1, 0.0, 0.0]])  # overlapped: d - 2 r_d < 0
    assert cost_terms(p, q, None, None, P)["sep"] == pytest.approx(9 / 1e-12)
    g = gradient_terms(p, q, None, None, P)["sep"]
    # (2 w_sep / m) (p_j - p_i) / (hat0 * d): huge, along the line to the neighbour
    np.testing.assert_allclose(g, [2 * 9 / 1e-6, 0, 0], rtol=1e-12)
    # continuous at the clip onset s^3 = hat0 (s = 1 cm)
    d0 = 0.14 + 1e-2
    g_lo = gradient_terms(p, [[d0 - 1e-9, 0, 0]], None, None, P)["sep"][0]
    g_hi = gradient_terms(p, [[d0 + 1e-9, 0, 0]], None, None, P)["sep"][0]
    assert g_lo == pytest.approx(g_hi, rel=1e-6)


def test_coincident_points_finite_and_deterministic():
    p = np.array([1.0, 1.0, 2.0])
    g = gradient(p, [p], None, None, P)
    assert np.all(np.isfinite(g)) and g[0] > 0 and g[1] == 0 and g[2] == 0  # neighbour taken at +x
    g0 = gradient(p, [p], None, None, P, self_id=0, nbr_ids=[1])
    g1 = gradient(p, [p], None, None, P, self_id=1, nbr_ids=[0])
    np.testing.assert_allclose(g0, -g1)  # opposite pushes: the pair separates
    assert np.linalg.norm(g0) == pytest.approx(18e6)
    assert g0[2] == 0.0
    # drone exactly on an obstacle axis: finite, pushed towards +x
    go = gradient(np.array([0.0, 3.0, 2.0]), None, None, OBS3, P)
    assert np.all(np.isfinite(go)) and go[0] < 0 and go[2] == 0.0
    assert np.isfinite(cost(np.array([0.0, 3.0, 2.0]), [[0.0, 3.0, 2.0]], None, OBS3, P))


# ----------------------------------------------------------------------------- gradient vs FD
def _config(seed: int, m: int, k: int):
    """Random p_i, m neighbours and k obstacles outside the clipped region (+2 cm margin)."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-2, 2, 3)
    dirs = rng.normal(size=(m, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    nbrs = p + dirs * rng.uniform(2 * 0.07 + 0.02, 1.2, (m, 1))
    rk = rng.uniform(0.1, 0.3, k)
    ang = rng.uniform(0, 2 * np.pi, k)
    D = rk + 0.07 + rng.uniform(0.02, 2.0, k)
    obs = np.column_stack([p[0] + D * np.cos(ang), p[1] + D * np.sin(ang), rk])
    tgt = rng.uniform(-3, 3, 3)
    return p, nbrs, tgt, obs


def _fd(f, p, h=1e-6):
    g = np.zeros(3)
    for a in range(3):
        e = np.zeros(3)
        e[a] = h
        g[a] = (f(p + e) - f(p - e)) / (2 * h)
    return g


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    m=st.integers(0, 6),
    k=st.integers(0, 4),
    norm_obs=st.booleans(),
    with_target=st.booleans(),
)
def test_gradient_matches_finite_differences(seed, m, k, norm_obs, with_target):
    prm = preset("A", normalize_obstacles=norm_obs)
    p, nbrs, tgt, obs = _config(seed, m, k)
    tgt = tgt if with_target else None
    gt = gradient_terms(p, nbrs, tgt, obs, prm)
    for name in ("coh", "sep", "tar", "obs"):
        fd = _fd(lambda x, name=name: cost_terms(x, nbrs, tgt, obs, prm)[name], p)
        c = abs(cost_terms(p, nbrs, tgt, obs, prm)[name])
        err = np.linalg.norm(fd - gt[name])
        assert err <= 1e-6 * np.linalg.norm(gt[name]) + 1e-8 * (1 + c), (name, fd, gt[name])
    fd = _fd(lambda x: cost(x, nbrs, tgt, obs, prm), p)
    g = gradient(p, nbrs, tgt, obs, prm)
    np.testing.assert_allclose(g, sum(gt.values()), rtol=1e-12, atol=1e-12)
    c = cost(p, nbrs, tgt, obs, prm)
    assert np.linalg.norm(fd - g) <= 1e-6 * np.linalg.norm(g) + 1e-8 * (1 + c)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(0, 6), k=st.integers(0, 4))
def test_cost_matches_independent_transcription(seed, m, k):
    p, nbrs, tgt, obs = _config(seed, m, k)
    nbrs = np.vstack([nbrs, p + [0.05, 0, 0]]) if m else nbrs  # include one clipped pair
    got = cost_terms(p, nbrs, tgt, obs, P)
    ref = ref_terms(list(p), [list(q) for q in nbrs], list(tgt), obs.tolist(), P)
    for name in ref:
        assert got[name] == pytest.approx(ref[name], rel=1e-12, abs=1e-12)
