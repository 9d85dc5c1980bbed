"""Model structure: sizes, known values and the masks of unknown entries.

The plant is Eq. (1) / Eq. (14) of the paper,

    x' = A x + B u + w,        y = C x,   C = [I_p 0]   (Fact 3.2),

with n states, m inputs and the first p states measured. ``A`` and ``B`` hold
the known entries and the initial values of the unknown ones; ``unknown_A``
and ``unknown_B`` are boolean masks of the entries to identify.

For p < n only the top-left p x p block A_1* of A and the top p rows B_1* of B
may be unknown (Assumption 3.1), so there are at most p^2 + p m unknowns. For
p = n any subset of entries may be unknown (grey box); the others stay at their
known values.

The unknown entries are stacked in a parameter vector ``theta``: first the
unknown entries of A in row-major order, then those of B. The adaptive
observer estimates the deviation theta - theta(0) of this vector from its
initial value (the paper's A_0*, B_0* of Remark 3.5).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError


@dataclass(frozen=True, eq=False)
class ModelStructure:
    """Sizes, known/initial values and unknown-entry masks of the plant.

    Attributes
    ----------
    n, m, p : int
        Number of states, inputs and measured states (the first p).
    A : (n, n) ndarray
        Known entries of A and initial values of its unknown entries.
    B : (n, m) ndarray
        Known entries of B and initial values of its unknown entries.
    unknown_A : (n, n) bool ndarray
        True where an entry of A is unknown.
    unknown_B : (n, m) bool ndarray
        True where an entry of B is unknown.
    """

    n: int
    m: int
    p: int
    A: np.ndarray
    B: np.ndarray
    unknown_A: np.ndarray
    unknown_B: np.ndarray
    # derived, filled in __post_init__
    index_A: tuple[tuple[int, int], ...] = field(init=False, repr=False)
    index_B: tuple[tuple[int, int], ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n, m, p = self.n, self.m, self.p
        for name, value in (("n", n), ("m", m), ("p", p)):
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
                raise ConfigError(f"model.{name} must be an integer, got {value!r}")
        if n < 1:
            raise ConfigError(f"model.n must be at least 1, got {n}")
        if m < 1:
            raise ConfigError(f"model.m must be at least 1, got {m}")
        if not 1 <= p <= n:
            raise ConfigError(f"model.p must satisfy 1 <= p <= n = {n}, got p = {p}")
        A = _matrix("model.A", self.A, (n, n))
        B = _matrix("model.B", self.B, (n, m))
        uA = _mask("model.unknown_A", self.unknown_A, (n, n))
        uB = _mask("model.unknown_B", self.unknown_B, (n, m))
        if p < n:
            bound = p * p + p * m
            for i, j in zip(*np.nonzero(uA)):
                if i >= p or j >= p:
                    raise ConfigError(
                        f"model.unknown_A marks A[{i + 1},{j + 1}] unknown, but with p = {p} < n = {n} "
                        f"only the top-left {p}x{p} block of A may be unknown "
                        f"(Assumption 3.1; at most p^2 + pm = {bound} unknowns)"
                    )
            for i, j in zip(*np.nonzero(uB)):
                if i >= p:
                    raise ConfigError(
                        f"model.unknown_B marks B[{i + 1},{j + 1}] unknown, but with p = {p} < n = {n} "
                        f"only the top {p} rows of B may be unknown "
                        f"(Assumption 3.1; at most p^2 + pm = {bound} unknowns)"
                    )
        if not uA.any() and not uB.any():
            raise ConfigError("model.unknown_A and model.unknown_B mark no entry unknown: nothing to identify")
        for arr in (A, B, uA, uB):
            arr.setflags(write=False)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "unknown_A", uA)
        object.__setattr__(self, "unknown_B", uB)
        object.__setattr__(self, "index_A", tuple((int(i), int(j)) for i, j in zip(*np.nonzero(uA))))
        object.__setattr__(self, "index_B", tuple((int(i), int(j)) for i, j in zip(*np.nonzero(uB))))

    # -- sizes -----------------------------------------------------------
    @property
    def q(self) -> int:
        """Number of unknown parameters (length of theta)."""
        return len(self.index_A) + len(self.index_B)

    @property
    def q_A(self) -> int:
        """Number of unknown entries of A (the first entries of theta)."""
        return len(self.index_A)

    @property
    def identifiable_bound(self) -> int:
        """Largest number of unknowns the structure admits: p^2 + p m (Sec. III-F)."""
        return self.p * self.p + self.p * self.m

    @property
    def C(self) -> np.ndarray:
        """Measurement matrix C = [I_p 0] (Fact 3.2)."""
        C = np.zeros((self.p, self.n))
        C[:, : self.p] = np.eye(self.p)
        return C

    @property
    def full_state(self) -> bool:
        """True when all states are measured (Section II)."""
        return self.p == self.n

    # -- theta <-> matrices ---------------------------------------------
    def theta_of(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """Stack the entries of (A, B) at the unknown positions into theta."""
        A = np.asarray(A, dtype=float)
        B = np.asarray(B, dtype=float)
        return np.array([A[i, j] for i, j in self.index_A] + [B[i, j] for i, j in self.index_B])

    def matrices_of(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Full (A, B) with the known entries and theta at the unknown positions."""
        A = np.array(self.A, dtype=float)
        B = np.array(self.B, dtype=float)
        theta = np.asarray(theta, dtype=float)
        qa = self.q_A
        for k, (i, j) in enumerate(self.index_A):
            A[i, j] = theta[k]
        for k, (i, j) in enumerate(self.index_B):
            B[i, j] = theta[qa + k]
        return A, B

    def parameter_names(self) -> list[str]:
        """Names of the entries of theta, 1-based: ``A[1,1]``, ..., ``B[2,1]``."""
        return [f"A[{i + 1},{j + 1}]" for i, j in self.index_A] + [f"B[{i + 1},{j + 1}]" for i, j in self.index_B]


def _matrix(name: str, value: object, shape: tuple[int, int]) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a {shape[0]}x{shape[1]} matrix of numbers") from None
    if arr.shape != shape:
        raise ConfigError(f"{name} must be {shape[0]}x{shape[1]}, got shape {_shape(arr)}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} contains a value that is not finite")
    return arr


def _mask(name: str, value: object, shape: tuple[int, int]) -> np.ndarray:
    if isinstance(value, str):
        if value == "all":
            return np.ones(shape, dtype=bool)
        if value == "none":
            return np.zeros(shape, dtype=bool)
        raise ConfigError(f'{name} must be "all", "none" or a {shape[0]}x{shape[1]} matrix of 0/1, got {value!r}')
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a {shape[0]}x{shape[1]} matrix of 0/1") from None
    if arr.shape != shape:
        raise ConfigError(f"{name} must be {shape[0]}x{shape[1]}, got shape {_shape(arr)}")
    if not np.all((arr == 0) | (arr == 1)):
        raise ConfigError(f"{name} must contain only 0 and 1")
    return arr.astype(bool)


def _shape(arr: np.ndarray) -> str:
    return "x".join(str(s) for s in arr.shape) if arr.ndim else "scalar"
