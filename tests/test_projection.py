"""Projection (Definition 3.9, NOTES §6) in the metric of K."""

from __future__ import annotations

import numpy as np
import pytest

from adaptid.model.design import design
from adaptid.observer.spec import EngineSpec
from adaptid.observer.observer import Observer
from adaptid.observer.reference import projection
from adaptid.model.gains import gain_matrix
from adaptid.model.structure import ModelStructure
from adaptid.simulation.signals import make_components
from adaptid.simulation.truth import simulate


def _spec_with_K(K, theta_max=1.0, epsilon=0.5):
    q = K.shape[0]
    mdl = ModelStructure(q, 1, q, np.zeros((q, q)), np.zeros((q, 1)), np.eye(q), np.zeros((q, 1)))
    d = design(mdl, Q=2.0, A_H=-1.0)
    return EngineSpec.from_design(d, K, robust=False, projection=(theta_max, epsilon))


def test_property_3_10_and_tangency():
    """For theta on or outside the boundary and theta* inside the set:
    (theta* - theta)^T K^-1 (Proj_K(theta, g) - K g) >= 0 (so V only decreases),
    and at G = 1 the projected direction does not leave the set."""
    rng = np.random.default_rng(1)
    q = 4
    for _ in range(500):
        M = rng.standard_normal((q, q))
        K = M @ M.T + 0.1 * np.eye(q)
        spec = _spec_with_K(K)
        theta = rng.standard_normal(q)
        theta *= np.sqrt(1.0 + 0.5 * rng.random()) / np.linalg.norm(theta)  # 0 <= G <= 1
        star = rng.standard_normal(q)
        star *= rng.random() / np.linalg.norm(star)  # inside |theta*| <= theta_max
        g = rng.standard_normal(q)
        Kg = K @ g
        out, active = projection(spec, theta, Kg)
        lhs = (star - theta) @ np.linalg.solve(K, out - Kg)
        assert lhs >= -1e-12
        if active:
            G = (theta @ theta - 1.0) / 0.5
            # d/dt G = grad G^T theta' = (1 - G) grad G^T K g
            assert (2 * theta / 0.5) @ out == pytest.approx((1 - G) * (2 * theta / 0.5) @ Kg, rel=1e-9, abs=1e-12)
        else:
            np.testing.assert_array_equal(out, Kg)


def test_inside_the_set_projection_is_identity():
    K = np.diag([2.0, 3.0])
    spec = _spec_with_K(K, theta_max=5.0)
    out, active = projection(spec, np.array([1.0, 1.0]), np.array([4.0, 4.0]))
    assert not active
    np.testing.assert_array_equal(out, [4.0, 4.0])


def _random_run(seed, integrator, gain, theta_frac, eps, noise=0.2, T=400.0):
    rng = np.random.default_rng(100 + seed)
    n, m = 3, 1
    M = rng.standard_normal((n, n))
    A = M - (np.linalg.eigvals(M).real.max() + 1.0) * np.eye(n)
    B = rng.standard_normal((n, m))
    t = np.arange(0, T + 1e-9, 0.02)
    comps = make_components([{"type": "prbs", "hold": 0.2, "amplitude": 2.0, "seed": seed + 1}], m, 0, T)
    sim = simulate(A, B, comps, t, np.zeros(n), measurement_noise=noise, seed=seed)
    mdl = ModelStructure(n, m, n, np.zeros((n, n)), np.zeros((n, m)), "all", "all")
    d = design(mdl, Q=20.0, A_H=-10.0, sigma_A=float(np.linalg.norm(A, 2)))
    theta_max = theta_frac * np.linalg.norm(mdl.theta_of(A, B))
    K = gain_matrix(mdl, gain, gain)
    spec = EngineSpec.from_design(d, K, robust=bool(seed % 2), integrator=integrator, projection=(theta_max, eps))
    res = Observer(spec).run(t, sim.y, sim.u)
    dev = res.theta - spec.theta0
    return res, np.einsum("ij,ij->i", dev, dev), theta_max**2 + eps


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
@pytest.mark.parametrize("seed", range(4))
def test_projection_keeps_theta_in_its_set_over_long_random_runs(seed, integrator):
    """Random stable 3-state systems, noisy PRBS data, a set smaller than the
    truth: theta never leaves theta^T theta <= theta_max^2 + epsilon. With
    moderate gains the continuous-time operator alone keeps it there with RK4
    (the sampled-data guard never fires) and almost always with Euler."""
    res, r2, lim = _random_run(seed, integrator, gain=3.0, theta_frac=0.5, eps=1.0)
    assert r2.max() <= lim * (1 + 1e-12)
    assert res.projection_active.mean() > 0.05
    if integrator == "rk4":
        assert not res.projection_clipped.any()
    else:
        assert res.projection_clipped.mean() < 0.01
    assert np.all(np.isfinite(res.x_hat))


@pytest.mark.parametrize("seed", range(2))
def test_sampled_data_guard_keeps_theta_in_set_with_fast_adaptation(seed):
    """Gains so high that a 20 ms step jumps across the thin band 0 <= G <= 1:
    the guard scales theta back, and says so."""
    res, r2, lim = _random_run(seed, "rk4", gain=30.0, theta_frac=0.5, eps=0.2)
    assert r2.max() <= lim * (1 + 1e-12)
    assert res.projection_clipped.any()
