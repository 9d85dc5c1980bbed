"""One fit of one or more data files, as ``adaptid fit`` runs it: read each file, cut it into
its segments and validation part ([data] segments, validation), fit the segments one after the
other (identify.pipeline.fit_segments), validate on the held-out part, and collect what is to
be said about it. ``adaptid fit`` (cli.py) and each recording of ``adaptid fleet`` (fleet.py)
run this same code, so that a fleet's row holds what ``adaptid fit`` gives for that file.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np

from ..errors import ConfigError, brief
from ..inputs.config import Config
from ..inputs.recording import Recording
from ..threads import one_blas_thread


@dataclass
class Prepared:
    """The data of a fit, read and split: the estimation segments in order, the validation part
    (or None), and what the readers said."""

    segments: list[Recording]
    validation: Recording | None
    data_name: str  # the files, as messages and estimates.json name them
    notes: list[str] = field(default_factory=list)  # rows left out, said after the fit
    read_warnings: list[str] = field(default_factory=list)  # suspicious data (a time in milliseconds), said before it
    dropped: dict[str, int] = field(default_factory=dict)  # file -> rows left out for missing values


def read_for_fit(cfg: Config, paths: Sequence[str], validate: str | None = None, config_name: str = "<config>",
                 progress: Callable[[str, float], None] | None = None, only_segment: int | None = None) -> Prepared:
    """Read ``paths`` (their segments in the order given) and ``validate`` (a held-out
    recording) as ``adaptid fit`` does. ``only_segment``: keep the i-th estimation segment of
    the one file only (a fleet's --each-segment). ConfigError or DataError on bad input."""
    from ..inputs.readers import detrend, read_recording, split

    if cfg.data is None:
        raise ConfigError(f"{config_name}: no [data] table (time, inputs, outputs columns)")
    for key, _ in cfg.data.file_segments:  # data.segments as a table: each key one of the files
        if not any(cfg.data.file_key(str(p)) == key for p in paths):
            raise ConfigError(f"{config_name}: data.segments names the file {brief(key)}, which is not among the data files ({', '.join(map(str, paths))})")
    out = Prepared([], None, ", ".join(map(str, paths)))
    for path in paths:
        if progress:
            progress(f"reading {path}", 0.0)
        rec = read_recording(path, cfg.data)
        out.read_warnings += rec.warnings
        if rec.dropped:
            out.notes.append(f"{path}: {rec.dropped} data rows with missing values left out (data.missing = \"drop\")")
            out.dropped[str(path)] = rec.dropped
        segs, v = split(rec, cfg.data, str(path))
        out.segments += segs
        if v is not None:
            if out.validation is not None:
                raise ConfigError(f"{config_name}: data.validation selects a range in each of the {len(paths)} files; give one file, or --validate FILE")
            out.validation = v
    if only_segment is not None:
        out.segments = [out.segments[only_segment]]
    if validate is not None:
        if out.validation is not None:
            raise ConfigError(f"{config_name}: data.validation and --validate both name validation data; give one")
        vrec = read_recording(validate, cfg.data)
        out.read_warnings += vrec.warnings
        if vrec.dropped:
            out.notes.append(f"{validate}: {vrec.dropped} data rows with missing values left out (data.missing = \"drop\")")
            out.dropped[str(validate)] = vrec.dropped
        out.validation = detrend(vrec, cfg.data.detrend)
    return out


def fit_prepared(cfg: Config, data: Prepared, method: str = "adaptive", progress: Callable[[str, float], None] | None = None):
    """The fit of the prepared data (identify.pipeline.fit_segments), validated on its held-out
    part when there is one. RunStopped (divergence, Ctrl-C) as fit_segments raises it."""
    from ..identify.pipeline import fit_segments
    from ..identify.plan import with_bias_input
    from ..identify.validation import validate

    with one_blas_thread():  # small matrices: a BLAS thread pool only slows them (threads.py)
        fr = fit_segments(cfg, data.segments, method=method, progress=progress)
        if data.validation is not None:
            vr = with_bias_input(cfg, data.validation)
            fr = replace(fr, validation=validate(fr.A_est, fr.B_est, vr.t, vr.u, vr.y, source=data.validation.source))
    return fr


def fit_warnings(fr) -> list[str]:
    """What ``adaptid fit`` warns of once the fit has run: advisory design conditions that do not
    hold (the fit still ran), and poor excitation."""
    warnings = []
    for c in fr.design.conditions if fr.design is not None else ():
        if not c.holds and not c.required:
            warnings.append(f"{c.name} does not hold: {c.text()}")
    exc_warning = fr.excitation().warning()
    if exc_warning:
        warnings.append(exc_warning)
    return warnings


def write_fit(out: str, fr, data: str, plots: bool, warnings: list[str] = (), extra: dict | None = None, every: int = 1,
              figure_format: str = "png", dpi: float = 110, trajectories_format: str = "csv",
              progress: Callable[[str, float], None] | None = None) -> None:
    """estimates.json, the trajectories (every ``every``-th sample; none for 0; csv or parquet),
    model.mat and model.json, figures (``figure_format`` at ``dpi``) and report.html of a fit,
    all or nothing. ``progress`` hears of each file as it is written, with the share done."""
    from ..outputs.files import OutputDir, estimates_dict, write_json, write_model, write_trajectories

    def tell(name: str, done: float) -> None:
        if progress is not None:
            progress(f"writing {out}/{name}", done)

    with OutputDir(out) as tmp:
        if every > 0:
            tell(f"trajectories.{trajectories_format}", 0.0)
            write_trajectories(tmp, fr, every, trajectories_format)
        tell("model.mat", 0.4)
        write_model(tmp, fr)  # the model for MATLAB and other tools
        if plots:
            from ..outputs.plots import FigureSet
            from ..outputs.report import render

            figures = FigureSet(tmp, figure_format, dpi, tick=lambda name: tell(name, min(0.45 + 0.06 * len(figures.written), 0.95)))
            fit_figures(fr, figures)
            tell("report.html", 0.95)
            (tmp / "report.html").write_text(render(fr, data, figures, list(warnings)), encoding="utf-8")
        tell("estimates.json", 0.98)
        write_json(tmp / "estimates.json", estimates_dict(fr, {"data": data, **(extra or {})}))


def save_fit(fr, out: str, *, plots: bool = True, figure_format: str = "png", dpi: float = 110, trajectories_every: int = 1,
             trajectories_format: str = "csv") -> None:
    """Write a fit's folder from Python as ``adaptid fit`` writes it: estimates.json, the
    trajectories, model.mat and model.json, and with ``plots`` the figures
    (``figure_format`` png, svg or pdf at ``dpi``) and report.html, all or nothing."""
    from ..outputs.plots import FORMATS
    from ..outputs.files import TRAJECTORY_FORMATS

    if figure_format not in FORMATS:
        raise ConfigError(f"figure_format must be one of {', '.join(FORMATS)}, got {figure_format!r}")
    if trajectories_format not in TRAJECTORY_FORMATS:
        raise ConfigError(f"trajectories_format must be one of {', '.join(TRAJECTORY_FORMATS)}, got {trajectories_format!r}")
    if not isinstance(trajectories_every, int) or trajectories_every < 0:
        raise ConfigError(f"trajectories_every must be a whole number >= 0, got {trajectories_every!r}")
    write_fit(str(out), fr, fr.recording.source, plots, fit_warnings(fr), every=trajectories_every, figure_format=figure_format,
              dpi=dpi, trajectories_format=trajectories_format)


def figures(fr) -> dict:
    """The figures of a fit as matplotlib Figures, by name ("parameters", "bode", "step",
    "states", "diagnostics", "kalman_states", and "validation", "autocorrelation" with
    validation data): shown in a notebook, saved with ``fig.savefig``, closed by the caller."""
    drawn: dict = {}

    class Keep:
        def save(self, fig, stem: str) -> None:
            drawn[stem] = fig

    fit_figures(fr, Keep())
    return drawn


def fit_figures(fr, figures) -> None:
    """The figures of a fit into ``figures`` (plots.FigureSet): states, parameters, diagnostics,
    the Kalman states, and with validation data the compare plot, the residuals'
    autocorrelation; with the refinement's covariance, Bode and step responses with bands."""
    from ..outputs import modelplots as mp
    from ..outputs import plots as pl

    cfg = fr.config
    rec = fr.recording
    res = fr.result
    mdl = cfg.model
    outputs = cfg.output_labels(rec.names, rec.units)
    states = cfg.state_labels(rec.names, rec.units)
    inputs = cfg.input_labels(rec.names, rec.units)
    y = fr.prefiltered.y[: res.samples]
    figures.save(pl.states_figure(res.t, res.x_hat, y, outputs, reference_label="measured",
                                  title="measured states and the observer's estimate x̂"), "states")
    truth = mdl.theta_of(cfg.truth_A, cfg.truth_B) if cfg.has_truth else None
    kind = fr.estimate_kind
    figures.save(pl.parameters_figure(res.t, res.theta, fr.parameter_labels(), truth=truth, average_from=fr.average_from,
                                      estimate=mdl.theta_of(fr.A_est, fr.B_est), std_errors=fr.std_errors, estimate_kind=kind,
                                      title=f"the observer's estimates over time and the {kind} estimate the fit returns"), "parameters")
    if res.samples >= 2:
        figures.save(pl.diagnostics_figure(res.t, res.error, res.V, fr.excitation(), outputs), "diagnostics")
    st = fr.states
    if st is not None:
        figures.save(pl.kalman_states_figure(st.t, st.x_smoothed, st.sd_smoothed, st.x_filtered, rec.y[fr.prefiltered.keep][: len(st.t)], states), "kalman_states")
    v = fr.validation
    if v is not None and v.simulation.stable:
        figures.save(pl.validation_figure(v.simulation.t, v.y, v.simulation.y, v.fit_percent, outputs, title=f"validation on {v.source}",
                                          model=f"{kind} model"), "validation")
        figures.save(mp.autocorrelation_figure(v.y - v.simulation.y, labels=outputs, title=f"autocorrelation of the residuals on {v.source}"), "autocorrelation")
    model_figures(fr, figures, inputs, outputs)


def model_figures(fr, figures, inputs: list[str], outputs: list[str]) -> None:
    """Bode and step responses of the returned model, with 95 % bands from the refinement's
    covariance of the unknown entries when there is one."""
    from ..outputs import modelplots as mp

    mdl = fr.config.model
    cov = fr.refinement.covariance if fr.estimate_kind == "refined" and fr.refinement is not None else None
    if cov is not None and not np.all(np.isfinite(cov)):
        cov = None
    m = mdl.m - int(mdl.bias)  # the constant input of a bias model has no frequency response
    A, B = fr.A_est, fr.B_est
    if m == 0 or not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):  # no input, or a run stopped by divergence
        return
    bias = B[:, m:]
    kw = dict(p=mdl.p, covariance=cov, theta_of=lambda A_, B_: mdl.theta_of(A_, np.hstack([B_, bias])), matrices_of=_measured_inputs(mdl, m),
              input_labels=inputs[:m], output_labels=outputs)
    figures.save(mp.bode_figure(A, B[:, :m], title=f"frequency response of the {fr.estimate_kind} model", **kw), "bode")
    figures.save(mp.step_figure(A, B[:, :m], title=f"step responses of the {fr.estimate_kind} model", **kw), "step")


def _measured_inputs(mdl, m: int):
    """theta -> (A, B of the measured inputs): the bias column dropped."""
    def matrices(theta):
        A, B = mdl.matrices_of(theta)
        return A, B[..., :m]

    return matrices


__all__ = ["Prepared", "figures", "fit_figures", "save_fit", "fit_prepared", "fit_warnings", "model_figures", "read_for_fit", "write_fit"]
