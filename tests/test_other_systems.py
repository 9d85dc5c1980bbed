"""Systems other than the paper's, from CSV files through the fit pipeline."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from adaptid import fit, parse_config, read_csv
from adaptid.inputs.config import DataSpec
from adaptid.inputs.recording import write_csv
from adaptid.observer.prefilter import PrefilterSpec
from adaptid.simulation.signals import make_components
from adaptid.simulation.truth import simulate

INPUTS = [
    {"type": "multisine", "channel": 1, "frequencies_hz": [0.05, 0.13, 0.31, 0.7, 1.1, 1.7]},
    {"type": "multisine", "channel": 2, "frequencies_hz": [0.07, 0.19, 0.43, 0.83, 1.3, 2.1]},
]


def random_system(seed, n, m):
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    A = M - (np.linalg.eigvals(M).real.max() + 1.0) * np.eye(n)
    return A, rng.standard_normal((n, m))


def csv_round_trip(tmp_path, sim, p, m):
    names = DataSpec("time", tuple(f"u{i + 1}" for i in range(m)), tuple(f"y{i + 1}" for i in range(p)))
    path = tmp_path / "rec.csv"
    write_csv(path, ["time", *names.inputs, *names.outputs], np.hstack([sim.t[:, None], sim.u, sim.y]))
    rec = read_csv(path, names)
    np.testing.assert_array_equal(rec.y, sim.y)
    return rec, names


def config(A0, B0, uA, uB, A, B, names, p, **observer):
    n, m = B0.shape
    ob = {"Q": 20.0, "gamma_A": 25.0, "gamma_B": 25.0, "robust": False, "regressor_gain": "whiten"}
    ob |= {"A_H": -10.0} if p == n else {"L1": -10.0, "coupling": True, "projection": {"enabled": False}}
    ob |= observer
    return parse_config(
        {
            "model": {"n": n, "m": m, "p": p, "A": A0.tolist(), "B": B0.tolist(), "unknown_A": uA.tolist(), "unknown_B": uB.tolist(), "sigma_A": float(np.linalg.norm(A, 2)) + 0.1},
            "observer": ob,
            "data": {"time": names.time, "inputs": list(names.inputs), "outputs": list(names.outputs)},
            "truth": {"A": A.tolist(), "B": B.tolist()},
        }
    )


@pytest.mark.parametrize(("seed", "n", "m", "p", "grey"), [(3, 6, 2, 6, False), (4, 3, 2, 3, True), (5, 4, 2, 2, False), (6, 5, 1, 3, False)])
def test_exact_recovery_without_noise(tmp_path, seed, n, m, p, grey):
    A, B = random_system(seed, n, m)
    if p < n:  # the unknown block must leave a Hurwitz A_4 (Fact 3.12)
        A[p:, p:] -= (np.linalg.eigvals(A[p:, p:]).real.max() + 1.0) * np.eye(n - p)
    uA = np.zeros((n, n), int)
    uB = np.zeros((n, m), int)
    uA[:p, :p] = 1
    uB[:p, :] = 1
    if grey:  # grey box: a few entries of the block known
        uA[0, 1] = 0
        uB[1, 0] = 0
    A0, B0 = np.where(uA, 0.0, A), np.where(uB, 0.0, B)
    T = 300.0
    t = np.arange(0, T + 1e-9, 0.01)
    sim = simulate(A, B, make_components(INPUTS[:m], m, 0, T), t, np.zeros(n), p=p)
    rec, names = csv_round_trip(tmp_path, sim, p, m)
    fr = fit(config(A0, B0, uA, uB, A, B, names, p), rec)
    theta = fr.config.model.theta_of(A, B)
    rel = np.abs(fr.config.model.theta_of(fr.A_hat, fr.B_hat) - theta).max() / np.abs(theta).max()
    assert rel < 1e-3
    # known entries stay at their values
    np.testing.assert_array_equal(fr.A_hat[uA == 0], A[uA == 0])


@pytest.mark.parametrize(("seed", "n", "noise", "bound"), [(4, 3, 0.05, 0.03), (7, 4, 0.05, 0.06), (3, 6, 0.01, 0.15)])
def test_noisy_estimates_bounded(tmp_path, seed, n, noise, bound):
    """Measurement noise of `noise` x the signal's standard deviation, the default
    pipeline (zero-phase Butterworth on y and u, u2 on, averaged estimates):
    errors stay bounded; the 6-state system has a Gram condition number of
    about 2e5 and so the largest error."""
    m = 2
    A, B = random_system(seed, n, m)
    T = 300.0
    t = np.arange(0, T + 1e-9, 0.01)
    comps = make_components(INPUTS, m, 0, T)
    sd = simulate(A, B, comps, t, np.zeros(n)).x.std(axis=0)
    sim = simulate(A, B, comps, t, np.zeros(n), measurement_noise=noise * sd, seed=1)
    rec, names = csv_round_trip(tmp_path, sim, n, m)
    ones = np.ones((n, n), int)
    cfg = config(np.zeros((n, n)), np.zeros((n, m)), ones, np.ones((n, m), int), A, B, names, n, robust=True)
    cfg = replace(cfg, prefilter=PrefilterSpec("butterworth", cutoff_hz=3.0, order=4))
    fr = fit(cfg, rec)
    assert np.all(np.isfinite(fr.result.theta))
    theta = cfg.model.theta_of(A, B)
    rel = np.abs(cfg.model.theta_of(fr.A_hat_avg, fr.B_hat_avg) - theta).max() / np.abs(theta).max()
    assert rel < bound
