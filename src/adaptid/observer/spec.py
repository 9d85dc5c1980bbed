"""Every constant the per-sample work needs, the results it returns, and the interface of a backend.

Both backends, the NumPy reference (reference.py) and the C core (compiled.py),
implement :class:`Core` and import only this module; the :class:`~adaptid.observer.observer.Observer`
facade picks one by name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..errors import DesignError
from ..model.design import Design
from ..model.gains import GainMatrix
from ..model.structure import ModelStructure

U2_MODES = ("off", "constant", "adaptive")
INTEGRATORS = ("rk4", "euler")
ADAPTATION_SIGNALS = ("filtered", "measured")


@dataclass(frozen=True, eq=False)
class EngineSpec:
    """Every constant the per-sample work needs (what a compiled core receives).

    Shapes: A_H (n, n); L (n, p); B_bar (n, m); P (p, p); P_tilde (n, n);
    G_u2 = P~^-1 C^T (n, p); K (q, q); row, reg (q,) index arrays; x0_hat (n,).

    Attributes
    ----------
    model
        the plant's structure (ModelStructure)
    u2
        "off" | "constant" | "adaptive"
    kappa
        constant: sigma*/2; adaptive: sigma_bar_P~ (factor of ||A^_0 - L|| + 2)
    adaptation
        "filtered" | "measured"
    integrator
        "rk4" | "euler"
    projection
        whether the projection Proj_K is on (Section III)
    theta_max
        the radius of the projection's set K
    epsilon
        the width of the projection's boundary layer
    input_hold
        "linear" | "zoh": u between samples, for RK4
    limit
        |x^| or |estimate| beyond this counts as divergence
    theta0
        (q,) the initial values of the unknown entries
    idx_A
        entries of theta that belong to A
    idx_B
        entries of theta that belong to B
    flat_M
        where theta[idx_A] sits in vec(M), M = A^_0 - L (n x p)
    flat_B
        where theta[idx_B] sits in vec(B^) (n x m)
    """

    model: ModelStructure
    A_H: np.ndarray
    L: np.ndarray
    B_bar: np.ndarray
    P: np.ndarray
    P_tilde: np.ndarray
    G_u2: np.ndarray
    K: GainMatrix  # (an array is turned into one)
    u2: str
    kappa: float
    adaptation: str
    integrator: str
    projection: bool
    theta_max: float
    epsilon: float
    x0_hat: np.ndarray
    input_hold: str = "linear"
    limit: float = 1e150
    theta0: np.ndarray = field(init=False)
    row: np.ndarray = field(init=False)
    reg: np.ndarray = field(init=False)
    idx_A: np.ndarray = field(init=False)
    idx_B: np.ndarray = field(init=False)
    flat_M: np.ndarray = field(init=False)
    flat_B: np.ndarray = field(init=False)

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



@dataclass(frozen=True, eq=False)
class StepOutput:
    """Estimates at one sample time.

    Attributes
    ----------
    t
        the sample time
    x_hat
        (n,)
    A_hat
        (n, n) known entries filled in
    B_hat
        (n, m)
    error
        (p,) e = s - C x^ (NOTES §1)
    projection_active
        during the interval that ended at t
    projection_clipped
        theta was scaled back onto the set at t (clip_to_set)
    """

    t: float
    x_hat: np.ndarray
    A_hat: np.ndarray
    B_hat: np.ndarray
    error: np.ndarray
    projection_active: bool
    projection_clipped: bool


@dataclass(frozen=True, eq=False)
class ObserverState:
    """Everything an :class:`Observer` needs to resume exactly where it was.

    Attributes
    ----------
    t
        the time of the last sample processed (None before the first)
    x_hat
        (n,) the state estimate at t
    theta
        deviation from the initial values
    last
        (s_f, s_a, u) at t
    prefilter
        the causal prefilter's state, when one runs
    """

    t: float | None
    x_hat: np.ndarray
    theta: np.ndarray
    last: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    prefilter: dict | None


@dataclass(frozen=True, eq=False)
class Truth:
    """Known true parameters (and optionally states) to evaluate V(t) of Eq. (8)/(23).

    Attributes
    ----------
    A
        (n, n) the true A
    B
        (n, m) the true B
    x
        (N, n) true states at the sample times
    """

    A: np.ndarray
    B: np.ndarray
    x: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class ObserverResult:
    """Batch result of :meth:`Observer.run`; all arrays are indexed by sample.

    theta holds the unknown entries (absolute values, in model.parameter_names()
    order); A_hat and B_hat are the full matrices with the known entries filled in.

    Attributes
    ----------
    t
        (N,)
    x_hat
        (N, n)
    error
        (N, p) e = s - C x^
    projection_active
        (N,) bool, during the interval ending at the sample
    projection_clipped
        (N,) bool, theta scaled back onto the set at the sample
    V
        (N,) Lyapunov function Eq. (8) / (23), when the truth is known
    """

    model: ModelStructure
    t: np.ndarray
    x_hat: np.ndarray
    theta: np.ndarray  # (N, q)
    error: np.ndarray
    projection_active: np.ndarray
    projection_clipped: np.ndarray
    V: np.ndarray | None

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
        """The samples processed (N)."""
        return len(self.t)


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



class Core(Protocol):
    """What a backend implements: the per-sample state (x^, the deviation theta of the unknown
    entries from their initial values, the last sample) and its integration."""

    spec: EngineSpec
    t: float | None  # time of the last sample, None before the first

    def reset(self) -> None:
        """Back to no sample seen, x^ = x^_0, theta = 0."""

    @property
    def x(self) -> np.ndarray:
        """(n,) x^ at the last sample."""

    def error(self) -> np.ndarray:
        """(p,) e = s - C x^ at the last sample (NOTES §1)."""

    def advance(self, t: float, y: np.ndarray, y_f: np.ndarray, u: np.ndarray) -> tuple[bool, bool]:
        """Integrate to the sample at t; (projection active, theta clipped). On an error the state is unchanged."""

    def run(self, t, y, y_f, u, progress=None):
        """A block of samples: (x^ (N, n), theta (N, q), e (N, p), active (N,), clipped (N,));
        ``progress`` (the share done), when given, is told on the way."""

    def get_state(self) -> np.ndarray:
        """[started, t, x^ (n), theta (q), y^_f (p), s (p), u (m)]."""

    def set_state(self, s: np.ndarray) -> None:
        """Restore a state of get_state."""

    def copy(self) -> "Core":
        """An independent backend in the same state."""
