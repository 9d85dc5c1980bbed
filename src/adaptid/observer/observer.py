"""The streaming adaptive observer (the primitive) and its batch run over a record.

The per-sample work is done by a backend (spec.Core): the C core (compiled.py,
default) or the NumPy reference (reference.py); the equations are stated in
reference.py. :meth:`Observer.run` is a loop over the same step and returns an
:class:`~adaptid.observer.spec.ObserverResult`.
"""

from __future__ import annotations

import copy
import functools
import threading
from dataclasses import replace

import numpy as np

from ..errors import DataError, DesignError, RunStopped
from .prefilter import StreamPrefilter
from .reference import NumpyCore
from .spec import EngineSpec, ObserverResult, ObserverState, StepOutput, Truth


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _finite(x) -> bool:
    """A finite number that a double holds (a JSON integer of 2^1100 is not)."""
    import math

    try:
        return math.isfinite(float(x))
    except OverflowError:
        return False


def _cut(v, n: int = 60) -> str:
    text = repr(v)
    return text if len(text) <= n else text[: n - 1] + "…"


def _jsonable_state(d: dict) -> dict:
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}



BACKENDS = ("c", "numpy")

BUSY = "this Observer is being run by another thread; give each thread its own Observer"


class _Guard:
    """Which thread uses an Observer. A method that changes the state holds it alone (the
    same thread may nest such calls), one that only reads it shares it with other readers;
    a call from another thread meanwhile raises RuntimeError at once (it never waits, so a
    shared Observer is an error, not a silent mix of two streams or a deadlock). The C
    binding refuses the same way while Core.run has released the GIL. A copy of an
    Observer gets a guard of its own."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._owner = None  # ident of the thread holding it alone
        self._depth = 0
        self._readers = 0

    def __reduce__(self):  # copy.deepcopy and pickle: a new, free guard
        return (_Guard, ())

    def enter(self, alone: bool) -> None:
        me = threading.get_ident()
        with self._lock:
            if self._owner not in (None, me) or (alone and self._owner is None and self._readers):
                raise RuntimeError(BUSY)
            if alone:
                self._owner, self._depth = me, self._depth + 1
            else:
                self._readers += 1

    def leave(self, alone: bool) -> None:
        with self._lock:
            if alone:
                self._depth -= 1
                if not self._depth:
                    self._owner = None
            else:
                self._readers -= 1


def _guarded(alone: bool):
    """Method decorator: the call holds the Observer's guard (alone, or shared for reading)."""

    def wrap(method):
        @functools.wraps(method)
        def guarded(self, *args, **kwargs):
            self._guard.enter(alone)
            try:
                return method(self, *args, **kwargs)
            finally:
                self._guard.leave(alone)

        return guarded

    return wrap


_changes, _reads = _guarded(True), _guarded(False)


class Observer:
    """Streaming adaptive observer.

    >>> obs = Observer(spec)                      # doctest: +SKIP
    >>> out = obs.step(t, y, u)                   # one sample -> StepOutput
    >>> snapshot = obs.copy()                     # independent copy of the state

    ``step(t, y, u, y_f=None)``: y is the measurement of the first p states,
    u the input; y_f the recorded estimate y^_f of that sample. When y_f is
    None the observer's own causal prefilter makes it, filtering u too when
    so configured (without a prefilter y_f = y).
    The first sample after :meth:`reset` only starts the observer at x^_0.

    ``backend``: "c" (default) runs the per-sample work in the compiled core;
    "numpy" in the NumPy reference. Both give the same results to rounding.

    One thread at a time: while a thread is in a method of an Observer (a run, a step,
    a reset, ...), a call from another thread raises RuntimeError instead of silently
    mixing the two; give each thread its own Observer (:meth:`copy`).
    """

    def __init__(self, spec: EngineSpec, prefilter: StreamPrefilter | None = None, backend: str = "c") -> None:
        if backend not in BACKENDS:
            raise DesignError(f'backend must be "c" or "numpy", got {backend!r}')
        self.spec = spec
        self.backend = backend
        self._prefilter = prefilter
        self._guard = _Guard()
        if backend == "c":
            from .compiled import CCore

            self._core = CCore(spec, reference=NumpyCore)
        else:
            self._core = NumpyCore(spec)
        self.reset()

    # -- state -------------------------------------------------------------
    @_changes
    def reset(self) -> None:
        """Back to no sample seen, x^ = x^_0, estimates at their initial values."""
        self._core.reset()
        if self._prefilter is not None:
            self._prefilter.reset()

    @_reads
    def copy(self) -> "Observer":
        """An independent observer in the same state."""
        other = copy.copy(self)
        other._guard = _Guard()
        other._core = self._core.copy()
        other._prefilter = copy.deepcopy(self._prefilter)
        return other

    @_reads
    def get_state(self) -> ObserverState:
        """A copy of everything the observer needs to resume exactly here (ObserverState)."""
        mdl = self.spec.model
        s = self._core.get_state()
        n, q, p = mdl.n, mdl.q, mdl.p
        o = 2 + n + q
        last = None if not s[0] else (s[o : o + p].copy(), s[o + p : o + 2 * p].copy(), s[o + 2 * p :].copy())
        return ObserverState(
            t=float(s[1]) if s[0] else None,
            x_hat=s[2 : 2 + n].copy(),
            theta=s[2 + n : o].copy(),
            last=last,
            prefilter=None if self._prefilter is None else self._prefilter.get_state(),
        )

    @_changes
    def set_state(self, state: ObserverState) -> None:
        """Resume from a state of :meth:`get_state` (of an observer of the same configuration)."""
        mdl = self.spec.model
        if state.last is None:
            flat = np.concatenate([[0.0, 0.0], state.x_hat, state.theta, np.zeros(2 * mdl.p + mdl.m)])
        else:
            flat = np.concatenate([[1.0, state.t], state.x_hat, state.theta, *state.last])
        self._core.set_state(flat)
        if self._prefilter is not None and state.prefilter is not None:
            self._prefilter.set_state(state.prefilter)

    @_reads
    def save_state(self, path, extra: dict | None = None) -> None:
        """Write the complete state to a file (JSON; floats round-trip exactly),
        written to a temporary name and renamed, so a crash leaves the old file.
        ``extra``: small JSON-able values that travel with the state."""
        import json
        import os

        st = self.get_state()
        data = {
            "extra": extra or {},
            "adaptid_observer_state": 1,
            "fingerprint": self._fingerprint(),
            "prefilter_spec": self._prefilter_text(),
            "t": st.t,
            "x_hat": st.x_hat.tolist(),
            "theta": st.theta.tolist(),
            "last": None if st.last is None else [a.tolist() for a in st.last],
            "prefilter": None if st.prefilter is None else _jsonable_state(st.prefilter),
        }
        tmp = f"{path}.tmp"
        try:
            with open(tmp, "w", encoding="utf-8") as f:
                json.dump(data, f)
            os.replace(tmp, path)
        except OSError as e:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise DataError(f"{path}: cannot write the observer state ({e.strerror})") from None

    @staticmethod
    def _read_state_file(path) -> dict:
        from ..limits import read_json

        data = read_json(path, "state", DataError, "an observer state file", missing="no such state file")
        if not isinstance(data, dict) or data.get("adaptid_observer_state") != 1:
            raise DataError(f"{path}: not an observer state file")
        return data

    @staticmethod
    def saved_extra(path) -> dict:
        """The ``extra`` values of a state file (save_state), read before any observer exists
        (a stream whose observer was chosen from its first samples keeps that choice there)."""
        extra = Observer._read_state_file(path).get("extra", {})
        return extra if isinstance(extra, dict) else {}

    @_changes
    def load_state(self, path) -> dict:
        """Resume from a file written by :meth:`save_state` for the same configuration;
        returns the ``extra`` values saved with it."""
        data = self._read_state_file(path)
        if data.get("prefilter_spec", self._prefilter_text()) != self._prefilter_text():
            raise DataError(f"{path}: the state was saved under the prefilter {_cut(data.get('prefilter_spec'))};"
                            f" this configuration has {self._prefilter_text()}")
        if data.get("fingerprint") != self._fingerprint():
            raise DataError(f"{path}: the state was saved by an observer with another configuration")
        state = self._state_from(data, path)
        try:
            self.set_state(state)
        except DataError as e:
            raise DataError(f"{path}: {e}") from None
        extra = data.get("extra", {})
        return extra if isinstance(extra, dict) else {}

    @property
    def prefilter(self) -> StreamPrefilter | None:
        """The observer's own causal prefilter, or None (y_f = y)."""
        return self._prefilter

    def _prefilter_text(self) -> str:
        """What shapes the prefilter's state, in words: part of the state file's fingerprint."""
        if self._prefilter is None:
            return "none"
        f = self._prefilter.filter
        cutoff = float(np.abs(np.linalg.eigvals(f.F)).mean()) / (2 * np.pi)  # a Butterworth's poles lie on |s| = 2 pi f_c
        return f"causal Butterworth of order {f.F.shape[0]} at {cutoff:.6g} Hz" + (" on y and u" if self._prefilter.inputs else " on y")

    def _fingerprint(self) -> str:
        import hashlib

        return hashlib.sha256((self.spec.fingerprint() + self._prefilter_text()).encode()).hexdigest()[:32]

    def _state_from(self, data: dict, path) -> ObserverState:
        """The state a file holds, every field checked against this observer: a damaged file is
        a DataError naming the file and the field, never accepted with a wrong shape or a NaN."""
        mdl = self.spec.model

        def bad(why: str) -> DataError:
            return DataError(f"{path}: damaged observer state file ({why})")

        def vector(name: str, v, size: int) -> np.ndarray:
            if not isinstance(v, list) or len(v) != size or any(not _is_number(x) for x in v):
                raise bad(f"{name} must be a list of {size} numbers")
            if not all(_finite(x) for x in v):
                raise bad(f"{name} holds a value that is not finite")
            return np.array([float(x) for x in v])

        for key in ("t", "x_hat", "theta", "last", "prefilter"):
            if key not in data:
                raise bad(f"no {key!r}")
        t = data["t"]
        if t is not None and not (_is_number(t) and _finite(t)):
            raise bad("t must be a finite number or null")
        last = data["last"]
        if last is not None:
            if not isinstance(last, list) or len(last) != 3:
                raise bad("last must be a list of the last y, y_f and u")
            last = tuple(vector(f"last[{i}]", v, k) for i, (v, k) in enumerate(zip(last, (mdl.p, mdl.p, mdl.m))))
        if (t is None) != (last is None):
            raise bad("t and last must both be null (no sample seen) or both be given")
        pre = data["prefilter"]
        if (pre is None) != (self._prefilter is None) or (pre is not None and (not isinstance(pre, dict) or set(pre) != {"t", "v", "z"})):
            raise bad("its prefilter state does not fit this configuration's prefilter")
        if pre is not None:  # CausalButterworth: t and v of the last sample (or null), z (order, channels)
            f = self._prefilter.filter
            order, channels = f.F.shape[0], f.channels
            pt, pv = pre["t"], pre["v"]
            if (pt is None) != (pv is None):
                raise bad("prefilter t and v must both be null or both be given")
            if pt is not None and not (_is_number(pt) and _finite(pt)):
                raise bad("prefilter t must be a finite number")
            z = pre["z"]
            if not isinstance(z, list) or len(z) != order or any(not isinstance(r, list) for r in z):
                raise bad(f"prefilter z must be {order} rows of {channels} numbers")
            pre = {"t": None if pt is None else float(pt), "v": None if pv is None else vector("prefilter v", pv, channels),
                   "z": np.array([vector(f"prefilter z[{i}]", r, channels) for i, r in enumerate(z)])}
        return ObserverState(t=None if t is None else float(t), x_hat=vector("x_hat", data["x_hat"], mdl.n),
                             theta=vector("theta", data["theta"], mdl.q), last=last, prefilter=pre)

    @property
    def theta(self) -> np.ndarray:
        """Current unknown entries (absolute values)."""
        return self.spec.theta0 + self._core.theta

    @property
    def x_hat(self) -> np.ndarray:
        """Current state estimate x^ (n,)."""
        return self._core.x.copy()

    # -- one sample ----------------------------------------------------------
    @_changes
    def step(self, t: float, y, u, y_f=None) -> StepOutput:
        """Feed one sample; returns the estimates at time t. With a bias column
        (ModelStructure.with_bias) u may hold only the measured inputs: the 1 is appended (with_one)."""
        mdl = self.spec.model
        y = _vector("y", y, mdl.p)
        u = _vector("u", mdl.with_one(u), mdl.m)
        t = float(t)
        if not np.isfinite(t):
            raise DataError(f"sample time is not finite: {t!r}")
        last = self._core.t
        if last is not None and not t > last:  # before the prefilter moves
            raise DataError(f"sample times must increase: t = {t!r} after {last!r}")
        if y_f is not None:
            y_f = _vector("y_f", y_f, mdl.p)
        elif self._prefilter is not None:
            y_f, u = self._prefilter.step(t, y, u)
        else:
            y_f = y
        active, clipped = self._core.advance(t, y, y_f, u)
        A, B = mdl.matrices_of(self.theta)
        return StepOutput(t, self._core.x.copy(), A, B, self._core.error(), active, clipped)

    @_changes
    def hold(self, t: float, y, u) -> None:
        """Move to the sample at t without integrating (a gap in the data): x^
        and the estimates are held, the next interval starts at this sample, and
        the causal prefilter restarts here."""
        mdl = self.spec.model
        y = _vector("y", y, mdl.p)
        u = _vector("u", mdl.with_one(u), mdl.m)
        if self._prefilter is not None:
            self._prefilter.reset()
            y_f, u = self._prefilter.step(float(t), y, u)
        else:
            y_f = y
        s = self._core.get_state()
        n, q = mdl.n, mdl.q
        s_a = y_f if self.spec.adaptation == "filtered" else y
        s = np.concatenate([[1.0, float(t)], s[2 : 2 + n + q], y_f, s_a, u])
        self._core.set_state(s)

    @_changes
    def feed(self, t, y, u):
        """Continue the stream with a block of samples (no reset): the same as
        calling :meth:`step` on each, returned as arrays
        (x^ (N, n), theta (N, q) absolute, e (N, p), projection active, clipped).
        The samples must already be valid (finite, increasing times)."""
        t = np.asarray(t, dtype=float)
        y = np.asarray(y, dtype=float)
        u = self.spec.model.with_one(np.asarray(u, dtype=float), record=True)
        y_f, u = self._prefilter_record(t, y, u)
        try:
            xs, ths, errs, act, clip = self._core.run(t, y, y_f, u)
        except RunStopped as e:
            if e.arrays is not None:
                e.partial = (e.arrays[0], self.spec.theta0 + e.arrays[1])  # up to the failing sample
            raise
        return xs, self.spec.theta0 + ths, errs, act, clip

    def _prefilter_record(self, t, y, u):
        """(y_f, u) of a block through the causal prefilter (the same as sample by sample); (y, u) without one."""
        if self._prefilter is None:
            return y, u
        return self._prefilter.block(t, y, u)

    # -- whole record ----------------------------------------------------------
    @_changes
    def run(self, t, y, u, y_f=None, truth: Truth | None = None, theta_start=None, x_start=None, progress=None) -> ObserverResult:
        """Reset, then feed a whole record sample by sample (the same step).

        t (N,), y (N, p), u (N, m), optional y_f (N, p). With ``truth`` the
        Lyapunov function V(t) is evaluated. ``theta_start`` (deviation from the
        initial values, q) and ``x_start`` (n) replace the reset values, for a
        run that continues from an earlier one (another pass over the record).
        ``progress`` (the share of the record done) is told on the way.
        """
        mdl = self.spec.model
        t = np.asarray(t, dtype=float)
        if t.ndim != 1 or len(t) < 2:
            raise DataError(f"a record needs at least 2 samples, got {t.size}")
        y = _record("y", y, len(t), mdl.p)
        u = _record("u", mdl.with_one(u, record=True), len(t), mdl.m)
        if y_f is not None:
            y_f = _record("y_f", y_f, len(t), mdl.p)
        if not np.all(np.isfinite(t)):
            raise DataError("sample times contain a value that is not finite")
        if not np.all(np.diff(t) > 0):
            k = int(np.argmax(~(np.diff(t) > 0)))
            raise DataError(f"sample times must increase: sample {k + 2} (t = {t[k + 1]!r}) follows t = {t[k]!r}")
        self.reset()
        if theta_start is not None or x_start is not None:
            st = self._core.get_state()
            n, q = mdl.n, mdl.q
            if x_start is not None:
                st[2 : 2 + n] = x_start
            if theta_start is not None:
                st[2 + n : 2 + n + q] = theta_start
            self._core.set_state(st)
        if y_f is None:
            y_f, u = self._prefilter_record(t, y, u)
        try:
            xs, ths, errs, act, clip = self._core.run(t, y, y_f, u, progress=progress)
        except RunStopped as e:
            k = e.index
            if e.arrays is not None and k >= 1:
                xs, ths, errs, act, clip = e.arrays
                ths = ths + self.spec.theta0
                tr = None if truth is None else replace(truth, x=None if truth.x is None else truth.x[:k])
                V = None if tr is None else lyapunov(self.spec, t[:k], xs, ths, errs, tr)
                e.partial = ObserverResult(mdl, t[:k], xs, ths, errs, act, clip, V)
            raise
        ths += self.spec.theta0  # the run's own array (theta - theta0): no second (N, q) copy
        V = None if truth is None else lyapunov(self.spec, t, xs, ths, errs, truth)
        return ObserverResult(mdl, t, xs, ths, errs, act, clip, V)


LYAPUNOV_CHUNK = 1 << 16  # rows of V(t) evaluated at a time


def lyapunov(spec: EngineSpec, t, x_hat, theta, error, truth: Truth) -> np.ndarray | None:
    """V(t) of Eq. (8) (p = n) or Eq. (23) (p < n), with the parameter term in
    the metric of K: V = e^T P e + theta~^T K^-1 theta~, theta~ = theta* - theta.

    Eq. (23) needs the full state error x - x^, so for p < n it is returned only
    when truth.x is given.
    """
    mdl = spec.model
    if not mdl.full_state and truth.x is None:
        return None
    theta_star = mdl.theta_of(truth.A, truth.B)
    V = np.empty(len(t))
    for a in range(0, len(t), LYAPUNOV_CHUNK):  # the temporaries of a chunk only, not (N, q) of them
        z = slice(a, a + LYAPUNOV_CHUNK)
        dth = theta_star[None, :] - theta[z]
        V[z] = np.einsum("ij,ij->i", dth, spec.K.solve(dth))
        if mdl.full_state:
            V[z] += np.einsum("ij,jk,ik->i", error[z], spec.P, error[z])
        else:
            e = np.asarray(truth.x[z], dtype=float) - x_hat[z]
            V[z] += np.einsum("ij,jk,ik->i", e, spec.P_tilde, e)
    return V


def _vector(name: str, v, size: int) -> np.ndarray:
    arr = np.asarray(v, dtype=float).reshape(-1)
    if arr.shape != (size,):
        raise DataError(f"{name} must have {size} entries, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{name} contains a value that is not finite")
    return arr


def _record(name: str, v, N: int, size: int) -> np.ndarray:
    arr = np.asarray(v, dtype=float)
    if arr.ndim == 1 and size == 1:
        arr = arr[:, None]
    if arr.shape != (N, size):
        raise DataError(f"{name} must have shape ({N}, {size}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        k = int(np.argmax(~np.all(np.isfinite(arr), axis=1)))
        raise DataError(f"{name} contains a value that is not finite at sample {k + 1}")
    return arr
