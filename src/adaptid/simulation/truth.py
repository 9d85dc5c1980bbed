"""Truth simulator: x' = A x + B u + w sampled without discretisation error (the recursion in lti.py).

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

import numpy as np

from ..errors import ConfigError
from .lti import recursion_varying
from .signals import Chirp, Component, PiecewiseConstant, Sinusoid, evaluate, make_components


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Samples of a simulated plant.

    Attributes
    ----------
    t
        (N,)
    u
        (N, m)
    x
        (N, n) true states
    y
        (N, p) measured first p states, with noise v
    """

    t: np.ndarray
    u: np.ndarray
    x: np.ndarray
    y: np.ndarray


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
    N = len(t)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B)) and np.all(np.isfinite(x0))):
        raise ConfigError("truth.A, truth.B and simulation.x0 must be finite")
    W, V = _noise(seed, N, sw, sv)  # w on [t_k, t_k+1); v at t_k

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

    # the event grid: sample times, switch times inside the record, chirp sub-steps
    events = [t]
    if pcs:
        sw_ = np.concatenate([c.times for c in pcs])
        events.append(sw_[(sw_ > t[0]) & (sw_ < t[-1])])
    if chirps:
        frac = np.arange(1, chirp_substeps) / chirp_substeps
        events.append((t[:-1, None] + np.diff(t)[:, None] * frac[None, :]).ravel())
    grid = np.unique(np.concatenate(events))
    keep = np.concatenate([[True], np.diff(grid) > 1e-12 * np.maximum(1.0, np.abs(grid[1:]))])
    grid = grid[keep | np.isin(grid, t)]
    a, b = grid[:-1], grid[1:]
    tau = b - a
    k_of = np.searchsorted(t, a, side="right") - 1  # sample interval of each sub-interval
    # values on [a, b): sinusoids through their exosystem state at a (closed form),
    # piecewise constants just after a, w of the sample interval, the chirp linear from a to b
    Z = np.zeros((len(a), nz))
    for k, s in enumerate(sines):
        Z[:, 2 * k] = np.sin(s.omega * a + s.phase)
        Z[:, 2 * k + 1] = np.cos(s.omega * a + s.phase)
    U_pc = np.zeros((len(a), m))
    for c in pcs:
        U_pc[:, c.channel] += c.value(a)
    U_ch_a = np.zeros((len(a), m))
    U_ch_b = np.zeros((len(a), m))
    for c in chirps:
        U_ch_a[:, c.channel] += c.value(a)
        U_ch_b[:, c.channel] += c.value(b)
    C0 = (U_pc + U_ch_a) @ B.T + W[k_of]
    DC = (U_ch_b - U_ch_a) @ B.T

    import scipy.linalg  # imported on use (slow to import)

    dim = n + nz + 2 * n
    keys = _round_relative(tau, 13)
    uniq, inverse = np.unique(keys, return_inverse=True)
    Phis = np.empty((len(uniq), n, n))
    F = np.empty((len(a), n))
    with np.errstate(all="ignore"):  # an overflow is reported below
        for g, key in enumerate(uniq):
            Maug = np.zeros((dim, dim))
            Maug[:n, :n] = A
            Maug[:n, n : n + nz] = B @ Cz
            Maug[n : n + nz, n : n + nz] = S
            Maug[:n, n + nz : n + nz + n] = np.eye(n)
            Maug[n + nz : n + nz + n, n + nz + n :] = np.eye(n) / key
            E = scipy.linalg.expm(Maug * key)
            sel = inverse == g
            Phis[g] = E[:n, :n]
            F[sel] = Z[sel] @ E[:n, n : n + nz].T + C0[sel] @ E[:n, n + nz : n + nz + n].T + DC[sel] @ E[:n, n + nz + n :].T
        sample_at = np.isin(b, t)
        X = np.empty((N, n))
        X[0] = x0
        X[1:] = recursion_varying(Phis, inverse, F, x0)[1:][sample_at]  # lti.py: in C on one grid
    if not np.all(np.isfinite(X)):
        k = int(np.argmax(~np.all(np.isfinite(X), axis=1)))
        raise ConfigError(
            f"the simulated states overflow at t = {t[k]:g} s (is truth.A stable, and are x0 and the inputs of sensible size?)"
        )
    U = evaluate(components, t, m)
    Y = X[:, :p] + V
    return SimulationResult(t=t, u=U, x=X, y=Y)


def _round_relative(v: np.ndarray, digits: int) -> np.ndarray:
    """v (> 0) rounded to ``digits`` significant digits (equal interval lengths share one exponential)."""
    if np.ptp(v) == 0.0:
        return v.copy()
    e = 10.0 ** (np.floor(np.log10(v)) - (digits - 1))
    return np.round(v / e) * e


def measurement_noise_only(clean: SimulationResult, sv, seed: int) -> SimulationResult:
    """``clean`` (a simulation without noise) with the measurement noise that
    :func:`simulate` draws for ``seed`` when there is no process noise: the same
    random numbers, so the result equals simulate(..., seed=seed)."""
    N, n = clean.x.shape
    p = clean.y.shape[1]
    _, V = _noise(seed, N, np.zeros(n), _noise_std("simulation.measurement_noise", sv, p))
    return replace(clean, y=clean.x[:, :p] + V)


def _noise(seed: int, N: int, sw: np.ndarray, sv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The process noise W (N, n) and measurement noise V (N, p) of a seed, in this one order."""
    rng = np.random.default_rng(seed)
    W = rng.standard_normal((N, len(sw))) * sw
    V = rng.standard_normal((N, len(sv))) * sv
    return W, V


def _snap(c: PiecewiseConstant, t: np.ndarray) -> PiecewiseConstant:
    """Move switch times that miss a sample time by rounding (start + k hold against
    k / rate) onto it, so that the sampled u and the simulated input agree."""
    k = np.clip(np.searchsorted(t, c.times), 1, len(t) - 1)
    near = np.where(np.abs(t[k - 1] - c.times) < np.abs(t[k] - c.times), t[k - 1], t[k])
    tol = 1e-9 * float(np.min(np.diff(t)))
    return replace(c, times=np.where(np.abs(near - c.times) <= tol, near, c.times))


def run_simulation(sim, A, B, p: int, *, seed: int | None = None, bias: bool = False) -> SimulationResult:
    """Simulate a [simulation] table of a configuration (``sim``: an inputs.config.SimulationSpec,
    or anything with its times, inputs, x0, process_noise, measurement_noise and seed); with
    ``bias`` the last column of B multiplies the constant input 1 (ModelStructure.with_bias)."""
    t = sim.times
    m = np.asarray(B).shape[1]
    comps = make_components(list(sim.inputs), m - 1 if bias else m, float(t[0]), float(t[-1]))
    if bias:
        comps.append(PiecewiseConstant(m - 1, np.array([float(t[0])]), np.array([1.0]), 0.0))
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
