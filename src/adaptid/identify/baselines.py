"""The methods users would pick instead of the adaptive observer, on the same data.

All three respect the grey-box masks (only the unknown entries are estimated,
the known ones are held) and return the same trajectory type as the observer
(:class:`~adaptid.observer.spec.ObserverResult`), so that fit, output and benchmark
treat every method alike.

``ls``   equation-error least squares: the states smoothed and differentiated
         by a Savitzky-Golay filter (u smoothed by the same filter, so the
         filtered signals keep x' = A x + B u), one regression per row of
         [A B] over the unknown entries. Batch.
``rls``  recursive least squares with exponential forgetting, on the
         continuous-time equation error of a causal state-variable filter
         H(s) = w^2 / (s^2 + 2 z w s + w^2) applied to x and u (its state gives
         d/dt H x without differencing). Streaming.
``ukf``  an unscented Kalman filter on the augmented state [x; theta]
         (theta a random walk), the state equation integrated between samples
         with RK4 (u linear), the first p states measured. Streaming.

For p < n the unmeasured states (rows without unknowns, Assumption 3.1) are
reconstructed for ls and rls from their known dynamics
x2' = A3 x1 + A4 x2 + B2 u, started at zero: the same open-loop part the
observer runs (it needs A4 Hurwitz, like Fact 3.12).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..observer.spec import ObserverResult
from ..errors import ConfigError, DataError
from ..inputs.config import check_method_options
from ..model.structure import ModelStructure

METHODS = ("adaptive", "ls", "rls", "ukf")


# Every option has a valid range (inputs/config.py METHOD_OPTION_RANGES, the one place they are
# defined), checked when the [ls], [rls] or [ukf] table is parsed and when an options object is made.


def _checked(method: str, opts) -> None:
    check_method_options(method, {k: v for k, v in vars(opts).items() if v is not None})


@dataclass(frozen=True)
class LSOptions:
    """[ls]: ``window`` an odd integer >= 3 and > ``order`` (at most the record's length);
    ``order`` an integer in [1, 10]."""

    window: int | None = None  # Savitzky-Golay window (samples, odd); None: about 1/(2 f_band)
    order: int = 3

    def __post_init__(self) -> None:
        _checked("ls", self)


@dataclass(frozen=True)
class RLSOptions:
    """[rls]: ``forgetting`` in [0.9, 1] (a memory of at least 10 samples); ``filter_hz`` in
    [1e-9, 1e9] Hz and at least 1 / the record's length; ``damping`` in [0.1, 10]."""

    forgetting: float = 0.9995  # lambda per sample
    filter_hz: float | None = None  # state-variable filter bandwidth; None: 3 x the input band
    damping: float = 0.9

    def __post_init__(self) -> None:
        _checked("rls", self)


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
        _checked("ukf", self)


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


def reconstruct_states(mdl: ModelStructure, t: np.ndarray, y: np.ndarray, u: np.ndarray) -> np.ndarray:
    """x (N, n): the measured first p states, and the others from their known
    dynamics x2' = A4 x2 + A3 y + B2 u from x2(0) = 0, exact for y and u linear
    between samples (first-order hold)."""
    import scipy.linalg

    n, p = mdl.n, mdl.p
    if p == n:
        return y.copy()
    A3, A4, B2 = mdl.A[p:, :p], mdl.A[p:, p:], mdl.B[p:, :]
    if np.linalg.eigvals(A4).real.max() >= 0:
        raise ConfigError("the unmeasured states need a Hurwitz A_4 (the known block of A) to be reconstructed")
    v = np.hstack([y, u])
    Bv = np.hstack([A3, B2])
    k, r = n - p, v.shape[1]
    x2 = np.zeros((len(t), k))
    cache: dict[float, tuple] = {}
    for i in range(len(t) - 1):
        hk = float(f"{t[i + 1] - t[i]:.12g}")  # one matrix exponential per distinct step
        E = cache.get(hk)
        if E is None:
            M = np.zeros((k + 2 * r, k + 2 * r))
            M[:k, :k] = A4
            M[:k, k : k + r] = Bv
            M[k : k + r, k + r :] = np.eye(r) / hk
            X = scipy.linalg.expm(M * hk)
            E = cache[hk] = (X[:k, :k], X[:k, k : k + r], X[:k, k + r :])
        Phi, G1, G2 = E
        x2[i + 1] = Phi @ x2[i] + G1 @ v[i] + G2 @ (v[i + 1] - v[i])
    return np.hstack([y, x2])


def _rows(mdl: ModelStructure):
    """For each row i with unknowns: (i, indices into theta, columns of [A B])."""
    for i in np.unique(mdl.rows):
        ks = np.nonzero(mdl.rows == i)[0]
        yield int(i), ks, mdl.cols[ks]


def _trajectory(mdl: ModelStructure, t, x_hat, theta) -> ObserverResult:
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
    for i, ks, cols in _rows(mdl):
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
    return [_trajectory(mdl, t, xs, np.broadcast_to(theta, (len(t), mdl.q)).copy()) for (t, _, _), (xs, _, _) in zip(records, data)]


def _ls_regression(mdl: ModelStructure, t, y, u, opts: LSOptions):
    """(smoothed states on t (N, n), regressor [x; u] (K, n + m), derivative (K, n)) of one record,
    the edges of the smoothing window left out; a non-uniform record on a uniform grid."""
    import scipy.signal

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
    xs = scipy.signal.savgol_filter(x, w, opts.order, axis=0)
    dx = scipy.signal.savgol_filter(x, w, opts.order, deriv=1, delta=h, axis=0)
    us = scipy.signal.savgol_filter(u, w, opts.order, axis=0)
    edge = w // 2  # the polynomial fits at the ends are the least reliable
    sl = slice(edge, len(t) - edge) if len(t) > 4 * edge else slice(None)
    return xs, np.hstack([xs, us])[sl], dx[sl]


# ---------------------------------------------------------------------------
# recursive least squares on a state-variable filter


def _svf(t: np.ndarray, v: np.ndarray, wn: float, zeta: float) -> tuple[np.ndarray, np.ndarray]:
    """Causal H(s) = wn^2/(s^2 + 2 zeta wn s + wn^2) applied to each column of v,
    exact for v linear between samples: returns (H v, d/dt H v)."""
    import scipy.linalg

    F = np.array([[0.0, 1.0], [-wn * wn, -2 * zeta * wn]])
    G = np.array([0.0, wn * wn])
    N, c = v.shape
    out = np.empty((N, c))
    dout = np.empty((N, c))
    z = np.zeros((2, c))
    z[0] = v[0]  # start at steady state
    cache: dict[float, tuple] = {}
    for k in range(N):
        if k:
            hk = float(f"{t[k] - t[k - 1]:.12g}")
            E = cache.get(hk)
            if E is None:
                M = np.zeros((4, 4))
                M[:2, :2] = F
                M[:2, 2] = G
                M[2, 3] = 1.0 / hk
                X = scipy.linalg.expm(M * hk)
                E = cache[hk] = (X[:2, :2], X[:2, 2], X[:2, 3])
            Phi, G1, G2 = E
            z = Phi @ z + np.outer(G1, v[k - 1]) + np.outer(G2, v[k] - v[k - 1])
        out[k], dout[k] = z[0], z[1]
    return out, dout


def recursive_least_squares(mdl: ModelStructure, t, y, u, opts: RLSOptions = RLSOptions()) -> ObserverResult:
    """Exponentially weighted RLS per row, sample by sample (module docstring)."""
    return _rls(mdl, t, y, u, opts, None)[0]


def _rls(mdl: ModelStructure, t, y, u, opts: RLSOptions, carried):
    """RLS over one record from ``carried`` (theta, the rows' P) of the record before it, or from
    the initial values and a wide P when None; returns the trajectory and what it carries on."""
    span = float(t[-1] - t[0])
    if opts.filter_hz is not None and opts.filter_hz * span < 1.0:
        raise ConfigError(
            f"rls.filter_hz = {opts.filter_hz:g} Hz is below 1 / the record's length ({1.0 / span:.3g} Hz for {span:.6g} s): "
            "the state-variable filter would leave little more than the record's mean"
        )
    fhz = opts.filter_hz if opts.filter_hz is not None else 3.0 * input_band(t, u)
    wn = 2 * np.pi * fhz
    x = reconstruct_states(mdl, t, y, u)
    xf, dxf = _svf(t, x, wn, opts.damping)
    uf, _ = _svf(t, u, wn, opts.damping)
    phi = np.hstack([xf, uf])
    Theta = np.hstack([mdl.A, mdl.B])
    lam = opts.forgetting
    N = len(t)
    theta = np.empty((N, mdl.q))
    rows = list(_rows(mdl))
    if carried is None:
        th = mdl.theta_of(mdl.A, mdl.B)
        scale = np.maximum(np.abs(phi).max(axis=0), 1e-12)
        Ps = [np.diag(1e4 / scale[cols] ** 2) for _, _, cols in rows]
    else:
        th, Ps = carried[0].copy(), [P.copy() for P in carried[1]]
    knowns = [np.setdiff1d(np.arange(mdl.n + mdl.m), cols) for _, _, cols in rows]
    for k in range(N):
        for (i, ks, cols), P, known in zip(rows, Ps, knowns):
            f = phi[k, cols]
            z = dxf[k, i] - phi[k, known] @ Theta[i, known]
            Pf = P @ f
            g = Pf / (lam + f @ Pf)
            th[ks] += g * (z - f @ th[ks])
            P -= np.outer(g, Pf)
            P /= lam
        theta[k] = th
        if not (np.all(np.isfinite(th)) and all(np.all(np.isfinite(P)) for P in Ps)):
            raise DataError(
                f"RLS diverged at t = {t[k]:.6g} s: its covariance grew without bound, as forgetting does where the "
                f"record does not excite the regressors (rls.forgetting = {lam:g}; raise it toward 1)"
            )
    return _trajectory(mdl, t, xf, theta), (th.copy(), Ps)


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


def unscented_kalman(mdl: ModelStructure, t, y, u, opts: UKFOptions = UKFOptions()) -> ObserverResult:
    """Augmented-state UKF over the record (module docstring)."""
    return _ukf(mdl, t, y, u, opts, None)[0]


def _ukf(mdl: ModelStructure, t, y, u, opts: UKFOptions, carried):
    """The UKF over one record; its parameters' prior ``carried`` (mean, covariance) from the
    record before it, or when None centred on the initial values and spread by a quick LS
    estimate's size per row. The state starts at [y(0); 0] in every record."""
    n, p, q = mdl.n, mdl.p, mdl.q
    sig_v = noise_std(y) if opts.measurement_noise is None else np.full(p, float(opts.measurement_noise))
    sig_v = np.maximum(sig_v, 1e-6 * np.maximum(np.abs(y).max(axis=0), 1e-12))
    sx = np.maximum(np.std(y, axis=0), 1e-12)
    sx_all = np.concatenate([sx, np.full(n - p, sx.max())])
    th0 = mdl.theta_of(mdl.A, mdl.B)
    try:
        ls = least_squares(mdl, t, y, u).theta[0]
    except (ConfigError, DataError, np.linalg.LinAlgError):
        ls = th0
    sd_th = np.empty(q)
    for _, ks, _ in _rows(mdl):
        sd_th[ks] = 2.0 * max(np.abs(ls[ks]).max(), np.abs(th0[ks]).max(), 1e-3)
    P0 = np.diag(np.concatenate([np.concatenate([sig_v, sx_all[p:]]) ** 2, sd_th**2]))
    if carried is not None:
        th0 = carried[0]
        P0[n:, n:] = carried[1]
    x0 = np.concatenate([y[0], np.zeros(n - p), th0])
    Qc = np.concatenate([(opts.state_noise * sx_all) ** 2, (opts.parameter_noise * sd_th) ** 2])
    ukf = AugmentedUKF(mdl, opts, x0, P0, Qc, np.diag(sig_v**2))
    N = len(t)
    xs = np.empty((N, n))
    ths = np.empty((N, q))
    k = 0
    try:
        with np.errstate(all="ignore"):
            ukf.update(y[0])
            xs[0], ths[0] = ukf.z[:n], ukf.z[n:]
            for k in range(1, N):
                ukf.predict(float(t[k] - t[k - 1]), u[k - 1], u[k])
                ukf.update(y[k])
                xs[k], ths[k] = ukf.z[:n], ukf.z[n:]
                if not (np.all(np.isfinite(ukf.z)) and np.all(np.isfinite(ukf.P))):
                    raise np.linalg.LinAlgError("not finite")
    except np.linalg.LinAlgError:  # non-finite, or a covariance no factorisation takes
        raise DataError(f"the UKF diverged at t = {t[k]:g} s: {_ukf_cause(mdl, opts, th0, ls)}") from None
    return _trajectory(mdl, t, xs, ths), (ukf.z[n:].copy(), ukf.P[n:, n:].copy())


def _ukf_cause(mdl: ModelStructure, opts: UKFOptions, th0: np.ndarray, ls: np.ndarray) -> str:
    """The likely cause of a UKF divergence, for its message."""
    big = float(np.abs(th0).max()) if th0.size else 0.0
    ref = float(np.abs(ls).max()) if ls.size and np.all(np.isfinite(ls)) else 0.0
    if big > 1e3 * max(ref, 1.0):
        return (f"its prior is centred on the initial values in [model] A and B, up to {big:.3g}, far from the "
                f"least-squares estimate (up to {ref:.3g}); give initial values nearer the system's")
    return "lower ukf.parameter_noise or ukf.state_noise, or give ukf.measurement_noise (the std of the noise in y)"


def run_baseline_segments(method: str, mdl: ModelStructure, records: Sequence[tuple], options=None) -> list[ObserverResult]:
    """A baseline over several records (t, y, u) that share one model, one trajectory each: least
    squares stacks their regressions; RLS and the UKF run over them in order, each record
    starting where the one before left the estimate and its covariance (the state afresh)."""
    if method == "ls":
        return least_squares_segments(mdl, records, options or LSOptions())
    if method not in ("rls", "ukf"):
        raise ConfigError(f"method must be one of {', '.join(METHODS)}; got {method!r}")
    run = _rls if method == "rls" else _ukf
    opts = options or (RLSOptions() if method == "rls" else UKFOptions())
    out, carried = [], None
    for t, y, u in records:
        res, carried = run(mdl, t, y, u, opts, carried)
        out.append(res)
    return out


def run_baseline(method: str, mdl: ModelStructure, t, y, u, options=None) -> ObserverResult:
    """Dispatch to one of ls, rls, ukf."""
    if method == "ls":
        return least_squares(mdl, t, y, u, options or LSOptions())
    if method == "rls":
        return recursive_least_squares(mdl, t, y, u, options or RLSOptions())
    if method == "ukf":
        return unscented_kalman(mdl, t, y, u, options or UKFOptions())
    raise ConfigError(f"method must be one of {', '.join(METHODS)}; got {method!r}")
