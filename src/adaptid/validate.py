"""The identified model against the data: simulation, output error, fit %, residuals.

The model x' = A x + B u, y = C x (C = [I_p 0]) is simulated over a record
with u linear between samples (exact discretization of the first-order hold,
through the matrix exponential of an augmented system), from the initial
state that fits the record best in least squares. This is what MATLAB's
``compare`` does; the fit % of each output is

    fit = 100 (1 - ||y - y_sim|| / ||y - mean(y)||).

The passes of a fit are ranked by the same simulation (fit.py): the output
error of the simulated model is the criterion of maximum likelihood for white
measurement noise, which the observer's own error signal is not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GROWTH_LIMIT = 1e6  # a mode that grows by more than this over the record counts as unstable


@dataclass(frozen=True, eq=False)
class ModelSimulation:
    """The model simulated over a record: outputs (N, p), states (N, n), the initial state."""

    t: np.ndarray
    y: np.ndarray
    x: np.ndarray
    x0: np.ndarray
    stable: bool  # False: a mode grew beyond GROWTH_LIMIT over the record; y and x are NaN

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


def _discretize(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x[k+1] = F x[k] + G0 u[k] + G1 (u[k+1] - u[k]) for u linear over the interval h."""
    from scipy.linalg import expm

    n, m = B.shape
    Z = np.zeros((n + 2 * m, n + 2 * m))
    Z[:n, :n] = A * h
    Z[:n, n : n + m] = B * h
    Z[n : n + m, n + m :] = np.eye(m)
    E = expm(Z)
    return E[:n, :n], E[:n, n : n + m], E[:n, n + m :]


CHUNK = 65536  # samples per block of the free-response sums (bounded memory on long records)


def _steps(A, B, t):
    """The discretization of every interval: (F, G0, G1) per interval, or one for a uniform grid."""
    dt = np.diff(t)
    h = float(np.median(dt))
    if np.all(np.abs(dt - h) <= 1e-9 * max(h, 1e-300)):
        return _discretize(A, B, h), None
    cache: dict[float, tuple] = {}
    steps = []
    for d in dt:
        key = float(d)
        if key not in cache:
            cache[key] = _discretize(A, B, key)
        steps.append(cache[key])
    return None, steps


def _simulate(A, B, t, u, y, x0):
    """States (N, n) and x0; x0 fitted to y (N, p) in least squares when None. None when a mode grows
    beyond GROWTH_LIMIT over the record."""
    n = A.shape[0]
    N = len(t)
    uniform, steps = _steps(A, B, t)
    if uniform is not None:
        F, G0, G1 = uniform
        lam, V = np.linalg.eig(F)
        if np.any(np.abs(lam) ** (N - 1) > GROWTH_LIMIT):
            return None
        if np.linalg.cond(V) < 1e8:  # modal form: one first-order recursion per mode (scipy's lfilter)
            return _simulate_modal(lam, V, G0, G1, u, y, x0)
        steps = [uniform] * (N - 1)
    # general path: a loop over the intervals (non-uniform samples, or a defective F)
    forced = np.zeros((N, n))
    for k, (F, G0, G1) in enumerate(steps):
        forced[k + 1] = F @ forced[k] + G0 @ u[k] + G1 @ (u[k + 1] - u[k])
    if x0 is None:
        p = y.shape[1]
        M = np.zeros((n, n))
        b = np.zeros(n)
        Phi = np.eye(n)
        for k in range(N):
            if k:
                Phi = steps[k - 1][0] @ Phi
                if np.abs(Phi).max() > GROWTH_LIMIT or not np.isfinite(Phi).all():
                    return None
            Pp = Phi[:p]
            M += Pp.T @ Pp
            b += Pp.T @ (y[k] - forced[k, :p])
        x0 = np.linalg.lstsq(M, b, rcond=None)[0]
    x = np.empty((N, n))
    x[0] = x0
    for k, (F, G0, G1) in enumerate(steps):
        x[k + 1] = F @ x[k] + G0 @ u[k] + G1 @ (u[k + 1] - u[k])
    return x, x0


def _simulate_modal(lam, V, G0, G1, u, y, x0):
    from scipy.signal import lfilter

    N, n = len(u), len(lam)
    Vi = np.linalg.inv(V)
    w = (u[:-1] @ G0.T + np.diff(u, axis=0) @ G1.T) @ Vi.T  # modal forcing (N-1, n)
    z = np.zeros((N, n), dtype=complex)
    for i in range(n):  # z[k+1] = lam_i z[k] + w[k], z[0] = 0
        z[1:, i] = lfilter([1.0], [1.0, -lam[i]], w[:, i])
    forced = (z @ V.T).real
    loglam = np.log(lam.astype(complex))
    pw = [np.exp(np.arange(a, min(a + CHUNK, N))[:, None] * loglam[None, :]) for a in range(0, N, CHUNK)]  # lam^k
    if x0 is None:
        # min sum_k |y_k - forced_k - Phi_k x0|^2 with Phi_k = C e^(A t_k) = V_p D^k V^-1 (real):
        # sum_k Phi_k^T Phi_k = V^-H [(V_p^H V_p) o S] V^-1, S_ij = sum_k (conj(lam_i) lam_j)^k (geometric),
        # sum_k Phi_k^T r_k = V^-H sum_k conj(D)^k V_p^H r_k
        p = y.shape[1]
        Vp = V[:p]
        r = np.conj(lam)[:, None] * lam[None, :]
        with np.errstate(all="ignore"):
            S = np.where(np.abs(1.0 - r) > 1e-12, (1.0 - np.exp(N * np.log(r))) / (1.0 - r), N)
        M = (Vi.conj().T @ ((Vp.conj().T @ Vp) * S) @ Vi).real
        c = (y - forced[:, :p]) @ Vp.conj()  # rows: V_p^H r_k
        g = sum((np.conj(w) * c[a : a + len(w)]).sum(axis=0) for a, w in zip(range(0, N, CHUNK), pw))
        b = (Vi.conj().T @ g).real
        x0 = np.linalg.lstsq(M, b, rcond=None)[0]
    c0 = Vi @ x0
    free = np.concatenate([((w * c0[None, :]) @ V.T).real for w in pw])
    return forced + free, np.asarray(x0, dtype=float)


def simulate_model(
    A: np.ndarray, B: np.ndarray, t: np.ndarray, u: np.ndarray, y: np.ndarray | None = None, x0: np.ndarray | None = None
) -> ModelSimulation:
    """Simulate x' = A x + B u over the samples t (u (N, m) linear between them).

    The initial state is ``x0`` when given, else the least-squares fit to the
    measured outputs ``y`` (N, p), the first p states.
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
    r = None
    if np.isfinite(A).all() and np.isfinite(B).all() and len(t) >= 2:
        with np.errstate(all="ignore"):
            r = _simulate(A, B, t, u, y, None if x0 is None else np.asarray(x0, dtype=float))
    if r is None or not np.isfinite(r[0]).all():
        nan = np.full((len(t), n), np.nan)
        return ModelSimulation(t, nan[:, :p], nan, np.full(n, np.nan), False)
    x, x0 = r
    return ModelSimulation(t, x[:, :p], x, x0, True)


WHITENESS_LAGS = 25  # lags of the residual autocorrelation tested for whiteness


@dataclass(frozen=True, eq=False)
class Residuals:
    """Statistics of the residual e = y - y_sim of one output."""

    bias: float  # mean of e
    std: float  # standard deviation of e
    whiteness_outside: float  # fraction of the autocorrelations at lags 1..L outside +-1.96/sqrt(N)
    ljung_box_p: float  # p-value of the Ljung-Box test over L lags (small: e is not white)

    @property
    def white(self) -> bool:
        """The Ljung-Box test does not reject whiteness at the 5 % level."""
        return self.ljung_box_p > 0.05


def residual_statistics(e: np.ndarray, lags: int = WHITENESS_LAGS) -> Residuals:
    """Bias, spread and whiteness of a residual sequence e (N,)."""
    from scipy.stats import chi2

    e = np.asarray(e, dtype=float)
    N = len(e)
    L = max(1, min(lags, N // 4))
    d = e - e.mean()
    c0 = float(d @ d)
    if c0 <= 0.0:
        return Residuals(float(e.mean()), 0.0, 0.0, 1.0)
    r = np.array([float(d[:-k] @ d[k:]) / c0 for k in range(1, L + 1)])
    Q = N * (N + 2) * float(np.sum(r**2 / (N - np.arange(1, L + 1))))
    return Residuals(float(e.mean()), float(d.std()), float(np.mean(np.abs(r) > 1.96 / np.sqrt(N))), float(chi2.sf(Q, L)))


@dataclass(frozen=True, eq=False)
class Validation:
    """An identified model against one record: per output fit % and residual statistics."""

    source: str
    simulation: ModelSimulation
    y: np.ndarray  # (N, p) the measured outputs compared
    fit_percent: np.ndarray  # (p,)
    residuals: tuple[Residuals, ...]  # one per output

    def as_dict(self) -> dict:
        """For JSON: null where a number is undefined (an unstable model)."""

        def num(v: float) -> float | None:
            return float(v) if np.isfinite(v) else None

        return {
            "data": self.source,
            "samples": int(len(self.y)),
            "stable": self.simulation.stable,
            "fit_percent": [num(v) for v in self.fit_percent],
            "residuals": [
                {"bias": num(r.bias), "std": num(r.std), "whiteness_outside": r.whiteness_outside, "ljung_box_p": r.ljung_box_p,
                 "white": r.white if self.simulation.stable else None}
                for r in self.residuals
            ],
        }


def validate(A: np.ndarray, B: np.ndarray, t: np.ndarray, u: np.ndarray, y: np.ndarray, source: str = "<data>") -> Validation:
    """Simulate x' = A x + B u from the least-squares initial state over (t, u) and compare with y.

    A B with one column more than u is a model with a bias column (ModelStructure.with_bias):
    the constant input 1 is appended to u."""
    B = np.asarray(B, dtype=float)
    u = np.asarray(u, dtype=float).reshape(len(t), -1)
    if B.ndim == 2 and B.shape[1] == u.shape[1] + 1:
        u = np.hstack([u, np.ones((len(t), 1))])
    sim = simulate_model(A, B, t, u, y)
    y = np.asarray(y, dtype=float)
    if not sim.stable:
        p = y.shape[1]
        return Validation(source, sim, y, np.full(p, -np.inf), tuple(Residuals(np.nan, np.nan, 1.0, 0.0) for _ in range(p)))
    res = tuple(residual_statistics(y[:, i] - sim.y[:, i]) for i in range(y.shape[1]))
    return Validation(source, sim, y, sim.fit_percent(y), res)


__all__ = ["ModelSimulation", "Residuals", "Validation", "fit_percent", "residual_statistics", "simulate_model", "validate"]
