"""Recordings: one container with one axis convention, and CSV input/output.

A :class:`Recording` holds N samples: times t (N,), inputs u (N, m) and the
measured first p states y (N, p); axis 0 is time. It is checked when it is
made, with messages that name the problem and the sample.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import DataSpec
from .errors import DataError

MAX_VALUE = 1e150  # |u|, |y| beyond this overflow in the observer's products (squares near 1e300)


@dataclass(frozen=True, eq=False)
class Recording:
    """Samples of u and y at times t (axis 0 is time)."""

    t: np.ndarray  # (N,)
    u: np.ndarray  # (N, m)
    y: np.ndarray  # (N, p)
    source: str = "<arrays>"

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=float)
        u = np.asarray(self.u, dtype=float)
        y = np.asarray(self.y, dtype=float)
        if u.ndim == 1:
            u = u[:, None]
        if y.ndim == 1:
            y = y[:, None]
        src = self.source
        if t.ndim != 1:
            raise DataError(f"{src}: times must be one-dimensional, got shape {t.shape}")
        if len(t) < 2:
            raise DataError(f"{src}: a recording needs at least 2 samples, got {len(t)}")
        for name, arr in (("u", u), ("y", y)):
            if arr.ndim != 2 or arr.shape[0] != len(t):
                raise DataError(f"{src}: {name} must have one row per sample ({len(t)}), got shape {arr.shape}")
        for name, arr in (("time", t[:, None]), ("u", u), ("y", y)):
            bad = ~np.isfinite(arr)
            if bad.any():
                k, j = np.argwhere(bad)[0]
                raise DataError(f"{src}: {name} is not finite at sample {k + 1} (column {j + 1}): {arr[k, j]}")
            big = np.abs(arr) > MAX_VALUE
            if name != "time" and big.any():
                k, j = np.argwhere(big)[0]
                raise DataError(
                    f"{src}: {name} at sample {k + 1} (column {j + 1}) is {arr[k, j]:.3g}: beyond {MAX_VALUE:.0e} "
                    "the observer's products overflow (rescale the data)"
                )
        dt = np.diff(t)
        if not np.all(dt > 0):
            k = int(np.argmax(~(dt > 0)))
            what = "repeats" if dt[k] == 0 else "decreases"
            raise DataError(f"{src}: time {what} at sample {k + 2} (t = {t[k + 1]:g} after {t[k]:g})")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "y", y)

    @property
    def samples(self) -> int:
        return len(self.t)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


def read_csv(path: str | Path, spec: DataSpec) -> Recording:
    """Read a CSV file with a header row; columns chosen by name (spec)."""
    name = str(path)
    p = Path(path)
    if p.is_dir():
        raise DataError(f"{name}: is a directory, not a CSV file")
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{name}: no such file") from None
    except OSError as e:
        raise DataError(f"{name}: cannot read ({e.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise DataError(f"{name}: not UTF-8 text (byte {e.start})") from None
    reader = csv.reader(io.StringIO(text), strict=True)
    try:
        return _parse_csv(name, reader, spec)
    except csv.Error as e:
        raise DataError(f"{name}: line {reader.line_num}: malformed CSV ({e})") from None


def _parse_csv(name: str, reader, spec: DataSpec) -> Recording:
    header = None
    line = 0
    for row in reader:
        line = reader.line_num
        if not row or not any(c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        header = [c.strip() for c in row]
        break
    if header is None:
        raise DataError(f"{name}: empty file (no header row)")
    wanted = (spec.time,) + spec.inputs + spec.outputs
    missing = [c for c in wanted if c not in header]
    if missing:
        raise DataError(
            f"{name}: line {line}: missing column {missing[0]!r} (the header has: {', '.join(header)})"
        )
    dups = sorted({c for c in header if header.count(c) > 1 and c in wanted})
    if dups:
        raise DataError(f"{name}: line {line}: column {dups[0]!r} appears more than once in the header")
    cols = [header.index(c) for c in wanted]
    rows: list[list[float]] = []
    for row in reader:
        ln = reader.line_num
        if not row or not any(c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        if len(row) != len(header):
            raise DataError(f"{name}: line {ln}: {len(row)} fields, the header has {len(header)}")
        vals = []
        for c, w in zip(cols, wanted):
            cell = row[c].strip()
            try:
                if "_" in cell or not cell.isascii():
                    raise ValueError  # float() would take 1_0 and non-ASCII digits; the stream does not
                v = float(cell)
            except ValueError:
                raise DataError(f"{name}: line {ln}, column {w!r}: not a number: {cell!r}") from None
            if not math.isfinite(v):
                raise DataError(f"{name}: line {ln}, column {w!r}: value is not finite: {cell!r}")
            if abs(v) > MAX_VALUE and w != spec.time:
                raise DataError(f"{name}: line {ln}, column {w!r}: {cell} is beyond {MAX_VALUE:.0e}, where the observer overflows")
            vals.append(v)
        rows.append(vals)
    if not rows:
        raise DataError(f"{name}: no data rows after the header")
    arr = np.array(rows)
    t = arr[:, 0]
    dt = np.diff(t)
    if len(t) >= 2 and not np.all(dt > 0):
        k = int(np.argmax(~(dt > 0)))
        what = "repeats" if dt[k] == 0 else "decreases"
        raise DataError(f"{name}: column {spec.time!r}: time {what} at data row {k + 2} (t = {t[k + 1]:g} after {t[k]:g})")
    m, p = len(spec.inputs), len(spec.outputs)
    return Recording(t=t, u=arr[:, 1 : 1 + m], y=arr[:, 1 + m : 1 + m + p], source=name)


def write_csv(path: str | Path, header: list[str], columns: np.ndarray) -> None:
    """Write a 2-D array with a header row (full precision)."""
    with open(path, "w", encoding="utf-8") as f:
        f.write(",".join(header) + "\n")
        np.savetxt(f, np.asarray(columns, dtype=float), delimiter=",", fmt="%.17g")
