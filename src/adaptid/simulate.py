"""Truth simulator: x' = A x + B u + w sampled without discretisation error.

Between consecutive event times (sample times, switch times of steps and
PRBS, and for a chirp a fine sub-grid) the augmented linear system

    d/dt [x; z; c; dc] = [[A, B C_z, I, 0], [0, S, 0, 0], [0, 0, 0, I/tau], [0, 0, 0, 0]] [x; z; c; dc]

is propagated with one matrix exponential: z is the exosystem of the
sinusoids (u_sin = C_z z, z' = S z, exact), c is the piecewise-linear rest of
B u + w over the sub-interval of length tau (steps, PRBS and w constant, the
chirp linear). So sines, multisines, steps and PRBS are simulated exactly to
rounding; a chirp is exact for its piecewise-linear interpolation on a grid
of ``chirp_substeps`` points per sample interval.

Process noise w is piecewise constant over each sample interval with
independent N(0, sigma_w^2) entries (Remark 2.4 treats w as bounded, so it is
not white in continuous time); measurement noise v is added to the sampled
first p states with N(0, sigma_v^2) entries.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg

from .errors import ConfigError
from .signals import Chirp, Component, PiecewiseConstant, Sinusoid, evaluate, make_components

if TYPE_CHECKING:
    from .config import SimulationSpec


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Samples of a simulated plant."""

    t: np.ndarray  # (N,)
    u: np.ndarray  # (N, m)
    x: np.ndarray  # (N, n) true states
    y: np.ndarray  # (N, p) measured first p states, with noise v


def _noise_std(name: str, value, size: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape != (size,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ConfigError(f"{name} must be a number >= 0 or a list of {size} numbers >= 0")
    return arr


def simulate(
    A,
    B,
    components: list[Component],
    t,
    x0,
    *,
    p: int | None = None,
    process_noise=0.0,
    measurement_noise=0.0,
    seed: int = 0,
    chirp_substeps: int = 32,
) -> SimulationResult:
    """Simulate the plant at the sample times t (N,), starting at x(t[0]) = x0."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, m = B.shape
    p = n if p is None else p
    t = np.asarray(t, dtype=float)
    x0 = np.asarray(x0, dtype=float)
    if A.shape != (n, n):
        raise ConfigError(f"truth.A must be {n}x{n}")
    if x0.shape != (n,):
        raise ConfigError(f"simulation.x0 must have {n} entries, got {x0.size}")
    if t.ndim != 1 or len(t) < 2 or not np.all(np.diff(t) > 0):
        raise ConfigError("simulation times must be at least 2 increasing values")
    sw = _noise_std("simulation.process_noise", process_noise, n)
    sv = _noise_std("simulation.measurement_noise", measurement_noise, p)
    rng = np.random.default_rng(seed)
    N = len(t)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B)) and np.all(np.isfinite(x0))):
        raise ConfigError("truth.A, truth.B and simulation.x0 must be finite")
    W = rng.standard_normal((N, n)) * sw  # w on [t_k, t_k+1)
    V = rng.standard_normal((N, p)) * sv

    components = [_snap(c, t) if isinstance(c, PiecewiseConstant) else c for c in components]
    sines = [c for c in components if isinstance(c, Sinusoid)]
    pcs = [c for c in components if isinstance(c, PiecewiseConstant)]
    chirps = [c for c in components if isinstance(c, Chirp)]
    nz = 2 * len(sines)
    S = np.zeros((nz, nz))
    Cz = np.zeros((m, nz))
    for k, s in enumerate(sines):
        S[2 * k, 2 * k + 1] = s.omega
        S[2 * k + 1, 2 * k] = -s.omega
        Cz[s.channel, 2 * k] = s.amplitude
    z = np.concatenate([[np.sin(s.omega * t[0] + s.phase), np.cos(s.omega * t[0] + s.phase)] for s in sines]) if sines else np.zeros(0)

    def chirp_value(tt: float) -> np.ndarray:
        v = np.zeros(m)
        for c in chirps:
            v[c.channel] += c.value(np.array([tt]))[0]
        return v

    def u_rest(tt: float) -> np.ndarray:
        """Non-sinusoidal part of u at tt (piecewise constants right-continuous)."""
        v = chirp_value(tt)
        for c in pcs:
            v[c.channel] += c.value(np.array([tt]))[0]
        return v

    dim = n + nz + 2 * n
    cache: dict[float, np.ndarray] = {}

    def transition(tau: float) -> np.ndarray:
        key = float(f"{tau:.13g}")
        E = cache.get(key)
        if E is None:
            Maug = np.zeros((dim, dim))
            Maug[:n, :n] = A
            Maug[:n, n : n + nz] = B @ Cz
            Maug[n : n + nz, n : n + nz] = S
            Maug[:n, n + nz : n + nz + n] = np.eye(n)
            Maug[n + nz : n + nz + n, n + nz + n :] = np.eye(n) / tau
            E = scipy.linalg.expm(Maug * tau)
            if len(cache) < 4096:
                cache[key] = E
        return E

    switch = np.unique(np.concatenate([c.times for c in pcs])) if pcs else np.zeros(0)
    X = np.empty((N, n))
    x = x0.copy()
    X[0] = x
    with np.errstate(all="ignore"):  # an overflow is reported below
        for k in range(N - 1):
            ta, tb = t[k], t[k + 1]
            inner = switch[(switch > ta) & (switch < tb)]
            if chirps:
                inner = np.union1d(inner, np.linspace(ta, tb, chirp_substeps + 1)[1:-1])
            edges = np.concatenate([[ta], inner, [tb]])
            for a, b in zip(edges[:-1], edges[1:]):
                tau = b - a
                if tau <= 1e-12 * max(1.0, abs(b)):
                    continue
                # value on [a, b): piecewise constants just after a, chirp linear from a to b
                ua = u_rest(a)
                c0 = B @ ua + W[k]
                if chirps:
                    dc = B @ (chirp_value(b) - chirp_value(a))
                else:
                    dc = np.zeros(n)
                E = transition(tau)
                x_new = E[:n, :n] @ x + E[:n, n + nz : n + nz + n] @ c0 + E[:n, n + nz + n :] @ dc
                if nz:
                    x_new += E[:n, n : n + nz] @ z
                    z = E[n : n + nz, n : n + nz] @ z
                x = x_new
            X[k + 1] = x
    if not np.all(np.isfinite(X)):
        k = int(np.argmax(~np.all(np.isfinite(X), axis=1)))
        raise ConfigError(
            f"the simulated states overflow at t = {t[k]:g} s (is truth.A stable, and are x0 and the inputs of sensible size?)"
        )
    U = evaluate(components, t, m)
    Y = X[:, :p] + V
    return SimulationResult(t=t, u=U, x=X, y=Y)


def _snap(c: PiecewiseConstant, t: np.ndarray) -> PiecewiseConstant:
    """Move switch times that miss a sample time by rounding (start + k hold against
    k / rate) onto it, so that the sampled u and the simulated input agree."""
    k = np.clip(np.searchsorted(t, c.times), 1, len(t) - 1)
    near = np.where(np.abs(t[k - 1] - c.times) < np.abs(t[k] - c.times), t[k - 1], t[k])
    tol = 1e-9 * float(np.min(np.diff(t)))
    return replace(c, times=np.where(np.abs(near - c.times) <= tol, near, c.times))


def run_simulation(sim: "SimulationSpec", A, B, p: int, *, seed: int | None = None) -> SimulationResult:
    """Simulate a [simulation] table of a configuration (config.SimulationSpec)."""
    t = sim.times
    m = np.asarray(B).shape[1]
    comps = make_components(list(sim.inputs), m, float(t[0]), float(t[-1]))
    return simulate(
        A,
        B,
        comps,
        t,
        sim.x0,
        p=p,
        process_noise=sim.process_noise,
        measurement_noise=sim.measurement_noise,
        seed=sim.seed if seed is None else seed,
    )
