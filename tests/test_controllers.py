"""The baselines against their own equations (hand-computed cases, property tests), the shared velocity
estimator and the set-point integrator (docs/controllers.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cfflock.controller import (
    Observation,
    OlfatiParams,
    OlfatiSaber,
    Reynolds,
    ReynoldsParams,
    SetpointIntegrator,
    VelocityEstimator,
)
from cfflock.controller.base import clip_norm
from cfflock.controller.olfati import bump, olfati_accel, phi, phi_alpha, phi_beta, sigma_1, sigma_grad, sigma_norm
from cfflock.controller.reynolds import reynolds_accel
from cfflock.controller.velocity import alpha_beta

NO_OBS = np.zeros((0, 3))


def obs_of(views, target=None, obstacles=NO_OBS, velocities=None, t=0.0, dt=0.02):
    views = np.asarray(views, float)
    return Observation(t, dt, np.arange(views.shape[0]), views, None if target is None else np.asarray(target, float),
                       np.asarray(obstacles, float).reshape(-1, 3), velocities)


# ----------------------------------------------------------------------------- Reynolds
def test_reynolds_two_drones_by_hand():
    p = ReynoldsParams(w_coh=0.5, w_ali=2.0, w_sep=0.3, r_sep=0.7, r_perc=0.9)
    views = [[0, 0, 2], [0.5, 0, 2]]
    vel = np.array([[0.0, 0, 0], [0.2, 0.1, 0]])
    v = np.array([[0.1, 0, 0], [0.0, 0, 0]])
    f = reynolds_accel(obs_of(views, velocities=vel), v, p)
    np.testing.assert_allclose(f["coh"], [[0.25, 0, 0], [-0.25, 0, 0]])  # w_coh (q - p)
    np.testing.assert_allclose(f["ali"], [[2 * (0.2 - 0.1), 0.2, 0], [0, 0, 0]])  # w_ali (w_j - v_i)
    push = 0.3 * (1 / 0.5 - 1 / 0.7)  # w_sep (1/d - 1/r_sep), away from the other
    np.testing.assert_allclose(f["sep"], [[-push, 0, 0], [push, 0, 0]])
    np.testing.assert_allclose(f["tar"], -p.w_tar * v)  # no target: brake
    np.testing.assert_allclose(f["obs"], 0.0)


def test_reynolds_neighbourhood_is_strict_and_separation_range():
    p = ReynoldsParams(r_perc=0.5, r_sep=0.4)
    f = reynolds_accel(obs_of([[0, 0, 0], [0.5, 0, 0]]), np.zeros((2, 3)), p)  # exactly r_perc: not a neighbour
    assert not f["coh"].any() and not f["sep"].any()
    f = reynolds_accel(obs_of([[0, 0, 0], [0.45, 0, 0]]), np.zeros((2, 3)), p)  # neighbour, beyond r_sep
    assert f["coh"].any() and not f["sep"].any()


@pytest.mark.parametrize(("dist", "speed"), [(3.0, 1.0), (0.5, 0.25)])
def test_reynolds_arrival(dist, speed):
    p = ReynoldsParams(v_max=1.0, r_slow=2.0, w_tar=3.0)
    v = np.array([[0.0, 0.1, 0]])
    f = reynolds_accel(obs_of([[1, 1, 2]], target=[1 + dist, 1, 2]), v, p)
    np.testing.assert_allclose(f["tar"], 3.0 * (np.array([[speed, 0, 0]]) - v))  # v_des = v_max e / max(|e|, r_slow)


def test_reynolds_obstacle_push_in_xy():
    p = ReynoldsParams(w_obs=2.0, r_avoid=0.5, r_drone=0.07)
    ob = [[1.0, 0.0, 0.15]]
    f = reynolds_accel(obs_of([[1.0, 0.4, 2.0]], obstacles=ob), np.zeros((1, 3)), p)
    c = 0.4 - 0.15 - 0.07  # surface clearance
    np.testing.assert_allclose(f["obs"], [[0, 2.0 * (1 / c - 1 / 0.5), 0]])
    far = reynolds_accel(obs_of([[1.0, 0.8, 2.0]], obstacles=ob), np.zeros((1, 3)), p)
    assert not far["obs"].any()  # clearance 0.58 > r_avoid


def test_reynolds_coincident_and_nonfinite_views_stay_finite():
    p = ReynoldsParams()
    f = reynolds_accel(obs_of([[0, 0, 2], [0, 0, 2], [0.5, 0, 2]]), np.zeros((3, 3)), p)
    s = f["sep"]
    assert np.isfinite(s).all() and s[0, 2] == s[1, 2] == 0.0
    assert np.linalg.norm(s[0, :2] - s[1, :2]) > 1.0  # pushed apart horizontally, opposite ways
    g = reynolds_accel(obs_of([[0, 0, 2], [np.nan, 0, 2], [0.5, 0, 2]]), np.zeros((3, 3)), p)
    assert all(np.isfinite(g[k][[0, 2]]).all() for k in g)  # a NaN neighbour is simply not seen


def _lattice(rng, n):
    pts = rng.uniform(-1.0, 1.0, (n, 3))
    return pts * [1, 1, 0.3] + [0, 0, 2]


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 8))
def test_reynolds_equivariance(seed, n):
    """Relabelling drones relabels the output; shifting everything (target included) shifts nothing else."""
    rng = np.random.default_rng(seed)
    P, V = _lattice(rng, n), rng.normal(0, 0.3, (n, 3))
    vel = rng.normal(0, 0.3, (n, 3))
    tgt = rng.uniform(-2, 2, 3)
    p = ReynoldsParams()
    a = reynolds_accel(obs_of(P, target=tgt, velocities=vel), V, p)
    perm = rng.permutation(n)
    b = reynolds_accel(obs_of(P[perm], target=tgt, velocities=vel[perm]), V[perm], p)
    shift = np.array([3.0, -1.0, 0.5])
    c = reynolds_accel(obs_of(P + shift, target=tgt + shift, velocities=vel), V, p)
    for k in a:
        np.testing.assert_allclose(b[k], a[k][perm], atol=1e-9)
        np.testing.assert_allclose(c[k], a[k], atol=1e-9)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 7))
def test_per_observer_views_with_equal_rows_equal_shared(seed, n):
    rng = np.random.default_rng(seed)
    P, vel = _lattice(rng, n), rng.normal(0, 0.3, (n, 3))
    tgt, ob = rng.uniform(-2, 2, 3), [[0.5, 0.5, 0.15]]
    for ctl_cls, prm in ((Reynolds, ReynoldsParams()), (OlfatiSaber, OlfatiParams())):
        a = ctl_cls(prm, n).step(obs_of(P, tgt, ob, vel))
        b = ctl_cls(prm, n).step(obs_of(np.broadcast_to(P, (n, n, 3)), tgt, ob, np.broadcast_to(vel, (n, n, 3))))
        np.testing.assert_allclose(a, b, atol=1e-12)


# ----------------------------------------------------------------------------- Olfati-Saber functions
def test_sigma_norm_and_gradient_by_hand():
    z = np.array([3.0, 4.0, 0.0])
    assert sigma_norm(z, 0.1) == pytest.approx((math.sqrt(1 + 0.1 * 25) - 1) / 0.1)
    np.testing.assert_allclose(sigma_grad(z, 0.1), z / math.sqrt(3.5))
    assert sigma_1(np.array(3.0)) == pytest.approx(3 / math.sqrt(10))


@settings(max_examples=30, deadline=None)
@given(x=st.lists(st.floats(-20, 20), min_size=3, max_size=3), eps=st.floats(0.01, 2.0))
def test_sigma_grad_is_the_gradient_of_the_sigma_norm(x, eps):
    x = np.array(x)
    h = 1e-6
    fd = np.array([(sigma_norm(x + h * e, eps) - sigma_norm(x - h * e, eps)) / (2 * h) for e in np.eye(3)])
    np.testing.assert_allclose(sigma_grad(x, eps), fd, atol=1e-6)


def test_bump_and_phi():
    h = 0.2
    np.testing.assert_allclose(bump(np.array([-0.1, 0.0, 0.1, 0.2, 0.6, 1.0, 1.2]), h),
                               [0, 1, 1, 1, 0.5, 0, 0], atol=1e-12)
    assert phi(np.array(0.0), 5.0, 5.0) == 0.0  # a = b: c = 0, phi(0) = 0
    a, b = 2.0, 8.0
    c = abs(a - b) / math.sqrt(4 * a * b)
    assert phi(np.array(0.0), a, b) == pytest.approx(0.5 * ((a + b) * c / math.sqrt(1 + c * c) + a - b))
    assert phi(np.array(0.0), a, b) == pytest.approx(0.0, abs=1e-12)  # the paper's c makes phi(0) = 0
    # attraction saturates at a, repulsion at b (0 < a <= b: pushing apart is the stronger)
    assert phi(np.array(1e6), a, b) == pytest.approx(a, rel=1e-6) and phi(np.array(-1e6), a, b) == pytest.approx(-b)


def test_phi_alpha_zero_at_d_and_beyond_r():
    p = OlfatiParams()
    s = lambda x: (math.sqrt(1 + p.eps * x * x) - 1) / p.eps  # noqa: E731
    assert phi_alpha(np.array(s(p.d)), p) == pytest.approx(0.0, abs=1e-12)
    assert phi_alpha(np.array(s(0.8 * p.d)), p) < 0 < phi_alpha(np.array(s(1.1 * p.d)), p)
    assert phi_alpha(np.array(s(p.r_ratio * p.d) * 1.001), p) == 0.0
    db = s(p.d_obs_ratio * p.d)
    assert phi_beta(np.array(0.5 * db), p) < 0 and phi_beta(np.array(db * 1.001), p) == 0.0


@pytest.mark.parametrize("scale", [0.8, 1.0, 1.1])
def test_olfati_pair_repels_attracts_or_rests(scale):
    p = OlfatiParams(c1_gamma=0.0, c2_gamma=0.0)
    sep = scale * p.d * p.unit
    u = olfati_accel(obs_of([[0, 0, 2], [sep, 0, 2]]), np.zeros((2, 3)), p)["alpha"]
    s = lambda x: (math.sqrt(1 + p.eps * x * x) - 1) / p.eps  # noqa: E731
    dq = scale * p.d
    mag = p.unit * p.c1_alpha * float(phi_alpha(np.array(s(dq)), p)) * dq / math.sqrt(1 + p.eps * dq * dq)
    np.testing.assert_allclose(u, [[mag, 0, 0], [-mag, 0, 0]], atol=1e-12)
    assert (mag < 0) if scale < 1 else (mag > 0) if scale > 1 else abs(mag) < 1e-12


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 6))
def test_alpha_gradient_term_is_minus_the_gradient_of_the_pair_potential(seed, n):
    """c1 sum phi_alpha(|q_j - q_i|_s) n_ij = -grad_qi sum_j psi_alpha(|q_j - q_i|_s), psi_alpha' = phi_alpha."""
    rng = np.random.default_rng(seed)
    p = OlfatiParams(c2_alpha=0.0, c1_gamma=0.0, c2_gamma=0.0, h_alpha=0.2)
    Q = rng.uniform(0, 0.8, (n, 3))
    u = olfati_accel(obs_of(Q), np.zeros((n, 3)), p)["alpha"]

    r = p.r_ratio * p.d
    zr = (math.sqrt(1 + p.eps * r * r) - 1) / p.eps
    grid = np.linspace(0, zr, 40001)
    psi = np.concatenate([[0], np.cumsum((phi_alpha(grid[1:], p) + phi_alpha(grid[:-1], p)) / 2 * np.diff(grid))])

    def potential(qi, i):  # c1 unit^2 sum_j psi_alpha(|(q_j - q_i) / unit|_s): in metres, u = -grad of it
        z = sigma_norm((np.delete(Q, i, 0) - qi) / p.unit, p.eps)
        return p.c1_alpha * p.unit**2 * np.interp(np.minimum(z, zr), grid, psi).sum()

    i = int(rng.integers(n))
    h = 1e-5
    fd = np.array([(potential(Q[i] + h * e, i) - potential(Q[i] - h * e, i)) / (2 * h) for e in np.eye(3)])
    np.testing.assert_allclose(u[i], -fd, atol=2e-3 * max(1.0, np.abs(u[i]).max()))


def test_olfati_beta_agent_of_a_cylinder():
    p = OlfatiParams(c1_gamma=0.0, c2_gamma=0.0, c2_beta=0.0, unit=1.0, d=1.0)
    R = 0.15 + p.r_drone
    gap = 0.3
    u = olfati_accel(obs_of([[R + gap, 0, 2]], obstacles=[[0, 0, 0.15]]), np.zeros((1, 3)), p)["beta"]
    dq = np.array([-gap, 0.0, 0.0])  # qh - q: the closest surface point, at the drone's height
    expect = p.c1_beta * phi_beta(sigma_norm(dq, p.eps), p) * sigma_grad(dq, p.eps)
    np.testing.assert_allclose(u[0], expect, atol=1e-12)
    assert u[0, 0] > 0  # pushed away from the cylinder
    # damping towards the beta-agent's velocity: radial velocity removed, tangential scaled by mu = R/D
    q = OlfatiParams(c1_gamma=0.0, c2_gamma=0.0, c1_beta=0.0, c2_beta=1.0, unit=1.0, d=1.0)
    v = np.array([[0.5, 0.4, 0.1]])
    ub = olfati_accel(obs_of([[R + gap, 0, 2]], obstacles=[[0, 0, 0.15]]), v, q)["beta"]
    mu = R / (R + gap)
    zb = sigma_norm(dq, q.eps)
    db = (math.sqrt(1 + q.eps * (q.d_obs_ratio * q.d) ** 2) - 1) / q.eps
    b = float(bump(np.array(zb / db), q.h_beta))
    np.testing.assert_allclose(ub[0], b * (np.array([0.0, mu * 0.4, 0.1]) - v[0]), atol=1e-12)


def test_olfati_gamma_by_hand():
    p = OlfatiParams(unit=0.1, c1_gamma=3.0, c2_gamma=0.5)
    v = np.array([[0.2, 0, 0]])
    u = olfati_accel(obs_of([[0.3, 0.4, 2.0]], target=[0, 0, 2]), v, p)["gamma"]
    e = np.array([3.0, 4.0, 0.0])  # (q - q_target) / unit
    np.testing.assert_allclose(u[0], -0.1 * 3.0 * e / math.sqrt(26) - 0.5 * v[0])


def test_olfati_params_keep_the_papers_rules():
    p = OlfatiParams()
    assert p.c1_alpha < p.c1_gamma < p.c1_beta
    assert p.a <= p.b and 0 <= p.h_alpha < 1 and 0 <= p.h_beta < 1
    with pytest.raises(ValueError, match="a must be <= b"):
        OlfatiParams(a=6.0, b=5.0)


# ----------------------------------------------------------------------------- integrator and estimator
def test_setpoint_integrator_by_hand():
    it = SetpointIntegrator(3, v_max=1.0, a_max=2.0, lead_max=0.5)
    idx = np.array([0, 2])
    p = np.array([[0.0, 0, 1], [1.0, 1, 1]])
    r = it.step(idx, p, np.array([[1.0, 0, 0], [0, 10.0, 0]]), 0.1)  # first sight: r = p, v = 0
    np.testing.assert_allclose(it.v[idx], [[0.1, 0, 0], [0, 0.2, 0]])  # a clipped to 2
    np.testing.assert_allclose(r, p + it.v[idx] * 0.1)
    for _ in range(200):
        r = it.step(idx, p, np.array([[5.0, 0, 0], [0, 5.0, 0]]), 0.1)
    np.testing.assert_allclose(np.linalg.norm(it.v[idx], axis=1), 1.0)  # v_max
    np.testing.assert_allclose(np.linalg.norm(r - p, axis=1), 0.5)  # the leash
    assert not it.seen[1]


def test_clip_norm():
    x = np.array([[3.0, 4.0, 0.0], [0.1, 0, 0]])
    np.testing.assert_allclose(clip_norm(x, 1.0), [[0.6, 0.8, 0], [0.1, 0, 0]])
    assert clip_norm(x, math.inf) is x


@pytest.mark.parametrize("rate", [10.0, 20.0, 50.0])
def test_alpha_beta_has_a_double_pole_at_exp_minus_wn_dt(rate):
    wn, dt = 4.0, 1 / rate
    a, b = alpha_beta(wn, dt)
    roots = np.roots([1.0, -(2 - a - b), 1 - a])
    np.testing.assert_allclose(roots, [math.exp(-wn * dt)] * 2, rtol=1e-6)


def test_estimator_tracks_a_constant_velocity_at_any_rate():
    for rate in (10.0, 50.0):
        est = VelocityEstimator(2, wn=4.0)
        v0 = np.array([[0.5, -0.2, 0.0], [0.0, 0.0, 0.3]])
        out = None
        for k in range(int(5 * rate)):
            t = k / rate
            out = est.update(t, np.arange(2), v0 * t + [1.0, 2.0, 3.0])
        np.testing.assert_allclose(out, v0, atol=1e-6)


def test_estimator_noise_is_filtered():
    rng = np.random.default_rng(0)
    est = VelocityEstimator(1, wn=4.0)
    vs = []
    for k in range(2000):
        vs.append(est.update(k * 0.02, np.array([0]), rng.normal(0, 0.1, (1, 3)))[0])
    sd = np.std(np.array(vs[200:]), axis=0)
    assert (sd < 0.1).all()  # raw finite differences: 7 m/s


def test_estimator_tracks_by_mission_index_and_per_observer():
    est = VelocityEstimator(3, wn=4.0)
    for k in range(200):
        t = k * 0.02
        est.update(t, np.array([0, 2]), np.array([[t, 0, 0], [0, 2 * t, 0]]))
    out = est.update(4.0, np.array([2]), np.array([[0, 8.0, 0]]))  # drone 0 left the flock: drone 2 keeps its track
    np.testing.assert_allclose(out, [[0, 2.0, 0]], atol=1e-3)
    # a NaN view reads NaN and leaves the track; a gap longer than reset_after_s restarts at rest
    nan = est.update(4.02, np.array([2]), np.array([[np.nan, 0, 0]]))
    assert np.isnan(nan).all()
    again = est.update(5.0, np.array([2]), np.array([[0, 10.0, 0]]))
    np.testing.assert_allclose(again, 0.0)
    po = VelocityEstimator(2)
    V = np.zeros((2, 2, 3))
    for k in range(60):
        V[0, 1] = [0.02 * k, 0, 0]  # drone 0 sees drone 1 move, drone 1 sees itself still
        out = po.update(k * 0.02, np.arange(2), V)
    assert out[0, 1, 0] > 0.9 and abs(out[1, 1, 0]) < 1e-12 and out.shape == (2, 2, 3)


def test_estimator_refuses_a_bad_bandwidth():
    with pytest.raises(ValueError):
        VelocityEstimator(2, wn=0.0)


def test_obstacle_terms_follow_their_geometric_rules():
    """The tuning scenario has no obstacles: these parameters come from the geometry (docs/controllers.md)."""
    from cfflock.controller.olfati import beta_gain, with_paper_rules
    from cfflock.metrics import Thresholds

    r = ReynoldsParams()
    clear_surface = Thresholds.from_radii(r.r_drone, 0.15, 0.06, 4.0).clear_thr - 0.15 - r.r_drone
    assert r.w_obs * (1 / clear_surface - 1 / r.r_avoid) == pytest.approx(2 * r.a_max, rel=0.01)
    assert r.r_avoid == pytest.approx(r.v_max**2 / r.a_max, abs=0.07)
    o = OlfatiParams()
    assert with_paper_rules(o) == o  # the defaults obey c2 = 2 sqrt(c1) and c1_beta = beta_gain
    assert o.c1_beta == beta_gain(o) >= 2 * o.c1_gamma
    assert o.r_ratio * o.d * o.unit == pytest.approx(0.9)  # the interaction range is SPC's r_H
