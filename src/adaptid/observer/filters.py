"""The filters that a fit and a stream's start-up need, in NumPy: the analog Butterworth low-pass
in state space (the causal prefilter), the digital Butterworth in second-order sections and its
forward-backward (zero-phase) application (a fit's prefilter), Welch's power spectral density
(the outputs' band) and the Savitzky-Golay filter (the equation-error estimate of the plant's
speed, the smoothing prefilter).

Why not scipy.signal: importing it takes about 0.7 s (it loads scipy.stats and parses
docstrings), a sixth of the time a million-sample `adaptid stream` takes with the choices left to
the data, and a large part of a one-recording `adaptid fit`'s wall time (each worker of a fleet
pays it too). Each function here computes what scipy.signal's function of the same name computes
with the arguments used in adaptid (tests/test_filters.py checks them against scipy.signal).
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


def butter_sos(order: int, cutoff_hz: float, fs: float) -> np.ndarray:
    """(sections, 6) [b0 b1 b2 1 a1 a2] of the digital Butterworth low-pass of ``order`` with cutoff
    ``cutoff_hz`` at the sample rate ``fs``, as scipy.signal.butter(order, cutoff_hz, fs=fs,
    output="sos") gives it up to the order of the sections: the analog poles at the
    pre-warped cutoff 2 fs tan(pi fc / fs) mapped by the bilinear transform, every zero at
    z = -1, a conjugate pair of poles per section (the real pole of an odd order alone), unit
    gain at DC, the gain in the first section."""
    N = int(order)
    m = np.arange(-N + 1, N, 2)
    warped = 2.0 * fs * np.tan(np.pi * cutoff_hz / fs)
    s = -np.exp(1j * np.pi * m / (2 * N)) * warped  # the analog poles (scipy.signal.buttap, lp2lp)
    z = (2.0 * fs + s) / (2.0 * fs - s)  # the bilinear transform of each pole
    upper = sorted((p for p in z if p.imag > 1e-14 * abs(p)), key=lambda p: abs(p))
    real = [p.real for p in z if abs(p.imag) <= 1e-14 * abs(p)]
    sections = [[1.0, 2.0, 1.0, 1.0, -2.0 * p.real, abs(p) ** 2] for p in upper]
    sections += [[1.0, 1.0, 0.0, 1.0, -p, 0.0] for p in real]
    sos = np.array(sections, dtype=float)
    # unit gain at DC: each section's gain there is sum(b) / sum(a)
    sos[0, :3] *= np.prod(sos[:, 3:].sum(axis=1) / sos[:, :3].sum(axis=1))
    return sos


def _sections_run(sos: np.ndarray, x: np.ndarray, scale: float) -> np.ndarray:
    """The sections one after the other over x (N,), each in the transposed direct form II whose
    two delays are its states (as scipy.signal.sosfilt keeps them): y = z1 + b0 u,
    z1+ = -a1 z1 + z2 + (b1 - a1 b0) u, z2+ = -a2 z1 + (b2 - a2 b0) u, run through the C core's
    linear recursion; each started from its steady state for the constant input ``scale`` times
    the DC gain of the sections before it (scipy.signal.sosfilt_zi)."""
    from .compiled import linear_recursion

    for b0, b1, b2, _, a1, a2 in sos:
        F = np.array([[-a1, 1.0], [-a2, 0.0]])
        G = np.array([b1 - a1 * b0, b2 - a2 * b0])
        z0 = np.linalg.solve(np.eye(2) - F, G) * scale  # the states' steady state for this input
        z = linear_recursion(F, np.outer(x[:-1], G), z0)
        x = z[:, 0] + b0 * x
        scale *= (b0 + b1 + b2) / (1.0 + a1 + a2)
    return x


def sosfiltfilt(sos: np.ndarray, x: np.ndarray, axis: int = 0) -> np.ndarray:
    """The sections applied forward and backward along ``axis`` (zero phase), as
    scipy.signal.sosfiltfilt(sos, x, axis) with its defaults: the record extended at each end by
    its odd reflection of padlen samples, each pass started from the sections' steady state for
    the first sample it sees (sosfilt_zi), the extension cut off (the same arithmetic up to
    rounding)."""
    x = np.moveaxis(np.asarray(x, dtype=float), axis, 0)
    N = x.shape[0]
    padlen = 3 * (2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum())))
    if N <= padlen:
        raise ValueError(f"the input must be longer than padlen = {padlen}")
    flat = x.reshape(N, -1)
    out = np.empty_like(flat)
    for c in range(flat.shape[1]):
        v = flat[:, c]
        ext = np.concatenate([2 * v[0] - v[padlen:0:-1], v, 2 * v[-1] - v[-2 : -padlen - 2 : -1]])
        fwd = _sections_run(sos, ext, ext[0])
        back = _sections_run(sos, fwd[::-1].copy(), fwd[-1])[::-1]
        out[:, c] = back[padlen:-padlen]
    return np.moveaxis(out.reshape(x.shape), 0, axis)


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
