"""Stage 2 of a fit: the passes of the observer over the record.

Pass 1 starts from the configured initial values; each later pass from the
averaged estimates of the one before and the initial state of its simulated
model, from the third on with the gain lowered by ``gain_factor``; they stop
when the averaged estimates change by less than ``tolerance``. The pass
returned is the one whose averaged model, simulated over the record, fits the
filtered measurements best (PassesSpec).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..errors import DivergenceError, FitInterrupted, RunStopped
from ..inputs.config import AveragingSpec
from ..observer.observer import Observer, lyapunov
from ..observer.spec import EngineSpec, ObserverResult
from ..simulation.lti import ModelSimulation, simulate_model
from .plan import Plan
from .result import FitResult


def _stopped(plan: Plan, e: RunStopped) -> RunStopped:
    """The same stop, with the data row, the diagnosis of the sampling condition and the partial fit."""
    hint = f"; {plan.sampling.detail}" if isinstance(e, DivergenceError) and not plan.sampling.holds else ""
    rows = np.nonzero(plan.prefiltered.keep)[0]
    where = ""
    if isinstance(e, DivergenceError):  # the row matters for a blow-up, not for Ctrl-C
        where = f"{plan.recording.source}: {plan.recording.where(int(rows[min(e.index, len(rows) - 1)]))}: "
    message = f"{where}{e}{hint}"
    partial = None
    if isinstance(e.partial, ObserverResult) and e.partial.samples >= 2:
        kind = "diverged" if isinstance(e, DivergenceError) else "interrupted"
        partial = _with_V(plan, finish(plan, e.partial, stopped={"reason": kind, "t": e.t, "sample": e.index + 1, "message": message}))
    return type(e)(message, e.index, e.t, partial=partial, what=e.what)


def finish(plan: Plan, res: ObserverResult, stopped: dict | None = None, averaging=None) -> FitResult:
    mdl = plan.config.model
    pre = plan.prefiltered
    mask = (averaging or plan.config.averaging).mask(res.t)
    th_avg = time_average(res.t[mask], res.theta[mask])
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


def _with_V(plan: Plan, fr: FitResult) -> FitResult:
    """V(t) of Eq. (8) / Eq. (23) when the truth is known (evaluated once, for the result returned)."""
    res = fr.result
    if plan.truth is None or res.V is not None:
        return fr
    tr = plan.truth if plan.truth.x is None else replace(plan.truth, x=plan.truth.x[: res.samples])
    return replace(fr, result=replace(res, V=lyapunov(plan.spec, res.t, res.x_hat, res.theta, res.error, tr)))


def pass_spec(plan: Plan, k: int) -> EngineSpec:
    """The observer of pass k (1-based): the adaptation gain K times gain_factor^(k-2) from pass 3 on."""
    f = plan.config.passes.gain_factor ** max(0, k - 2)
    return plan.spec if f == 1.0 else replace(plan.spec, K=plan.spec.K.scaled(f))


def _next_start(plan: Plan, prev: FitResult, sim: ModelSimulation | None) -> tuple[np.ndarray, np.ndarray]:
    """Where the pass after ``prev`` starts: theta at prev's averaged estimates; x^ at the initial
    state of prev's simulated model (simulation/lti.py) when it is known, else the first filtered
    measurement and zeros."""
    mdl = plan.config.model
    theta0 = mdl.theta_of(prev.A_hat_avg, prev.B_hat_avg) - plan.spec.theta0
    if sim is not None and sim.stable:
        return theta0, sim.x0.copy()
    return theta0, np.concatenate([plan.prefiltered.y_f[0], np.zeros(mdl.n - mdl.p)])


def one_pass(plan: Plan, backend: str, k: int = 1, start: tuple | None = None, progress=None) -> FitResult:
    """Pass k over the record; a later pass starts at ``start`` = (theta, x^) (_next_start)
    and averages over the whole pass. ``progress``: told the share of the record done."""
    pre = plan.prefiltered
    obs = Observer(pass_spec(plan, k), backend=backend)
    theta0, x0 = start if start is not None else (None, None)
    try:
        res = obs.run(pre.t, pre.y, pre.u, y_f=pre.y_f, theta_start=theta0, x_start=x0, progress=progress)
    except RunStopped as e:
        raise _stopped(plan, e) from None
    return finish(plan, res, averaging=None if start is None else AveragingSpec(fraction=1.0))


def _simulated(plan: Plan, fr: FitResult) -> ModelSimulation:
    """fr's averaged model simulated over the filtered record (simulation/lti.py)."""
    pre = plan.prefiltered
    return simulate_model(fr.A_hat_avg, fr.B_hat_avg, pre.t, pre.u, pre.y_f)


class Passes:
    """The passes of one fit: their results, the simulation of each averaged model, the report,
    and the choice of the pass returned (PassesSpec)."""

    def __init__(self, plan: Plan) -> None:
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



def run_passes(plan: Plan, backend: str = "c", tell=None) -> FitResult:
    """Stage 2: the passes over the record (module docstring), the pass returned; ``tell``
    (what, share done) hears of each pass. A stop (divergence, Ctrl-C) after a complete pass
    raises with the best complete pass as the partial result (after_passes)."""
    passes = Passes(plan)
    count = plan.config.passes.count
    tell = tell or (lambda what, done: None)
    def within(k: int):  # the share of the passes done, by samples within pass k
        return lambda done: tell(f"pass {k} of {count}", (k - 1 + done) / count)

    try:
        tell(f"pass 1 of {count}", 0.0)
        passes.add(one_pass(plan, backend, progress=within(1)))
        while not passes.done:
            k = len(passes.fits) + 1
            tell(f"pass {k} of {count}", (k - 1) / count)
            passes.add(one_pass(plan, backend, k, start=passes.start(), progress=within(k)))
    except (RunStopped, KeyboardInterrupt) as e:
        if not passes.fits:
            raise
        raise after_passes(passes, e) from None
    return passes.result()


def after_passes(passes: "Passes", e: BaseException) -> RunStopped:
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



def _relative_change(a: FitResult, b: FitResult) -> float:
    """max_k |theta_b - theta_a|_k w_k / max_k |theta_b|_k w_k, each entry (i, j) weighted by
    w = std(phi_j) / std(y_i), its contribution to row i relative to the size of y_i: the same
    number in any units of the states and inputs (a change of units scales entry (i, j) by
    d_i / d_j and w by d_j / d_i)."""
    mdl = a.config.model
    ta = mdl.theta_of(a.A_hat_avg, a.B_hat_avg)
    tb = mdl.theta_of(b.A_hat_avg, b.B_hat_avg)
    pre = b.prefiltered
    sd_phi = np.std(np.hstack([pre.y_f, pre.u]), axis=0)
    sd_phi = np.where(sd_phi > 0, sd_phi, np.abs(np.hstack([pre.y_f, pre.u])).max(axis=0))  # a constant input: its size
    sd_y = np.maximum(np.std(pre.y_f, axis=0), 1e-300)
    w = sd_phi[mdl.regressor_index] / sd_y[mdl.rows]
    return float(np.abs((tb - ta) * w).max() / max(np.abs(tb * w).max(), 1e-300))


def _pass_entry(k: int, change: float | None, fr: FitResult, sim: ModelSimulation | None, y_f: np.ndarray) -> dict:
    e: dict = {"pass": k, "change": change}
    if sim is not None:
        e["output_error"] = sim.score(y_f)  # mean squared output error / variance (simulation/lti.py)
        e["fit_percent"] = [float(v) for v in sim.fit_percent(y_f)] if sim.stable else None
    err = fr.errors()
    if err is not None:
        e["error"] = err["average"]
    return e



def time_average(t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Trapezoidal time average of v (N, q) over t (N,)."""
    if len(t) < 2:
        return v[-1].copy()
    dt = np.diff(t)
    return 0.5 * ((v[1:] + v[:-1]) * dt[:, None]).sum(axis=0) / (t[-1] - t[0])
