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

The unknown entries are stacked in a parameter vector ``theta``: the unknown
entries of Theta = [A B] (n x (n+m)) in row-major order, so that the entries
of one row are contiguous (row 1 of A, row 1 of B, row 2 of A, ...). The
adaptive observer estimates the deviation theta - theta(0) of this vector from
its initial value (the paper's A_0*, B_0* of Remark 3.5).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError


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

    bias
        the last column of B multiplies the constant input 1 (with_bias) derived, filled in
        __post_init__: for each entry k of theta, its row i_k and its column c_k in Theta = [A B]
        (c_k < n: A[i, c]; else B[i, c - n])
    rows
        (q,) the row of [A B] of each unknown entry
    cols
        (q,) the column of [A B] of each unknown entry
    """

    n: int
    m: int
    p: int
    A: np.ndarray
    B: np.ndarray
    unknown_A: np.ndarray
    unknown_B: np.ndarray
    bias: bool = False
    rows: np.ndarray = field(init=False, repr=False)
    cols: np.ndarray = field(init=False, repr=False)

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
            for key, value, allowed, shape in (("unknown_A", self.unknown_A, f"the top-left {p}x{p} block of A", (n, n)),
                                               ("unknown_B", self.unknown_B, f"the top {p} row{'s' if p > 1 else ''} of B", (n, m))):
                if isinstance(value, str) and value == "all":
                    example = (np.arange(shape[0])[:, None] < p) & ((np.arange(shape[1])[None, :] < p) if key == "unknown_A" else True)
                    raise ConfigError(
                        f"model.{key} = \"all\" marks every entry unknown, but with p = {p} < n = {n} only {allowed} may be "
                        f"unknown (Assumption 3.1): give a 0/1 mask, such as {example.astype(int).tolist()}, and the known entries in model.{key[-1]}"
                    )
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
        rows, cols = np.nonzero(np.hstack([uA, uB]))  # row-major over [A B]
        for arr in (rows, cols):
            arr.setflags(write=False)
        object.__setattr__(self, "rows", rows.astype(np.intp))
        object.__setattr__(self, "cols", cols.astype(np.intp))

    # -- sizes -----------------------------------------------------------
    @property
    def q(self) -> int:
        """Number of unknown parameters (length of theta)."""
        return len(self.rows)

    @property
    def is_B(self) -> np.ndarray:
        """(q,) bool: entry k of theta belongs to B."""
        return self.cols >= self.n

    @property
    def q_A(self) -> int:
        """Number of unknown entries of A."""
        return int(np.count_nonzero(~self.is_B))

    @property
    def regressor_index(self) -> np.ndarray:
        """(q,) index j_k into phi = [s; u] (s: the p measured states) that entry k multiplies."""
        return np.where(self.is_B, self.p + self.cols - self.n, self.cols)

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
    @property
    def _flat(self) -> np.ndarray:
        return self.rows * (self.n + self.m) + self.cols

    def theta_of(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """Stack the entries of (A, B) at the unknown positions into theta."""
        Theta = np.hstack([np.asarray(A, dtype=float), np.asarray(B, dtype=float)])
        return Theta.ravel()[self._flat].copy()

    def matrices_of(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Full (A, B) with the known entries and theta at the unknown positions.

        theta may be (q,) or (N, q); the result is then (n, n), (n, m) or
        (N, n, n), (N, n, m).
        """
        theta = np.asarray(theta, dtype=float)
        lead = theta.shape[:-1]
        Theta = np.broadcast_to(np.hstack([self.A, self.B]).ravel(), lead + ((self.n + self.m) * self.n,)).copy()
        Theta[..., self._flat] = theta
        Theta = Theta.reshape(lead + (self.n, self.n + self.m))
        return Theta[..., : self.n].copy(), Theta[..., self.n :].copy()

    def parameter_names(self) -> list[str]:
        """Names of the entries of theta, 1-based: ``A[1,1]``, ``B[1,1]``, ``A[2,1]``, ...;
        the bias column of B (with_bias) is ``bias[i]``."""
        n = self.n

        def name(i: int, c: int) -> str:
            if c < n:
                return f"A[{i + 1},{c + 1}]"
            if self.bias and c == n + self.m - 1:
                return f"bias[{i + 1}]"
            return f"B[{i + 1},{c - n + 1}]"

        return [name(i, c) for i, c in zip(self.rows, self.cols)]

    def parameter_labels(self, states: list[str] | None = None, inputs: list[str] | None = None) -> list[str]:
        """parameter_names with what each entry couples, for figures and reports: ``A[1,2] (q →
        alpha')`` is how q drives the derivative of alpha, ``B[1,1] (elevator → alpha')``,
        ``bias[1] (alpha')``. ``states`` (n) and ``inputs`` (the m measured inputs, not the bias
        column) name them; "x1".. and "u1".. when not given."""
        n, m = self.n, self.m - int(self.bias)
        states = list(states) if states is not None and len(states) == n else [f"x{i + 1}" for i in range(n)]
        inputs = list(inputs) if inputs is not None and len(inputs) >= m else [f"u{i + 1}" for i in range(m)]

        def what(i: int, c: int) -> str:
            if c < n:
                return f"{states[c]} → {states[i]}'"
            if self.bias and c == n + self.m - 1:
                return f"{states[i]}'"
            return f"{inputs[c - n]} → {states[i]}'"

        return [f"{name} ({what(i, c)})" for name, i, c in zip(self.parameter_names(), self.rows, self.cols)]

    def column_names(self) -> list[str]:
        """The names of the entries of theta as columns of a CSV file and keys of estimates.json,
        the same in a stream's output, trajectories.csv and estimates.json: ``A1_1``, ``B2_1``,
        ``bias1`` (parameter_names without brackets or commas)."""
        return [n.replace("[", "").replace("]", "").replace(",", "_") for n in self.parameter_names()]

    @classmethod
    def biased(cls, n: int, m: int, p: int, A, B, unknown_A, unknown_B) -> "ModelStructure":
        """The model of the given m measured inputs with a bias column (with_bias), checked
        as one structure (so that every message counts the bias column)."""
        for name, value in (("n", n), ("m", m), ("p", p)):
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
                raise ConfigError(f"model.{name} must be an integer, got {value!r}")
        Bm = _matrix("model.B", B, (n, m))
        uB = _mask("model.unknown_B", unknown_B, (n, m))
        ub = (np.arange(n) < p)[:, None]
        return cls(n, m + 1, p, A, np.hstack([Bm, np.zeros((n, 1))]), unknown_A, np.hstack([uB, ub]), bias=True)

    def with_bias(self) -> "ModelStructure":
        """The model with a constant input: x' = A x + B u + b, b = B[:, m] times u_(m+1) = 1.

        b is unknown in every row that may hold unknowns (all rows for p = n, the
        top p rows for p < n, Assumption 3.1), with initial value 0; a recording gets
        its column of ones from :meth:`with_one`."""
        if self.bias:
            return self
        return ModelStructure.biased(self.n, self.m, self.p, self.A, self.B, self.unknown_A, self.unknown_B)

    def with_one(self, u, record: bool = False):
        """u with the constant input 1 appended when the model has a bias column and u holds
        only the measured inputs: a sample (m-1,), or with ``record`` a record (N, m-1), or (N,)
        when there is one measured input; else u as given."""
        if not self.bias:
            return u
        arr = np.asarray(u, dtype=float)
        if not record:
            return np.append(arr.reshape(-1), 1.0) if arr.size == self.m - 1 else u
        if arr.ndim == 2 and arr.shape[1] == self.m - 1:
            return np.hstack([arr, np.ones((arr.shape[0], 1))])
        if arr.ndim == 1 and self.m == 2:
            return np.column_stack([arr, np.ones(arr.size)])
        return u

    @property
    def inputs(self) -> int:
        """Measured inputs: m without the bias column."""
        return self.m - 1 if self.bias else self.m


def _matrix(name: str, value: object, shape: tuple[int, int]) -> np.ndarray:
    try:
        if isinstance(value, str) or any(isinstance(v, str) for v in np.array(value, dtype=object).ravel()):
            raise TypeError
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
        raw = np.array(value, dtype=object)
        if raw.dtype == object and raw.ndim and not all(
            isinstance(v, (int, float, bool, np.integer, np.floating, np.bool_)) for v in raw.ravel()
        ):
            raise TypeError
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
