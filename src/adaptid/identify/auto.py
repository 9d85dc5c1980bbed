"""Choices that a configuration may leave to adaptid, made from the data.

Whatever the configuration leaves out is picked here, and reported (FitResult.picked,
estimates.json "picked", printed by ``adaptid fit``):

* the prefilter (``method = "auto"``, the default): none when the
  measurements show no noise; otherwise a zero-phase Butterworth of order 4 at
  1.5 times the input's band (the frequency below which 99 % of the input's power
  lies), on y and u, capped at 0.4 x Nyquist. The noise is estimated from the
  fourth differences of y (white noise grows by sqrt(70) there, a smooth
  signal shrinks like (h w)^4);
* the observer speed a: the larger of the input's band (rad/s) and twice the
  fastest mode of a quick least-squares estimate of A (for p < n: of the known
  A_4), at most 0.25 / h so that RK4 stays well inside its stability region;
* A_H = -a I (p = n) or L1 = -a I - A_1 (p < n, so that A_1 + L1 = -a I), and
  Q = 2 a I, so that P = I (Eq. 3) and P~_1 = I (Eq. 18);
* Gamma_x = "whiten" and Gamma_A = Gamma_B = a^2 / 4, the rule of NOTES §5
  (every direction of the regressor converges at about the rate a / 4); with
  regressor_gain = "none" given, Gamma = a^2 / (8 lambda_max(R)); with
  observer.memory_s = tau given, the Gamma that gives the averaged parameter
  error the time constant tau, measured on the regressor (gamma_of, memory_rates);
* for p < n, the projection set: theta_max = 10 (1 + |theta_LS|), epsilon = 1,
  a bound that only keeps the estimates from wandering off.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..inputs.config import Config
from ..inputs.recording import Recording
from ..errors import AdaptidError
from ..observer.filters import welch
from ..observer.prefilter import PrefilterSpec

NOISE_FLOOR = 1e-4  # relative noise below which the measurements count as clean
CUTOFF_FACTOR = 1.5  # prefilter cutoff = this x the input's band (the states have no power above it)
EDGE_SHARE = 0.25  # the automatic prefilter's trimmed edges take at most this share of the record
RATE_SAMPLES = 20_000  # memory_rates averages over at most the first this many samples (the rates of a longer record agree to a few 1e-3)
MIN_MEMORY = 2.0  # observer.memory_s gives the parameter error's fastest direction at most the rate a / MIN_MEMORY (gamma_of)


def noise_estimate(y: np.ndarray) -> np.ndarray:
    """Std of white measurement noise per column, from the fourth differences (median-based)."""
    if len(y) < 6:
        return np.zeros(y.shape[1])
    d4 = np.diff(np.ascontiguousarray(np.asarray(y, dtype=float).T), n=4, axis=1)  # each column contiguous: several times faster
    mad = np.median(np.abs(d4 - np.median(d4, axis=1)[:, None]), axis=1)
    return 1.4826 * mad / np.sqrt(70.0)


def input_band_hz(t: np.ndarray, u: np.ndarray, fraction: float = 0.99) -> float:
    """Frequency (Hz) below which `fraction` of the input's power lies (mean removed)."""
    from .equation_error import input_band

    return input_band(t, u, fraction)


SIGNAL_OVER_NOISE = 10.0  # the output's spectrum this many times above the white-noise floor counts as signal


def signal_band_hz(t: np.ndarray, y: np.ndarray) -> float:
    """The highest frequency (Hz) at which some output's power spectrum (Welch, segments of an
    eighth of the record) stands SIGNAL_OVER_NOISE times above the floor of its white
    measurement noise (noise_estimate: 2 sigma_v^2 h per Hz, one-sided); the Nyquist frequency
    when the noise is too weak to show a floor. With steps or PRBS the input's band is wide
    while the plant passes little of it: this is the band the outputs carry."""
    h = float(np.median(np.diff(t)))
    y = np.asarray(y, dtype=float).reshape(len(t), -1)
    sv = noise_estimate(y)
    nper = int(min(len(t), max(64, len(t) // 8)))
    f, P = welch(y - y.mean(axis=0), 1.0 / h, nper)
    top = 0.0
    for i in range(y.shape[1]):
        floor = 2.0 * sv[i] ** 2 * h
        if not floor > 0:
            return 0.5 / h
        above = np.nonzero(P[1:, i] > SIGNAL_OVER_NOISE * floor)[0]
        if len(above):
            top = max(top, float(f[1 + above[-1]]))
    return top if top > 0 else float(f[1])


def resolve(config: Config, rec: Recording, causal: bool = False) -> tuple[Config, dict]:
    """A configuration with every automatic choice made, and what was picked. ``causal`` (a
    stream): a Butterworth prefilter chosen here is the causal one of the same cutoff and order,
    and the rates of the memory are those of the regressor through it."""
    mdl = config.model
    ob = config.observer
    picked: dict = {}
    t, y, u = rec.t, rec.y, rec.u
    h = float(np.median(np.diff(t)))

    pre = config.prefilter
    if pre.method == "auto":
        sd = np.maximum(np.std(y, axis=0), 1e-300)
        ratio = float(np.max(noise_estimate(y) / sd))
        if ratio > NOISE_FLOOR and not ob.noise_free:
            f_sig = signal_band_hz(t, y)
            fc = min(CUTOFF_FACTOR * min(input_band_hz(t, u), f_sig), 0.4 * 0.5 / h)
            picked_band = f_sig
            # the zero-phase filter's edges (trimmed) may take at most EDGE_SHARE of the record
            probe = PrefilterSpec("butterworth", cutoff_hz=1.0, order=4)
            fc = max(fc, probe.edge_seconds(h) / (EDGE_SHARE * 0.5 * (t[-1] - t[0])))
            # zero-order-hold inputs stay raw (input_hold = "zoh" holds them between samples)
            inputs = pre.inputs and ob.input_hold != "zoh"
            if fc <= 0.4 * 0.5 / h and causal:
                pre = PrefilterSpec("causal-butterworth", cutoff_hz=float(fc), order=4, inputs=inputs)
            elif fc <= 0.4 * 0.5 / h:
                pre = PrefilterSpec("butterworth", cutoff_hz=float(fc), order=4, inputs=inputs, trim=pre.trim)
            else:  # a record too short for any useful cutoff: the raw measurements
                pre = PrefilterSpec("none")
        else:
            pre = PrefilterSpec("none")
        picked["prefilter"] = {
            "method": pre.method,
            "cutoff_hz": pre.cutoff_hz,
            "noise_to_signal": ratio,
        }
        if pre.method != "none":
            picked["prefilter"]["signal_band_hz"] = picked_band

    need_gain = ob.A_H is None if mdl.full_state else ob.L1 is None
    auto_gamma = isinstance(ob.gamma_A, str) or isinstance(ob.gamma_B, str)
    auto_proj = isinstance(ob.projection, str)
    changes: dict = {}
    a = None
    theta_ls = None
    if need_gain or ob.Q is None or auto_proj:
        theta_ls = _quick_ls(config, rec)
    if need_gain or ob.Q is None:
        band = input_band_hz(t, u)
        if pre.method == "butterworth" and pre.cutoff_hz is not None:
            band = min(band, pre.cutoff_hz / CUTOFF_FACTOR)  # the observer sees the filtered signals
        w_u = 2 * np.pi * band
        rho = _plant_speed(config, theta_ls)
        a = max(w_u, 2.0 * rho, 1e-6)
        a = float(min(a, 0.25 / h))
        picked["a"] = a
        picked["input_band_hz"] = w_u / (2 * np.pi)
        picked["plant_speed"] = rho
    if need_gain:
        if mdl.full_state:
            changes["A_H"] = (-a * np.eye(mdl.n)).tolist()
            picked["A_H"] = f"-{a:.4g} I"
        else:
            L1 = -a * np.eye(mdl.p) - mdl.A[: mdl.p, : mdl.p]
            changes["L1"] = L1.tolist()
            picked["L1"] = L1.tolist()
    if ob.Q is None:
        changes["Q"] = 2 * a
        picked["Q"] = f"{2 * a:.4g} I"
    if a is None:
        a = speed_of_given(config)
    if auto_gamma:
        rg = ob.regressor_gain
        if rg is None:
            rg = "whiten"
            changes["regressor_gain"] = "whiten"
            picked["regressor_gain"] = "whiten"
        whitened = isinstance(rg, str) and rg == "whiten"
        lam = None
        if not whitened:
            from ..model.gains import gram_matrix

            lam = float(np.linalg.eigvalsh(gram_matrix(t, np.hstack([y, u]))).max())
        g, tau = gamma_of(a, ob.memory_s, memory_rates(config, rec, pre, a, whitened), lam)
        picked["memory_s"] = tau
        for key in ("gamma_A", "gamma_B"):
            if isinstance(getattr(ob, key), str):
                changes[key] = g
                picked[key] = g
    elif ob.regressor_gain is None:
        changes["regressor_gain"] = "none"
    if auto_proj:
        th = 10.0 * (1.0 + float(np.linalg.norm(theta_ls)))
        changes["projection"] = (th, 1.0)
        picked["projection"] = {"theta_max": th, "epsilon": 1.0}
    if changes or pre is not config.prefilter:
        config = replace(config, observer=replace(ob, **changes), prefilter=pre)
    return config, picked


def describe(picked: dict) -> str:
    """What resolve picked, in one line (``adaptid fit`` and ``adaptid stream`` print it)."""
    parts = []
    pre = picked.get("prefilter")
    if pre:
        parts.append(
            "prefilter " + (f"{pre['method']} {pre['cutoff_hz']:.3g} Hz" if pre["method"] != "none" else "none")
            + f" (noise/signal {pre['noise_to_signal']:.2g})"
        )
    for key in ("A_H", "L1", "Q", "regressor_gain", "gamma_A", "gamma_B", "memory_s"):
        if key in picked:
            v = picked[key]
            if isinstance(v, (list, tuple, np.ndarray)):
                v = np.array2string(np.asarray(v, dtype=float), precision=4, separator=", ").replace("\n", "")
            parts.append(f"{key} = {v:.4g}" if isinstance(v, float) else f"{key} = {v}")
    if "projection" in picked:
        parts.append(f"theta_max = {picked['projection']['theta_max']:.3g}")
    return "; ".join(parts)


def without_whitening(config: Config, picked: dict, gram: np.ndarray) -> tuple[Config, dict]:
    """The automatic choice when whitening was picked and a row's regressor turned out not to be
    exciting (its Gram matrix singular, a nearly constant input): no regressor gain and the
    scalar gain rule a^2 / (8 lambda_max(R)); the verdict then names the poorly excited entries."""
    a = float(picked["a"]) if "a" in picked else speed_of_given(config)
    lam = float(np.linalg.eigvalsh(gram).max())
    ob = config.observer
    nominal = max(lam, 1e-300) / a  # the rate per unit Gamma of a regressor slower than a (memory_rates)
    g, tau = gamma_of(a, ob.memory_s, (nominal, nominal), lam)
    changes = {"regressor_gain": "none"}
    picked = dict(picked, regressor_gain="none (the regressor is not exciting enough to whiten)", memory_s=tau)
    for key in ("gamma_A", "gamma_B"):
        if key in picked:
            changes[key] = g
            picked[key] = g
    return replace(config, observer=replace(ob, **changes)), picked


def gamma_of(a: float, memory_s: float | None, rates: tuple[float, float], lam: float | None = None) -> tuple[float, float]:
    """(Gamma_A = Gamma_B, the memory it gives in seconds) for the observer speed a.

    ``rates``: the slowest and the fastest rate (1/s) of the averaged parameter error per unit
    Gamma (memory_rates); ``lam``: lambda_max of the Gram matrix without whitening (None: whitened).
    No memory given: Gamma = a^2 / 4 whitened (NOTES §5), a^2 / (8 lambda_max) without. A memory
    tau given: Gamma = 1 / (tau r) with r the slowest rate whitened (every direction then follows
    within tau) and the fastest without (the poorly excited directions are slower still), at most
    the Gamma that puts the fastest rate at a / MIN_MEMORY: the averaging behind the rates needs
    the parameters slower than the observer's error. The memory returned is 1 / (Gamma r)."""
    slow, fast = rates
    r = slow if lam is None else fast
    if memory_s is None:
        g = a * a / 4.0 if lam is None else a * a / (8.0 * max(lam, 1e-300))
    else:
        g = min(1.0 / (float(memory_s) * r), a / (MIN_MEMORY * fast))
    return float(g), float(1.0 / (g * r))


def memory_rates(config: Config, rec: Recording, pre: PrefilterSpec, a: float, whitened: bool) -> tuple[float, float]:
    """The slowest and the fastest rate of the averaged parameter error per unit Gamma, over the rows.

    Row i of the error obeys e_i' = -a e_i + phi_J^T theta~_i (P = I, Q = 2 a I: A_H = -a I, or
    A_1 + L1 = -a I), so e_i = H phi_J^T theta~_i with H = 1 / (s + a), and for parameters slower
    than the regressor the adaptation theta~_i' = -Gamma Gamma_x phi_J e_i averages to
    theta~_i' = -Gamma Gamma_x C_JJ theta~_i with C = mean(phi (H phi)^T) and Gamma_x = R_JJ^-1
    (whitened, R = mean(phi phi^T)) or I. The rates: the real parts of the eigenvalues of
    Gamma_x C_JJ, over the rows; phi = [y; u] of the record's first RATE_SAMPLES samples through
    the prefilter chosen. For a
    regressor much slower than a, C = R / a and every whitened rate is Gamma / a; the faster
    parts of the regressor lag behind H and count less. Not finite or not positive: 1 / a
    whitened, lambda_max(R) / a without (the slow-regressor values)."""
    from ..observer.prefilter import apply

    t, y, u = rec.t[:RATE_SAMPLES], rec.y[:RATE_SAMPLES], rec.u[:RATE_SAMPLES]
    if pre.method not in ("none", "auto"):
        y = apply(pre, t, y)
        if pre.inputs:
            u = apply(pre, t, u)
    phi = np.hstack([y, u])
    h = float(np.median(np.diff(t)))
    E = float(np.exp(-a * h))
    from ..simulation.lti import recursion

    # 1 / (s + a), phi held over each interval: z_(k+1) = E z_k + (1 - E) / a phi_k from z_0 = 0
    Hphi = recursion(E * np.eye(phi.shape[1]), (1.0 - E) / a * phi, np.zeros(phi.shape[1]))[:-1]
    R = phi.T @ phi / len(t)
    C = phi.T @ Hphi / len(t)
    mdl = config.model
    slow, fast = np.inf, 0.0
    with np.errstate(all="ignore"):
        for i in np.unique(mdl.rows):
            J = mdl.regressor_index[mdl.rows == i]
            M = C[np.ix_(J, J)]
            if whitened:
                M = np.linalg.solve(R[np.ix_(J, J)], M) if np.linalg.cond(R[np.ix_(J, J)]) < 1e12 else np.full_like(M, np.nan)
            ev = np.linalg.eigvals(M).real if np.all(np.isfinite(M)) else np.array([np.nan])
            slow, fast = min(slow, float(ev.min())), max(fast, float(ev.max()))
    nominal = 1.0 / a if whitened else float(np.linalg.eigvalsh(R).max()) / a
    if not (np.isfinite(slow) and np.isfinite(fast) and slow > 0 and fast > 0):
        return nominal, nominal
    return slow, fast


def _quick_ls(config: Config, rec: Recording) -> np.ndarray:
    """theta from equation-error least squares (baselines.least_squares), or the initial values."""
    from .equation_error import least_squares

    mdl = config.model
    try:
        return least_squares(mdl, rec.t, rec.y, rec.u).theta[0]
    except (AdaptidError, np.linalg.LinAlgError, ValueError):
        return mdl.theta_of(mdl.A, mdl.B)


def _plant_speed(config: Config, theta_ls: np.ndarray) -> float:
    """max |eig| of the least-squares A (p = n) or of the known A_4 and the LS block (p < n)."""
    mdl = config.model
    A, _ = mdl.matrices_of(theta_ls)
    if not np.all(np.isfinite(A)):
        return 0.0
    return float(np.abs(np.linalg.eigvals(A)).max())


def speed_of_given(config: Config) -> float:
    """a for the gain rule when the observer matrix is given: its slowest pole."""
    from .configure import make_design

    d = make_design(config)
    return float(np.abs(np.linalg.eigvals(d.A_H).real).min())
