"""Fleets: one fit per recording over many files, on Dask or on local processes, into one table.

``adaptid fleet CONFIG --data 'flights/*.parquet' --out results.parquet`` and
``adaptid.fit_fleet(paths, config)`` fit every recording as ``adaptid fit CONFIG --data FILE``
does (fitfiles.py: the same reading, segments, validation and fit), one row per recording:

    file, segment, status, verdict, reasons, error, samples, duration_s, t_start, estimate,
    <parameter> ..., <parameter>_se ..., fit_on, fit_<output> ..., warnings, seconds, key

- ``status`` "ok" (fitted; ``verdict`` says whether to trust it), "error" (the recording could
  not be fitted: ``error`` says why in one line) or "lost" (the task was lost: its worker died
  each time it ran it; a later run tries again). A recording that fails never stops the others.
- ``key`` is a SHA-256 of the configuration, the file's path and content, the segment, the
  method and adaptid's version. A run over an existing table (and over the journal of an interrupted run,
  ``<out>.partial.jsonl``, one row a line, written as rows arrive) skips the rows whose key it
  already holds with status ok or error; a changed configuration or file is fitted again.
- The rows come in the order of the files (patterns expanded and sorted, then the list's
  order), whatever order the workers finish in: an interrupted and resumed fleet gives the
  same table as one run through (``seconds``, the wall time of a fit, aside).
- Workers read the files themselves: a task carries a path and the (small) configuration,
  never samples.

Engines: ``dask`` (dask.distributed: a LocalCluster of one single-threaded worker process
per core, or the cluster of ``--scheduler ADDRESS`` / ``client=``), ``processes`` (a pool of
local processes, what runs when Dask is not installed) and ``serial`` (this process).
"""

from __future__ import annotations

import glob
import hashlib
import json
import math
import os
import pickle
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from .. import __version__
from ..errors import AdaptidError, ConfigError, DataError, DivergenceError, RunStopped
from ..inputs.config import Config
from ..threads import one_blas_thread
from .engine import INSTALL, dask_session, have_dask, worker_count

ENGINES = ("auto", "dask", "processes", "serial")
DONE = ("ok", "error")  # rows a later run keeps; "lost" ones it fits again
KEY_VERSION = b"adaptid-fleet-1"
JOURNAL_SUFFIX = ".partial.jsonl"


# -- the tasks ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Task:
    """One recording of a fleet: what a worker needs to fit it (no samples)."""

    index: int  # its row in the table
    file: str  # absolute path, read by the worker
    segment: int | None  # the i-th of data.segments only (--each-segment), or None: as adaptid fit takes the file
    key: str  # content hash (module docstring)
    out: str | None = None  # the recording's own fit folder (--per-record-out), or None
    plots: bool = False  # figures and report.html in that folder
    method: str = "adaptive"
    config_name: str = "<config>"


def file_digest(path: str) -> str:
    """SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def config_digest(config: Any, text: bytes | None = None) -> str:
    """SHA-256 of a configuration: of its file's bytes when given (``text``), else of the
    parsed Config (pickled: the same values give the same digest within one version)."""
    data = text if text is not None else pickle.dumps(config, protocol=5)
    return hashlib.sha256(data).hexdigest()


def task_key(config_hash: str, path: str, content_hash: str, segment: int | None, method: str) -> str:
    """The row's key: two copies of one file are two rows; a file moved is fitted again."""
    h = hashlib.sha256(KEY_VERSION)
    for part in (__version__, config_hash, path, content_hash, "" if segment is None else str(segment), method):
        h.update(b"\0" + part.encode())
    return h.hexdigest()


def expand(patterns: Sequence[str], lists: Sequence[str] = ()) -> list[str]:
    """The recordings of ``patterns`` (glob patterns, ** too, each expanded and sorted; a path
    that is not a pattern is kept even when missing, so that its row says so) and of the file
    lists ``lists`` (one path a line, relative to the list; # comments), in that order, each
    file once. DataError when a pattern matches nothing or a list cannot be read."""
    out: list[str] = []
    for pat in patterns:
        if glob.has_magic(pat):
            found = sorted(p for p in glob.glob(pat, recursive=True) if os.path.isfile(p))
            if not found:
                raise DataError(f"--data {pat!r}: no file matches")
            out += found
        else:
            out.append(pat)
    for lst in lists:
        try:
            lines = Path(lst).read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as e:
            raise DataError(f"--files-from {lst}: cannot read ({getattr(e, 'strerror', None) or e})") from None
        base = Path(lst).parent
        for line in lines:
            line = line.split("#", 1)[0].strip()
            if line:
                out.append(str(base / line) if not os.path.isabs(line) else line)
    seen: set[str] = set()
    files = []
    for p in out:
        a = os.path.abspath(p)
        if a not in seen:
            seen.add(a)
            files.append(a)
    if not files:
        raise DataError("no recordings given (--data PATTERN ... or --files-from LIST)")
    return files


# -- one recording, on a worker ---------------------------------------------------------------------

def columns(config: Config) -> list[tuple[str, str]]:
    """The table's columns and their kinds ("str", "int", "float"), in order."""
    mdl = config.model
    params = mdl.column_names()
    outs = [str(c) for c in config.data.outputs] if config.data is not None else [f"y{i + 1}" for i in range(mdl.p)]
    return ([("file", "str"), ("segment", "str"), ("status", "str"), ("verdict", "str"), ("reasons", "str"), ("error", "str"),
             ("samples", "int"), ("duration_s", "float"), ("t_start", "float"), ("estimate", "str")]
            + [(p, "float") for p in params] + [(f"{p}_se", "float") for p in params]
            + [("fit_on", "str")] + [(f"fit_{o}", "float") for o in outs]
            + [("warnings", "str"), ("seconds", "float"), ("key", "str")])


def empty_row(config: Config, task: Task) -> dict:
    row = {name: ("" if kind == "str" else 0 if kind == "int" else math.nan) for name, kind in columns(config)}
    row.update(file=task.file, segment=segment_label(config, task), key=task.key)
    return row


def segment_label(config: Config, task: Task) -> str:
    """"" for a file fitted as adaptid fit takes it; "i: [a, b) s" for its i-th segment (1-based)."""
    if task.segment is None:
        return ""
    a, b = config.data.segments_of(task.file)[task.segment]
    return f"{task.segment + 1}: [{a:.12g}, {b:.12g}) s"


def fit_record(config: Config, task: Task) -> dict:
    """Fit one recording (fitfiles.py, as adaptid fit does) and return its row. Never raises
    for the recording's sake: bad data or a fit that fails give status "error" and the reason.
    One BLAS thread (threads.py) for the fit, its verdict and its folder; numpy's warnings off,
    as on the command line (the checks that matter have their own messages)."""
    import numpy as np

    from .fitfiles import fit_prepared, fit_warnings, read_for_fit

    began = time.perf_counter()
    row = empty_row(config, task)
    try:
        with one_blas_thread(), np.errstate(all="ignore"):
            data = read_for_fit(config, [task.file], None, task.config_name, only_segment=task.segment)
            fr = fit_prepared(config, data, method=task.method)
            warnings = data.notes + data.read_warnings + fit_warnings(fr)
            fill_row(row, config, fr, data)
            row["warnings"] = " | ".join(warnings)
            if task.out is not None:
                from .fitfiles import write_fit

                write_fit(task.out, fr, task.file, task.plots, warnings, {"dropped_rows": data.dropped})
        row["status"] = "ok"
    except RunStopped as e:
        if not isinstance(e, DivergenceError):  # a Ctrl-C inside the fit (this process's engine): the fleet's, not the row's
            raise KeyboardInterrupt from None
        row = empty_row(config, task)
        row.update(status="error", error=str(e))
    except AdaptidError as e:
        row = empty_row(config, task)
        row.update(status="error", error=str(e))
    except MemoryError:
        row = empty_row(config, task)
        row.update(status="error", error="out of memory")
    except Exception as e:  # noqa: BLE001  a fault of one recording is its row's, not the fleet's
        row = empty_row(config, task)
        row.update(status="error", error=f"internal error: {type(e).__name__}: {e}")
    row["seconds"] = time.perf_counter() - began
    return row


def fill_row(row: dict, config: Config, fr, data) -> None:
    """The row's verdict, estimates, standard errors and fit % from a fit ``fr`` of ``data``."""
    import numpy as np

    from ..identify.plan import with_bias_input
    from ..identify.validation import validate

    mdl = config.model
    v = fr.verdict
    row.update(verdict=v.level, reasons=" | ".join(r.message for r in v.reasons), estimate=fr.estimate_kind,
               samples=int(sum(s.samples for s in fr.segments) + fr.samples), duration_s=float(sum(s.duration for s in fr.segments) + fr.duration),
               t_start=float(data.segments[0].t[0]))
    theta = mdl.theta_of(fr.A_est, fr.B_est)
    se = fr.std_errors
    for k, name in enumerate(mdl.column_names()):
        row[name] = float(theta[k])
        row[f"{name}_se"] = float(se[k]) if se is not None else math.nan
    outs = [c for c, _ in columns(config) if c.startswith("fit_") and c != "fit_on"]
    if fr.validation is not None:
        fits, row["fit_on"] = np.asarray(fr.validation.fit_percent, dtype=float), "validation"
    else:  # the estimation data, each segment from its own initial state, weighed by its samples
        parts = [with_bias_input(config, s) for s in data.segments]
        per = [validate(fr.A_est, fr.B_est, s.t, s.u, s.y).fit_percent for s in parts]
        w = np.array([len(s.t) for s in parts], dtype=float)
        fits, row["fit_on"] = np.average(np.asarray(per, dtype=float), axis=0, weights=w), "estimation"
    for name, f in zip(outs, fits):
        row[name] = float(f)


# -- engines ------------------------------------------------------------------------------------------

def _init_process() -> None:
    """A pool process: Ctrl-C is the fleet's to handle (the terminal sends it to every process)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _lost(config: Config, task: Task, why: str) -> dict:
    row = empty_row(config, task)
    row.update(status="lost", error=why)
    return row


def _run_serial(config, tasks, done):
    for t in tasks:
        done(fit_record(config, t))


def _run_processes(config, tasks, done, workers):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"), initializer=_init_process)
    try:
        futures = {pool.submit(fit_record, config, t): t for t in tasks}
        for f in as_completed(futures):
            try:
                row = f.result()
            except BrokenProcessPool:
                row = _lost(config, futures[f], "its worker process died")
            done(row)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _run_dask(config, tasks, done, client):
    from distributed import as_completed

    cfg = client.scatter(config, broadcast=True)  # once to every worker, not with each task
    futures = {client.submit(fit_record, cfg, t, key=f"adaptid-fit-{t.key[:32]}", pure=False): t for t in tasks}
    try:
        for f in as_completed(futures):
            try:
                row = f.result()
            except Exception as e:  # noqa: BLE001  KilledWorker: its workers died each time it ran
                row = _lost(config, futures[f], f"lost on the cluster ({type(e).__name__}: {e})")
            done(row)
    finally:
        client.cancel(list(futures))


# -- the table --------------------------------------------------------------------------------------------

def read_rows(path: Path) -> list[dict]:
    """The rows of a fleet table (Parquet or CSV), [] when there is none."""
    if not path.exists():
        return []
    try:
        if path.suffix.lower() == ".csv":
            import pyarrow.csv as pacsv

            table = pacsv.read_csv(path, convert_options=pacsv.ConvertOptions(strings_can_be_null=False))
        else:
            import pyarrow.parquet as pq

            table = pq.read_table(path)
    except Exception as e:  # noqa: BLE001  pyarrow raises many kinds
        raise DataError(f"{path}: cannot read the fleet table ({e})") from None
    if "key" not in table.column_names:
        raise DataError(f"{path}: not a fleet table (no key column); give another --out")
    import pyarrow as pa

    empty = [f.name for f in table.schema if pa.types.is_null(f.type)]  # a CSV column with no text at all: ""
    rows = table.to_pylist()
    for r in rows:
        r.update({k: "" for k in empty})
    return rows


def read_journal(path: Path) -> list[dict]:
    """The rows of an interrupted run's journal; a last line cut by a crash is left out."""
    if not path.exists():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and "key" in row:
            rows.append(row)
    return rows


def write_table(path: Path, config: Config, rows: Sequence[dict]) -> None:
    """The rows as Parquet (or CSV for a .csv path), written whole or not at all."""
    import pyarrow as pa

    kinds = {"str": pa.string(), "int": pa.int64(), "float": pa.float64()}
    cols = columns(config)
    extra = [k for k in (rows[0] if rows else {}) if k not in dict(cols)]
    schema = pa.schema([(name, kinds[kind]) for name, kind in cols] + [(k, pa.string()) for k in extra])
    data = {name: [_cell(r.get(name), kind) for r in rows] for name, kind in cols}
    data.update({k: [None if r.get(k) is None else str(r.get(k)) for r in rows] for k in extra})
    table = pa.table(data, schema=schema)
    tmp = path.with_name(f".{path.name}.adaptid-new-{os.getpid()}")
    try:
        if path.suffix.lower() == ".csv":
            import pyarrow.csv as pacsv

            pacsv.write_csv(table, tmp)
        else:
            import pyarrow.parquet as pq

            pq.write_table(table, tmp)
        os.replace(tmp, path)
    except OSError as e:
        raise AdaptidError(f"{path}: cannot write ({e.strerror})") from None
    finally:
        tmp.unlink(missing_ok=True)


def _cell(v, kind):
    if kind == "str":
        return "" if v is None else str(v)
    if kind == "int":
        return 0 if v is None or (isinstance(v, float) and math.isnan(v)) else int(v)
    return math.nan if v is None else float(v)


def _jsonable(row: dict) -> dict:
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()}


# -- the fleet --------------------------------------------------------------------------------------------

class FleetInterrupted(KeyboardInterrupt):
    """A Ctrl-C during a fleet: the rows done are in the journal; the same command resumes."""

    def __init__(self, done: int, total: int, journal: Path | None) -> None:
        super().__init__(done)
        self.done, self.total, self.journal = done, total, journal


@dataclass
class FleetRun:
    """What a fleet did: the rows (in the table's order) and the counts."""

    rows: list[dict]
    fitted: int = 0  # fitted in this run
    skipped: int = 0  # already done (the table or the journal of an earlier run)
    engine: str = "serial"
    workers: int = 1
    seconds: float = 0.0

    @property
    def counts(self) -> dict[str, int]:
        """status -> rows."""
        out: dict[str, int] = {}
        for r in self.rows:
            out[r["status"]] = out.get(r["status"], 0) + 1
        return out


def plan_tasks(config: Config, files: Sequence[str], config_hash: str, *, each_segment: bool = False, method: str = "adaptive",
               per_record_out: str | None = None, plots: bool = False, config_name: str = "<config>") -> tuple[list[Task], list[dict]]:
    """The tasks of the files, and the rows of the files that cannot be read (no task: the row
    says why). A file's content is hashed here, by the process that submits the work."""
    tasks: list[Task] = []
    unreadable: list[dict] = []
    stems: dict[str, int] = {}
    for f in files:
        stem = Path(f).stem
        stems[stem] = stems.get(stem, 0) + 1
    for f in files:
        try:
            content = file_digest(f)
        except OSError as e:
            key = task_key(config_hash, f, "unreadable", None, method)
            t = Task(len(tasks) + len(unreadable), f, None, key)
            row = empty_row(config, t)
            row.update(status="error", error=f"{f}: cannot read ({e.strerror})")
            unreadable.append(row)
            continue
        ranges = len(config.data.segments_of(f)) if config.data is not None else 0
        segments = range(ranges) if each_segment and ranges else [None]  # a file without data.segments: whole
        for s in segments:
            key = task_key(config_hash, f, content, s, method)
            out = None
            if per_record_out is not None:
                name = Path(f).stem + ("" if s is None else f"-segment{s + 1}")
                if stems[Path(f).stem] > 1:
                    name += f"-{content[:8]}"
                out = str(Path(per_record_out) / name)
            tasks.append(Task(len(tasks) + len(unreadable), f, s, key, out, plots, method, config_name))
    return tasks, unreadable


def run_fleet(config: Config, files: Sequence[str], *, out: str | Path | None = None, config_hash: str | None = None,
              engine: str = "auto", client: Any = None, scheduler: str | None = None, workers: int | None = None,
              each_segment: bool = False, method: str = "adaptive", per_record_out: str | None = None, plots: bool = False,
              config_name: str = "<config>", progress: Callable[[int, int], None] | None = None) -> FleetRun:
    """Fit every recording of ``files`` (module docstring) and, with ``out``, write the table
    there (Parquet, or CSV for a .csv name) with a journal beside it while it runs.
    ``progress(done, total)`` is told after each recording. A Ctrl-C raises FleetInterrupted
    after the engine has stopped; the journal keeps every row done."""
    if engine not in ENGINES:
        raise ConfigError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    began = time.perf_counter()
    config_hash = config_hash or config_digest(config)
    tasks, unreadable = plan_tasks(config, files, config_hash, each_segment=each_segment, method=method,
                                   per_record_out=per_record_out, plots=plots, config_name=config_name)
    out = None if out is None else Path(out)
    journal = None if out is None else out.with_name(out.name + JOURNAL_SUFFIX)
    known: dict[str, dict] = {}
    if out is not None:
        for r in read_rows(out) + read_journal(journal):
            if r.get("status") in DONE:
                known[r["key"]] = r
    todo = [t for t in tasks if t.key not in known or (t.out is not None and not (Path(t.out) / "estimates.json").exists())]
    new: dict[str, dict] = {}
    total = len(tasks)
    done_count = total - len(todo)
    if progress:
        progress(done_count, total)
    jf = None
    if journal is not None:
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            jf = open(journal, "a", encoding="utf-8")
        except OSError as e:
            raise AdaptidError(f"{out}: cannot write ({e.strerror})") from None

    def done(row: dict) -> None:
        nonlocal done_count
        if row["key"] in new:  # a task run twice (a worker lost after it finished): one row
            return
        new[row["key"]] = row
        if jf is not None and row["status"] in DONE:
            jf.write(json.dumps(_jsonable(row)) + "\n")
            jf.flush()
        done_count += 1
        if progress:
            progress(done_count, total)

    kind = engine
    if kind == "auto":
        kind = "dask" if client is not None or scheduler is not None or have_dask() else "processes"
    if kind != "dask" and (client is not None or scheduler is not None):
        raise ConfigError(f"a Dask scheduler or client needs engine dask, not {kind}")
    n_workers = 1
    try:
        if not todo:
            pass
        elif kind == "serial" or (kind == "processes" and (workers or os.cpu_count() or 1) == 1):
            kind = "serial"
            _run_serial(config, todo, done)
        elif kind == "processes":
            n_workers = min(workers or os.cpu_count() or 1, len(todo))
            _run_processes(config, todo, done, n_workers)
        else:
            if client is None and not have_dask():
                raise ConfigError(f"engine dask needs Dask: {INSTALL}")
            with dask_session(client, scheduler, workers) as c:
                n_workers = worker_count(c)
                _run_dask(config, todo, done, c)
    except KeyboardInterrupt:
        if jf is not None:
            jf.close()
        raise FleetInterrupted(done_count, total, journal) from None
    if jf is not None:
        jf.close()
    rows = _in_order(tasks, unreadable, known, new)
    if out is not None:
        write_table(out, config, rows)
        journal.unlink(missing_ok=True)
    return FleetRun(rows, fitted=len(new), skipped=total - len(todo), engine=kind, workers=n_workers,
                    seconds=time.perf_counter() - began)


def _in_order(tasks: Sequence[Task], unreadable: Sequence[dict], known: dict, new: dict) -> list[dict]:
    """The rows in the order of the files: each task's new row, else its earlier one; the rows of
    unreadable files in their place."""
    slots: list[tuple[int, dict]] = [(t.index, new.get(t.key) or known[t.key]) for t in tasks]
    positions = sorted(set(range(len(tasks) + len(unreadable))) - {t.index for t in tasks})
    slots += list(zip(positions, unreadable))
    return [r for _, r in sorted(slots, key=lambda s: s[0])]


def read_config(config: Any) -> tuple[Config, str, str]:
    """(Config, its digest, its name) of a Config, a configuration file or a dict of its tables."""
    from ..inputs.config import load, parse

    if isinstance(config, Config):
        return config, config_digest(config), config.source
    if isinstance(config, (str, Path)):
        try:
            text = Path(config).read_bytes()
        except OSError as e:
            raise ConfigError(f"{config}: cannot read ({e.strerror})") from None
        return load(config), config_digest(None, text), str(config)
    if isinstance(config, dict):
        cfg = parse(dict(config), "<dict>")
        return cfg, config_digest(None, json.dumps(config, sort_keys=True, default=str).encode()), "<dict>"
    raise ConfigError(f"fit_fleet: the configuration is a {type(config).__name__}; give a Config, a config file or a dict of its tables")


def fit_fleet(paths: str | Sequence[str], config: Any, client: Any = None, *, out: str | Path | None = None,
              engine: str = "auto", workers: int | None = None, each_segment: bool = False, method: str = "adaptive",
              per_record_out: str | Path | None = None, plots: bool = False):
    """Fit every recording of ``paths`` (file paths or glob patterns; one or a list) with
    ``config`` (a Config, a config file or a dict of its tables) and return the table as a
    pandas DataFrame, one row per recording (module docstring for the columns). ``client``: a
    dask.distributed Client to run on; by default a LocalCluster of one worker per core when
    Dask is installed, else local processes (``engine`` "dask", "processes" or "serial" to
    choose). ``out``: also write the table there, and resume from it (rows already done are
    kept). ``per_record_out``: each recording's fit folder under it, as adaptid fit writes it
    (figures and report with ``plots``)."""
    try:
        import pandas as pd
    except ImportError:
        raise ConfigError(f"fit_fleet returns a pandas DataFrame: {INSTALL}, or pandas alone") from None
    cfg, digest, name = read_config(config)
    files = expand([paths] if isinstance(paths, (str, Path)) else [str(p) for p in paths])
    run = run_fleet(cfg, files, out=out, config_hash=digest, engine=engine, client=client, workers=workers,
                    each_segment=each_segment, method=method, per_record_out=None if per_record_out is None else str(per_record_out),
                    plots=plots, config_name=name)
    return pd.DataFrame(run.rows, columns=[c for c, _ in columns(cfg)])


__all__ = ["FleetInterrupted", "FleetRun", "Task", "columns", "expand", "fit_fleet", "fit_record", "read_config", "run_fleet"]
