"""The online baselines, sample by sample with their state carried from block to block: the
same code runs a stream (``adaptid stream --method rls|ukf``, apps/stream.py) and a whole
record (identify/baselines.py), and a record cut anywhere gives the same estimates.

``rls``  recursive least squares with exponential forgetting per row of [A B], on the
         continuous-time equation error of a causal state-variable filter
         H(s) = w^2 / (s^2 + 2 z w s + w^2) applied to x and u (its state gives d/dt H x
         without differencing).
``ukf``  an unscented Kalman filter on the augmented state [x; theta] (theta a random walk),
         the state equation integrated between samples with RK4 (u linear), the first p
         states measured.

Each starts from a window of samples (``start``; a stream's first STARTUP_SAMPLES, a record's
whole length), which gives what the options leave out:
- RLS: the filter's bandwidth (3 x the input band), the initial covariance (wide: 1e4 / the
  filtered regressor's size squared per column);
- UKF: the measurement noise (second differences), the prior on theta (centred on the initial
  values, spread by twice the size per row of an equation-error least-squares estimate), the
  state's spread.

A gap between samples longer than ``h_max`` (RLS: 2.78 / w, the filter's own RK4 bound; UKF:
the RK4 bound of the fastest mode of its prior's or the least-squares model) is not
integrated across: the filters start afresh at the sample after it (``hold``), the
parameter estimates and their covariances kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import AdaptidError, ConfigError, DivergenceError
from ..inputs.config import Config, check_method_options
from ..model.structure import ModelStructure
from .startup import MIN_STARTUP
from .equation_error import Discretized, UnmeasuredStates, checked_options, input_band, least_squares, noise_std, rows_of

RK4_BOUND = 2.78  # |h lambda| of the RK4 stability boundary on the negative real axis
MIN_FORGETTING = 0.9  # rls.forgetting at least this (a memory of ten samples)


@dataclass(frozen=True)
class RLSOptions:
    """[rls]: ``forgetting`` in [0.9, 1] (a memory of at least 10 samples); ``filter_hz`` in
    [1e-9, 1e9] Hz and at least 1 / the record's length; ``damping`` in [0.1, 10]."""

    forgetting: float = 0.9995  # lambda per sample
    filter_hz: float | None = None  # state-variable filter bandwidth; None: 3 x the input band
    damping: float = 0.9

    def __post_init__(self) -> None:
        checked_options("rls", self)


@dataclass(frozen=True)
class UKFOptions:
    """[ukf]: ``measurement_noise`` > 0; ``parameter_noise`` and ``state_noise`` in [0, 1];
    ``alpha`` in [1e-4, 1]; ``beta`` in [0, 10]; ``kappa`` in [min(0, 3 - L), 100] with L = n + q
    the dimension of the augmented state (checked against L when the filter starts)."""

    measurement_noise: float | None = None  # std of v; None: estimated from the data
    parameter_noise: float = 1e-6  # std of the theta random walk per sqrt(s), relative to the prior std
    state_noise: float = 1e-3  # std of the state process noise per sqrt(s), relative to the signal std
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0

    def __post_init__(self) -> None:
        checked_options("ukf", self)


def _typical_step(t: np.ndarray) -> float:
    d = np.diff(np.asarray(t, dtype=float))
    d = d[np.isfinite(d) & (d > 0)]
    return float(np.median(d)) if len(d) else 0.0


# ---------------------------------------------------------------------------
# recursive least squares on a state-variable filter


class StateVariableFilter:
    """Causal H(s) = wn^2/(s^2 + 2 zeta wn s + wn^2) on each of ``channels`` columns, exact for
    v linear between samples, started at steady state on the first sample (and after a
    ``restart``): returns (H v, d/dt H v) at each sample."""

    def __init__(self, wn: float, zeta: float, channels: int) -> None:
        F = np.array([[0.0, 1.0], [-wn * wn, -2 * zeta * wn]])
        self._system = Discretized(F, np.array([[0.0], [wn * wn]]))
        self.z = np.zeros((2, channels))
        self._last: tuple[float, np.ndarray] | None = None

    def restart(self) -> None:
        self._last = None

    def run(self, t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        N, c = v.shape
        out = np.empty((N, c))
        dout = np.empty((N, c))
        z = self.z
        for k in range(N):
            if self._last is None:
                z = np.zeros((2, c))
                z[0] = v[k]  # steady state
            else:
                Phi, G1, G2 = self._system.at(t[k] - self._last[0])
                z = Phi @ z + G1 @ self._last[1][None, :] + G2 @ (v[k] - self._last[1])[None, :]
            out[k], dout[k] = z[0], z[1]
            self._last = (float(t[k]), v[k].copy())
        self.z = z
        return out, dout

    def get_state(self) -> tuple:
        return (self.z.copy(), self._last)

    def set_state(self, state: tuple) -> None:
        self.z, self._last = state[0].copy(), state[1]


class RLSTracker:
    """Exponentially weighted RLS per row of [A B] over its unknown entries (module docstring),
    fed block by block."""

    method = "rls"

    def __init__(self, mdl: ModelStructure, opts: RLSOptions, filter_hz: float, scale: np.ndarray, carried=None) -> None:
        self.mdl, self.opts, self.filter_hz = mdl, opts, float(filter_hz)
        wn = 2 * np.pi * self.filter_hz
        self.h_max = RK4_BOUND / wn
        self._states = UnmeasuredStates(mdl)
        self._svf = StateVariableFilter(wn, opts.damping, mdl.n + mdl.m)
        self._rows = list(rows_of(mdl))
        self._knowns = [np.setdiff1d(np.arange(mdl.n + mdl.m), cols) for _, _, cols in self._rows]
        self._Theta = np.hstack([mdl.A, mdl.B])
        if carried is None:
            self._th = mdl.theta_of(mdl.A, mdl.B)
            self._Ps = [np.diag(1e4 / scale[cols] ** 2) for _, _, cols in self._rows]
        else:
            self._th, self._Ps = carried[0].copy(), [P.copy() for P in carried[1]]
        self._x = np.zeros(mdl.n)

    @classmethod
    def start(cls, mdl: ModelStructure, opts: RLSOptions, t, y, u, carried=None) -> "RLSTracker":
        """The tracker that the window (t, y, u) chooses for what ``opts`` leave out; ``carried``
        (theta, the rows' P) from a record before, instead of the initial values and a wide P."""
        span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
        if opts.filter_hz is not None and span > 0 and opts.filter_hz * span < 1.0:
            raise ConfigError(
                f"rls.filter_hz = {opts.filter_hz:g} Hz is below 1 / the record's length ({1.0 / span:.3g} Hz for {span:.6g} s): "
                "the state-variable filter would leave little more than the record's mean"
            )
        fhz = opts.filter_hz if opts.filter_hz is not None else 3.0 * input_band(t, u)
        scale = np.ones(mdl.n + mdl.m)
        if carried is None:  # the window's filtered regressor, for the wide initial P
            probe = cls(mdl, opts, fhz, scale)
            phi, _ = probe._regressor(t, y, u)
            scale = np.maximum(np.abs(phi).max(axis=0), 1e-12)
        tracker = cls(mdl, opts, fhz, scale, carried)
        tracker.h_max = max(tracker.h_max, 1.5 * _typical_step(t))
        return tracker

    def _regressor(self, t, y, u) -> tuple[np.ndarray, np.ndarray]:
        x = self._states.run(t, y, u)
        return self._svf.run(t, np.hstack([x, u]))

    @property
    def theta(self) -> np.ndarray:
        """Current unknown entries (absolute values, in model.parameter_names() order)."""
        return self._th.copy()

    @property
    def x_hat(self) -> np.ndarray:
        """Current state estimate (n,) of the tracker."""
        return self._x.copy()

    @property
    def carried(self) -> tuple:
        """(theta, the rows' P): what a following record starts from."""
        return self._th.copy(), [P.copy() for P in self._Ps]

    def feed(self, t, y, u) -> tuple[np.ndarray, np.ndarray]:
        """The block's (H x (N, n), theta (N, q)); DivergenceError (with what came before) when the
        covariance grows without bound."""
        t = np.asarray(t, dtype=float)
        u = np.asarray(self.mdl.with_one(np.asarray(u, dtype=float), record=True), dtype=float)
        phi, dphi = self._regressor(t, np.asarray(y, dtype=float), u)
        n, lam = self.mdl.n, self.opts.forgetting
        theta = np.empty((len(t), self.mdl.q))
        th, Ps, Theta = self._th, self._Ps, self._Theta
        with np.errstate(all="ignore"):  # a covariance that grows without bound is caught below
            for k in range(len(t)):
                for (i, ks, cols), P, known in zip(self._rows, Ps, self._knowns):
                    f = phi[k, cols]
                    z = dphi[k, i] - phi[k, known] @ Theta[i, known]
                    Pf = P @ f
                    g = Pf / (lam + f @ Pf)
                    th[ks] += g * (z - f @ th[ks])
                    P -= np.outer(g, Pf)
                    P /= lam
                theta[k] = th
                if not (np.all(np.isfinite(th)) and all(np.all(np.isfinite(P)) for P in Ps)):
                    raise DivergenceError(
                        f"RLS diverged at t = {t[k]:.6g} s: its covariance grew without bound, as forgetting does where the "
                        f"record does not excite the regressors (rls.forgetting = {lam:g}; raise it toward 1)",
                        k, float(t[k]), partial=(phi[:k, :n], theta[:k]),
                    )
        if len(t):
            self._x = phi[-1, :n].copy()
        return phi[:, :n], theta

    def hold(self, t: float, y, u) -> None:
        """After a gap: the filters start afresh at this sample (theta and P kept)."""
        self._states.restart()
        self._svf.restart()
        u = np.asarray(self.mdl.with_one(np.asarray(u, dtype=float)), dtype=float)
        self._regressor(np.array([t]), np.atleast_2d(np.asarray(y, dtype=float)), np.atleast_2d(u))
        self._x = self._svf.z[0, : self.mdl.n].copy()

    def get_state(self) -> tuple:
        """A copy of everything the tracker needs to resume exactly here."""
        return (self._th.copy(), [P.copy() for P in self._Ps], self._x.copy(), self._states.get_state(), self._svf.get_state())

    def set_state(self, state: tuple) -> None:
        """Resume from a state of :meth:`get_state`."""
        th, Ps, x, st, svf = state
        self._th, self._Ps, self._x = th.copy(), [P.copy() for P in Ps], x.copy()
        self._states.set_state(st)
        self._svf.set_state(svf)


# ---------------------------------------------------------------------------
# unscented Kalman filter on [x; theta]


class AugmentedUKF:
    """Joint state and parameter UKF (module docstring), vectorised over sigma points."""

    def __init__(self, mdl: ModelStructure, opts: UKFOptions, x0, P0, Qc, R) -> None:
        self.mdl = mdl
        n, q = mdl.n, mdl.q
        self.L = L = n + q
        a, b, kap = opts.alpha, opts.beta, opts.kappa
        check_method_options("ukf", {"kappa": kap}, L)
        spread = a * a * (L + kap)  # = L + lambda, computed without the cancellation of lambda + L
        lam = spread - L
        self.c = np.sqrt(spread)
        self.Wm = np.full(2 * L + 1, 0.5 / spread)
        self.Wc = self.Wm.copy()
        self.Wm[0] = lam / spread
        self.Wc[0] = lam / spread + (1 - a * a + b)
        self.z = np.asarray(x0, dtype=float).copy()
        self.P = np.asarray(P0, dtype=float).copy()
        self.Qc = Qc  # continuous-time process noise intensity (diagonal, L)
        self.R = R
        self.flat = mdl.rows * (n + mdl.m) + mdl.cols
        self.Theta0 = np.hstack([mdl.A, mdl.B]).ravel()

    def _sigma(self) -> np.ndarray:
        P = 0.5 * (self.P + self.P.T)
        try:
            S = np.linalg.cholesky(P)
        except np.linalg.LinAlgError:
            w, V = np.linalg.eigh(P)
            S = V * np.sqrt(np.maximum(w, 1e-300))
        D = self.c * S.T
        return np.vstack([self.z, self.z + D, self.z - D])

    def _f(self, X, u):
        """x' for each sigma point (S, L) with u (m,)."""
        n, m = self.mdl.n, self.mdl.m
        S = X.shape[0]
        Th = np.broadcast_to(self.Theta0, (S, self.Theta0.size)).copy()
        Th[:, self.flat] = X[:, n:]
        Th = Th.reshape(S, n, n + m)
        return np.einsum("sij,sj->si", Th[:, :, :n], X[:, :n]) + Th[:, :, n:] @ u

    def predict(self, h: float, ua, ub) -> None:
        n = self.mdl.n
        X = self._sigma()
        um = 0.5 * (ua + ub)

        def rk(Xs):
            x = Xs[:, :n]
            k1 = self._f(Xs, ua)
            k2 = self._f(np.hstack([x + 0.5 * h * k1, Xs[:, n:]]), um)
            k3 = self._f(np.hstack([x + 0.5 * h * k2, Xs[:, n:]]), um)
            k4 = self._f(np.hstack([x + h * k3, Xs[:, n:]]), ub)
            out = Xs.copy()
            out[:, :n] = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            return out

        Y = rk(X)
        self.z = self.Wm @ Y
        d = Y - self.z
        self.P = (self.Wc[:, None] * d).T @ d + np.diag(self.Qc * h)

    def update(self, y) -> None:
        p = self.mdl.p
        X = self._sigma()
        Z = X[:, :p]
        zm = self.Wm @ Z
        dz = Z - zm
        dx = X - self.z
        S = (self.Wc[:, None] * dz).T @ dz + self.R
        C = (self.Wc[:, None] * dx).T @ dz
        K = np.linalg.solve(S, C.T).T
        self.z = self.z + K @ (y - zm)
        self.P = self.P - K @ S @ K.T


class UKFTracker:
    """The augmented UKF (module docstring) fed block by block; the state starts at [y; 0] on
    the first sample and after a gap (``hold``), the parameters' mean and covariance carried."""

    method = "ukf"

    def __init__(self, mdl: ModelStructure, opts: UKFOptions, sig_v, sx_all, th0, sd_th, ls, carried=None, h_max=np.inf) -> None:
        n, p = mdl.n, mdl.p
        self.mdl, self.opts, self.h_max = mdl, opts, float(h_max)
        self.measurement_noise = np.asarray(sig_v, dtype=float)
        P0 = np.diag(np.concatenate([np.concatenate([sig_v, sx_all[p:]]) ** 2, sd_th**2]))
        if carried is not None:
            th0 = carried[0]
            P0[n:, n:] = carried[1]
        self._th0, self._ls = np.asarray(th0, dtype=float), ls
        self._P0x = P0[:n, :n].copy()
        Qc = np.concatenate([(opts.state_noise * sx_all) ** 2, (opts.parameter_noise * sd_th) ** 2])
        self.ukf = AugmentedUKF(mdl, opts, np.concatenate([np.zeros(n), th0]), P0, Qc, np.diag(sig_v**2))
        self._last: tuple[float, np.ndarray] | None = None  # (t, u) of the last sample

    @classmethod
    def start(cls, mdl: ModelStructure, opts: UKFOptions, t, y, u, carried=None) -> "UKFTracker":
        """The tracker that the window (t, y, u) chooses for what ``opts`` leave out; ``carried``
        (mean, covariance of theta) from a record before, instead of the prior."""
        n, p, q = mdl.n, mdl.p, mdl.q
        sig_v = noise_std(y) if opts.measurement_noise is None else np.full(p, float(opts.measurement_noise))
        sig_v = np.maximum(sig_v, 1e-6 * np.maximum(np.abs(y).max(axis=0), 1e-12))
        sx = np.maximum(np.std(y, axis=0), 1e-12)
        sx_all = np.concatenate([sx, np.full(n - p, sx.max())])
        th0 = mdl.theta_of(mdl.A, mdl.B)
        try:
            ls = least_squares(mdl, t, y, u).theta[0]
        except (AdaptidError, np.linalg.LinAlgError):
            ls = th0
        sd_th = np.empty(q)
        for _, ks, _ in rows_of(mdl):
            sd_th[ks] = 2.0 * max(np.abs(ls[ks]).max(), np.abs(th0[ks]).max(), 1e-3)
        fastest = max((float(np.abs(np.linalg.eigvals(mdl.matrices_of(th)[0])).max()) for th in (th0, ls)
                       if np.all(np.isfinite(th))), default=0.0)
        h_max = max(RK4_BOUND / fastest if fastest > 0 else np.inf, 1.5 * _typical_step(t))
        return cls(mdl, opts, sig_v, sx_all, th0, sd_th, ls, carried, h_max)

    @property
    def theta(self) -> np.ndarray:
        """Current unknown entries (absolute values, in model.parameter_names() order)."""
        return self.ukf.z[self.mdl.n :].copy()

    @property
    def x_hat(self) -> np.ndarray:
        """Current state estimate (n,) of the augmented filter."""
        return self.ukf.z[: self.mdl.n].copy()

    @property
    def carried(self) -> tuple:
        """(mean, covariance) of theta: what a following record starts from."""
        n = self.mdl.n
        return self.ukf.z[n:].copy(), self.ukf.P[n:, n:].copy()

    def _afresh(self, y) -> None:
        n, p = self.mdl.n, self.mdl.p
        f = self.ukf
        f.z[:p], f.z[p:n] = y, 0.0
        f.P[:n, :] = 0.0
        f.P[:, :n] = 0.0
        f.P[:n, :n] = self._P0x

    def feed(self, t, y, u) -> tuple[np.ndarray, np.ndarray]:
        """The block's (x (N, n), theta (N, q)); DivergenceError (with what came before) when the
        filter's numbers stop being finite."""
        t = np.asarray(t, dtype=float)
        y = np.asarray(y, dtype=float)
        u = np.asarray(self.mdl.with_one(np.asarray(u, dtype=float), record=True), dtype=float)
        n, N = self.mdl.n, len(t)
        xs, ths = np.empty((N, n)), np.empty((N, self.mdl.q))
        f = self.ukf
        k = 0
        try:
            with np.errstate(all="ignore"):
                for k in range(N):
                    if self._last is None:
                        self._afresh(y[k])
                    else:
                        f.predict(float(t[k] - self._last[0]), self._last[1], u[k])
                    f.update(y[k])
                    self._last = (float(t[k]), u[k].copy())
                    xs[k], ths[k] = f.z[:n], f.z[n:]
                    if not (np.all(np.isfinite(f.z)) and np.all(np.isfinite(f.P))):
                        raise np.linalg.LinAlgError("not finite")
        except np.linalg.LinAlgError:  # non-finite, or a covariance no factorisation takes
            raise DivergenceError(f"the UKF diverged at t = {t[k]:g} s: {self._cause()}", k, float(t[k]),
                                  partial=(xs[:k], ths[:k])) from None
        return xs, ths

    def hold(self, t: float, y, u) -> None:
        """After a gap: the state starts afresh at this sample (theta's mean and covariance kept)."""
        self._last = None
        self.feed(np.array([t]), np.atleast_2d(np.asarray(y, dtype=float)), np.atleast_2d(self.mdl.with_one(np.asarray(u, dtype=float))))

    def _cause(self) -> str:
        """The likely cause of a divergence, for its message."""
        th0, ls = self._th0, self._ls
        big = float(np.abs(th0).max()) if th0.size else 0.0
        ref = float(np.abs(ls).max()) if ls.size and np.all(np.isfinite(ls)) else 0.0
        if big > 1e3 * max(ref, 1.0):
            return (f"its prior is centred on the initial values in [model] A and B, up to {big:.3g}, far from the "
                    f"least-squares estimate (up to {ref:.3g}); give initial values nearer the system's")
        return "lower ukf.parameter_noise or ukf.state_noise, or give ukf.measurement_noise (the std of the noise in y)"

    def get_state(self) -> tuple:
        """A copy of everything the tracker needs to resume exactly here."""
        return (self.ukf.z.copy(), self.ukf.P.copy(), self._last)

    def set_state(self, state: tuple) -> None:
        """Resume from a state of :meth:`get_state`."""
        self.ukf.z, self.ukf.P, self._last = state[0].copy(), state[1].copy(), state[2]


# ---------------------------------------------------------------------------
# a stream's tracker from its start-up window


TRACKERS = ("rls", "ukf")


def choose_tracker(config: Config, method: str, t, y, u) -> tuple["RLSTracker | UKFTracker", dict]:
    """The ``method`` ("rls" or "ukf") tracker for a stream, chosen from its start-up window
    (t, y, u), and what was picked. The [rls] or [ukf] table's options apply; RLS's forgetting,
    when not given, follows observer.memory_s (lambda = 1 - h / memory_s, at least 0.9) and
    else keeps its default."""
    if method not in TRACKERS:
        raise ConfigError(f"the tracker must be one of {', '.join(TRACKERS)}; got {method!r}")
    mdl = config.model
    given = dict(config.method_options.get(method, {}))
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    if len(t) < MIN_STARTUP:
        raise ConfigError(f"{config.source}: the stream ended after {len(t)} samples; starting {method} from the data needs {MIN_STARTUP} at least")
    u = np.asarray(mdl.with_one(np.asarray(u, dtype=float), record=True), dtype=float).reshape(len(t), -1)
    h = _typical_step(t)
    if method == "rls":
        if "forgetting" not in given and config.observer.memory_s is not None and h > 0:
            given["forgetting"] = max(1.0 - h / float(config.observer.memory_s), MIN_FORGETTING)
        opts = RLSOptions(**given)
        tracker = RLSTracker.start(mdl, opts, t, y, u)
        picked = {"method": "rls", "forgetting": opts.forgetting, "filter_hz": tracker.filter_hz}
        if h > 0:
            picked["memory_s"] = h / max(1.0 - opts.forgetting, 1e-300)
        return tracker, picked
    opts = UKFOptions(**given)
    tracker = UKFTracker.start(mdl, opts, t, y, u)
    picked = {"method": "ukf", "measurement_noise": tracker.measurement_noise.tolist(),
              "parameter_noise": opts.parameter_noise, "state_noise": opts.state_noise}
    if config.observer.memory_s is not None:
        picked["memory_s"] = float(config.observer.memory_s)  # for the change test only: the UKF has no memory knob
    return tracker, picked


def describe_tracker(picked: dict) -> str:
    """What choose_tracker picked, in one line (``adaptid stream --method`` prints it)."""
    if picked["method"] == "rls":
        memory = f" (memory {picked['memory_s']:.4g} s)" if "memory_s" in picked else ""
        return f"rls: forgetting = {picked['forgetting']:.6g}{memory}; state-variable filter {picked['filter_hz']:.3g} Hz"
    noise = ", ".join(f"{v:.3g}" for v in picked["measurement_noise"])
    return (f"ukf: measurement noise std = [{noise}]; parameter_noise = {picked['parameter_noise']:.3g}; "
            f"state_noise = {picked['state_noise']:.3g}")


__all__ = ["AugmentedUKF", "RLSOptions", "RLSTracker", "StateVariableFilter", "TRACKERS", "UKFOptions", "UKFTracker",
           "choose_tracker", "describe_tracker"]
