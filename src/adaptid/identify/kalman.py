"""The Kalman filter and the Rauch-Tung-Striebel smoother of an identified model over a record.

The model is the plant of Eq. (1) / Eq. (14) with the estimates in place of A and B,

    x' = A x + B u + w,   y_k = C x(t_k) + v_k,   C = [I_p 0],

w white with intensity Q_c (n, n) and v_k white with covariance R (p, p). Between samples u is
taken as the fit's hold says (simulation.lti.discretize: zero-order, linear or cubic), and over
one interval h

    x_(k+1) = F x_k + w_k(u) + n_k,   F = e^(A h),   cov n_k = Q_d = int_0^h e^(A s) Q_c e^(A^T s) ds

(Van Loan's matrix exponential, :func:`process_noise`). :func:`kalman` runs the filter forward
(the estimate x_(k|k) of every sample from the samples up to it, its covariance and the
innovations) and the smoother backward (x_(k|N) from the whole record). The covariance
recursion is run sample by sample until it settles (relative change under SETTLED), and from
there the steady-state gain is used: the states then go through the C core's linear recursion
(simulation.lti.recursion) instead of a Python loop. A non-uniform grid runs the loop
throughout, one discretization per distinct interval.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..simulation.lti import effective_hold, recursion, uniform_forcing, uniform_grid, varying_forcing

SETTLED = 1e-12  # relative change of the covariance below which the filter's gain counts as steady
COVARIANCE_BYTES = 1 << 30  # the covariances kept until the gain settles: refused beyond this


@dataclass(frozen=True, eq=False)
class KalmanRun:
    """The filter and the smoother over one record (N samples)."""

    x_filtered: np.ndarray  # (N, n) x_(k|k)
    P_filtered: np.ndarray  # (N, n) diagonal of its covariance
    x_smoothed: np.ndarray  # (N, n) x_(k|N)
    P_smoothed: np.ndarray  # (N, n) diagonal of its covariance
    innovations: np.ndarray  # (N, p) y_k - C x_(k|k-1)
    S: np.ndarray  # (N, p, p) covariance of each innovation (C P_(k|k-1) C^T + R)
    nis: np.ndarray  # (N,) normalized innovation squared, nu^T S^-1 nu (chi^2 with p degrees)
    settled_at: int  # the sample from which the gain was steady (N: never)

    @property
    def neg2_loglik(self) -> float:
        """-2 log L of the record (innovation form, the constant dropped), per sample."""
        sign, logdet = np.linalg.slogdet(self.S)
        return float(np.mean(logdet + self.nis))


def process_noise(A: np.ndarray, Qc: np.ndarray, h: float) -> np.ndarray:
    """Q_d = int_0^h e^(A s) Q_c e^(A^T s) ds by Van Loan's method (symmetric)."""
    from scipy.linalg import expm

    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A * h
    M[:n, n:] = Qc * h
    M[n:, n:] = A.T * h
    E = expm(M)
    Qd = E[n:, n:].T @ E[:n, n:]
    return 0.5 * (Qd + Qd.T)


def _forcing(A, B, t, u, hold):
    """(F, w, h) on a uniform grid, else ((Fs, which, interval lengths), w, None): the model's
    transition and input part of each interval (simulation.lti, as its simulations take them)."""
    hold = effective_hold(t, u, hold)
    if uniform_grid(t):
        F, w = uniform_forcing(A, B, t, u, hold)
        return F, w, float(np.median(np.diff(t)))
    Fs, which, w, lengths = varying_forcing(A, B, t, u, hold)
    return (Fs, which, lengths), w, None


def kalman(A, B, Qc, R, t, u, y, x0, P0, hold: str = "linear", smooth: bool = True) -> KalmanRun:
    """The filter (and with ``smooth`` the RTS smoother) of the model over the record; x0, P0:
    the prior of the first state (before its measurement)."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float).reshape(len(t), -1)
    y = np.asarray(y, dtype=float).reshape(len(t), -1)
    n, p, N = A.shape[0], y.shape[1], len(t)
    Qc, R = np.asarray(Qc, dtype=float), np.asarray(R, dtype=float)
    Fx, w, h = _forcing(A, B, t, u, hold)
    if h is not None:
        F_of = lambda k: Fx  # noqa: E731
        Qd = process_noise(A, Qc, h)
        Q_of = lambda k: Qd  # noqa: E731
    else:
        Fs, which, lengths = Fx
        Qds = np.array([process_noise(A, Qc, float(L)) for L in lengths])
        F_of = lambda k: Fs[which[k]]  # noqa: E731
        Q_of = lambda k: Qds[which[k]]  # noqa: E731

    xf = np.empty((N, n))
    xp = np.empty((N, n))  # x_(k|k-1)
    nu = np.empty((N, p))
    Pf, Pp, Ss = [], [], []  # per sample until the gain settles; the steady values after that
    x, P = np.asarray(x0, dtype=float).copy(), np.asarray(P0, dtype=float).copy()
    settled = N
    for k in range(N):
        if k:
            F = F_of(k - 1)
            x = F @ xf[k - 1] + w[k - 1]
            P = F @ Pf[-1] @ F.T + Q_of(k - 1)
            P = 0.5 * (P + P.T)
        if 16 * (k + 1) * n * n > COVARIANCE_BYTES:
            raise ValueError(f"the Kalman filter's covariance did not settle within {k} samples ({COVARIANCE_BYTES >> 20} MiB of covariances)")
        xp[k] = x
        Pp.append(P)
        Sk = P[:p, :p] + R
        Kk = np.linalg.solve(Sk, P[:p, :]).T  # P C^T S^-1
        nu[k] = y[k] - x[:p]
        xf[k] = x + Kk @ nu[k]
        Pk = P - Kk @ P[:p, :]
        Pf.append(0.5 * (Pk + Pk.T))
        Ss.append(Sk)
        if h is not None and k >= 2 and np.abs(Pf[k] - Pf[k - 1]).max() <= SETTLED * max(np.abs(Pf[k]).max(), 1e-300):
            settled = k
            break
    if settled < N:  # the steady gain from here: x_(k|k) = (I - K C) (F x_(k-1|k-1) + w) + K y_k
        F = Fx
        Kss = np.linalg.solve(Ss[settled], Pp[settled][:p, :]).T
        IKC = np.eye(n)
        IKC[:, :p] -= Kss
        Phi = IKC @ F
        drive = w[settled:] @ IKC.T + y[settled + 1 :] @ Kss.T
        xf[settled:] = recursion(Phi, drive, xf[settled])
        xp[settled + 1 :] = xf[settled:-1] @ F.T + w[settled:]
        nu[settled + 1 :] = y[settled + 1 :] - xp[settled + 1 :, :p]
    cov = _Covariances(Pf, Pp, Ss, N)
    S = cov.stack(cov.S)
    nis = np.einsum("ki,ki->k", nu, np.linalg.solve(S, nu[:, :, None])[:, :, 0])
    Pf_diag = cov.diagonal(cov.Pf)
    if not smooth:
        return KalmanRun(xf, Pf_diag, xf.copy(), Pf_diag.copy(), nu, S, nis, settled)
    xs, Ps_diag = _rts(F_of, xf, xp, cov, settled, h is not None)
    return KalmanRun(xf, Pf_diag, xs, Ps_diag, nu, S, nis, settled)


class _Covariances:
    """P_(k|k), P_(k|k-1) and S_k as lists up to the sample where the gain settled, the last
    value holding for every later sample (only the steady ones are not stored)."""

    def __init__(self, Pf, Pp, S, N):
        self.Pf, self.Pp, self.S, self.N = Pf, Pp, S, N

    @staticmethod
    def at(values, k):
        return values[k] if k < len(values) else values[-1]

    def stack(self, values) -> np.ndarray:
        out = np.empty((self.N,) + values[0].shape)
        out[: len(values)] = values
        out[len(values) :] = values[-1]
        return out

    def diagonal(self, values) -> np.ndarray:
        d = np.array([np.diag(v) for v in values])
        return np.vstack([d, np.repeat(d[-1:], self.N - len(d), axis=0)])


def _rts(F_of, xf, xp, cov: _Covariances, settled, uniform):
    """The Rauch-Tung-Striebel recursion backward: J_k = P_(k|k) F^T P_(k+1|k)^-1,
    x_(k|N) = x_(k|k) + J_k (x_(k+1|N) - x_(k+1|k)), P_(k|N) = P_(k|k) + J_k (P_(k+1|N) - P_(k+1|k)) J_k^T.
    Where the filter was steady (k >= settled) J is one matrix: the states go through the linear
    recursion backward and the covariance is iterated until it settles. The diagonal of P_(k|N)."""
    N, n = xf.shape
    Pf, Pp, at = cov.Pf, cov.Pp, cov.at
    xs = np.empty_like(xf)
    Ps = np.empty((N, n))
    xs[-1] = xf[-1]
    P = at(Pf, N - 1)
    Ps[-1] = np.diag(P)
    k = N - 2
    if uniform and settled < N - 1:
        F = F_of(0)
        J = np.linalg.solve(Pp[settled], F @ Pf[settled]).T  # P F^T P_p^-1 (P_p symmetric; steady from settled on)
        lo = settled  # J_k = J for k >= settled
        # x_(k|N) = J x_(k+1|N) + (x_(k|k) - J x_(k+1|k)), run backward from N-1 down to lo
        drive = (xf[lo:-1] - xp[lo + 1 :] @ J.T)[::-1]
        xs[lo:] = recursion(J, drive, xs[-1])[::-1]
        for j in range(N - 2, lo - 1, -1):
            Pn = Pf[settled] + J @ (P - Pp[settled]) @ J.T
            Pn = 0.5 * (Pn + Pn.T)
            steady = np.abs(Pn - P).max() <= SETTLED * max(np.abs(Pn).max(), 1e-300)
            P = Pn
            Ps[j] = np.diag(P)
            if steady:  # the same from here back to lo
                Ps[lo:j] = Ps[j]
                break
        k = lo - 1
    for j in range(k, -1, -1):
        F = F_of(j)
        Pp1 = at(Pp, j + 1)
        J = np.linalg.solve(Pp1, F @ Pf[j]).T
        xs[j] = xf[j] + J @ (xs[j + 1] - xp[j + 1])
        Pn = Pf[j] + J @ (P - Pp1) @ J.T
        P = 0.5 * (Pn + Pn.T)
        Ps[j] = np.diag(P)
    return xs, Ps


def steady_prediction_covariance(F, Qd, R, most: int = 64):
    """The stabilizing solution P of the filter's discrete Riccati equation
    P = F P F^T - F P C^T (C P C^T + R)^-1 C P F^T + Q_d, C = [I_p 0] (the steady x_(k|k-1)
    covariance), by the structure-preserving doubling algorithm (quadratic convergence: twice
    as fast as scipy's QZ method for the small models of a stream); scipy's
    solve_discrete_are when it does not converge in ``most`` doublings. None when neither
    gives a finite solution (the model is not detectable)."""
    from scipy.linalg import solve_discrete_are

    n, p = F.shape[0], R.shape[0]
    I = np.eye(n)
    with np.errstate(all="ignore"):
        try:
            A = F.T.copy()
            G = np.zeros((n, n))
            G[:p, :p] = np.linalg.inv(R)  # C^T R^-1 C
            H = np.array(Qd, dtype=float)
            for _ in range(most):
                WAG = np.linalg.solve(I + G @ H, np.hstack([A, G]))  # W^-1 A and W^-1 G in one solve
                WA, WG = WAG[:, :n], WAG[:, n:]
                H_next = H + A.T @ H @ WA
                G = G + A @ WG @ A.T
                A = A @ WA
                if not np.all(np.isfinite(H_next)):
                    break
                if np.max(np.abs(H_next - H)) <= 1e-13 * np.max(np.abs(H_next)):
                    return 0.5 * (H_next + H_next.T)
                H = H_next
        except np.linalg.LinAlgError:
            pass
        try:
            P = solve_discrete_are(F.T, I[:p].T, Qd, R)
        except (np.linalg.LinAlgError, ValueError):
            return None
    return 0.5 * (P + P.T) if np.all(np.isfinite(P)) else None


def steady_neg2_loglik(A, B, Qc, R, t, u, y, x0, hold: str = "linear", forcing=None) -> float:
    """-2 log L / N of the record under the steady-state filter from the first sample (the gain of
    the discrete Riccati equation), x0 the first predicted state: a quick criterion for the noise
    covariances (states.py), on a uniform grid. inf where the Riccati equation has no solution.
    ``forcing``: (F, w, h) of _forcing, when the caller keeps it across calls."""
    from scipy.linalg import solve_discrete_are

    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    n, p = A.shape[0], y.shape[1]
    F, w, h = _forcing(A, B, t, u, hold) if forcing is None else forcing
    Qd = process_noise(A, Qc, h)
    C = np.eye(n)[:p]
    try:
        with np.errstate(all="ignore"):
            P = solve_discrete_are(F.T, C.T, Qd, R)
    except (np.linalg.LinAlgError, ValueError):
        return float("inf")
    if not np.all(np.isfinite(P)):
        return float("inf")
    S = P[:p, :p] + R
    K = np.linalg.solve(S, P[:p, :]).T
    IKC = np.eye(n)
    IKC[:, :p] -= K
    xf0 = x0 + K @ (y[0] - x0[:p])
    drive = w @ IKC.T + y[1:] @ K.T
    with np.errstate(all="ignore"):
        xf = recursion(IKC @ F, drive, xf0)
        nu = y.copy()
        nu[0] -= x0[:p]
        nu[1:] -= xf[:-1] @ F[:p].T + w[:, :p]
        sign, logdet = np.linalg.slogdet(S)
        val = float(logdet + np.mean(np.einsum("ki,ki->k", nu, nu @ np.linalg.inv(S))))
    return val if sign > 0 and np.isfinite(val) else float("inf")


__all__ = ["COVARIANCE_BYTES", "KalmanRun", "SETTLED", "kalman", "process_noise", "steady_neg2_loglik", "steady_prediction_covariance"]
