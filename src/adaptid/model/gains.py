"""Adaptation gains: Gamma_A, Gamma_B and the regressor-side gain Gamma_x.

The paper's laws (Eq. 4 and Eq. 21) are

    A^' = Gamma_A P e phi_A^T,     B^' = Gamma_B P e u^T,

with Gamma_A, Gamma_B symmetric positive definite gains that act from the
left (on the rows of the estimate). NOTES §5: a gain on the regressor side,
A^' = Gamma_A P e phi^T Gamma_x, keeps the Lyapunov cancellation of Eq. (9)
and can undo a badly conditioned regressor phi = [x^_f; u].

With grey-box masks only some entries move, so adaptid writes every law as
one update of the parameter vector theta (structure.py)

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

from dataclasses import dataclass

import numpy as np

from .design import as_square, is_spd
from ..errors import DataError, DesignError
from .structure import ModelStructure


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
    G = np.zeros((phi.shape[1], phi.shape[1]))
    with np.errstate(all="ignore"):
        for a in range(0, len(t), GRAM_CHUNK):  # no weighted copy of the whole regressor
            z = slice(a, a + GRAM_CHUNK)
            G += (phi[z] * w[z, None]).T @ phi[z]
    return G


GRAM_CHUNK = 1 << 16  # rows of phi weighted at a time by gram_matrix


def _inv_sqrt_spd(M: np.ndarray) -> np.ndarray:
    lam, V = np.linalg.eigh(0.5 * (M + M.T))
    return (V / np.sqrt(lam)) @ V.T


def _sqrt_spd(M: np.ndarray) -> np.ndarray:
    lam, V = np.linalg.eigh(0.5 * (M + M.T))
    return (V * np.sqrt(lam)) @ V.T


DENSE_LIMIT = 3000  # unknowns up to which a gain that couples rows is stored as a dense q x q matrix


@dataclass(frozen=True, eq=False)
class GainMatrix:
    """The q x q gain K in the most compact of three storages.

    * ``diagonal``: ``diag`` (q,) - the paper's scalar or per-row gains;
    * ``blocks``: one symmetric block per row of Theta (the entries of a row are
      contiguous in theta), ``blocks[b]`` for theta[starts[b]:starts[b+1]] -
      a regressor-side gain (whitening) with diagonal Gamma_A, Gamma_B;
    * ``dense``: ``full`` (q, q) - a matrix Gamma_A or Gamma_B couples rows.

    ``K @ v`` and :meth:`solve` work in every storage; ``np.asarray(K)`` gives
    the dense matrix (small q only).
    """

    q: int
    kind: str
    diag: np.ndarray | None = None
    blocks: tuple[np.ndarray, ...] = ()
    starts: np.ndarray | None = None
    full: np.ndarray | None = None

    @classmethod
    def from_dense(cls, K: np.ndarray, rows: np.ndarray) -> "GainMatrix":
        K = np.asarray(K, dtype=float)
        q = K.shape[0]
        if not (K - np.diag(np.diag(K))).any():
            return cls(q, "diagonal", diag=np.diag(K).copy())
        same_row = rows[:, None] == rows[None, :]
        if not K[~same_row].any():
            starts = np.concatenate([[0], np.nonzero(np.diff(rows))[0] + 1, [q]])
            return cls(q, "blocks", blocks=tuple(K[a:b, a:b].copy() for a, b in zip(starts[:-1], starts[1:])), starts=starts)
        return cls(q, "dense", full=K.copy())

    def __matmul__(self, v: np.ndarray) -> np.ndarray:
        if self.kind == "diagonal":
            return self.diag * v if v.ndim == 1 else self.diag[:, None] * v
        if self.kind == "dense":
            return self.full @ v
        out = np.empty_like(v, dtype=float)
        for blk, a, b in zip(self.blocks, self.starts[:-1], self.starts[1:]):
            out[a:b] = blk @ v[a:b]
        return out

    def solve(self, V: np.ndarray) -> np.ndarray:
        """K^-1 applied to each row of V (N, q)."""
        if self.kind == "diagonal":
            return V / self.diag
        if self.kind == "dense":
            return np.linalg.solve(self.full, V.T).T
        out = np.empty_like(V, dtype=float)
        for blk, a, b in zip(self.blocks, self.starts[:-1], self.starts[1:]):
            out[:, a:b] = np.linalg.solve(blk, V[:, a:b].T).T
        return out

    def __array__(self, dtype=None, copy=None):
        if self.kind == "dense":
            K = self.full.copy()
        elif self.kind == "diagonal":
            K = np.diag(self.diag)
        else:
            K = np.zeros((self.q, self.q))
            for blk, a, b in zip(self.blocks, self.starts[:-1], self.starts[1:]):
                K[a:b, a:b] = blk
        return K if dtype is None else K.astype(dtype)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.q, self.q)

    def scaled(self, f: float) -> "GainMatrix":
        """f K, in the same storage (f > 0)."""
        return GainMatrix(
            self.q,
            self.kind,
            diag=None if self.diag is None else self.diag * f,
            blocks=tuple(b * f for b in self.blocks),
            starts=self.starts,
            full=None if self.full is None else self.full * f,
        )

    def is_positive_definite(self) -> bool:
        if self.kind == "diagonal":
            return bool(np.all(self.diag > 0) and np.all(np.isfinite(self.diag)))
        mats = self.blocks if self.kind == "blocks" else (self.full,)
        return all(is_spd(M) for M in mats)


def gain_matrix(
    model: ModelStructure,
    gamma_A: object,
    gamma_B: object,
    regressor_gain: object = "none",
    gram: np.ndarray | None = None,
) -> GainMatrix:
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

    # T: per-row regressor-side root (None = identity).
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
    starts = np.concatenate([[0], np.nonzero(np.diff(row))[0] + 1, [q]])
    Tblocks = None
    if not (isinstance(regressor_gain, str) and regressor_gain == "none"):
        names = model.parameter_names()
        Tblocks = []
        for a, b in zip(starts[:-1], starts[1:]):
            J = reg[a:b]
            if isinstance(regressor_gain, str):  # whiten
                Rjj = np.asarray(gram)[np.ix_(J, J)]
                lam = np.linalg.eigvalsh(0.5 * (Rjj + Rjj.T))
                if not np.all(np.isfinite(lam)) or lam.min() <= 1e-12 * max(lam.max(), 1e-300):
                    bad = ", ".join(names[a:b])
                    raise DataError(
                        "regressor_gain = \"whiten\": the regressor of row "
                        f"{row[a] + 1} ({bad}) is not exciting (Gram matrix singular, cond > 1e12)"
                    )
                Tblocks.append(_inv_sqrt_spd(Rjj))
            else:
                Tblocks.append(_sqrt_spd(Gx[np.ix_(J, J)]))

    # Lambda: the left gain couples entries of the same group and column; diagonal
    # Gamma_A and Gamma_B make it diagonal.
    couples = bool(np.any(GA - np.diag(np.diag(GA))) or np.any(GB - np.diag(np.diag(GB))))
    lam_diag = np.where(grp == 0, np.diag(GA)[row], np.diag(GB)[row])
    if not couples:
        if Tblocks is None:
            K = GainMatrix(q, "diagonal", diag=lam_diag.astype(float))
        else:
            blocks = tuple(
                _sym(Tb @ (lam_diag[a:b, None] * Tb)) for Tb, a, b in zip(Tblocks, starts[:-1], starts[1:])
            )
            K = GainMatrix(q, "blocks", blocks=blocks, starts=starts)
    else:
        if q > DENSE_LIMIT:
            raise DesignError(
                f"a matrix gamma_A or gamma_B couples the rows of all {q} unknowns into a dense gain; "
                f"with more than {DENSE_LIMIT} unknowns give them as a number or a list"
            )
        Lam = np.zeros((q, q))
        same = (grp[:, None] == grp[None, :]) & (reg[:, None] == reg[None, :])
        G_of = np.where(grp[:, None] == 0, GA[row[:, None], row[None, :]], GB[row[:, None], row[None, :]])
        Lam[same] = G_of[same]
        if Tblocks is not None:
            T = np.zeros((q, q))
            for Tb, a, b in zip(Tblocks, starts[:-1], starts[1:]):
                T[a:b, a:b] = Tb
            Lam = T @ Lam @ T
        K = GainMatrix.from_dense(_sym(Lam), row)
    if not K.is_positive_definite():
        raise DesignError("the adaptation gain K is not positive definite (check gamma_A, gamma_B, regressor_gain)")
    return K


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


def whitening_condition(gram: np.ndarray) -> float:
    """Condition number kappa = lambda_max / lambda_min of the Gram matrix (NOTES §5)."""
    lam = np.linalg.eigvalsh(0.5 * (gram + gram.T))
    return float(lam.max() / lam.min()) if lam.min() > 0 else float("inf")


__all__ = ["GainMatrix", "gain_matrix", "gram_matrix", "left_gain", "parameter_layout", "whitening_condition"]
