"""Adaptation gains: Gamma_A, Gamma_B and the regressor-side gain Gamma_x.

The paper's laws (Eq. 4 and Eq. 21) are

    A^' = Gamma_A P e phi_A^T,     B^' = Gamma_B P e u^T,

with Gamma_A, Gamma_B symmetric positive definite gains that act from the
left (on the rows of the estimate). NOTES §5: a gain on the regressor side,
A^' = Gamma_A P e phi^T Gamma_x, keeps the Lyapunov cancellation of Eq. (9)
and can undo a badly conditioned regressor phi = [x^_f; u].

With grey-box masks only some entries move, so adaptid writes every law as
one update of the parameter vector theta (model.py)

    theta' = K g,      g_k = (P e)_{i_k} phi_{j_k},

where entry k of theta sits in row i_k and multiplies regressor entry j_k,
and K is a q x q symmetric positive definite gain. The Lyapunov function of
Eq. (8) / Eq. (23) then has the parameter term theta~^T K^-1 theta~, which is
tr(A~^T Gamma_A^-1 A~) + tr(B~^T Gamma_B^-1 B~) for the paper's gains.

K = T Lambda T with

* Lambda: Gamma_A (Gamma_B) between entries in the same column of A (B);
  for scalar gains a diagonal matrix, exactly Eq. (4) / Eq. (21);
* T: block diagonal over rows, the block of row i being Gamma_x,i^(1/2),
  where Gamma_x,i is Gamma_x restricted to the regressor entries that row i
  estimates (the identity for "none"), and for "whiten" the inverse of the
  Gram matrix R = mean(phi phi^T) restricted to them.

For a black-box model and Gamma_A = Gamma_B = gamma this is
theta' = vec(gamma P e phi^T Gamma_x), the law of NOTES §5.
"""

from __future__ import annotations

import numpy as np

from .design import as_square, is_spd
from .errors import DataError, DesignError
from .model import ModelStructure


def left_gain(name: str, value: object, rows: int) -> np.ndarray:
    """Gamma_A / Gamma_B: a number, a list of `rows` diagonal entries, or a rows x rows SPD matrix."""
    arr = np.array(value, dtype=float) if not isinstance(value, str) else None
    if arr is None:
        raise DesignError(f"{name} must be a positive number, a list of {rows} or a {rows}x{rows} matrix")
    if arr.ndim == 1:
        if arr.shape[0] != rows:
            raise DesignError(f"{name} as a list must have {rows} entries (one per estimated row), got {arr.shape[0]}")
        arr = np.diag(arr)
    G = as_square(name, arr, rows)
    if not is_spd(G):
        raise DesignError(f"{name} must be symmetric positive definite (every gain > 0)")
    return G


def parameter_layout(model: ModelStructure) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each entry k of theta: (row i_k, regressor index j_k, group 0=A/1=B).

    The regressor is phi = [s; u] with s the p measured (or filtered) states:
    an entry A[i, j] multiplies phi_j, an entry B[i, j] multiplies phi_{p+j}.
    """
    return model.rows, model.regressor_index, model.is_B.astype(np.intp)


def gram_matrix(t: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Time average of phi phi^T over the record (trapezoidal weights), (r, r)."""
    t = np.asarray(t, dtype=float)
    phi = np.asarray(phi, dtype=float)
    if len(t) < 2:
        return phi.T @ phi / max(len(t), 1)
    dt = np.diff(t)
    w = np.zeros(len(t))
    w[:-1] += 0.5 * dt
    w[1:] += 0.5 * dt
    w /= w.sum()
    with np.errstate(all="ignore"):
        return (phi * w[:, None]).T @ phi


def _inv_sqrt_spd(M: np.ndarray) -> np.ndarray:
    lam, V = np.linalg.eigh(0.5 * (M + M.T))
    return (V / np.sqrt(lam)) @ V.T


def _sqrt_spd(M: np.ndarray) -> np.ndarray:
    lam, V = np.linalg.eigh(0.5 * (M + M.T))
    return (V * np.sqrt(lam)) @ V.T


def gain_matrix(
    model: ModelStructure,
    gamma_A: object,
    gamma_B: object,
    regressor_gain: object = "none",
    gram: np.ndarray | None = None,
) -> np.ndarray:
    """Assemble K = T Lambda T (module docstring).

    Parameters
    ----------
    gamma_A, gamma_B : left gains (number, list of diagonal entries, or matrix)
        over the rows that can hold unknowns (n rows for p = n, p rows otherwise).
    regressor_gain : "none", "whiten", or an (p+m) x (p+m) SPD matrix Gamma_x.
    gram : the Gram matrix R of the regressor, required for "whiten".
    """
    rows_n = model.p  # rows that may hold unknowns: all n for p = n, the first p otherwise
    r = model.p + model.m
    GA = left_gain("observer.gamma_A", gamma_A, rows_n)
    GB = left_gain("observer.gamma_B", gamma_B, rows_n)
    row, reg, grp = parameter_layout(model)
    q = model.q

    # Lambda: the left gain couples entries of the same group and column.
    Lam = np.zeros((q, q))
    for k in range(q):
        for l in range(q):
            if grp[k] == grp[l] and reg[k] == reg[l]:
                Lam[k, l] = (GA if grp[k] == 0 else GB)[row[k], row[l]]

    # T: per-row regressor-side root.
    if isinstance(regressor_gain, str):
        if regressor_gain not in ("none", "whiten"):
            raise DesignError(f'observer.regressor_gain must be "none", "whiten" or a matrix, got {regressor_gain!r}')
        Gx = None
        if regressor_gain == "whiten" and gram is None:
            raise DesignError('observer.regressor_gain = "whiten" needs the record to compute the Gram matrix')
    else:
        Gx = as_square("observer.regressor_gain", regressor_gain, r)
        if not is_spd(Gx):
            raise DesignError("observer.regressor_gain must be symmetric positive definite")
    T = np.zeros((q, q))
    names = model.parameter_names()
    for i in np.unique(row):
        ks = np.nonzero(row == i)[0]
        J = reg[ks]
        if isinstance(regressor_gain, str) and regressor_gain == "none":
            block = np.eye(len(ks))
        elif isinstance(regressor_gain, str):  # whiten
            Rjj = np.asarray(gram)[np.ix_(J, J)]
            lam = np.linalg.eigvalsh(0.5 * (Rjj + Rjj.T))
            scale = max(lam.max(), 1e-300)
            if lam.min() <= 1e-12 * scale:
                bad = ", ".join(names[k] for k in ks)
                raise DataError(
                    "regressor_gain = \"whiten\": the regressor of row "
                    f"{i + 1} ({bad}) is not exciting (Gram matrix singular, cond > 1e12)"
                )
            block = _inv_sqrt_spd(Rjj)
        else:
            block = _sqrt_spd(Gx[np.ix_(J, J)])
        T[np.ix_(ks, ks)] = block
    K = T @ Lam @ T
    K = 0.5 * (K + K.T)
    if not is_spd(K):
        raise DesignError("the adaptation gain K is not positive definite (check gamma_A, gamma_B, regressor_gain)")
    K.setflags(write=False)
    return K


def whitening_condition(gram: np.ndarray) -> float:
    """Condition number kappa = lambda_max / lambda_min of the Gram matrix (NOTES §5)."""
    lam = np.linalg.eigvalsh(0.5 * (gram + gram.T))
    return float(lam.max() / lam.min()) if lam.min() > 0 else float("inf")


__all__ = ["gain_matrix", "gram_matrix", "left_gain", "parameter_layout", "whitening_condition"]
