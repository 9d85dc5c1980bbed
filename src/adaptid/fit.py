"""The fit pipeline: configuration + recording -> design -> observer -> estimates.

1. the recorded estimate x^_f = prefilter(y) (Assumption 2.3 / 3.6), the
   same filter on u by default, edges trimmed (prefilter.py);
2. the design (P, checks) of Section II or III;
3. the gain K (gains.py), with the Gram matrix of the regressor when
   regressor_gain = "whiten";
4. the observer run over the record (engine.py);
5. the final estimates and their time averages over the trailing window;
6. up to four passes (PassesSpec), the one whose model fits best returned;
7. the output-error refinement of that pass's averaged estimate over the
   raw record (refine.py, [refine]): the estimate the fit returns, when it
   fits the record better.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from . import auto
from . import prefilter as pf
from .config import AveragingSpec, Config
from .data import Recording
from .design import Condition, Design, design
from .batch import Run, run_many
from .engine import EngineSpec, Observer, ObserverResult, Truth, lyapunov
from .errors import ConfigError, DataError, DesignError, DivergenceError, FitInterrupted, RunStopped
from .gains import gain_matrix, gram_matrix, whitening_condition
from .refine import Refinement, refine
from .validate import ModelSimulation, Validation, simulate_model


@dataclass(frozen=True, eq=False)
class FitResult:
    """Everything a fit produced."""

    config: Config
    recording: Recording
    prefiltered: pf.Prefiltered  # what the observer ran on (trimmed, filtered)
    design: Design | None  # None for the baselines
    spec: EngineSpec | None
    result: ObserverResult
    gram: np.ndarray  # (p+m, p+m) Gram matrix of the regressor [s; u]
    average_from: float  # start time of the averaging window
    A_hat: np.ndarray  # (n, n) final
    B_hat: np.ndarray  # (n, m) final
    A_hat_avg: np.ndarray  # (n, n) time-averaged over the trailing window
    B_hat_avg: np.ndarray  # (n, m)
    stopped: dict | None = None  # why the run ended early: reason, t, sample, message
    method: str = "adaptive"  # or a baseline: "ls", "rls", "ukf"
    picked: dict = field(default_factory=dict)  # the choices made from the data (auto.py)
    passes: tuple = ()  # per pass: {"pass", "change", and "error" when the truth is known}
    segments: tuple = ()  # the FitResults of the segments before this one (fit_segments)
    validation: Validation | None = None  # the model against held-out data (validate.py)
    refinement: Refinement | None = None  # the output-error refinement (refine.py), when it ran

    @property
    def estimate_kind(self) -> str:
        """Which estimates the fit returns: "refined" (the output-error refinement, when it ran and
        fitted better) or "average" (the observer's time-averaged estimates)."""
        return "refined" if self.refinement is not None and self.refinement.accepted else "average"

    @property
    def std_errors(self) -> np.ndarray | None:
        """(q,) standard errors of the refined unknown entries (refine.standard_errors); None when
        the estimate returned is not the refined one."""
        return self.refinement.std_errors if self.estimate_kind == "refined" else None

    @property
    def A_est(self) -> np.ndarray:
        """Â the fit returns (estimate_kind)."""
        return self.refinement.A if self.estimate_kind == "refined" else self.A_hat_avg

    @property
    def B_est(self) -> np.ndarray:
        """B̂ the fit returns (estimate_kind)."""
        return self.refinement.B if self.estimate_kind == "refined" else self.B_hat_avg

    def to_statespace(self, which: str = "estimate"):
        """The identified model as a python-control ``StateSpace``: x' = A x + B u,
        y = [I_p 0] x. ``which``: "estimate" (A_est, B_est), "average" or "final". With a
        bias column (``[model] bias``) the last input is the constant 1."""
        import control

        mdl = self.config.model
        mats = {"estimate": (self.A_est, self.B_est), "average": (self.A_hat_avg, self.B_hat_avg), "final": (self.A_hat, self.B_hat)}
        if which not in mats:
            raise ValueError(f"which must be one of {', '.join(mats)}, got {which!r}")
        A, B = mats[which]
        C = np.eye(mdl.p, mdl.n)
        return control.ss(A, B, C, np.zeros((mdl.p, mdl.m)))

    def excitation(self, window: float | None = None):
        """The excitation of the regressor the estimates came from (excitation.py)."""
        from .excitation import excitation

        pre = self.prefiltered
        s = pre.y_f if self.spec is not None and self.spec.adaptation == "filtered" else pre.y
        k = self.result.samples
        return excitation(self.config.model, pre.t[:k], np.hstack([s, pre.u])[:k], window)

    @property
    def complete(self) -> bool:
        """False when the observer stopped before the end of the record."""
        return self.stopped is None

    @property
    def samples(self) -> int:
        """Samples in the recording."""
        return self.recording.samples

    @property
    def duration(self) -> float:
        """Duration of the recording (s)."""
        return self.recording.duration

    @property
    def samples_used(self) -> int:
        """Samples the observer ran on (after the prefilter's edge trim)."""
        return self.result.samples

    @property
    def regressor_condition(self) -> float:
        """kappa = lambda_max / lambda_min of the regressor's Gram matrix (NOTES §5)."""
        return whitening_condition(self.gram)

    def errors(self) -> dict[str, float] | None:
        """Max abs error of the unknown entries, when the truth is known: of the final, the averaged
        and the returned estimates ("final", "average", "estimate")."""
        cfg = self.config
        if not cfg.has_truth:
            return None
        mdl = cfg.model
        th = mdl.theta_of(cfg.truth_A, cfg.truth_B)

        def err(A, B) -> float:
            return float(np.abs(mdl.theta_of(A, B) - th).max())

        return {"final": err(self.A_hat, self.B_hat), "average": err(self.A_hat_avg, self.B_hat_avg), "estimate": err(self.A_est, self.B_est)}


def make_design(config: Config) -> Design:
    """The design of the configured observer (no data needed); errors name the file.

    Choices left to the data (A_H or L1, Q) must have been made (auto.resolve).
    """
    ob = config.observer
    missing = [k for k in (("A_H" if config.model.full_state else "L1"), "Q") if getattr(ob, k) is None]
    if missing:
        raise ConfigError(
            f"{config.source}: observer.{missing[0]} is chosen from the data when a fit runs; give it in the "
            "configuration to run without a record (design, stream)"
        )
    try:
        return _design(config, ob)
    except DesignError as e:
        raise DesignError(f"{config.source}: {e}") from None


def _design(config: Config, ob) -> Design:
    return design(
        config.model,
        Q=ob.Q,
        A_H=ob.A_H,
        L1=ob.L1,
        sigma_A=config.sigma_A,
        coupling=ob.coupling,
        A_true=config.truth_A,
    )


def adaptation_signal(config: Config) -> str:
    """The signal s of the adaptation law: "filtered" (y^_f, Eq. 4) unless configured.

    Eq. (21) writes the true output y for p < n; only the noisy measurement is
    available, and using it in both the error and the regressor biases the
    estimates by the noise variance (docs/theory.md). "measured" gives the
    literal form.
    """
    return config.observer.adaptation_signal or "filtered"


RK4_LIMIT = 2.78  # h |lambda| on the negative real axis where classical RK4 stops being stable
EULER_LIMIT = 2.0


def fastest_mode(spec: EngineSpec) -> float:
    """max |eig| of the observer's error dynamics A_H - kappa_eff P~^-1 C^T C
    (kappa_eff = sigma*/2, or sigma~* at the initial estimate, with u2 on)."""
    kap = 0.0
    if spec.u2 == "constant":
        kap = spec.kappa
    elif spec.u2 == "adaptive":
        kap = spec.kappa * (float(np.linalg.norm(spec.L)) + 2.0)
    M = spec.A_H - kap * spec.G_u2 @ spec.model.C
    return float(np.abs(np.linalg.eigvals(M)).max())


def longest_stable_step(spec: EngineSpec) -> float:
    """The sample interval beyond which the integrator is unstable for the fastest mode."""
    return (EULER_LIMIT if spec.integrator == "euler" else RK4_LIMIT) / fastest_mode(spec)


def sampling_condition(spec: EngineSpec, t: np.ndarray) -> Condition:
    """Whether the sample time is short enough for the observer's fastest mode:
    RK4 (Euler) is stable for h |lambda| below about 2.78 (2)."""
    rho = fastest_mode(spec)
    h = float(np.max(np.diff(t)))
    limit = EULER_LIMIT if spec.integrator == "euler" else RK4_LIMIT
    return Condition(
        "sample time short enough (sampled data)",
        h * rho < limit,
        f"h max|eig(A_H - kappa P~^-1 C^T C)| = {h * rho:.3g} with h = {h:.3g} s; {spec.integrator.upper()} needs < {limit:g}",
        False,
    )


def make_spec(config: Config, d: Design, gram: np.ndarray | None = None, scale: float = 1.0) -> EngineSpec:
    """Engine constants for the configuration; ``gram`` is needed for whitening.

    ``scale`` is the size of the data (largest |y|, |u|); an estimate beyond
    1e12 times it and the model's entries counts as divergence.
    """
    ob = config.observer
    if isinstance(ob.gamma_A, str) or isinstance(ob.gamma_B, str) or isinstance(ob.projection, str):
        raise ConfigError(
            f"{config.source}: the adaptation gains (or the projection set) are chosen from the data when a fit "
            "runs; give observer.gamma_A, gamma_B (and [observer.projection]) to run without a record"
        )
    rg = "none" if ob.regressor_gain is None else ob.regressor_gain
    K = gain_matrix(config.model, ob.gamma_A, ob.gamma_B, rg, gram)
    return EngineSpec.from_design(
        d,
        K,
        robust=ob.robust,
        integrator=ob.integrator,
        adaptation=adaptation_signal(config),
        projection=ob.projection,
        x0_hat=ob.x0_hat,
        input_hold=ob.input_hold,
        limit=min(1e300, 1e12 * max(1.0, scale, float(np.abs(config.model.A).max()), float(np.abs(config.model.B).max()))),
    )


def make_observer(config: Config, gram: np.ndarray | None = None, backend: str = "c") -> Observer:
    """A streaming observer; the prefilter must be causal ("none" or "causal-butterworth")."""
    spec = make_spec(config, make_design(config), gram)
    pre = config.prefilter
    if pre.method == "auto":
        pre = pf.PrefilterSpec("none")  # a stream cannot look at the record first
    if not pre.causal:
        raise ConfigError(f"{config.source}: prefilter.method = {pre.method!r} needs the whole record; a stream needs \"none\" or \"causal-butterworth\"")
    filt = pf.StreamPrefilter(pre, config.model.p, config.model.m) if pre.method != "none" else None
    return Observer(spec, filt, backend=backend)


@dataclass(frozen=True, eq=False)
class _Plan:
    """Everything before the observer runs: prefiltered record, design, gain."""

    config: Config  # with every automatic choice made
    recording: Recording
    prefiltered: pf.Prefiltered
    design: Design
    spec: EngineSpec
    gram: np.ndarray
    sampling: Condition
    truth: Truth | None
    picked: dict


def with_bias_input(config: Config, rec: Recording) -> Recording:
    """``rec`` with the constant input 1 appended when the model has a bias column
    (ModelStructure.with_one) and the recording holds only the measured inputs."""
    u = config.model.with_one(rec.u, record=True)
    return rec if u is rec.u else replace(rec, u=u)


def _check_sizes(config: Config, rec: Recording) -> None:
    mdl = config.model
    if rec.u.shape[1] != mdl.m or rec.y.shape[1] != mdl.p:
        raise ConfigError(
            f"the recording has {rec.u.shape[1]} inputs and {rec.y.shape[1]} outputs; the model needs m = {mdl.m}, p = {mdl.p}"
        )


GAP_FACTOR = 20.0  # a sample interval this many times the median is a gap in the record


def check_gaps(rec: Recording) -> None:
    """Refuse a record with a gap: integrating (and prefiltering) across it would be garbage."""
    dt = np.diff(rec.t)
    med = float(np.median(dt))
    k = int(np.argmax(dt))
    if dt[k] > GAP_FACTOR * med:
        raise DataError(
            f"{rec.source}: a gap of {dt[k]:g} s between data rows {rec.row(k)} and {rec.row(k + 1)} (t = {rec.t[k]:.12g} to "
            f"{rec.t[k + 1]:.12g}), {dt[k] / med:.0f} times the median sample interval: fit the parts on either side as segments "
            "(data.segments)"
        )


def _plan(config: Config, rec: Recording, x_true: np.ndarray | None = None) -> _Plan:
    try:
        return _plan_inner(config, rec, x_true)
    except DataError as e:
        raise DataError(str(e) if str(e).startswith(rec.source) else f"{rec.source}: {e}") from None
    except (ConfigError, DesignError) as e:
        msg = str(e)
        raise type(e)(msg if msg.startswith(config.source) else f"{config.source}: {msg}") from None


def _plan_inner(config: Config, rec: Recording, x_true: np.ndarray | None = None) -> _Plan:
    _check_sizes(config, rec)
    check_gaps(rec)
    config, picked = auto.resolve(config, rec)
    d = make_design(config)
    pre = pf.prepare(config.prefilter, rec.t, rec.y, rec.u)
    if config.model.bias:  # the constant input stays exactly 1 through any prefilter
        u = pre.u.copy()
        u[:, -1] = 1.0
        pre = replace(pre, u=u)
    sec = config.averaging.seconds
    if sec is not None and sec > pre.t[-1] - pre.t[0]:
        raise ConfigError(f"averaging.seconds = {sec:g} is longer than the record ({pre.t[-1] - pre.t[0]:g} s used)")
    s = pre.y_f if adaptation_signal(config) == "filtered" else pre.y
    gram = gram_matrix(pre.t, np.hstack([s, pre.u]))
    spec = make_spec(config, d, gram, scale=float(max(np.abs(pre.y).max(), np.abs(pre.u).max())))
    sampling = sampling_condition(spec, pre.t)
    truth = None
    if config.has_truth:
        truth = Truth(config.truth_A, config.truth_B, None if x_true is None else np.asarray(x_true)[pre.keep])
    d = replace(d, conditions=d.conditions + (sampling,))
    return _Plan(config, rec, pre, d, spec, gram, sampling, truth, picked)


def _stopped(plan: _Plan, e: RunStopped) -> RunStopped:
    """The same stop, with the data row, the diagnosis of the sampling condition and the partial fit."""
    hint = f"; {plan.sampling.detail}" if isinstance(e, DivergenceError) and not plan.sampling.holds else ""
    rows = np.nonzero(plan.prefiltered.keep)[0]
    where = ""
    if isinstance(e, DivergenceError):  # the row matters for a blow-up, not for Ctrl-C
        where = f"{plan.recording.source}: data row {plan.recording.row(int(rows[min(e.index, len(rows) - 1)]))}: "
    message = f"{where}{e}{hint}"
    partial = None
    if isinstance(e.partial, ObserverResult) and e.partial.samples >= 2:
        kind = "diverged" if isinstance(e, DivergenceError) else "interrupted"
        partial = _with_V(plan, _finish(plan, e.partial, stopped={"reason": kind, "t": e.t, "sample": e.index + 1, "message": message}))
    return type(e)(message, e.index, e.t, partial=partial, what=e.what)


def _finish(plan: _Plan, res: ObserverResult, stopped: dict | None = None, averaging=None) -> FitResult:
    mdl = plan.config.model
    pre = plan.prefiltered
    mask = (averaging or plan.config.averaging).mask(res.t)
    th_avg = _time_average(res.t[mask], res.theta[mask])
    A_avg, B_avg = mdl.matrices_of(th_avg)
    A_fin, B_fin = mdl.matrices_of(res.theta[-1])
    return FitResult(
        config=plan.config,
        recording=plan.recording,
        prefiltered=pre,
        design=plan.design,
        spec=plan.spec,
        result=res,
        gram=plan.gram,
        average_from=float(res.t[mask][0]),
        A_hat=A_fin,
        B_hat=B_fin,
        A_hat_avg=A_avg,
        B_hat_avg=B_avg,
        stopped=stopped,
        picked=plan.picked,
    )


def _with_V(plan: _Plan, fr: FitResult) -> FitResult:
    """V(t) of Eq. (8) / Eq. (23) when the truth is known (evaluated once, for the result returned)."""
    res = fr.result
    if plan.truth is None or res.V is not None:
        return fr
    tr = plan.truth if plan.truth.x is None else replace(plan.truth, x=plan.truth.x[: res.samples])
    return replace(fr, result=replace(res, V=lyapunov(plan.spec, res.t, res.x_hat, res.theta - plan.spec.theta0, res.error, tr)))


def _pass_spec(plan: _Plan, k: int) -> EngineSpec:
    """The observer of pass k (1-based): the adaptation gain K times gain_factor^(k-2) from pass 3 on."""
    f = plan.config.passes.gain_factor ** max(0, k - 2)
    return plan.spec if f == 1.0 else replace(plan.spec, K=plan.spec.K.scaled(f))


def _next_start(plan: _Plan, prev: FitResult, sim: ModelSimulation | None) -> tuple[np.ndarray, np.ndarray]:
    """Where the pass after ``prev`` starts: theta at prev's averaged estimates; x^ at the initial
    state of prev's simulated model (validate.py) when it is known, else the first filtered
    measurement and zeros."""
    mdl = plan.config.model
    theta0 = mdl.theta_of(prev.A_hat_avg, prev.B_hat_avg) - plan.spec.theta0
    if sim is not None and sim.stable:
        return theta0, sim.x0.copy()
    return theta0, np.concatenate([plan.prefiltered.y_f[0], np.zeros(mdl.n - mdl.p)])


def _one_pass(plan: _Plan, backend: str, k: int = 1, start: tuple | None = None) -> FitResult:
    """Pass k over the record; a later pass starts at ``start`` = (theta, x^) (_next_start)
    and averages over the whole pass."""
    pre = plan.prefiltered
    obs = Observer(_pass_spec(plan, k), backend=backend)
    theta0, x0 = start if start is not None else (None, None)
    try:
        res = obs.run(pre.t, pre.y, pre.u, y_f=pre.y_f, theta_start=theta0, x_start=x0)
    except RunStopped as e:
        raise _stopped(plan, e) from None
    return _finish(plan, res, averaging=None if start is None else AveragingSpec(fraction=1.0))


def _simulated(plan: _Plan, fr: FitResult) -> ModelSimulation:
    """fr's averaged model simulated over the filtered record (validate.py)."""
    pre = plan.prefiltered
    return simulate_model(fr.A_hat_avg, fr.B_hat_avg, pre.t, pre.u, pre.y_f)


class _Passes:
    """The passes of one fit: their results, the simulation of each averaged model, the report,
    and the choice of the pass returned (PassesSpec)."""

    def __init__(self, plan: _Plan) -> None:
        self.plan = plan
        self.fits: list[FitResult] = []
        self.sims: list[ModelSimulation | None] = []
        self.report: list[dict] = []
        self.done = False

    def add(self, fr: FitResult) -> None:
        ps = self.plan.config.passes
        k = len(self.fits) + 1
        change = None if not self.fits else _relative_change(self.fits[-1], fr)
        score = ps.count > 1 and (ps.select == "output-error" or k < ps.count)
        sim = _simulated(self.plan, fr) if score else None
        self.fits.append(fr)
        self.sims.append(sim)
        self.report.append(_pass_entry(k, change, fr, sim, self.plan.prefiltered.y_f))
        self.done = k >= ps.count or (change is not None and change < ps.tolerance)

    def start(self) -> tuple[np.ndarray, np.ndarray]:
        return _next_start(self.plan, self.fits[-1], self.sims[-1])

    def result(self) -> FitResult:
        i = len(self.fits) - 1
        if self.plan.config.passes.select == "output-error" and len(self.fits) > 1:
            i = int(np.argmin([s.score(self.plan.prefiltered.y_f) for s in self.sims]))
        report = tuple({**e, "selected": j == i} for j, e in enumerate(self.report))
        return replace(_with_V(self.plan, self.fits[i]), passes=report)


def fit(
    config: Config,
    rec: Recording,
    x_true: np.ndarray | None = None,
    backend: str = "c",
    method: str = "adaptive",
    progress: Callable[[str, float], None] | None = None,
    refine_output_error: bool = True,
) -> FitResult:
    """Run the configured observer (or a baseline method) over a recording.

    Up to ``config.passes.count`` passes (PassesSpec): each later pass starts
    from the averaged estimates of the one before, from the third on with the
    gain lowered by ``gain_factor`` per pass, and they stop when the averaged
    estimates change by less than ``tolerance``. The pass returned is the one
    whose averaged model, simulated over the record, fits the filtered
    measurements best (``select = "output-error"``) or the last. ``x_true``
    (N, n), when known (simulation), lets V(t) of Eq. (23) be evaluated for
    p < n. ``backend``: "c" (compiled core) or "numpy". ``method``: "adaptive"
    (the observer) or a baseline, "ls", "rls" or "ukf" (baselines.py).
    ``progress``, when given, is told what runs next and the share of the
    passes done: ("pass 2 of 4", 0.25). Then the output-error refinement (refined), unless
    ``refine_output_error`` is False or [refine] output_error is off.
    """
    rec = with_bias_input(config, rec)
    if method != "adaptive":
        return _fit_baseline(config, rec, method)
    plan = _plan(config, rec, x_true)
    passes = _Passes(plan)
    count = plan.config.passes.count
    tell = progress or (lambda what, done: None)
    try:
        tell(f"pass 1 of {count}", 0.0)
        passes.add(_one_pass(plan, backend))
        while not passes.done:
            k = len(passes.fits) + 1
            tell(f"pass {k} of {count}", (k - 1) / count)
            passes.add(_one_pass(plan, backend, k, start=passes.start()))
    except (RunStopped, KeyboardInterrupt) as e:
        if not passes.fits:
            raise
        raise _after_passes(passes, e) from None
    return refined(plan.config, passes.result(), [rec], tell) if refine_output_error else passes.result()


def refined(config: Config, fr: FitResult, records: Sequence[Recording], tell=None) -> FitResult:
    """fr with the output-error refinement over ``records`` (refine.py; the constant input of a
    bias model appended) from its averaged estimates, or from its final ones when they fit
    better, when [refine] output_error is on. With hold = "auto" and observer.input_hold =
    "zoh" the refinement holds u too. A Ctrl-C during it keeps fr, marked incomplete."""
    spec = config.refine
    if not spec.output_error:
        return fr
    if spec.hold == "auto" and config.observer.input_hold == "zoh":
        spec = replace(spec, hold="zoh")
    if tell is not None:
        tell("output-error refinement", 1.0)
    mdl = config.model
    recs = [(r.t, r.u, r.y) for r in (with_bias_input(config, r) for r in records)]
    try:
        ref = refine(mdl, recs, mdl.theta_of(fr.A_hat_avg, fr.B_hat_avg), spec, alternative=mdl.theta_of(fr.A_hat, fr.B_hat))
    except KeyboardInterrupt:
        message = "interrupted during the output-error refinement; the result is the observer's averaged estimate"
        partial = replace(fr, stopped={"reason": "interrupted", "t": float(fr.result.t[-1]), "sample": fr.result.samples, "message": message})
        raise FitInterrupted(message, fr.result.samples - 1, float(fr.result.t[-1]), partial=partial) from None
    return replace(fr, refinement=ref)


def _after_passes(passes: "_Passes", e: BaseException) -> RunStopped:
    """A stop (divergence, Ctrl-C) after at least one complete pass: the result is the pass
    that would have been returned among the complete ones, marked incomplete."""
    k = len(passes.fits) + 1
    what = "diverged" if isinstance(e, DivergenceError) else "interrupted"
    done = f"pass {k} {what}" + (f" ({e})" if isinstance(e, RunStopped) else "")
    message = f"{done}; the result is the best of the {k - 1} complete pass{'es' if k > 2 else ''}"
    best = passes.result()
    t_end = float(best.result.t[-1])
    partial = replace(best, stopped={"reason": what, "t": t_end, "sample": best.result.samples, "message": message})
    cls = DivergenceError if isinstance(e, DivergenceError) else FitInterrupted
    return cls(message, best.result.samples - 1, t_end, partial=partial, what=getattr(e, "what", None))


def fit_segments(
    config: Config,
    segments: Sequence[Recording],
    backend: str = "c",
    method: str = "adaptive",
    progress: Callable[[str, float], None] | None = None,
) -> FitResult:
    """Fit several segments (manoeuvres) one after the other, the estimates carried.

    Segment j + 1 starts from the averaged estimates of segment j (as the initial
    values of the unknown entries, [model] A and B) and from its own initial state:
    x^(0) = [first measurement; 0] (observer.x0_hat, when given, is the initial state
    of the first segment only). Each segment runs its passes. The result is the last
    segment's, with the earlier ones in ``segments``, and the output-error refinement
    (refined) of its averaged estimates over all the segments together, each with its
    own initial state."""
    if len(segments) == 0:
        raise DataError("no segments to fit")
    if method != "adaptive" and len(segments) > 1:
        raise ConfigError(
            f"{config.source}: {len(segments)} segments (data.segments, several files, or a validation range inside "
            f"the record); the {method} baseline fits one record: give one, or use the adaptive method"
        )
    done: list[FitResult] = []
    cfg = config
    for j, rec in enumerate(segments):
        tell = None
        if progress is not None:
            S = len(segments)
            tell = (lambda what, done, j=j: progress(f"segment {j + 1} of {S}, {what}", (j + done) / S)) if S > 1 else progress
        if done:
            prev = done[-1]
            mdl = replace(config.model, A=prev.A_hat_avg, B=prev.B_hat_avg)
            x0 = np.concatenate([rec.y[0], np.zeros(mdl.n - mdl.p)])
            cfg = replace(config, model=mdl, observer=replace(config.observer, x0_hat=x0))
        try:  # refined once below, over all the segments
            done.append(fit(cfg, rec, backend=backend, method=method, progress=tell, refine_output_error=False))
        except RunStopped as e:
            if len(segments) == 1:
                raise
            where = f"segment {j + 1} of {len(segments)} ({rec.source}): "
            partial = e.partial
            if partial is not None:  # this segment's partial result, with the complete segments before it
                stopped = dict(partial.stopped or {}, message=where + (partial.stopped or {}).get("message", str(e)), segment=j + 1)
                partial = replace(partial, segments=tuple(done), stopped=stopped)
            elif done:  # nothing of this segment to keep: the segments before it, marked incomplete
                last = done[-1]
                partial = replace(last, segments=tuple(done[:-1]), stopped={"reason": "stopped", "t": e.t, "sample": e.index + 1, "segment": j + 1, "message": where + str(e)})
            raise type(e)(where + str(e), e.index, e.t, partial=partial, what=e.what) from None
    try:
        last = done[-1] if method != "adaptive" else refined(config, done[-1], segments, progress)
    except FitInterrupted as e:
        raise FitInterrupted(str(e), e.index, e.t, partial=replace(e.partial, segments=tuple(done[:-1]))) from None
    return replace(last, segments=tuple(done[:-1]))


def _relative_change(a: FitResult, b: FitResult) -> float:
    mdl = a.config.model
    ta = mdl.theta_of(a.A_hat_avg, a.B_hat_avg)
    tb = mdl.theta_of(b.A_hat_avg, b.B_hat_avg)
    return float(np.abs(tb - ta).max() / max(np.abs(tb).max(), 1e-300))


def _pass_entry(k: int, change: float | None, fr: FitResult, sim: ModelSimulation | None, y_f: np.ndarray) -> dict:
    e: dict = {"pass": k, "change": change}
    if sim is not None:
        e["output_error"] = sim.score(y_f)  # mean squared output error / variance (validate.py)
        e["fit_percent"] = [float(v) for v in sim.fit_percent(y_f)] if sim.stable else None
    err = fr.errors()
    if err is not None:
        e["error"] = err["average"]
    return e


def _fit_baseline(config: Config, rec: Recording, method: str) -> FitResult:
    """A baseline (baselines.py) in the same result type; it filters the raw data itself."""
    from . import baselines

    if method not in baselines.METHODS:
        raise ConfigError(f"--method must be one of {', '.join(baselines.METHODS)}; got {method!r}")
    _check_sizes(config, rec)
    opts = config.method_options.get(method, {})
    cls = {"ls": baselines.LSOptions, "rls": baselines.RLSOptions, "ukf": baselines.UKFOptions}[method]
    options = cls(**{k: (int(v) if k in ("window", "order") else float(v)) for k, v in opts.items()})
    res = baselines.run_baseline(method, config.model, rec.t, rec.y, rec.u, options)
    pre = pf.Prefiltered(rec.t, rec.y, rec.y.copy(), rec.u, np.ones(len(rec.t), dtype=bool))
    mdl = config.model
    mask = config.averaging.mask(res.t)
    A_avg, B_avg = mdl.matrices_of(_time_average(res.t[mask], res.theta[mask]))
    A_fin, B_fin = mdl.matrices_of(res.theta[-1])
    return FitResult(
        config=config,
        recording=rec,
        prefiltered=pre,
        design=None,
        spec=None,
        result=res,
        gram=gram_matrix(rec.t, np.hstack([rec.y, rec.u])),
        average_from=float(res.t[mask][0]),
        A_hat=A_fin,
        B_hat=B_fin,
        A_hat_avg=A_avg,
        B_hat_avg=B_avg,
        method=method,
        picked={"method": method, "options": dict(vars(options))},
    )


def fit_many(
    config: Config,
    recordings: Sequence[Recording],
    x_true: Sequence[np.ndarray] | None = None,
    *,
    workers: int | None = None,
    backend: str = "c",
    refine_output_error: bool = True,
) -> list[FitResult]:
    """:func:`fit` for many recordings (seeds, manoeuvres), the passes included; the
    observer runs spread over all cores (batch.run_many), then the output-error refinement
    of each (refined; with ``refine_output_error = False`` not, whatever [refine] says).
    Result i belongs to recordings[i]."""
    recordings = [with_bias_input(config, r) for r in recordings]
    plans = [_plan(config, r, None if x_true is None else x_true[i]) for i, r in enumerate(recordings)]
    whiten = isinstance(plans[0].config.observer.regressor_gain, str) and plans[0].config.observer.regressor_gain == "whiten"
    auto_chosen = any(p.picked for p in plans)
    if not whiten and not auto_chosen:
        plans = [replace(p, spec=plans[0].spec) for p in plans]  # one configuration: one set-up core, copied per run
    passes = [_Passes(p) for p in plans]
    spec_of: dict[tuple[int, int], EngineSpec] = {}
    todo = list(range(len(plans)))
    k = 1
    while todo:
        runs, specs = [], []
        for i in todo:
            p = plans[i]
            th0, x0 = passes[i].start() if k > 1 else (None, None)
            runs.append(Run(p.prefiltered.t, p.prefiltered.y, p.prefiltered.u, p.prefiltered.y_f, th0, x0))
            key = (id(p.spec), k)
            if key not in spec_of:  # one spec per configuration and pass: one set-up core, copied per run
                spec_of[key] = _pass_spec(p, k)
            specs.append(spec_of[key])
        try:
            results = run_many(specs, runs, workers=workers, backend=backend)
        except RunStopped as e:
            i = todo[getattr(e, "run", 0)]
            raise type(e)(f"{recordings[i].source}: pass {k}: {e}", e.index, e.t, what=e.what) from None
        avg = None if k == 1 else AveragingSpec(fraction=1.0)
        for i, r in zip(todo, results):
            passes[i].add(_finish(plans[i], r, averaging=avg))
        todo = [i for i in todo if not passes[i].done]
        k += 1
    if not refine_output_error:
        return [ps.result() for ps in passes]
    return [refined(p.config, ps.result(), [r]) for p, ps, r in zip(plans, passes, recordings)]


def _time_average(t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Trapezoidal time average of v (N, q) over t (N,)."""
    if len(t) < 2:
        return v[-1].copy()
    dt = np.diff(t)
    return 0.5 * ((v[1:] + v[:-1]) * dt[:, None]).sum(axis=0) / (t[-1] - t[0])
