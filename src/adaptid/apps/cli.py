"""Command-line tool ``adaptid``: design, simulate, fit, reproduce.

Errors in the user's input are printed as one line, ``adaptid: error: ...``,
with exit status 2 and no traceback.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import AdaptidError, counted


def _fmt(M: np.ndarray, indent: str = "    ") -> str:
    s = np.array2string(np.asarray(M) + 0.0, precision=6, suppress_small=True, max_line_width=100)
    return "\n".join(indent + line for line in s.splitlines())


def cmd_design(args: argparse.Namespace) -> int:
    from ..inputs.config import load
    from ..identify.configure import design_sampling, make_design

    cfg = load(args.config)
    d = make_design(cfg)
    rate = args.rate if args.rate is not None else (cfg.simulation.rate_hz if cfg.simulation is not None else None)
    conditions = list(d.conditions)
    if rate is not None:  # the fit checks it against the record; with a rate known, say it now
        conditions.append(design_sampling(cfg, d, rate))
    mdl = cfg.model
    sec = "Section II: all states measured" if mdl.full_state else "Section III: the first p states measured"
    print(f"{args.config}: {sec} (n = {mdl.n}, m = {mdl.m}, p = {mdl.p})")
    print(f"unknowns ({mdl.q}): {' '.join(mdl.parameter_names())}")
    if not mdl.full_state:
        print("A_bar (Remark 3.5" + (", coupling A2 kept" if d.coupling else ", A2 in phi") + "):")
        print(_fmt(d.A_bar))
        print("B_bar:")
        print(_fmt(d.B_bar))
        print("L = [L1; -A3] (Fact 3.12):")
        print(_fmt(d.L))
    print("A_H:" if mdl.full_state else "A_H = A_bar + L C:")
    print(_fmt(d.A_H))
    print(f"eig(A_H): {np.array2string(np.linalg.eigvals(d.A_H), precision=6)}")
    print("Q:")
    print(_fmt(d.Q))
    print("P (Eq. 3):" if mdl.full_state else "P~ (Eq. 18):")
    print(_fmt(d.P_tilde))
    if not mdl.full_state:
        print("P = C P~ C^T (Eq. 21):")
        print(_fmt(d.P))
    print(f"sigma_bar_P = {d.sigma_P:.6g}" if mdl.full_state else f"sigma_bar_P~ = sigma_max(P~) = {d.sigma_P:.6g} (Remark 3.11)")
    if mdl.full_state:
        if d.sigma_star is not None:
            print(f"sigma* = 2 sigma_bar_P (sigma_bar_A + 2) = {d.sigma_star:.6g}  (sigma_bar_A = {d.sigma_A:g})")
        else:
            print("sigma*: not computed (model.sigma_A not given)")
    else:
        print(f"sigma~* = sigma_bar_P~ (||A0 - L|| + 2) = {d.sigma_tilde_star:.6g} at the initial estimate")
    print("conditions:")
    for c in conditions:
        mark = "holds" if c.holds else ("FAILS" if c.required else "does not hold")
        print(f"  [{mark}] {c.name}: {c.text()}")
    sampled = conditions[-1] if rate is not None else None
    if not d.ok:
        print("the observer cannot run: a required condition fails")
    elif sampled is not None and not sampled.holds:
        print(f"the observer cannot run at {rate:g} Hz: its integrator is unstable at that sample time (above)")
    else:
        print("the observer can run" + (f" at {rate:g} Hz" if sampled is not None else " (the sample time is checked against the record when it is known: --rate HZ)"))
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from ..inputs.config import load
    from ..inputs.recording import write_csv
    from ..errors import ConfigError
    from ..simulation.truth import run_simulation

    cfg = load(args.config)
    if cfg.simulation is None:
        raise ConfigError(f"{args.config}: no [simulation] table")
    if args.seed is not None and args.seed < 0:
        raise ConfigError(f"--seed must be an integer >= 0, got {args.seed}")
    sim = run_simulation(cfg.simulation, cfg.truth_A, cfg.truth_B, cfg.model.p, seed=args.seed, bias=cfg.model.bias)
    mdl = cfg.model
    named = cfg.data is not None and all(isinstance(c, str) for c in (cfg.data.time,) + cfg.data.inputs + cfg.data.outputs)
    if named:
        tname, unames, ynames = cfg.data.time, list(cfg.data.inputs), list(cfg.data.outputs)
    else:  # no [data], or columns given by index: default names in that order
        tname, unames, ynames = "t", [f"u{i + 1}" for i in range(mdl.inputs)], [f"y{i + 1}" for i in range(mdl.p)]
    header = [tname] + unames + ynames + [f"x{i + 1}_true" for i in range(mdl.n)]
    u = sim.u[:, : mdl.inputs]  # without the constant input of a bias column
    out = Path(args.out)
    if str(args.out).strip() == "":
        raise ConfigError("--out: empty file name")
    if out.is_symlink():
        out = out.resolve()  # write the file the link points to, keep the link
    if out.is_dir():
        raise ConfigError(f"{out}: is a directory; --out needs a file name")
    if out.exists() and not out.is_file():
        raise ConfigError(f"{out}: is not a regular file; --out needs a file name")
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        write_csv(tmp, header, [sim.t[:, None], u, sim.y, sim.x])
        tmp.replace(out)
    except OSError as e:
        raise AdaptidError(f"{out}: cannot write ({e.strerror})") from None
    finally:
        tmp.unlink(missing_ok=True)  # gone after the rename; left only by a failure or Ctrl-C
    print(f"wrote {out}: {len(sim.t)} samples over {sim.t[-1] - sim.t[0]:g} s (seed {cfg.simulation.seed if args.seed is None else args.seed})")
    return 0


def _say_ignored(cfg, what: str) -> None:
    """A note for the [data] keys that apply to recorded files only."""
    d = cfg.data
    if d is None:
        return
    keys = [k for k, on in (("segments", bool(d.segments)), ("validation", d.validation is not None), ("detrend", d.detrend != "none")) if on]
    if keys:
        print(f"adaptid: note: {what} does not use data.{', data.'.join(keys)} (they apply to recorded files in fit and validate)", file=sys.stderr)


def _write_fit_held(out: str, fr, data: str, plots: bool, warnings: list[str] = (), extra: dict | None = None, every: int = 1,
                    **formats) -> bool:
    """write_fit; False when a Ctrl-C came while the result was swapped in (it is whole). A
    Ctrl-C before that leaves the folder as it was (KeyboardInterrupt)."""
    from ..outputs.files import InterruptedAfterWrite
    from .fitfiles import write_fit

    try:
        write_fit(out, fr, data, plots, warnings, extra, every, **formats)
    except InterruptedAfterWrite:
        return False
    return True


class _Progress:
    """A progress bar on a terminal's standard error (tqdm, as wide as the terminal): the stage
    that runs (reading a file, each pass, the output-error refinement by its simulations,
    writing) and the share of it done, with the clock redrawn twice a second from a thread
    while a stage computes; a fit not on a terminal makes none."""

    def __init__(self, what: str) -> None:
        import threading

        from tqdm import tqdm

        self.what = what
        self.bar = tqdm(total=100, desc=what, file=sys.stderr, dynamic_ncols=True, leave=False, mininterval=0.1,
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._redraw, daemon=True)
        self._thread.start()

    def _redraw(self) -> None:
        while not self._stop.wait(0.5):
            self.bar.refresh()

    def __call__(self, stage: str, done: float) -> None:
        self.bar.set_description_str(f"{self.what}: {stage}", refresh=False)
        self.bar.n = int(round(100 * min(max(done, 0.0), 1.0)))
        self.bar.refresh()

    def say(self, line: str) -> None:
        """A line on standard error above the bar."""
        self.bar.write(line, file=sys.stderr)

    def done(self) -> None:
        """Remove the bar (again: nothing)."""
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join()
            self.bar.close()


VERDICT_EXIT = 4  # fit --strict: the verdict is not good


def cmd_fit(args: argparse.Namespace) -> int:
    progress = _Progress("fit") if sys.stderr.isatty() else None
    try:
        return _fit(args, progress)
    finally:  # an error's line is not written over a bar
        if progress:
            progress.done()


def _fit(args: argparse.Namespace, progress: _Progress | None) -> int:
    from ..inputs.config import load
    from ..errors import DivergenceError, RunStopped
    from ..identify.auto import describe
    from .fitfiles import fit_prepared, fit_warnings, read_for_fit
    from ..outputs.files import check_inputs_kept, holds_result

    check_inputs_kept(args.out, [args.config, *args.data] + ([args.validate] if args.validate is not None else []))
    cfg = load(args.config)
    data = read_for_fit(cfg, args.data, args.validate, str(args.config), progress)
    notes, read_warnings, dropped, data_name = data.notes, data.read_warnings, data.dropped, data.data_name  # notes: said once the fit has run
    say = progress.say if progress else (lambda line: print(line, file=sys.stderr))
    for w in read_warnings:  # said before the fit: its own messages may follow from it (a time in milliseconds)
        say(f"adaptid: warning: {w}")
    try:
        fr = fit_prepared(cfg, data, method=args.method, progress=progress)
    except RunStopped as e:
        if progress:
            progress.done()
        message = str(e)
        interrupted = not isinstance(e, DivergenceError)
        if e.partial is not None and interrupted and holds_result(args.out):  # Ctrl-C: an older result is not replaced
            message += f"; nothing was written, the older result in {args.out}/ is as it was"
        elif e.partial is not None:
            _write_fit_held(args.out, e.partial, data_name, not args.no_plots, notes + read_warnings, {"dropped_rows": dropped}, args.trajectories_every,
                            **_formats(args))
            message += f"; the results up to t = {e.partial.result.t[-1]:.12g} s are in {args.out}/, marked incomplete"
        else:
            message += "; nothing was written (it stopped before two samples were processed)"
        print(f"adaptid: error: {message}", file=sys.stderr)
        return 3 if isinstance(e, DivergenceError) else 130
    warnings = fit_warnings(fr)
    if progress:
        progress(f"writing {args.out}/", 0.0)  # then each file (write_fit)
    written = _write_fit_held(args.out, fr, data_name, not args.no_plots, notes + read_warnings + warnings, {"dropped_rows": dropped},
                              args.trajectories_every, progress=progress, **_formats(args))
    if progress:
        progress.done()
    if not written:
        print(f"adaptid: error: interrupted; the complete result was written to {args.out}/ first", file=sys.stderr)
        return 130
    for w in notes:
        print(f"adaptid: note: {w}", file=sys.stderr)
    for w in warnings:
        print(f"adaptid: warning: {w}", file=sys.stderr)
    mdl = cfg.model
    what = f"{len(fr.segments) + 1} segments, the last" if fr.segments else "one record"
    print(f"fit {data_name} ({fr.method}, {what}): {fr.samples} samples over {fr.duration:g} s; estimates in {args.out}/estimates.json"
          + ("" if args.no_plots else f", report in {args.out}/report.html"))
    if fr.picked and fr.method == "adaptive":
        print("  picked from the data: " + describe(fr.picked))
    if len(fr.passes) > 1:
        outs = cfg.output_labels(fr.recording.names)

        def one(p):
            parts = [] if p["change"] is None else [f"change {p['change']:.2g}"]
            if p.get("fit_percent"):
                parts.append("fit " + ", ".join(f"{o} {v:.1f} %" for o, v in zip(outs, p["fit_percent"])))
            return f"{p['pass']}" + (f" ({', '.join(parts)})" if parts else "") + (" <- returned" if p.get("selected") else "")

        print("  passes: " + "; ".join(one(p) for p in fr.passes))
    ref = fr.refinement
    if ref is not None:
        print(f"  output-error refinement (u {ref.hold} between samples, {counted(ref.evaluations, 'simulation')}): {ref.message}; "
              f"the estimate is the {'refined' if ref.accepted else 'segments' if fr.combined is not None else 'averaged'} one")
        if fr.std_errors is not None:
            print(f"  standard errors: {ref.std_error_kind}; they assume an exact input")
    names = mdl.parameter_names()
    cols = [("final", mdl.theta_of(fr.A_hat, fr.B_hat)), ("average", mdl.theta_of(fr.A_hat_avg, fr.B_hat_avg))]
    if fr.combined is not None:
        print(f"  the observer over the {len(fr.segments) + 1} segments: {fr.combined.which} fits them best (estimates.json: segments_combined)")
        cols.append(("segments", mdl.theta_of(fr.combined.A, fr.combined.B)))
    if fr.estimate_kind == "refined":
        cols.append(("refined", mdl.theta_of(fr.A_est, fr.B_est)))
        if fr.std_errors is not None:
            cols.append(("std. error", fr.std_errors))
    w = max(len(n) for n in names)
    print(f"  {'':{w}}  " + " ".join(f"{c:>11}" for c, _ in cols))
    for i, n in enumerate(names):
        print(f"  {n:{w}}  " + " ".join(f"{v[i]:#11.5g}" for _, v in cols))  # 5 significant digits, trailing zeros kept
    err, rel = fr.errors(), fr.errors(relative=True)
    if err is not None:
        kind = fr.estimate_kind
        print(f"  max abs error vs [truth]: final {err['final']:.3g}, average {err['average']:.3g}"
              + (f", {kind} {err['estimate']:.3g}" if kind != "average" else ""))
        print(f"  max relative error per entry vs [truth]: final {rel['final']:.3g}, average {rel['average']:.3g}"
              + (f", {kind} {rel['estimate']:.3g}" if kind != "average" else ""))
    if fr.validation is not None:
        _print_validation(fr.validation, cfg.output_labels(fr.recording.names, fr.recording.units))
    print(fr.verdict.text())
    return VERDICT_EXIT if args.strict and not fr.verdict.good else 0


def _print_validation(v, names: list[str]) -> None:
    fits = ", ".join(f"{names[i]} {f:.1f} %" for i, f in enumerate(v.fit_percent))
    how = "" if v.simulation.stable else " (the model's simulation diverges)"
    if v.simulation.pieces > 1:
        how = f" (in {v.simulation.pieces} pieces, each from its own initial state: the model is unstable)"
    if v.parts > 1:
        how += f" (split at its {v.parts - 1} time gap{'s' if v.parts > 2 else ''}, each part from its own initial state, as a fit's segments)"
    print(f"  validation on {v.source} ({len(v.y)} samples): fit {fits}" + how)
    for i, r in enumerate(v.residuals):
        print(f"    residual {names[i]}: bias {r.bias:.3g}, std {r.std:.3g}, {100 * r.whiteness_outside:.0f} % of autocorrelations outside the 95 % band"
              f" ({'white' if r.white else 'not white'}; Ljung-Box p = {r.ljung_box_p:.2g})")


def cmd_validate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..inputs.config import load
    from ..errors import ConfigError
    from ..identify.plan import with_bias_input
    from ..outputs.files import OutputDir, check_inputs_kept, to_jsonable, write_json
    from ..inputs.readers import detrend, read_recording, split
    from ..identify.validation import validate
    from ..inputs.estimates import estimate_matrices, read_estimates

    if args.out is not None:
        check_inputs_kept(args.out, [args.config, args.data])
    cfg = load(args.config)
    if cfg.data is None:
        raise ConfigError(f"{args.config}: no [data] table (time, inputs, outputs columns)")
    if args.out is not None and (Path(args.out) / "estimates.json").exists():
        raise ConfigError(f"--out {args.out}: holds a fit (estimates.json), which a validation result would replace; give another folder")
    which = "final" if args.final else "average" if args.average else "estimate"
    mdl = cfg.model
    models = []  # (estimates.json, its doc, A, B, which)
    for given in args.estimates:
        doc, est = read_estimates(given)
        models.append((est, doc, *estimate_matrices(doc, mdl, which, est)))
    rec = read_recording(args.data, cfg.data)
    segments, val = split(rec, cfg.data, str(args.data))
    # the validation range; else the record (one segment: as fitted, detrended like it)
    part = val if val is not None else (segments[0] if len(segments) == 1 else detrend(rec, cfg.data.detrend))
    part = with_bias_input(cfg, part)
    labels = cfg.output_labels(rec.names, rec.units)
    results = []
    for est, doc, A, B, used in models:
        v = validate(A, B, part.t, part.u, part.y, source=part.source)
        label = {"final": "final", "average": "averaged", "estimate": f"returned ({doc.get('estimate', 'average')})"}[used]
        print(f"validate {est} ({label} estimates) on {args.data}")
        _print_validation(v, labels)
        results.append(v)
    if rec.dropped:
        print(f"adaptid: note: {args.data}: {rec.dropped} data rows with missing values left out (data.missing = \"drop\")", file=sys.stderr)
    for w in rec.warnings:
        print(f"adaptid: warning: {w}", file=sys.stderr)
    est, doc, A, B, used = models[0]  # the states: of the first model
    st = _validation_states(A, B, part, doc)
    if st is not None:
        print(f"  states{' (of the first estimates)' if len(models) > 1 else ''}: Kalman filter and RTS smoother of these estimates, the noise "
              f"{'of the fit' if st.noise_source == 'given' else 'estimated on this record'};"
              f" innovations white: {'yes' if st.white else 'no'}, mean NIS {st.nis_mean:.3g} (band {st.nis_band[0]:.3g}-{st.nis_band[1]:.3g})")
        for c in st.checks():
            print(f"adaptid: warning: {c}", file=sys.stderr)
    if args.out is not None:
        from ..inputs.recording import write_csv
        from ..outputs.plots import FigureSet

        with OutputDir(args.out) as tmp:
            figures = FigureSet(tmp, args.figure_format, args.dpi)
            if not args.no_plots:
                _validation_figures(figures, part, models, results, labels)
            docs = [{"estimates": str(e), "which": w, **v.as_dict()} for (e, _, _, _, w), v in zip(models, results)]
            doc_out = {"adaptid_version": __version__, **docs[0]}
            if len(docs) > 1:
                doc_out["models"] = docs
            written = ["validation.json"]
            if st is not None:
                from ..identify.result import signal_names
                from ..outputs.files import state_columns

                _, outputs, states = signal_names(mdl, rec.names)
                header, cols = state_columns(st, states, outputs)
                time = rec.names[0] if rec.names and rec.names[0] not in header else "t"
                write_csv(tmp / "states.csv", [time] + header, [st.t[:, None]] + cols)
                written.append("states.csv")
                doc_out["states"] = st.as_dict()
                if not args.no_plots:
                    from ..outputs.plots import kalman_states_figure

                    figures.save(kalman_states_figure(st.t, st.x_smoothed, st.sd_smoothed, st.x_filtered, part.y, cfg.state_labels(rec.names, rec.units),
                                                      title=f"states on {part.source}: Kalman filter and RTS smoother"), "kalman_states")
            write_json(tmp / "validation.json", to_jsonable(doc_out))
        print(f"  written to {args.out}/ ({', '.join(written + figures.written)})")
    return 0


def _validation_figures(figures, part, models, results, labels) -> None:
    """validation.<fmt>: every model's simulation against the record in one compare plot;
    autocorrelation.<fmt>: the residuals of each stable model (the first when several)."""
    from ..outputs.modelplots import autocorrelation_figure, compare_figure

    names = [_model_name(est, i) for i, (est, *_rest) in enumerate(models)]
    if len(set(names)) < len(names):
        names = [f"{i + 1}: {n}" for i, n in enumerate(names)]
    stable = [(n, v) for n, v in zip(names, results) if v.simulation.stable]
    if not stable:
        return
    figures.save(compare_figure(part.t, part.y, [(n, v.simulation.y, v.fit_percent) for n, v in stable], labels=labels,
                                title=f"validation on {part.source}"), "validation")
    n, v = stable[0]
    figures.save(autocorrelation_figure(v.y - v.simulation.y, labels=labels, title=f"autocorrelation of the residuals of {n} on {part.source}"),
                 "autocorrelation")


def _model_name(est, i: int) -> str:
    """A model's name in a compare plot: its fit folder ("fit1"), or the file."""
    from pathlib import Path

    est = Path(est)
    return est.parent.name if est.name == "estimates.json" and est.parent.name else est.name


def _validation_states(A, B, part, doc):
    """The states of a validation record from the estimates: the fit's noise covariances when
    its estimates.json has them (its "states"), else estimated here. None when the model gives none."""
    from ..identify.states import MAX_STATES, estimate_states

    n, p = A.shape[0], part.y.shape[1]
    if n > MAX_STATES:
        return None
    noise = doc.get("states") if isinstance(doc, dict) else None
    Q = R = None
    if isinstance(noise, dict):
        try:
            q = np.array(noise.get("process_noise_diagonal"), dtype=float)
            r = np.array(noise.get("measurement_noise_diagonal"), dtype=float)
            if q.shape == (n,) and r.shape == (p,) and np.all(np.isfinite(q)) and np.all(np.isfinite(r)) and q.min() >= 0 and r.min() >= 0:
                Q, R = q, r
        except (TypeError, ValueError):
            pass
    if len(part.t) < 3:
        return None
    try:
        with np.errstate(all="ignore"):
            st = estimate_states(A, B, part.t, part.u, part.y, hold="auto", process_noise=Q, measurement_noise=R)
    except (np.linalg.LinAlgError, ValueError):
        return None
    return st if np.all(np.isfinite(st.x_smoothed)) and np.all(np.isfinite(st.sd_smoothed)) else None


class _Stop(Exception):
    """Leave an OutputDir without writing, with this exit status."""

    def __init__(self, status: int) -> None:
        super().__init__(status)
        self.status = status


def cmd_montecarlo(args: argparse.Namespace) -> int:
    try:
        return _montecarlo(args)
    except _Stop as e:
        return e.status


def _montecarlo(args: argparse.Namespace) -> int:
    import itertools
    import time

    from ..inputs.config import load
    from ..inputs.recording import write_csv
    from .montecarlo import montecarlo
    from ..outputs.files import OutputDir, to_jsonable, write_json

    keys, grids = _sweeps(args.sweep or [])
    points = [dict(zip(keys, vals)) for vals in itertools.product(*grids)] if keys else [{}]
    cfgs = [load(args.config, p or None) for p in points]  # every point checked before the study runs
    cfg = cfgs[0]
    _say_ignored(cfg, "a Monte Carlo study (each seed is one simulated record)")
    engine = "dask" if args.scheduler is not None else args.engine
    t0 = time.perf_counter()
    from ..errors import DivergenceError, RunStopped

    import contextlib

    with OutputDir(args.out) as tmp:  # an --out that cannot be written is found before the study runs
        try:
            from .engine import dask_session

            # one cluster for every point of a sweep
            with dask_session(None, args.scheduler, args.workers) if engine == "dask" else contextlib.nullcontext() as client:
                studies = [montecarlo(c, args.runs, seed0=args.seed, workers=args.workers, engine=engine, client=client) for c in cfgs]
        except RunStopped as e:
            print(f"adaptid: error: {e}; nothing was written", file=sys.stderr)
            raise _Stop(3 if isinstance(e, DivergenceError) else 130) from None
        elapsed = time.perf_counter() - t0
        names = cfg.model.column_names()  # mc.names as CSV columns
        header = [k for k in keys] + ["seed"] + [f"{n}_final" for n in names] + [f"{n}_avg" for n in names] + ["max_abs_error_final", "max_abs_error_avg"]
        lines = []
        for point, mc in zip(points, studies):
            swept = [np.full(len(mc.seeds), float(point[k]) if _is_number(point[k]) else np.nan) for k in keys]
            lines.append(np.column_stack(swept + [mc.seeds, mc.theta_final, mc.theta_avg, mc.error_final, mc.error_avg]))
        integers = {len(keys): np.concatenate([mc.seeds for mc in studies])}
        write_csv(tmp / "runs.csv", header, np.vstack(lines), integers=integers)
        doc = {"adaptid_version": __version__, "config": str(args.config), "seconds": elapsed, "engine": engine}
        if keys:
            doc["sweep"] = {k: list(g) for k, g in zip(keys, grids)}
            doc["points"] = [{"values": p, **mc.summary()} for p, mc in zip(points, studies)]
        else:
            doc.update(studies[0].summary())
        write_json(tmp / "montecarlo.json", to_jsonable(doc))
    print(f"{args.runs} runs (seeds {args.seed} .. {args.seed + args.runs - 1})" + (f" at each of {len(points)} points" if keys else "")
          + f" in {elapsed:.2f} s on {'Dask' if engine == 'dask' else 'local threads'}; results in {args.out}/")
    for p, mc in zip(points, studies):
        summ = mc.summary()
        ef, ea = summ["max_abs_error_final"], summ["max_abs_error_average"]
        if keys:
            print("  " + ", ".join(f"{k} = {v}" for k, v in p.items()) + ":")
        print(f"  max abs error, final:    median {ef['median']:.3g}  [p05 {ef['p05']:.3g}, p95 {ef['p95']:.3g}]")
        print(f"  max abs error, averaged: median {ea['median']:.3g}  [p05 {ea['p05']:.3g}, p95 {ea['p95']:.3g}]")
    return 0


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _sweeps(items: list[str]) -> tuple[list[str], list[list]]:
    """--sweep KEY=V1,V2,...: the dotted keys and their values (TOML literals: 10, 1e-3, "auto",
    [1, 2]; commas inside brackets or quotes belong to the value)."""
    import tomllib

    keys, grids = [], []
    for item in items:
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq or not key or not text.strip():
            raise AdaptidError(f"--sweep {item!r}: give KEY=V1,V2,... (observer.gamma_A=1,10,100)")
        if key in keys:
            raise AdaptidError(f"--sweep {key}: given twice")
        parts, depth, quote, cur = [], 0, None, ""
        for ch in text:
            if quote:
                quote = None if ch == quote else quote
            elif ch in "\"'":
                quote = ch
            elif ch in "[{":
                depth += 1
            elif ch in "]}":
                depth -= 1
            elif ch == "," and depth == 0:
                parts.append(cur)
                cur = ""
                continue
            cur += ch
        parts.append(cur)
        values = []
        for part in parts:
            try:
                values.append(tomllib.loads(f"v = {part.strip()}")["v"])
            except tomllib.TOMLDecodeError:
                values.append(part.strip())  # a bare word: a string
        keys.append(key)
        grids.append(values)
    return keys, grids


def cmd_fleet(args: argparse.Namespace) -> int:
    from ..inputs.config import load
    from .fleet import FleetInterrupted, config_digest, expand, run_fleet

    if not args.data and not args.files_from:
        raise AdaptidError("no recordings given: --data PATTERN ... or --files-from LIST")
    out = Path(args.out)
    if out.suffix.lower() not in (".parquet", ".csv"):
        raise AdaptidError(f"--out {args.out}: the table is written as .parquet or .csv; name it so")
    if out.is_dir():
        raise AdaptidError(f"--out {args.out}: is a folder; give the table's file name")
    try:
        text = Path(args.config).read_bytes()
    except OSError as e:
        raise AdaptidError(f"{args.config}: cannot read ({e.strerror})") from None
    cfg = load(args.config)
    if cfg.data is None:
        raise AdaptidError(f"{args.config}: no [data] table (time, inputs, outputs columns)")
    files = expand(args.data or [], args.files_from or [])
    bar = None
    if sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=len(files), desc="fleet", unit="rec", file=sys.stderr, dynamic_ncols=True, leave=False, mininterval=0.2)

    def progress(done: int, total: int) -> None:
        if bar is not None:
            bar.total = total
            bar.n = done
            bar.refresh()

    try:
        run = run_fleet(cfg, files, out=out, config_hash=config_digest(None, text), engine=args.engine, scheduler=args.scheduler,
                        workers=args.workers, each_segment=args.each_segment, method=args.method,
                        per_record_out=args.per_record_out, plots=args.plots, config_name=str(args.config), progress=progress)
    except FleetInterrupted as e:
        if bar is not None:
            bar.close()
        kept = f"kept in {e.journal}" if e.journal is not None and e.journal.exists() else "nothing kept"
        print(f"adaptid: error: interrupted; {e.done} of {e.total} recordings done, {kept}; run the same command again to go on "
              f"(the done ones are not fitted again); {args.out} was not written", file=sys.stderr)
        return 130
    finally:
        if bar is not None:
            bar.close()
    c = run.counts
    verdicts: dict[str, int] = {}
    for r in run.rows:
        if r["status"] == "ok":
            verdicts[r["verdict"]] = verdicts.get(r["verdict"], 0) + 1
    rate = run.fitted / run.seconds if run.seconds > 0 else float("nan")
    where = {"dask": f"Dask, {counted(run.workers, 'worker')}" + (f" at {args.scheduler}" if args.scheduler else " (a local cluster)"),
             "processes": f"{counted(run.workers, 'local process', 'local processes')}", "serial": "this process"}[run.engine]
    did = f"{run.fitted} fitted on {where} in {run.seconds:.2f} s ({rate:.3g} recordings/s)" if run.fitted else f"nothing to fit ({run.seconds:.2f} s)"
    print(f"fleet: {counted(len(run.rows), 'recording')} in {args.out}: {did}" + (f", {run.skipped} already done" if run.skipped else ""))
    print("  " + ", ".join(f"{v} {k}" for k, v in sorted(c.items())) + (" (verdicts: " + ", ".join(f"{v} {k}" for k, v in sorted(verdicts.items())) + ")" if verdicts else ""))
    bad = [r for r in run.rows if r["status"] != "ok"]
    for r in bad[:10]:
        where = f"{r['file']}{' segment ' + r['segment'] if r['segment'] else ''}"
        print(f"  {r['status']}: " + (r["error"] if r["error"].startswith(r["file"]) and not r["segment"] else f"{where}: {r['error']}"))
    if len(bad) > 10:
        print(f"  ... and {len(bad) - 10} more (the error column of the table)")
    return 0


def cmd_fleet_report(args: argparse.Namespace) -> int:
    from ..outputs.fleetreport import render_fleet
    from ..outputs.files import OutputDir
    from .fleet import read_rows

    table = Path(args.table)
    if not table.exists():
        raise AdaptidError(f"{args.table}: no such file")
    rows = read_rows(table)
    if not rows:
        raise AdaptidError(f"{args.table}: the table has no rows")
    if args.meta is not None:
        rows = join_meta(rows, args.meta)
    if args.by is not None and args.by not in rows[0]:
        raise AdaptidError(f"--by {args.by}: no such column (there are: {', '.join(rows[0])})")
    with OutputDir(args.out) as tmp:
        summary = render_fleet(rows, tmp, by=args.by, source=str(args.table), figure_format=args.figure_format, dpi=args.dpi)
    print(f"fleet report of {counted(len(rows), 'recording')} in {args.out}/fleet.html: {summary}")
    return 0


def join_meta(rows: list[dict], path: str) -> list[dict]:
    """The rows with the columns of a CSV of metadata (a ``file`` column: the recording's path or
    name; others: tail number, date ...) joined on the file."""
    import csv

    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            meta = list(csv.DictReader(f))
    except OSError as e:
        raise AdaptidError(f"--meta {path}: cannot read ({e.strerror})") from None
    if not meta or "file" not in meta[0]:
        raise AdaptidError(f"--meta {path}: needs a header with a 'file' column")
    by_name = {}
    for m in meta:
        by_name[m["file"]] = m
        by_name.setdefault(Path(m["file"]).name, m)
    out = []
    for r in rows:
        m = by_name.get(r["file"]) or by_name.get(Path(r["file"]).name) or {}
        out.append({**r, **{k: v for k, v in m.items() if k != "file" and k not in r}})
    return out


def cmd_stream(args: argparse.Namespace) -> int:
    import signal

    from ..inputs.config import load
    from ..errors import DivergenceError
    from .stream import MAX_SKIPPED, StreamControl, run_stream

    cfg = load(args.config)
    _say_ignored(cfg, "a stream")
    control = StreamControl()

    def on_sigint(signum, frame):  # noqa: ARG001
        if control.idle:  # waiting for input: nothing is half done
            raise KeyboardInterrupt
        control.stop = True  # finish the block in hand, write its estimates, then stop

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        stats = run_stream(
            cfg, sys.stdin.buffer, sys.stdout, sys.stderr, every=args.every, resume=args.resume, save=args.save,
            control=control, filtered=args.filtered, from_fit=args.from_fit, alarms=args.alarms, method=args.method,
        )
    except DivergenceError as e:
        print(f"adaptid: error: {e}" + (f"; state saved to {args.save}" if args.save else ""), file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("adaptid: error: stream interrupted" + (f"; state saved to {args.save}" if args.save else ""), file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGINT, previous)
    if stats.interrupted:
        print(
            f"adaptid: error: stream interrupted after {stats.accepted} samples"
            + (f"; state saved to {args.save}" if args.save else ""),
            file=sys.stderr,
        )
        return 130
    print(
        f"adaptid: stream: {counted(stats.accepted, 'sample')}, {counted(stats.skipped, 'line')} skipped, {counted(stats.written, 'estimate')} written",
        file=sys.stderr,
    )
    if stats.lines and stats.skipped > MAX_SKIPPED * stats.lines:
        print(f"adaptid: error: {stats.skipped} of the {stats.lines} data lines were skipped, more than {100 * MAX_SKIPPED:g} %:"
              " the estimates are of what was left", file=sys.stderr)
        return 2
    return 0


def cmd_codegen(args: argparse.Namespace) -> int:
    from ..inputs.config import load
    from ..outputs.codegen import generate
    from ..outputs.files import OutputDir

    cfg = load(args.config)
    if args.estimates is not None and not Path(args.estimates).exists():
        raise AdaptidError(f"--estimates {args.estimates}: no such fit folder or estimates.json")
    with OutputDir(args.out) as tmp:
        files = generate(cfg, tmp, estimates=args.estimates, name=args.name)
    print(f"adaptid: codegen: wrote {len(files)} files to {args.out}: {', '.join(files)}; build with make -C {args.out}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from .reproduce import EXAMPLES, run_example, summary

    if not str(args.out).strip():
        raise AdaptidError("--out: empty folder name")
    names = list(EXAMPLES) if args.example == "all" else [args.example]
    out = Path(args.out)
    for name in names:
        dest = out / name if len(names) > 1 else out
        runs = run_example(name, dest, plots=not args.no_plots, figure_format=args.figure_format, dpi=args.dpi)
        print(summary(name, runs))
        print(f"  written to {dest}/ (estimates.json, trajectories.csv{', figures' if not args.no_plots else ''})")
        print()
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``adaptid: error: ...`` and exit status 2."""

    def error(self, message: str):  # noqa: D102
        self.exit(2, f"adaptid: error: {message} (see '{self.prog} --help')\n")


def _positive_float(text: str) -> float:
    """An argparse type: a finite number > 0 (argparse turns the ValueError into a one-line error)."""
    value = float(text)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(text)
    return value


_positive_float.__name__ = "positive number"


def _whole(text: str) -> int:
    """An argparse type: a whole number >= 0."""
    value = int(text)
    if value < 0:
        raise ValueError(text)
    return value


_whole.__name__ = "whole number >= 0"  # argparse names the type so: "invalid positive number value: '-1'"


def _figure_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--figure-format", choices=["png", "svg", "pdf"], default="png", help="format of the figures (default png)")
    p.add_argument("--dpi", type=_positive_float, default=110, help="resolution of the figures in dots per inch (default 110)")


def _formats(args: argparse.Namespace) -> dict:
    """The output formats of a fit's folder from its options."""
    return {"figure_format": args.figure_format, "dpi": args.dpi, "trajectories_format": args.trajectories_format}


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="adaptid",
        description="Adaptive parameter identification and state estimation of x' = Ax + Bu + w "
        "(Lyapunov-based adaptive observers, Mallikarjunan & Madyastha).",
    )
    ap.add_argument("--version", action="version", version=f"adaptid {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("design", help="print the observer design (P, sigma*, conditions) of a configuration")
    p.add_argument("config", help="configuration file (TOML)")
    p.add_argument("--rate", type=_positive_float, default=None, metavar="HZ",
                   help="the sample rate, to check the sampling condition (default: [simulation] rate_hz, when given)")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("simulate", help="simulate the [truth] system of a configuration into a CSV file")
    p.add_argument("config", help="configuration file (TOML) with [truth] and [simulation]")
    p.add_argument("--out", required=True, help="CSV file to write")
    p.add_argument("--seed", type=int, default=None, help="noise seed (default: simulation.seed)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("fit", help="run the adaptive observer on a recording (CSV, Parquet or .mat)")
    p.add_argument("config", help="configuration file (TOML) with [data] columns")
    p.add_argument("--data", required=True, nargs="+", metavar="FILE",
                   help="the recording: CSV with a header row, Parquet (.parquet) or MATLAB v5 (.mat); several files are fitted in turn as segments")
    p.add_argument("--out", required=True, help="output folder (estimates.json, trajectories.csv, figures, report.html)")
    p.add_argument("--validate", default=None, metavar="FILE", help="a second recording to validate the identified model on (fit %%, residuals)")
    p.add_argument("--no-plots", action="store_true", help="do not write figures or the report")
    p.add_argument("--trajectories-every", type=_whole, default=1, metavar="K",
                   help="write every K-th sample to the trajectories (default 1: all; 0: no trajectories file)")
    p.add_argument("--trajectories-format", choices=["csv", "parquet"], default="csv",
                   help="trajectories.csv (default) or trajectories.parquet (smaller; columns typed)")
    _figure_options(p)
    p.add_argument(
        "--method",
        choices=["adaptive", "ls", "rls", "ukf"],
        default="adaptive",
        help="the adaptive observer (default) or a baseline: least squares, recursive least squares, unscented Kalman filter",
    )
    p.add_argument("--strict", action="store_true", help="exit with status 4 when the verdict is not good (the result is written all the same)")
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser("validate", help="simulate identified estimates on a recording: fit %% per output and residual statistics")
    p.add_argument("config", help="configuration file (TOML) with [data] columns (data.validation selects the range)")
    p.add_argument("--estimates", required=True, nargs="+", metavar="DIR",
                   help="estimates.json of a fit, or its folder; several: every model in one compare plot")
    p.add_argument("--data", required=True, help="the recording to validate on (CSV, Parquet or .mat)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--final", action="store_true", help="use the observer's final estimates (default: the estimates the fit returned)")
    which.add_argument("--average", action="store_true", help="use the observer's time-averaged estimates")
    p.add_argument("--out", default=None, help="output folder (validation.json, states.csv, figures)")
    p.add_argument("--no-plots", action="store_true", help="do not write the figures")
    _figure_options(p)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("montecarlo", help="simulate and fit the [truth] system over many noise seeds, on all cores")
    p.add_argument("config", help="configuration file (TOML) with [truth] and [simulation]")
    p.add_argument("--runs", type=int, required=True, help="number of seeds")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--workers", type=int, default=None, help="threads, or Dask worker processes (default: all cores)")
    p.add_argument("--out", required=True, help="output folder (montecarlo.json, runs.csv)")
    p.add_argument("--engine", choices=["threads", "dask"], default="threads",
                   help="threads (default): the cores of this machine; dask: a local Dask cluster (or --scheduler's)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help="run on the Dask cluster of this scheduler (tcp://host:8786)")
    p.add_argument("--sweep", action="append", default=None, metavar="KEY=V1,V2,...",
                   help="a gain sweep: the study at each value of a configuration key (observer.gamma_A=1,10,100); several make a grid")
    p.set_defaults(func=cmd_montecarlo)

    p = sub.add_parser("fleet", help="fit many recordings (one row each) into one table, on Dask or local processes")
    p.add_argument("config", help="configuration file (TOML) with [data] columns")
    p.add_argument("--data", nargs="+", default=None, metavar="PATTERN",
                   help="recordings: files or glob patterns (quoted: 'flights/*.parquet', ** for sub-folders)")
    p.add_argument("--files-from", action="append", default=None, metavar="LIST", help="a file listing recordings, one path a line (# comments)")
    p.add_argument("--out", required=True, help="the table to write (.parquet or .csv); an existing one is resumed: rows done are kept")
    p.add_argument("--per-record-out", default=None, metavar="DIR", help="also write each recording's fit folder (as adaptid fit) under DIR")
    p.add_argument("--plots", action="store_true", help="with --per-record-out: figures and report.html in each folder (default: none)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help="run on the Dask cluster of this scheduler (tcp://host:8786)")
    p.add_argument("--workers", type=int, default=None, help="worker processes of the local cluster or pool (default: one per core)")
    p.add_argument("--engine", choices=["auto", "dask", "processes", "serial"], default="auto",
                   help="auto (default): Dask when installed, else local processes")
    p.add_argument("--each-segment", action="store_true", help="a row per data.segments range of each file, each fitted alone")
    p.add_argument("--method", choices=["adaptive", "ls", "rls", "ukf"], default="adaptive", help="the observer (default) or a baseline")
    p.set_defaults(func=cmd_fleet)

    p = sub.add_parser("fleet-report", help="a page of a fleet table: parameter distributions, parameters against a column, outliers")
    p.add_argument("table", help="the table of adaptid fleet (.parquet or .csv)")
    p.add_argument("--out", required=True, help="output folder (fleet.html and its figures)")
    p.add_argument("--by", default=None, metavar="COLUMN", help="plot the parameters against this column (a date, a tail number; default t_start)")
    p.add_argument("--meta", default=None, metavar="CSV", help="join these columns on the recording (a 'file' column, then tail, date ...)")
    _figure_options(p)
    p.set_defaults(func=cmd_fleet_report)

    p = sub.add_parser("stream", help="estimate from CSV samples on standard input, line by line")
    p.add_argument("config", help="configuration file (TOML) with [data]; prefilter none, causal-butterworth or auto; "
                   "choices left to the data are made from the first 2000 samples")
    p.add_argument("--every", type=int, default=1, help="write the estimates every k accepted samples (default 1)")
    p.add_argument("--resume", default=None, help="start from an observer state file (see --save)")
    p.add_argument("--save", default=None, help="write the observer state to this file at the end of the stream")
    p.add_argument("--from-fit", default=None, metavar="DIR",
                   help="start from a fit (its folder or estimates.json): its observer and gains, at its estimates")
    p.add_argument("--filtered", action="store_true",
                   help="also write x_filtered1..: the Kalman filter's states of the current estimated model")
    p.add_argument("--alarms", action="store_true",
                   help="test the estimates for a change: an 'alarms' column (the count so far) and a note on standard error at each")
    p.add_argument("--method", choices=["adaptive", "rls", "ukf"], default="adaptive",
                   help="the adaptive observer (default) or a baseline tracker on the same samples: recursive least squares "
                   "with forgetting, or the UKF with random-walk parameters (chosen from the first 2000 samples)")
    p.set_defaults(func=cmd_stream)

    p = sub.add_parser("codegen", help="write a C99 project (no allocation) that runs the stream's observer on a target")
    p.add_argument("config", help="configuration file (TOML); its observer, as adaptid stream runs it")
    p.add_argument("--estimates", default=None, metavar="DIR",
                   help="a fit's folder or estimates.json: its observer, started at its estimates (as stream --from-fit)")
    p.add_argument("--out", required=True, help="output folder of the C project")
    p.add_argument("--name", default="adaptid_model", help="C name of the generated observer (default adaptid_model)")
    p.set_defaults(func=cmd_codegen)

    p = sub.add_parser("reproduce", help="reproduce the paper's Section IV examples")
    p.add_argument("example", choices=["full-state", "partial-state", "all"])
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--no-plots", action="store_true", help="do not write figures")
    _figure_options(p)
    p.set_defaults(func=cmd_reproduce)
    return ap


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        # floating-point trouble is caught where it matters (non-finite checks with
        # messages); numpy's own warnings would only add lines to stderr. One BLAS thread: every
        # command's matrices are small, and a thread pool only slows them (threads.py)
        from ..threads import one_blas_thread

        with np.errstate(all="ignore"), one_blas_thread():
            return args.func(args)
    except AdaptidError as e:
        print(f"adaptid: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader of our output went away (`| head`): stop quietly, as cat does
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except OSError:
            pass
        return 141
    except OSError as e:  # a file-system problem not caught where the file was named
        where = f"{e.filename}: " if e.filename else ""
        print(f"adaptid: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        # the result was already in place: swapped in during the Ctrl-C, or before it (the
        # command's handler was told so, outputs.files._note_written)
        written = type(e).__name__ == "InterruptedAfterWrite" or getattr(signal.getsignal(signal.SIGINT), "written", False)
        print("adaptid: error: interrupted; " + ("the complete result was written first" if written else "nothing was written"), file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
