"""Writing results: estimates.json, trajectories.csv, all or nothing.

Files are written into a temporary folder beside the target and moved into
place only when every file is complete, estimates.json last; a failure part
way leaves no new file in the output folder.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..model.design import Design
from ..errors import AdaptidError
from ..identify.result import FitResult


# Files adaptid writes into an output folder. When a new result is moved into
# a folder that holds an older adaptid result (its estimates.json says so), the
# older result's files that the new one does not have are removed, so that the
# folder never mixes two runs.
MARKS = ("estimates.json", "montecarlo.json", "validation.json")  # written last: their presence marks a complete result
KNOWN_OUTPUTS = (*MARKS, "trajectories.csv", "runs.csv", "report.html")
KNOWN_SUFFIXES = (".png",)


@contextmanager
def sigint_deferred():
    """Hold Ctrl-C while a result is written or moved into place (main thread only); a
    Ctrl-C that came meanwhile is raised at the end."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    try:
        old = signal.signal(signal.SIGINT, lambda s, f: pending.append(s))
    except (ValueError, TypeError):  # not in the main interpreter
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        if pending and callable(old):
            old(signal.SIGINT, None)
        elif pending:
            raise KeyboardInterrupt


def _is_adaptid_result(path: Path) -> bool:
    try:
        with open(path, encoding="utf-8") as f:
            return "adaptid_version" in json.load(f)
    except (OSError, ValueError, TypeError):
        return False


class OutputDir:
    """Context manager: ``with OutputDir(path) as tmp: write files into tmp``.

    On success every file is moved into ``path``, estimates.json last (its
    presence marks a complete result; an older one is removed first). On any
    error no new file is left, and a folder created here is removed again.
    """

    def __init__(self, path: str | Path) -> None:
        if str(path).strip() == "":
            raise AdaptidError("--out: empty folder name")
        self.path = Path(path)
        self.tmp: Path | None = None
        self.created: list[Path] = []

    def __enter__(self) -> Path:
        p = self.path
        if p.exists() and not p.is_dir():
            raise AdaptidError(f"{p}: exists and is not a directory")
        try:
            missing = [q for q in (p, *p.parents) if not q.exists()]
            p.mkdir(parents=True, exist_ok=True)
            self.created = missing  # deepest first
            self.tmp = Path(tempfile.mkdtemp(prefix=".adaptid-tmp-", dir=p))
        except OSError as e:
            self._remove_created()
            raise AdaptidError(f"{p}: cannot write the output folder ({e.strerror})") from None
        return self.tmp

    def _remove_created(self) -> None:
        for q in self.created:
            try:
                q.rmdir()  # only if empty
            except OSError:
                break

    def _move_into_place(self) -> None:
        assert self.tmp is not None
        names = sorted(f.relative_to(self.tmp) for f in self.tmp.rglob("*") if f.is_file())
        names.sort(key=lambda n: n.name in MARKS)  # the mark of a complete result: last
        for name in names:
            if (self.path / name).is_dir():
                raise AdaptidError(f"{self.path / name}: is a directory; cannot write the result there")
        new = set(names)
        stale: list[Path] = []
        if any(_is_adaptid_result(self.path / k) for k in MARKS):
            stale = [
                f.relative_to(self.path)
                for f in self.path.iterdir()
                if f.is_file() and (f.name in KNOWN_OUTPUTS or f.suffix in KNOWN_SUFFIXES) and f.relative_to(self.path) not in new
            ]
        with sigint_deferred():
            for k in MARKS:  # no old mark over a half-moved result
                (self.path / k).unlink(missing_ok=True)
            for name in stale:
                (self.path / name).unlink(missing_ok=True)
            for name in names:
                dest = self.path / name
                dest.parent.mkdir(parents=True, exist_ok=True)
                os.replace(self.tmp / name, dest)

    def __exit__(self, exc_type, exc, tb) -> bool:
        assert self.tmp is not None
        ok = False
        try:
            if exc_type is None:
                try:
                    self._move_into_place()
                except OSError as e:
                    raise AdaptidError(f"{self.path}: cannot write the result ({e.strerror})") from None
                ok = True
            elif issubclass(exc_type, OSError) and not issubclass(exc_type, BrokenPipeError):
                where = getattr(exc, "filename", None) or self.path
                raise AdaptidError(f"{where}: cannot write the result ({exc.strerror or exc})") from None
        finally:
            shutil.rmtree(self.tmp, ignore_errors=True)
            if not ok:
                self._remove_created()
        return False


def to_jsonable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if np.isfinite(v) else str(v)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    return x


def design_dict(d: Design) -> dict:
    """The design as plain data (for estimates.json)."""
    out = {
        "section": "II (all states measured)" if d.model.full_state else "III (first p states measured)",
        "A_H": d.A_H,
        "L": d.L,
        "Q": d.Q,
        "P": d.P,  # the P of the adaptation law: Eq. (3) for p = n, C P~ C^T (Eq. 21) for p < n
        "P_tilde": d.P_tilde,  # the solution of Eq. (3) / Eq. (18), n x n
        "sigma_P": d.sigma_P,  # sigma_max(P~), Remark 2.8 / 3.11
        "sigma_A": d.sigma_A,
        "sigma_star": d.sigma_star,
        "sigma_tilde_star": d.sigma_tilde_star,
        "coupling": d.coupling,
        "conditions": [
            {"name": c.name, "holds": c.holds, "required": c.required, "detail": c.detail} for c in d.conditions
        ],
    }
    if not d.model.full_state:
        out["A_bar"] = d.A_bar
        out["B_bar"] = d.B_bar
    return out


def refinement_dict(r) -> dict:
    """The output-error refinement (refine.Refinement) for estimates.json."""
    return {
        "accepted": r.accepted,
        "start": r.start,
        "hold": r.hold,
        "start_cost": r.start_cost if np.isfinite(r.start_cost) else None,
        "cost": r.cost if np.isfinite(r.cost) else None,
        "evaluations": r.evaluations,
        "message": r.message,
        "starts": [{"start": k, "start_likelihood": a, "searched_likelihood": b} for k, a, b in r.starts],
        "std_errors": r.std_errors,
        "std_error_kind": r.std_error_kind or None,
        "covariance": r.covariance,  # (q, q) in the order of model.unknowns
    }


def estimates_dict(fr: FitResult, extra: dict | None = None) -> dict:
    """Contents of estimates.json for a fit."""
    mdl = fr.config.model
    names = mdl.parameter_names()
    th_fin = mdl.theta_of(fr.A_hat, fr.B_hat)
    th_avg = mdl.theta_of(fr.A_hat_avg, fr.B_hat_avg)
    th_est = mdl.theta_of(fr.A_est, fr.B_est)
    se = fr.std_errors
    out: dict[str, Any] = {
        "adaptid_version": __version__,
        "verdict": fr.verdict.level,
        "reasons": [r.as_dict() for r in fr.verdict.reasons],
        "complete": fr.complete,
        "stopped": fr.stopped,
        "config": fr.config.source,
        "samples": fr.samples,
        "duration": fr.duration,
        "samples_used": fr.samples_used,
        "model": {"n": mdl.n, "m": mdl.m, "p": mdl.p, "unknowns": names},
        "A_hat": fr.A_hat,
        "B_hat": fr.B_hat,
        "A_hat_avg": fr.A_hat_avg,
        "B_hat_avg": fr.B_hat_avg,
        "average_from": fr.average_from,
        "estimate": fr.estimate_kind,
        "A_hat_est": fr.A_est,
        "B_hat_est": fr.B_est,
        "parameters": {
            n: {"final": f, "average": a, "estimate": e, "std_error": None if se is None else se[k]}
            for k, (n, f, a, e) in enumerate(zip(names, th_fin, th_avg, th_est))
        },
        "refinement": None if fr.refinement is None else refinement_dict(fr.refinement),
        "method": fr.method,
        "picked": fr.picked,
        "passes": list(fr.passes),
        "regressor": {"gram_condition": fr.regressor_condition},
        "excitation": fr.excitation().as_dict() if fr.result.samples >= 2 else None,
    }
    if mdl.bias:
        out["bias_hat"] = fr.B_hat[:, -1]
        out["bias_hat_avg"] = fr.B_hat_avg[:, -1]
        out["bias_hat_est"] = fr.B_est[:, -1]
    if fr.validation is not None:
        out["validation"] = fr.validation.as_dict()
    if fr.segments:
        out["segments"] = [
            {
                "data": s.recording.source,
                "samples": s.samples,
                "duration": s.duration,
                "A_hat_avg": s.A_hat_avg,
                "B_hat_avg": s.B_hat_avg,
                "passes": list(s.passes),
            }
            for s in fr.segments
        ] + [{"data": fr.recording.source, "samples": fr.samples, "duration": fr.duration, "A_hat_avg": fr.A_hat_avg, "B_hat_avg": fr.B_hat_avg, "passes": list(fr.passes)}]
    if fr.combined is not None:
        c = fr.combined
        out["segments_combined"] = {"which": c.which, "A": c.A, "B": c.B,
                                    "likelihoods": [{"candidate": k, "minus_2_log_L_per_sample": v} for k, v in c.likelihoods]}
    if fr.spec is not None:
        out["design"] = design_dict(fr.design)
        out["regressor"]["signal"] = fr.spec.adaptation
        out["observer"] = {
            "integrator": fr.spec.integrator,
            "u2": fr.spec.u2,
            "projection": None if not fr.spec.projection else {"theta_max": fr.spec.theta_max, "epsilon": fr.spec.epsilon},
            "projection_active_fraction": float(np.mean(fr.result.projection_active)),
            "projection_clipped_samples": int(np.sum(fr.result.projection_clipped)),
            "prefilter": {
                "method": fr.config.prefilter.method,
                "inputs_filtered": fr.config.prefilter.inputs and fr.config.prefilter.method != "none",
                "trimmed_seconds": [
                    float(fr.prefiltered.t[0] - fr.recording.t[0]),
                    float(fr.recording.t[-1] - fr.prefiltered.t[-1]),
                ],
            },
        }
    err = fr.errors()
    if err is not None:
        out["truth"] = {"A": fr.config.truth_A, "B": fr.config.truth_B, "max_abs_error": err, "max_relative_error": fr.errors(relative=True)}
    if extra:
        out.update(extra)
    return to_jsonable(out)


def write_json(path: Path, data: dict) -> None:
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=2)
        f.write("\n")


def trajectory_table(fr: FitResult, x_true: np.ndarray | None = None) -> tuple[list[str], np.ndarray]:
    """Header and columns of trajectories.csv."""
    mdl = fr.config.model
    r = fr.result
    cols = [r.t[:, None]]
    header = ["t"]
    pre = fr.prefiltered
    k = r.samples  # all of the used record, or up to where the run stopped
    if x_true is not None:
        header += [f"x{i + 1}" for i in range(mdl.n)]
        cols.append(np.asarray(x_true)[pre.keep][:k])
    header += [f"u{i + 1}" for i in range(mdl.m)]
    cols.append(pre.u[:k])
    header += [f"y{i + 1}" for i in range(mdl.p)] + [f"y_f{i + 1}" for i in range(mdl.p)]
    cols += [pre.y[:k], pre.y_f[:k]]
    header += [f"x_hat{i + 1}" for i in range(mdl.n)]
    cols.append(r.x_hat)
    header += [f"{n}_hat".replace("[", "").replace("]", "").replace(",", "_") for n in mdl.parameter_names()]
    cols.append(r.theta)
    header += [f"error{i + 1}" for i in range(mdl.p)]
    cols.append(r.error)
    header += ["projection_active", "projection_clipped"]
    cols.append(np.column_stack([r.projection_active, r.projection_clipped]).astype(float))
    if r.V is not None:
        header.append("V")
        cols.append(r.V[:, None])
    return header, np.hstack(cols)


__all__ = ["OutputDir", "design_dict", "estimates_dict", "trajectory_table", "write_json", "to_jsonable"]
