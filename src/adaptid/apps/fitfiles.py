"""One fit of one or more data files, as ``adaptid fit`` runs it: read each file, cut it into
its segments and validation part ([data] segments, validation), fit the segments one after the
other (identify.pipeline.fit_segments), validate on the held-out part, and collect what is to
be said about it. ``adaptid fit`` (cli.py) and each recording of ``adaptid fleet`` (fleet.py)
run this same code, so that a fleet's row holds what ``adaptid fit`` gives for that file.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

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


def write_fit(out: str, fr, data: str, plots: bool, warnings: list[str] = (), extra: dict | None = None, every: int = 1) -> None:
    """estimates.json, trajectories.csv (every ``every``-th sample; none for 0), model.mat and
    model.json, figures and report.html of a fit, all or nothing."""
    from ..inputs.recording import write_csv
    from ..outputs.files import OutputDir, estimates_dict, trajectory_table, write_json, write_model

    cfg = fr.config
    with OutputDir(out) as tmp:
        if every > 0:
            header, cols = trajectory_table(fr)
            write_csv(tmp / "trajectories.csv", header, [c[::every] for c in cols])  # strided views: nothing copied
        write_model(tmp, fr)  # the model for MATLAB and other tools
        if plots:
            from ..outputs.plots import plot_diagnostics, plot_kalman_states, plot_parameters, plot_states, plot_validation
            from ..outputs.report import render

            res = fr.result
            y = fr.prefiltered.y[: res.samples]
            plot_states(tmp / "states.png", res.t, res.x_hat, y, reference_label="measured", title="measured (solid) and estimated (dotted) states")
            truth = cfg.model.theta_of(cfg.truth_A, cfg.truth_B) if cfg.has_truth else None
            plot_parameters(tmp / "parameters.png", res.t, res.theta, cfg.model.parameter_names(), truth=truth, average_from=fr.average_from)
            if res.samples >= 2:
                plot_diagnostics(tmp / "diagnostics.png", res.t, res.error, res.V, fr.excitation())
            st = fr.states
            if st is not None:
                plot_kalman_states(tmp / "kalman_states.png", st.t, st.x_smoothed, st.sd_smoothed, st.x_filtered, fr.recording.y[fr.prefiltered.keep][: len(st.t)],
                                   cfg.state_labels(fr.recording.names, fr.recording.units), title="states from the returned model: Kalman filter and RTS smoother")
            v = fr.validation
            if v is not None and v.simulation.stable:
                plot_validation(tmp / "validation.png", v.simulation.t, v.y, v.simulation.y, v.fit_percent, title=f"validation: {v.source}", names=cfg.output_labels(fr.recording.names, fr.recording.units))
            (tmp / "report.html").write_text(render(fr, data, tmp, list(warnings)), encoding="utf-8")
        write_json(tmp / "estimates.json", estimates_dict(fr, {"data": data, **(extra or {})}))


__all__ = ["Prepared", "fit_prepared", "fit_warnings", "read_for_fit", "write_fit"]
