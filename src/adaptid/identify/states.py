"""State estimates from the identified model: Kalman filter and RTS smoother (kalman.py).

The observer's x^ (Eq. 2 / Eq. 17) tracks the states while the parameters adapt; with
measurement noise it carries the noise through its gain. Once the model is identified, the
best linear estimate of the states given that model is the Kalman filter (causal, x_(k|k)) and
the Rauch-Tung-Striebel smoother (offline, x_(k|N)). This module estimates them for a fit:

- the model: the fit's returned estimates (FitResult.A_est, B_est);
- the noise covariances, unless given: R (p, p) and Q_c (n, n), both diagonal (above
  SHARED_ABOVE states, one factor on each reference), by maximum likelihood of the innovations (the steady-state filter's -2 log L, kalman.SteadyLikelihood,
  minimized over log R_jj and log Q_c,ii by Nelder-Mead within NOISE_RANGE decades of a
  reference: the measurement noise from the outputs' fourth differences, auto.noise_estimate,
  and a process noise whose one-sample standard deviation is 1 % of each state's);
- the prior of the first state: the model's least-squares initial state (simulation.lti),
  with each state's variance over the record as its variance.

The standard deviations include the uncertainty of the estimated entries of A and B when their
covariance is known (the output-error refinement's, to first order: each state's sensitivity to
each entry), or the process noise that the likelihood-ratio test left out of the estimate,
whichever adds more (both explain the same error of the model); not accounted for: the uncertainty of the noise covariances; noise on the measured input enters only
as far as it looks like process noise (B du is white process noise for white du).

Checks without a truth (StateEstimate.checks): the standardized innovations are white (the
Ljung-Box test over lags 1..LAGS, p-value above WHITE_P) and their normalized squared
errors are consistent (the mean NIS within the chi-square band of its mean).

estimate_states runs in two parts: filter_states (the noise covariances, the filter and the
checks: all that the checks need, and the verdict stops there) and complete_states (the
smoother, and the bands' filter runs: the one with the process noise the test left out, and one
per estimated entry for the parameters' term).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .kalman import KalmanRun, SteadyLikelihood, kalman, smoothed
from ..simulation.lti import effective_hold, simulate_model, uniform_grid

NOISE_RANGE = (-12.0, 6.0)  # decades around the reference noise that the likelihood search covers
LAGS = 20  # autocorrelation lags of the whiteness check
WHITE_P = 1e-3  # the whiteness check fails below this p-value (Ljung-Box, Bonferroni over the outputs)
ML_SAMPLES = 20_000  # the noise covariances are estimated over the last this many samples of a longer record
ML_SAMPLES_VARYING = 600  # ... on a non-uniform grid, where each evaluation is a loop over the samples
ML_EVALUATIONS = 1500  # the likelihood searches together evaluate -2 log L at most this many times (then the best noise so far)
PROCESS_P = 1e-3  # the process noise found is kept when the likelihood-ratio test against none rejects at this level
BANDS_CRIT = 1.0  # the bands' process noise of each state: up to where -2 log L rises by min(BANDS_CRIT, LR) above its
# maximum, LR the ratio of the process noise found against none (a chi-square(1) 68 % bound, capped by the evidence: docs/theory.md §17)
MAX_STATES = 64  # models with more states get no state estimate (the filter keeps n x n covariances per sample until its gain settles)
SHARED_ABOVE = 16  # above this many states the likelihood searches one factor for all of Q_c and one for all of R
SENSITIVITY_BYTES = 512 * 2**20  # the parameters' term of the bands is left out when its arrays would take more
SENSITIVITY_RUNS = 128  # ... or when it would take more than this many filter runs (one per estimated entry)
SENSITIVITY_STEP = 1e-3  # the parameters' term: each entry moved by this many of its standard deviations (a step of one is far outside the linear range: docs/theory.md §17)
NIS_Z = 3.0  # the consistency check's band of the mean NIS, in standard deviations of that mean


class _Checks:
    """The checks of the innovations (whiteness, nis_mean, nis_band of the dataclass)."""

    @property
    def white(self) -> bool:
        return bool(self.whiteness >= WHITE_P)

    @property
    def consistent(self) -> bool:
        lo, hi = self.nis_band
        return bool(lo <= self.nis_mean <= hi)

    def checks(self) -> list[str]:
        """What the innovations say against the model and its noise, one sentence each (empty: both checks hold)."""
        out = []
        if not self.white:
            out.append(f"the Kalman filter's innovations are not white (Ljung-Box over lags 1-{LAGS}: p = {self.whiteness:.2g} < {WHITE_P:g}): "
                       "the model or the noise model misses dynamics, and the state bands are too narrow")
        if not self.consistent:
            lo, hi = self.nis_band
            out.append(f"the normalized innovations squared average {self.nis_mean:.3g}, outside [{lo:.3g}, {hi:.3g}]: the noise covariances do not fit the record")
        return out


@dataclass(frozen=True, eq=False)
class BandNoise:
    """The process noise the likelihood found, kept in the estimate or not, and where it was
    searched: the bands' process noise is searched from here (_profile_bounds)."""

    Q: np.ndarray  # (n, n) Q_c at the maximum of the likelihood
    R: np.ndarray  # (p, p) R there
    ratio: float  # LR: -2 log L of the search's samples with no process noise minus with Q (R searched again)
    kept: bool  # the likelihood-ratio test kept Q in the estimate
    start: int  # the first sample of the search
    x0: np.ndarray  # (n,) the state there
    Q_ref: np.ndarray  # (n,) the reference process noise of the search


@dataclass(frozen=True, eq=False)
class StateFilter(_Checks):
    """The first part of a state estimate (filter_states): the noise covariances and the Kalman
    filter's run over the record, with the checks of its innovations. The checks need no more,
    so the verdict stops here (FitResult.state_filter); complete_states adds the smoother and
    the bands."""

    t: np.ndarray
    run: KalmanRun  # the filter alone (kalman(..., smooth=False))
    process_noise: np.ndarray  # (n, n) Q_c
    measurement_noise: np.ndarray  # (p, p) R
    noise_source: str  # "estimated" or "given"
    bands: "BandNoise | None"  # what the bands' process noise is searched from (complete_states); None when Q_c is given
    whiteness: float
    nis_mean: float
    nis_band: tuple[float, float]
    model: tuple = field(repr=False)  # (A, B, u, y, hold, x0, P0, parameters): what complete_states runs again

    @property
    def x_filtered(self) -> np.ndarray:
        return self.run.x_filtered

    @property
    def sd_filtered(self) -> np.ndarray:
        return np.sqrt(np.maximum(self.run.P_filtered, 0))


@dataclass(frozen=True, eq=False)
class StateEstimate(_Checks):
    """Filtered and smoothed states of a record with their standard deviations."""

    t: np.ndarray
    x_filtered: np.ndarray  # (N, n) x_(k|k): the samples up to t_k
    sd_filtered: np.ndarray  # (N, n)
    x_smoothed: np.ndarray  # (N, n) x_(k|N): the whole record
    sd_smoothed: np.ndarray  # (N, n)
    innovations: np.ndarray  # (N, p) y_k - x_(k|k-1) of the measured states
    nis: np.ndarray  # (N,) normalized innovation squared
    process_noise: np.ndarray  # (n, n) Q_c, intensity of w (units of x^2 per second)
    measurement_noise: np.ndarray  # (p, p) R
    noise_source: str  # "estimated" (maximum likelihood) or "given"
    neg2_loglik: float  # -2 log L / N of the record with these covariances (time-varying filter)
    whiteness: float  # p-value of the whiteness of the innovations: the smallest of the outputs' Ljung-Box tests over lags 1..LAGS, times p
    nis_mean: float
    nis_band: tuple[float, float]  # the band of the mean NIS (NIS_Z standard deviations of the mean)
    settled_at: int  # the sample from which the filter's gain was steady (len(t): never)
    parameters_included: bool = False  # the standard deviations include the estimated entries' uncertainty
    process_noise_bands: np.ndarray | None = None  # (n, n) each state's process noise in the bands (its profile bound); None when Q_c was given

    def as_dict(self) -> dict:
        """The summary that estimates.json holds (the trajectories go to trajectories.csv)."""
        return {
            "method": "Kalman filter and Rauch-Tung-Striebel smoother of the returned model",
            "noise_source": self.noise_source,
            "process_noise_diagonal": np.diag(self.process_noise).tolist(),
            "process_noise_of_the_bands_diagonal": None if self.process_noise_bands is None else np.diag(self.process_noise_bands).tolist(),
            "measurement_noise_diagonal": np.diag(self.measurement_noise).tolist(),
            "minus_2_log_L_per_sample": self.neg2_loglik,
            "innovations_white_p": self.whiteness,
            "nis_mean": self.nis_mean,
            "nis_band": list(self.nis_band),
            "parameter_uncertainty_included": self.parameters_included,
            "gain_steady_from_sample": self.settled_at + 1 if self.settled_at < len(self.t) else None,
            "checks": self.checks(),
        }


def estimate_states(A, B, t, u, y, hold: str = "auto", process_noise=None, measurement_noise=None,
                    parameters=None) -> StateEstimate:
    """The filtered and smoothed states of the model x' = A x + B u + w, y = [I_p 0] x + v over a
    record (module docstring). ``process_noise`` (n, n) or (n,) and ``measurement_noise`` (p, p) or
    (p,): the covariances Q_c and R when known; estimated by maximum likelihood when None.
    ``parameters``: (theta, its covariance (q, q), theta -> (A, B)) of the estimated entries: their
    uncertainty is then added to the states' variances to first order (each state's sensitivity
    to each entry, by a forward difference of SENSITIVITY_STEP standard deviations)."""
    return complete_states(filter_states(A, B, t, u, y, hold, process_noise, measurement_noise, parameters))


def filter_states(A, B, t, u, y, hold: str = "auto", process_noise=None, measurement_noise=None,
                  parameters=None) -> StateFilter:
    """The first part of estimate_states (same arguments): the noise covariances, the filter's
    run and the checks of its innovations, without the smoother and the bands."""
    from .auto import noise_estimate

    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float).reshape(len(t), -1)
    y = np.asarray(y, dtype=float).reshape(len(t), -1)
    n, p, N = A.shape[0], y.shape[1], len(t)
    hold = effective_hold(t, u, hold)
    sim = simulate_model(A, B, t, u, y, hold=hold)
    x0 = sim.x0 if sim.stable else np.concatenate([y[0], np.zeros(n - p)])
    xs = sim.x if sim.stable else np.column_stack([y, np.zeros((N, n - p))])
    var_x = np.maximum(np.var(xs, axis=0), 1e-12 * max(float(np.var(y)), 1e-300))
    P0 = np.diag(var_x + 1e-6 * var_x.max())
    h = float(np.median(np.diff(t)))
    sd_y = np.maximum(np.std(y, axis=0), 1e-300)
    R_ref = np.maximum(noise_estimate(y) ** 2, (1e-6 * sd_y) ** 2)
    Q_ref = (1e-2) ** 2 * var_x / h  # one sample's process noise: 1 % of each state's std
    given_Q = process_noise is not None
    given_R = measurement_noise is not None
    Qc = _matrix(process_noise, n, "process_noise") if given_Q else np.diag(Q_ref)
    R = _matrix(measurement_noise, p, "measurement_noise") if given_R else np.diag(R_ref)
    bands = None
    if not (given_Q and given_R):  # over the last ML_SAMPLES samples at most (the noise is the same throughout)
        a = max(0, N - (ML_SAMPLES if uniform_grid(t) else ML_SAMPLES_VARYING))
        Qc, R, found = _maximum_likelihood(A, B, t[a:], u[a:], y[a:], xs[a] if a else x0, P0, hold, Qc, R,
                                             None if given_Q else Q_ref, None if given_R else R_ref)
        if found is not None:
            bands = BandNoise(*found, start=a, x0=xs[a] if a else x0, Q_ref=Q_ref)
    run = kalman(A, B, Qc, R, t, u, y, x0, P0, hold=hold, smooth=False)
    whiteness, nis_mean, nis_band = _innovation_checks(run)
    return StateFilter(t, run, Qc, R, "given" if (given_Q and given_R) else "estimated", bands, whiteness, nis_mean, nis_band,
                       (A, B, u, y, hold, x0, P0, parameters))


def complete_states(sf: StateFilter) -> StateEstimate:
    """The state estimate of a StateFilter: the smoother, and the bands' terms beyond the filter's
    variances."""
    A, B, u, y, hold, x0, P0, parameters = sf.model
    t, Qc, R = sf.t, sf.process_noise, sf.measurement_noise
    run = smoothed(sf.run)
    est = StateEstimate(
        t=t, x_filtered=run.x_filtered, sd_filtered=np.sqrt(np.maximum(run.P_filtered, 0)),
        x_smoothed=run.x_smoothed, sd_smoothed=np.sqrt(np.maximum(run.P_smoothed, 0)),
        innovations=run.innovations, nis=run.nis, process_noise=Qc, measurement_noise=R, noise_source=sf.noise_source,
        neg2_loglik=run.neg2_loglik, whiteness=sf.whiteness, nis_mean=sf.nis_mean, nis_band=sf.nis_band, settled_at=run.settled_at,
    )
    # The variances beyond the filter's own (run.P_*): the process noise the record does not rule
    # out (each state's profile bound, _profile_bounds: the excess of its filter over this one),
    # and the estimated entries' uncertainty. Both explain the same error of the model, the first
    # as a noise, the second as a parameter error, so the larger counts, not their sum (too wide
    # bands on records without process noise: docs/theory.md §17).
    extra_f = np.zeros_like(run.P_filtered)
    extra_s = np.zeros_like(run.P_smoothed)
    if sf.bands is not None:
        b = sf.bands
        bound = _profile_bounds(A, B, t[b.start :], u[b.start :], y[b.start :], b.x0, P0, hold, b, min(max(b.ratio, 0.0), BANDS_CRIT))
        q_ml = np.diag(b.Q).copy()
        noises = [] if b.kept else [q_ml]  # the process noise found, when the test left it out of the estimate
        if len(bound) == 1:  # one factor for all states (SHARED_ABOVE)
            noises += [q_ml * bound[0]] if bound[0] > 1.0 else []
        else:
            noises += [np.where(np.arange(len(q_ml)) == i, bound[i], q_ml) for i in range(len(q_ml)) if bound[i] > q_ml[i]]
        for q in noises:
            rb = kalman(A, B, np.diag(q), b.R, t, u, y, x0, P0, hold=hold)
            extra_f, extra_s = np.maximum(extra_f, rb.P_filtered - run.P_filtered), np.maximum(extra_s, rb.P_smoothed - run.P_smoothed)
        est = replace(est, process_noise_bands=np.diag(q_ml * bound[0] if len(bound) == 1 else bound))
    added = _parameters_term(A, B, t, u, y, x0, P0, hold, Qc, R, run, parameters)
    if added is not None:
        extra_f, extra_s = np.maximum(extra_f, added[0]), np.maximum(extra_s, added[1])
        est = replace(est, parameters_included=True)
    if sf.bands is None and added is None:
        return est
    return replace(est, sd_filtered=np.sqrt(np.maximum(run.P_filtered, 0) + extra_f),
                   sd_smoothed=np.sqrt(np.maximum(run.P_smoothed, 0) + extra_s))


def _profile_bounds(A, B, t, u, y, x0, P0, hold, b: BandNoise, crit: float) -> np.ndarray:
    """Each state's process noise as large as the record allows: Q_c,ii raised from the maximum
    of the likelihood (the other entries and R held there) until -2 log L of the search's samples
    rises by ``crit`` (upward in steps of a quarter decade, doubling, then 8 bisections of the
    log). (n,) the bounds; above SHARED_ABOVE states (1,), one factor on all of Q_c. With
    crit = 0, the maximum itself."""
    from .kalman import _forcing, process_noise as discrete_noise

    n, N = A.shape[0], len(t)
    q_ml = np.diag(b.Q).copy()
    if crit <= 0.0:
        return np.ones(1) if n > SHARED_ABOVE else q_ml
    if uniform_grid(t):
        forcing = _forcing(A, B, t, u, hold)
        Qd_states = np.array([discrete_noise(A, np.diag(e), forcing[2]) for e in np.eye(n)])
        steady = SteadyLikelihood(A, B, t, u, y, x0, hold, forcing)

        def cost(q):
            return steady(np.tensordot(q, Qd_states, axes=1), b.R)
    else:
        def cost(q):
            return kalman(A, B, np.diag(q), b.R, t, u, y, x0, P0, hold=hold, smooth=False).neg2_loglik

    c0 = cost(q_ml)
    top = NOISE_RANGE[1]

    def raise_until(excess, z0: float) -> float:
        """The largest z >= z0 (log10 of a factor, up to NOISE_RANGE's top) with excess(z) <= crit."""
        lo, hi, step = z0, None, 0.25
        while hi is None and lo < top:
            z = min(lo + step, top)
            if excess(z) > crit:
                hi = z
            else:
                lo, step = z, 2 * step
        for _ in range(8 if hi is not None else 0):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if excess(mid) > crit else (mid, hi)
        return lo

    if n > SHARED_ABOVE:  # one factor 10^z on the maximum's shape (its floor where it is zero)
        shape = np.maximum(q_ml, b.Q_ref * 10.0 ** NOISE_RANGE[0])
        return np.array([10.0 ** raise_until(lambda z: N * (cost(shape * 10.0 ** z) - c0), 0.0)])
    bounds = q_ml.copy()
    for i in range(n):
        def excess(z, i=i):
            q = q_ml.copy()
            q[i] = max(q_ml[i], b.Q_ref[i] * 10.0 ** z)
            return N * (cost(q) - c0)

        z0 = float(np.clip(np.log10(max(q_ml[i], 1e-300) / b.Q_ref[i]), *NOISE_RANGE))
        bounds[i] = max(q_ml[i], b.Q_ref[i] * 10.0 ** raise_until(excess, z0))
    return bounds


def _parameters_term(A, B, t, u, y, x0, P0, hold, Qc, R, run: KalmanRun, parameters):
    """The states' variances (filtered, smoothed; (N, n) each) from the estimated entries'
    covariance to first order (each state's sensitivity to each entry, by a forward difference of SENSITIVITY_STEP
    standard deviations); None without a usable covariance or when its arrays would take more
    than SENSITIVITY_BYTES."""
    if parameters is None:
        return None
    theta, cov, matrices_of = parameters
    cov = np.asarray(cov, dtype=float)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    N, n = run.x_filtered.shape
    runs = int(np.count_nonzero(sd > 0))
    if not np.all(np.isfinite(cov)) or not runs or 2 * 8 * N * n * len(theta) > SENSITIVITY_BYTES or runs > SENSITIVITY_RUNS:
        return None
    Sf = np.zeros((N, n, len(theta)))
    Ss = np.zeros((N, n, len(theta)))
    for j in np.flatnonzero(sd > 0):
        th = np.array(theta, dtype=float)
        step = SENSITIVITY_STEP * sd[j]
        th[j] += step
        Aj, Bj = matrices_of(th)
        rj = kalman(Aj, Bj, Qc, R, t, u, y, x0, P0, hold=hold, variances=False)  # the states alone
        Sf[:, :, j] = (rj.x_filtered - run.x_filtered) / step
        Ss[:, :, j] = (rj.x_smoothed - run.x_smoothed) / step
    return (np.maximum(np.einsum("kij,jl,kil->ki", Sf, cov, Sf), 0), np.maximum(np.einsum("kij,jl,kil->ki", Ss, cov, Ss), 0))


def _matrix(v, k: int, name: str) -> np.ndarray:
    M = np.asarray(v, dtype=float)
    if M.ndim == 1:
        M = np.diag(M)
    if M.shape != (k, k) or not np.all(np.isfinite(M)) or not np.allclose(M, M.T) or np.linalg.eigvalsh(0.5 * (M + M.T)).min() < 0:
        raise ValueError(f"{name}: a symmetric positive semi-definite ({k}, {k}) matrix (or its diagonal) is needed")
    return 0.5 * (M + M.T)


class _Budget(Exception):
    """The likelihood searches used their ML_EVALUATIONS."""


def _maximum_likelihood(A, B, t, u, y, x0, P0, hold, Qc, R, Q_ref, R_ref):
    """Q_c and R (the ones with a reference) minimizing -2 log L of the innovations: first the
    process noise with R at its reference, then both together (Nelder-Mead over log10 factors
    of the references, a simplex of one decade); and, when the process noise was searched, the
    noise found (Q_c, R), its likelihood ratio against none and whether the test kept it in the
    estimate (else None), from which the bands' process noise is searched (BandNoise)."""
    from scipy.optimize import OptimizeResult, minimize
    from scipy.special import chdtri  # chi2.isf without scipy.stats' 0.3 s of import

    from .kalman import _forcing, process_noise as discrete_noise

    n, p = A.shape[0], y.shape[1]
    forcing = _forcing(A, B, t, u, hold) if uniform_grid(t) else None
    nq, nr = (1, 1) if n > SHARED_ABOVE else (n, p)  # the searched factors of Q_c and of R (one each: broadcast)
    if forcing is not None:  # Q_d is linear in Q_c: of a diagonal one, the sum of each state's own (n matrix exponentials, not one per evaluation)
        Qd_fixed = discrete_noise(A, Qc, forcing[2]) if Q_ref is None else None
        Qd_states = np.array([discrete_noise(A, np.diag(e), forcing[2]).ravel() for e in np.eye(n)]) if Q_ref is not None else None
        steady = SteadyLikelihood(A, B, t, u, y, x0, hold, forcing)
    known = {}  # the costs so far: the searches come back to points (a simplex clipped at NOISE_RANGE, the best one again)

    def cost_of(Q, Rm):
        key = (np.diagonal(Q).tobytes(), np.diagonal(Rm).tobytes())  # diagonal, or the one given
        if key not in known:
            if forcing is not None:
                known[key] = steady(Qd_fixed if Q_ref is None else (np.diagonal(Q) @ Qd_states).reshape(n, n), Rm)
            else:
                known[key] = kalman(A, B, Q, Rm, t, u, y, x0, P0, hold=hold, smooth=False).neg2_loglik
        return known[key]

    used = [0]  # evaluations so far, of ML_EVALUATIONS

    def search(f, z0, capped=True):
        """Nelder-Mead from z0; once the capped searches have used ML_EVALUATIONS, the best point so far."""
        z0 = np.asarray(z0, dtype=float)
        simplex = np.vstack([z0, z0 + np.eye(len(z0))])
        best = [np.inf, z0]

        def g(z):
            if capped:
                if used[0] >= ML_EVALUATIONS:
                    raise _Budget
                used[0] += 1
            v = f(np.clip(z, *NOISE_RANGE))
            if v < best[0]:
                best[:] = [v, np.array(z)]
            return v

        try:
            return minimize(g, z0, method="Nelder-Mead", options={"initial_simplex": simplex, "xatol": 1e-2, "fatol": 1e-7, "maxfev": 300 * len(z0)})
        except _Budget:
            return OptimizeResult(x=best[1], fun=best[0])

    zq = np.zeros(0)
    if Q_ref is not None:  # the process noise alone, R at its reference (or given)
        R_fix = R if R_ref is None else np.diag(R_ref)
        best = min((search(lambda z: cost_of(np.diag(Q_ref * 10.0 ** z), R_fix), np.full(nq, q)) for q in (0.0, -4.0)), key=lambda r: r.fun)
        zq = np.clip(best.x, *NOISE_RANGE)
        Qc = np.diag(Q_ref * 10.0 ** zq)
    if R_ref is not None:
        def both(z):
            Q = np.diag(Q_ref * 10.0 ** z[: len(zq)]) if Q_ref is not None else Qc
            return cost_of(Q, np.diag(R_ref * 10.0 ** z[len(zq) :]))

        z = np.clip(search(both, np.concatenate([zq, np.zeros(nr)])).x, *NOISE_RANGE)
        Qc = np.diag(Q_ref * 10.0 ** z[: len(zq)]) if Q_ref is not None else Qc
        R = np.diag(R_ref * 10.0 ** z[len(zq) :])
    if Q_ref is None:
        return Qc, R, None
    # The likelihood-ratio test of the process noise found (PROCESS_P): none (Q_c at the floor of
    # NOISE_RANGE, an estimated R searched again) unless -2 log L of the record falls by more than
    # the chi-square quantile of n degrees of freedom. Without it the likelihood, flat near
    # Q_c = 0, picks a small process noise that makes the estimates follow the measurement noise.
    Q0 = np.diag(Q_ref * 10.0 ** NOISE_RANGE[0])
    R0, c0 = R, cost_of(Q0, R)
    if R_ref is not None:
        z_r = np.log10(np.diag(R) / R_ref)
        r0 = search(lambda z: cost_of(Q0, np.diag(R_ref * 10.0 ** z)), z_r if nr == p else z_r[:1], capped=False)
        if r0.fun < c0:
            R0, c0 = np.diag(R_ref * 10.0 ** np.clip(r0.x, *NOISE_RANGE)), float(r0.fun)
    ratio = len(t) * (c0 - cost_of(Qc, R))
    if ratio > chdtri(n, PROCESS_P):
        return Qc, R, (Qc, R, ratio, True)
    return Q0, R0, (Qc, R, ratio, False)


def _innovation_checks(run: KalmanRun) -> tuple[float, float, tuple[float, float]]:
    """(whiteness, nis_mean, nis_band) of the run's innovations (StateEstimate)."""
    from scipy.special import chdtrc  # chi2.sf without scipy.stats' 0.3 s of import

    N, p = run.innovations.shape
    e = run.standardized  # L^-1 nu (L L^T = S)
    lags = min(LAGS, max(1, N // 10))
    worst = 1.0  # the smallest p-value of the channels' Ljung-Box statistics
    for j in range(p):
        x = e[:, j] - e[:, j].mean()
        d = float(x @ x)
        if d > 0:
            r = np.array([float(x[:-k] @ x[k:]) / d for k in range(1, lags + 1)])
            q = N * (N + 2) * float(np.sum(r**2 / (N - np.arange(1, lags + 1))))
            worst = min(worst, float(chdtrc(lags, q)))
    half = NIS_Z * np.sqrt(2.0 * p / N)
    return min(1.0, worst * p), float(np.mean(run.nis)), (p - half, p + half)


__all__ = ["LAGS", "MAX_STATES", "ML_EVALUATIONS", "ML_SAMPLES", "PROCESS_P", "BANDS_CRIT", "BandNoise", "SENSITIVITY_BYTES", "NIS_Z", "NOISE_RANGE", "StateEstimate", "StateFilter",
           "WHITE_P", "complete_states", "estimate_states", "filter_states"]
