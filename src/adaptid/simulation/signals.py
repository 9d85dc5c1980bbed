"""Input signals for the truth simulator.

Each component adds to one input channel (1-based ``channel``, default 1):

* ``sine``      amplitude * sin(omega t + phase); omega in rad/s or freq_hz.
* ``multisine`` sum over frequencies_hz of (amplitude / sqrt(K)) sin(2 pi f_k t + phi_k),
                Schroeder phases phi_k = -pi k (k - 1) / K unless phases are given.
* ``step``      amplitude for t >= time (0 before).
* ``chirp``     amplitude * sin(2 pi (f0 tau + (f1 - f0) tau^2 / (2 T))), tau = t mod T:
                a linear sweep from f0_hz to f1_hz over T = period seconds, repeated.
* ``prbs``      +-amplitude, a maximal-length binary sequence from a linear
                feedback shift register of ``bits`` bits (seeded), held for ``hold`` s.

Sines are simulated exactly through their exosystem, steps and PRBS exactly
as piecewise constants, chirps with a first-order hold on a fine grid
(truth.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError

KINDS = ("sine", "multisine", "step", "chirp", "prbs")

# taps (1-based bit positions) of maximal-length Fibonacci LFSRs
_LFSR_TAPS = {
    3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4), 9: (9, 5), 10: (10, 7),
    11: (11, 9), 12: (12, 11, 10, 4), 13: (13, 12, 11, 8), 14: (14, 13, 12, 2), 15: (15, 14), 16: (16, 15, 13, 4),
}


@dataclass(frozen=True)
class Sinusoid:
    """amplitude * sin(omega t + phase) on one channel (0-based)."""

    channel: int
    amplitude: float
    omega: float
    phase: float

    def value(self, t: np.ndarray) -> np.ndarray:
        return self.amplitude * np.sin(self.omega * t + self.phase)


@dataclass(frozen=True)
class PiecewiseConstant:
    """Right-continuous piecewise-constant signal: levels[k] on [times[k], times[k+1])."""

    channel: int
    times: np.ndarray  # switch times, increasing
    levels: np.ndarray  # level after each switch time
    before: float  # level before times[0]

    def value(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        k = np.searchsorted(self.times, t, side="right") - 1
        out = np.where(k >= 0, self.levels[np.clip(k, 0, len(self.levels) - 1)], self.before)
        return out


@dataclass(frozen=True)
class Chirp:
    """Repeated linear sweep from f0 to f1 Hz over `period` seconds."""

    channel: int
    amplitude: float
    f0: float
    f1: float
    period: float

    def value(self, t: np.ndarray) -> np.ndarray:
        tau = np.mod(np.asarray(t, dtype=float), self.period)
        return self.amplitude * np.sin(2 * np.pi * (self.f0 * tau + 0.5 * (self.f1 - self.f0) * tau * tau / self.period))

    @property
    def max_frequency(self) -> float:
        return max(abs(self.f0), abs(self.f1))


Component = Sinusoid | PiecewiseConstant | Chirp


def lfsr_sequence(bits: int, length: int, seed: int) -> np.ndarray:
    """First `length` bits (0/1) of a maximal-length LFSR with a nonzero seed state."""
    if bits not in _LFSR_TAPS:
        raise ConfigError(f"prbs bits must be between 3 and 16, got {bits}")
    state = (int(seed) % ((1 << bits) - 1)) + 1  # nonzero
    taps = _LFSR_TAPS[bits]
    out = np.empty(length, dtype=np.int8)
    for k in range(length):
        out[k] = state & 1
        fb = 0
        for tp in taps:
            fb ^= (state >> (bits - tp)) & 1
        state = (state >> 1) | (fb << (bits - 1))
    return out


def _num(spec: dict, key: str, where: str, default: float | None = None) -> float:
    if key not in spec:
        if default is None:
            raise ConfigError(f"{where}: missing key {key!r}")
        return default
    v = spec[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise ConfigError(f"{where}.{key} must be a finite number, got {v!r}")
    return float(v)


_ALLOWED = {
    "sine": {"type", "channel", "amplitude", "omega", "freq_hz", "phase"},
    "multisine": {"type", "channel", "amplitude", "frequencies_hz", "phases"},
    "step": {"type", "channel", "amplitude", "time"},
    "chirp": {"type", "channel", "amplitude", "f0_hz", "f1_hz", "period"},
    "prbs": {"type", "channel", "amplitude", "hold", "bits", "seed", "start"},
}


def make_components(specs: list[dict], m: int, t0: float, t1: float, where: str = "simulation.input") -> list[Component]:
    """Turn config tables ([[simulation.input]]) into signal components on [t0, t1]."""
    comps: list[Component] = []
    for idx, spec in enumerate(specs):
        w = f"{where}[{idx + 1}]"
        if not isinstance(spec, dict):
            raise ConfigError(f"{w} must be a table")
        kind = spec.get("type")
        if kind not in KINDS:
            raise ConfigError(f"{w}.type must be one of {', '.join(KINDS)}; got {kind!r}")
        extra = set(spec) - _ALLOWED[kind]
        if extra:
            raise ConfigError(f"{w}: unknown key {sorted(extra)[0]!r} for type {kind!r}")
        ch = spec.get("channel", 1)
        if isinstance(ch, bool) or not isinstance(ch, int) or not 1 <= ch <= m:
            raise ConfigError(f"{w}.channel must be an integer between 1 and m = {m}, got {ch!r}")
        ch -= 1
        amp = _num(spec, "amplitude", w, 1.0)
        if kind == "sine":
            if ("omega" in spec) == ("freq_hz" in spec):
                raise ConfigError(f"{w}: give exactly one of omega (rad/s) or freq_hz")
            om = _num(spec, "omega", w) if "omega" in spec else 2 * np.pi * _num(spec, "freq_hz", w)
            comps.append(Sinusoid(ch, amp, om, _num(spec, "phase", w, 0.0)))
        elif kind == "multisine":
            fr = spec.get("frequencies_hz")
            if not isinstance(fr, list) or not fr or not all(isinstance(f, (int, float)) and not isinstance(f, bool) for f in fr):
                raise ConfigError(f"{w}.frequencies_hz must be a non-empty list of numbers")
            K = len(fr)
            if "phases" in spec:
                ph = spec["phases"]
                if not isinstance(ph, list) or len(ph) != K:
                    raise ConfigError(f"{w}.phases must be a list of {K} numbers")
            else:
                ph = [-np.pi * k * (k - 1) / K for k in range(1, K + 1)]  # Schroeder
            for f, phi in zip(fr, ph):
                comps.append(Sinusoid(ch, amp / np.sqrt(K), 2 * np.pi * float(f), float(phi)))
        elif kind == "step":
            comps.append(PiecewiseConstant(ch, np.array([_num(spec, "time", w, 0.0)]), np.array([amp]), 0.0))
        elif kind == "chirp":
            f0 = _num(spec, "f0_hz", w)
            f1 = _num(spec, "f1_hz", w)
            T = _num(spec, "period", w)
            if T <= 0:
                raise ConfigError(f"{w}.period must be > 0")
            comps.append(Chirp(ch, amp, f0, f1, T))
        else:  # prbs
            hold = _num(spec, "hold", w)
            if hold <= 0:
                raise ConfigError(f"{w}.hold must be > 0")
            bits = spec.get("bits", 10)
            seed = spec.get("seed", 1)
            if isinstance(bits, bool) or not isinstance(bits, int) or isinstance(seed, bool) or not isinstance(seed, int):
                raise ConfigError(f"{w}.bits and {w}.seed must be integers")
            start = _num(spec, "start", w, t0)
            count = int(np.ceil((t1 - start) / hold)) + 1
            bitseq = lfsr_sequence(bits, max(count, 1), seed)
            times = start + hold * np.arange(len(bitseq))
            comps.append(PiecewiseConstant(ch, times, amp * (2.0 * bitseq - 1.0), 0.0))
    return comps


def evaluate(components: list[Component], t: np.ndarray, m: int) -> np.ndarray:
    """u(t) (N, m) from the components."""
    t = np.asarray(t, dtype=float)
    u = np.zeros((len(t), m))
    for c in components:
        u[:, c.channel] += c.value(t)
    return u
