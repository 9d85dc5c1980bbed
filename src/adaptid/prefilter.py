"""The recorded state estimate x^_f of Assumption 2.3 (y^_f of Assumption 3.6).

The paper assumes a recorded estimate x^_f = x - d with d bounded and says no
more. adaptid offers four ways to make it from the measurements:

* ``none``: x^_f is the measurement itself;
* ``butterworth``: zero-phase (forward-backward) Butterworth low-pass of a
  given order and cutoff, for recorded data (NOTES §3);
* ``savgol``: Savitzky-Golay smoothing (window in samples, polynomial order);
* ``causal-butterworth``: the same Butterworth run forward only, usable on a
  stream; it lags the signal and so biases the estimates more.

The zero-phase filters need uniform sampling: non-uniform records are
interpolated onto a uniform grid at the median sample time, filtered, and
interpolated back. The causal filter is the continuous-time Butterworth
discretised exactly for each sample interval with the input linear between
samples (first-order hold), so it works for any sample times and for a stream.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal

from .errors import ConfigError, DataError

METHODS = ("none", "butterworth", "savgol", "causal-butterworth")


@dataclass(frozen=True)
class PrefilterSpec:
    """Which prefilter makes x^_f, with its parameters."""

    method: str = "none"
    cutoff_hz: float | None = None
    order: int = 4
    window: int | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"prefilter.method must be one of {', '.join(METHODS)}; got {self.method!r}")
        if self.method in ("butterworth", "causal-butterworth"):
            if self.cutoff_hz is None:
                raise ConfigError(f"prefilter.cutoff_hz is required for method {self.method!r}")
            if not (np.isfinite(self.cutoff_hz) and self.cutoff_hz > 0):
                raise ConfigError(f"prefilter.cutoff_hz must be > 0, got {self.cutoff_hz}")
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


def apply(spec: PrefilterSpec, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Filter a whole record y (N, k) sampled at times t (N,); returns x^_f (N, k)."""
    y = np.asarray(y, dtype=float)
    if spec.method == "none":
        return y.copy()
    if spec.method == "causal-butterworth":
        f = CausalButterworth(spec.order, float(spec.cutoff_hz), y.shape[1])
        out = np.empty_like(y)
        for k in range(len(t)):
            out[k] = f.step(float(t[k]), y[k])
        return out
    t = np.asarray(t, dtype=float)
    dt = np.diff(t)
    h = float(np.median(dt))
    uniform = np.all(np.abs(dt - h) <= 1e-9 * max(h, 1e-300))
    if uniform:
        tu, yu = t, y
    else:
        tu = t[0] + h * np.arange(int(np.floor((t[-1] - t[0]) / h + 1e-9)) + 1)
        yu = np.column_stack([np.interp(tu, t, y[:, i]) for i in range(y.shape[1])])
    if spec.method == "butterworth":
        nyq = 0.5 / h
        if spec.cutoff_hz >= nyq:
            raise ConfigError(
                f"prefilter.cutoff_hz = {spec.cutoff_hz} must be below the Nyquist frequency {nyq:.6g} Hz of the data"
            )
        sos = scipy.signal.butter(spec.order, spec.cutoff_hz, btype="low", fs=1.0 / h, output="sos")
        padlen = 3 * (2 * len(sos) + 1)
        if len(tu) <= padlen:
            raise DataError(f"the record has {len(tu)} samples; the zero-phase Butterworth needs more than {padlen}")
        yf = scipy.signal.sosfiltfilt(sos, yu, axis=0)
    else:  # savgol
        if len(tu) < spec.window:
            raise DataError(f"the record has {len(tu)} samples, fewer than prefilter.window = {spec.window}")
        yf = scipy.signal.savgol_filter(yu, spec.window, spec.order, axis=0)
    if uniform:
        return yf
    return np.column_stack([np.interp(t, tu, yf[:, i]) for i in range(y.shape[1])])


class CausalButterworth:
    """Continuous-time Butterworth low-pass, exact per interval with first-order hold.

    ``step(t, v)`` takes one sample and returns the filtered value; the first
    sample starts the filter at steady state (output = input).
    """

    def __init__(self, order: int, cutoff_hz: float, channels: int) -> None:
        z, p, k = scipy.signal.butter(order, 2 * np.pi * cutoff_hz, btype="low", analog=True, output="zpk")
        F, G, H, D = scipy.signal.zpk2ss(z, p, k)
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
            E = scipy.linalg.expm(Maug * h)
            hit = (E[:N, :N], E[:N, N], E[:N, N + 1])
            if len(self._cache) < 64:
                self._cache[key] = hit
        return hit

    def step(self, t: float, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        if self.t is None:
            # steady state for a constant input: z = -F^-1 G v
            self.z = -np.linalg.solve(self.F, np.outer(self.G, v))
        else:
            Phi, G1, G2 = self._discrete(t - self.t)
            self.z = Phi @ self.z + np.outer(G1, self.v) + np.outer(G2, v - self.v)
        self.t = t
        self.v = v.copy()
        return self.H @ self.z + self.D * v

    def get_state(self) -> dict:
        return {"t": self.t, "v": None if self.v is None else self.v.copy(), "z": self.z.copy()}

    def set_state(self, state: dict) -> None:
        self.t = state["t"]
        self.v = None if state["v"] is None else np.array(state["v"], dtype=float)
        self.z = np.array(state["z"], dtype=float)
