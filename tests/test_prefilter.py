"""Prefilters making the recorded estimate x^_f (Assumption 2.3)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal
from scipy.integrate import solve_ivp

from adaptid import ConfigError, DataError
from adaptid.observer.prefilter import CausalButterworth, PrefilterSpec, apply


def _noisy_sine(t, seed=0, sigma=0.1):
    rng = np.random.default_rng(seed)
    clean = np.column_stack([np.sin(2 * np.pi * 0.3 * t), np.cos(2 * np.pi * 0.2 * t)])
    return clean, clean + sigma * rng.standard_normal(clean.shape)


def test_zero_phase_butterworth_removes_noise_without_lag():
    t = np.arange(0, 100.0, 0.02)
    clean, noisy = _noisy_sine(t)
    yf = apply(PrefilterSpec("butterworth", cutoff_hz=2.0, order=4), t, noisy)
    inner = slice(200, -200)
    err = yf[inner] - clean[inner]
    assert np.std(err) < 0.3 * 0.1  # about sqrt(2 Hz / 25 Hz) of the noise
    assert abs(np.mean(err * np.gradient(clean[inner], axis=0))) < 1e-4  # no lag: error uncorrelated with slope


def test_savgol_keeps_cubics_and_smooths():
    t = np.arange(0, 10.0, 0.01)
    cubic = np.column_stack([0.1 * t**3 - t, t**2])
    np.testing.assert_allclose(apply(PrefilterSpec("savgol", window=31, order=3), t, cubic), cubic, atol=1e-9)
    clean, noisy = _noisy_sine(t)
    yf = apply(PrefilterSpec("savgol", window=51, order=3), t, noisy)
    assert np.std(yf - clean) < 0.5 * 0.1


def test_causal_butterworth_matches_first_order_hold_simulation():
    """The causal filter is the analog Butterworth, exact for inputs linear between samples."""
    rng = np.random.default_rng(2)
    t = np.cumsum(0.01 + 0.02 * rng.random(400))  # non-uniform
    v = np.sin(3 * t) + 0.2 * rng.standard_normal(len(t))
    f = CausalButterworth(4, 1.5, 1)
    out = np.array([f.step(tt, [vv])[0] for tt, vv in zip(t, v)])
    z, p, k = scipy.signal.butter(4, 2 * np.pi * 1.5, analog=True, output="zpk")
    sys = scipy.signal.ZerosPolesGain(z, p, k).to_ss()
    x0 = -np.linalg.solve(sys.A, sys.B[:, 0] * v[0])
    sol = solve_ivp(
        lambda tt, x: sys.A @ x + sys.B[:, 0] * np.interp(tt, t, v),
        (t[0], t[-1]), x0, t_eval=t, rtol=1e-11, atol=1e-12, max_step=0.005,
    )
    np.testing.assert_allclose(out, (sys.C @ sol.y)[0], atol=1e-7)
    assert out[0] == pytest.approx(v[0])  # starts at steady state


def test_causal_filter_lags_zero_phase_does_not():
    t = np.arange(0, 60.0, 0.02)
    y = np.sin(2 * np.pi * 0.5 * t)[:, None]
    zp = apply(PrefilterSpec("butterworth", cutoff_hz=2.0), t, y)
    ca = apply(PrefilterSpec("causal-butterworth", cutoff_hz=2.0), t, y)
    inner = slice(500, -500)
    assert np.abs(zp[inner] - y[inner]).max() < 1e-3
    assert np.abs(ca[inner] - y[inner]).max() > 0.1


def test_non_uniform_times_are_resampled():
    rng = np.random.default_rng(3)
    t = np.cumsum(0.015 + 0.01 * rng.random(5000))
    clean = np.sin(2 * np.pi * 0.2 * t)[:, None]
    yf = apply(PrefilterSpec("butterworth", cutoff_hz=1.0), t, clean)
    assert np.abs(yf[100:-100] - clean[100:-100]).max() < 2e-3


def test_prefilter_errors():
    t = np.arange(0, 1.0, 0.1)
    with pytest.raises(ConfigError, match="below the Nyquist"):
        apply(PrefilterSpec("butterworth", cutoff_hz=6.0), t, np.zeros((10, 1)))
    with pytest.raises(DataError, match="needs more than"):
        apply(PrefilterSpec("butterworth", cutoff_hz=1.0), t, np.zeros((10, 1)))
    with pytest.raises(DataError, match="fewer than prefilter.window"):
        apply(PrefilterSpec("savgol", window=51, order=3), t, np.zeros((10, 1)))
    with pytest.raises(ConfigError, match="cutoff_hz is required"):
        PrefilterSpec("butterworth")
    with pytest.raises(ConfigError, match="odd number"):
        PrefilterSpec("savgol", window=20, order=3)
    with pytest.raises(ConfigError, match="must be one of"):
        PrefilterSpec("kalman")


def test_the_causal_filter_gives_the_same_numbers_however_the_samples_are_grouped():
    """step per sample, one block, and blocks cut at random (decimal time stamps with their
    jitter, a gap, a new rate): the same numbers to the last bit."""
    t = np.concatenate([np.round(np.arange(0, 20, 0.02), 10), 25.0 + np.round(np.arange(0, 10, 0.01), 10)])
    v = np.column_stack([np.sin(3 * t), np.cos(t) + 0.1 * np.random.default_rng(2).standard_normal(len(t))])
    one = CausalButterworth(4, 2.0, 2)
    by_step = np.array([one.step(a, b) for a, b in zip(t, v)])
    whole = CausalButterworth(4, 2.0, 2).block(t, v)
    f = CausalButterworth(4, 2.0, 2)
    cuts = np.sort(np.random.default_rng(1).choice(np.arange(1, len(t)), 40, replace=False))
    parts = np.vstack([f.block(t[a:b], v[a:b]) for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(t)])])
    np.testing.assert_array_equal(whole, by_step)
    np.testing.assert_array_equal(parts, by_step)
