"""The three filters that a stream's start-up needs, in NumPy: the analog Butterworth low-pass
in state space (the causal prefilter), Welch's power spectral density (the outputs' band) and
the Savitzky-Golay filter (the equation-error estimate of the plant's speed, the smoothing
prefilter).

Why not scipy.signal: importing it takes about 0.7 s (it loads scipy.stats and parses
docstrings), a sixth of the time a million-sample `adaptid stream` takes with the choices left to
the data. Each function here computes what scipy.signal's function of the same name computes
with the arguments used in adaptid (tests/test_filters.py checks them against scipy.signal to
1e-12); scipy.signal is still used, on use, by the zero-phase Butterworth of a fit.
"""

from __future__ import annotations

from math import factorial

import numpy as np


def butterworth_lowpass(order: int, cutoff_rad_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(F, G, H, D) of the analog Butterworth low-pass of ``order`` with cutoff ``cutoff_rad_s``
    (rad/s): the poles w_c exp(i pi (2k + N + 1) / 2N), k = 0..N-1, no zeros, unit gain at DC, in
    controllable canonical form (as scipy.signal.butter(..., analog=True, output="zpk") and
    zpk2ss give it)."""
    N = int(order)
    m = np.arange(-N + 1, N, 2)
    poles = -np.exp(1j * np.pi * m / (2 * N)) * cutoff_rad_s
    den = np.poly(poles)
    den = den.real if np.allclose(den.imag, 0.0, rtol=0.0, atol=1e-12 * np.abs(den).max()) else den
    k = float(cutoff_rad_s) ** N
    F = np.zeros((N, N))
    F[0] = -den[1:] / den[0]
    F[1:, :-1] = np.eye(N - 1)
    G = np.zeros((N, 1))
    G[0, 0] = 1.0
    H = np.zeros((1, N))
    H[0, -1] = k / den[0]
    return F, G, H, 0.0


def welch(x: np.ndarray, fs: float, nperseg: int) -> tuple[np.ndarray, np.ndarray]:
    """(f, Pxx): the one-sided power spectral density of each column of x (N, c) by Welch's
    method: periodic Hann windows of ``nperseg`` samples overlapping by half, each segment's mean
    removed, the squared spectra averaged, density scaling (scipy.signal.welch's defaults)."""
    x = np.asarray(x, dtype=float)
    N = x.shape[0]
    nperseg = int(min(nperseg, N))
    step = nperseg - nperseg // 2
    count = (N - nperseg // 2) // step
    w = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(nperseg) / nperseg)
    scale = 1.0 / (fs * float(np.sum(w * w)))
    P = np.zeros((nperseg // 2 + 1,) + x.shape[1:])
    for s in range(count):
        seg = x[s * step : s * step + nperseg]
        seg = seg - seg.mean(axis=0)
        P += np.abs(np.fft.rfft(seg * w.reshape((-1,) + (1,) * (x.ndim - 1)), axis=0)) ** 2
    P *= scale / max(count, 1)
    if nperseg % 2:
        P[1:] *= 2.0
    else:
        P[1:-1] *= 2.0
    return np.fft.rfftfreq(nperseg, 1.0 / fs), P


def savgol_filter(x: np.ndarray, window: int, order: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """The Savitzky-Golay filter of each column of x (N, c) along its first axis: at each sample
    the ``deriv``-th derivative of the least-squares polynomial of ``order`` over the ``window``
    samples centred on it; the first and last window // 2 samples from the polynomial fitted to
    the first and the last window (scipy.signal.savgol_filter's mode "interp")."""
    x = np.asarray(x, dtype=float)
    N, half = x.shape[0], window // 2
    if window > N:
        raise ValueError(f"the window ({window}) is longer than the record ({N} samples)")
    pos = np.arange(-half, window - half, dtype=float)
    A = pos ** np.arange(order + 1).reshape(-1, 1)
    target = np.zeros(order + 1)
    target[deriv] = factorial(deriv) / delta**deriv
    c, *_ = np.linalg.lstsq(A, target, rcond=None)  # the weights of the window's samples
    flat = x.reshape(N, -1)
    y = np.empty_like(flat)
    windows = np.lib.stride_tricks.sliding_window_view(flat, window, axis=0)  # (N - window + 1, c, window)
    y[half : N - window + half + 1] = windows @ c
    i = np.arange(window, dtype=float)
    for lo, hi, first, last in ((0, window, 0, half), (N - window, N, N - window + half + 1, N)):
        poly = np.polyfit(i, flat[lo:hi], order)  # (order + 1, c), highest power first
        for _ in range(deriv):
            poly = poly[:-1] * np.arange(len(poly) - 1, 0, -1).reshape(-1, 1)
        at = np.arange(first - lo, last - lo, dtype=float).reshape(-1, 1)
        y[first:last] = (at ** np.arange(len(poly) - 1, -1, -1)) @ poly / delta**deriv if len(poly) else 0.0
    return y.reshape(x.shape)
