"""Filtered states online: the Kalman filter of the observer's current model, sample by sample.

:class:`OnlineStates` follows a stream (the blocks of Observer.feed, or ``adaptid stream
--filtered``) and gives at every sample k the estimate x_(k|k) of

    x' = A(theta_k) x + B(theta_k) u + w,   y_k = C x(t_k) + v_k,   C = [I_p 0]

with the observer's estimate theta_k of the unknown entries (Eq. 4 / Eq. 15) in place of the
truth, and its standard deviations. The model and the gain are refreshed at samples 1, 2, 4, ...
and then every GAIN_EVERY samples, counted from the first (so the estimates do not depend on how the stream is cut into
blocks), from theta at that sample, when theta moved by more than MOVED (relative, the largest
entry) since the last refresh, the noise estimate by more than NOISE_MOVED, or the sample interval changed:
F = e^(A h), the input's part for the hold (simulation.lti.discretize), Q_d (kalman.process_noise)
and the steady-state gain K of the discrete Riccati equation. Between refreshes one sample is

    x_(k|k-1) = F x_(k-1|k-1) + w_k,   x_(k|k) = x_(k|k-1) + K (y_k - C x_(k|k-1)),

run over a block as the linear recursion x_(k|k) = (I - K C) F x_(k-1|k-1) + (I - K C) w_k + K y_k
in the C core (simulation.lti.recursion); ``backend="numpy"`` runs the same step as a Python loop
(the reference the tests hold the C path to). An interval outside [1/2, 2] times the gain's h (a
gap, a jump of the clock) gets its own F, w and Q_d and a covariance step; a jitter inside it,
its own F and w with the steady gain.

Noise covariances, diagonal, unless given: R_jj from the fourth differences of y_j over the
last NOISE_WINDOW samples (auto.noise_estimate), and Q_c,ii = s PROCESS_SHARE^2 var(x_i) / h:
the reference is a one-sample process noise of PROCESS_SHARE of each state's standard deviation
over that window (the measured states' from y, the others' from the observer's x^) on the rows
of A and B that hold an unknown entry, where an error of theta enters the model (KNOWN_ROW of
it on the other rows), and the
factor s follows the innovations (covariance matching): at each refresh, when the mean
normalized innovation squared since the last one, over p, lies outside NIS_BAND, s is
multiplied by that ratio (at most 10 either way, within Q_SCALE_RANGE). A model that is still
adapting or drifting makes the innovations larger than S says, and the process noise grows
until the filter follows the measurements as far as they show it should. The first state is C^T y_0 and the
observer's x^ for the unmeasured states, with each state's variance over the first samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..simulation.lti import discretize, recursion
from .states import _matrix

GAIN_EVERY = 4096  # samples between the refreshes of the model and the gain
MOVED = 1e-6  # the model is refreshed when an entry of theta moved by more than this, relative to the largest
NOISE_MOVED = 0.1  # ... or the noise estimate by more than this share
NOISE_WINDOW = 4096  # samples of the noise estimate and the states' variances
NOISE_EVERY = 8192  # ... estimated again at the refreshes this many samples apart (and at every one before)
PROCESS_SHARE = 1e-2  # the default one-sample process noise, a share of each state's standard deviation
KNOWN_ROW = 1e-6  # the default process noise of a row of A and B with no unknown entry, a share of the reference
NIS_SAMPLES = 32  # innovations since the last refresh that adjust the process noise
NIS_BAND = (0.95, 1.05)  # ... when their mean NIS over p is outside this band: Q_c times that ratio (at most 10 either way)
Q_SCALE_RANGE = (1e-8, 1e4)  # the factor on the reference process noise stays within this range
STEPS = 64  # the gain's interval h is the median of this many last intervals at a refresh
STEP_RANGE = (0.5, 2.0)  # intervals outside this range of the gain's h get a covariance step of their own


@dataclass(frozen=True)
class _Gain:
    """The refreshed model: one interval h of x_(k+1) = F x_k + G0 u_k + G1 (u_(k+1) - u_k)."""

    theta: np.ndarray
    h: float
    A: np.ndarray
    F: np.ndarray
    G0: np.ndarray
    G1: np.ndarray
    K: np.ndarray  # (n, p) steady gain
    P: np.ndarray  # (n, n) steady x_(k|k) covariance
    Qc: np.ndarray
    R: np.ndarray
    M: np.ndarray  # (I - K C) F
    S_inv: np.ndarray  # (p, p) the inverse of the innovations' covariance C P_(k|k-1) C^T + R


class OnlineStates:
    """x_(k|k) of a stream with the observer's current model (module docstring)."""

    def __init__(self, model, hold: str = "linear", process_noise=None, measurement_noise=None, backend: str = "c") -> None:
        if hold not in ("linear", "zoh"):
            raise ValueError(f"hold: 'linear' or 'zoh', got {hold!r}")
        if backend not in ("c", "numpy"):
            raise ValueError(f"backend: 'c' or 'numpy', got {backend!r}")
        self.model, self.hold, self.backend = model, hold, backend
        n, p = model.n, model.p
        self._Qc = None if process_noise is None else _matrix(process_noise, n, "process_noise")
        self._R = None if measurement_noise is None else _matrix(measurement_noise, p, "measurement_noise")
        self.samples = 0  # samples seen
        self.x: np.ndarray | None = None  # x_(k|k) of the last sample
        self.P: np.ndarray | None = None  # its covariance
        self._last: tuple[float, np.ndarray] | None = None  # (t, u) of the last sample
        self._gain: _Gain | None = None
        self._window = np.empty((0, n))  # the last NOISE_WINDOW samples of [y, x^ of the unmeasured]
        # the rows whose model errs where theta errs: those with an unknown entry; a known row keeps KNOWN_ROW of the reference
        unknown = np.any(np.asarray(model.unknown_A, dtype=bool), axis=1) | np.any(np.asarray(model.unknown_B, dtype=bool), axis=1)
        self._rows = np.where(unknown, 1.0, KNOWN_ROW)
        self._stats: tuple[np.ndarray, np.ndarray] | None = None  # R's diagonal and the states' variances over the window
        self._steps = np.empty(0)  # the last STEPS sample intervals: their median is the gain's h
        self.refreshes = 0
        self.q_scale = 1.0  # the process noise's factor on its reference, set by the innovations (NIS_BAND)
        self._nis = [0.0, 0]  # the normalized innovations squared since the last refresh: sum, count

    # -- the stream -------------------------------------------------------------
    def feed(self, t, y, u, theta, x_hat) -> tuple[np.ndarray, np.ndarray]:
        """A block of the stream: t (N,), y (N, p), u (N, inputs), the observer's theta (N, q)
        and x^ (N, n) of the same samples. Returns x_(k|k) (N, n) and its standard deviations
        (those of the very first sample NaN: its unmeasured states are the observer's guess)."""
        mdl = self.model
        t = np.asarray(t, dtype=float)
        N = len(t)
        y = np.asarray(y, dtype=float).reshape(N, mdl.p)
        u = mdl.with_one(np.asarray(u, dtype=float), record=True).reshape(N, mdl.m)
        theta = np.asarray(theta, dtype=float).reshape(N, mdl.q)
        x_hat = np.asarray(x_hat, dtype=float).reshape(N, mdl.n)
        xs, sds = np.empty((N, mdl.n)), np.empty((N, mdl.n))
        k = 0
        while k < N:
            g = self.samples
            if self.x is None:  # the first sample
                self._remember(y[k : k + 1], x_hat[k : k + 1])
                self.x = np.concatenate([y[k], x_hat[k, mdl.p :]])
                self.P = np.diag(np.full(mdl.n, np.nan))  # unknown: the first refresh sets the steady covariance
                self._finish(t[k], u[k], xs, sds, k)
                k += 1
                continue
            end = min(N, k + _next_refresh_point(g) - g)
            steps = np.diff(np.concatenate([[self._last[0]], t[k:end]]))
            if self._gain is None or _refresh_point(g):  # h: the median of the last intervals up to this sample's
                self._refresh(theta[k], float(np.median(np.concatenate([self._steps, steps[:1]])[-STEPS:])))
            self._steps = np.concatenate([self._steps, steps])[-STEPS:]
            self._run(t[k:end], y[k:end], u[k:end], xs, sds, k)
            self._remember(y[k:end], x_hat[k:end])
            k = end
        return xs, sds

    def _finish(self, t, u, xs, sds, k) -> None:
        self._last = (float(t), np.array(u, dtype=float))
        xs[k] = self.x
        sds[k] = np.sqrt(np.maximum(np.diag(self.P), 0.0))
        self.samples += 1

    def _remember(self, y, x_hat) -> None:
        p = self.model.p
        self._window = np.vstack([self._window, np.column_stack([y, x_hat[:, p:]])])[-NOISE_WINDOW:]

    def _run(self, t, y, u, xs, sds, k0) -> None:
        """Samples between two refresh points: the steady step where the interval is usual, a
        covariance step of its own where it is not."""
        G = self._gain
        lo, hi = STEP_RANGE[0] * G.h, STEP_RANGE[1] * G.h
        steps = np.diff(np.concatenate([[self._last[0]], t]))
        odd = np.flatnonzero((steps < lo) | (steps > hi))  # the intervals that get a covariance step
        a = 0
        for j in list(odd) + [len(t)]:
            if j > a:  # a run of usual intervals
                self._steady(t[a:j], y[a:j], u[a:j], steps[a:j], xs[k0 + a : k0 + j])
                sds[k0 + a : k0 + j] = np.sqrt(np.maximum(np.diag(G.P), 0.0))
                self.P = G.P
                self._last = (float(t[j - 1]), np.array(u[j - 1], dtype=float))
                self.samples += j - a
            if j < len(t):
                self._covariance_step(t[j], y[j], u[j], steps[j])
                self._finish(t[j], u[j], xs, sds, k0 + j)
            a = j + 1

    def _steady(self, t, y, u, steps, out) -> None:
        """x_(k|k) over a run of usual intervals with the steady gain (C recursion or the loop)."""
        G = self._gain
        p = self.model.p
        up = np.vstack([self._last[1][None, :], u])
        uniform = bool(np.all(np.abs(steps - G.h) <= 1e-9 * G.h))
        if uniform:
            F, G0, G1 = G.F, G.G0, G.G1
            # einsum, not BLAS, for these tall products: BLAS woke its threads for them, which then
            # competed with the stream's own work (user time twice the wall time on 2 cores)
            w = np.einsum("kj,ij->ki", up[:-1], G0)
            if self.hold == "linear":
                w += np.einsum("kj,ij->ki", np.diff(up, axis=0), G1)
        else:  # jitter: each interval its own discretization, the steady gain
            Fs, G0s, G1s = discretize(G.A, self._B, steps)
            w = np.einsum("kij,kj->ki", G0s, up[:-1])
            if self.hold == "linear":
                w += np.einsum("kij,kj->ki", G1s, np.diff(up, axis=0))
        IKC = np.eye(len(self.x))
        IKC[:, :p] -= G.K
        if uniform and self.backend == "c":
            drive = np.einsum("kj,ij->ki", w, IKC) + np.einsum("kj,ij->ki", y, G.K)
            out[:] = recursion(G.M, drive, self.x)[1:]
            before = np.vstack([self.x[None, :], out[:-1]])
            nu = y - np.einsum("kj,ij->ki", before, F[:p]) - w[:, :p]  # the innovations y_k - C x_(k|k-1)
        else:
            x = self.x
            nu = np.empty_like(y)
            for j in range(len(t)):
                Fj = F if uniform else Fs[j]
                x_pred = Fj @ x + w[j]
                nu[j] = y[j] - x_pred[:p]
                x = x_pred + G.K @ nu[j]
                out[j] = x
        self.x = out[-1].copy()
        self._nis[0] += float(np.einsum("ki,ij,kj->", nu, G.S_inv, nu))
        self._nis[1] += len(t)

    def _covariance_step(self, t, y, u, dt) -> None:
        """One interval far from the gain's h (a gap): its own F, w and Q_d, and the covariance."""
        from .kalman import process_noise

        G = self._gain
        p = self.model.p
        F, G0, G1 = discretize(G.A, self._B, dt)
        w = G0 @ self._last[1] + (G1 @ (u - self._last[1]) if self.hold == "linear" else 0.0)
        P = self.P if np.all(np.isfinite(self.P)) else G.P
        x_pred = F @ self.x + w
        P_pred = F @ P @ F.T + process_noise(G.A, G.Qc, dt)
        S = P_pred[:p, :p] + G.R
        K = np.linalg.solve(S, P_pred[:p, :]).T
        nu = y - x_pred[:p]
        self._nis[0] += float(nu @ np.linalg.solve(S, nu))
        self._nis[1] += 1
        self.x = x_pred + K @ nu
        P = P_pred - K @ P_pred[:p, :]
        self.P = 0.5 * (P + P.T)

    # -- the model and the gain ----------------------------------------------------
    def _refresh(self, theta, h) -> None:
        """The model of theta and the gain for the interval h, unless neither moved."""
        from .auto import noise_estimate
        from .kalman import process_noise, steady_prediction_covariance

        mdl = self.model
        n, p = mdl.n, mdl.p
        old = self._gain
        if old is not None and abs(h - old.h) <= 1e-9 * old.h:
            h = old.h
        if self._stats is None or self.samples % NOISE_EVERY == 0 or self.samples < NOISE_EVERY:
            var = np.var(np.ascontiguousarray(self._window.T), axis=1) if len(self._window) > 1 else np.ones(n)
            floor = (1e-6 * np.maximum(np.sqrt(var[:p]), 1e-150)) ** 2
            self._stats = (np.maximum(noise_estimate(self._window[:, :p]) ** 2, floor), np.maximum(var, 1e-300))
        R = self._R if self._R is not None else np.diag(self._stats[0])
        var_x = self._stats[1]
        if self._Qc is None and self._nis[1] >= NIS_SAMPLES:  # the innovations' size sets the process noise
            ratio = self._nis[0] / self._nis[1] / p
            if not NIS_BAND[0] <= ratio <= NIS_BAND[1]:
                self.q_scale = float(np.clip(self.q_scale * np.clip(ratio, 0.1, 10.0), *Q_SCALE_RANGE))
        self._nis = [0.0, 0]
        Qc = self._Qc if self._Qc is not None else np.diag(self.q_scale * PROCESS_SHARE**2 * var_x * self._rows / h)
        if old is not None and old.h == h:
            scale = max(float(np.max(np.abs(old.theta))), 1e-300)
            same_theta = float(np.max(np.abs(theta - old.theta))) <= MOVED * scale
            same_noise = np.all(np.abs(np.diag(R) - np.diag(old.R)) <= NOISE_MOVED * np.diag(old.R)) and \
                np.all(np.abs(np.diag(Qc) - np.diag(old.Qc)) <= NOISE_MOVED * np.diag(old.Qc))
            if same_theta and same_noise:
                return
        A, B = mdl.matrices_of(theta)
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
            if old is None:
                raise ValueError("the observer's first estimate is not finite")
            return
        F, G0, G1 = discretize(A, B, h)
        Pp = steady_prediction_covariance(F, process_noise(A, Qc, h), R)
        if Pp is None:  # no steady gain for this model (not detectable): keep the last one
            if old is not None:
                return
            Pp = np.diag(np.concatenate([np.diag(R), var_x[p:]]))
        S = Pp[:p, :p] + R
        K = np.linalg.solve(S, Pp[:p, :]).T
        P = Pp - K @ Pp[:p, :]
        IKC = np.eye(n)
        IKC[:, :p] -= K
        self._B = B
        self._gain = _Gain(np.array(theta, dtype=float), h, A, F, G0, G1, K, 0.5 * (P + P.T), Qc, R, IKC @ F, np.linalg.inv(S))
        self.refreshes += 1
        if self.P is not None and not np.all(np.isfinite(self.P)):
            self.P = self._gain.P


def _refresh_point(g: int) -> bool:
    """Samples at which the model and the gain are refreshed: 1, 2, 4, ... up to GAIN_EVERY
    (the noise estimate grows with the first samples), then every GAIN_EVERY."""
    return g % GAIN_EVERY == 0 or (g < GAIN_EVERY and g & (g - 1) == 0)


def _next_refresh_point(g: int) -> int:
    if g < GAIN_EVERY:
        return 1 << g.bit_length()
    return (g // GAIN_EVERY + 1) * GAIN_EVERY


__all__ = ["GAIN_EVERY", "MOVED", "NOISE_WINDOW", "OnlineStates", "PROCESS_SHARE"]
