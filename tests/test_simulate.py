"""Truth simulator: exactness against independent solutions, noise, signals."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from adaptid import ConfigError
from adaptid.simulation.signals import evaluate, lfsr_sequence, make_components
from adaptid.simulation.truth import simulate

A = np.array([[-1.0, 1.0], [-4.0, -2.0]])
B = np.array([[1.0], [2.0]])


def _reference(components, t, x0, m=1):
    def f(tt, x):
        return A @ x + B @ evaluate(components, np.array([tt]), m)[0]

    sol = solve_ivp(f, (t[0], t[-1]), x0, t_eval=t, rtol=1e-12, atol=1e-12, method="DOP853", max_step=0.01)
    return sol.y.T


def test_sines_are_exact():
    t = np.arange(0, 20.0 + 1e-9, 0.02)
    comps = make_components([{"type": "sine", "omega": 1.0}, {"type": "sine", "omega": 5.0, "phase": 0.3}], 1, 0, 20)
    sim = simulate(A, B, comps, t, [1.0, 5.0])
    np.testing.assert_allclose(sim.x, _reference(comps, t, [1.0, 5.0]), atol=1e-9)
    np.testing.assert_allclose(sim.u[:, 0], np.sin(t) + np.sin(5 * t + 0.3), atol=1e-15)


def test_step_between_samples_is_exact():
    """A step at t = 1.005 (between 50 Hz samples): closed form x(t) = e^{At} x0 + A^-1 (e^{A(t-ts)} - I) B."""
    t = np.arange(0, 3.0 + 1e-9, 0.02)
    comps = make_components([{"type": "step", "time": 1.005, "amplitude": 2.0}], 1, 0, 3)
    sim = simulate(A, B, comps, t, [0.5, -1.0])
    ref = []
    for tt in t:
        x = scipy.linalg.expm(A * tt) @ [0.5, -1.0]
        if tt > 1.005:
            x = x + np.linalg.solve(A, (scipy.linalg.expm(A * (tt - 1.005)) - np.eye(2)) @ B[:, 0] * 2.0)
        ref.append(x)
    np.testing.assert_allclose(sim.x, np.array(ref), atol=1e-12)


def test_prbs_is_maximal_length_and_exact():
    bits = lfsr_sequence(5, 62, seed=3)
    assert np.array_equal(bits[:31], bits[31:])  # period 2^5 - 1
    assert bits[:31].sum() == 16  # m-sequence balance: 2^(k-1) ones
    t = np.arange(0, 10.0 + 1e-9, 0.01)
    comps = make_components([{"type": "prbs", "hold": 0.1, "bits": 7, "amplitude": 1.5}], 1, 0, 10)
    sim = simulate(A, B, comps, t, [0.0, 0.0])
    assert set(np.unique(sim.u)) == {-1.5, 1.5}
    # exact ZOH: propagate with the discrete map of one 0.01 s interval
    Ad = scipy.linalg.expm(A * 0.01)
    Bd = np.linalg.solve(A, (Ad - np.eye(2)) @ B)
    x = np.zeros(2)
    mid = evaluate(comps, 0.5 * (t[1:] + t[:-1]), 1)[:, 0]  # the level held over each interval
    for k in range(len(t) - 1):
        x = Ad @ x + Bd[:, 0] * mid[k]
    np.testing.assert_allclose(sim.x[-1], x, atol=1e-12)


def test_chirp_close_to_reference():
    t = np.arange(0, 10.0 + 1e-9, 0.02)
    comps = make_components([{"type": "chirp", "f0_hz": 0.1, "f1_hz": 3.0, "period": 10.0}], 1, 0, 10)
    sim = simulate(A, B, comps, t, [0.0, 0.0])
    np.testing.assert_allclose(sim.x, _reference(comps, t, [0.0, 0.0]), atol=2e-6)


def test_multisine_schroeder_and_channels():
    comps = make_components(
        [
            {"type": "multisine", "channel": 2, "frequencies_hz": [0.1, 0.2, 0.3], "amplitude": 3.0},
            {"type": "sine", "channel": 1, "freq_hz": 0.5},
        ],
        2, 0, 10,
    )
    t = np.linspace(0, 10, 101)
    u = evaluate(comps, t, 2)
    K = 3
    ref = sum(3.0 / np.sqrt(K) * np.sin(2 * np.pi * f * t - np.pi * k * (k - 1) / K) for k, f in zip(range(1, 4), [0.1, 0.2, 0.3]))
    np.testing.assert_allclose(u[:, 1], ref, atol=1e-12)
    np.testing.assert_allclose(u[:, 0], np.sin(np.pi * t), atol=1e-12)


def test_noise_is_seeded_and_has_the_given_std():
    t = np.arange(0, 400.0 + 1e-9, 0.02)
    comps = make_components([{"type": "sine", "omega": 1.0}], 1, 0, 400)
    a = simulate(A, B, comps, t, [1.0, 5.0], measurement_noise=0.1, seed=7)
    b = simulate(A, B, comps, t, [1.0, 5.0], measurement_noise=0.1, seed=7)
    c = simulate(A, B, comps, t, [1.0, 5.0], measurement_noise=0.1, seed=8)
    np.testing.assert_array_equal(a.y, b.y)
    assert not np.array_equal(a.y, c.y)
    v = a.y - a.x
    assert np.std(v) == pytest.approx(0.1, rel=0.03)
    assert abs(np.mean(v)) < 0.005
    # process noise changes the states, not only the measurements
    w = simulate(A, B, comps, t, [1.0, 5.0], process_noise=0.5, seed=7)
    assert np.abs(w.x - a.x).max() > 0.05


def test_partial_measurement_and_bad_input():
    t = np.arange(0, 1.0 + 1e-9, 0.1)
    comps = make_components([{"type": "sine", "omega": 1.0}], 1, 0, 1)
    sim = simulate(A, B, comps, t, [1.0, 5.0], p=1)
    assert sim.y.shape == (len(t), 1)
    np.testing.assert_array_equal(sim.y[:, 0], sim.x[:, 0])
    with pytest.raises(ConfigError, match="type must be one of"):
        make_components([{"type": "triangle"}], 1, 0, 1)
    with pytest.raises(ConfigError, match="exactly one of omega"):
        make_components([{"type": "sine"}], 1, 0, 1)
    with pytest.raises(ConfigError, match="channel must be an integer between 1 and m = 1"):
        make_components([{"type": "sine", "omega": 1.0, "channel": 2}], 1, 0, 1)
    with pytest.raises(ConfigError, match="unknown key 'freq'"):
        make_components([{"type": "sine", "freq": 1.0}], 1, 0, 1)


def test_measurement_noise_only_equals_simulate_with_that_seed():
    from adaptid.simulation.truth import measurement_noise_only

    t = np.arange(0, 50.0 + 1e-9, 0.02)
    comps = make_components([{"type": "sine", "omega": 1.0}, {"type": "prbs", "amplitude": 0.5, "hold": 0.3}], 1, 0, 50)
    clean = simulate(A, B, comps, t, [1.0, 5.0], p=1)
    for seed in (0, 11):
        ref = simulate(A, B, comps, t, [1.0, 5.0], p=1, measurement_noise=0.2, seed=seed)
        got = measurement_noise_only(clean, 0.2, seed)
        np.testing.assert_array_equal(got.y, ref.y)
        np.testing.assert_array_equal(got.x, ref.x)


def test_fast_recursion_matches_the_loop():
    # one transition matrix takes the fast path (the recursion in C); the same data with a
    # second, equal matrix for the last interval takes the loop; they agree
    from adaptid.simulation.lti import recursion_varying as _recursion

    rng = np.random.default_rng(3)
    Phi = scipy.linalg.expm(np.array([[-1.0, 1.0], [-4.0, -2.0]]) * 0.02)
    F = rng.standard_normal((5000, 2))
    x0 = np.array([1.0, -2.0])
    modal = _recursion(Phi[None], np.zeros(5000, dtype=int), F, x0)
    loop = _recursion(np.stack([Phi, Phi]), np.r_[np.zeros(4999, dtype=int), 1], F, x0)
    np.testing.assert_allclose(modal, loop, rtol=1e-10, atol=1e-10)
