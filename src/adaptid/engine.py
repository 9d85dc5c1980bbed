r"""The adaptive observer: one engine for Section II (p = n) and Section III (p < n).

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
from dataclasses import dataclass, field, replace

import numpy as np

from .design import Design
from .errors import DataError, DesignError, DivergenceError, FitInterrupted, RunStopped
from .gains import GainMatrix
from .model import ModelStructure
from .prefilter import StreamPrefilter

U2_MODES = ("off", "constant", "adaptive")
INTEGRATORS = ("rk4", "euler")
ADAPTATION_SIGNALS = ("filtered", "measured")


@dataclass(frozen=True, eq=False)
class EngineSpec:
    """Every constant the per-sample work needs (what a compiled core receives).

    Shapes: A_H (n, n); L (n, p); B_bar (n, m); P (p, p); P_tilde (n, n);
    G_u2 = P~^-1 C^T (n, p); K (q, q); row, reg (q,) index arrays; x0_hat (n,).
    """

    model: ModelStructure
    A_H: np.ndarray
    L: np.ndarray
    B_bar: np.ndarray
    P: np.ndarray
    P_tilde: np.ndarray
    G_u2: np.ndarray
    K: GainMatrix  # (an array is turned into one)
    u2: str  # "off" | "constant" | "adaptive"
    kappa: float  # constant: sigma*/2; adaptive: sigma_bar_P~ (factor of ||A^_0 - L|| + 2)
    adaptation: str  # "filtered" | "measured"
    integrator: str  # "rk4" | "euler"
    projection: bool
    theta_max: float
    epsilon: float
    x0_hat: np.ndarray
    input_hold: str = "linear"  # "linear" | "zoh": u between samples, for RK4
    limit: float = 1e150  # |x^| or |estimate| beyond this counts as divergence
    theta0: np.ndarray = field(init=False)
    row: np.ndarray = field(init=False)
    reg: np.ndarray = field(init=False)
    idx_A: np.ndarray = field(init=False)  # entries of theta that belong to A
    idx_B: np.ndarray = field(init=False)  # entries of theta that belong to B
    flat_M: np.ndarray = field(init=False)  # where theta[idx_A] sits in vec(M), M = A^_0 - L (n x p)
    flat_B: np.ndarray = field(init=False)  # where theta[idx_B] sits in vec(B^) (n x m)

    def __post_init__(self) -> None:
        mdl = self.model
        if self.u2 not in U2_MODES:
            raise DesignError(f"u2 mode must be one of {U2_MODES}, got {self.u2!r}")
        if self.integrator not in INTEGRATORS:
            raise DesignError(f'observer.integrator must be "rk4" or "euler", got {self.integrator!r}')
        if self.input_hold not in ("linear", "zoh"):
            raise DesignError(f'observer.input_hold must be "linear" or "zoh", got {self.input_hold!r}')
        if self.adaptation not in ADAPTATION_SIGNALS:
            raise DesignError(f'observer.adaptation_signal must be "filtered" or "measured", got {self.adaptation!r}')
        if self.projection:
            if not (np.isfinite(self.theta_max) and self.theta_max > 0):
                raise DesignError(f"observer.projection.theta_max must be > 0, got {self.theta_max}")
            if not (np.isfinite(self.epsilon) and self.epsilon > 0):
                raise DesignError(f"observer.projection.epsilon must be > 0, got {self.epsilon}")
        if not isinstance(self.K, GainMatrix):
            K = np.asarray(self.K, dtype=float)
            if K.shape != (mdl.q, mdl.q):
                raise DesignError(f"the gain K must be {mdl.q}x{mdl.q}, got {K.shape}")
            object.__setattr__(self, "K", GainMatrix.from_dense(K, mdl.rows))
        x0 = np.asarray(self.x0_hat, dtype=float)
        if x0.shape != (mdl.n,) or not np.all(np.isfinite(x0)):
            raise DesignError(f"observer.x0_hat must be {mdl.n} finite numbers")
        object.__setattr__(self, "x0_hat", x0)
        isB = mdl.is_B
        object.__setattr__(self, "row", mdl.rows)
        object.__setattr__(self, "reg", mdl.regressor_index)
        object.__setattr__(self, "idx_A", np.nonzero(~isB)[0])
        object.__setattr__(self, "idx_B", np.nonzero(isB)[0])
        object.__setattr__(self, "flat_M", mdl.rows[~isB] * mdl.p + mdl.cols[~isB])
        object.__setattr__(self, "flat_B", mdl.rows[isB] * mdl.m + mdl.cols[isB] - mdl.n)
        object.__setattr__(self, "theta0", mdl.theta_of(mdl.A, mdl.B))

    def fingerprint(self) -> str:
        """A hash of every constant: states saved by one observer resume only in an identical one."""
        import hashlib

        h = hashlib.sha256()
        mdl = self.model
        for a in (mdl.A, mdl.B, mdl.rows, mdl.cols, self.A_H, self.L, self.B_bar, self.P, self.G_u2, self.x0_hat, np.asarray(self.K)):
            h.update(np.ascontiguousarray(a, dtype=float).tobytes())
        h.update(repr((mdl.n, mdl.m, mdl.p, self.u2, self.kappa, self.adaptation, self.integrator, self.input_hold,
                       self.projection, self.theta_max, self.epsilon)).encode())
        return h.hexdigest()[:32]

    @classmethod
    def from_design(
        cls,
        d: Design,
        K: "GainMatrix | np.ndarray",
        *,
        robust: bool,
        integrator: str = "rk4",
        adaptation: str | None = None,
        projection: tuple[float, float] | None = None,
        x0_hat: np.ndarray | None = None,
        input_hold: str = "linear",
        limit: float = 1e150,
    ) -> "EngineSpec":
        """Build the engine constants from a :class:`Design` and the gain K.

        ``robust`` turns the pseudo-control u2 on; for p = n it needs
        ``d.sigma_star`` (model.sigma_A given). ``adaptation`` is the signal s
        of the adaptation law: "filtered" (y^_f, default) or "measured" (y).
        ``projection`` is (theta_max, epsilon) or None.
        """
        mdl = d.model
        if robust:
            if mdl.full_state:
                if d.sigma_star is None:
                    raise DesignError("observer.robust = true with p = n needs model.sigma_A (Assumption 2.2)")
                u2, kappa = "constant", 0.5 * d.sigma_star
            else:
                u2, kappa = "adaptive", d.sigma_P
        else:
            u2, kappa = "off", 0.0
        C = mdl.C
        G_u2 = np.linalg.solve(d.P_tilde, C.T)
        if adaptation is None:
            adaptation = "filtered"
        th, ep = projection if projection is not None else (np.inf, np.inf)
        return cls(
            model=mdl,
            A_H=np.array(d.A_H),
            L=np.array(d.L),
            B_bar=np.array(d.B_bar),
            P=np.array(d.P),
            P_tilde=np.array(d.P_tilde),
            G_u2=G_u2,
            K=K,
            u2=u2,
            kappa=float(kappa),
            adaptation=adaptation,
            integrator=integrator,
            projection=projection is not None,
            theta_max=float(th),
            epsilon=float(ep),
            x0_hat=np.zeros(mdl.n) if x0_hat is None else np.asarray(x0_hat, dtype=float),
            input_hold=input_hold,
            limit=float(limit),
        )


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


# ---------------------------------------------------------------------------
# Streaming API and batch run
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class StepOutput:
    """Estimates at one sample time."""

    t: float
    x_hat: np.ndarray  # (n,)
    A_hat: np.ndarray  # (n, n) known entries filled in
    B_hat: np.ndarray  # (n, m)
    error: np.ndarray  # (p,) e = s - C x^ (NOTES §1)
    projection_active: bool  # during the interval that ended at t
    projection_clipped: bool  # theta was scaled back onto the set at t (clip_to_set)


@dataclass(frozen=True, eq=False)
class ObserverState:
    """Everything an :class:`Observer` needs to resume exactly where it was."""

    t: float | None
    x_hat: np.ndarray
    theta: np.ndarray  # deviation from the initial values
    last: tuple[np.ndarray, np.ndarray, np.ndarray] | None  # (s_f, s_a, u) at t
    prefilter: dict | None


@dataclass(frozen=True, eq=False)
class Truth:
    """Known true parameters (and optionally states) to evaluate V(t) of Eq. (8)/(23)."""

    A: np.ndarray
    B: np.ndarray
    x: np.ndarray | None = None  # (N, n) true states at the sample times


@dataclass(frozen=True, eq=False)
class ObserverResult:
    """Batch result of :meth:`Observer.run`; all arrays are indexed by sample.

    theta holds the unknown entries (absolute values, in model.parameter_names()
    order); A_hat and B_hat are the full matrices with the known entries filled in.
    """

    model: ModelStructure
    t: np.ndarray  # (N,)
    x_hat: np.ndarray  # (N, n)
    theta: np.ndarray  # (N, q)
    error: np.ndarray  # (N, p) e = s - C x^
    projection_active: np.ndarray  # (N,) bool, during the interval ending at the sample
    projection_clipped: np.ndarray  # (N,) bool, theta scaled back onto the set at the sample
    V: np.ndarray | None  # (N,) Lyapunov function Eq. (8) / (23), when the truth is known

    @property
    def A_hat(self) -> np.ndarray:
        """(N, n, n) estimate of A over time."""
        return self.model.matrices_of(self.theta)[0]

    @property
    def B_hat(self) -> np.ndarray:
        """(N, n, m) estimate of B over time."""
        return self.model.matrices_of(self.theta)[1]

    @property
    def samples(self) -> int:
        return len(self.t)


def _jsonable_state(d: dict) -> dict:
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}


def blowup(spec: EngineSpec, x: np.ndarray, theta: np.ndarray) -> str | None:
    """The first estimate that is non-finite or beyond spec.limit, as 'name = value'; else None."""
    lim = spec.limit
    for i, v in enumerate(x):
        if not (np.isfinite(v) and abs(v) <= lim):
            return f"x^_{i + 1} = {v:.3g}"
    absolute = spec.theta0 + theta
    ok = np.isfinite(absolute) & (np.abs(absolute) <= lim)
    if not np.all(ok):
        k = int(np.argmax(~ok))
        return f"{spec.model.parameter_names()[k]} = {absolute[k]:.3g}"
    return None


def divergence_message(what: str, t: float, index: int | None) -> str:
    where = f"t = {float(t):g} s" + ("" if index is None else f" (sample {index + 1})")
    return (
        f"the estimates diverged at {where}: {what}; the gains are too high for the sample time, "
        "or the data do not excite the parameters"
    )


def result_arrays(model: ModelStructure, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Empty x^ (N, n), theta (N, q) and e (N, p) for a run of N samples."""
    return np.empty((N, model.n)), np.empty((N, model.q)), np.empty((N, model.p))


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

    def run(self, t, y, y_f, u):
        N = len(t)
        xs, ths, errs = result_arrays(self.spec.model, N)
        act = np.zeros(N, dtype=bool)
        clip = np.zeros(N, dtype=bool)
        k = 0
        try:
            for k in range(N):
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


BACKENDS = ("c", "numpy")


class Observer:
    """Streaming adaptive observer.

    >>> obs = Observer(spec)                      # doctest: +SKIP
    >>> out = obs.step(t, y, u)                   # one sample -> StepOutput
    >>> snapshot = obs.copy()                     # independent copy of the state

    ``step(t, y, u, y_f=None)``: y is the measurement of the first p states,
    u the input; y_f the recorded estimate y^_f of that sample. When y_f is
    None the observer's own causal prefilter makes it, filtering u too when
    so configured (without a prefilter y_f = y).
    The first sample after :meth:`reset` only starts the observer at x^_0.

    ``backend``: "c" (default) runs the per-sample work in the compiled core;
    "numpy" in the NumPy reference. Both give the same results to rounding.
    """

    def __init__(self, spec: EngineSpec, prefilter: StreamPrefilter | None = None, backend: str = "c") -> None:
        if backend not in BACKENDS:
            raise DesignError(f'backend must be "c" or "numpy", got {backend!r}')
        self.spec = spec
        self.backend = backend
        self._prefilter = prefilter
        if backend == "c":
            from .cbackend import CCore

            self._core = CCore(spec)
        else:
            self._core = NumpyCore(spec)
        self.reset()

    # -- state -------------------------------------------------------------
    def reset(self) -> None:
        """Back to no sample seen, x^ = x^_0, estimates at their initial values."""
        self._core.reset()
        if self._prefilter is not None:
            self._prefilter.reset()

    def copy(self) -> "Observer":
        """An independent observer in the same state."""
        other = copy.copy(self)
        other._core = self._core.copy()
        other._prefilter = copy.deepcopy(self._prefilter)
        return other

    def get_state(self) -> ObserverState:
        mdl = self.spec.model
        s = self._core.get_state()
        n, q, p = mdl.n, mdl.q, mdl.p
        o = 2 + n + q
        last = None if not s[0] else (s[o : o + p].copy(), s[o + p : o + 2 * p].copy(), s[o + 2 * p :].copy())
        return ObserverState(
            t=float(s[1]) if s[0] else None,
            x_hat=s[2 : 2 + n].copy(),
            theta=s[2 + n : o].copy(),
            last=last,
            prefilter=None if self._prefilter is None else self._prefilter.get_state(),
        )

    def set_state(self, state: ObserverState) -> None:
        mdl = self.spec.model
        if state.last is None:
            flat = np.concatenate([[0.0, 0.0], state.x_hat, state.theta, np.zeros(2 * mdl.p + mdl.m)])
        else:
            flat = np.concatenate([[1.0, state.t], state.x_hat, state.theta, *state.last])
        self._core.set_state(flat)
        if self._prefilter is not None and state.prefilter is not None:
            self._prefilter.set_state(state.prefilter)

    def save_state(self, path, extra: dict | None = None) -> None:
        """Write the complete state to a file (JSON; floats round-trip exactly),
        written to a temporary name and renamed, so a crash leaves the old file.
        ``extra``: small JSON-able values that travel with the state."""
        import json
        import os

        st = self.get_state()
        data = {
            "extra": extra or {},
            "adaptid_observer_state": 1,
            "fingerprint": self.spec.fingerprint(),
            "t": st.t,
            "x_hat": st.x_hat.tolist(),
            "theta": st.theta.tolist(),
            "last": None if st.last is None else [a.tolist() for a in st.last],
            "prefilter": None if st.prefilter is None else _jsonable_state(st.prefilter),
        }
        tmp = f"{path}.tmp"
        try:
            with open(tmp, "w", encoding="utf-8") as f:
                json.dump(data, f)
            os.replace(tmp, path)
        except OSError as e:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise DataError(f"{path}: cannot write the observer state ({e.strerror})") from None

    def load_state(self, path) -> dict:
        """Resume from a file written by :meth:`save_state` for the same configuration;
        returns the ``extra`` values saved with it."""
        import json

        try:
            with open(path, encoding="utf-8") as f:
                data = json.load(f)
        except FileNotFoundError:
            raise DataError(f"{path}: no such state file") from None
        except IsADirectoryError:
            raise DataError(f"{path}: is a directory, not a state file") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
            raise DataError(f"{path}: not an observer state file ({type(e).__name__})") from None
        if not isinstance(data, dict) or data.get("adaptid_observer_state") != 1:
            raise DataError(f"{path}: not an observer state file")
        if data.get("fingerprint") != self.spec.fingerprint():
            raise DataError(f"{path}: the state was saved by an observer with another configuration")
        try:
            last = None if data["last"] is None else tuple(np.array(a, dtype=float) for a in data["last"])
            pre = data["prefilter"]
            if pre is not None:
                pre = {k: (None if v is None else (np.array(v, dtype=float) if isinstance(v, list) else float(v))) for k, v in pre.items()}
            state = ObserverState(
                t=None if data["t"] is None else float(data["t"]),
                x_hat=np.array(data["x_hat"], dtype=float),
                theta=np.array(data["theta"], dtype=float),
                last=last,
                prefilter=pre,
            )
        except (KeyError, TypeError, ValueError) as e:
            raise DataError(f"{path}: damaged observer state file ({e})") from None
        mdl = self.spec.model
        sizes = state.x_hat.shape == (mdl.n,) and state.theta.shape == (mdl.q,)
        if state.last is not None:
            sizes &= [a.shape for a in state.last] == [(mdl.p,), (mdl.p,), (mdl.m,)]
        if not sizes:
            raise DataError(f"{path}: damaged observer state file (array sizes)")
        try:
            self.set_state(state)
        except DataError as e:
            raise DataError(f"{path}: {e}") from None
        extra = data.get("extra", {})
        return extra if isinstance(extra, dict) else {}

    @property
    def theta(self) -> np.ndarray:
        """Current unknown entries (absolute values)."""
        return self.spec.theta0 + self._core.theta

    @property
    def x_hat(self) -> np.ndarray:
        return self._core.x.copy()

    # -- one sample ----------------------------------------------------------
    def step(self, t: float, y, u, y_f=None) -> StepOutput:
        """Feed one sample; returns the estimates at time t. With a bias column
        (ModelStructure.with_bias) u may hold only the measured inputs: the 1 is appended (with_one)."""
        mdl = self.spec.model
        y = _vector("y", y, mdl.p)
        u = _vector("u", mdl.with_one(u), mdl.m)
        t = float(t)
        if not np.isfinite(t):
            raise DataError(f"sample time is not finite: {t!r}")
        last = self._core.t
        if last is not None and not t > last:  # before the prefilter moves
            raise DataError(f"sample times must increase: t = {t!r} after {last!r}")
        if y_f is not None:
            y_f = _vector("y_f", y_f, mdl.p)
        elif self._prefilter is not None:
            y_f, u = self._prefilter.step(t, y, u)
        else:
            y_f = y
        active, clipped = self._core.advance(t, y, y_f, u)
        A, B = mdl.matrices_of(self.theta)
        return StepOutput(t, self._core.x.copy(), A, B, self._core.error(), active, clipped)

    def hold(self, t: float, y, u) -> None:
        """Move to the sample at t without integrating (a gap in the data): x^
        and the estimates are held, the next interval starts at this sample, and
        the causal prefilter restarts here."""
        mdl = self.spec.model
        y = _vector("y", y, mdl.p)
        u = _vector("u", mdl.with_one(u), mdl.m)
        if self._prefilter is not None:
            self._prefilter.reset()
            y_f, u = self._prefilter.step(float(t), y, u)
        else:
            y_f = y
        s = self._core.get_state()
        n, q = mdl.n, mdl.q
        s_a = y_f if self.spec.adaptation == "filtered" else y
        s = np.concatenate([[1.0, float(t)], s[2 : 2 + n + q], y_f, s_a, u])
        self._core.set_state(s)

    def feed(self, t, y, u):
        """Continue the stream with a block of samples (no reset): the same as
        calling :meth:`step` on each, returned as arrays
        (x^ (N, n), theta (N, q) absolute, e (N, p), projection active, clipped).
        The samples must already be valid (finite, increasing times)."""
        t = np.asarray(t, dtype=float)
        y = np.asarray(y, dtype=float)
        u = self.spec.model.with_one(np.asarray(u, dtype=float), record=True)
        y_f, u = self._prefilter_record(t, y, u)
        try:
            xs, ths, errs, act, clip = self._core.run(t, y, y_f, u)
        except RunStopped as e:
            if e.arrays is not None:
                e.partial = (e.arrays[0], self.spec.theta0 + e.arrays[1])  # up to the failing sample
            raise
        return xs, self.spec.theta0 + ths, errs, act, clip

    def _prefilter_record(self, t, y, u):
        """(y_f, u) of a block through the causal prefilter, sample by sample; (y, u) without one."""
        if self._prefilter is None:
            return y, u
        y_f = np.empty_like(y)
        u = u.copy()
        for k in range(len(t)):
            y_f[k], u[k] = self._prefilter.step(float(t[k]), y[k], u[k])
        return y_f, u

    # -- whole record ----------------------------------------------------------
    def run(self, t, y, u, y_f=None, truth: Truth | None = None, theta_start=None, x_start=None) -> ObserverResult:
        """Reset, then feed a whole record sample by sample (the same step).

        t (N,), y (N, p), u (N, m), optional y_f (N, p). With ``truth`` the
        Lyapunov function V(t) is evaluated. ``theta_start`` (deviation from the
        initial values, q) and ``x_start`` (n) replace the reset values, for a
        run that continues from an earlier one (another pass over the record).
        """
        mdl = self.spec.model
        t = np.asarray(t, dtype=float)
        if t.ndim != 1 or len(t) < 2:
            raise DataError(f"a record needs at least 2 samples, got {t.size}")
        y = _record("y", y, len(t), mdl.p)
        u = _record("u", mdl.with_one(u, record=True), len(t), mdl.m)
        if y_f is not None:
            y_f = _record("y_f", y_f, len(t), mdl.p)
        if not np.all(np.isfinite(t)):
            raise DataError("sample times contain a value that is not finite")
        if not np.all(np.diff(t) > 0):
            k = int(np.argmax(~(np.diff(t) > 0)))
            raise DataError(f"sample times must increase: sample {k + 2} (t = {t[k + 1]!r}) follows t = {t[k]!r}")
        self.reset()
        if theta_start is not None or x_start is not None:
            st = self._core.get_state()
            n, q = mdl.n, mdl.q
            if x_start is not None:
                st[2 : 2 + n] = x_start
            if theta_start is not None:
                st[2 + n : 2 + n + q] = theta_start
            self._core.set_state(st)
        if y_f is None:
            y_f, u = self._prefilter_record(t, y, u)
        try:
            xs, ths, errs, act, clip = self._core.run(t, y, y_f, u)
        except RunStopped as e:
            k = e.index
            if e.arrays is not None and k >= 1:
                xs, ths, errs, act, clip = e.arrays
                tr = None if truth is None else replace(truth, x=None if truth.x is None else truth.x[:k])
                V = None if tr is None else lyapunov(self.spec, t[:k], xs, ths, errs, tr)
                e.partial = ObserverResult(mdl, t[:k], xs, self.spec.theta0 + ths, errs, act, clip, V)
            raise
        V = None if truth is None else lyapunov(self.spec, t, xs, ths, errs, truth)
        return ObserverResult(mdl, t, xs, self.spec.theta0 + ths, errs, act, clip, V)


def lyapunov(spec: EngineSpec, t, x_hat, theta_dev, error, truth: Truth) -> np.ndarray | None:
    """V(t) of Eq. (8) (p = n) or Eq. (23) (p < n), with the parameter term in
    the metric of K: V = e^T P e + theta~^T K^-1 theta~, theta~ = theta* - theta.

    Eq. (23) needs the full state error x - x^, so for p < n it is returned only
    when truth.x is given.
    """
    mdl = spec.model
    theta_star = mdl.theta_of(truth.A, truth.B) - spec.theta0
    dth = theta_star[None, :] - theta_dev
    Kinv_dth = spec.K.solve(dth)
    par = np.einsum("ij,ij->i", dth, Kinv_dth)
    if mdl.full_state:
        st = np.einsum("ij,jk,ik->i", error, spec.P, error)
    else:
        if truth.x is None:
            return None
        e = np.asarray(truth.x, dtype=float) - x_hat
        st = np.einsum("ij,jk,ik->i", e, spec.P_tilde, e)
    return st + par


def _vector(name: str, v, size: int) -> np.ndarray:
    arr = np.asarray(v, dtype=float).reshape(-1)
    if arr.shape != (size,):
        raise DataError(f"{name} must have {size} entries, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{name} contains a value that is not finite")
    return arr


def _record(name: str, v, N: int, size: int) -> np.ndarray:
    arr = np.asarray(v, dtype=float)
    if arr.ndim == 1 and size == 1:
        arr = arr[:, None]
    if arr.shape != (N, size):
        raise DataError(f"{name} must have shape ({N}, {size}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        k = int(np.argmax(~np.all(np.isfinite(arr), axis=1)))
        raise DataError(f"{name} contains a value that is not finite at sample {k + 1}")
    return arr
