"""The C core (core/, bound as adaptid.observer._core) behind ``Observer(backend="c")``.

This layer turns an :class:`~adaptid.observer.spec.EngineSpec` into the core's
configuration (row-major float64 matrices, int32 index arrays, the gain K in
the most compact of three storages), and the core's return codes into
adaptid's exceptions. The arithmetic is the same as the NumPy reference in
reference.py, function for function; tests/test_parity.py checks them against
each other on shared test vectors.
"""

from __future__ import annotations

import numpy as np

from .spec import divergence_message, result_arrays
from ..errors import DataError, DesignError, DivergenceError, FitInterrupted

try:
    from . import _core as native  # the compiled binding (_core.c); the simulation layer uses its lti too
except ImportError as exc:  # pragma: no cover - only when the extension was not built
    native = None
    _IMPORT_ERROR = exc

# mirror core/include/adaptid/adaptid.h
OK, ERR_ARGUMENT, ERR_WORKSPACE, ERR_NOT_HURWITZ, ERR_NONFINITE_INPUT, ERR_NONFINITE_STATE, ERR_TIME = 0, -1, -2, -3, -4, -5, -6
RK4, EULER, RK4_ZOH = 0, 1, 2
U2 = {"off": 0, "constant": 1, "adaptive": 2}
GAIN_DIAGONAL, GAIN_ROW_BLOCKS, GAIN_DENSE = 0, 1, 2
FLAG_PROJECTION, FLAG_CLIPPED = 1, 2


def linear_recursion(F: np.ndarray, w: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """x (N, n) with x[0] = x0, x[k+1] = F x[k] + w[k] for w (N-1, n): the binding's lti when
    the core is built, else a NumPy loop (simulation.lti.recursion, the causal prefilter)."""
    F = np.ascontiguousarray(F, dtype=np.float64)
    w = np.ascontiguousarray(w, dtype=np.float64).reshape(-1, F.shape[0])
    x0 = np.ascontiguousarray(x0, dtype=np.float64)
    n, N = F.shape[0], len(w) + 1
    x = np.empty((N, n))
    if native is not None:
        native.lti(n, N, F, w, x0, x)
        return x
    x[0] = x0  # pragma: no cover - only when the extension was not built
    for k in range(N - 1):  # pragma: no cover
        x[k + 1] = F @ x[k] + w[k]
    return x  # pragma: no cover


def available() -> bool:
    """True when the compiled core can be imported."""
    return native is not None


def gain_storage(K) -> tuple[int, np.ndarray]:
    """The core's storage code and values of a GainMatrix."""
    if K.kind == "diagonal":
        return GAIN_DIAGONAL, np.ascontiguousarray(K.diag)
    if K.kind == "blocks":
        return GAIN_ROW_BLOCKS, np.ascontiguousarray(np.concatenate([b.ravel() for b in K.blocks]))
    return GAIN_DENSE, np.ascontiguousarray(K.full.ravel())


def config_arrays(spec) -> tuple[tuple, tuple]:
    """(scalars, arrays) of the core's configuration for an EngineSpec."""
    mdl = spec.model
    kind, Kvals = gain_storage(spec.K)

    def f64(a):
        return np.ascontiguousarray(np.asarray(a, dtype=np.float64).ravel())

    scalars = (
        mdl.n, mdl.m, mdl.p, mdl.q,
        EULER if spec.integrator == "euler" else (RK4_ZOH if spec.input_hold == "zoh" else RK4),
        U2[spec.u2],
        1 if spec.adaptation == "measured" else 0,
        1 if spec.projection else 0,
        kind,
        float(spec.kappa),
        float(spec.theta_max) if spec.projection else 1.0,
        float(spec.epsilon) if spec.projection else 1.0,
        float(spec.limit),
        len(Kvals),
    )
    Q = -(spec.P_tilde @ spec.A_H + spec.A_H.T @ spec.P_tilde)  # the Q of Eq. (3)/(18) that P~ solves
    arrays = (
        f64(spec.A_H), f64(spec.L), f64(spec.B_bar), f64(spec.P), f64(spec.G_u2), Kvals,
        np.ascontiguousarray(mdl.rows, dtype=np.int32), np.ascontiguousarray(mdl.cols, dtype=np.int32),
        f64(spec.x0_hat), f64(spec.P_tilde), f64(0.5 * (Q + Q.T)),
    )
    return scalars, arrays


class CCore:
    """Per-sample work in C (spec.Core). ``reference``, when given, is the class of the NumPy
    reference (reference.NumpyCore, passed in by the Observer facade so that neither backend
    imports the other): a step that turns an estimate non-finite is replayed in it to name
    the estimate."""

    def __init__(self, spec, _core_obj=None, reference=None) -> None:
        if native is None:  # pragma: no cover
            raise DesignError(f'backend="c" needs the compiled core, which failed to import ({_IMPORT_ERROR}); use backend="numpy"')
        self.spec = spec
        self.reference = reference
        mdl = spec.model
        if _core_obj is None:
            scalars, arrays = config_arrays(spec)
            try:
                _core_obj = native.Core(*scalars, *arrays)
            except (ValueError, OverflowError) as e:  # the binding checks every size again
                raise DesignError(f"the C core refused the design: {e}") from None
        self._c = _core_obj
        self._x = np.zeros(mdl.n)
        self._th = np.zeros(mdl.q)
        self._state = np.zeros(self._c.state_size())
        self._sync()  # a new core is reset; a copied one keeps its state

    def reset(self) -> None:
        self._c.reset()
        self.t = None
        self._x[:] = self.spec.x0_hat
        self._th[:] = 0.0
        self._sa = None

    @property
    def x(self) -> np.ndarray:
        return self._x

    @property
    def theta(self) -> np.ndarray:
        return self._th

    def error(self) -> np.ndarray:
        return self._sa - self._x[: self.spec.model.p]

    def advance(self, t: float, y: np.ndarray, y_f: np.ndarray, u: np.ndarray) -> tuple[bool, bool]:
        y = np.ascontiguousarray(y, dtype=np.float64)
        y_f = np.ascontiguousarray(y_f, dtype=np.float64)
        u = np.ascontiguousarray(u, dtype=np.float64)
        rc = self._c.step(float(t), y, y_f, u, self._x, self._th)
        if rc < 0:
            self._sync()
            raise _error(rc, self, None, np.array([t]), y[None, :], y_f[None, :], u[None, :])
        self.t = float(t)
        self._sa = (y if self.spec.adaptation == "measured" else y_f).copy()
        return bool(rc & FLAG_PROJECTION), bool(rc & FLAG_CLIPPED)

    def run(self, t, y, y_f, u, progress=None):
        """The whole record in chunks of the C batch run (GIL released); between
        chunks Ctrl-C is honoured with the samples done so far, and ``progress`` (share done)
        is told (with it, at least 20 chunks: the same numbers, the state carries over)."""
        mdl = self.spec.model
        N = len(t)
        xs, ths, errs = result_arrays(mdl, N)
        flags = np.zeros(N, dtype=np.uint8)
        c = np.ascontiguousarray
        t, y, y_f, u = (c(a, dtype=np.float64) for a in (t, y, y_f, u))
        chunk = max(256, min(65536, 4_000_000 // (mdl.n * mdl.n + mdl.q)))
        if progress is not None:
            chunk = min(chunk, max(256, -(-N // 20)))
        done_total = 0

        def partial(k):
            return (xs[:k], ths[:k], errs[:k], (flags[:k] & FLAG_PROJECTION).astype(bool), (flags[:k] & FLAG_CLIPPED).astype(bool))

        try:
            for a in range(0, N, chunk):
                b = min(N, a + chunk)
                rc, done = self._c.run(b - a, t[a:b], y[a:b], y_f[a:b], u[a:b], xs[a:b], ths[a:b], errs[a:b], flags[a:b])
                if rc != OK:
                    k = a + done
                    self._sync()
                    err = _error(rc, self, k, t, y, y_f, u)
                    if isinstance(err, DivergenceError):
                        err.arrays = partial(k)
                    raise err
                done_total = b
                if progress is not None and b < N:
                    progress(b / N)
        except KeyboardInterrupt:
            self._sync()
            k = done_total
            stop = FitInterrupted(f"interrupted at t = {float(t[min(k, N - 1)]):g} s (sample {k + 1})", k, float(t[min(k, N - 1)]))
            stop.arrays = partial(k)
            raise stop from None
        self._sync()
        return partial(N)

    def _sync(self) -> None:
        self._c.get_state(self._state)
        self._set_from_flat(self._state)

    def _set_from_flat(self, s: np.ndarray) -> None:
        mdl = self.spec.model
        n, q, p = mdl.n, mdl.q, mdl.p
        self.t = float(s[1]) if s[0] else None
        self._x[:] = s[2 : 2 + n]
        self._th[:] = s[2 + n : 2 + n + q]
        self._sa = s[2 + n + q + p : 2 + n + q + 2 * p].copy() if s[0] else None

    def get_state(self) -> np.ndarray:
        self._c.get_state(self._state)
        return self._state.copy()

    def set_state(self, s: np.ndarray) -> None:
        s = np.ascontiguousarray(s, dtype=np.float64)
        if self._c.set_state(s) != OK:
            raise DataError("observer state contains a value that is not finite")
        self._set_from_flat(s)

    def copy(self) -> "CCore":
        return CCore(self.spec, _core_obj=self._c.copy(), reference=self.reference)


def _error(rc: int, core: CCore, index: int | None, t, y, y_f, u) -> Exception:
    """The exception for a failed step at sample ``index`` (None: a streaming step)."""
    k = 0 if index is None else index
    tk = float(t[k])
    where = f"t = {tk:g}" + ("" if index is None else f" (sample {index + 1})")
    if rc == ERR_TIME:
        return DataError(f"sample times must increase: {where} after t = {core.t:g}")
    if rc == ERR_NONFINITE_INPUT:
        return DataError(f"the sample at {where} contains a value that is not finite")
    if rc == ERR_NONFINITE_STATE:
        # name the quantity: replay the failing step in the NumPy reference from the kept state
        what = "an estimate became non-finite"
        if core.reference is not None:
            ref = core.reference(core.spec)
            ref.set_state(core.get_state())
            try:
                ref.advance(tk, y[k], y_f[k], u[k])
            except DivergenceError as e:
                what = e.what
        return DivergenceError(divergence_message(what, tk, index), k, tk, what=what)
    return DesignError(f"the C core failed with code {rc}")
