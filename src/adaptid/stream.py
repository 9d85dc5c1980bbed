"""Streaming from a pipe: ``adaptid stream CONFIG`` reads CSV samples from
standard input and writes the estimates to standard output.

The first line is the header (the column names of [data]); every further
line is one sample. A line that cannot be used (wrong number of fields, a
cell that is not a number, a value that is not finite, a time that does not
increase) is reported on standard error with its line number and skipped; the
stream goes on. Lines are read and checked in blocks and each block runs
through the compiled core in one call, so the per-line cost stays small;
lines are processed as soon as they arrive (whatever a read of the pipe
returns), so a slow logger's samples come out without waiting for a block.

A gap between samples longer than the integrator's stable step (RK4:
2.78 / the observer's fastest mode) is not integrated across: the estimates
are held and the observer goes on from the sample after the gap (reported on
standard error).

Output: a header ``t,x_hat1..,<unknowns>`` then one line every ``every``
accepted samples with the current t, x^ and the unknown entries (12
significant digits).
"""

from __future__ import annotations

import io
import os
import warnings
from dataclasses import dataclass
from typing import BinaryIO, TextIO

import numpy as np

from .config import Config
from .errors import DataError
from .fit import longest_stable_step, make_observer


@dataclass
class StreamStats:
    lines: int = 0  # data lines read
    accepted: int = 0
    skipped: int = 0
    written: int = 0


class Stream:
    """Feeds CSV lines to a streaming observer, block by block."""

    def __init__(self, config: Config, out: TextIO, err: TextIO, every: int = 1) -> None:
        if config.data is None:
            raise DataError("the configuration has no [data] table (time, inputs, outputs column names)")
        if every < 1:
            raise DataError(f"--every must be >= 1, got {every}")
        self.config = config
        self.obs = make_observer(config)
        self.h_max = longest_stable_step(self.obs.spec)
        self.out, self.err = out, err
        self.every = every
        self.stats = StreamStats()
        self.cols: np.ndarray | None = None  # positions of time, inputs, outputs in a line
        self.nfields = 0
        self.last_t = -np.inf
        self._since = 0
        self._skipped: list[tuple[int, str]] = []
        self.gaps: list[tuple[int, float]] = []
        mdl = config.model
        self._m, self._p = mdl.m, mdl.p

    # -- header ---------------------------------------------------------------
    def header(self, line: bytes, lineno: int) -> None:
        spec = self.config.data
        names = [c.strip() for c in line.decode("utf-8", errors="replace").strip().split(",")]
        wanted = (spec.time,) + spec.inputs + spec.outputs
        missing = [w for w in wanted if w not in names]
        if missing:
            raise DataError(f"<stdin>: line {lineno}: the header lacks column {missing[0]!r} (it has: {', '.join(names)})")
        self.cols = np.array([names.index(w) for w in wanted])
        self.nfields = len(names)
        mdl = self.config.model
        params = [n.replace("[", "").replace("]", "").replace(",", "_") for n in mdl.parameter_names()]
        self.out.write(",".join(["t"] + [f"x_hat{i + 1}" for i in range(mdl.n)] + params) + "\n")

    def _skip(self, lineno: int, why: str) -> None:
        self.stats.skipped += 1
        self._skipped.append((lineno, why, "; skipped"))

    def _note(self, lineno: int, what: str) -> None:
        self._skipped.append((lineno, what, ""))

    def _report(self) -> None:
        """The skipped lines (and gaps) of a block, in line order, on standard error."""
        for lineno, why, tail in sorted(self._skipped):
            self.err.write(f"adaptid: <stdin> line {lineno}: {why}{tail}\n")
        self._skipped.clear()
        self.err.flush()

    # -- one block --------------------------------------------------------------
    def lines(self, lines: list[bytes], first_lineno: int) -> None:
        """Parse, check and run a block of data lines."""
        try:
            self._lines(lines, first_lineno)
        finally:
            self._report()

    def _lines(self, lines: list[bytes], first_lineno: int) -> None:
        self.stats.lines += len(lines)
        try:  # fast path: every line well formed (numpy's C parser)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "input contained no data" for a block of blank lines
                vals = np.loadtxt(io.BytesIO(b"\n".join(lines)), delimiter=",", ndmin=2, comments=None, dtype=float)
            if vals.shape != (len(lines), self.nfields):
                raise ValueError("lines were skipped")
        except ValueError:
            vals, good_rows, ok = self._parse_line_by_line(lines, first_lineno)
        else:
            good_rows = np.arange(len(lines))
            ok = np.ones(len(lines), dtype=bool)
        if len(good_rows) == 0:
            return
        self._accept(vals, good_rows, ok, first_lineno)

    def _parse_line_by_line(self, lines: list[bytes], first_lineno: int):
        """The slow path for a block with a bad line: find and report each."""
        good_rows: list[int] = []
        counts = [ln.count(b",") + 1 for ln in lines]
        for i, c in enumerate(counts):
            if c != self.nfields:
                if lines[i].strip() and not lines[i].lstrip().startswith(b"#"):
                    self._skip(first_lineno + i, f"{c} fields, the header has {self.nfields}")
            else:
                good_rows.append(i)
        if not good_rows:
            return np.empty((0, self.nfields)), np.array(good_rows, dtype=int), np.zeros(0, dtype=bool)
        rows = [lines[i] for i in good_rows]
        try:
            vals = np.array(b",".join(r.rstrip(b"\r\n") for r in rows).split(b","), dtype=float).reshape(len(rows), self.nfields)
            ok = np.ones(len(rows), dtype=bool)
        except ValueError:  # some cell is not a number: find which lines
            vals = np.empty((len(rows), self.nfields))
            ok = np.ones(len(rows), dtype=bool)
            for j, r in enumerate(rows):
                try:
                    vals[j] = np.array(r.rstrip(b"\r\n").split(b","), dtype=float)
                except ValueError:
                    ok[j] = False
                    bad = next((c for c in r.rstrip(b"\r\n").split(b",") if not _is_float(c)), b"")
                    self._skip(first_lineno + good_rows[j], f"not a number: {bad.decode('utf-8', 'replace').strip()!r}")
        return vals, np.array(good_rows, dtype=int), ok

    def _accept(self, vals: np.ndarray, good_rows: np.ndarray, ok: np.ndarray, first_lineno: int) -> None:
        """Check finiteness and increasing times, run the accepted samples, write the estimates."""
        sel = vals[:, self.cols]
        finite = np.all(np.isfinite(sel), axis=1)
        for j in np.nonzero(ok & ~finite)[0]:
            self._skip(first_lineno + good_rows[j], "a value is not finite")
        ok &= finite
        t = sel[:, 0]
        # a sample is accepted if its time exceeds every accepted time before it; rejected
        # ones never raise that maximum, so it is the running maximum of the valid times
        prev = np.maximum.accumulate(np.concatenate([[self.last_t], np.where(ok, t, -np.inf)]))[:-1]
        inc = t > prev
        for j in np.nonzero(ok & ~inc)[0]:
            self._skip(first_lineno + good_rows[j], f"time {t[j]:g} does not increase (after {prev[j]:g})")
        ok &= inc
        if not ok.any():
            return
        lines_ok = np.asarray(good_rows)[ok] + first_lineno
        sel = sel[ok]
        t = sel[:, 0]
        u = sel[:, 1 : 1 + self._m]
        y = sel[:, 1 + self._m : 1 + self._m + self._p]
        # a gap longer than the integrator's stable step is held across, not integrated
        h = np.diff(np.concatenate([[self.last_t], t]))
        gaps = np.nonzero(h > self.h_max)[0] if np.isfinite(self.last_t) else np.nonzero(h[1:] > self.h_max)[0] + 1
        xs = np.empty((len(t), self.config.model.n))
        ths = np.empty((len(t), self.config.model.q))
        start = 0
        for g in list(gaps) + [len(t)]:
            if g > start:
                xs[start:g], ths[start:g], _, _, _ = self.obs.feed(t[start:g], y[start:g], u[start:g])
            if g < len(t):
                gap = t[g] - (t[g - 1] if g > 0 else self.last_t)
                self.gaps.append((int(lines_ok[g]), float(gap)))
                self.obs.hold(t[g], y[g], u[g])
                xs[g] = self.obs.x_hat
                ths[g] = self.obs.theta
            start = g + 1
        for lineno, gap in self.gaps:
            self._note(lineno, f"a gap of {gap:g} s, longer than the stable step {self.h_max:.3g} s: the estimates are held across it")
        self.gaps.clear()
        self.last_t = float(t[-1])
        self.stats.accepted += len(t)
        # every-th accepted sample since the start
        idx = np.arange(len(t))
        pick = (self._since + idx + 1) % self.every == 0
        self._since = (self._since + len(t)) % self.every
        if pick.any():
            block = np.column_stack([t[pick], xs[pick], ths[pick]])
            fmt = ",".join(["%.12g"] * block.shape[1])
            self.out.write("\n".join([fmt % tuple(r) for r in block.tolist()]) + "\n")
            self.stats.written += int(pick.sum())
        self.out.flush()


def _is_float(b: bytes) -> bool:
    try:
        float(b)
        return True
    except ValueError:
        return False


def _chunks(inp: BinaryIO, size: int = 1 << 16):
    """Bytes as they arrive: os.read on a pipe returns what is there (at most
    size), so a slow producer's lines are processed as soon as they come."""
    try:
        fd = inp.fileno()
    except (AttributeError, OSError, ValueError):
        fd = None
    while True:
        data = os.read(fd, size) if fd is not None else inp.read(size)
        if not data:
            return
        yield data


def run_stream(
    config: Config,
    inp: BinaryIO,
    out: TextIO,
    err: TextIO,
    every: int = 1,
    resume: str | None = None,
    save: str | None = None,
) -> StreamStats:
    """Read ``inp`` to the end; returns the counts of lines, accepted, skipped and written.

    ``resume``: start from an observer state file; ``save``: write the state to
    this file when the stream ends, is interrupted or stops on a divergence.
    """
    s = Stream(config, out, err, every=every)
    if resume is not None:
        s.obs.load_state(resume)
        t0 = s.obs.get_state().t
        s.last_t = -np.inf if t0 is None else t0
    try:
        _read(s, inp)
    finally:
        if save is not None:
            s.obs.save_state(save)
    return s.stats


def _read(s: Stream, inp: BinaryIO) -> None:
    lineno = 0
    header_seen = False
    rest = b""
    for data in _chunks(inp):
        parts = (rest + data).split(b"\n")
        rest = parts.pop()  # an unfinished line waits for the next chunk
        if not header_seen:
            while parts and not header_seen:
                line = parts.pop(0)
                lineno += 1
                if line.strip() and not line.lstrip().startswith(b"#"):
                    s.header(line, lineno)
                    header_seen = True
        if parts:
            s.lines(parts, lineno + 1)
            lineno += len(parts)
    if rest.strip():
        lineno += 1
        if not header_seen:
            s.header(rest, lineno)
            header_seen = True
        else:
            s.lines([rest], lineno)
    if not header_seen:
        raise DataError("<stdin>: no header line (the column names of [data])")
