"""Writing results: estimates.json, trajectories.csv, all or nothing.

A result is written into a new folder beside the output folder and swapped in
only when every file is complete (OutputDir):

- the files adaptid writes are listed in a manifest (MANIFEST) in the folder;
  a new result removes the older result's files that it does not write again,
  those the older manifest lists, and nothing else: a user's own files stay,
  whatever their names;
- the swap is one atomic exchange of the two folders (Linux renameat2 with
  RENAME_EXCHANGE), the user's files carried into the new one as hard links,
  so that a kill at any moment leaves either the older result whole or the new
  one; where that cannot be done (another system, a folder on its own file
  system, the working directory) the files are moved one by one, the marks of
  a complete result (MARKS) last;
- temporary folders of a run that was killed are removed by the next run.
"""

from __future__ import annotations

import ctypes
import json
import os
import re
import shutil
import signal
import stat
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from .. import __version__
from ..model.design import Design
from ..errors import AdaptidError
from ..identify.result import FitResult


MARKS = ("estimates.json", "montecarlo.json", "validation.json")  # their presence marks a complete result
MANIFEST = ".adaptid-manifest.json"  # the files of the result in a folder: what the next result may remove
WRITES = (*MARKS, "trajectories.csv", "trajectories.parquet", "runs.csv", "states.csv", "report.html", "model.json", "model.mat")  # what a result may write (and its figures: .png, .svg or .pdf)
STALE_AGE = 600.0  # s: a temporary folder of an older version (no process id in its name) this old is left over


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


def manifest_of(folder: Path) -> set[Path]:
    """The files (relative paths) the folder's manifest lists; empty without one."""
    try:
        with open(folder / MANIFEST, encoding="utf-8") as f:
            doc = json.load(f)
        return {Path(n) for n in doc["files"] if isinstance(n, str) and not Path(n).is_absolute() and ".." not in Path(n).parts}
    except (OSError, ValueError, TypeError, KeyError):
        return set()


class InterruptedAfterWrite(KeyboardInterrupt):
    """A Ctrl-C that came while a complete result was being swapped in: the new result is in place."""


def _note_written() -> None:
    """Tell the command's Ctrl-C handler (apps/entry.py) that a complete result is in place, so
    that a later Ctrl-C is not reported as "nothing was written"."""
    handler = signal.getsignal(signal.SIGINT)
    if hasattr(handler, "written"):
        handler.written = True


def holds_result(folder: str | Path) -> bool:
    """Whether the folder holds a result of adaptid (its manifest, or a mark that says so)."""
    folder = Path(folder)
    if manifest_of(folder):
        return True
    for k in MARKS:
        try:
            with open(folder / k, encoding="utf-8") as f:
                if "adaptid_version" in json.load(f):
                    return True
        except (OSError, ValueError, TypeError):
            continue
    return False


def check_inputs_kept(out: str | Path, inputs: Iterable[str | Path]) -> None:
    """Refuse an input file that a result written into ``out`` would replace or remove (one that
    the result writes, or one the folder's manifest lists)."""
    out = Path(out)
    try:
        base = out.resolve()
    except OSError:
        return
    owned = manifest_of(out)
    for f in inputs:
        try:
            rel = Path(f).resolve().relative_to(base)
        except (OSError, ValueError):
            continue
        if rel in owned or (len(rel.parts) == 1 and (rel.name in WRITES or rel.suffix in (".png", ".svg", ".pdf"))):
            raise AdaptidError(f"{f}: an input inside the output folder {out}/, which the result would replace; give another --out")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True
    return True


def clean_stale(out: Path) -> None:
    """Remove the temporary folders that a killed run left beside or inside ``out``."""
    pat = re.compile(r"^\." + re.escape(out.name) + r"\.adaptid-(new|old)-(\d+)-")
    for where, rx in ((out.parent, pat), (out, re.compile(r"^\.adaptid-tmp-"))):
        try:
            entries = list(where.iterdir())
        except OSError:
            continue
        for e in entries:
            m = rx.match(e.name)
            if not m or not e.is_dir() or e.is_symlink():
                continue
            if m.groups():
                stale = not _pid_alive(int(m.group(2)))
            else:  # an older version's, without a process id
                try:
                    stale = time.time() - e.stat().st_mtime > STALE_AGE
                except OSError:
                    stale = False
            if stale:
                shutil.rmtree(e, ignore_errors=True)


_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Swap the two paths in one step (Linux renameat2); False where that is not available."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    AT_FDCWD = -100
    if fn(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    return False


class OutputDir:
    """Context manager: ``with OutputDir(path) as tmp: write files into tmp``.

    On success the result replaces the older one in ``path`` (module docstring); on any
    error nothing in ``path`` changes, and a folder created here is removed again.
    """

    def __init__(self, path: str | Path) -> None:
        if str(path).strip() == "":
            raise AdaptidError("--out: empty folder name")
        self.path = Path(path)
        self.tmp: Path | None = None
        self.created: list[Path] = []
        self.committed = False  # the new result is in place

    def __enter__(self) -> Path:
        p = self.path
        if p.exists() and not p.is_dir():
            raise AdaptidError(f"{p}: exists and is not a directory")
        try:
            missing = [q for q in p.parents if not q.exists()]
            p.parent.mkdir(parents=True, exist_ok=True)
            self.created = missing  # deepest first
            clean_stale(p)
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{p.name}.adaptid-new-{os.getpid()}-", dir=p.parent))
        except OSError:
            try:  # a folder whose parent cannot be written: the result is built inside it
                p.mkdir(parents=True, exist_ok=True)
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

    def _commit(self) -> None:
        assert self.tmp is not None
        if getattr(signal.getsignal(signal.SIGINT), "interrupted", False):
            raise KeyboardInterrupt  # a Ctrl-C that a library swallowed (apps/entry.py): the older result stays
        names = sorted(f.relative_to(self.tmp) for f in self.tmp.rglob("*") if f.is_file())
        for name in names:
            if (self.path / name).is_dir():
                raise AdaptidError(f"{self.path / name}: is a directory; cannot write the result there")
        with open(self.tmp / MANIFEST, "w", encoding="utf-8") as f:
            json.dump({"adaptid_version": __version__, "files": [n.as_posix() for n in names]}, f, indent=1)
        inside = self.tmp.parent == self.path
        if not inside and not self.path.exists():
            with sigint_deferred():
                os.rename(self.tmp, self.path)
                self.committed = True
            return
        if not inside and self._swap(set(names)):
            return
        self._move_into_place(names)

    def _swap(self, new: set[Path]) -> bool:
        """Carry the user's files into the new folder as hard links and exchange the folders."""
        assert self.tmp is not None
        p = self.path
        try:
            cwd = Path.cwd().resolve()
            if p.resolve() in (cwd, *cwd.parents):
                return False  # the working directory: exchanging it would leave the shell in the old one
        except OSError:
            return False
        owned = manifest_of(p) | {Path(MANIFEST)}
        try:
            for root, dirs, files in os.walk(p, followlinks=False):
                here = Path(root)
                for d in list(dirs):
                    src = here / d
                    rel = src.relative_to(p)
                    if rel in new or rel in owned:
                        dirs.remove(d)
                    elif src.is_symlink():
                        os.symlink(os.readlink(src), self.tmp / rel)
                        dirs.remove(d)
                    else:
                        (self.tmp / rel).mkdir(exist_ok=True)
                        os.chmod(self.tmp / rel, stat.S_IMODE(src.stat().st_mode))
                for f in files:
                    src = here / f
                    rel = src.relative_to(p)
                    if rel in new or rel in owned:
                        continue
                    if src.is_symlink():
                        os.symlink(os.readlink(src), self.tmp / rel)
                    elif src.is_file():
                        os.link(src, self.tmp / rel)
                    else:
                        return False  # a socket or a pipe: the folder is left as it is
            os.chmod(self.tmp, stat.S_IMODE(p.stat().st_mode))
        except OSError:
            return False
        with sigint_deferred():
            if not _exchange(self.tmp, p):
                return False
            self.committed = True
        old = self.tmp.with_name(self.tmp.name.replace(".adaptid-new-", ".adaptid-old-", 1))
        try:
            os.rename(self.tmp, old)  # the older result, now beside: removed (the user's files live on as links)
        except OSError:
            old = self.tmp
        shutil.rmtree(old, ignore_errors=True)
        return True

    def _move_into_place(self, names: list[Path]) -> None:
        """File by file: the older result's files (its manifest) first, the marks last."""
        assert self.tmp is not None
        names = sorted(names, key=lambda n: n.name in MARKS)
        owned, new = manifest_of(self.path), set(names)
        stale = [n for n in owned if n not in new]
        with sigint_deferred():
            for k in MARKS:  # no old mark over a half-moved result
                if Path(k) in owned or Path(k) in new:
                    (self.path / k).unlink(missing_ok=True)
            for name in stale:
                if (self.path / name).is_file() or (self.path / name).is_symlink():
                    (self.path / name).unlink(missing_ok=True)
            for name in names:
                dest = self.path / name
                dest.parent.mkdir(parents=True, exist_ok=True)
                os.replace(self.tmp / name, dest)
            os.replace(self.tmp / MANIFEST, self.path / MANIFEST)
            self.committed = True

    def __exit__(self, exc_type, exc, tb) -> bool:
        assert self.tmp is not None
        ok = False
        try:
            if exc_type is None:
                try:
                    self._commit()
                    _note_written()
                except KeyboardInterrupt:
                    if self.committed:
                        _note_written()
                        raise InterruptedAfterWrite from None
                    raise
                except OSError as e:
                    raise AdaptidError(f"{self.path}: cannot write the result ({e.strerror})") from None
                ok = True
            elif issubclass(exc_type, OSError) and not issubclass(exc_type, BrokenPipeError):
                where = getattr(exc, "filename", None) or self.path
                raise AdaptidError(f"{where}: cannot write the result ({exc.strerror or exc})") from None
        finally:
            if self.tmp.exists():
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
            {"name": c.name, "holds": c.holds, "required": c.required, "detail": c.detail, "advice": c.advice} for c in d.conditions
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
        "model": {"n": mdl.n, "m": mdl.m, "p": mdl.p, "unknowns": names, "columns": mdl.column_names()},
        "A_hat": fr.A_hat,
        "B_hat": fr.B_hat,
        "A_hat_avg": fr.A_hat_avg,
        "B_hat_avg": fr.B_hat_avg,
        "average_from": fr.average_from,
        "estimate": fr.estimate_kind,
        "A_hat_est": fr.A_est,
        "B_hat_est": fr.B_est,
        "parameters": {
            n: {"column": c, "final": f, "average": a, "estimate": e, "std_error": None if se is None else se[k]}
            for k, (n, c, f, a, e) in enumerate(zip(names, mdl.column_names(), th_fin, th_avg, th_est))
        },
        "refinement": None if fr.refinement is None else refinement_dict(fr.refinement),
        "method": fr.method,
        "picked": fr.picked,
        "passes": list(fr.passes),
        "regressor": {"gram_condition": fr.regressor_condition},
        "excitation": fr.excitation().as_dict() if fr.result.samples >= 2 else None,
        "states": None if fr.states is None else fr.states.as_dict(),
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
        from ..identify.startup import choice_dict

        out["design"] = design_dict(fr.design)
        out["regressor"]["signal"] = fr.spec.adaptation
        if fr.method == "adaptive" and fr.design is not None:  # what `adaptid stream --from-fit` runs again
            out["stream"] = choice_dict(fr.config, fr.gram, fr.picked, fr.samples)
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


def model_dict(fr: FitResult) -> dict:
    """The identified model as a file holds it (model.json, model.mat): x' = A x + B u,
    y = C x + D u with the estimates the fit returns, the names of its inputs, outputs and
    states (FitResult.signal_names), the unknown entries (parameter and column names, values)
    and their covariance and standard errors when the estimate is the refined one (else null)."""
    mdl = fr.config.model
    inputs, outputs, states = fr.signal_names()
    ref = fr.refinement if fr.estimate_kind == "refined" else None
    return to_jsonable({
        "A": fr.A_est, "B": fr.B_est, "C": np.eye(mdl.p, mdl.n), "D": np.zeros((mdl.p, mdl.m)),
        "inputs": inputs, "outputs": outputs, "states": states,
        "unknowns": mdl.parameter_names(), "columns": mdl.column_names(), "theta": mdl.theta_of(fr.A_est, fr.B_est),
        "covariance": None if ref is None else ref.covariance, "std_errors": None if ref is None else ref.std_errors,
        "std_error_kind": None if ref is None else ref.std_error_kind,
        "estimate": fr.estimate_kind, "verdict": fr.verdict.level, "complete": fr.complete, "method": fr.method,
        "adaptid_version": __version__,
    })


def write_model(folder: Path, fr: FitResult) -> None:
    """model.json and model.mat (MATLAB v5: A, B, C, D; names as cell arrays of strings; the
    covariance an empty matrix when there is none) of :func:`model_dict`."""
    import scipy.io

    doc = model_dict(fr)
    write_json(folder / "model.json", doc)
    mat = {}
    for key, value in doc.items():
        if value is None:
            mat[key] = np.zeros((0, 0))
        elif isinstance(value, list) and value and all(isinstance(v, str) for v in value):
            mat[key] = np.array(value, dtype=object)  # a cell array of strings
        elif isinstance(value, bool):
            mat[key] = value
        elif isinstance(value, (list, int, float)):
            mat[key] = np.asarray(value, dtype=float)
        else:
            mat[key] = value
    scipy.io.savemat(folder / "model.mat", mat, do_compression=True, oned_as="column")


def write_json(path: Path, data: dict) -> None:
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=2)
        f.write("\n")


def trajectory_table(fr: FitResult, x_true: np.ndarray | None = None, generic: bool = False) -> tuple[list[str], list[np.ndarray]]:
    """Header and column blocks (2-D, side by side; not joined) of the trajectories, named after
    the recording's columns (FitResult.signal_names): the time column, the inputs, the measured
    outputs and their prefiltered copies (``alpha_prefiltered``), the observer's states
    (``alpha_hat``, an unmeasured one ``x3_hat``), the unknowns (``A1_2``, as estimates.json),
    the error signal (``error_alpha``), the projection flags, V, and the Kalman states
    (``alpha_filtered``, ``alpha_filtered_sd``, ``alpha_smoothed``, ``alpha_smoothed_sd``,
    ``innovation_alpha``). ``x_true``: the true states too (``alpha_true``). When the
    recording's names collide with these (a column named ``x1_hat``), or ``generic``, the
    signals are named u1.., y1.., x1.. instead."""
    mdl = fr.config.model
    r = fr.result
    inputs, outputs, states = fr.signal_names()
    if generic:
        inputs, outputs, states = ([f"{c}{i + 1}" for i in range(k)] for c, k in (("u", len(inputs)), ("y", mdl.p), ("x", mdl.n)))
    inputs = inputs[: mdl.m - int(mdl.bias)] + (["bias_input"] if mdl.bias else [])
    names = fr.recording.names
    time = names[0] if names and names[0] not in inputs + outputs + states else "t"
    cols = [r.t[:, None]]
    header = [time]
    pre = fr.prefiltered
    k = r.samples  # all of the used record, or up to where the run stopped
    if x_true is not None:
        header += [f"{s}_true" for s in states]
        cols.append(np.asarray(x_true)[pre.keep][:k])
    header += inputs
    cols.append(pre.u[:k])
    header += outputs + [f"{o}_prefiltered" for o in outputs]
    cols += [pre.y[:k], pre.y_f[:k]]
    header += [f"{s}_hat" for s in states]
    cols.append(r.x_hat)
    header += mdl.column_names()
    cols.append(r.theta)
    header += [f"error_{o}" for o in outputs]
    cols.append(r.error)
    header += ["projection_active", "projection_clipped"]
    cols += [r.projection_active[:, None], r.projection_clipped[:, None]]
    if r.V is not None:
        header.append("V")
        cols.append(r.V[:, None])
    st = fr.states
    if st is not None and len(st.t) == k:  # the Kalman filter and RTS smoother of the returned model (identify/states.py)
        h, c = state_columns(st, states, outputs)
        header += h
        cols += c
    if len(set(header)) < len(header) and not generic:  # a recording whose columns collide with these names
        return trajectory_table(fr, x_true, generic=True)
    return header, cols


def state_columns(st, states: list[str], outputs: list[str]) -> tuple[list[str], list[np.ndarray]]:
    """The Kalman filter's and RTS smoother's columns (identify/states.py) as the trajectories
    and a validation's states.csv name them: ``alpha_filtered``, ``alpha_filtered_sd``,
    ``alpha_smoothed``, ``alpha_smoothed_sd``, ``innovation_alpha``."""
    header, cols = [], []
    for name, a in (("filtered", st.x_filtered), ("filtered_sd", st.sd_filtered), ("smoothed", st.x_smoothed), ("smoothed_sd", st.sd_smoothed)):
        header += [f"{s}_{name}" for s in states]
        cols.append(a)
    return header + [f"innovation_{o}" for o in outputs], cols + [st.innovations]


TRAJECTORY_FORMATS = ("csv", "parquet")


def write_trajectories(folder: Path, fr: FitResult, every: int = 1, fmt: str = "csv") -> Path:
    """trajectories.csv or trajectories.parquet (every ``every``-th sample: strided views,
    nothing copied before the writer's own blocks)."""
    from ..inputs.recording import write_csv

    if fmt not in TRAJECTORY_FORMATS:
        raise ValueError(f"trajectories format must be csv or parquet, got {fmt!r}")
    header, cols = trajectory_table(fr)
    cols = [c[::every] for c in cols]
    path = Path(folder) / f"trajectories.{fmt}"
    if fmt == "csv":
        write_csv(path, header, cols)
    else:
        write_parquet(path, header, cols)
    return path


def write_parquet(path: Path, header: list[str], blocks: list[np.ndarray]) -> None:
    """Columns (2-D blocks side by side) as one Parquet file, float64 columns named by header."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = [np.ascontiguousarray(b[:, j], dtype=float) for b in blocks for j in range(b.shape[1])]
    pq.write_table(pa.table(dict(zip(header, arrays))), path, compression="zstd")


__all__ = ["OutputDir", "TRAJECTORY_FORMATS", "design_dict", "estimates_dict", "state_columns", "trajectory_table", "write_json", "write_parquet", "write_trajectories", "to_jsonable"]
