"""Streaming from a pipe: ``adaptid stream CONFIG`` reads CSV samples from
standard input and writes the estimates to standard output.

The first line is the header (the column names of [data], separated by the
delimiter of data.delimiter or, by default, the first of , ; tab | that finds
them); every further line is one sample. A line that cannot be used is reported on standard error
with its line number and skipped, and the stream goes on:

* a wrong number of fields, a cell that is not a number, a value that is not
  finite or beyond 1e150 (where the observer's products overflow);
* a time that does not increase;
* a time that jumps ahead of most of the LOOK_AHEAD lines after it (a corrupted
  time stamp: it is dropped instead of holding the stream at its time, and the
  lines after it go on; Stream._decide). Only a line whose time step is JUMP
  times the typical interval or more, or above the next line's, waits for its
  look-ahead; every other line runs as it arrives.

A stream that skipped more than MAX_SKIPPED of its lines ends with status 2.

A configuration that leaves choices to the data (only [model] and [data], say) gets its
observer from the first STARTUP_SAMPLES accepted samples (identify/startup.py): they are held,
the choices are made and printed on standard error, and then they run with the rest.
``--method rls|ukf`` (a baseline tracker, identify/trackers.py, in place of the observer) is
chosen the same way from the same window.

Lines are read and checked in blocks as they arrive (whatever one read of the
pipe returns, so a slow logger's samples come out at once) and each block runs
through the compiled core in one call.

A gap between samples longer than the integrator's stable step (RK4: 2.78 /
the observer's fastest mode) is not integrated across: the estimates are held
and the observer goes on from the sample after the gap (reported on standard
error). When the estimates diverge the stream writes the estimates up to the
sample before, reports the line and stops (DivergenceError).

Output: a header ``t,x_hat1..,<unknowns>`` then one line every ``every``
accepted samples with the current t, x^ and the unknown entries (12
significant digits); with ``--filtered`` also ``x_filtered1..``, the Kalman
filter's x_(k|k) of the observer's current model (identify/online.py). A :class:`StreamControl` lets a signal handler stop the
stream after a block whose estimates have all been written, so that a saved
state and the written output always agree.
"""

from __future__ import annotations

import io
import os
import warnings
from dataclasses import dataclass
from typing import BinaryIO, TextIO

import numpy as np

from ..inputs.config import Config
from ..inputs.recording import MAX_VALUE
from ..errors import ConfigError, DataError, DivergenceError
from ..identify.alarms import ChangeAlarm
from ..identify.auto import describe
from ..identify.configure import longest_stable_step, make_observer
from ..identify.startup import STARTUP_SAMPLES, Startup, as_saved, choose, from_saved, needs_startup, stream_problems
from ..identify.startup import from_fit as from_fit_choice
from ..identify.trackers import TRACKERS, choose_tracker, describe_tracker
from ..observer.observer import Observer
from ..inputs.readers import column_indices, pick_delimiter, scale_factors, time_units

BOM = b"\xef\xbb\xbf"
LOOK_AHEAD = 8  # lines after a time stamp that tell a corrupted one from a jump of the clock (Stream._decide)
JUMP = 20.0  # a time step this many times the typical sample interval is looked at before it runs
MAX_LINE = 1 << 20  # bytes of one line at most: a longer one (no newline in sight) is skipped, its bytes not kept
MAX_EVERY = 2**31 - 1  # --every at most (one estimate in 2^31 samples is none)
DIGITS = 12  # significant digits of the written estimates
DIGITS = 12  # significant digits of the written estimates
MAX_SKIPPED = 0.05  # a stream that skipped more than this share of its lines ends with status 2


@dataclass
class StreamControl:
    """Shared with a signal handler: ``stop`` asks the stream to end after the block in
    hand; ``idle`` is true while it waits for input (nothing half done: a handler may
    then raise KeyboardInterrupt)."""

    stop: bool = False
    idle: bool = False


@dataclass
class StreamStats:
    lines: int = 0  # data lines read
    accepted: int = 0
    skipped: int = 0
    written: int = 0
    already: int = 0  # lines at or before a resumed state's time, passed over quietly
    interrupted: bool = False


class Stream:
    """Feeds CSV lines to a streaming observer, block by block."""

    def __init__(self, config: Config, out: TextIO, err: TextIO, every: int = 1, filtered: bool = False,
                 from_fit: str | None = None, alarms: bool = False, method: str = "adaptive") -> None:
        if config.data is None:
            raise DataError("the configuration has no [data] table (time, inputs, outputs column names)")
        if not 1 <= every <= MAX_EVERY:
            raise DataError(f"--every must be between 1 and {MAX_EVERY}, got {str(every)[:24]}")
        if method not in ("adaptive",) + TRACKERS:
            raise ConfigError(f"--method must be one of adaptive, {', '.join(TRACKERS)}; got {method!r}")
        # --method rls or ukf: a baseline tracker (identify/trackers.py) in place of the observer,
        # chosen from the start-up window like an observer whose choices are left to the data
        self.method = method
        if method != "adaptive" and from_fit is not None:
            raise ConfigError(f"--from-fit starts a fit's observer; it does not apply to --method {method}")
        problems = stream_problems(config) if from_fit is None and method == "adaptive" else []
        if problems:
            raise ConfigError(f"{config.source}: a stream cannot run this configuration: " + "; ".join(problems))
        self.config = config
        # a configuration that leaves choices to the data: the observer is chosen from the
        # first STARTUP_SAMPLES samples (identify/startup.py), held until then
        self.startup: Startup | None = None
        self.obs = None  # the Observer, or a tracker (--method rls|ukf), once chosen
        self._picked: dict = {}  # what a tracker's start-up picked
        self.h_max = np.inf
        measurement_noise = None
        if from_fit is not None:  # the fit's observer, started at its estimates
            self.startup, measurement_noise = from_fit_choice(config, from_fit)
            self._set_observer(self.startup.observer)
            err.write(f"adaptid: stream: the observer of {self.startup.picked['from_fit']}, started at its estimates: "
                      + describe(self.startup.picked) + "\n")
        elif method == "adaptive" and not needs_startup(config):
            self._set_observer(make_observer(config))
        self.out, self.err = out, err
        self.every = every
        self.stats = StreamStats()
        self.cols: np.ndarray | None = None  # positions of time, inputs, outputs in a line
        self.nfields = 0
        self.sep = ","  # the delimiter, from the header line
        self.last_t = -np.inf
        self.resume_t = -np.inf  # lines at or before this time were processed before a resume
        self.since = 0  # accepted samples since the last written estimate (the phase of --every)
        self._notes: list[tuple[int, str]] = []
        mdl = config.model
        self._m, self._p = mdl.m, mdl.p
        self._pending_sel = np.empty((0, 1 + mdl.inputs + mdl.p))  # checked lines held for the look-ahead of _decide
        self._pending_lineno = np.empty(0, dtype=int)
        self._window_sel = np.empty((0, 1 + mdl.inputs + mdl.p))  # the start-up window, until the observer is chosen
        self._window_lineno = np.empty(0, dtype=int)
        self._h = 0.0  # the typical sample interval: the median of the last block's steps run
        self.kf = None  # the Kalman filter of the current model (--filtered, identify/online.py)
        if filtered:
            from ..identify.online import OnlineStates

            hold = "zoh" if config.observer.input_hold == "zoh" else "linear"
            self.kf = OnlineStates(mdl, hold=hold, measurement_noise=measurement_noise)
        self.alarms = alarms  # --alarms: the change test on the estimates (identify/alarms.py), made with the observer
        self.alarm: ChangeAlarm | None = None
        if alarms:
            self._alarm_memory(check=True)  # a configuration the test cannot run is refused before any line is read

    # -- header ---------------------------------------------------------------
    def header(self, line: bytes, lineno: int) -> None:
        spec = self.config.data
        text = line[len(BOM) :] if line.startswith(BOM) else line
        line_text = text.decode("utf-8", errors="replace").strip()
        self.sep = pick_delimiter(line_text, spec)  # data.delimiter, or the one that finds the columns
        names = [c.strip().strip('"') for c in line_text.split(self.sep)]
        self.cols = np.array(column_indices(names, spec, f"<stdin>: line {lineno}"))
        said = time_units(spec, None, names[self.cols[0]])  # by its name (the stamps are yet to come)
        if said:
            self.err.write(f"adaptid: warning: <stdin>: {said}\n")
        self.scale = scale_factors(spec)
        self.nfields = len(names)
        mdl = self.config.model
        params = mdl.column_names()
        filtered = [f"x_filtered{i + 1}" for i in range(mdl.n)] if self.kf is not None else []
        alarms = ["alarms"] if self.alarms else []
        self.out.write(",".join(["t"] + [f"x_hat{i + 1}" for i in range(mdl.n)] + params + filtered + alarms) + "\n")

    def _skip(self, lineno: int, why: str) -> None:
        self.stats.skipped += 1
        self._notes.append((lineno, f"{why}; skipped"))

    def _report(self) -> None:
        """The notes of a block (skipped lines, gaps), in line order, on standard error."""
        for lineno, what in sorted(self._notes):
            self.err.write(f"adaptid: <stdin> line {lineno}: {what}\n")
        self._notes.clear()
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
                vals = np.loadtxt(io.BytesIO(b"\n".join(lines)), delimiter=self.sep, ndmin=2, comments=None, dtype=float)
            if vals.shape != (len(lines), self.nfields):
                raise ValueError("lines were skipped")
        except ValueError:
            vals, rows, ok = self._parse_line_by_line(lines, first_lineno)
        else:
            rows = np.arange(len(lines))
            ok = np.ones(len(lines), dtype=bool)
        if len(rows):
            self._accept(vals, first_lineno + rows, ok)

    def _parse_line_by_line(self, lines: list[bytes], first_lineno: int):
        """The slow path for a block with a bad line: find and report each."""
        rows: list[int] = []
        vals: list[np.ndarray] = []
        for i, raw in enumerate(lines):
            line = raw.rstrip(b"\r\n")
            if not line.strip() or line.lstrip().startswith(b"#"):
                continue
            cells = line.split(self.sep.encode())
            if len(cells) != self.nfields:
                self._skip(first_lineno + i, f"{len(cells)} fields, the header has {self.nfields}")
                continue
            try:
                vals.append(np.array([_number(c.strip().strip(b'"')) for c in cells]))
            except ValueError:
                bad = next((c for c in cells if not _is_float(c.strip().strip(b'"'))), b"")
                self._skip(first_lineno + i, f"not a number: {bad.decode('utf-8', 'replace').strip()[:40]!r}")
                continue
            rows.append(i)
        if not rows:
            return np.empty((0, self.nfields)), np.array([], dtype=int), np.zeros(0, dtype=bool)
        return np.array(vals), np.array(rows, dtype=int), np.ones(len(rows), dtype=bool)

    def _accept(self, vals: np.ndarray, lineno: np.ndarray, ok: np.ndarray) -> None:
        """Check values and times, run the accepted samples, write the estimates."""
        sel = vals[:, self.cols] * self.scale
        finite = np.all(np.isfinite(sel), axis=1)
        for j in np.nonzero(ok & ~finite)[0]:
            self._skip(int(lineno[j]), "a value is not finite")
        ok &= finite
        big = np.any(np.abs(sel[:, 1:]) > MAX_VALUE, axis=1) & ok
        for j in np.nonzero(big)[0]:
            self._skip(int(lineno[j]), f"a value is beyond {MAX_VALUE:.0e}, where the observer overflows")
        ok &= ~big
        t = sel[:, 0]
        # after a resume, lines up to the state's time were processed before: pass over them quietly
        old = ok & (t <= self.resume_t)
        self.stats.already += int(old.sum())
        ok &= ~old
        self._pending_sel = np.vstack([self._pending_sel, sel[ok]])
        self._pending_lineno = np.concatenate([self._pending_lineno, lineno[ok]])
        self._flush(final=False)

    def finish(self) -> None:
        """The end of the input: the lines held for look-ahead are decided with what there is,
        and a start-up window not yet full chooses the observer from what it holds."""
        try:
            self._flush(final=True)
            if self.obs is None and len(self._window_sel):
                self._start()
        finally:
            self._report()

    def _set_observer(self, obs) -> None:
        """The estimator of the stream: an Observer, or a tracker (--method rls|ukf) with its own h_max."""
        self.obs = obs
        self.h_max = longest_stable_step(obs.spec) if isinstance(obs, Observer) else obs.h_max

    def _alarm_memory(self, check: bool = False) -> float | None:
        """The estimates' memory for the change test: the one chosen or reported with the
        observer (picked["memory_s"]), else a / Gamma of a whitened observer with given gains
        (the rate of a regressor slower than a, docs/theory.md §20). ``check``: before the
        observer is chosen, only whether the test will have a memory (a ConfigError if not)."""
        picked = self.startup.picked if self.startup is not None else self._picked
        if isinstance(picked.get("memory_s"), (int, float)):
            return float(picked["memory_s"])
        ob = self.config.observer
        if self.method != "adaptive":  # RLS: its memory h / (1 - lambda), known once it starts; the UKF: memory_s
            if check and (self.method == "rls" or ob.memory_s is not None):
                return None
            raise ConfigError(f"{self.config.source}: --alarms with --method {self.method} needs the estimates' memory: give observer.memory_s")
        if check and any(isinstance(v, str) for v in (ob.gamma_A, ob.gamma_B)):
            return None  # the gammas, and the memory with them, will be chosen from the data
        g = [float(np.min(np.atleast_1d(np.asarray(v, dtype=float)))) for v in (ob.gamma_A, ob.gamma_B) if not isinstance(v, str)]
        whitened = isinstance(ob.regressor_gain, str) and ob.regressor_gain == "whiten"
        if not whitened or not g:
            raise ConfigError(f"{self.config.source}: --alarms needs the estimates' memory: give observer.memory_s "
                              "(or leave the gammas to the data), or whiten the regressor (observer.regressor_gain = \"whiten\")")
        if check:
            return None
        from ..identify.auto import speed_of_given

        a = float(picked["a"]) if isinstance(picked.get("a"), (int, float)) else speed_of_given(self.config)
        return a / max(min(g), 1e-300)

    def _alarm_counts(self, t: np.ndarray, ths: np.ndarray, lineno: np.ndarray) -> np.ndarray | None:
        """The alarms so far at each sample of the block (--alarms), each alarm noted on standard error."""
        if not self.alarms or not len(t):
            return None
        if self.alarm is None:
            self.alarm = ChangeAlarm(self.config.model.parameter_names(), self._alarm_memory())
        before = len(self.alarm.alarms)
        flags = self.alarm.feed(t, ths)
        for a, k in zip(self.alarm.alarms[before:], np.flatnonzero(flags)):
            self._notes.append((int(lineno[k]), a.text()))
        return before + np.cumsum(flags)

    def _take(self, sel: np.ndarray, lineno: np.ndarray) -> None:
        """Accepted lines: run, or held in the start-up window while the observer is not chosen."""
        if self.obs is not None:
            self._run(sel, lineno)
            return
        self._window_sel = np.vstack([self._window_sel, sel])
        self._window_lineno = np.concatenate([self._window_lineno, lineno])
        self.last_t = float(sel[-1, 0])  # later lines must come after these (_decide)
        if len(self._window_sel) >= STARTUP_SAMPLES:
            self._start()

    def _start(self) -> None:
        """Choose the observer from the start-up window (identify/startup.py), say what was
        chosen, then run the window."""
        mdl = self.config.model
        sel, lineno = self._window_sel, self._window_lineno
        w = sel[:STARTUP_SAMPLES]  # exactly these, however the stream came in blocks
        t, u, y = w[:, 0], w[:, 1 : 1 + mdl.inputs], w[:, 1 + mdl.inputs :]
        if self.method != "adaptive":
            tracker, self._picked = choose_tracker(self.config, self.method, t, y, u)
            self._set_observer(tracker)
            what = describe_tracker(self._picked)
        else:
            self.startup = choose(self.config, t, y, u)
            self._set_observer(self.startup.observer)
            what = describe(self.startup.picked)
        self.err.write(f"adaptid: stream: chosen from the first {len(t)} samples (t = {t[0]:g} to {t[-1]:g}): " + what + "\n")
        self.err.flush()
        self._window_sel, self._window_lineno = self._window_sel[:0], self._window_lineno[:0]
        self.last_t = self.resume_t
        self._run(sel, lineno)

    def resume_from(self, path: str) -> dict:
        """Start from a saved state (the observer chosen at the start of that stream, when it
        was); returns the extra values saved with it."""
        if self.startup is not None or needs_startup(self.config):
            saved = Observer.saved_extra(path).get("startup")
            if saved is None:
                raise DataError(f"{path}: the state has no start-up choice, and this configuration leaves the observer to the data;"
                                " resume with the configuration the state was saved under")
            self.startup = from_saved(self.config, saved)
            self._set_observer(self.startup.observer)
        return self.obs.load_state(path)

    def save_to(self, path: str, extra: dict) -> None:
        """Write the observer's state (with the start-up choice, when there was one); a stream
        that ended before its observer was chosen has no state, and says so."""
        if self.obs is None:
            self.err.write(f"adaptid: stream: no samples came, so no observer was chosen; {path} not written\n")
            return
        if self.startup is not None:
            extra = dict(extra, startup=as_saved(self.startup))
        self.obs.save_state(path, extra=extra)

    def _flush(self, final: bool) -> None:
        """Decide the held lines' times (_decide), run the accepted ones and keep the undecided."""
        sel, lineno = self._pending_sel, self._pending_lineno
        if not len(sel):
            return
        accept, done = self._decide(sel[:, 0], lineno, final)
        self._pending_sel, self._pending_lineno = sel[done:], lineno[done:]
        if accept[:done].any():
            self._take(sel[:done][accept[:done]], lineno[:done][accept[:done]])

    def _decide(self, t: np.ndarray, lineno: np.ndarray, final: bool) -> tuple[np.ndarray, int]:
        """Which of the held lines (times t, in order) to run, and how many are decided.

        A time at or before the last one run is skipped (it does not increase). A line runs at
        once when its time step is usual (at most JUMP times the typical sample interval) and
        it is not above the next line's, when that is at hand: a live stream's samples are not
        delayed. A time that jumps further ahead, or above the next line's, is a corrupted stamp
        when most of the next LOOK_AHEAD lines after the last one run lie below it: it is
        dropped and the stream goes on from the lines after it; otherwise it runs (a jump of
        the clock: a gap) and a line below it is skipped for not increasing. Such a line waits
        for its LOOK_AHEAD lines, or for the end of the input."""
        n = len(t)
        accept = np.zeros(n, dtype=bool)
        last = self.last_t
        steps = np.diff(np.concatenate([[last], t]))
        h = self._h if self._h > 0 else (float(np.median(steps[np.isfinite(steps) & (steps > 0)])) if np.any(np.isfinite(steps) & (steps > 0)) else 0.0)
        if n and np.all(steps > 0) and (not np.isfinite(last) or h == 0 or np.all(steps[1 if not np.isfinite(last) else 0 :] <= JUMP * h)):
            accept[:] = True  # the usual block: increasing in usual steps throughout
            return accept, n
        for j in range(n):
            if not t[j] > last:
                self._skip(int(lineno[j]), f"time {t[j]:g} does not increase (after {last:g})")
                continue
            window = t[j + 1 : j + 1 + LOOK_AHEAD]
            later = window[window > last]
            big = np.isfinite(last) and not (h > 0 and t[j] - last <= JUMP * h)  # a step far beyond the usual one
            above = len(later) > 0 and t[j] >= later[0]
            if not big and not above:
                accept[j], last = True, t[j]
                continue
            if len(window) < LOOK_AHEAD and not final:
                return accept, j  # wait for the look-ahead
            if len(later) and 2 * int(np.sum(later < t[j])) > len(later):
                self._skip(int(lineno[j]), f"time {t[j]:g} jumps ahead of the lines after it; dropped as a corrupted time stamp")
            else:
                accept[j], last = True, t[j]
        return accept, n

    def _run(self, sel: np.ndarray, lineno: np.ndarray) -> None:
        mdl = self.config.model
        # the state before the block: a reader that goes away (`| head`) gets the block's output
        # in part at most, and the state saved then must not be ahead of what it got
        self._before = (self.obs.get_state(), self.since, self.last_t, self._h)
        t = sel[:, 0]
        mi = mdl.inputs  # measured inputs; the observer appends the 1 of a bias column
        u = sel[:, 1 : 1 + mi]
        y = sel[:, 1 + mi : 1 + mi + self._p]
        h = np.diff(np.concatenate([[self.last_t], t]))
        gaps = list(np.nonzero(h > self.h_max)[0]) if np.isfinite(self.last_t) else list(np.nonzero(h[1:] > self.h_max)[0] + 1)
        xs = np.empty((len(t), mdl.n))
        ths = np.empty((len(t), mdl.q))
        start = 0
        try:
            for g in gaps + [len(t)]:
                if g > start:
                    xs[start:g], ths[start:g], *_ = self.obs.feed(t[start:g], y[start:g], u[start:g])
                if g < len(t):
                    gap = t[g] - (t[g - 1] if g > 0 else self.last_t)
                    self._notes.append(
                        (int(lineno[g]), f"a gap of {gap:g} s, longer than the stable step {self.h_max:.3g} s: "
                         "the estimates are held across it")
                    )
                    self.obs.hold(t[g], y[g], u[g])
                    xs[g] = self.obs.x_hat
                    ths[g] = self.obs.theta
                start = g + 1
        except DivergenceError as e:
            k = start + max(e.index, 0)  # the failing sample of this block
            if e.partial is not None:
                xs[start:k], ths[start:k] = e.partial
            self._write(t[:k], xs[:k], ths[:k], self._filtered(t[:k], y[:k], u[:k], ths[:k], xs[:k]),
                        self._alarm_counts(t[:k], ths[:k], lineno[:k]))
            raise DivergenceError(f"<stdin> line {int(lineno[k])}: {e}", e.index, e.t, what=e.what) from None
        self._write(t, xs, ths, self._filtered(t, y, u, ths, xs), self._alarm_counts(t, ths, lineno))

    def _filtered(self, t, y, u, ths, xs) -> np.ndarray | None:
        """x_(k|k) of the block (--filtered), the observer's estimates in its model."""
        if self.kf is None or not len(t):
            return None
        return self.kf.feed(t, y, u, ths, xs)[0]

    def _write(self, t: np.ndarray, xs: np.ndarray, ths: np.ndarray, xf: np.ndarray | None = None,
               alarms: np.ndarray | None = None) -> None:
        if len(t) == 0:
            return
        steps = np.diff(np.concatenate([[self.last_t], t]))
        steps = steps[np.isfinite(steps) & (steps > 0)]
        if len(steps) >= 3 or (len(steps) and self._h == 0):
            self._h = float(np.median(steps))
        self.last_t = float(t[-1])
        self.stats.accepted += len(t)
        pick = (self.since + np.arange(len(t)) + 1) % self.every == 0  # every-th accepted sample
        self.since = (self.since + len(t)) % self.every
        try:
            if pick.any():
                block = np.column_stack([t[pick], xs[pick], ths[pick]] + ([xf[pick]] if xf is not None else [])
                                        + ([alarms[pick].astype(float)] if alarms is not None else []))
                _write_rows(self.out, block)
                self.stats.written += int(pick.sum())
            self.out.flush()
        except BrokenPipeError:
            state, self.since, self.last_t, self._h = self._before
            self.obs.set_state(state)  # what --save writes: the state the delivered output ends at, or before
            raise


def csv_rows(block: np.ndarray) -> bytes:
    """The rows of a float array as CSV lines, each value as Python's "%.12g" (DIGITS) gives
    it: the binding's csv_rows, in C with the same characters (a short path, Python's own formatter for the rest; tests/test_stream.py)."""
    from ..observer.compiled import native

    if native is not None:
        return native.csv_rows(np.ascontiguousarray(block, dtype=np.float64), DIGITS)
    fmt = ",".join([f"%.{DIGITS}g"] * block.shape[1])  # pragma: no cover - only when the extension was not built
    return "".join(fmt % tuple(r) + "\n" for r in block.tolist()).encode("ascii")  # pragma: no cover


def _write_rows(out: TextIO, block: np.ndarray) -> None:
    """The block's lines to ``out``: as bytes to its binary buffer when it has one (standard
    output; the text written before is flushed first), else as text."""
    data = csv_rows(block)
    raw = getattr(out, "buffer", None)
    if raw is not None:
        out.flush()
        raw.write(data)
    else:
        out.write(data.decode("ascii"))


def _number(b: bytes) -> float:
    """A cell as a number, as the CSV reader of a fit reads it: Python's float, without the
    underscores between digits that it allows ("1_0" is not 10)."""
    if b"_" in b:
        raise ValueError(f"not a number: {b!r}")
    return float(b)


def _is_float(b: bytes) -> bool:
    try:
        _number(b)
        return True
    except ValueError:
        return False


def _chunks(inp: BinaryIO, control: StreamControl, size: int = 1 << 16):
    """Bytes as they arrive: os.read on a pipe returns what is there (at most
    size), so a slow producer's lines are processed as soon as they come."""
    try:
        fd = inp.fileno()
    except (AttributeError, OSError, ValueError):
        fd = None
    while True:
        control.idle = True
        try:
            data = os.read(fd, size) if fd is not None else inp.read(size)
        finally:
            control.idle = False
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
    control: StreamControl | None = None,
    filtered: bool = False,
    from_fit: str | None = None,
    alarms: bool = False,
    method: str = "adaptive",
) -> StreamStats:
    """Read ``inp`` to the end (or until ``control.stop``, checked between blocks);
    returns the counts of lines, accepted, skipped and written.

    ``resume``: start from an observer state file (lines up to its time are
    passed over quietly, so the whole log can be fed again); ``save``: write
    the state to this file when the stream ends, is interrupted or stops on a
    divergence. The phase of ``every`` travels with the state. ``filtered``: the Kalman
    filter's x_(k|k) of the observer's current model too (identify/online.py); it is not part of
    the saved state, and a resumed stream's filter starts afresh from the observer's x^.
    ``from_fit``: a fit's folder (or estimates.json): its observer, prefilter (made causal)
    and gains, started at its estimates, and its measurement noise for the filter.
    ``alarms``: the change test on the estimates (identify/alarms.py): an ``alarms`` column,
    the count so far, and a note on standard error at each alarm; not part of the saved state
    (a resumed stream's test warms up afresh). ``method``: "adaptive" (the observer) or a
    baseline tracker, "rls" or "ukf" (identify/trackers.py), chosen from the start-up window
    with its own defaults; the same output (x_hat: the tracker's states), without --save,
    --resume or --from-fit.
    """
    if from_fit is not None and resume is not None:
        raise DataError("--from-fit and --resume: give one (a saved state holds the observer it was saved by)")
    if method != "adaptive" and (save is not None or resume is not None):
        raise DataError(f"--save and --resume keep the observer's state; they do not apply to --method {method}")
    s = Stream(config, out, err, every=every, filtered=filtered, from_fit=from_fit, alarms=alarms, method=method)
    if save is not None:
        _check_writable(save)
    if resume is not None:
        extra = s.resume_from(resume)
        t0 = s.obs.get_state().t
        s.last_t = s.resume_t = -np.inf if t0 is None else t0
        phase = extra.get("every_phase", 0)
        ok = isinstance(phase, int) and not isinstance(phase, bool) and extra.get("every") == every
        s.since = phase % every if ok else 0  # the phase of --every travels with the state; anything else starts it afresh
    try:
        _read(s, inp, control or StreamControl())
    finally:
        if save is not None:
            s.save_to(save, {"every": every, "every_phase": s.since})
    return s.stats


def _check_writable(path: str) -> None:
    d = os.path.dirname(os.path.abspath(path)) or "."
    if os.path.isdir(path):
        raise DataError(f"{path}: is a directory; --save needs a file name")
    if not os.path.isdir(d) or not os.access(d, os.W_OK):
        raise DataError(f"{path}: cannot write the state file there")


def _read(s: Stream, inp: BinaryIO, control: StreamControl) -> None:
    lineno = 0
    header_seen = False
    pieces: list[bytes] = []  # an unfinished line, joined once its newline comes (not chunk by chunk)
    size, overlong = 0, False
    for data in _chunks(inp, control):
        nl = data.rfind(b"\n")
        if nl < 0:
            if not overlong:
                pieces.append(data)
                size += len(data)
                if size > MAX_LINE:  # a line with no end in sight: its bytes are not kept
                    pieces, size, overlong = [], 0, True
            continue
        parts = (b"".join(pieces) + data[:nl]).split(b"\n")
        pieces, size = [data[nl + 1 :]], len(data) - nl - 1
        if overlong:
            overlong = False
            lineno += 1
            if not header_seen:
                raise DataError(f"<stdin> line {lineno}: longer than {MAX_LINE} bytes: not a header")
            s.stats.lines += 1
            s._skip(lineno, f"longer than {MAX_LINE} bytes")
            s._report()
            parts.pop(0)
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
        if control.stop:
            s.stats.interrupted = True
            return
    rest = b"" if overlong else b"".join(pieces)
    if overlong:
        lineno += 1
        s.stats.lines += 1
        s._skip(lineno, f"longer than {MAX_LINE} bytes")
        s._report()
    if rest.strip():
        lineno += 1
        if not header_seen:
            s.header(rest, lineno)
            header_seen = True
        else:
            s.lines([rest], lineno)
    if not header_seen:
        raise DataError("<stdin>: no header line (the column names of [data])")
    s.finish()
    if s.stats.already:
        s.err.write(f"adaptid: <stdin>: {s.stats.already} lines up to the resumed time t = {s.resume_t:g} passed over\n")
