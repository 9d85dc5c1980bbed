"""Observer design: the Lyapunov matrix P and the conditions of the paper.

Section II (p = n, all states measured)
    A_H is given and must be Hurwitz (Theorem 2.6); P solves Eq. (3),
    P A_H + A_H^T P = -Q. With the user bound sigma_bar_A >= ||A|| of
    Assumption 2.2 and sigma_bar_P = sigma_max(P) (Remark 2.8), the gain of the
    pseudo-control is sigma* = 2 sigma_bar_P (sigma_bar_A + 2) (Eq. 12-13).

Section III (p < n, the first p states measured)
    A_bar, B_bar are the known parts of Remark 3.5: A_bar has the known
    top-left block A_1 (the nominal value of A_1*), a zero top-right block
    (A_2 x_2 is treated as the disturbance phi) and the known A_3, A_4.
    L = [L_1; -A_3] (Fact 3.12) makes A_H = A_bar + L C block diagonal, and
    P~ solves Eq. (18), P~ A_H + A_H^T P~ = -Q. The adaptation law (21) uses
    P = C P~ C^T (Fact 3.4). sigma~* = sigma_bar_P~ (||A_0 - L|| + 2) (below
    Eq. 27); the paper asks lambda_min(Q) > 2 sigma~*.

    With ``coupling=True`` the known A_2 is kept in A_bar (so the observer
    carries A_2 x^_2, see docs/theory.md); A_H is then not block diagonal and
    the paper's proof does not apply as written.

For p = n the same formulas hold with C = I, L = A_H - A_bar and P = P~, so
one engine serves both sections (docs/theory.md).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import DesignError, counted
from .structure import ModelStructure


@dataclass(frozen=True)
class Condition:
    """One design condition of the paper and whether it holds.

    Attributes
    ----------
    name
        the condition, as the paper writes it
    detail
        the numbers behind it, in words
    required
        the observer refuses to run when a required condition fails
    advice
        what to do when it fails (the advisory conditions: the fit runs anyway)
    """

    name: str
    holds: bool
    detail: str
    required: bool
    advice: str = ""

    def text(self) -> str:
        """The condition's numbers, and what to do when it fails."""
        return self.detail + (f"; {self.advice}" if self.advice and not self.holds else "")


@dataclass(frozen=True, eq=False)
class Design:
    """Result of :func:`design`: every matrix and bound the observer uses.

    Attributes
    ----------
    model
        the plant's structure (ModelStructure)
    A_bar
        (n, n) known part of A used by the observer (Remark 3.5)
    B_bar
        (n, m) known part of B (initial values at unknown entries)
    L
        (n, p) output-injection gain, A_H = A_bar + L C
    A_H
        (n, n) Hurwitz observer matrix
    Q
        (n, n) symmetric positive definite
    P_tilde
        (n, n) solution of Eq. (3) / Eq. (18)
    P
        (p, p) C P~ C^T (= P~ for p = n)
    sigma_P
        sigma_bar_P = sigma_max(P~), Remark 2.8 / 3.11
    sigma_A
        user bound of Assumption 2.2 (Section II)
    sigma_star
        Eq. (13): 2 sigma_bar_P (sigma_bar_A + 2), Section II
    sigma_tilde_star
        below Eq. (27) at the initial estimate, Section III
    coupling
        whether the partial-state coupling term is on (NOTES §4)
    conditions
        the paper's conditions and whether each holds (Condition)
    """

    model: ModelStructure
    A_bar: np.ndarray
    B_bar: np.ndarray
    L: np.ndarray
    A_H: np.ndarray
    Q: np.ndarray
    P_tilde: np.ndarray
    P: np.ndarray
    sigma_P: float
    sigma_A: float | None
    sigma_star: float | None
    sigma_tilde_star: float | None
    coupling: bool
    conditions: tuple[Condition, ...]

    @property
    def ok(self) -> bool:
        """True when every required condition holds."""
        return all(c.holds for c in self.conditions if c.required)

    def condition(self, name: str) -> Condition:
        """The condition called ``name`` (KeyError when there is none)."""
        for c in self.conditions:
            if c.name == name:
                return c
        raise KeyError(name)


def as_square(name: str, value: object, size: int) -> np.ndarray:
    """A scalar a means a*I; otherwise a size x size matrix of finite numbers."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise DesignError(f"{name} must be a number or a {size}x{size} matrix of numbers") from None
    if arr.ndim == 0:
        arr = float(arr) * np.eye(size)
    if arr.shape != (size, size):
        shape = "x".join(str(s) for s in arr.shape)
        raise DesignError(f"{name} must be a number or {size}x{size}, got shape {shape}")
    if not np.all(np.isfinite(arr)):
        raise DesignError(f"{name} contains a value that is not finite")
    return arr


def is_spd(M: np.ndarray, rtol: float = 1e-10) -> bool:
    """Symmetric (to rtol) and positive definite."""
    if not np.allclose(M, M.T, rtol=rtol, atol=rtol * max(1.0, np.abs(M).max())):
        return False
    try:
        np.linalg.cholesky(0.5 * (M + M.T))
    except np.linalg.LinAlgError:
        return False
    return True


def design(
    model: ModelStructure,
    *,
    Q: object,
    A_H: object | None = None,
    L1: object | None = None,
    sigma_A: float | None = None,
    coupling: bool = False,
    A_true: np.ndarray | None = None,
) -> Design:
    """Compute P and check the conditions of Section II (p = n) or III (p < n).

    Parameters
    ----------
    model : the plant structure.
    Q : number or (n, n) symmetric positive definite matrix (Eq. 3 / Eq. 18).
    A_H : number or (n, n) Hurwitz matrix; required for p = n, not allowed for p < n.
    L1 : number or (p, p) matrix; required for p < n (Fact 3.12), not allowed for p = n.
    sigma_A : user bound sigma_bar_A >= ||A||_2 (Assumption 2.2); needed for
        the Section II pseudo-control u2.
    coupling : p < n only: keep the known A_2 in A_bar (docs/theory.md).
    A_true : optional true A, to check Assumption 2.2 against it.

    Raises
    ------
    DesignError when a required condition (A_H Hurwitz, Q SPD) fails or an
    argument has the wrong shape.
    """
    Qm, q_eig, q_condition = _q_condition(Q, model.n)
    conditions: list[Condition] = [q_condition]
    A_bar = np.array(model.A, dtype=float)
    B_bar = np.array(model.B, dtype=float)
    if model.full_state:
        L, AH = _section2_gain(model, A_bar, A_H, L1, coupling)
    else:
        L, AH = _section3_gain(model, A_bar, A_H, L1, coupling)
    conditions += _hurwitz_conditions(model, AH, coupling)
    _refuse_failed(model, conditions)
    P_tilde = _lyapunov(AH, Qm)
    P = model.C @ P_tilde @ model.C.T  # Fact 3.4; = P~ for p = n
    sigma_P = float(np.linalg.norm(P_tilde, 2))  # Remark 2.8 / 3.11
    sigma_star = None
    sigma_tilde_star = None
    if model.full_state:
        sigma_star, assumption = _sigma_star(sigma_P, sigma_A, A_true)
        conditions += assumption
    else:
        conditions.append(_p_block_condition(P_tilde, Qm, model.p))
        sigma_tilde_star, q_bound = _sigma_tilde_star(L, sigma_P, q_eig)
        conditions.append(q_bound)
    conditions.append(_identifiability_condition(model))

    for arr in (A_bar, B_bar, L, AH, Qm, P_tilde, P):
        arr.setflags(write=False)
    return Design(
        model=model,
        A_bar=A_bar,
        B_bar=B_bar,
        L=L,
        A_H=AH,
        Q=Qm,
        P_tilde=P_tilde,
        P=P,
        sigma_P=sigma_P,
        sigma_A=None if sigma_A is None else float(sigma_A),
        sigma_star=sigma_star,
        sigma_tilde_star=sigma_tilde_star,
        coupling=coupling,
        conditions=tuple(conditions),
    )


def _q_condition(Q: object, n: int) -> tuple[np.ndarray, np.ndarray, Condition]:
    """Q of Eq. (3) / Eq. (18) as an (n, n) matrix, its eigenvalues, and whether it is SPD."""
    Qm = as_square("observer.Q", Q, n)
    with np.errstate(all="ignore"):
        q_sym = np.allclose(Qm, Qm.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(Qm).max()))
        q_eig = np.linalg.eigvalsh(0.5 * (Qm + Qm.T))
    if not np.all(np.isfinite(q_eig)):
        raise DesignError("observer.Q is too large (its eigenvalues overflow)")
    q_ok = bool(q_sym and q_eig.min() > 0)
    condition = Condition(
        "Q symmetric positive definite",
        q_ok,
        f"symmetric: {'yes' if q_sym else 'no'}, lambda_min(Q) = {q_eig.min():.6g}",
        True,
    )
    return Qm, q_eig, condition


def _section2_gain(
    model: ModelStructure, A_bar: np.ndarray, A_H: object | None, L1: object | None, coupling: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Section II (p = n): A_H as given (Eq. 2), and L = A_H - A_bar; returns (L, A_H)."""
    if L1 is not None:
        raise DesignError("observer.L1 is for p < n; with p = n give observer.A_H (Eq. 2)")
    if A_H is None:
        raise DesignError("observer.A_H is required when p = n (Eq. 2)")
    if coupling:
        raise DesignError("observer.coupling applies only to p < n (Section III)")
    AH = as_square("observer.A_H", A_H, model.n)
    L = AH - A_bar  # A_H = A_bar + L C with C = I
    return L, AH


def _section3_gain(
    model: ModelStructure, A_bar: np.ndarray, A_H: object | None, L1: object | None, coupling: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Section III (p < n): L = [L1; -A3] (Fact 3.12) and A_H = A_bar + L C; returns (L, A_H).

    Without coupling, the top-right block A_2 of A_bar is zeroed in place (Remark 3.5)."""
    p = model.p
    if A_H is not None:
        raise DesignError("observer.A_H is for p = n; with p < n give observer.L1 (Fact 3.12)")
    if L1 is None:
        raise DesignError("observer.L1 is required when p < n (Fact 3.12: L = [L1; -A3])")
    L1m = as_square("observer.L1", L1, p)
    if not coupling:
        A_bar[:p, p:] = 0.0  # Remark 3.5: A_2 x_2 goes into phi
    A3 = A_bar[p:, :p]
    L = np.vstack([L1m, -A3])  # Fact 3.12
    AH = A_bar + L @ model.C
    return L, AH


def _hurwitz_conditions(model: ModelStructure, AH: np.ndarray, coupling: bool) -> list[Condition]:
    """A_H Hurwitz (Theorem 2.6), and for p < n, A_H block diagonal (Fact 3.12)."""
    eig = np.linalg.eigvals(AH)
    hurwitz = bool(np.all(eig.real < 0))
    conditions = [
        Condition(
            "A_H Hurwitz (Theorem 2.6)",
            hurwitz,
            "max Re(eig(A_H)) = " + f"{eig.real.max():.6g}",
            True,
        )
    ]
    if not model.full_state:
        p = model.p
        off = max(np.abs(AH[:p, p:]).max(initial=0.0), np.abs(AH[p:, :p]).max(initial=0.0))
        conditions.append(
            Condition(
                "A_H block diagonal (Fact 3.12)",
                bool(off == 0.0),
                f"max |off-diagonal block| = {off:.6g}" + (" (coupling on)" if coupling else ""),
                False,
                "the Lyapunov argument of Section III assumes it; with observer.coupling = false A2 goes into the "
                "regressor and the block is 0 (docs/theory.md, the coupling term)",
            )
        )
    return conditions


def _refuse_failed(model: ModelStructure, conditions: list[Condition]) -> None:
    """Raise a DesignError naming every required condition that fails."""
    failed = [c for c in conditions if c.required and not c.holds]
    if failed:
        where = {
            "Q symmetric positive definite": "observer.Q",
            "A_H Hurwitz (Theorem 2.6)": "observer.A_H" if model.full_state else "observer.L1 (A_H = A_bar + L C; A_4 must be Hurwitz)",
        }
        raise DesignError(
            "design condition fails: " + "; ".join(f"{where.get(c.name, c.name)}: {c.name} does not hold ({c.detail})" for c in failed)
        )


def _lyapunov(AH: np.ndarray, Qm: np.ndarray) -> np.ndarray:
    """P~ of Eq. (3) / Eq. (18), symmetric positive definite."""
    n = AH.shape[0]
    # Eq. (3) / Eq. (18): P A_H + A_H^T P = -Q.  scipy solves a X + X a^T = q.
    import scipy.linalg  # imported on use (slow to import)

    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # an ill-conditioned solve is judged below, not warned about
        try:
            P_tilde = scipy.linalg.solve_continuous_lyapunov(AH.T, -Qm)
        except (np.linalg.LinAlgError, ValueError):
            P_tilde = np.full((n, n), np.nan)
        P_tilde = 0.5 * (P_tilde + P_tilde.T)
        if not (np.all(np.isfinite(P_tilde)) and is_spd(P_tilde)):
            raise DesignError(
                "the Lyapunov equation P A_H + A_H^T P = -Q (Eq. 3 / 18) has no usable positive definite solution: "
                "A_H or Q is too large or too badly scaled"
            )
    return P_tilde


def _p_block_condition(P_tilde: np.ndarray, Qm: np.ndarray, p: int) -> Condition:
    """p < n: P~ block diagonal (Fact 3.12)."""
    offP = np.abs(P_tilde[:p, p:]).max()
    return Condition(
        "P~ block diagonal (Fact 3.12)",
        bool(offP <= 1e-12 * np.abs(P_tilde).max()),
        f"max |P~ off-diagonal block| = {offP:.3g}" + (" (Q not block diagonal)" if np.abs(Qm[:p, p:]).max() > 0 else ""),
        False,
        "give a diagonal observer.Q (Fact 3.12), or leave Q to the data",
    )


def _sigma_star(sigma_P: float, sigma_A: float | None, A_true: np.ndarray | None) -> tuple[float | None, list[Condition]]:
    """Section II: sigma* = 2 sigma_bar_P (sigma_bar_A + 2) (Eq. 12-13), None without sigma_A;
    with A_true, the check of Assumption 2.2 against it."""
    if sigma_A is None:
        return None, []
    if not np.isfinite(sigma_A) or sigma_A < 0:
        raise DesignError(f"model.sigma_A must be a finite number >= 0, got {sigma_A}")
    sigma_star = 2.0 * sigma_P * (float(sigma_A) + 2.0)  # below Eq. (13)
    if A_true is None:
        return sigma_star, []
    normA = float(np.linalg.norm(A_true, 2))
    return sigma_star, [
        Condition(
            "||A|| <= sigma_bar_A (Assumption 2.2)",
            normA <= sigma_A * (1 + 1e-12),
            f"||A_true||_2 = {normA:.6g}, sigma_bar_A = {float(sigma_A):.6g}",
            False,
            f"set model.sigma_A to at least {normA:.4g}: u2 (Eq. 13) is sized by this bound",
        )
    ]


def _sigma_tilde_star(L: np.ndarray, sigma_P: float, q_eig: np.ndarray) -> tuple[float, Condition]:
    """Section III: sigma~* = sigma_bar_P~ (||A_0 - L|| + 2) (below Eq. 27) at the initial
    estimate, and the paper's lambda_min(Q) > 2 sigma~*."""
    A0L = -L  # A_0 - L at the initial estimate A_0 = 0
    sigma_tilde_star = sigma_P * (float(np.linalg.norm(A0L, 2)) + 2.0)  # below Eq. (27)
    lq = float(q_eig.min())
    return sigma_tilde_star, Condition(
        "lambda_min(Q) > 2 sigma~* (below Eq. 27)",
        lq > 2.0 * sigma_tilde_star,
        f"lambda_min(Q) = {lq:.6g}, 2 sigma~* = {2 * sigma_tilde_star:.6g} at the initial estimate",
        False,
        "nothing to do: this sufficient condition of the paper cannot hold at the initial estimate 0 with a diagonal "
        "L1 and Q (docs/theory.md §9), and the observer converges without it; judge the fit by its verdict",
    )


def _identifiability_condition(model: ModelStructure) -> Condition:
    """The identifiability count (Sec. III-F): q <= p^2 + pm."""
    bound = model.identifiable_bound
    return Condition(
        "identifiability count (Sec. III-F)",
        model.q <= bound,
        f"{counted(model.q, 'unknown')} ({model.q_A} in A, {model.q - model.q_A} in B); at most p^2 + pm = {bound}",
        False,
        "more unknowns than the measurements can tell apart: give more entries as known (model.A, model.B and the "
        "unknown_A, unknown_B masks), or measure more states",
    )
