"""Every simulation of a linear model x' = A x + B u, y = C x (C = [I_p 0]), in one place.

- :func:`discretize`: the exact discretization of one sample interval with u
  polynomial between samples (held, linear or cubic), through the matrix
  exponential of an augmented system;
- :func:`recursion` and :func:`recursion_varying`: x[k+1] = F x[k] + w[k], in the C
  core when it is built (the fast path), with one F or one per interval;
- :func:`simulate_model`: the model over a record, u between samples as the
  hold says (:func:`choose_hold` picks one from the record), from a given
  initial state or the one that fits the record best in least squares. This is
  what MATLAB's ``compare`` does; the fit % of each output is

      fit = 100 (1 - ||y - y_sim|| / ||y - mean(y)||).

  An unstable model's simulation over a long record grows beyond what the
  samples can pin down (a mode of e^(lambda T)); ``pieces`` splits the record
  into consecutive pieces, each simulated from its own initial state (multiple
  shooting), and :func:`shooting_pieces` says how many a model needs: so few
  that its fastest-growing mode grows by at most PIECE_GROWTH within one;
- :func:`simulate_sensitivities`: the same simulation with its derivatives in
  the unknown entries of A and B (the output-error refinement's Jacobian).

The truth simulator (truth.py, noise and exact inputs), the validation
(identify/validation.py), the passes of a fit and the output-error refinement
(identify/refine.py) all simulate through this module.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..observer.compiled import linear_recursion


GROWTH_LIMIT = 1e6  # a mode that grows by more than this over the record (or a piece) counts as unstable
PIECE_GROWTH = 1e3  # multiple shooting: the most an unstable model's mode grows within one piece
# (shooting_pieces); GROWTH_LIMIT / PIECE_GROWTH is the room left to a search that moves the model
MIN_PIECE = 20  # samples of a piece at least, and 4 per state


@dataclass(frozen=True, eq=False)
class ModelSimulation:
    """The model simulated over a record: outputs (N, p), states (N, n), the initial state."""

    t: np.ndarray
    y: np.ndarray
    x: np.ndarray
    x0: np.ndarray
    stable: bool  # False: a mode grew beyond GROWTH_LIMIT over the record; y and x are NaN
    starts: np.ndarray | None = None  # (pieces, n): each piece's initial state (multiple shooting), x0 first

    @property
    def pieces(self) -> int:
        """How many pieces the record was simulated in, each from its own initial state (1: the whole record)."""
        return 1 if self.starts is None else len(self.starts)

    def fit_percent(self, y_measured: np.ndarray) -> np.ndarray:
        """Per output: 100 (1 - ||y - y_sim|| / ||y - mean(y)||) (MATLAB's compare)."""
        return fit_percent(y_measured, self.y)

    def score(self, y_measured: np.ndarray) -> float:
        """Mean over the outputs of the squared output error relative to each output's variance."""
        if not self.stable:
            return float("inf")
        sd = np.maximum(np.std(y_measured, axis=0), 1e-300)
        return float(np.mean(((y_measured - self.y) / sd) ** 2))


def fit_percent(y: np.ndarray, y_sim: np.ndarray) -> np.ndarray:
    y = np.asarray(y, dtype=float)
    num = np.linalg.norm(y - y_sim, axis=0)
    den = np.maximum(np.linalg.norm(y - y.mean(axis=0), axis=0), 1e-300)
    return 100.0 * (1.0 - num / den)


def discretize(A: np.ndarray, B: np.ndarray, h: float, order: int = 1) -> tuple[np.ndarray, ...]:
    """(F, G_0, ..., G_order) of x[k+1] = F x[k] + sum_j G_j w_j[k] for u polynomial over the interval h,
    u(t_k + s h) = sum_j w_j[k] s^j / j! (s in [0, 1]): the matrix exponential of x' = A x + B w_0,
    w_j' = w_(j+1) / h. Order 1 is the first-order hold, w_0 = u[k], w_1 = u[k+1] - u[k]. ``h`` may
    be an array of interval lengths: the matrices then stack along its axes (one batched expm)."""
    from scipy.linalg import expm

    n, m = B.shape
    K = order + 1
    hs = np.asarray(h, dtype=float)
    Z = np.zeros(hs.shape + (n + K * m, n + K * m))  # one augmented matrix per interval length
    Z[..., :n, :n] = A * hs[..., None, None]
    Z[..., :n, n : n + m] = B * hs[..., None, None]
    for j in range(order):
        Z[..., n + j * m : n + (j + 1) * m, n + (j + 1) * m : n + (j + 2) * m] = np.eye(m)
    E = expm(Z)  # batched over a stack of interval lengths
    return (E[..., :n, :n],) + tuple(E[..., :n, n + j * m : n + (j + 1) * m] for j in range(K))


HOLDS = ("linear", "cubic", "zoh")
FLAT_SHARE = 0.5  # an input that does not move over at least this share of the intervals is piecewise constant
SMOOTH_RATIO = 0.1  # an input whose third differences stay below this share of its first differences is smooth


def _cubic_terms(u: np.ndarray) -> list[np.ndarray]:
    """w_0..w_3 (each (N-1, m)) of the cubic through samples k-1, k, k+1, k+2 on interval k
    (discretize), the record extended at each end by cubic extrapolation."""
    lo = 4 * u[0] - 6 * u[1] + 4 * u[2] - u[3]
    hi = 4 * u[-1] - 6 * u[-2] + 4 * u[-3] - u[-4]
    v = np.vstack([lo, u, hi])
    um, u0, u1, u2 = v[:-3], v[1:-2], v[2:-1], v[3:]
    return [u0, (-2 * um - 3 * u0 + 6 * u1 - u2) / 6.0, um - 2 * u0 + u1, -um + 3 * u0 - 3 * u1 + u2]


def uniform_grid(t: np.ndarray) -> bool:
    """Every interval within 1e-9 of the median interval. Decided from the shortest and longest
    interval when they settle it (the median lies between them), the median taken otherwise."""
    dt = np.diff(np.asarray(t, dtype=float))
    if dt.size == 0:
        return True
    lo, hi = float(dt.min()), float(dt.max())
    if lo > 0 and hi - lo <= 1e-9 * lo:
        return True
    if hi - lo > 2e-9 * max(abs(hi), 1e-300):
        return False
    h = float(np.median(dt))
    return bool(np.all(np.abs(dt - h) <= 1e-9 * max(h, 1e-300)))


def choose_hold(t: np.ndarray, u: np.ndarray) -> str:
    """u between samples, from the record: "zoh" when every input that moves is piecewise constant
    (it does not move over at least FLAT_SHARE of the intervals: steps, PRBS, a digital
    controller's output); "cubic" when the grid is uniform and every input is smooth at the sample
    rate (its largest third difference under SMOOTH_RATIO of its largest first difference: sines,
    multisines, chirps well below the Nyquist frequency); else "linear" (noisy or mixed inputs).
    Constant inputs (the 1 of a bias model) do not decide. Cubic interpolation is O(h^4) accurate
    on a smooth input, linear O(h^2); on a jump the cubic rings and the linear ramps."""
    u = np.asarray(u, dtype=float).reshape(len(t), -1)
    if len(t) < 2:
        return "linear"
    d = np.abs(np.diff(u, axis=0))
    moves = d.max(axis=0) > 0
    if not moves.any():
        return "linear"
    flat = np.mean(d <= 1e-12 * np.maximum(np.abs(u).max(axis=0), 1e-300), axis=0)
    if bool(np.all(flat[moves] >= FLAT_SHARE)):
        return "zoh"
    if len(t) < 8 or not uniform_grid(t):
        return "linear"
    d3 = np.abs(np.diff(u, 3, axis=0)).max(axis=0)
    return "cubic" if bool(np.all(d3[moves] <= SMOOTH_RATIO * d.max(axis=0)[moves])) else "linear"


def effective_hold(t: np.ndarray, u: np.ndarray, hold: str) -> str:
    """The hold a simulation uses for ``hold``: "auto" chosen from the record (choose_hold), "cubic"
    only on a uniform grid of at least 4 samples (else "linear")."""
    if hold == "auto":
        return choose_hold(t, u)
    if hold == "cubic" and (len(t) < 4 or not uniform_grid(t)):
        return "linear"
    return hold


def recursion(F: np.ndarray, w: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """x (N, n) with x[0] = x0, x[k+1] = F x[k] + w[k] for w (N-1, n), in C when the core is
    built (observer.compiled.linear_recursion)."""
    return linear_recursion(F, w, x0)


def recursion_varying(Fs: np.ndarray, which: np.ndarray, w: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """x (N, n) with x[0] = x0, x[k+1] = Fs[which[k]] x[k] + w[k]: one transition matrix per
    distinct interval (a non-uniform grid, switch times inside a record); with a single one, the
    fast :func:`recursion`."""
    Fs = np.asarray(Fs, dtype=float)
    if len(Fs) == 1:
        return recursion(Fs[0], w, x0)
    N, n = len(w) + 1, Fs.shape[1]
    x = np.empty((N, n))
    x[0] = x0
    for k in range(N - 1):
        x[k + 1] = Fs[which[k]] @ x[k] + w[k]
    return x


def _gram_sum(F: np.ndarray, Q: np.ndarray, N: int) -> np.ndarray:
    """sum_{k<N} (F^T)^k Q F^k by doubling: O(log N) products of n x n matrices."""
    S, P = np.zeros_like(Q), np.eye(len(F))  # the sum over the first L terms, F^L
    Sb, Pb = Q.copy(), F.copy()  # a block of 2^j terms, F^(2^j)
    while N:
        if N & 1:
            S = S + P.T @ Sb @ P
            P = Pb @ P
        N >>= 1
        if N:
            Sb = Sb + Pb.T @ Sb @ Pb
            Pb = Pb @ Pb
    return S


def output_weights(y: np.ndarray) -> np.ndarray:
    """(p,) 1 / std(y_i) (1 for a constant output): the least-squares initial state weighs each
    output by its size, so that it is the same in any units of the states."""
    sd = np.std(np.asarray(y, dtype=float), axis=0)
    return np.where(sd > 0, 1.0 / np.where(sd > 0, sd, 1.0), 1.0)


def uniform_forcing(A, B, t, u, hold):
    """(F, w) of x[k+1] = F x[k] + w[k] on a uniform grid: F = e^(A h), w (N-1, n) the input's
    part of each interval for u between samples as ``hold`` says (an effective hold)."""
    h = float(np.median(np.diff(t)))
    if hold == "cubic":
        F, *G = discretize(A, B, h, order=3)
        # the forcing of each interval (N-1, n); a matrix product, five times as fast as einsum here.
        # These tall products woke BLAS threads that competed with the rest of the simulation (2.5
        # times slower on 2 cores): a fit and the command line hold BLAS to one thread (threads.py)
        return F, sum(c @ Gj.T for c, Gj in zip(_cubic_terms(u), G))
    F, G0, G1 = discretize(A, B, h)
    w = u[:-1] @ G0.T
    if hold == "linear":
        w += np.diff(u, axis=0) @ G1.T
    return F, w


def varying_forcing(A, B, t, u, hold):
    """(Fs, which, w, lengths) on a non-uniform grid: one F per distinct interval length
    (lengths), the index of each interval's, and w (N-1, n); the cubic hold is taken as
    linear there (effective_hold)."""
    lengths, which = np.unique(np.diff(t), return_inverse=True)
    Fs, G0, G1 = discretize(A, B, lengths)
    slope = 0.0 if hold == "zoh" else 1.0
    w = np.einsum("kij,kj->ki", G0[which], u[:-1]) + slope * np.einsum("kij,kj->ki", G1[which], np.diff(u, axis=0))
    return Fs, which, w, lengths


def _simulate(A, B, t, u, y, x0, hold="linear", weights=None):
    """States (N, n) and x0; x0 fitted to y (N, p) in (weighted, output_weights) least squares when None. None when a mode grows
    beyond GROWTH_LIMIT over the record. ``hold``: u between samples, "linear" or "cubic" (a uniform
    grid only), or "zoh" (effective_hold)."""
    n = A.shape[0]
    N = len(t)
    hold = effective_hold(t, u, hold)
    if uniform_grid(t):
        F, w = uniform_forcing(A, B, t, u, hold)
        if not np.isfinite(F).all() or not np.isfinite(w).all() or np.any(np.abs(np.linalg.eigvals(F)) ** (N - 1) > GROWTH_LIMIT):
            return None
        if x0 is None:
            # min sum_k |W (y_k - forced_k - C_p F^k x0)|^2 (W: output_weights): M x0 = b with
            # M = sum_k (F^T)^k C_p^T W^2 C_p F^k (_gram_sum) and b = sum_k (F^T)^k C_p^T W^2 r_k,
            # the adjoint recursion run backwards
            p = y.shape[1]
            w2 = (output_weights(y) if weights is None else np.asarray(weights, dtype=float)) ** 2
            r = (y - recursion(F, w, np.zeros(n))[:, :p]) * w2
            v = np.zeros((N, n))
            v[:, :p] = r[::-1]
            b = recursion(F.T, v, np.zeros(n))[-1]
            Cp = np.eye(n)[:p]
            x0 = np.linalg.lstsq(_gram_sum(F, Cp.T @ (w2[:, None] * Cp), N), b, rcond=None)[0]
        x0 = np.asarray(x0, dtype=float)
        return recursion(F, w, x0), x0
    # a non-uniform grid: one discretization per distinct interval, a loop over the intervals
    Fs, which, w, _ = varying_forcing(A, B, t, u, hold)
    forced = recursion_varying(Fs, which, w, np.zeros(n))
    if x0 is None:
        p = y.shape[1]
        w2 = (output_weights(y) if weights is None else np.asarray(weights, dtype=float)) ** 2
        M = np.zeros((n, n))
        b = np.zeros(n)
        Phi = np.eye(n)
        for k in range(N):
            if k:
                Phi = Fs[which[k - 1]] @ Phi
                if np.abs(Phi).max() > GROWTH_LIMIT or not np.isfinite(Phi).all():
                    return None
            Pp = Phi[:p]
            M += Pp.T @ (w2[:, None] * Pp)
            b += Pp.T @ (w2 * (y[k] - forced[k, :p]))
        x0 = np.linalg.lstsq(M, b, rcond=None)[0]
    return recursion_varying(Fs, which, w, x0), x0


def simulate_model(
    A: np.ndarray,
    B: np.ndarray,
    t: np.ndarray,
    u: np.ndarray,
    y: np.ndarray | None = None,
    x0: np.ndarray | None = None,
    hold: str = "linear",
    weights: np.ndarray | None = None,
    pieces: int | Sequence[tuple[int, int]] = 1,
) -> ModelSimulation:
    """Simulate x' = A x + B u over the samples t (u (N, m) between them as ``hold`` says:
    "linear", "cubic" (uniform grids; else linear), "zoh" (u[k] held over [t_k, t_k+1)) or
    "auto" (choose_hold)).

    The initial state is ``x0`` when given, else the least-squares fit to the
    measured outputs ``y`` (N, p), the first p states, each weighed by ``weights`` (p,), by
    default 1 / its std over the record (output_weights).

    ``pieces`` > 1: the record in that many consecutive pieces (piece_bounds), each
    simulated from its own initial state (multiple shooting, for an unstable model;
    shooting_pieces): the least-squares one, or the rows of ``x0`` (pieces, n). Or the
    pieces themselves, [start, stop) sample ranges that cover the record in order (the
    parts of a record with gaps).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float).reshape(len(t), -1)
    n = A.shape[0]
    if y is not None:
        y = np.asarray(y, dtype=float).reshape(len(t), -1)
    elif x0 is None:
        raise ValueError("simulate_model needs x0 or the measured outputs y")
    p = n if y is None else y.shape[1]
    bounds = piece_bounds(len(t), max(1, min(int(pieces), len(t) // 2))) if np.ndim(pieces) == 0 else [(int(a), int(b)) for a, b in pieces]
    if [a for a, _ in bounds] != [0] + [b for _, b in bounds[:-1]] or bounds[-1][1] != len(t):
        raise ValueError("simulate_model: the pieces must cover the samples in order")
    pieces = len(bounds)
    x0s = None if x0 is None else np.asarray(x0, dtype=float).reshape(pieces, n)
    if pieces > 1:
        hold = effective_hold(t, u, hold)
        if y is not None and weights is None:
            weights = output_weights(y)
    xs, starts = [], []
    for j, (a, b) in enumerate(bounds):
        r = None
        if b - a == 1 and np.isfinite(A).all() and np.isfinite(B).all():  # one sample: its state is the measurement
            one = x0s[j] if x0s is not None else np.concatenate([y[a], np.zeros(n - p)])
            r = (one[None, :], one)
        elif np.isfinite(A).all() and np.isfinite(B).all() and b - a >= 2:
            with np.errstate(all="ignore"):
                r = _simulate(A, B, t[a:b], u[a:b], None if y is None else y[a:b], None if x0s is None else x0s[j], hold, weights)
        if r is None or not np.isfinite(r[0]).all():
            nan = np.full((len(t), n), np.nan)
            return ModelSimulation(t, nan[:, :p], nan, np.full(n, np.nan), False)
        xs.append(r[0])
        starts.append(r[1])
    x = np.vstack(xs)
    return ModelSimulation(t, x[:, :p], x, starts[0], True, None if pieces == 1 else np.array(starts))


def simulate_sensitivities(
    A: np.ndarray,
    B: np.ndarray,
    t: np.ndarray,
    u: np.ndarray,
    y: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    hold: str = "linear",
    weights: np.ndarray | None = None,
    x0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The model over a record (simulate_model, one piece) with its derivatives in the entries
    (rows[j], cols[j]) of [A B] (cols[j] < n: A[:, cols[j]], else B[:, cols[j] - n]):
    (y_sim (N, p), dy_sim / dtheta (N, p, q) at a fixed initial state, x0 (n,), the free
    response C F^k (N, p, n)); None when a mode grows beyond GROWTH_LIMIT over the record.

    These are the forward sensitivity equations of the discretized model: with S_j = dx/dtheta_j,
    S_j' = A S_j + E_j x (entry (r, c) of A, E_j = e_r e_c^T) or + D_j u (of B, D_j = e_r e_(c-n)^T), S_j(0) = 0.
    The augmented system z = [x; S_1; ...; S_q] (block lower-triangular, input matrix [B; D]) is
    discretized exactly with u between samples as ``hold`` says, as the simulation is (discretize,
    uniform_forcing, varying_forcing), so its S_j are the exact derivatives of the simulated
    samples, not an approximation of the continuous model's. It runs from z0 = [x0; 0]: ``x0``
    when given, else the least-squares initial state of this simulation (weights as
    simulate_model's). The initial state's own directions are the free response: the refinement
    projects them out (variable projection)."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    t = np.asarray(t, dtype=float)
    N, (n, m), q = len(t), B.shape, len(rows)
    u = np.asarray(u, dtype=float).reshape(N, -1)
    y = np.asarray(y, dtype=float).reshape(N, -1)
    p = y.shape[1]
    if not (np.isfinite(A).all() and np.isfinite(B).all()):
        return None
    if N < 2:  # one sample: its state is the measurement (simulate_model)
        one = np.concatenate([y[0], np.zeros(n - p)]) if x0 is None else np.asarray(x0, dtype=float)
        return one[None, :p], np.zeros((1, p, q)), one, np.eye(n)[None, :p]
    Az = np.kron(np.eye(q + 1), A)
    Bz = np.vstack([B, np.zeros((n * q, m))])
    for j, (r, c) in enumerate(zip(rows, cols)):
        if c < n:
            Az[n * (j + 1) + r, c] = 1.0
        else:
            Bz[n * (j + 1) + r, c - n] = 1.0
    hold = effective_hold(t, u, hold)
    with np.errstate(all="ignore"):
        uniform = uniform_grid(t)
        if uniform:
            F, w = uniform_forcing(Az, Bz, t, u, hold)
            Fs, which = F[None], np.zeros(N - 1, dtype=np.intp)
        else:
            Fs, which, w, _ = varying_forcing(Az, Bz, t, u, hold)
        if not np.isfinite(Fs).all() or not np.isfinite(w).all():
            return None
        Fx = Fs[:, :n, :n]
        # unstable as _simulate says: by the eigenvalues of F on a uniform grid, by the free response on another
        if uniform and np.any(np.abs(np.linalg.eigvals(Fx[0])) ** (N - 1) > GROWTH_LIMIT):
            return None
        free = [recursion_varying(Fx, which, np.zeros((N - 1, n)), e) for e in np.eye(n)]  # F^k e_i
        if not all(np.isfinite(f).all() for f in free) or (not uniform and max(np.abs(f).max() for f in free) > GROWTH_LIMIT):
            return None
        Phi = np.stack([f[:, :p] for f in free], axis=2)  # C F^k
        if x0 is None:  # min sum_k |W (y_k - forced_k - C F^k x0)|^2 through its normal equations, as _simulate
            W = output_weights(y) if weights is None else np.asarray(weights, dtype=float)
            forced = recursion_varying(Fx, which, w[:, :n], np.zeros(n))[:, :p]
            Psi = (Phi * W[:, None]).reshape(N * p, n)
            x0 = np.linalg.lstsq(Psi.T @ Psi, Psi.T @ ((y - forced) * W).ravel(), rcond=None)[0]
        x0 = np.asarray(x0, dtype=float)
        z = recursion_varying(Fs, which, w, np.concatenate([x0, np.zeros(n * q)]))
    if not np.isfinite(z).all():
        return None
    return z[:, :p], z[:, n:].reshape(N, q, n)[:, :, :p].transpose(0, 2, 1), x0, Phi


def piece_bounds(N: int, pieces: int) -> list[tuple[int, int]]:
    """[start, stop) of ``pieces`` consecutive pieces of N samples, as equal as they can be."""
    edges = np.linspace(0, N, max(int(pieces), 1) + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def shooting_pieces(A: np.ndarray, t: np.ndarray) -> int:
    """How many pieces a record t needs for the model x' = A x (multiple shooting): 1 for a
    stable model, else so many that its fastest-growing mode, e^(max Re lambda T), grows by at
    most PIECE_GROWTH within one, each piece of at least MIN_PIECE samples and 4 per state."""
    A = np.asarray(A, dtype=float)
    t = np.asarray(t, dtype=float)
    if len(t) < 2 or not np.isfinite(A).all():
        return 1
    a = float(np.linalg.eigvals(A).real.max())
    growth = a * float(t[-1] - t[0])
    if not growth > np.log(PIECE_GROWTH):
        return 1
    most = max(len(t) // max(MIN_PIECE, 4 * A.shape[0]), 1)
    return int(min(np.ceil(growth / np.log(PIECE_GROWTH)), most))


__all__ = ["HOLDS", "ModelSimulation", "choose_hold", "discretize", "effective_hold", "fit_percent", "piece_bounds", "recursion", "recursion_varying", "shooting_pieces", "simulate_model", "simulate_sensitivities"]
