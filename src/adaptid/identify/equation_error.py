"""Equation-error least squares, and what the baselines share (identify/baselines.py).

``ls``: the states smoothed and differentiated by a Savitzky-Golay filter (u smoothed by the
same filter, so the filtered signals keep x' = A x + B u), one regression per row of [A B]
over the unknown entries. Batch. The helpers below (noise level, input band, the unmeasured
states from their known dynamics, the rows of the unknowns, the trajectory type) serve the
streaming baselines too (identify/trackers.py).

For p < n the unmeasured states (rows without unknowns, Assumption 3.1) are reconstructed
from their known dynamics x2' = A3 x1 + A4 x2 + B2 u, started at zero: the same open-loop part
the observer runs (it needs A4 Hurwitz, like Fact 3.12).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..observer.filters import savgol_filter
from ..observer.spec import ObserverResult
from ..errors import ConfigError
from ..inputs.config import check_method_options
from ..model.structure import ModelStructure

# Every option has a valid range (inputs/config.py METHOD_OPTION_RANGES, the one place they are
# defined), checked when the [ls], [rls] or [ukf] table is parsed and when an options object is made.


def checked_options(method: str, opts) -> None:
    check_method_options(method, {k: v for k, v in vars(opts).items() if v is not None})


@dataclass(frozen=True)
class LSOptions:
    """[ls]: ``window`` an odd integer >= 3 and > ``order`` (at most the record's length);
    ``order`` an integer in [1, 10]."""

    window: int | None = None  # Savitzky-Golay window (samples, odd); None: about 1/(2 f_band)
    order: int = 3

    def __post_init__(self) -> None:
        checked_options("ls", self)


# ---------------------------------------------------------------------------
# shared helpers


UNIFORM_RTOL = 1e-4  # sample intervals within this of the median count as uniform (clock times near 1e9 s
# carry rounding of about 1e-5 of a 50 Hz interval)


def _uniform(t: np.ndarray) -> tuple[float, bool]:
    """The median sample interval, and whether every interval is within UNIFORM_RTOL of it."""
    dt = np.diff(t)
    h = float(np.median(dt))
    return h, bool(np.all(np.abs(dt - h) <= UNIFORM_RTOL * h))


def _on_grid(t: np.ndarray, *vs: np.ndarray) -> tuple[np.ndarray, ...]:
    """A non-uniform record linearly interpolated onto a uniform grid at its median interval."""
    h = float(np.median(np.diff(t)))
    tu = t[0] + h * np.arange(int(np.floor((t[-1] - t[0]) / h + 1e-9)) + 1)
    return (tu,) + tuple(np.column_stack([np.interp(tu, t, v[:, i]) for i in range(v.shape[1])]) for v in vs)


def noise_std(y: np.ndarray) -> np.ndarray:
    """Measurement-noise std per column, from the second differences (robust: median)."""
    d2 = np.diff(y, n=2, axis=0)
    # second difference of white noise has std sqrt(6) sigma; of a smooth signal ~ h^2 y''
    return 1.4826 * np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0) / np.sqrt(6.0)


def input_band(t: np.ndarray, u: np.ndarray, fraction: float = 0.99) -> float:
    """Frequency (Hz) below which `fraction` of the input's power lies (DC removed)."""
    h = float(np.median(np.diff(t)))
    v = u - u.mean(axis=0)
    spec = np.abs(np.fft.rfft(v, axis=0)) ** 2
    power = spec.sum(axis=1)
    power[0] = 0.0
    c = np.cumsum(power)
    if c[-1] <= 0:
        return 0.5 / h / 10
    f = np.fft.rfftfreq(len(t), h)
    return float(max(f[np.searchsorted(c, fraction * c[-1])], f[1]))


class Discretized:
    """z' = F z + G v with v linear between samples, exact: z(t + h) = Phi z + G1 v(t) + G2 (v(t + h) - v(t)),
    one matrix exponential per distinct step h (at most MAX_STEPS kept: a stream's jittery clock
    does not grow it without bound)."""

    MAX_STEPS = 256

    def __init__(self, F: np.ndarray, G: np.ndarray) -> None:
        self.F, self.G = np.asarray(F, dtype=float), np.asarray(G, dtype=float)
        self._cache: dict[float, tuple] = {}

    def at(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        import scipy.linalg

        hk = float(f"{h:.12g}")
        E = self._cache.get(hk)
        if E is None:
            k, r = self.G.shape
            M = np.zeros((k + 2 * r, k + 2 * r))
            M[:k, :k] = self.F
            M[:k, k : k + r] = self.G
            M[k : k + r, k + r :] = np.eye(r) / hk
            X = scipy.linalg.expm(M * hk)
            if len(self._cache) >= self.MAX_STEPS:
                self._cache.clear()
            E = self._cache[hk] = (X[:k, :k], X[:k, k : k + r], X[:k, k + r :])
        return E


class UnmeasuredStates:
    """For p < n, the states without a measurement from their known dynamics
    x2' = A4 x2 + A3 y + B2 u from x2 = 0 at the first sample, exact for y and u linear between
    samples, carried from block to block. ``restart``: the next sample starts a new piece (a gap
    is not integrated across; x2 is kept)."""

    def __init__(self, mdl: ModelStructure) -> None:
        n, p = mdl.n, mdl.p
        A3, A4, B2 = mdl.A[p:, :p], mdl.A[p:, p:], mdl.B[p:, :]
        if n > p and np.linalg.eigvals(A4).real.max() >= 0:
            raise ConfigError("the unmeasured states need a Hurwitz A_4 (the known block of A) to be reconstructed")
        self.p = p
        self._system = Discretized(A4, np.hstack([A3, B2])) if n > p else None
        self.x2 = np.zeros(n - p)
        self._last: tuple[float, np.ndarray] | None = None

    def restart(self) -> None:
        self._last = None

    def run(self, t: np.ndarray, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x (N, n): the measured y and the reconstructed x2 at each sample of the block."""
        if self._system is None:
            return np.array(y, dtype=float)
        v = np.hstack([y, u])
        x2 = np.empty((len(t), len(self.x2)))
        for i in range(len(t)):
            if self._last is not None:
                Phi, G1, G2 = self._system.at(t[i] - self._last[0])
                self.x2 = Phi @ self.x2 + G1 @ self._last[1] + G2 @ (v[i] - self._last[1])
            x2[i] = self.x2
            self._last = (float(t[i]), v[i].copy())
        return np.hstack([y, x2])

    def get_state(self) -> tuple:
        return (self.x2.copy(), self._last)

    def set_state(self, state: tuple) -> None:
        self.x2, self._last = state[0].copy(), state[1]


def reconstruct_states(mdl: ModelStructure, t: np.ndarray, y: np.ndarray, u: np.ndarray) -> np.ndarray:
    """x (N, n) of a whole record: the measured first p states, and the others from their known
    dynamics (UnmeasuredStates) from x2(0) = 0."""
    return UnmeasuredStates(mdl).run(t, y, u)


def rows_of(mdl: ModelStructure):
    """For each row i with unknowns: (i, indices into theta, columns of [A B])."""
    for i in np.unique(mdl.rows):
        ks = np.nonzero(mdl.rows == i)[0]
        yield int(i), ks, mdl.cols[ks]


def trajectory(mdl: ModelStructure, t, x_hat, theta) -> ObserverResult:
    N = len(t)
    zeros = np.zeros(N, dtype=bool)
    return ObserverResult(mdl, t, x_hat, theta, np.zeros((N, mdl.p)), zeros, zeros.copy(), None)


# ---------------------------------------------------------------------------
# equation-error least squares


def least_squares(mdl: ModelStructure, t: np.ndarray, y: np.ndarray, u: np.ndarray, opts: LSOptions = LSOptions()) -> ObserverResult:
    """Batch LS on Savitzky-Golay smoothed states and derivatives (module docstring); a
    non-uniform record is interpolated onto a uniform grid first."""
    return least_squares_segments(mdl, [(t, y, u)], opts)[0]


def least_squares_segments(mdl: ModelStructure, records: Sequence[tuple], opts: LSOptions = LSOptions()) -> list[ObserverResult]:
    """least_squares over several records (t, y, u) at once: each smoothed on its own, their
    regressions stacked into one; one trajectory per record, the same estimate in each."""
    data = [_ls_regression(mdl, t, y, u, opts) for t, y, u in records]
    Theta = np.hstack([mdl.A, mdl.B])
    theta = mdl.theta_of(mdl.A, mdl.B)
    groups: dict[tuple, list] = {}  # rows with the same unknown columns share one regression
    for i, ks, cols in rows_of(mdl):
        groups.setdefault(tuple(cols), []).append((i, ks))
    phi = np.vstack([d[1] for d in data])
    dx = np.vstack([d[2] for d in data])
    for cols, members in groups.items():
        cols = np.array(cols)
        known = np.setdiff1d(np.arange(mdl.n + mdl.m), cols)
        rows = [i for i, _ in members]
        Z = dx[:, rows] - phi[:, known] @ Theta[np.ix_(rows, known)].T
        sol, *_ = np.linalg.lstsq(phi[:, cols], Z, rcond=None)
        for c, (_, ks) in enumerate(members):
            theta[ks] = sol[:, c]
    return [trajectory(mdl, t, xs, np.broadcast_to(theta, (len(t), mdl.q)).copy()) for (t, _, _), (xs, _, _) in zip(records, data)]


def _ls_regression(mdl: ModelStructure, t, y, u, opts: LSOptions):
    """(smoothed states on t (N, n), regressor [x; u] (K, n + m), derivative (K, n)) of one record,
    the edges of the smoothing window left out; a non-uniform record on a uniform grid."""
    h, uniform = _uniform(t)
    if not uniform:
        tu, yu, uu = _on_grid(t, y, u)
        xs, phi, dx = _ls_regression(mdl, tu, yu, uu, opts)
        return np.column_stack([np.interp(t, tu, xs[:, i]) for i in range(mdl.n)]), phi, dx
    w = opts.window
    if w is None:
        w = int(round(0.5 / (input_band(t, u) * h))) | 1
        w = max(w, opts.order + 2 + (opts.order % 2 == 0))
    if w % 2 == 0 or w <= opts.order or w > len(t):
        raise ConfigError(f"ls.window must be odd, > ls.order and at most the record length; got {w}")
    x = reconstruct_states(mdl, t, y, u)
    xs = savgol_filter(x, w, opts.order)
    dx = savgol_filter(x, w, opts.order, deriv=1, delta=h)
    us = savgol_filter(u, w, opts.order)
    edge = w // 2  # the polynomial fits at the ends are the least reliable
    sl = slice(edge, len(t) - edge) if len(t) > 4 * edge else slice(None)
    return xs, np.hstack([xs, us])[sl], dx[sl]
