"""Mock LLC: step responses reproduce spc-notes §4.4, limits hold, noise is dt-independent."""

import numpy as np
import pytest

from cfflock.sim.llc import LLC_MODELS, LLCModel


def step_response(model: LLCModel, axis: int, size: float = 1.0, dt: float = 0.001, t_end: float = 6.0):
    """Noise-free response to a step of ``size`` on ``axis``: (t, x, v, a) traces."""
    m = model.without_noise()
    p, v, r = np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3))
    r[0, axis] = size
    xs, vs = [], []
    for _ in range(int(round(t_end / dt))):
        p, v = m.step(p, v, r, dt)
        xs.append(p[0, axis])
        vs.append(v[0, axis])
    t = (np.arange(len(xs)) + 1) * dt
    xs, vs = np.array(xs), np.array(vs)
    return t, xs, vs, np.diff(np.concatenate([[0.0], vs])) / dt


def reach_and_overshoot(model: LLCModel, axis: int, size: float = 1.0, dt: float = 0.001):
    t, x, _, _ = step_response(model, axis, size, dt)
    return t[np.argmax(x >= size)], 100.0 * (x.max() - size) / size


@pytest.mark.parametrize("dt", [0.001, 0.005])
@pytest.mark.parametrize(("name", "reach", "overshoot"), [("A", 1.34, 8.6), ("B", 0.63, 13.0)])
def test_xy_step_matches_table(name, reach, overshoot, dt):
    r, os_ = reach_and_overshoot(LLC_MODELS[name], 0, dt=dt)
    assert r == pytest.approx(reach, abs=0.05)
    assert os_ == pytest.approx(overshoot, abs=1.5)


@pytest.mark.parametrize("name", ["A", "B"])
def test_z_step_matches_table(name):
    r, os_ = reach_and_overshoot(LLC_MODELS[name], 2)
    assert r == pytest.approx(1.53, abs=0.05)
    assert os_ == pytest.approx(1.0, abs=0.5)


def test_small_step_matches_table():
    assert reach_and_overshoot(LLC_MODELS["A"], 1, 0.3)[1] == pytest.approx(9.5, abs=1.5)
    assert reach_and_overshoot(LLC_MODELS["B"], 1, 0.3)[1] == pytest.approx(14.2, abs=1.5)


def test_b_faster_and_overshoots_more_than_a():
    ra, oa = reach_and_overshoot(LLC_MODELS["A"], 0)
    rb, ob = reach_and_overshoot(LLC_MODELS["B"], 0)
    assert rb < 0.5 * ra
    assert ob / oa == pytest.approx(1.5, abs=0.15)


@pytest.mark.parametrize("name", ["A", "B"])
@pytest.mark.parametrize("axis", [0, 2])
def test_velocity_and_acceleration_limits(name, axis):
    m = LLC_MODELS[name]
    _, _, v, a = step_response(m, axis, size=5.0, dt=0.001)
    vmax, amax = m.vmax[axis], m.amax[axis]
    assert np.abs(v).max() <= vmax + 1e-12
    assert np.abs(v).max() > 0.99 * vmax  # a 5 m step saturates the velocity
    assert np.abs(a).max() <= amax + 1e-9


def test_vectorised_matches_single_rows():
    m = LLC_MODELS["B"]
    rng = np.random.default_rng(1)
    pos, vel, ref = rng.normal(size=(3, 5, 3))
    p_all, v_all = m.step(pos, vel, ref, 0.005)
    for i in range(5):
        p_i, v_i = m.step(pos[i : i + 1], vel[i : i + 1], ref[i : i + 1], 0.005)
        np.testing.assert_array_equal(p_all[i], p_i[0])
        np.testing.assert_array_equal(v_all[i], v_i[0])


def hover_jitter(dt: float, seed: int) -> float:
    m = LLC_MODELS["A"]
    rng = np.random.default_rng(seed)
    n = 200
    p, v, r = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    for _ in range(int(round(4.0 / dt))):
        p, v = m.step(p, v, r, dt, rng)
    return float(p[:, 0].std())


def test_noise_effect_independent_of_dt():
    # white noise of constant spectral density: the stationary hover jitter is the same at any step;
    # analytic value: sqrt(q / (4 zeta wn^3)) with q = accel_noise^2 * 5 ms
    m = LLC_MODELS["A"]
    expected = np.sqrt(m.accel_noise**2 * 0.005 / (4 * m.zeta_xy * m.wn_xy**3))
    for dt in (0.001, 0.005):
        assert hover_jitter(dt, 3) == pytest.approx(expected, rel=0.15)


def test_noise_deterministic_for_seed():
    assert hover_jitter(0.005, 7) == hover_jitter(0.005, 7)
