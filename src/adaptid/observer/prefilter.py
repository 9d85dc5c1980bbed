"""The recorded state estimate x^_f of Assumption 2.3 (y^_f of Assumption 3.6).

The paper assumes a recorded estimate x^_f = x - d with d bounded and says no
more. adaptid offers four ways to make it from the measurements:

* ``auto`` (the default): chosen from the data by the fit (identify/auto.py);
* ``none``: x^_f is the measurement itself;
* ``butterworth``: zero-phase (forward-backward) Butterworth low-pass of a
  given order and cutoff, for recorded data (NOTES §3);
* ``savgol``: Savitzky-Golay smoothing (window in samples, polynomial order);
* ``causal-butterworth``: the same Butterworth run forward only, usable on a
  stream.

By default (``inputs = true``) the same filter F is applied to the input u
as well. F is linear and time invariant, so it commutes with the plant:
F x obeys (F x)' = A (F x) + B (F u) exactly, and the observer sees a pair
(x^_f, u_f) with no attenuation or lag bias between them. With
``inputs = false`` only the measurements are filtered, as the paper's
Assumption 2.3 reads; a filter then biases the estimates wherever it
attenuates or delays the signal (docs/theory.md).

The zero-phase filters have transients at both ends of the record; ``trim``
seconds (default: the time the filter's slowest mode takes to decay by
1e-4, or half a Savitzky-Golay window) are cut from each end before the
observer runs.

The zero-phase filters need uniform sampling: non-uniform records are
interpolated onto a uniform grid at the median sample time, filtered, and
interpolated back. The causal filter is the continuous-time Butterworth
discretised exactly for each sample interval with the input linear between
samples (first-order hold), so it works for any sample times and for a stream.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, DataError, brief
from .filters import butter_sos, butterworth_lowpass, savgol_filter, sosfiltfilt

METHODS = ("auto", "none", "butterworth", "savgol", "causal-butterworth")
CUTOFF_HZ_RANGE = (1e-9, 1e9)  # a Butterworth cutoff beyond it under- or overflows the analog filter's
# gain (2 pi f)^order; the fit checks it against the record too (prepare: 1 / length <= f < Nyquist)
CUTOFF_HZ_TEXT = "[1e-9, 1e9] Hz"


@dataclass(frozen=True)
class PrefilterSpec:
    """Which prefilter makes x^_f, with its parameters.

    Attributes
    ----------
    method
        the prefilter: "none", "butterworth", "causal-butterworth", "savgol" ...
    cutoff_hz
        the cut-off frequency (Hz) of a Butterworth prefilter
    order
        the Butterworth order (or the Savitzky-Golay polynomial order)
    window
        the Savitzky-Golay window (samples)
    inputs
        filter u with the same filter
    trim
        seconds cut from each end; None = automatic
    """

    method: str = "none"
    cutoff_hz: float | None = None
    order: int = 4
    window: int | None = None
    inputs: bool = True
    trim: float | None = None

    def __post_init__(self) -> None:
        if self.trim is not None and not (np.isfinite(self.trim) and self.trim >= 0):
            raise ConfigError(f"prefilter.trim must be a number of seconds >= 0, got {brief(self.trim)}")
        if self.method not in METHODS:
            raise ConfigError(f"prefilter.method must be one of {', '.join(METHODS)}; got {brief(self.method)}")
        if self.method in ("butterworth", "causal-butterworth"):
            if self.cutoff_hz is None:
                raise ConfigError(f"prefilter.cutoff_hz is required for method {self.method!r}")
            if not (np.isfinite(self.cutoff_hz) and self.cutoff_hz > 0):
                raise ConfigError(f"prefilter.cutoff_hz must be > 0, got {brief(self.cutoff_hz)}")
            if not CUTOFF_HZ_RANGE[0] <= self.cutoff_hz <= CUTOFF_HZ_RANGE[1]:
                raise ConfigError(f"prefilter.cutoff_hz must be in {CUTOFF_HZ_TEXT}, got {self.cutoff_hz:g}")
            if not (1 <= self.order <= 10):
                raise ConfigError(f"prefilter.order must be between 1 and 10 for Butterworth, got {self.order}")
        if self.method == "savgol":
            if self.window is None:
                raise ConfigError("prefilter.window (samples, odd) is required for method 'savgol'")
            if self.window < 3 or self.window % 2 == 0:
                raise ConfigError(f"prefilter.window must be an odd number >= 3, got {self.window}")
            if not (0 <= self.order < self.window):
                raise ConfigError(f"prefilter.order must be >= 0 and < window = {self.window}, got {self.order}")

    @property
    def causal(self) -> bool:
        """True when the filter can run sample by sample (stream)."""
        return self.method in ("none", "causal-butterworth")

    @property
    def resolved(self) -> bool:
        """False for "auto", which auto.resolve turns into a concrete filter from the data."""
        return self.method != "auto"

    def edge_seconds(self, dt: float) -> float:
        """Seconds cut from each end of a record (zero-phase filters only)."""
        if self.causal:
            return 0.0
        if self.trim is not None:
            return float(self.trim)
        if self.method == "butterworth":
            # slowest pole of an order-N Butterworth: Re = -w_c sin(pi / (2N)); decay by 1e-4
            return float(np.log(1e4) / (2 * np.pi * self.cutoff_hz * np.sin(np.pi / (2 * self.order))))
        return 0.5 * (int(self.window) - 1) * dt  # savgol


@dataclass(frozen=True, eq=False)
class Prefiltered:
    """A record after the prefilter: what the observer runs on.

    ``keep`` selects the samples of the original record that remain after
    trimming; y is the raw measurement, y_f the recorded estimate, u the
    input (filtered when the prefilter filters inputs).
    """

    t: np.ndarray
    y: np.ndarray
    y_f: np.ndarray
    u: np.ndarray
    keep: np.ndarray  # bool (N,) over the original samples


def prepare(spec: PrefilterSpec, t: np.ndarray, y: np.ndarray, u: np.ndarray) -> Prefiltered:
    """Filter a whole record, filter u too when configured, and trim the edges."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    if not spec.resolved:
        raise ConfigError('prefilter.method = "auto" is chosen from the data by the fit (auto.resolve)')
    if spec.method == "none":
        return Prefiltered(t, y, y.copy(), u, np.ones(len(t), dtype=bool))
    p = y.shape[1]
    if spec.method == "causal-butterworth":  # the very code a stream runs
        check_cutoff(spec, t)
        f = StreamPrefilter(spec, p, u.shape[1])
        y_f = np.empty_like(y)
        u_f = np.empty_like(u)
        for k in range(len(t)):
            y_f[k], u_f[k] = f.step(float(t[k]), y[k], u[k])
        if not (np.all(np.isfinite(y_f)) and np.all(np.isfinite(u_f))):
            raise DataError("the causal-butterworth prefilter overflows on this record: its values are too large")
        return Prefiltered(t, y, y_f, u_f, np.ones(len(t), dtype=bool))
    sig = np.hstack([y, u]) if spec.inputs else y
    with np.errstate(all="ignore"):
        out = apply(spec, t, sig)
    if not np.all(np.isfinite(out)):
        raise DataError(f"the {spec.method} prefilter overflows on this record: its values are too large")
    y_f = out[:, :p]
    u_f = out[:, p:] if spec.inputs else u
    edge = spec.edge_seconds(float(np.median(np.diff(t))))
    keep = (t >= t[0] + edge - 1e-12) & (t <= t[-1] - edge + 1e-12)
    if keep.sum() < 2 or t[keep][-1] - t[keep][0] < 2 * edge:
        raise DataError(
            f"the record ({t[-1] - t[0]:g} s) is too short for the prefilter: it cuts {edge:.3g} s of edge "
            "transients from each end (prefilter.trim)"
        )
    return Prefiltered(t[keep], y[keep], y_f[keep], u_f[keep], keep)


def apply(spec: PrefilterSpec, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Filter a whole record y (N, k) sampled at times t (N,); returns x^_f (N, k)."""
    y = np.asarray(y, dtype=float)
    if spec.method == "none":
        return y.copy()
    if spec.method == "causal-butterworth":
        check_cutoff(spec, np.asarray(t, dtype=float))
        # the whole record as one block: the same arithmetic as sample by sample (CausalButterworth.block)
        return CausalButterworth(spec.order, float(spec.cutoff_hz), y.shape[1]).block(np.asarray(t, dtype=float), y)
    t = np.asarray(t, dtype=float)
    dt = np.diff(t)
    h = float(np.median(dt))
    uniform = np.all(np.abs(dt - h) <= 1e-4 * max(h, 1e-300))  # clock times near 1e9 s round intervals by ~1e-5
    if uniform:
        tu, yu = t, y
    else:
        tu = t[0] + h * np.arange(int(np.floor((t[-1] - t[0]) / h + 1e-9)) + 1)
        yu = np.column_stack([np.interp(tu, t, y[:, i]) for i in range(y.shape[1])])
    if spec.method == "butterworth":
        nyq = 0.5 / h
        if spec.cutoff_hz >= nyq:
            raise ConfigError(
                f"prefilter.cutoff_hz = {spec.cutoff_hz:g} must be below the Nyquist frequency {nyq:.6g} Hz of the data"
            )
        sos = butter_sos(spec.order, spec.cutoff_hz, 1.0 / h)  # as scipy.signal's (observer/filters.py)
        padlen = 3 * (2 * len(sos) + 1)
        if len(tu) <= padlen:
            raise DataError(f"the record has {len(tu)} samples; the zero-phase Butterworth needs more than {padlen}")
        check_cutoff(spec, t)
        try:
            yf = sosfiltfilt(sos, yu, axis=0)
        except (np.linalg.LinAlgError, ValueError):  # poles that round to 1: a cutoff far below the sample rate
            raise ConfigError(
                f"prefilter.cutoff_hz = {spec.cutoff_hz:g} Hz is too far below the sample rate {1.0 / h:.6g} Hz for a "
                f"Butterworth of order {spec.order} in double precision: raise it, or lower prefilter.order"
            ) from None
    else:  # savgol
        if len(tu) < spec.window:
            raise DataError(f"the record has {len(tu)} samples, fewer than prefilter.window = {spec.window}")
        yf = savgol_filter(yu, spec.window, spec.order)
    if uniform:
        return yf
    return np.column_stack([np.interp(t, tu, yf[:, i]) for i in range(y.shape[1])])


def check_cutoff(spec: PrefilterSpec, t: np.ndarray) -> None:
    """A Butterworth cutoff checked against the record sampled at times t: at least 1 / its
    length (below, the filter leaves little more than the record's mean) and, for the causal
    filter, below the Nyquist frequency (the zero-phase one checks that itself)."""
    if spec.method not in ("butterworth", "causal-butterworth") or len(t) < 2:
        return
    fc = float(spec.cutoff_hz)
    T = float(t[-1] - t[0])
    if fc * T < 1.0:
        raise ConfigError(
            f"prefilter.cutoff_hz = {fc:g} Hz is below 1 / the record's length ({1.0 / T:.3g} Hz for {T:.6g} s): "
            "the filter would leave little more than the record's mean"
        )
    nyq = 0.5 / float(np.median(np.diff(t)))
    if spec.method == "causal-butterworth" and fc >= nyq:
        raise ConfigError(f"prefilter.cutoff_hz = {fc:g} Hz must be below the Nyquist frequency {nyq:.6g} Hz of the data")


def round_intervals(h):
    """Intervals rounded to 30 bits of mantissa (1e-9 relative, half to even), as the causal
    prefilter discretizes them (CausalButterworth.block; the generated C, outputs/codegen.py)."""
    mant, ex = np.frexp(h)
    return np.ldexp(np.round(mant * 2.0**30) / 2.0**30, ex)


class CausalButterworth:
    """Continuous-time Butterworth low-pass, exact per interval with first-order hold.

    ``step(t, v)`` takes one sample and returns the filtered value; the first
    sample starts the filter at steady state (output = input).
    """

    def __init__(self, order: int, cutoff_hz: float, channels: int) -> None:
        F, G, H, D = butterworth_lowpass(order, 2 * np.pi * cutoff_hz)
        self.F = np.asarray(F, dtype=float)
        self.G = np.asarray(G, dtype=float)[:, 0]
        self.H = np.asarray(H, dtype=float)[0]
        self.D = float(np.asarray(D).ravel()[0])
        self.channels = channels
        self._cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.reset()

    def reset(self) -> None:
        self.t: float | None = None
        self.v: np.ndarray | None = None
        self.z = np.zeros((self.F.shape[0], self.channels))

    def _discrete(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        key = float(h)
        hit = self._cache.get(key)
        if hit is None:
            N = self.F.shape[0]
            Maug = np.zeros((N + 2, N + 2))
            Maug[:N, :N] = self.F
            Maug[:N, N] = self.G
            Maug[N, N + 1] = 1.0 / h
            import scipy.linalg

            E = scipy.linalg.expm(Maug * h)
            hit = (E[:N, :N], E[:N, N], E[:N, N + 1])
            if len(self._cache) < 64:
                self._cache[key] = hit
        return hit

    def step(self, t: float, v: np.ndarray) -> np.ndarray:
        return self.block(np.array([float(t)]), np.asarray(v, dtype=float)[None, :])[0]

    def block(self, t: np.ndarray, v: np.ndarray) -> np.ndarray:
        """:meth:`step` over the rows of (t (N,), v (N, channels)), with the same arithmetic
        however the samples are grouped: each run of equal intervals is one linear recursion per
        channel (the C core's, compiled.linear_recursion), the output sum_i H_i z_i + D v in a fixed order."""
        from .compiled import linear_recursion

        t = np.asarray(t, dtype=float)
        v = np.asarray(v, dtype=float).reshape(len(t), self.channels)
        out = np.empty_like(v)
        k = 0
        if self.t is None and len(t):  # steady state for a constant input: z = -F^-1 G v
            self.z = -np.linalg.solve(self.F, np.outer(self.G, v[0]))
            self.t, self.v = float(t[0]), v[0].copy()
            out[0] = self._output(self.z[None], v[:1])[0]
            k = 1
        if k == len(t):
            return out
        # each interval rounded to 30 bits of mantissa (1e-9 relative): the jitter of decimal time
        # stamps (1e-15) would give every interval its own discretization; 1e-9 of an interval
        # changes nothing here
        steps = round_intervals(np.diff(np.concatenate([[self.t], t[k:]])))
        starts = np.flatnonzero(np.concatenate([[True], steps[1:] != steps[:-1]]))
        N = self.F.shape[0]
        for a, b in zip(starts, np.append(starts[1:], len(steps))):
            Phi, G1, G2 = self._discrete(steps[a])
            vv = v[k + a : k + b]
            prev = np.vstack([self.v[None, :], vv[:-1]])
            w = G1[None, :, None] * prev[:, None, :] + G2[None, :, None] * (vv - prev)[:, None, :]  # (L, N, channels)
            zs = np.empty((b - a, N, self.channels))
            for c in range(self.channels):
                zs[:, :, c] = linear_recursion(Phi, w[:, :, c], self.z[:, c])[1:]
            out[k + a : k + b] = self._output(zs, vv)
            self.z = zs[-1].copy()
            self.v = vv[-1].copy()
        self.t = float(t[-1])
        return out

    def _output(self, zs: np.ndarray, v: np.ndarray) -> np.ndarray:
        """H z + D v of each sample (zs (L, N, channels)), summed in a fixed order."""
        y = self.D * v
        for i in range(self.F.shape[0]):
            y = y + self.H[i] * zs[:, i, :]
        return y

    def get_state(self) -> dict:
        return {"t": self.t, "v": None if self.v is None else self.v.copy(), "z": self.z.copy()}

    def set_state(self, state: dict) -> None:
        self.t = state["t"]
        self.v = None if state["v"] is None else np.array(state["v"], dtype=float)
        self.z = np.array(state["z"], dtype=float)


class StreamPrefilter:
    """The causal prefilter of a stream: y, and u when ``spec.inputs``, through
    one :class:`CausalButterworth`."""

    def __init__(self, spec: PrefilterSpec, p: int, m: int) -> None:
        if spec.method != "causal-butterworth":
            raise ConfigError(f"prefilter.method = {spec.method!r} cannot run on a stream; use \"causal-butterworth\"")
        self.p = p
        self.inputs = spec.inputs
        self.filter = CausalButterworth(spec.order, float(spec.cutoff_hz), p + (m if spec.inputs else 0))

    def reset(self) -> None:
        self.filter.reset()

    def step(self, t: float, y: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One sample in, (y^_f, u_f) out."""
        if self.inputs:
            out = self.filter.step(t, np.concatenate((y, u)))
            return out[: self.p], out[self.p :]
        return self.filter.step(t, y), u

    def block(self, t: np.ndarray, y: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Samples in (t (N,), y (N, p), u (N, m)), (y^_f, u_f) out: the same as :meth:`step` on each."""
        if self.inputs:
            out = self.filter.block(t, np.hstack([y, u]))
            return out[:, : self.p], out[:, self.p :]
        return self.filter.block(t, y), np.array(u, dtype=float)

    def get_state(self) -> dict:
        return self.filter.get_state()

    def set_state(self, state: dict) -> None:
        self.filter.set_state(state)
