"""Sensing-error models: statistics, clipping, hold behaviour, determinism."""

import numpy as np
import pytest

from cfflock.sim.noise import LpsNoise, PaperNoise


def test_paper_views_shape_and_independence():
    n = 6
    noise = PaperNoise(n, sigma=0.1, rng=np.random.default_rng(0))
    truth = np.arange(n * 3, dtype=float).reshape(n, 3)
    v = noise.views(truth, 0.0)
    assert v.shape == (n, n, 3)
    off = v - truth[None]
    # every (observer, observed) pair has its own offset, including the diagonal
    assert np.all(np.abs(off) > 0)
    assert np.unique(off.reshape(-1)).size == n * n * 3
    assert not np.allclose(off[0, 1], off[2, 1])


def test_paper_std_and_redraw_every_call():
    n = 10
    noise = PaperNoise(n, sigma=0.1, rng=np.random.default_rng(1))
    truth = np.zeros((n, 3))
    samples = np.stack([noise.views(truth, 0.02 * k) for k in range(200)])
    assert samples.std() == pytest.approx(0.1, rel=0.1)
    assert not np.array_equal(samples[0], samples[1])
    assert abs(samples.mean()) < 0.005


def test_paper_clipping():
    noise = PaperNoise(20, sigma=0.1, clip_sigma=1.0, rng=np.random.default_rng(2))
    v = noise.views(np.zeros((20, 3)), 0.0)
    assert np.abs(v).max() <= 0.1 + 1e-15
    assert np.isclose(np.abs(v).max(), 0.1)  # ~32 % of draws are beyond 1 sigma, clipped to it


def test_paper_hold():
    noise = PaperNoise(3, sigma=0.1, hold_s=0.1, rng=np.random.default_rng(3))
    truth = np.zeros((3, 3))
    a = noise.views(truth, 0.0)
    b = noise.views(truth + 1.0, 0.05)
    np.testing.assert_allclose(b - 1.0, a)  # held offsets, new truth
    c = noise.views(truth, 0.0999)
    np.testing.assert_array_equal(c, a)
    d = noise.views(truth, 0.1)
    assert not np.array_equal(d, a)
    e = noise.views(truth, 0.15)
    np.testing.assert_array_equal(e, d)  # hold measured from the last draw (t = 0.1)


def test_paper_deterministic():
    truth = np.zeros((4, 3))
    a = [PaperNoise(4, rng=np.random.default_rng(9)).views(truth, 0.0) for _ in range(2)]
    np.testing.assert_array_equal(a[0], a[1])


def lps_series(noise: LpsNoise, times) -> np.ndarray:
    return np.stack([noise.sample(t) for t in times])


def test_lps_stationary_std_per_axis():
    noise = LpsNoise(10, sigma=0.10, sigma_z=0.12, tau=0.3, outlier_rate=0.0, bias=0.0,
                     rng=np.random.default_rng(4))
    e = lps_series(noise, np.arange(20000) * 0.02)
    std = e.reshape(-1, 3).std(axis=0)
    np.testing.assert_allclose(std, [0.10, 0.10, 0.12], rtol=0.1)


def test_lps_autocorrelation_at_tau():
    noise = LpsNoise(10, tau=0.3, outlier_rate=0.0, bias=0.0, rng=np.random.default_rng(7))
    x = lps_series(noise, np.arange(30000) * 0.05)[:, :, 0]
    lag = 6  # 0.3 s
    rho = np.mean(x[:-lag] * x[lag:]) / np.mean(x * x)
    assert rho == pytest.approx(np.exp(-1.0), abs=0.04)


def test_lps_irregular_sampling_keeps_stationary_std():
    # exact discretisation for the elapsed time: irregular sampling does not change the statistics
    noise = LpsNoise(10, tau=0.3, outlier_rate=0.0, bias=0.0, rng=np.random.default_rng(5))
    steps = np.random.default_rng(6).choice([0.005, 0.02, 0.1], size=20000)
    e = lps_series(noise, np.concatenate([[0.0], np.cumsum(steps)]))
    np.testing.assert_allclose(e.reshape(-1, 3).std(axis=0), [0.10, 0.10, 0.12], rtol=0.1)


def test_lps_bias_constant_and_bounded():
    noise = LpsNoise(50, bias=0.04, outlier_rate=0.0, rng=np.random.default_rng(8))
    assert np.abs(noise.bias).max() <= 0.04
    assert np.abs(noise.bias).max() > 0.03
    e = lps_series(noise, np.arange(10000) * 0.05)
    np.testing.assert_allclose(e.mean(axis=0), noise.bias, atol=0.03)


def test_lps_outliers_rate_and_size():
    noise = LpsNoise(20, sigma=0.01, sigma_z=0.01, outlier_rate=0.01, outlier_mag=(0.3, 1.0), bias=0.0,
                     rng=np.random.default_rng(10))
    hits, mags = 0, []
    for k in range(5000):
        e = noise.sample(0.02 * k)
        hits += noise.outliers.sum()
        mags.extend(np.linalg.norm(e[noise.outliers], axis=1))
    assert hits / (20 * 5000) == pytest.approx(0.01, rel=0.15)
    mags = np.array(mags)
    assert mags.min() > 0.25 and mags.max() < 1.06


def test_lps_same_time_same_error_and_monotonic():
    noise = LpsNoise(3, rng=np.random.default_rng(11))
    a = noise.sample(1.0)
    np.testing.assert_array_equal(noise.sample(1.0), a)
    assert not np.array_equal(noise.sample(1.02), a)
    with pytest.raises(ValueError):
        noise.sample(0.5)


def test_lps_deterministic():
    a = lps_series(LpsNoise(4, rng=np.random.default_rng(12)), np.arange(100) * 0.02)
    b = lps_series(LpsNoise(4, rng=np.random.default_rng(12)), np.arange(100) * 0.02)
    np.testing.assert_array_equal(a, b)
