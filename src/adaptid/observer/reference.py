r"""The NumPy reference of the per-sample work: one engine for Section II (p = n) and Section III (p < n).

Observer, Eq. (17) (Eq. (2) is its case p = n, C = I, L = A_H - A_bar):

    x^' = A_bar x^ + B_bar u + A^_0 y^_f + B^_0 u + L (C x^ - y^_f) - u2
        = A_H x^ + (A^_0 - L) y^_f + (B_bar + B^_0) u - u2,     A_H = A_bar + L C.

Adaptation, Eq. (4) / Eq. (21), as one law for the unknown entries theta
(gains.py):

    theta' = Proj_K(theta, g),   g_k = (P e)_{i_k} phi_{j_k},   phi = [s; u],

Sign convention (NOTES §1): the error signal is *measurement minus estimate*,

    e = s - C x^      (Section II: e^ = x^_f - x^; Section III: y~ = y - y^),

the only sign for which "uncnty. term 1" cancels "adap. term 1" in Eq. (9)
and Eq. (24). s is the filtered measurement y^_f for Section II (Eq. 4) and
the measurement y for Section III (Eq. 21) as the paper writes them;
``adaptation`` selects either, and adaptid uses y^_f for both by default
(with noise, y in both e and phi biases the estimates, docs/theory.md).

Pseudo-control (robust mode). With the observer's "- u2":

    Section II:  u2 = -(sigma*/2) P^-1 e^          (below Eq. 12),
    Section III: u2 = -sigma~* P~^-1 C^T y~        (below Eq. 27),
                 sigma~* = sigma_bar_P~ (||A^_0 - L|| + 2), recomputed each
                 evaluation with the Frobenius norm (an upper bound of the
                 2-norm, so the bound of Eq. 27 still holds).

Both pull x^ towards the measurement. Noise-free special case (Sec. II-G):
u2 = 0 and x^_f = the measurement.

Projection (Definition 3.9 with the correction of NOTES §6, in the metric of
K so that Property 3.10 holds for any SPD gain): with theta the deviation of
the unknown entries from their initial values,
G(theta) = (theta^T theta - theta_max^2) / epsilon,

    Proj_K(theta, g) = K g - K theta (theta^T K g) min(G, 1) / (theta^T K theta)
                       if G >= 0 and theta^T K g > 0,   else K g,

which keeps theta^T theta <= theta_max^2 + epsilon (G <= 1) in continuous
time. The cap min(G, 1) changes nothing there; it matters only where an RK4
stage is evaluated outside the set, where G > 1 would turn the removed outward
velocity into a large inward one (a stiff, unstable step). A step
of the sampled-data integration can still end outside when the adaptation is
fast compared with the sample time; :func:`clip_to_set` then scales theta back
onto the boundary (Euclidean projection onto the ball), and the result records it.

Between samples the ODE is integrated with classical RK4, the measurements
and u linear between samples (default; ``input_hold = "zoh"`` holds u at the
sample instead, for step and PRBS inputs), or with forward Euler holding
them at the sample (for comparison, NOTES §2). Sample times may be
non-uniform.

The streaming :class:`Observer` is the primitive; :meth:`Observer.run` is a
loop over the same step and returns an :class:`ObserverResult`.
"""

from __future__ import annotations

import copy

import numpy as np

from ..errors import DataError, DivergenceError, FitInterrupted
from .spec import EngineSpec, blowup, divergence_message, result_arrays

# ---------------------------------------------------------------------------
# Per-sample work. The names mirror a compiled core: derivative, projection,
# step_rk4, step_euler.
# ---------------------------------------------------------------------------


def estimate_matrices(spec: EngineSpec, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """M = A^_0 - L (n, p) and B^ = B_bar + B^_0 (n, m) for the deviation theta."""
    mdl = spec.model
    M = -spec.L.ravel()
    M[spec.flat_M] += theta[spec.idx_A]
    Bh = spec.B_bar.ravel().copy()
    Bh[spec.flat_B] += theta[spec.idx_B]
    return M.reshape(mdl.n, mdl.p), Bh.reshape(mdl.n, mdl.m)


def projection(spec: EngineSpec, theta: np.ndarray, Kg: np.ndarray) -> tuple[np.ndarray, bool]:
    """Proj_K(theta, g) of Definition 3.9 (NOTES §6), given Kg = K g."""
    G = (theta @ theta - spec.theta_max**2) / spec.epsilon
    if G >= 0.0:
        c = theta @ Kg  # proportional to grad G^T K g (K symmetric)
        if c > 0.0:
            Kth = spec.K @ theta
            # G <= 1 on the set; an RK4 stage can evaluate outside it, where G > 1
            # would reverse the outward velocity instead of removing it
            return Kg - Kth * (c * min(G, 1.0) / (theta @ Kth)), True
    return Kg, False


def derivative(
    spec: EngineSpec,
    x_hat: np.ndarray,
    theta: np.ndarray,
    s_f: np.ndarray,
    s_a: np.ndarray,
    u: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Right-hand side of Eq. (17)/(2) and Eq. (21)/(4).

    s_f: filtered measurement y^_f (p,) entering the observer; s_a: signal of
    the adaptation law (p,), y^_f or y; u: input (m,). Returns
    (x^', theta', projection active).
    """
    p = spec.model.p
    M, Bh = estimate_matrices(spec, theta)
    e = s_a - x_hat[:p]  # NOTES §1: measurement minus estimate
    dx = spec.A_H @ x_hat + M @ s_f + Bh @ u
    if spec.u2 == "constant":  # -u2 = +(sigma*/2) P^-1 e^  (below Eq. 12)
        dx = dx + spec.kappa * (spec.G_u2 @ e)
    elif spec.u2 == "adaptive":  # -u2 = +sigma~* P~^-1 C^T y~  (below Eq. 27)
        sigma_tilde = spec.kappa * (np.sqrt(np.sum(M * M)) + 2.0)
        dx = dx + sigma_tilde * (spec.G_u2 @ e)
    Pe = spec.P @ e
    phi = np.concatenate((s_a, u))
    g = Pe[spec.row] * phi[spec.reg]  # Eq. (4) / (21): P e phi^T at the unknown entries
    Kg = spec.K @ g
    if spec.projection:
        dtheta, active = projection(spec, theta, Kg)
    else:
        dtheta, active = Kg, False
    return dx, dtheta, active


def step_rk4(spec, x_hat, theta, h, sa, sb):
    """Classical RK4 over one interval of length h; sa, sb = (s_f, s_a, u) at its ends,
    linear in between (the midpoint value is their mean); with ``input_hold =
    "zoh"`` u stays at its value in sa over the interval."""
    sm = tuple(0.5 * (a + b) for a, b in zip(sa, sb))
    if spec.input_hold == "zoh":
        sm = (sm[0], sm[1], sa[2])
        sb = (sb[0], sb[1], sa[2])
    k1x, k1t, a1 = derivative(spec, x_hat, theta, *sa)
    k2x, k2t, a2 = derivative(spec, x_hat + 0.5 * h * k1x, theta + 0.5 * h * k1t, *sm)
    k3x, k3t, a3 = derivative(spec, x_hat + 0.5 * h * k2x, theta + 0.5 * h * k2t, *sm)
    k4x, k4t, a4 = derivative(spec, x_hat + h * k3x, theta + h * k3t, *sb)
    x_new = x_hat + (h / 6.0) * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
    t_new = theta + (h / 6.0) * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
    return x_new, t_new, (a1 or a2 or a3 or a4)


def step_euler(spec, x_hat, theta, h, sa, sb):
    """Forward Euler over one interval, the signals held at the first sample."""
    dx, dt, active = derivative(spec, x_hat, theta, *sa)
    return x_hat + h * dx, theta + h * dt, active


def clip_to_set(spec: EngineSpec, theta: np.ndarray) -> tuple[np.ndarray, bool]:
    """Sampled-data guard of the projection: if a step ended outside
    theta^T theta <= theta_max^2 + epsilon (the set Proj keeps in continuous
    time, G <= 1), scale theta back onto its boundary."""
    lim = spec.theta_max**2 + spec.epsilon
    r2 = theta @ theta
    if r2 > lim:
        return theta * np.sqrt(lim / r2), True
    return theta, False


_STEPPERS = {"rk4": step_rk4, "euler": step_euler}


class NumpyCore:
    """The per-sample work in NumPy: the readable reference of the C core.

    Holds x^, the deviation theta and the last sample; ``advance`` integrates
    from the last sample to a new one.
    """

    def __init__(self, spec: EngineSpec) -> None:
        self.spec = spec
        self._step = _STEPPERS[spec.integrator]
        self.reset()

    def reset(self) -> None:
        self.t: float | None = None
        self.x = self.spec.x0_hat.copy()
        self.theta = np.zeros(self.spec.model.q)
        self.last: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def error(self) -> np.ndarray:
        return self.last[1] - self.x[: self.spec.model.p]

    def advance(self, t: float, y: np.ndarray, y_f: np.ndarray, u: np.ndarray) -> tuple[bool, bool]:
        """Integrate to the sample at t; returns (projection active, theta clipped).
        On an error the state is unchanged."""
        spec = self.spec
        sample = (y_f, y_f if spec.adaptation == "filtered" else y, u)
        active = clipped = False
        if self.t is not None:
            h = t - self.t
            if not h > 0.0:
                raise DataError(f"sample times must increase: t = {t!r} after {self.t!r}")
            x, theta, active = self._step(spec, self.x, self.theta, h, self.last, sample)
            if spec.projection:
                theta, clipped = clip_to_set(spec, theta)
            bad = blowup(spec, x, theta)
            if bad is not None:
                raise DivergenceError(divergence_message(bad, t, None), -1, float(t), what=bad)
            self.x, self.theta = x, theta
        self.t = t
        self.last = sample
        return active, clipped

    def run(self, t, y, y_f, u, progress=None):
        """The record sample by sample; ``progress`` (share done) is told 20 times on the way."""
        N = len(t)
        xs, ths, errs = result_arrays(self.spec.model, N)
        act = np.zeros(N, dtype=bool)
        clip = np.zeros(N, dtype=bool)
        k = 0
        tick = max(1, -(-N // 20))
        try:
            for k in range(N):
                if progress is not None and k and k % tick == 0:
                    progress(k / N)
                act[k], clip[k] = self.advance(float(t[k]), y[k], y_f[k], u[k])
                xs[k] = self.x
                ths[k] = self.theta
                errs[k] = self.error()
        except DivergenceError as e:
            stop = DivergenceError(divergence_message(e.what, t[k], k), k, float(t[k]), what=e.what)
            stop.arrays = (xs[:k], ths[:k], errs[:k], act[:k], clip[:k])
            raise stop from None
        except KeyboardInterrupt:
            stop = FitInterrupted(f"interrupted at t = {float(t[k]):g} s (sample {k + 1})", k, float(t[k]))
            stop.arrays = (xs[:k], ths[:k], errs[:k], act[:k], clip[:k])
            raise stop from None
        return xs, ths, errs, act, clip

    def get_state(self) -> np.ndarray:
        """[started, t, x^ (n), theta (q), y^_f (p), s (p), u (m)], as the C core."""
        mdl = self.spec.model
        if self.last is None:
            return np.concatenate([[0.0, 0.0], self.x, self.theta, np.zeros(2 * mdl.p + mdl.m)])
        return np.concatenate([[1.0, self.t], self.x, self.theta, *self.last])

    def set_state(self, s: np.ndarray) -> None:
        mdl = self.spec.model
        n, q, p = mdl.n, mdl.q, mdl.p
        s = np.asarray(s, dtype=float)
        if not np.all(np.isfinite(s)):
            raise DataError("observer state contains a value that is not finite")
        self.x = s[2 : 2 + n].copy()
        self.theta = s[2 + n : 2 + n + q].copy()
        if s[0]:
            o = 2 + n + q
            self.t = float(s[1])
            self.last = (s[o : o + p].copy(), s[o + p : o + 2 * p].copy(), s[o + 2 * p :].copy())
        else:
            self.t, self.last = None, None

    def copy(self) -> "NumpyCore":
        return copy.deepcopy(self)

