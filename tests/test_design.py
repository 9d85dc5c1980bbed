"""Design values against hand computations (Eq. 3, 12-13, 18, 19, 27; Fact 3.12)."""

from __future__ import annotations

import numpy as np
import pytest

from adaptid import DesignError
from adaptid.model.design import design
from adaptid.model.structure import ModelStructure


def full_model(n=2, m=1):
    return ModelStructure(n, m, n, np.zeros((n, n)), np.zeros((n, m)), "all", "all")


def partial_model():
    return ModelStructure(2, 1, 1, np.array([[0.0, 1.0], [-4.0, -2.0]]), np.array([[0.0], [2.0]]), [[1, 0], [0, 0]], [[1], [0]])


def test_paper_full_state_design_P_is_identity():
    """A_H = -10 I, Q = 20 I: P A_H + A_H^T P = -Q gives P = I (Eq. 3)."""
    d = design(full_model(), Q=20.0, A_H=-10.0, sigma_A=4.5)
    np.testing.assert_allclose(d.P_tilde, np.eye(2), atol=1e-14)
    np.testing.assert_allclose(d.P, np.eye(2), atol=1e-14)
    assert d.sigma_P == pytest.approx(1.0)
    assert d.sigma_star == pytest.approx(2.0 * 1.0 * (4.5 + 2.0))  # below Eq. (13)
    assert d.ok
    assert d.condition("A_H Hurwitz (Theorem 2.6)").holds


def test_lyapunov_solution_general_matrix():
    AH = np.array([[-3.0, 1.0], [0.5, -2.0]])
    Q = np.array([[2.0, 0.3], [0.3, 1.0]])
    d = design(full_model(), Q=Q, A_H=AH)
    P = d.P_tilde
    np.testing.assert_allclose(P @ AH + AH.T @ P, -Q, atol=1e-12)
    np.testing.assert_allclose(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0
    assert d.sigma_star is None  # no sigma_A given


def test_paper_partial_state_design():
    """Sec. IV.2: L = [-5, 4]^T, A_H = diag(-5, -2) (Eq. 19), P~ = diag(1/10, 1/4) for Q = I."""
    d = design(partial_model(), Q=1.0, L1=-5.0)
    np.testing.assert_allclose(d.A_bar, [[0.0, 0.0], [-4.0, -2.0]])  # Remark 3.5
    np.testing.assert_allclose(d.B_bar, [[0.0], [2.0]])
    np.testing.assert_allclose(d.L, [[-5.0], [4.0]])  # Fact 3.12
    np.testing.assert_allclose(d.A_H, np.diag([-5.0, -2.0]))
    np.testing.assert_allclose(d.P_tilde, np.diag([0.1, 0.25]), atol=1e-14)
    np.testing.assert_allclose(d.P, [[0.1]])  # P = C P~ C^T
    assert d.condition("A_H block diagonal (Fact 3.12)").holds
    # sigma~* = ||A0 - L|| sigma_P + 2 sigma_P at A0 = 0: sqrt(41) * 0.25 + 0.5
    assert d.sigma_tilde_star == pytest.approx(np.sqrt(41.0) * 0.25 + 0.5)
    c = d.condition("lambda_min(Q) > 2 sigma~* (below Eq. 27)")
    assert not c.holds  # the paper's own example does not satisfy it
    assert not c.required


def test_partial_state_coupling_keeps_A2():
    d = design(partial_model(), Q=1.0, L1=-5.0, coupling=True)
    np.testing.assert_allclose(d.A_H, [[-5.0, 1.0], [0.0, -2.0]])
    assert not d.condition("A_H block diagonal (Fact 3.12)").holds
    P = d.P_tilde
    np.testing.assert_allclose(P @ d.A_H + d.A_H.T @ P, -np.eye(2), atol=1e-12)


def test_identifiability_count():
    d = design(partial_model(), Q=1.0, L1=-5.0)
    c = d.condition("identifiability count (Sec. III-F)")
    assert c.holds and "2 unknowns" in c.detail and "p^2 + pm = 2" in c.detail


def test_assumption_2_2_checked_against_truth():
    A = np.array([[-1.0, 1.0], [-4.0, -2.0]])
    ok = design(full_model(), Q=20.0, A_H=-10.0, sigma_A=4.5, A_true=A)
    bad = design(full_model(), Q=20.0, A_H=-10.0, sigma_A=4.0, A_true=A)
    name = "||A|| <= sigma_bar_A (Assumption 2.2)"
    assert ok.condition(name).holds
    assert not bad.condition(name).holds


def test_not_hurwitz_is_refused():
    with pytest.raises(DesignError, match="A_H Hurwitz"):
        design(full_model(), Q=1.0, A_H=[[1.0, 0.0], [0.0, -1.0]])
    # p < n: A_4 must be Hurwitz too, L1 cannot fix it
    m = ModelStructure(2, 1, 1, np.array([[0.0, 0.0], [0.0, 0.5]]), np.zeros((2, 1)), [[1, 0], [0, 0]], [[1], [0]])
    with pytest.raises(DesignError, match="A_H Hurwitz"):
        design(m, Q=1.0, L1=-5.0)


def test_Q_not_spd_is_refused():
    with pytest.raises(DesignError, match="Q symmetric positive definite"):
        design(full_model(), Q=[[1.0, 2.0], [0.0, 1.0]], A_H=-1.0)
    with pytest.raises(DesignError, match="Q symmetric positive definite"):
        design(full_model(), Q=-1.0, A_H=-1.0)


def test_wrong_gain_for_section():
    with pytest.raises(DesignError, match="L1 is for p < n"):
        design(full_model(), Q=1.0, A_H=-1.0, L1=-1.0)
    with pytest.raises(DesignError, match="A_H is for p = n"):
        design(partial_model(), Q=1.0, A_H=-1.0, L1=-1.0)
    with pytest.raises(DesignError, match=r"must be a number or 2x2"):
        design(full_model(), Q=[[1.0, 0.0, 0.0]], A_H=-1.0)


def test_P_tilde_block_diagonal_needs_diagonal_Q():
    """Fact 3.12: with a non-diagonal Q, P~ is not block diagonal and the
    adaptation law (which uses only P~_1) loses the cancellation of Eq. (24)."""
    ok = design(partial_model(), Q=1.0, L1=-5.0)
    bad = design(partial_model(), Q=[[1.0, 0.5], [0.5, 1.0]], L1=-5.0)
    name = "P~ block diagonal (Fact 3.12)"
    assert ok.condition(name).holds
    assert not bad.condition(name).holds and "Q not block diagonal" in bad.condition(name).detail


def test_lyapunov_overflow_is_a_design_error():
    with pytest.raises(DesignError, match="no usable positive definite solution|too large"):
        design(full_model(), Q=1.0, A_H=-1e308)
    with pytest.raises(DesignError, match="observer.Q contains a value that is not finite"):
        design(full_model(), Q=[[float("inf"), 0.0], [0.0, 1.0]], A_H=-1.0)
    with pytest.raises(DesignError, match="observer.Q is too large"):
        design(full_model(), Q=1e308, A_H=-1.0)
