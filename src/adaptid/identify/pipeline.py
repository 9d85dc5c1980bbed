"""The fit pipeline: configuration + recording -> estimates, in stages.

0. the observer of the configuration (configure.py);
1. the plan (plan.py): the record checked, the automatic choices made
   (auto.py), the recorded estimate x^_f = prefilter(y) (Assumption 2.3 /
   3.6), the design (P, checks) of Section II or III and the gain K;
2. the passes of the observer over the record (passes.py), the one whose
   averaged model fits best returned;
3. the output-error refinement of that pass's averaged estimate over the raw
   record (refine.py, [refine]): the estimate the fit returns, when it fits
   the record better.

Segments run stages 1-2 in turn, the estimates carried, and stage 3 over all
of them together. The baselines (baselines.py) return the same FitResult.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from ..errors import AdaptidError, ConfigError, DataError, FitInterrupted, RunStopped
from ..inputs.config import AveragingSpec, Config
from ..inputs.recording import Recording
from ..model.gains import gram_matrix
from ..observer import prefilter as pf
from ..observer.batch import Run, run_many
from ..observer.spec import EngineSpec
from .passes import Passes, finish, pass_spec, run_passes, time_average
from .plan import check_sizes, make_plan, with_bias_input
from .refine import refine_starts
from .segments import combine
from .result import FitResult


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
    ``progress``, when given, is told what runs and the share of that stage done: ("pass 2 of
    4", 0.25) as each pass starts, ("output-error refinement", 0.4) after each of its
    simulations (the share of its budget). Then the output-error refinement (refined), unless
    ``refine_output_error`` is False or [refine] output_error is off.
    """
    rec = with_bias_input(config, rec)
    if method != "adaptive":
        return _fit_baseline(config, rec, method)
    tell = progress or (lambda what, done: None)
    plan = make_plan(config, rec, x_true)  # 1. checks, choices from the data, prefilter, design, gain
    fr = run_passes(plan, backend, tell)  # 2. the observer over the record, the best pass
    if refine_output_error:
        fr = refined(plan.config, fr, [rec], tell)  # 3. the output-error refinement
    return fr


def refined(config: Config, fr: FitResult, records: Sequence[Recording], tell=None) -> FitResult:
    """fr with the output-error refinement over ``records`` (refine.py; the constant input of a
    bias model appended) from the best of its averaged estimates, its final ones and the
    least-squares estimate (refinement_starts), when [refine] output_error is on. With hold = "auto" and observer.input_hold =
    "zoh" the refinement holds u too. A Ctrl-C during it keeps fr, marked incomplete."""
    spec = config.refine
    if not spec.output_error:
        return fr
    if spec.hold == "auto" and config.observer.input_hold == "zoh":
        spec = replace(spec, hold="zoh")
    tick = None
    if tell is not None:
        tell("output-error refinement", 0.0)
        tick = lambda done: tell("output-error refinement", done)  # noqa: E731  the share of its budget used
    mdl = config.model
    recs = [(r.t, r.u, r.y) for r in (with_bias_input(config, r) for r in records)]
    try:
        ref = refine_starts(mdl, recs, refinement_starts(fr, recs), spec, tick)
    except KeyboardInterrupt:
        message = "interrupted during the output-error refinement; the result is the observer's averaged estimate"
        partial = replace(fr, stopped={"reason": "interrupted", "t": float(fr.result.t[-1]), "sample": fr.result.samples, "message": message})
        raise FitInterrupted(message, fr.result.samples - 1, float(fr.result.t[-1]), partial=partial) from None
    return replace(fr, refinement=ref)



def refinement_starts(fr: FitResult, records: Sequence[tuple]) -> dict[str, np.ndarray]:
    """The starts of the output-error search (refine.refine_starts), the observer's averaged
    estimate first: its final estimate, and the equation-error least-squares estimate of the
    longest record (baselines.least_squares), which needs no observer and so is a start when
    the observer's model is unstable."""
    from .equation_error import least_squares

    mdl = fr.config.model
    starts = {"average": mdl.theta_of(*fr.observer_estimate), "final": mdl.theta_of(fr.A_hat, fr.B_hat)}
    t, u, y = max(records, key=lambda r: len(r[0]))
    try:
        th = least_squares(mdl, t, y, u).theta[0]
    except (AdaptidError, np.linalg.LinAlgError, ValueError):
        th = None
    if th is not None and np.all(np.isfinite(th)):
        starts["least-squares"] = th
    return starts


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
    if method != "adaptive":  # a baseline over the segments together (baselines.run_baseline_segments)
        done = _fit_baseline_segments(config, [with_bias_input(config, r) for r in segments], method)
        return replace(done[-1], segments=tuple(done[:-1]))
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
    last = done[-1]
    if method == "adaptive" and len(done) > 1:  # what the segments found together, not the last one's alone
        recs = [(r.t, r.u, r.y) for r in (with_bias_input(config, r) for r in segments)]
        hold = "zoh" if config.refine.hold == "auto" and config.observer.input_hold == "zoh" else config.refine.hold
        last = replace(last, combined=combine(done, recs, config.model, hold))
    try:
        last = last if method != "adaptive" else refined(config, last, segments, progress)
    except FitInterrupted as e:
        raise FitInterrupted(str(e), e.index, e.t, partial=replace(e.partial, segments=tuple(done[:-1]))) from None
    return replace(last, segments=tuple(done[:-1]))



def _fit_baseline(config: Config, rec: Recording, method: str) -> FitResult:
    """A baseline (baselines.py) in the same result type; it filters the raw data itself."""
    return _fit_baseline_segments(config, [rec], method)[0]


def _fit_baseline_segments(config: Config, recs: Sequence[Recording], method: str) -> list[FitResult]:
    """A baseline over segments (baselines.run_baseline_segments), one FitResult per segment."""
    from . import baselines
    from ..inputs.config import check_method_options, ukf_dimension

    if method not in baselines.METHODS:
        raise ConfigError(f"--method must be one of {', '.join(baselines.METHODS)}; got {method!r}")
    for rec in recs:
        check_sizes(config, rec)
    mdl = config.model
    try:
        # the options were checked when [ls], [rls] or [ukf] was parsed; a Config made in Python
        # is checked here (check_method_options: ranges, integers for ls.window and ls.order)
        opts = check_method_options(method, dict(config.method_options.get(method, {})), ukf_dimension(mdl))
        cls = {"ls": baselines.LSOptions, "rls": baselines.RLSOptions, "ukf": baselines.UKFOptions}[method]
        options = cls(**opts)
        results = baselines.run_baseline_segments(method, mdl, [(r.t, r.y, r.u) for r in recs], options)
    except ConfigError as e:
        msg = str(e)
        raise ConfigError(msg if msg.startswith(config.source) else f"{config.source}: {msg}") from None
    except DataError as e:
        msg, src = str(e), recs[0].source if len(recs) == 1 else None
        raise DataError(msg if src is None or msg.startswith(src) else f"{src}: {msg}") from None
    out = []
    for rec, res in zip(recs, results):
        pre = pf.Prefiltered(rec.t, rec.y, rec.y.copy(), rec.u, np.ones(len(rec.t), dtype=bool))
        mask = config.averaging.mask(res.t)
        A_avg, B_avg = mdl.matrices_of(time_average(res.t[mask], res.theta[mask]))
        A_fin, B_fin = mdl.matrices_of(res.theta[-1])
        out.append(FitResult(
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
        ))
    return out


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
    plans = [make_plan(config, r, None if x_true is None else x_true[i]) for i, r in enumerate(recordings)]
    whiten = isinstance(plans[0].config.observer.regressor_gain, str) and plans[0].config.observer.regressor_gain == "whiten"
    auto_chosen = any(p.picked for p in plans)
    if not whiten and not auto_chosen:
        plans = [replace(p, spec=plans[0].spec) for p in plans]  # one configuration: one set-up core, copied per run
    passes = [Passes(p) for p in plans]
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
                spec_of[key] = pass_spec(p, k)
            specs.append(spec_of[key])
        try:
            results = run_many(specs, runs, workers=workers, backend=backend)
        except RunStopped as e:
            i = todo[getattr(e, "run", 0)]
            raise type(e)(f"{recordings[i].source}: pass {k}: {e}", e.index, e.t, what=e.what) from None
        avg = None if k == 1 else AveragingSpec(fraction=1.0)
        for i, r in zip(todo, results):
            passes[i].add(finish(plans[i], r, averaging=avg))
        todo = [i for i in todo if not passes[i].done]
        k += 1
    if not refine_output_error:
        return [ps.result() for ps in passes]
    return [refined(p.config, ps.result(), [r]) for p, ps, r in zip(plans, passes, recordings)]
