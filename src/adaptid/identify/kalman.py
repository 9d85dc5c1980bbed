"""The Kalman filter and the Rauch-Tung-Striebel smoother of an identified model over a record.

The model is the plant of Eq. (1) / Eq. (14) with the estimates in place of A and B,

    x' = A x + B u + w,   y_k = C x(t_k) + v_k,   C = [I_p 0],

w white with intensity Q_c (n, n) and v_k white with covariance R (p, p). Between samples u is
taken as the fit's hold says (simulation.lti.discretize: zero-order, linear or cubic), and over
one interval h

    x_(k+1) = F x_k + w_k(u) + n_k,   F = e^(A h),   cov n_k = Q_d = int_0^h e^(A s) Q_c e^(A^T s) ds

(Van Loan's matrix exponential, :func:`process_noise`). :func:`kalman` runs the filter forward
(the estimate x_(k|k) of every sample from the samples up to it, its covariance and the
innovations) and the smoother backward (x_(k|N) from the whole record; :func:`smoothed` adds it
to a run of the filter alone). The gain changes from sample to sample until the covariance
settles (relative change under SETTLED), and from there the steady-state gain is used: the
states then go through the C core's linear recursion (simulation.lti.recursion) instead of a
Python loop. On a uniform grid the covariances up to that sample come in closed form from the
steady solution of the Riccati equation (:func:`steady_prediction_covariance`, :func:`_transient`),
all samples at once, and the states there from a recursion in chunks run side by side
(:func:`_varying_recursion`). A non-uniform grid runs the covariance recursion sample by sample
throughout, one discretization per distinct interval.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..simulation.lti import effective_hold, recursion, uniform_forcing, uniform_grid, varying_forcing

SETTLED = 1e-12  # relative change of the covariance below which the filter's gain counts as steady
COVARIANCE_BYTES = 1 << 30  # the covariances kept until the gain settles: refused beyond this
NEWTON_STATES = 8  # up to this many states a nearby Riccati solution is refined by Newton's method (its Stein equations in Kronecker form, n^2 unknowns)
TRANSIENT_ARRAYS = 12  # (samples, n, n) arrays the closed form of the covariances holds at once (it stays within COVARIANCE_BYTES)


@dataclass(frozen=True, eq=False)
class KalmanRun:
    """The filter and the smoother over one record (N samples)."""

    x_filtered: np.ndarray  # (N, n) x_(k|k)
    P_filtered: np.ndarray  # (N, n) diagonal of its covariance
    x_smoothed: np.ndarray  # (N, n) x_(k|N) (the filtered states when the run was not smoothed)
    P_smoothed: np.ndarray | None  # (N, n) diagonal of its covariance (None: not asked for)
    innovations: np.ndarray  # (N, p) y_k - C x_(k|k-1)
    S: np.ndarray  # (N, p, p) covariance of each innovation (C P_(k|k-1) C^T + R)
    nis: np.ndarray  # (N,) normalized innovation squared, nu^T S^-1 nu (chi^2 with p degrees)
    settled_at: int  # the sample from which the gain was steady (N: never)
    standardized: np.ndarray | None = None  # (N, p) L_k^-1 nu_k with L_k L_k^T = S_k (Cholesky)
    forward: tuple | None = field(default=None, repr=False)  # (Fs, which, x_(k|k-1), the covariances): what smoothed() needs

    @property
    def neg2_loglik(self) -> float:
        """-2 log L of the record (innovation form, the constant dropped), per sample."""
        m = min(self.settled_at + 1, len(self.S))  # S is the same from settled_at on
        logdet = np.linalg.slogdet(self.S[:m])[1]
        return float((logdet.sum() + (len(self.S) - m) * logdet[-1] + self.nis.sum()) / len(self.S))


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


def kalman(A, B, Qc, R, t, u, y, x0, P0, hold: str = "linear", smooth: bool = True, variances: bool = True) -> KalmanRun:
    """The filter (and with ``smooth`` the RTS smoother) of the model over the record; x0, P0:
    the prior of the first state (before its measurement). ``variances`` False: the smoother's
    states without their variances (P_smoothed None), as the parameters' term of the bands needs."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float).reshape(len(t), -1)
    y = np.asarray(y, dtype=float).reshape(len(t), -1)
    n, p, N = A.shape[0], y.shape[1], len(t)
    Qc, R = np.asarray(Qc, dtype=float), np.asarray(R, dtype=float)
    x0, P0 = np.asarray(x0, dtype=float), np.asarray(P0, dtype=float)
    Fx, w, h = _forcing(A, B, t, u, hold)
    cov = None
    if h is not None:
        Fs, which, Qds = Fx[None], np.zeros(N - 1, dtype=np.intp), process_noise(A, Qc, h)[None]
        cov = _transient(Fx, Qds[0], R, P0, N)
    else:
        Fs, which, lengths = Fx
        Qds = np.array([process_noise(A, Qc, float(L)) for L in lengths])
    if cov is None:  # a non-uniform grid, or no steady solution of the Riccati equation
        cov = _recursion(Fs, which, Qds, R, P0, N, h is not None)
    m, settled = len(cov.Pf), cov.settled  # samples with a covariance of their own (settled + 1, or N)

    # x_(k|k) = (I - K_k C) (F x_(k-1|k-1) + w_(k-1)) + K_k y_k: a time-varying recursion while the
    # gain changes, then the steady gain's linear recursion in C
    IKC = np.repeat(np.eye(n)[None], m, axis=0)
    IKC[:, :, :p] -= cov.K
    xf = np.empty((N, n))
    xf[0] = IKC[0] @ x0 + cov.K[0] @ y[0]
    if m > 1:
        M = IKC[1:] @ Fs[which[: m - 1]]
        d = np.einsum("kij,kj->ki", IKC[1:], w[: m - 1]) + np.einsum("kij,kj->ki", cov.K[1:], y[1:m])
        xf[1:m] = _varying_recursion(M, d, xf[0])
    if settled < N - 1:
        drive = w[settled:] @ IKC[-1].T + y[settled + 1 :] @ cov.K[-1].T
        xf[settled:] = recursion(IKC[-1] @ Fs[0], drive, xf[settled])
    xp = np.empty((N, n))  # x_(k|k-1)
    xp[0] = x0
    xp[1:] = (xf[:-1] @ Fs[0].T if len(Fs) == 1 else np.einsum("kij,kj->ki", Fs[which], xf[:-1])) + w
    nu = y - xp[:, :p]
    e = _standardize(cov.S, nu)
    nis = np.einsum("ki,ki->k", e, e)
    Pf_diag = cov.diagonal(cov.Pf)
    run = KalmanRun(xf, Pf_diag, xf.copy(), Pf_diag.copy(), nu, cov.stack(cov.S), nis, settled, e, (Fs, which, xp, cov))
    return smoothed(run, variances) if smooth else run


def smoothed(run: KalmanRun, variances: bool = True) -> KalmanRun:
    """The run of the filter alone (kalman(..., smooth=False)) with the RTS smoother added."""
    Fs, which, xp, cov = run.forward
    xs, Ps = _rts(Fs, which, run.x_filtered, xp, cov, variances)
    return replace(run, x_smoothed=xs, P_smoothed=Ps)


def _standardize(S, nu):
    """L_k^-1 nu_k (L_k L_k^T = S_k) with S_k of the samples before the gain settled and the
    steady one for the rest."""
    m = len(S)
    e = np.empty_like(nu)
    L = np.linalg.cholesky(S)
    e[:m] = np.linalg.solve(L, nu[:m, :, None])[:, :, 0]
    e[m:] = nu[m:] @ np.linalg.inv(L[-1]).T
    return e


class _Covariances:
    """P_(k|k), P_(k|k-1), S_k and the gain K_k, arrays over the samples up to the one where the
    gain settled (``settled``, N: never), the last value holding for every later sample."""

    def __init__(self, Pf, Pp, S, K, settled, N):
        self.Pf, self.Pp, self.S, self.K, self.settled, self.N = Pf, Pp, S, K, settled, N

    def stack(self, values) -> np.ndarray:
        out = np.empty((self.N,) + values.shape[1:])
        out[: len(values)] = values
        out[len(values) :] = values[-1]
        return out

    def diagonal(self, values) -> np.ndarray:
        return self.stack(np.diagonal(values, axis1=1, axis2=2))


def _recursion(Fs, which, Qds, R, P0, N, uniform) -> _Covariances:
    """The covariances sample by sample (one F and Q_d per interval, Fs[which[k]]), until they
    settle on a uniform grid."""
    n, p = P0.shape[0], R.shape[0]
    Pf, Pp, Ss, Ks = [], [], [], []
    P = P0.copy()
    settled = N
    for k in range(N):
        if k:
            F = Fs[which[k - 1]]
            P = F @ Pf[-1] @ F.T + Qds[which[k - 1]]
            P = 0.5 * (P + P.T)
        if 16 * (k + 1) * n * n > COVARIANCE_BYTES:
            raise ValueError(f"the Kalman filter's covariance did not settle within {k} samples ({COVARIANCE_BYTES >> 20} MiB of covariances)")
        Pp.append(P)
        Sk = P[:p, :p] + R
        Kk = np.linalg.solve(Sk, P[:p, :]).T  # P C^T S^-1
        Pk = P - Kk @ P[:p, :]
        Pf.append(0.5 * (Pk + Pk.T))
        Ss.append(Sk)
        Ks.append(Kk)
        if uniform and k >= 2 and np.abs(Pf[k] - Pf[k - 1]).max() <= SETTLED * max(np.abs(Pf[k]).max(), 1e-300):
            settled = k
            break
    return _Covariances(np.array(Pf), np.array(Pp), np.array(Ss), np.array(Ks), settled, N)


def _powers(M: np.ndarray, count: int) -> np.ndarray:
    """M^k for k < count, (count, n, n): by doubling, log2(count) products of stacks."""
    out = np.empty((count,) + M.shape)
    out[0] = np.eye(len(M))
    have, Mk = 1, M  # Mk = M^have
    while have < count:
        take = min(have, count - have)
        out[have : have + take] = out[:take] @ Mk
        Mk = Mk @ Mk
        have += take
    return out


def _transient(F, Qd, R, P0, N) -> _Covariances | None:
    """The covariances of a uniform grid from the prior P0 until the gain settles, in closed form
    from the steady solution P of the Riccati equation (None when there is none). With K = P C^T S^-1
    the steady gain and Phi = F (I - K C), the deviation of the predicted covariance
    d_k = P_(k|k-1) - P solves the Riccati difference equation
    d_(k+1) = Phi d_k (I + C^T S^-1 C d_k)^-1 Phi^T, which is

        d_k = Phi^k (I + d_0 O_k)^-1 d_0 Phi^kT,   O_k = sum_(j<k) Phi^jT C^T S^-1 C Phi^j:

    a few products of stacks over the samples instead of a loop of them. The gain and the filtered
    covariance are taken as their deviations from the steady ones (K_k - K = (I - K C) d_k C^T S_k^-1,
    P_(k|k) - P_f = (I - K C) d_k (I - K C)^T - (K_k - K) S_k (K_k - K)^T): the settle test then sees
    their change, not the rounding of a difference of nearly equal matrices, which on a record of
    tiny measurement noise never fell under SETTLED. The changes fall as rho^2k (rho the spectral
    radius of Phi), so the first block is about as long as they take to fall under SETTLED; the
    blocks then double in length until the test holds, each from the last one of the block
    before (the model does not change: d_k restarts from there)."""
    P = steady_prediction_covariance(F, Qd, R)
    if P is None:
        return None
    n, p = F.shape[0], R.shape[0]
    S = P[:p, :p] + R
    Kt = np.linalg.solve(S, P[:p])  # K^T
    L = np.eye(n)
    L[:, :p] -= Kt.T  # I - K C
    Phi = F @ L
    Pf = L @ P @ L.T + Kt.T @ R @ Kt  # the steady P_(k|k) (Joseph's form: no cancellation)
    S_inv = np.linalg.inv(S)
    limit = COVARIANCE_BYTES // (8 * TRANSIENT_ARRAYS * n * n)  # samples of one block
    with np.errstate(all="ignore"):
        rho = float(np.abs(np.linalg.eigvals(Phi)).max())
        size = int(min(N, max(16, 1.25 * np.log(SETTLED) / (2.0 * np.log(rho)) + 8))) if 0 < rho < 1 and SETTLED > 0 else 64
    blocks, d0, done = [], P0 - P, 0
    while True:  # a block: samples done - 1 (the last one of the block before, again) to done + size - 1
        start = max(done - 1, 0)
        size = min(size, N - start, limit)
        Pw = _powers(Phi, size)
        O = np.zeros((size, n, n))
        O[1:] = np.cumsum(Pw[:-1, :p].transpose(0, 2, 1) @ S_inv @ Pw[:-1, :p], axis=0)
        d = Pw @ np.linalg.solve(np.eye(n) + d0 @ O, np.broadcast_to(d0, O.shape)) @ Pw.transpose(0, 2, 1)
        d = 0.5 * (d + d.transpose(0, 2, 1))
        Sk = S + d[:, :p, :p]
        dKt = np.linalg.solve(Sk, d[:, :p, :] @ L.T)
        dPf = L @ d @ L.T - dKt.transpose(0, 2, 1) @ Sk @ dKt
        dPf = 0.5 * (dPf + dPf.transpose(0, 2, 1))
        change = np.abs(np.diff(dPf, axis=0)).max(axis=(1, 2))  # change[i]: from sample start + i to start + i + 1
        scale = np.maximum(np.abs(Pf + dPf[1:]).max(axis=(1, 2)), 1e-300)
        steady = np.flatnonzero((change <= SETTLED * scale) & (np.arange(start + 1, start + size) >= 2))  # k >= 2, as the loop
        keep = slice(done - start, int(steady[0]) + 2 if len(steady) else size)
        blocks.append((d[keep], dPf[keep], Sk[keep], dKt[keep]))
        done = start + keep.stop
        if len(steady) or done == N:
            break
        if 16 * done * n * n > COVARIANCE_BYTES:
            raise ValueError(f"the Kalman filter's covariance did not settle within {done} samples ({COVARIANCE_BYTES >> 20} MiB of covariances)")
        d0, size = d[-1], 2 * size
    d, dPf, Sk, dKt = (np.concatenate(b) for b in zip(*blocks))
    settled = done - 1 if len(steady) else N
    return _Covariances(Pf + dPf, P + d, Sk, Kt.T + dKt.transpose(0, 2, 1), settled, N)


def _rts(Fs, which, xf, xp, cov: _Covariances, variances=True):
    """The Rauch-Tung-Striebel recursion backward: J_k = P_(k|k) F^T P_(k+1|k)^-1,
    x_(k|N) = x_(k|k) + J_k (x_(k+1|N) - x_(k+1|k)), P_(k|N) = P_(k|k) + J_k (P_(k+1|N) - P_(k+1|k)) J_k^T.
    Where the filter was steady (k >= settled) J is one matrix: the states go through the linear
    recursion backward and the covariance comes from the powers of J (_steady_smoothed); before,
    J_k of all samples at once and a loop of one product each. The diagonal of P_(k|N) (None
    without ``variances``)."""
    N, n = xf.shape
    xs = np.empty_like(xf)
    Ps = np.empty((N, n)) if variances else None
    xs[-1] = xf[-1]
    P = cov.Pf[min(N - 1, len(cov.Pf) - 1)]  # P_(N-1|N)
    lo = N - 1  # the samples before lo take the time-varying J_k
    if len(Fs) == 1 and cov.settled < N - 1:
        lo = cov.settled
        Pf, Pp = cov.Pf[-1], cov.Pp[-1]
        J = np.linalg.solve(Pp, Fs[0] @ Pf).T  # P F^T P_p^-1 (P_p symmetric; steady from settled on)
        # x_(k|N) = J x_(k+1|N) + (x_(k|k) - J x_(k+1|k)), run backward from N-1 down to lo
        drive = (xf[lo:-1] - xp[lo + 1 :] @ J.T)[::-1]
        xs[lo:] = recursion(J, drive, xs[-1])[::-1]
        if variances:
            diagonals, P = _steady_smoothed(J, Pf, Pp, N - lo)
            Ps[lo:] = diagonals[::-1]
    elif variances:
        Ps[-1] = np.diagonal(P)
    if lo == 0:
        return xs, Ps
    k = np.arange(lo)
    Pf, Pp = cov.Pf[np.minimum(k, len(cov.Pf) - 1)], cov.Pp[np.minimum(k + 1, len(cov.Pp) - 1)]
    Jt = np.linalg.solve(Pp, Fs[which[:lo]] @ Pf)  # J_k^T
    J = Jt.transpose(0, 2, 1)
    e = xf[:lo] - np.einsum("kij,kj->ki", J, xp[1 : lo + 1])
    xs[:lo] = _varying_recursion(J[::-1], e[::-1], xs[lo])[::-1]  # x_(k|N) = J_k x_(k+1|N) + e_k, backward
    if variances:
        c = Pf - J @ Pp @ Jt  # P_(k|N) = J_k P_(k+1|N) J_k^T + c_k
        Ps[:lo] = _varying_recursion(J[::-1], c[::-1], P, sandwich=True)[::-1]
    return xs, Ps


def _varying_recursion(M, d, x0, sandwich=False):
    """x_k = M_k x_(k-1) + d_k for k = 1..K from x0 (M (K, n, n), d (K, n): x_1..x_K), or with
    ``sandwich`` the covariances X_k = M_k X_(k-1) M_k^T + d_k (d (K, n, n): the diagonals of
    X_1..X_K). The samples in chunks of about sqrt(K): the chunks run side by side from zero, each
    with the product of its M_k since its start, and then each chunk's start comes from the end
    of the one before, a Python loop of 2 sqrt(K) steps instead of K (where the gain never
    settles, K is the record)."""
    K, n = len(d), len(x0)
    b = int(np.ceil(np.sqrt(K)))  # the chunks' length
    c = -(-K // b)  # and their number
    Mc = np.concatenate([M, np.broadcast_to(np.eye(n), (c * b - K, n, n))]).reshape(c, b, n, n)
    dc = np.concatenate([d, np.zeros((c * b - K,) + d.shape[1:])]).reshape((c, b) + d.shape[1:])
    z, T = np.empty_like(dc), np.empty_like(Mc)  # each chunk's recursion from zero, and the products of its M_k
    z[:, 0], T[:, 0] = dc[:, 0], Mc[:, 0]
    for i in range(1, b):
        Mi = Mc[:, i]
        z[:, i] = (Mi @ z[:, i - 1] @ Mi.transpose(0, 2, 1) if sandwich else (Mi @ z[:, i - 1, :, None])[:, :, 0]) + dc[:, i]
        T[:, i] = Mi @ T[:, i - 1]
    starts = np.empty((c,) + np.shape(x0))
    x = x0
    for j in range(c):
        starts[j] = x
        x = (T[j, -1] @ x @ T[j, -1].T if sandwich else T[j, -1] @ x) + z[j, -1]
    if sandwich:  # diag(z + T X T^T)
        out = np.diagonal(z, axis1=2, axis2=3) + np.einsum("cbij,cbij->cbi", T @ starts[:, None], T)
    else:
        out = z + (T @ starts[:, None, :, None])[..., 0]
    return out.reshape((c * b,) + out.shape[2:])[:K]


def _steady_smoothed(J, Pf, Pp, count):
    """The smoother's covariance over the last ``count`` samples, where its gain J is steady, from
    the last one backward (P_(N-1|N) = P_f): P_(N-1-m|N) = P_f + sum_(i<m) J^i D J^iT, D = J (P_f - P_p) J^T
    the first step's change, by powers of J in blocks that double until the change settles
    (relative SETTLED, as the filter's), the last value holding from there; (count, n) diagonals
    from the last sample back, and the full matrix at the first sample (where the earlier
    samples' recursion starts)."""
    n = len(J)
    out = np.empty((count, n))
    out[0] = np.diagonal(Pf)
    E, D = Pf, J @ (Pf - Pp) @ J.T  # P_(N-done|N) and its change to the one before
    done, size = 1, 64
    limit = COVARIANCE_BYTES // (8 * TRANSIENT_ARRAYS * n * n)
    while done < count:
        size = min(size, count - done, limit)
        Jw = _powers(J, size + 1)
        Ds = Jw[:size] @ D @ Jw[:size].transpose(0, 2, 1)
        Es = E + np.cumsum(Ds, axis=0)
        steady = np.flatnonzero(np.abs(Ds).max(axis=(1, 2)) <= SETTLED * np.maximum(np.abs(Es).max(axis=(1, 2)), 1e-300))
        if len(steady):
            i = int(steady[0])
            out[done : done + i + 1] = np.diagonal(Es[: i + 1], axis1=1, axis2=2)
            out[done + i + 1 :] = out[done + i]
            return out, Es[i]
        out[done : done + size] = np.diagonal(Es, axis1=1, axis2=2)
        E, D = Es[-1], Jw[size] @ D @ Jw[size].T
        done += size
        size *= 2
    return out, E


def steady_prediction_covariance(F, Qd, R, most: int = 64, start=None):
    """The stabilizing solution P of the filter's discrete Riccati equation
    P = F P F^T - F P C^T (C P C^T + R)^-1 C P F^T + Q_d, C = [I_p 0] (the steady x_(k|k-1)
    covariance), by the structure-preserving doubling algorithm (quadratic convergence: a few
    small products per doubling, several times faster than scipy's QZ method for the small
    models of a fit or a stream, and on badly scaled noise more accurate); scipy's
    solve_discrete_are when it does not converge in ``most`` doublings. ``start``: the solution of
    a nearby equation, from which Newton's method (_newton_riccati) takes fewer steps than the
    doubling when it applies. None when no method gives a finite solution (the model is not
    detectable)."""
    from scipy.linalg import lapack, solve_discrete_are

    n, p = F.shape[0], R.shape[0]
    I = np.eye(n)
    with np.errstate(all="ignore"):
        if start is not None and n <= NEWTON_STATES and most:
            P = _newton_riccati(F, Qd, R, start)
            if P is not None:
                return P
        try:
            A = np.array(F.T, dtype=float)
            G = np.zeros((n, n))
            G[:p, :p] = np.linalg.inv(R)  # C^T R^-1 C
            H = np.array(Qd, dtype=float)
            trace = float(H.trace())
            AG = np.empty((n, 2 * n))
            for _ in range(most):
                AG[:, :n], AG[:, n:] = A, G
                WAG, info = lapack.dgesv(I + G @ H, AG)[2:]  # W^-1 A and W^-1 G in one solve (LAPACK's own: numpy's wrapper costs more than the solve)
                if info:
                    break
                AW = A @ WAG
                dH = A.T @ (H @ WAG[:, :n])
                G = G + AW[:, n:] @ A.T
                A = AW[:, :n]
                H = H + dH
                step = float(dH.trace())  # dH and H are positive semi-definite: their traces bound their entries
                trace += step
                if not np.isfinite(trace):
                    break
                if step <= 1e-13 * trace:
                    return 0.5 * (H + H.T)
        except np.linalg.LinAlgError:
            pass
        try:
            P = solve_discrete_are(F.T, I[:p].T, Qd, R)
        except (np.linalg.LinAlgError, ValueError):
            return None
    return 0.5 * (P + P.T) if np.all(np.isfinite(P)) else None


def _newton_riccati(F, Qd, R, P, most: int = 8):
    """The Riccati equation's stabilizing solution from a nearby P by Newton's method (Hewer's
    iteration): with the gain L = F P C^T (C P C^T + R)^-1 of the last P, the next is the solution
    of the Stein equation X = Phi X Phi^T + Q_d + L R L^T, Phi = F - L C, through its Kronecker
    form (n^2 unknowns: for small models). A positive definite X of a positive definite Q_d
    proves Phi stable (Lyapunov), so the steps keep to the stabilizing solution; None when one
    does not, or when ``most`` steps do not converge (the doubling then). The steps converge
    quadratically: with c_i the largest change of step i, the error left after it is about
    c_i (c_i / c_(i-1))^2, and the iteration stops when that is below 1e-13 of P. LAPACK's
    routines directly: numpy's wrappers cost more than these small solves."""
    from scipy.linalg import lapack

    n, p = F.shape[0], R.shape[0]
    if lapack.dpotrf(Qd)[1]:
        return None
    I = np.eye(n * n)
    last = None  # the largest change of the step before
    for _ in range(most):
        L = F @ lapack.dgesv(P[:p, :p] + R, P[:p])[2].T
        Phi = F.copy()
        Phi[:, :p] -= L
        M = Qd + (L @ R) @ L.T
        X, info = lapack.dgesv(I - (Phi[:, None, :, None] * Phi[None, :, None, :]).reshape(n * n, n * n), M.reshape(-1, 1))[2:]
        X = X.reshape(n, n)
        if info or (last is None and lapack.dpotrf(X)[1]):  # (the later gains stabilize when the first does: Hewer)
            return None
        change = abs(X - P).max()
        left = change if last is None else change * min(1.0, change / max(last, 1e-300)) ** 2
        if left <= 1e-13 * abs(X).max():
            return 0.5 * (X + X.T)
        P, last = X, change
    return None


class SteadyLikelihood:
    """-2 log L / N of one record under the steady-state filter from the first sample (the gain of
    the discrete Riccati equation), x0 the first predicted state, for the noise covariances a
    search asks for (states.py): the model's discretization once, and each Riccati equation from
    the solution of the one before (steady_prediction_covariance's start). On a uniform grid; inf
    where the Riccati equation has no solution."""

    def __init__(self, A, B, t, u, y, x0, hold: str = "linear", forcing=None):
        self.F, self.w, self.h = _forcing(np.asarray(A, dtype=float), np.asarray(B, dtype=float), t, u, hold) if forcing is None else forcing
        self.y, self.x0 = np.asarray(y, dtype=float), np.asarray(x0, dtype=float)
        self.y_head = np.ascontiguousarray(self.y[:-1])
        self.last = None  # the last solution of the Riccati equation

    def __call__(self, Qd, R) -> float:
        """The criterion for Q_d (the process noise over one interval, process_noise) and R."""
        from scipy.linalg import lapack

        F, y, p = self.F, self.y, self.y.shape[1]
        P = steady_prediction_covariance(F, Qd, R, start=self.last)
        if P is None:
            return float("inf")
        self.last = P
        U, info = lapack.dpotrf(P[:p, :p] + R)  # S = U^T U
        if info:
            return float("inf")
        FK = F @ lapack.dpotrs(U, P[:p])[0].T  # the predictor's gain F K
        Phi = F.copy()
        Phi[:, :p] -= FK  # F (I - K C)
        with np.errstate(all="ignore"):
            xp = recursion(Phi, self.y_head @ FK.T + self.w, self.x0)  # x_(k+1|k) = F (I - K C) x_(k|k-1) + F K y_k + w_k
            nu = y - xp[:, :p]
            # log det S + mean nu^T S^-1 nu, the sum as trace(S^-1 nu^T nu)
            val = float(2.0 * np.log(U.diagonal()).sum() + lapack.dpotrs(U, nu.T @ nu)[0].trace() / len(y))
        return val if np.isfinite(val) else float("inf")


def steady_neg2_loglik(A, B, Qc, R, t, u, y, x0, hold: str = "linear", forcing=None) -> float:
    """-2 log L / N of the record under the steady-state filter (SteadyLikelihood) for Q_c and R.
    ``forcing``: (F, w, h) of _forcing, when the caller keeps it across calls."""
    f = SteadyLikelihood(A, B, t, u, y, x0, hold, forcing)
    return f(process_noise(np.asarray(A, dtype=float), Qc, f.h), R)


__all__ = ["COVARIANCE_BYTES", "KalmanRun", "SETTLED", "SteadyLikelihood", "kalman", "process_noise", "smoothed", "steady_neg2_loglik",
           "steady_prediction_covariance"]
