"""Adaptation gains K: the paper's scalar gains, whitening, grey-box masks."""

from __future__ import annotations

import numpy as np
import pytest

from adaptid import DataError, DesignError, Truth
from adaptid.model.design import design
from adaptid.observer.spec import EngineSpec
from adaptid.observer.observer import Observer
from adaptid.model.gains import gain_matrix, gram_matrix
from adaptid.model.structure import ModelStructure
from adaptid.simulation.signals import make_components
from adaptid.simulation.truth import simulate


def test_scalar_gains_are_eq_4():
    """theta = A11 A12 B11 A21 A22 B21 (row-major over [A B]): K = diag(Gamma_A, Gamma_A, Gamma_B, ...)."""
    mdl = ModelStructure(2, 1, 2, np.zeros((2, 2)), np.zeros((2, 1)), "all", "all")
    K = gain_matrix(mdl, 40.0, 1.0)
    assert K.kind == "diagonal"
    np.testing.assert_allclose(np.asarray(K), np.diag([40.0, 40.0, 1.0, 40.0, 40.0, 1.0]))


def test_left_matrix_gain_couples_rows_of_one_column():
    mdl = ModelStructure(2, 1, 2, np.zeros((2, 2)), np.zeros((2, 1)), "all", "all")
    GA = np.array([[2.0, 0.5], [0.5, 1.0]])
    K = gain_matrix(mdl, GA, 3.0)
    assert K.kind == "dense"
    K = np.asarray(K)
    # theta = A11 A12 B11 A21 A22 B21; A11 and A21 share column 1 of A
    assert K[0, 3] == pytest.approx(0.5) and K[1, 4] == pytest.approx(0.5)
    assert K[0, 1] == 0.0 and K[0, 4] == 0.0 and K[0, 2] == 0.0
    assert K[0, 0] == pytest.approx(2.0) and K[3, 3] == pytest.approx(1.0)
    np.testing.assert_allclose(K[np.ix_([2, 5], [2, 5])], 3.0 * np.eye(2))


def test_whitening_is_inverse_gram_per_row():
    """Black box: theta' = gamma P e phi^T R^-1 (NOTES §5); masked row: (R_JJ)^-1."""
    mdl = ModelStructure(2, 1, 2, np.zeros((2, 2)), np.zeros((2, 1)), [[1, 1], [0, 1]], "all")
    rng = np.random.default_rng(0)
    phi = rng.standard_normal((500, 3)) @ np.array([[1.0, 0.3, 0.0], [0.0, 2.0, 0.5], [0.0, 0.0, 0.7]])
    R = gram_matrix(np.arange(500.0), phi)
    K = gain_matrix(mdl, 5.0, 5.0, "whiten", R)
    assert K.kind == "blocks"
    K = np.asarray(K)
    # theta = A11 A12 B11 | A22 B21: row 1 -> regressor entries 0, 1, 2; row 2 -> 1, 2
    np.testing.assert_allclose(K[:3, :3], 5.0 * np.linalg.inv(R), rtol=1e-10)
    np.testing.assert_allclose(K[3:, 3:], 5.0 * np.linalg.inv(R[np.ix_([1, 2], [1, 2])]), rtol=1e-10)
    assert not K[:3, 3:].any()  # rows do not couple


def test_whitening_rejects_unexciting_regressor():
    mdl = ModelStructure(1, 1, 1, np.zeros((1, 1)), np.zeros((1, 1)), "all", "all")
    phi = np.column_stack([np.ones(100), 2 * np.ones(100)])  # collinear
    with pytest.raises(DataError, match="not exciting"):
        gain_matrix(mdl, 1.0, 1.0, "whiten", gram_matrix(np.arange(100.0), phi))


def test_bad_gains_are_refused():
    mdl = ModelStructure(2, 1, 2, np.zeros((2, 2)), np.zeros((2, 1)), "all", "all")
    with pytest.raises(DesignError, match="gamma_A must be symmetric positive definite"):
        gain_matrix(mdl, -1.0, 1.0)
    with pytest.raises(DesignError, match="gamma_B"):
        gain_matrix(mdl, 1.0, [1.0, 2.0, 3.0])
    with pytest.raises(DesignError, match="regressor_gain must be symmetric positive definite"):
        gain_matrix(mdl, 1.0, 1.0, [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def test_whitening_identifies_ill_conditioned_grey_box_and_V_decreases():
    """A 4-state grey-box system whose regressor has kappa >> 100: the scalar law
    stalls, whitening converges; V (in the metric of K) is non-increasing."""
    A = np.array([[-0.5, 1.0, 0.0, 0.0], [-2.0, -0.3, 0.5, 0.0], [0.0, 0.0, -4.0, 1.0], [0.1, 0.0, -1.0, -6.0]])
    B = np.array([[0.0, 0.2], [1.0, 0.0], [0.0, 3.0], [0.5, 0.0]])
    uA = (np.abs(A) > 0).astype(int)
    uB = (np.abs(B) > 0).astype(int)
    mdl = ModelStructure(4, 2, 4, np.where(uA, 0.0, A), np.where(uB, 0.0, B), uA, uB)
    T = 300.0
    t = np.arange(0, T + 1e-9, 0.01)
    comps = make_components(
        [
            {"type": "multisine", "channel": 1, "frequencies_hz": [0.03, 0.11, 0.37, 0.9, 1.7]},
            {"type": "multisine", "channel": 2, "frequencies_hz": [0.05, 0.17, 0.5, 1.2, 2.3]},
        ],
        2, 0, T,
    )
    sim = simulate(A, B, comps, t, np.zeros(4))
    R = gram_matrix(t, np.hstack([sim.x, sim.u]))
    lam = np.linalg.eigvalsh(R)
    assert lam.max() / lam.min() > 100
    d = design(mdl, Q=20.0, A_H=-10.0)
    theta = mdl.theta_of(A, B)
    errs = {}
    for rg in ("none", "whiten"):
        K = gain_matrix(mdl, 25.0, 25.0, rg, R)
        res = Observer(EngineSpec.from_design(d, K, robust=False)).run(t, sim.y, sim.u, truth=Truth(A, B))
        errs[rg] = np.abs(res.theta[-1] - theta).max()
        assert np.diff(res.V).max() <= 1e-6 * res.V[0]
    assert errs["whiten"] < 1e-3
    assert errs["none"] > 10 * errs["whiten"]


def test_large_black_box_gain_is_structured():
    """n = 128 black box (18,432 unknowns): the gain is built per row, never as a dense q x q matrix."""
    n, m = 128, 16
    mdl = ModelStructure(n, m, n, np.zeros((n, n)), np.zeros((n, m)), "all", "all")
    K = gain_matrix(mdl, 2.0, 3.0)
    assert K.kind == "diagonal" and K.q == n * (n + m)
    rng = np.random.default_rng(0)
    R = gram_matrix(np.arange(400.0), rng.standard_normal((400, n + m)))
    Kw = gain_matrix(mdl, 2.0, 2.0, "whiten", R)
    assert Kw.kind == "blocks" and len(Kw.blocks) == n
    np.testing.assert_allclose(Kw.blocks[5], 2.0 * np.linalg.inv(R), rtol=1e-8)
    v = rng.standard_normal(K.q)
    np.testing.assert_allclose(Kw.solve((Kw @ v)[None, :])[0], v, rtol=1e-8, atol=1e-10)
