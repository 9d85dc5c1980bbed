"""Readers: recordings from CSV, Parquet and MATLAB .mat files, from DataFrames and arrays.

Every reader selects the columns of a [data] table (config.DataSpec) by name or
0-based index, multiplies them by their scale factors (degrees to radians, say),
and returns a checked :class:`~adaptid.data.Recording`. :func:`split` then cuts
a recording into its segments (manoeuvres) and its validation part, and removes
the mean or a linear trend per segment when asked (trim offsets).

The format follows the file name: ``.parquet``/``.pq`` is Parquet (pyarrow),
``.mat`` a MATLAB v5 file (scipy.io), anything else CSV with a header row:
its delimiter from the header (:func:`pick_delimiter`), an optional units row
under it, ISO 8601 date-times in the time column. A time column that looks like
milliseconds gives the recording a warning (:func:`time_units`).
"""

from __future__ import annotations

import csv
import io
import math
import re
from datetime import datetime, timezone
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .config import DELIMITERS, Column, DataSpec, cut
from .recording import MAX_VALUE, Recording
from ..limits import read_limited
from ..errors import DataError, brief


def read_recording(path: str | Path, spec: DataSpec) -> Recording:
    """The recording in ``path`` (CSV, Parquet or .mat, by the file name)."""
    suffix = Path(path).suffix.lower()
    if suffix in (".parquet", ".pq"):
        return read_parquet(path, spec)
    if suffix == ".mat":
        return read_mat(path, spec)
    return read_csv(path, spec)


def _wanted(spec: DataSpec) -> tuple[Column, ...]:
    return (spec.time,) + tuple(spec.inputs) + tuple(spec.outputs)


def _label(col: Column) -> str:
    return brief(col) if isinstance(col, str) else f"#{col}"


def column_indices(header: list[str], spec: DataSpec, where: str) -> list[int]:
    """Positions in ``header`` of the time, input and output columns of ``spec``
    (names, or 0-based indices); ``where`` starts the messages."""
    out = []
    for col in _wanted(spec):
        if isinstance(col, int):
            if col >= len(header):
                raise DataError(f"{where}: column index {col} is beyond the {len(header)} columns (indices count from 0)")
            out.append(col)
            continue
        if col not in header:
            shown = ", ".join(cut(h, 40) for h in header)
            shown = shown if len(shown) <= 200 else shown[:199] + "…"
            raise DataError(f"{where}: missing column {brief(col)} (there are: {shown})")
        if header.count(col) > 1:
            raise DataError(f"{where}: column {brief(col)} appears more than once")
        out.append(header.index(col))
    _check_once(_wanted(spec), out, header, where)
    return out


def _check_once(wanted: tuple[Column, ...], positions: list[int], header: list[str], where: str) -> None:
    """Each column of the file used once: the configuration refuses a name or an index given
    twice, but only the header tells that a name and an index are the same column."""
    seen: dict[int, Column] = {}
    for col, pos in zip(wanted, positions):
        if pos not in seen:
            seen[pos] = col
            continue
        other = seen[pos]
        if isinstance(col, str) != isinstance(other, str):
            name, index = (col, other) if isinstance(col, str) else (other, col)
            raise DataError(
                f"{where}: column {brief(name)} is used more than once in [data], by name and by index ({index}); "
                "each column may be one of data.time, data.inputs, data.outputs only once"
            )
        raise DataError(f"{where}: column {_label(col)} ({brief(header[pos])}) is used more than once in [data]")


def scale_factors(spec: DataSpec) -> np.ndarray:
    """The factor of each column of ``spec`` (time, inputs, outputs), 1 where none is given."""
    return np.array([spec.factor(c) for c in _wanted(spec)])


def _transposed_hint(cols: np.ndarray) -> str:
    return " (one row per sample: is the matrix transposed?)" if cols.shape[0] <= cols.shape[1] + 1 else ""


def _recording(source: str, spec: DataSpec, cols: np.ndarray, names: list[str] | None = None,
               units: list[str] | None = None, lines: np.ndarray | None = None) -> Recording:
    """cols (N, 1 + m + p) as read: scaled, checked, split into t, u, y; ``units``: a CSV
    file's units row; ``lines``: a CSV file's line of each row, which every message then
    names ("line 17", as the parser's own messages do; else "data row 3"). A time column that
    looks like milliseconds gives a warning."""
    cols = cols * scale_factors(spec)
    wanted = _wanted(spec)
    if len(cols) == 0:
        raise DataError(f"{source}: no data rows")
    kind = "line" if lines is not None else "data row"
    rows = None if lines is None else np.asarray(lines, dtype=np.int64)
    dropped = 0
    if spec.missing == "drop":
        keep = np.all(np.isfinite(cols), axis=1)
        dropped = int((~keep).sum())
        cols = cols[keep]
        if dropped:
            rows = (np.flatnonzero(keep) + 1) if rows is None else rows[keep]
        if len(cols) == 0:
            raise DataError(f"{source}: every data row has a missing value")
    at = lambda k: f"{kind} {int(rows[k]) if rows is not None else k + 1}"  # noqa: E731
    bad = ~np.isfinite(cols)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise DataError(f"{source}: {at(k)}, column {_label(wanted[j])}: value is not finite ({cols[k, j]})")
    big = np.abs(cols[:, 1:]) > MAX_VALUE
    if big.any():
        k, j = np.argwhere(big)[0]
        raise DataError(f"{source}: {at(k)}, column {_label(wanted[j + 1])}: {cols[k, j + 1]:.3g} is beyond {MAX_VALUE:.0e}, where the observer overflows")
    t = cols[:, 0]
    dt = np.diff(t)
    if len(t) >= 2 and not np.all(dt > 0):
        k = int(np.argmax(~(dt > 0)))
        what = "repeats" if dt[k] == 0 else "decreases"
        raise DataError(f"{source}: {at(k + 1)}, column {_label(spec.time)}: time {what} (t = {t[k + 1]:.12g} after {t[k]:.12g})" + _transposed_hint(cols))
    m = len(spec.inputs)
    said = time_units(spec, t, names[0] if names else None, units[0] if units else None)
    return Recording(t=t, u=cols[:, 1 : 1 + m], y=cols[:, 1 + m :], source=source, dropped=dropped, rows=rows,
                     names=tuple(names) if names is not None else None,
                     units=tuple(units) if units is not None and any(units) else None,
                     warnings=(f"{source}: {said}",) if said else (), row_kind=kind)


# a time column's name or unit that says it does not count seconds: ms, msec, millis, us, µs, ns ...
_NOT_SECONDS = re.compile(
    r"(?:^|[^a-z])(ms|msec|millis|millisec\w*|us|µs|μs|usec|microsec\w*|ns|nsec|nanosec\w*)(?:[^a-z]|$)", re.IGNORECASE)


def time_units(spec: DataSpec | None, t: np.ndarray | None, name: str | None = None, unit: str | None = None) -> str | None:
    """What says that the time column does not count seconds, or None: its name or unit
    (ms, msec, millis, us, µs, ns ...), or whole-number stamps a whole number >= 1 apart over
    100 samples or more (a millisecond or sample counter, most likely; not date-times, which
    are seconds since 1970: from 1e8, the year 1973, to 1e10, the year 2286). adaptid reads
    time in seconds, and a time 1000x too long makes every rate estimate 1000x too small.
    Nothing when data.scale converts the time column."""
    time = spec.time if spec is not None else None
    if spec is not None and spec.factor(time) != 1.0:
        return None
    col = name or (time if isinstance(time, str) else "time")
    key = col if re.fullmatch(r"[A-Za-z0-9_-]+", col) else '"' + col.replace('"', '\\"') + '"'
    for what, text in (("unit", unit), ("name", name)):
        hit = _NOT_SECONDS.search(text or "")
        if hit:
            word = hit.group(1).lower()
            scale = 1e-9 if word.startswith("n") else (1e-6 if word.startswith(("u", "µ", "μ", "mic")) else 1e-3)
            return f"the time column {brief(col)} is in {word} by its {what}, but adaptid reads time in seconds: set data.scale = {{ {key} = {scale:g} }}"
    if t is None or len(t) < 100 or 1e8 <= t[0] < 1e10:
        return None
    step = float(np.median(np.diff(t)))
    if step < 1 or not np.all(t == np.round(t)):
        return None
    return (f"the time column {brief(col)} steps by {step:g} in whole numbers ({len(t)} samples over {t[-1] - t[0]:g} s at "
            f"{1 / step:.3g} Hz); if it counts milliseconds, set data.scale = {{ {key} = 0.001 }}")


# -- CSV ------------------------------------------------------------------------------------


def _read_bytes(path: str | Path, kind: str) -> bytes:
    name = str(path)
    p = Path(path)
    if p.is_dir():
        raise DataError(f"{name}: is a directory, not a {kind} file")
    try:
        return read_limited(p, "data", DataError)
    except FileNotFoundError:
        raise DataError(f"{name}: no such file") from None
    except OSError as e:
        raise DataError(f"{name}: cannot read ({e.strerror})") from None


def read_csv(path: str | Path, spec: DataSpec) -> Recording:
    """A CSV file with a header row (lines starting with # and blank lines are skipped)."""
    name = str(path)
    raw = _read_bytes(path, "CSV")
    fast = _fast_csv(name, raw, spec)
    if fast is not None:
        return fast
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise DataError(f"{name}: not UTF-8 text (byte {e.start})") from None
    del raw
    first = next((ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")), "")
    reader = csv.reader(io.StringIO(text), delimiter=pick_delimiter(first, spec), strict=True)
    try:
        return _parse_csv(name, reader, spec)
    except csv.Error as e:
        raise DataError(f"{name}: line {reader.line_num}: malformed CSV ({e})") from None


def _fast_csv(name: str, raw: bytes, spec: DataSpec) -> Recording | None:
    """pyarrow's CSV parser for a plain, well-formed file: ASCII, no quotes, comments or
    underscores, the same number of fields on every line, finite numbers in range, no
    missing cells. None for anything else: the careful parser then names the problem. It
    reads the file's bytes where they lie (no decoded or copied text of the whole file)."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    start = 3 if raw.startswith(b"\xef\xbb\xbf") else 0  # a UTF-8 byte order mark
    if spec.missing != "error" or not len(raw) > start or np.frombuffer(raw, dtype=np.uint8, offset=start).max() >= 128:
        return None
    head_end = start
    while head_end < len(raw) and raw[head_end] in b"\r\n \t":  # blank lines before the header
        head_end += 1
    nl = raw.find(b"\n", head_end)
    if nl < 0:
        return None
    if any(raw.find(c, nl + 1) >= 0 for c in (b'"', b"#", b"_", b"\n\n", b"\n\r\n")) or any(c in raw[head_end:nl] for c in (b'"', b"#")):
        return None  # (a blank line among the data: pyarrow would skip it, and the line numbers with it)
    line = raw[head_end:nl].decode("ascii")
    sep = pick_delimiter(line, spec)
    header = [c.strip() for c in line.split(sep)]
    try:
        cols = column_indices(header, spec, name)
    except DataError:
        return None
    units = None
    first_line = raw.count(b"\n", 0, head_end) + 2  # the line of the first data row (after the header)
    nl2 = raw.find(b"\n", nl + 1)
    if nl2 > nl:  # a units row under the header: its cells are words, not numbers
        second = [c.strip() for c in raw[nl + 1 : nl2].decode("ascii").split(sep)]
        if len(second) == len(header) and _is_units_row([second[c] for c in cols]):
            units, nl, first_line = [_unit(second[c]) for c in cols], nl2, first_line + 1
    names = [f"c{i}" for i in range(len(header))]
    try:
        table = pacsv.read_csv(
            pa.BufferReader(pa.py_buffer(raw)[nl + 1 :]),
            read_options=pacsv.ReadOptions(column_names=names),
            parse_options=pacsv.ParseOptions(delimiter=sep),
            convert_options=pacsv.ConvertOptions(
                include_columns=[names[c] for c in cols], column_types={names[c]: pa.float64() for c in cols}
            ),
        )
    except (pa.ArrowException, ValueError):
        return None
    if table.num_rows == 0 or any(table.column(i).null_count for i in range(table.num_columns)):
        return None
    arr = np.column_stack([table.column(names[c]).to_numpy() for c in cols])
    if not np.all(np.isfinite(arr)) or np.any(np.abs(arr[:, 1:] * scale_factors(spec)[1:]) > MAX_VALUE):
        return None
    return _recording(name, spec, arr, [header[c] for c in cols], units, first_line + np.arange(len(arr)))


def pick_delimiter(line: str, spec: DataSpec) -> str:
    """The delimiter of a CSV file from its header ``line``: data.delimiter when given; for
    "auto", the first of , ; tab | whose fields hold the columns of [data], else the one that
    splits the line into the most fields (then the header's message lists them as they are)."""
    if spec.delimiter != "auto":
        return spec.delimiter
    split = {d: [c.strip().strip('"') for c in line.split(d)] for d in DELIMITERS}
    for d, fields in split.items():
        try:
            column_indices(fields, spec, "")
        except DataError:
            continue
        return d
    return max(DELIMITERS, key=lambda d: len(split[d]))  # the first of the most fields on a tie


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _is_units_row(cells: list[str]) -> bool:
    """The row under the header holds units when none of the columns of [data] holds a number
    (or a date-time, or a missing-value mark) there, and at least one holds a word: "s", "[N]", "m/s"."""
    words = [c for c in cells if c]
    return bool(words) and not any(_is_number(c) or c.lower() in MISSING or _date_seconds(c) is not None for c in cells)


def _unit(cell: str) -> str:
    """A units cell without its brackets: "[m/s]" and "(m/s)" are "m/s"."""
    cell = cell.strip()
    if len(cell) >= 2 and (cell[0], cell[-1]) in (("[", "]"), ("(", ")"), ("{", "}")):
        cell = cell[1:-1].strip()
    return cell


def _date_seconds(cell: str) -> float | None:
    """An ISO 8601 date-time ("2026-03-01T12:00:00.25", "... Z", "+01:00") as seconds since
    1970-01-01 UTC, as a DataFrame's or a Parquet file's time stamps are read; one without a
    zone is taken as UTC. None when the cell is not one."""
    if len(cell) < 10 or not cell[:4].isdigit() or cell[4] != "-":
        return None
    try:
        when = datetime.fromisoformat(cell)
    except ValueError:
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=timezone.utc)
    return when.timestamp()


MISSING = ("", "nan", "na", "n/a", "null", "none")  # cells read as missing with data.missing = "drop"


def _skip(row: list[str]) -> bool:
    return not row or not any(c.strip() for c in row) or row[0].lstrip().startswith("#")


def _parse_csv(name: str, reader, spec: DataSpec) -> Recording:
    header = None
    line = 0
    for row in reader:
        line = reader.line_num
        if not _skip(row):
            header = [c.strip() for c in row]
            break
    if header is None:
        raise DataError(f"{name}: empty file (no header row)")
    cols = column_indices(header, spec, f"{name}: line {line}")
    wanted = _wanted(spec)
    drop = spec.missing == "drop"
    rows: list[list[float]] = []
    lines: list[int] = []  # the file's line of each row
    units = None
    dated = False
    for row in reader:
        ln = reader.line_num
        if _skip(row):
            continue
        if len(row) != len(header):
            raise DataError(f"{name}: line {ln}: {len(row)} fields, the header has {len(header)}")
        if not rows and units is None and _is_units_row([row[c].strip() for c in cols]):
            units = [_unit(row[c]) for c in cols]  # the units row under the header
            continue
        vals = []
        for c, w in zip(cols, wanted):
            cell = row[c].strip()
            if drop and cell.lower() in MISSING:
                vals.append(math.nan)
                continue
            try:
                if "_" in cell or not cell.isascii():
                    raise ValueError  # float() would take 1_0 and non-ASCII digits; the stream does not
                v = float(cell)
            except ValueError:
                when = _date_seconds(cell) if w == spec.time and (dated or not rows) else None
                if when is not None:
                    dated = True
                    vals.append(when)
                    continue
                hint = " (an empty cell; data.missing = \"drop\" leaves such rows out)" if not cell else ""
                raise DataError(f"{name}: line {ln}, column {_label(w)}: not a number: {brief(cell)}{hint}") from None
            if not math.isfinite(v):
                raise DataError(f"{name}: line {ln}, column {_label(w)}: value is not finite: {brief(cell)}")
            if abs(v * spec.factor(w)) > MAX_VALUE and w != spec.time:
                raise DataError(f"{name}: line {ln}, column {_label(w)}: {cut(cell)} is beyond {MAX_VALUE:.0e}, where the observer overflows")
            vals.append(v)
        rows.append(vals)
        lines.append(ln)
    if not rows:
        raise DataError(f"{name}: no data rows after the header" + (" and its units row" if units else ""))
    return _recording(name, spec, np.array(rows), [header[c] for c in cols], units, np.array(lines))


# -- Parquet --------------------------------------------------------------------------------


def read_parquet(path: str | Path, spec: DataSpec) -> Recording:
    """A Parquet file (pyarrow): numeric columns; a timestamp time column becomes seconds."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    name = str(path)
    _read_bytes(path, "Parquet")  # the same messages for a missing file or a directory
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as e:
        raise DataError(f"{name}: not a readable Parquet file ({str(e).splitlines()[0]})") from None
    header = [str(c) for c in table.column_names]
    idx = column_indices(header, spec, name)
    if spec.missing != "drop":  # the first missing value in row order, whichever column holds it
        first = [(int(np.argmax(np.asarray(table.column(i).is_null().to_numpy(zero_copy_only=False)))), j)
                 for j, i in enumerate(idx) if table.column(i).null_count]
        if first:
            k, j = min(first)
            raise DataError(f"{name}: column {_label(_wanted(spec)[j])}, data row {k + 1}: missing value (null; data.missing = \"drop\" leaves such rows out)")
    out = np.empty((table.num_rows, len(idx)))
    for j, (i, w) in enumerate(zip(idx, _wanted(spec))):
        col = table.column(i)
        numeric = pa.types.is_floating(col.type) or pa.types.is_integer(col.type) or pa.types.is_decimal(col.type)
        if not (numeric or pa.types.is_timestamp(col.type)):
            raise DataError(f"{name}: column {_label(w)} holds {col.type}, not numbers")
        try:
            if col.null_count and numeric:  # only with data.missing = "drop": nulls were refused above
                col = col.cast(pa.float64(), safe=False).fill_null(float("nan"))
            typ = col.type
            if pa.types.is_timestamp(typ):
                # seconds since 1970-01-01 UTC; int64 nanoseconds do not fit a double exactly, so
                # the cast to float may round (by less than a microsecond today)
                ns = col.cast(pa.timestamp("ns")).cast(pa.int64()).cast(pa.float64(), safe=False).fill_null(float("nan"))
                out[:, j] = ns.to_numpy(zero_copy_only=False) / 1e9
            else:
                # integers beyond 2**53 (a uint64 up to 2**64 - 1) round to the nearest double, as
                # the same digits in a CSV file do; the checks of _recording then apply to them
                out[:, j] = col.cast(pa.float64(), safe=False).to_numpy(zero_copy_only=False)
        except pa.ArrowException as e:
            if pa.types.is_timestamp(col.type):
                raise DataError(f"{name}: column {_label(w)} ({col.type}): a time stamp outside the years 1677-2262, which nanoseconds since 1970 cover") from None
            raise DataError(f"{name}: column {_label(w)} ({col.type}): cannot be read as numbers ({brief(str(e).splitlines()[0] if str(e) else type(e).__name__)})") from None
    return _recording(name, spec, out, [header[i] for i in idx])


# -- MATLAB ---------------------------------------------------------------------------------


_LOADMAT = """
import sys, numpy as np, scipy.io
try:
    mat = scipy.io.loadmat(sys.argv[1])
except NotImplementedError:
    sys.exit(5)
except Exception as e:  # ValueError, TypeError, MatReadError for damaged files
    sys.stderr.write(str(e).splitlines()[0] if str(e) else type(e).__name__)
    sys.exit(6)
out = {}
for k, v in mat.items():
    if k.startswith("__"):
        continue
    a = np.asarray(v)
    out[k] = a if a.dtype.kind in "biuf" else np.array(["not numbers: " + a.dtype.name])
np.savez(sys.argv[2], **out)
"""


def _loadmat_apart(path: str | Path, name: str) -> dict:
    """scipy.io.loadmat in a child process, its numeric variables back through an .npz: scipy's
    MATLAB reader is not hardened against damaged files, and some crash the process that reads
    them (a segmentation fault), which must not take the fit with it."""
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory(prefix="adaptid-mat-") as d:
        npz = Path(d) / "m.npz"
        try:
            r = subprocess.run([sys.executable, "-c", _LOADMAT, str(path), str(npz)], capture_output=True, text=True)
        except OSError as e:
            raise DataError(f"{name}: cannot read ({e.strerror})") from None
        if r.returncode == 5:
            raise DataError(f"{name}: a MATLAB v7.3 (HDF5) file; save it with save(..., '-v7') or export CSV")
        if r.returncode == 6:
            raise DataError(f"{name}: not a readable MATLAB .mat file ({r.stderr.strip()[:200]})")
        if r.returncode != 0 or not npz.exists():
            why = f"the reader crashed on it, signal {-r.returncode}" if r.returncode < 0 else f"the reader failed, status {r.returncode}"
            raise DataError(f"{name}: not a readable MATLAB .mat file ({why})")
        with np.load(npz, allow_pickle=False) as z:
            out = {}
            for k in z.files:
                a = z[k]
                out[k] = np.array(a, dtype=object) if a.dtype.kind == "U" else a
            return out


def read_mat(path: str | Path, spec: DataSpec) -> Recording:
    """A MATLAB v5 .mat file (scipy.io.loadmat): with data.variable, columns are 0-based
    indices into that matrix (one row per sample), or into the file's only numeric matrix
    when it has no variable of that name (a validation run saved under another name; the
    source says so); without it, each column names a vector."""
    name = str(path)
    _read_bytes(path, ".mat")
    mat = _loadmat_apart(path, name)
    variables = sorted(k for k in mat if not k.startswith("__"))
    if spec.variable is not None:
        var = spec.variable
        if var not in mat:
            # another file of the same kind (a validation run) whose one matrix is named otherwise
            matrices = [k for k in variables if np.ndim(mat[k]) == 2 and min(np.shape(mat[k])) > 1 and np.asarray(mat[k]).dtype.kind in "iuf"]
            if len(matrices) != 1:
                raise DataError(f"{name}: no variable {brief(var)} (there are: {cut(', '.join(variables), 200)})")
            var = matrices[0]
        arr = _numeric(mat[var], f"{name}: variable {brief(var)}")
        if arr.ndim != 2:
            raise DataError(f"{name}: variable {brief(var)} must be a matrix (one row per sample), got shape {arr.shape}")
        named = [c for c in _wanted(spec) if not isinstance(c, int)]
        if named:
            raise DataError(f"{name}: with data.variable, columns are 0-based indices into it; got the name {brief(named[0])}")
        idx = column_indices([str(i) for i in range(arr.shape[1])], spec, f"{name}: variable {brief(var)}")
        label = var if var == spec.variable else f"{var}, its only matrix: data.variable {brief(spec.variable)} is not in it"
        return _recording(f"{name} ({label})", spec, arr[:, idx], [f"{var}[:, {i}]" for i in idx])
    cols = []
    for w in _wanted(spec):
        if isinstance(w, int):
            raise DataError(f"{name}: column {w} is an index; give data.variable (the matrix it indexes) or name a vector")
        if w not in mat:
            raise DataError(f"{name}: no variable {brief(w)} (there are: {cut(', '.join(variables), 200)})")
        v = _numeric(mat[w], f"{name}: variable {brief(w)}")
        if v.ndim > 2 or (v.ndim == 2 and min(v.shape) != 1):
            raise DataError(f"{name}: variable {brief(w)} must be a vector, got shape {v.shape}")
        cols.append(v.ravel())
    lengths = {len(c) for c in cols}
    if len(lengths) > 1:
        raise DataError(f"{name}: the vectors have different lengths ({', '.join(f'{w}: {len(c)}' for w, c in zip(_wanted(spec), cols))})")
    return _recording(name, spec, np.column_stack(cols), [str(w) for w in _wanted(spec)])


def _number_or_nan(x: Any) -> float:
    if x is None or type(x).__name__ in ("NAType", "NaTType"):
        return math.nan
    if isinstance(x, (bool, np.bool_, str, bytes)):
        raise TypeError
    return float(x)


def _numeric(v: Any, where: str) -> np.ndarray:
    """Real numbers as float; date-times (numpy, pandas, timezone-aware too) as seconds."""
    if hasattr(v, "dt") and hasattr(v.dt, "tz") and v.dt.tz is not None:  # a timezone-aware pandas column
        v = v.dt.tz_convert("UTC").dt.tz_localize(None)
    elif getattr(v, "tz", None) is not None and hasattr(v, "tz_convert"):  # a timezone-aware pandas index
        v = v.tz_convert("UTC").tz_localize(None)
    if hasattr(v, "to_numpy"):
        v = v.to_numpy()
    arr = np.asarray(v)
    if arr.dtype.kind in "Mm":  # date-times: seconds since 1970 UTC; durations: seconds
        ns = arr.astype("datetime64[ns]" if arr.dtype.kind == "M" else "timedelta64[ns]")
        out = ns.astype(np.int64) / 1e9
        out[np.isnat(ns)] = np.nan
        return out
    if arr.dtype.kind == "O":  # pandas nullable columns: numbers and NA
        try:
            return np.array([_number_or_nan(x) for x in arr.ravel()]).reshape(arr.shape)
        except (TypeError, ValueError):
            pass
    if arr.dtype.kind not in "iuf":
        what = {"b": "true/false values", "U": "text", "S": "bytes", "V": "a struct", "O": "objects (a cell array, struct or text?)", "c": "complex numbers"}
        raise DataError(f"{where} holds {what.get(arr.dtype.kind, str(arr.dtype))}, not real numbers")
    return arr.astype(float)


# -- in memory ------------------------------------------------------------------------------


def from_table(data: Any, spec: DataSpec, source: str = "<table>") -> Recording:
    """A recording from a pandas DataFrame, a mapping of column name -> array, or a 2-D
    NumPy array (columns by index)."""
    if isinstance(data, np.ndarray) or (isinstance(data, list) and data and isinstance(data[0], list)):
        arr = np.asarray(data)
        if arr.ndim != 2:
            raise DataError(f"{source}: an array recording must be 2-D (one row per sample), got shape {arr.shape}")
        named = [c for c in _wanted(spec) if not isinstance(c, int)]
        if named:
            raise DataError(f"{source}: columns of an array are 0-based indices; got the name {brief(named[0])}")
        idx = column_indices([str(i) for i in range(arr.shape[1])], spec, source)
        return _recording(source, spec, _numeric(arr[:, idx], source))
    if hasattr(data, "column_names") and hasattr(data, "to_pydict"):  # a pyarrow Table
        data = {k: data.column(k).to_numpy(zero_copy_only=False) for k in data.column_names}
    if hasattr(data, "columns") and hasattr(data, "__getitem__"):  # a DataFrame
        index = getattr(data, "index", None)
        if _index_is_time(data, spec):  # its index as the time column
            data = data.reset_index(names=spec.time)
        header = [str(c) for c in data.columns]
        try:
            idx = column_indices(header, spec, source)
        except DataError as e:
            if index is not None and spec.time not in header and isinstance(spec.time, str):
                raise DataError(f"{e} (the DataFrame's index is used as time when it is named {brief(spec.time)}, or holds date-times)") from None
            raise
        keys = list(data.columns)
        cols = [_numeric(data[keys[i]], f"{source}: column {brief(header[i])}") for i in idx]
        return _recording(source, spec, np.column_stack(cols), [header[i] for i in idx])
    if isinstance(data, Mapping):
        header = [str(k) for k in data]
        idx = column_indices(header, spec, source)
        vals = list(data.values())
        cols = [_numeric(np.ravel(vals[i]), f"{source}: column {brief(header[i])}") for i in idx]
        if len({len(c) for c in cols}) > 1:
            raise DataError(f"{source}: the columns have different lengths")
        return _recording(source, spec, np.column_stack(cols), [header[i] for i in idx])
    raise DataError(f"{source}: a recording must be a DataFrame, a pyarrow Table, a mapping of columns or a 2-D array, got {type(data).__name__}")


def _index_is_time(df: Any, spec: DataSpec) -> bool:
    """A DataFrame's index serves as its time column when the time column is not among its
    columns and the index is named so, or holds date-times or durations."""
    index = getattr(df, "index", None)
    if index is None or not isinstance(spec.time, str) or spec.time in [str(c) for c in df.columns] or not hasattr(df, "reset_index"):
        return False
    name = getattr(index, "name", None)
    kind = getattr(getattr(index, "dtype", None), "kind", "")
    return (name is not None and str(name) == spec.time) or kind in ("M", "m")  # (a time zone's dtype is kind "M" too)


# -- segments, validation, trends ------------------------------------------------------------


def _part(rec: Recording, mask: np.ndarray, label: str) -> Recording:
    k = int(mask.sum())
    if k < 2:
        raise DataError(
            f"{rec.source}: {label} holds {k} sample{'s' if k != 1 else ''} (at least 2 are needed; "
            f"the record runs from t = {rec.t[0]:.12g} to {rec.t[-1]:.12g} s)"
        )
    rows = (rec.rows if rec.rows is not None else np.arange(1, rec.samples + 1))[mask]
    # every other field (names, units, warnings, row_kind) as the record's; its dropped rows counted there
    return replace(rec, t=rec.t[mask], u=rec.u[mask], y=rec.y[mask], source=f"{rec.source} {label}", rows=rows, dropped=0)


def detrend(rec: Recording, how: str) -> Recording:
    """u and y with their mean ("mean") or least-squares line ("linear") removed; "none": rec."""
    if how == "none":
        return rec
    if how == "mean":
        return replace(rec, u=rec.u - rec.u.mean(axis=0), y=rec.y - rec.y.mean(axis=0))
    if how != "linear":
        raise DataError(f"data.detrend must be 'none', 'mean' or 'linear', got {brief(how)}")
    tc = rec.t - rec.t.mean()
    X = np.column_stack([np.ones_like(tc), tc])

    def line_off(v: np.ndarray) -> np.ndarray:
        coef, *_ = np.linalg.lstsq(X, v, rcond=None)
        return v - X @ coef

    return replace(rec, u=line_off(rec.u), y=line_off(rec.y))


def split(rec: Recording, spec: DataSpec, path: str | None = None) -> tuple[list[Recording], Recording | None]:
    """The estimation segments and the validation part of a recording (DataSpec), the
    segments those of its file ``path`` when data.segments is a table of files (by default
    the recording's source).

    Ranges are half open, [start, end): [[0, 20], [20, 40]] share no sample.
    Without data.segments the estimation data are the samples outside the validation
    range: one segment, or two when the validation range lies inside the record. Each
    part is detrended on its own (data.detrend)."""
    t = rec.t
    val = None
    outside = np.ones(len(t), dtype=bool)
    if spec.validation is not None:
        a, b = spec.validation
        inside = (t >= a) & (t < b)
        val = _part(rec, inside, f"validation [{a:.12g}, {b:.12g}) s")
        outside = ~inside
    ranges = spec.segments_of(rec.source if path is None else str(path))
    if ranges:
        segs = []
        for i, (a, b) in enumerate(ranges):
            m = (t >= a) & (t < b)
            if spec.validation is not None and (m & ~outside).any():
                raise DataError(f"{rec.source}: data.segments[{i}] [{a:.12g}, {b:.12g}) overlaps the validation range")
            segs.append(_part(rec, m, f"segment {i + 1} [{a:.12g}, {b:.12g}) s"))
    elif spec.validation is None:
        segs = [rec]
    else:
        runs = np.flatnonzero(np.diff(np.r_[0, outside.astype(int), 0]))
        segs = []
        for a, b in zip(runs[::2], runs[1::2]):
            m = np.zeros(len(t), dtype=bool)
            m[a:b] = True
            if b - a >= 2:
                segs.append(_part(rec, m, f"segment {len(segs) + 1} [{t[a]:.12g}, {t[b - 1]:.12g}] s"))
        if not segs:
            raise DataError(f"{rec.source}: the validation range leaves no estimation data (at least 2 samples outside it)")
    segs = [detrend(s, spec.detrend) for s in segs]
    return segs, None if val is None else detrend(val, spec.detrend)
