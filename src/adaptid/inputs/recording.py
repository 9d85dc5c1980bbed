"""Recordings: one container with one axis convention, and CSV output (readers.py reads them).

A :class:`Recording` holds N samples: times t (N,), inputs u (N, m) and the
measured first p states y (N, p); axis 0 is time. It is checked when it is
made, with messages that name the problem and the sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataError

GAP_FACTOR = 20.0  # a sample interval this many times the median is a gap in the record


def gap_parts(t: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) sample ranges of the parts of t between its gaps (intervals above
    GAP_FACTOR times the median); one part when there is none."""
    t = np.asarray(t, dtype=float)
    if len(t) < 3:
        return [(0, len(t))]
    dt = np.diff(t)
    cuts = (np.flatnonzero(dt > GAP_FACTOR * float(np.median(dt))) + 1).tolist()
    edges = [0] + cuts + [len(t)]
    return list(zip(edges[:-1], edges[1:]))

MAX_VALUE = 1e150  # |u|, |y| beyond this overflow in the observer's products (squares near 1e300)


@dataclass(frozen=True, eq=False)
class Recording:
    """Samples of u and y at times t (axis 0 is time).

    Attributes
    ----------
    source
        where the samples came from (a file name, "simulation" ...)
    dropped
        rows the reader left out for missing values (data.missing = "drop")
    rows
        (N,) the data row of the file of each sample (1-based), when not 1..N
    names
        the file's names of the time, input and output columns
    units
        their units, from a CSV file's units row under the header ("" where none)
    warnings
        what the reader found suspicious (a time column in milliseconds, say)
    row_kind
        what ``rows`` counts, as messages name it: "line" (of a CSV file, the header and comments
        counted) or "data row"
    """

    t: np.ndarray  # (N,)
    u: np.ndarray  # (N, m)
    y: np.ndarray  # (N, p)
    source: str = "<arrays>"
    dropped: int = 0
    rows: np.ndarray | None = None
    names: tuple[str, ...] | None = None
    units: tuple[str, ...] | None = None
    warnings: tuple[str, ...] = ()
    row_kind: str = "data row"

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
            raise DataError(f"{src}: time {what} at sample {k + 2} (t = {t[k + 1]:.12g} after {t[k]:.12g})")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "y", y)

    def row(self, k: int) -> int:
        """The data row (1-based) of the file that sample k (0-based) came from, or its line (row_kind)."""
        return int(self.rows[k]) if self.rows is not None else k + 1

    def where(self, k: int) -> str:
        """Sample k (0-based) as every message names it: "line 17" of a CSV file, else "data row 3"."""
        return f"{self.row_kind} {self.row(k)}"

    @property
    def samples(self) -> int:
        """The number of samples N."""
        return len(self.t)

    @property
    def duration(self) -> float:
        """t[-1] - t[0] (s)."""
        return float(self.t[-1] - self.t[0])


CSV_CHUNK = 1 << 16  # rows formatted at a time by write_csv: its memory does not grow with the record


def write_csv(path: str | Path, header: list[str], columns, integers: dict[int, np.ndarray] | None = None) -> None:
    """Write columns with a header row; every number in its shortest form that reads back
    exactly (pyarrow's CSV writer: some three times numpy.savetxt's speed). ``columns``: a 2-D
    array, or a list of 2-D blocks of the same rows side by side (never joined into one
    array: a fit's trajectories would double the memory at the end of a long fit). Written
    CSV_CHUNK rows at a time. ``integers``: columns (by position) written as the given whole
    numbers instead (seeds: exact beyond 2^53)."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    blocks = [columns] if isinstance(columns, np.ndarray) else list(columns)
    blocks = [np.asarray(b) for b in blocks]
    blocks = [b[:, None] if b.ndim == 1 else b for b in blocks]
    rows = {len(b) for b in blocks}
    width = sum(b.shape[1] for b in blocks if b.ndim == 2)
    if any(b.ndim != 2 for b in blocks) or len(rows) > 1 or width != len(header):
        raise ValueError(f"write_csv: {len(header)} names for blocks of shapes {[b.shape for b in blocks]}")
    where = [(b, j) for b in blocks for j in range(b.shape[1])]  # column i is where[i]
    n = rows.pop() if rows else 0
    integers = {i: np.asarray(v, dtype=np.int64) for i, v in (integers or {}).items()}
    options = pacsv.WriteOptions(include_header=False)
    with open(path, "wb") as f:
        f.write((",".join(header) + "\n").encode("utf-8"))
        for a in range(0, n, CSV_CHUNK):
            z = slice(a, a + CSV_CHUNK)
            table = pa.table({f"c{i}": (integers[i][z] if i in integers else np.ascontiguousarray(b[z, j], dtype=float)) for i, (b, j) in enumerate(where)})
            pacsv.write_csv(table, f, options)
