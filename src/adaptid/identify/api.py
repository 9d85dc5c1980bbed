"""``adaptid.fit``: the pipeline's front for a user at a prompt, in the manner of python-control
and scipy. It takes a configuration or keyword options, and a recording in any of its forms:

    fit(t, u, y, n=3, unknown_A=..., ...)      arrays (NumPy, pandas), keyword options, no Config
    fit(config, recording)                     a Config, a config file or a dict; a Recording,
                                               a data file, a DataFrame, a dict of columns or an array

and runs :func:`adaptid.identify.pipeline.fit` on them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, DataError
from ..threads import one_blas_thread
from ..inputs.config import Config, load, parse
from ..inputs.readers import from_table, read_recording
from ..inputs.recording import Recording
from . import pipeline
from .result import FitResult

TABLES = ("observer", "prefilter", "averaging", "passes", "refine", "ls", "rls", "ukf", "truth")  # keyword tables of fit(t, u, y)


def fit(
    first: Any,
    second: Any = None,
    third: Any = None,
    *,
    n: int | None = None,
    A: Any = None,
    B: Any = None,
    unknown_A: Any = "all",
    unknown_B: Any = "all",
    bias: bool = False,
    sigma_A: float | None = None,
    x_true: np.ndarray | None = None,
    backend: str = "c",
    method: str = "adaptive",
    progress: Callable[[str, float], None] | None = None,
    refine_output_error: bool = True,
    **tables: Mapping,
) -> FitResult:
    """Identify A and B (and estimate the states) of x' = A x + B u + w from a recording.

    Two ways to call it:

    ``fit(t, u, y, n=None, A=None, B=None, unknown_A="all", unknown_B="all", bias=False,
    sigma_A=None, observer=None, prefilter=None, ...)``
        t (N,) sample times in seconds (or date-times; a pandas index too), u (N,) or (N, m)
        the inputs, y (N,) or (N, p) the measured states, the first p of n (``n`` defaults to
        p: every state measured). ``A`` (n, n) and ``B`` (n, m) are the known entries and the
        initial values of the unknown ones (zeros by default); ``unknown_A``/``unknown_B`` are
        0/1 masks of the unknown entries, or "all" / "none"; ``bias``: B gains a column for a
        constant input (trim terms). Any other table of a configuration file is a keyword
        taking a dict: ``observer={"robust": True}``, ``refine={"output_error": False}``.
        Columns of pandas inputs keep their names (labels, ``to_statespace()``).
    ``fit(config, recording, x_true=None)``
        ``config`` a Config (``adaptid.load_config``), the path of a configuration file or a
        dict of its tables; ``recording`` a Recording, the path of a data file (CSV, Parquet,
        .mat: the columns of the configuration's [data]), a pandas DataFrame (its time index
        serves as the time column when [data] names it, or is a date-time index), a dict of
        columns or a 2-D array.

    Both take ``backend`` ("c", the compiled core, or "numpy"), ``method`` ("adaptive", the
    observer; or "ls", "rls", "ukf", the baselines), ``progress`` (called with what runs next
    and the share done) and ``refine_output_error`` (False: the observer's estimate without
    the output-error refinement). ``x_true`` (N, n), when known, lets V(t) of Eq. (23) be
    evaluated for p < n. Returns a :class:`FitResult`; ``result.verdict`` says whether to
    trust it. Bad input raises ConfigError or DataError (AdaptidError) with a one-line message.
    """
    if _is_config(first):
        unused = _given(n=n, A=A, B=B, bias=bias or None, sigma_A=sigma_A, **tables)
        if unknown_A != "all" or unknown_B != "all":
            unused.append("unknown_A" if unknown_A != "all" else "unknown_B")
        if unused:
            raise ConfigError(f"fit(config, recording): {', '.join(unused)} {'is an option' if len(unused) == 1 else 'are options'} of "
                              "fit(t, u, y, ...); with a configuration, set it in the configuration's tables")
        config = _config(first)
        if second is None:
            raise DataError("fit(config, recording): no recording given")
        rec = _recording(config, second)
        x_true = third if x_true is None else x_true
    else:
        if second is None or third is None:
            raise DataError(f"fit: the first argument is a {type(first).__name__}: give fit(t, u, y, ...) with arrays, "
                            "or fit(config, recording) with a Config or a config file")
        bad = sorted(k for k in tables if k not in TABLES)
        if bad:
            raise ConfigError(f"fit(t, u, y): unknown option {bad[0]!r} (the options: n, A, B, unknown_A, unknown_B, bias, "
                              f"sigma_A, x_true, backend, method, progress, refine_output_error, and the tables {', '.join(TABLES)})")
        config, rec = from_arrays(first, second, third, n=n, A=A, B=B, unknown_A=unknown_A, unknown_B=unknown_B,
                                  bias=bias, sigma_A=sigma_A, tables=tables)
    with one_blas_thread():  # small matrices: a BLAS thread pool only slows them (threads.py)
        return pipeline.fit(config, rec, x_true=x_true, backend=backend, method=method, progress=progress,
                            refine_output_error=refine_output_error)


def _given(**kw) -> list[str]:
    return [k for k, v in kw.items() if v is not None]


def _is_config(x: Any) -> bool:
    return isinstance(x, (Config, str, Path)) or (isinstance(x, Mapping) and "model" in x)


def _config(x: Any) -> Config:
    if isinstance(x, Config):
        return x
    if isinstance(x, (str, Path)):
        return load(x)
    return parse(dict(x), "<dict>")


def _recording(config: Config, data: Any) -> Recording:
    """A recording in any of its forms, by the columns of the configuration's [data]."""
    if isinstance(data, Recording):
        return data
    if config.data is None:
        what = "a data file" if isinstance(data, (str, Path)) else f"a {type(data).__name__}"
        raise ConfigError(f"{config.source}: no [data] table to pick the columns of {what} (time, inputs, outputs); "
                          "add one, or call fit(t, u, y, ...) with arrays")
    if isinstance(data, (str, Path)):
        return read_recording(data, config.data)
    return from_table(data, config.data)


def _names(x: Any, stem: str, k: int) -> list[str]:
    """The column names of a pandas Series/DataFrame input, else stem1..stemk."""
    cols = getattr(x, "columns", None)
    if cols is not None and len(cols) == k:
        return [str(c) for c in cols]
    name = getattr(x, "name", None)
    if k == 1 and name is not None and not isinstance(x, np.ndarray):
        return [str(name)]
    return [f"{stem}{i + 1}" for i in range(k)]


def _columns(x: Any, what: str, rows: int) -> np.ndarray:
    arr = np.asarray(x.to_numpy() if hasattr(x, "to_numpy") else x)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] != rows:
        if arr.ndim == 2 and arr.shape[1] == rows:
            raise DataError(f"fit: {what} has shape {arr.shape}: one row per sample is expected (transpose it)")
        raise DataError(f"fit: {what} has shape {arr.shape}, the time has {rows} samples: give ({rows},) or ({rows}, k)")
    return arr


def from_arrays(t: Any, u: Any, y: Any, *, n: int | None = None, A: Any = None, B: Any = None, unknown_A: Any = "all",
                unknown_B: Any = "all", bias: bool = False, sigma_A: float | None = None,
                tables: Mapping[str, Mapping] | None = None) -> tuple[Config, Recording]:
    """The configuration and the recording of ``fit(t, u, y, ...)`` (its keyword options)."""
    tt = t if hasattr(t, "to_numpy") else np.asarray(t)  # pandas as it is: readers._numeric reads its date-times
    if np.ndim(tt) != 1:
        raise DataError(f"fit: t must be one-dimensional (one time per sample), got shape {np.shape(tt)}")
    uu, yy = _columns(u, "u", len(tt)), _columns(y, "y", len(tt))
    m, p = uu.shape[1], yy.shape[1]
    n = p if n is None else n
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < p:
        raise ConfigError(f"fit: n must be a whole number of states >= p = {p} (the measured states, columns of y), got {n!r}")
    t_name = str(getattr(t, "name", None) or "t")
    u_names, y_names = _names(u, "u", m), _names(y, "y", p)
    if len({t_name, *u_names, *y_names}) < 1 + m + p:  # the same name twice: numbered instead
        t_name, u_names, y_names = "t", [f"u{i + 1}" for i in range(m)], [f"y{i + 1}" for i in range(p)]
    model: dict[str, Any] = {  # B as in a configuration file: the measured inputs' columns (bias adds its own)
        "n": int(n), "m": m, "p": p, "bias": bool(bias), "unknown_A": _plain(unknown_A), "unknown_B": _plain(unknown_B),
        "A": _plain(np.zeros((n, n)) if A is None else A), "B": _plain(np.zeros((n, m)) if B is None else B),
    }
    if sigma_A is not None:
        model["sigma_A"] = float(sigma_A)
    doc: dict[str, Any] = {"model": model, "data": {"time": t_name, "inputs": u_names, "outputs": y_names}}
    for key, table in (tables or {}).items():
        if table is not None:
            doc[key] = _plain(table)
    config = parse(doc, "fit(t, u, y)")
    columns = {t_name: tt, **{c: uu[:, j] for j, c in enumerate(u_names)}, **{c: yy[:, j] for j, c in enumerate(y_names)}}
    return config, from_table(columns, config.data, source="fit(t, u, y)")


def _plain(x: Any) -> Any:
    """NumPy arrays and scalars as the lists and numbers a configuration file would hold."""
    if isinstance(x, Mapping):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x
