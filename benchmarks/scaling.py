"""Larger models: the default fit from 2 to 50 states, in seconds, memory and against the Cramér–Rao bound.

    python benchmarks/scaling.py [--sizes 2,5,10,20,50] [--samples 20000] [--seed 1] [--timeout 600]
                                 [--memory-limit auto] [--ukf-max 10] [--figures-max 10] [--tones auto]
                                 [--check] [--write docs/scaling.md]

Per size n: a random stable plant x' = Ax + Bu with n states and m = 2 inputs, every state
measured (p = n, C = I) and every entry of A and B unknown (q = n (n + m)). A = V Λ V⁻¹ with
prescribed eigenvalues: n // 2 lightly damped pairs, natural frequencies log-spaced over
0.5 .. 10 rad/s (in random order), damping ratios log-uniform over 0.03 .. 0.15 with a decay
rate -Re(eig) of at least 0.1 rad/s (time constants of at most 10 s), and for odd n one real
eigenvalue of at most 3 rad/s; V = Q1 diag(s) Q2 (random orthogonal Q1, Q2, s log-spaced over
1/2 .. 2), so that A is dense and mildly non-normal. B Gaussian. The plant of size n depends
only on --seed and n. Why modes and not real eigenvalues spread over -0.1 .. -3 rad/s (or the
shifted Gaussian matrix of random_systems.py, whose eigenvalues fill a disk of radius about
sqrt(n)): with 2 inputs the states of such a plant span fewer and fewer directions as n grows
(the eigenvalues of their covariance fall off geometrically, as a controllability Gramian's do),
so that no estimator can find every entry of A. With real parts log-spaced over -0.1 .. -3 and a
quarter of the states in pairs, cond F was 8e12 at n = 20 (a bound of 250 % on the relative
error) and F singular at n = 50; lightly damped modes at distinct frequencies are each excited
by the tones near them.

Each input a Schroeder multisine (phases -pi k (k - 1) / K, as signals.make_components) of K
tones (--tones; "auto": max(12, ceil((n + m) / 2)): the regressor [x; u] of n + m signals needs
at least (n + m) / 2 tones in all to be persistently exciting, 2 real dimensions per tone, and
n = 50 has 52), the tones of the two inputs interleaved on one log-spaced set of 2K distinct
frequencies from 0.2 min|eig A| to 2 max|eig A| (/ 2 pi, Hz), each on the record's frequency
grid (an integer number of periods in the record: k / (N h), k >= 2), below a quarter of the
Nyquist frequency. Each input's amplitude makes its share of the mean state variance 1 / m.
--samples samples at 50 Hz (20,000: 400 s) starting on the periodic steady state (x(0) from the
tones' phasors: no transient), white measurement noise of 0.02 times each output's standard
deviation.

Measured, each size and method in a fresh process (`scaling.py --one N --method M`, printing
one JSON line and its stages on stderr), with one BLAS thread (OPENBLAS_NUM_THREADS=1 unless
set). The parent polls the child's resident set and kills it past --timeout or past
--memory-limit (GB resident; auto: 3/4 of the machine's memory), and reports where it was
("did not finish in T s", the stages it completed, the peak RSS until then):

- wall time per stage of `adaptid.fit(config, recording)` with the default pipeline, stamped by
  its progress callback: "choices" (from the call to the first pass: checks, choices from the
  data, prefilter, design and gain), "passes" (the observer's passes), "refinement" (the
  output-error refinement, to the return of fit); then `fr.verdict` (computed on first use),
  `adaptid.save_fit(fr, folder, plots=False)` ("folder") and, for n <= --figures-max, with the
  figures and report ("figures", the extra time);
- the peak resident set size of the process (getrusage ru_maxrss: the interpreter, numpy and
  scipy, the record and the fit together) after the fit, after the verdict and after the folder,
  and before the fit (the record simulated, the modules loaded);
- the parameter error of the returned estimate, of the observer's averaged estimate (before the
  refinement), of the least-squares baseline (method = "ls") and of the UKF baseline (method =
  "ukf", up to n = --ukf-max: its augmented state has n + q entries, each sample costs
  O((n + q)^3)): the relative error |theta^ - theta| / |theta|; the normalized error
  (theta^ - theta)' F (theta^ - theta) / q, about 1 for an efficient estimator (chi^2_q / q:
  1 +- sqrt(2 / q)); and "x CRB", RMS(theta^ - theta) / sqrt(mean(diag F^-1));
- the refinement's outcome (its message, its simulations of the record) and the verdict's level
  and reasons.

The Cramér–Rao bound. With white Gaussian measurement noise of variance sigma_i^2 on output i
and W = diag(1 / sigma_i^2), the Fisher information of theta is F = sum_k J_k' W J_k, J_k =
dy(t_k)/dtheta (p x q). At n = 50 J is N p x q = 10^6 x 2600; F is formed in the frequency
domain instead, for the periodic steady state. A tone u(t) = a sin(w t + phi) is Re(U e^(jwt))
with U = -j a e^(j phi) (per input; U the vector of the inputs' phasors at w); the state is
Re(X e^(jwt)) with X = G B U, G = (jwI - A)^-1, and differentiating (jwI - A) X = B U,

    dX/dA_rc = G e_r X_c,    dX/dB_rc = G e_r U_c,    i.e. dX/d[A B]_rc = G e_r Z_c,  Z = [X; U].

For tones on the record's grid, sum_k Re(a e^(jwt_k)) Re(b e^(jw't_k)) = (N / 2) Re(conj(a) b)
when w = w' and 0 otherwise (neither at 0 nor at Nyquist); a sine of amplitude a has mean
square a^2 / 2 = |U|^2 / 2. So, with C = [I_p 0] and ' the conjugate transpose,

    F[(r,c),(r',c')] = sum_w (N / 2) Re( conj(Z_c) Z_c' (G' C' W C G)_(r r') ),

per tone the elementwise product of two q x q matrices; summed over the tones one real matrix
product, (n^2 x 2 tones) (2 tones x (n + m)^2), for every entry of [A B] (fisher). The bound on
the relative error is sqrt(trace F^-1) / |theta|. The fit also estimates the initial state;
this F leaves it out (the initial state known, the record periodic), so that it is slightly
larger than the information left once x(0) is eliminated. --check compares it with the
time-domain F of the exact sensitivities of the discretized model over the simulated record
(simulation.lti.simulate_sensitivities from the true x(0), S(0) = 0, u between samples as the
fit takes it), with x(0) known and eliminated (the Schur complement of its free response
C F^k), and prints their relative differences: of F (Frobenius, and the range of
x'(F_freq - F_time)x / x'F_time x over all directions x) and of the bound (diag F^-1, trace).
Measured (seed 1, 20,000 samples): with x(0) eliminated F_freq exceeds F_time by at most 6 %
(n = 2) and 2 % (n = 5) in any direction, and the bound's diagonal agrees to 0.7 %.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402  after the thread limit

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run import machine  # noqa: E402  the machine line of docs/performance.md

M_INPUTS, RATE, NOISE = 2, 50.0, 0.02
NATURAL = (0.5, 10.0)  # rad/s: the modes' natural frequencies, log-spaced
DAMPING = (0.03, 0.15)  # the oscillatory modes' damping ratios, log-uniform ...
MIN_DECAY = 0.1  # rad/s: ... their decay rates (-Re eig) at least this: time constants of at most 10 s
MAX_REAL = 3.0  # rad/s: the real mode (n odd) at most this fast
METHODS = ("adaptive", "ls", "ukf")
CHECK_MAX = 10  # --check up to this many states


# -- the plant, the input, the record ------------------------------------------------------------------

def plant(n: int, seed: int, m: int = M_INPUTS) -> tuple[np.ndarray, np.ndarray]:
    """A (n, n) stable with prescribed eigenvalues (module docstring) and B (n, m) Gaussian."""
    rng = np.random.default_rng([seed, n])
    pairs = n // 2
    k = pairs + n % 2
    w = np.geomspace(*NATURAL, k) if k > 1 else np.array([np.sqrt(NATURAL[0] * NATURAL[1])])
    w = w[rng.permutation(k)]  # which natural frequency is the real mode's (n odd)
    L = np.zeros((n, n))
    for j in range(pairs):
        zeta = np.exp(rng.uniform(*np.log(DAMPING)))
        re = max(MIN_DECAY, zeta * w[j])
        im = np.sqrt(w[j] ** 2 - re**2)
        L[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = [[-re, im], [-im, -re]]
    if n % 2:
        L[-1, -1] = -min(MAX_REAL, w[-1])
    Q1 = np.linalg.qr(rng.standard_normal((n, n)))[0]
    Q2 = np.linalg.qr(rng.standard_normal((n, n)))[0]
    V = Q1 @ np.diag(np.geomspace(0.5, 2.0, n)) @ Q2
    A = V @ L @ np.linalg.inv(V)
    B = rng.standard_normal((n, m))
    return A, B


def tones_per_input(n: int, m: int, tones: str) -> int:
    return max(12, math.ceil((n + m) / 2)) if tones == "auto" else int(tones)


def design_input(A: np.ndarray, B: np.ndarray, samples: int, K: int) -> dict:
    """The multisine of each input (module docstring): per input its frequencies (Hz, on the
    record's grid), Schroeder phases and amplitude, and the phasors (omega, U (m,)) of all tones."""
    n, m = B.shape
    df = RATE / samples  # the record's frequency grid
    lam = np.abs(np.linalg.eigvals(A))
    k_lo = max(2.0, 0.2 * lam.min() / (2 * np.pi) / df)
    k_hi = min(2.0 * lam.max() / (2 * np.pi), RATE / 8) / df
    bins: list[int] = []
    for k in np.geomspace(k_lo, max(k_hi, k_lo), m * K):
        bins.append(max(int(round(k)), bins[-1] + 1 if bins else 2))
    if bins[-1] >= samples / 8:
        raise SystemExit(f"scaling.py: {m * K} tones do not fit below a quarter of the Nyquist frequency on {samples} samples")
    per = [bins[c::m] for c in range(m)]  # interleaved: each input spans the band
    phases = [[-np.pi * k * (k - 1) / K for k in range(1, K + 1)] for _ in range(m)]

    def phasors(amps):
        out = []
        for c in range(m):
            for b, ph in zip(per[c], phases[c]):
                U = np.zeros(m, dtype=complex)
                U[c] = -1j * amps[c] / np.sqrt(K) * np.exp(1j * ph)  # a sin(wt + phi) = Re(-j a e^(j phi) e^(jwt))
                out.append((2 * np.pi * b * df, U))
        return out

    # each input's share of the mean state variance 1 / m: var x_i = sum_w |X_i(w)|^2 / 2
    amps = np.ones(m)
    for c in range(m):
        one = np.zeros(m)
        one[c] = 1.0
        v = sum(float(np.mean(np.abs(np.linalg.solve(1j * w * np.eye(n) - A, B @ U)) ** 2) / 2) for w, U in phasors(one))
        amps[c] = 1.0 / np.sqrt(m * v)
    return {"freqs": [[b * df for b in per[c]] for c in range(m)], "phases": phases, "amplitudes": amps.tolist(),
            "phasors": phasors(amps)}


def steady_state(A: np.ndarray, B: np.ndarray, phasors) -> tuple[np.ndarray, np.ndarray]:
    """(x(0) on the periodic steady state, the std of each state over whole periods)."""
    n = len(A)
    X = np.array([np.linalg.solve(1j * w * np.eye(n) - A, B @ U) for w, U in phasors])
    return X.real.sum(axis=0), np.sqrt(np.sum(np.abs(X) ** 2, axis=0) / 2)


def case(n: int, samples: int, seed: int, tones: str, simulate: bool = True) -> dict:
    """The plant, the input, the noise level and (``simulate``) the record of size n."""
    A, B = plant(n, seed)
    m = B.shape[1]
    K = tones_per_input(n, m, tones)
    inp = design_input(A, B, samples, K)
    x0, std = steady_state(A, B, inp["phasors"])
    out = {"n": n, "m": m, "A": A, "B": B, "K": K, "input": inp, "x0": x0, "sigma": NOISE * std, "samples": samples}
    if not simulate:
        return out
    from adaptid import Recording, parse_config
    from adaptid.simulation.signals import make_components
    from adaptid.simulation.truth import simulate as run

    t = np.arange(samples) / RATE
    specs = [{"type": "multisine", "channel": c + 1, "amplitude": inp["amplitudes"][c], "frequencies_hz": inp["freqs"][c],
              "phases": inp["phases"][c]} for c in range(m)]
    clean = run(A, B, make_components(specs, m, 0.0, float(t[-1])), t, x0)
    rng = np.random.default_rng([seed, n, 1])
    sigma = NOISE * np.std(clean.y, axis=0)  # = NOISE * std over whole periods, to rounding
    y = clean.y + sigma * rng.standard_normal(clean.y.shape)
    cfg = parse_config({
        "model": {"n": n, "m": m, "p": n, "A": np.zeros((n, n)).tolist(), "B": np.zeros((n, m)).tolist()},
        "data": {"time": "t", "inputs": [f"u{i + 1}" for i in range(m)], "outputs": [f"x{i + 1}" for i in range(n)]},
    })
    out.update(t=t, clean=clean, y=y, sigma_record=sigma, config=cfg, recording=Recording(t, clean.u, y))
    return out


# -- the Fisher information ----------------------------------------------------------------------------

def fisher(A: np.ndarray, B: np.ndarray, phasors, sigma: np.ndarray, N: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """F (q, q) of the entries (rows[j], cols[j]) of [A B] (cols >= n: B) in the frequency domain
    (module docstring): sum over the tones of (N / 2) Re(conj(Z_c) Z_c' (G' C' W C G)_(r r')).
    The sum over the tones of the products of the two factors is one matrix product,
    (n^2 x 2 tones) times (2 tones x (n + m)^2), for every entry of [A B]; F is its unknown part."""
    n, m = B.shape
    p = len(sigma)
    w = 1.0 / np.asarray(sigma, dtype=float) ** 2
    Hs, Qs = [], []
    for om, U in phasors:
        G = np.linalg.inv(1j * om * np.eye(n) - A)
        Z = np.concatenate([G @ (B @ U), U])
        CG = G[:p]
        Hs.append((CG.conj().T * w) @ CG)  # G' C' W C G (n, n), Hermitian
        Qs.append(np.outer(Z.conj(), Z))  # conj(Z) Z' (n + m, n + m)
    H = np.array(Hs).reshape(len(Hs), -1)
    Q = np.array(Qs).reshape(len(Qs), -1)
    # Re(h q) = Re h Re q - Im h Im q, summed over the tones: [Re H; Im H]' [Re Q; -Im Q]
    T = np.vstack([H.real, H.imag]).T @ np.vstack([Q.real, -Q.imag])  # (r r', c c')
    k = n + m
    full = T.reshape(n, n, k, k).transpose(0, 2, 1, 3).reshape(n * k, n * k)  # ((r, c), (r', c')), row-major over [A B]
    flat = np.asarray(rows) * k + np.asarray(cols)
    F = (N / 2) * full[np.ix_(flat, flat)]
    return 0.5 * (F + F.T)


def bound(F: np.ndarray) -> dict:
    """diag F^-1 (Cholesky) and the condition number of F; diag inf when F is singular."""
    import scipy.linalg

    ev = scipy.linalg.eigvalsh(F)
    try:
        Fi = scipy.linalg.cho_solve(scipy.linalg.cho_factor(F, lower=True), np.eye(len(F)))
        diag = np.diag(Fi).copy()
    except np.linalg.LinAlgError:
        diag = np.full(len(F), np.inf)
    return {"diag": diag, "cond": float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf")}


def errors(theta_hat, theta: np.ndarray, F: np.ndarray, crb_diag: np.ndarray) -> dict:
    """Relative error, normalized error d'Fd / q and RMS(d) / sqrt(mean diag F^-1)."""
    d = np.asarray(theta_hat, dtype=float) - theta
    if not np.all(np.isfinite(d)):
        return {"rel": float("nan"), "norm": float("nan"), "xcrb": float("nan")}
    return {"rel": float(np.linalg.norm(d) / np.linalg.norm(theta)), "norm": float(d @ F @ d / len(d)),
            "xcrb": float(np.sqrt(np.mean(d**2)) / np.sqrt(np.mean(crb_diag)))}


def fisher_time(c: dict) -> tuple[np.ndarray, np.ndarray]:
    """F of the exact sensitivities of the discretized model over the record (from the true x(0),
    S(0) = 0): with the initial state known, and eliminated (Schur complement of the free response)."""
    from adaptid.simulation.lti import effective_hold, simulate_sensitivities

    mdl = c["config"].model
    t, u = c["t"], c["clean"].u
    hold = effective_hold(t, u, "auto")
    _, dy, _, Phi = simulate_sensitivities(c["A"], c["B"], t, u, c["clean"].y, mdl.rows, mdl.cols, hold=hold, x0=c["x0"])
    s = 1.0 / c["sigma"]
    J = (dy * s[None, :, None]).reshape(-1, mdl.q)
    P = (Phi * s[None, :, None]).reshape(-1, mdl.n)
    F = J.T @ J
    JP = J.T @ P
    return F, F - JP @ np.linalg.solve(P.T @ P, JP.T)


def check(sizes: list[int], samples: int, seed: int, tones: str) -> None:
    print(f"frequency-domain F against the time-domain F of the exact sensitivities, {samples} samples at {RATE:g} Hz")
    for n in sizes:
        if n > CHECK_MAX:
            print(f"  n = {n}: not checked (the time-domain sensitivities are a model of n (q + 1) = {n * (n * (n + M_INPUTS) + 1)} states; "
                  f"--check runs up to n = {CHECK_MAX})")
            continue
        t0 = time.perf_counter()
        c = case(n, samples, seed, tones)
        mdl = c["config"].model
        Ff = fisher(c["A"], c["B"], c["input"]["phasors"], c["sigma"], samples, mdl.rows, mdl.cols)
        t1 = time.perf_counter()
        Fk, Fe = fisher_time(c)
        t2 = time.perf_counter()
        df = bound(Ff)["diag"]
        sig = float(np.max(np.abs(c["sigma_record"] / c["sigma"] - 1)))
        print(f"  n = {n}, q = {mdl.q}: sigma of the record against the phasors' {sig:.1e}; frequency domain {t1 - t0:.2f} s "
              f"(with the simulation), time domain {t2 - t1:.2f} s")
        for name, Ft in (("x(0) known", Fk), ("x(0) eliminated", Fe)):
            dt = bound(Ft)["diag"]
            r = np.abs(df / dt - 1)
            Li = np.linalg.inv(np.linalg.cholesky(Ft))  # the largest relative difference in any direction x:
            ev = np.linalg.eigvalsh(Li @ (Ff - Ft) @ Li.T)  # x'(F_freq - F_time)x / x'F_time x
            print(f"    {name:16s} |F_freq - F_time| / |F_time| = {np.linalg.norm(Ff - Ft) / np.linalg.norm(Ft):.2e} (Frobenius), "
                  f"x'(F_freq - F_time)x / x'F_time x in {ev[0]:+.2e} .. {ev[-1]:+.2e}; "
                  f"diag F^-1: median |rel. diff| {np.median(r):.2e}, max {r.max():.2e}; "
                  f"sqrt(trace F^-1): {np.sqrt(df.sum() / dt.sum()) - 1:+.2e}")


# -- one size in its own process ---------------------------------------------------------------------

def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def say_stage(name: str, t0: float) -> None:
    """What runs now, on stderr, so that the parent can tell where a process it killed was."""
    print(f"@stage {time.perf_counter() - t0:.3f} {name}", file=sys.stderr, flush=True)


def one(n: int, method: str, args) -> dict:
    import adaptid

    start = time.perf_counter()
    say_stage("the record", start)
    c = case(n, args.samples, args.seed, args.tones)
    cfg, rec = c["config"], c["recording"]
    mdl = cfg.model
    out: dict = {"n": n, "method": method, "q": mdl.q, "K": c["K"], "rss_before": rss_mb()}
    if method != "adaptive":
        say_stage(f"fit, method = {method}", start)
        t0 = time.perf_counter()
        fr = adaptid.fit(cfg, rec, method=method)
        out.update(fit=time.perf_counter() - t0, rss_peak=rss_mb(), theta=mdl.theta_of(fr.A_est, fr.B_est).tolist())
        return out
    marks: list[tuple[str, float]] = []

    def cb(stage: str, share: float) -> None:
        if not marks or marks[-1][0] != stage:
            marks.append((stage, time.perf_counter()))
            say_stage(stage, start)

    say_stage("choices", start)
    t0 = time.perf_counter()
    fr = adaptid.fit(cfg, rec, progress=cb)
    t1 = time.perf_counter()
    out["rss_fit"] = rss_mb()
    say_stage("verdict", start)
    v = fr.verdict
    t2 = time.perf_counter()
    out["rss_verdict"] = rss_mb()
    with tempfile.TemporaryDirectory() as tmp:
        say_stage("folder", start)
        adaptid.save_fit(fr, str(Path(tmp) / "fit"), plots=False)
        t3 = time.perf_counter()
        out["rss_peak"] = rss_mb()
        if n <= args.figures_max:
            say_stage("figures", start)
            adaptid.save_fit(fr, str(Path(tmp) / "figures"), plots=True)
            out["figures"] = time.perf_counter() - t3
            out["rss_figures"] = rss_mb()
    ends = [m[1] for m in marks[1:]] + [t1]
    passes = [(s, e - b) for (s, b), e in zip(marks, ends) if s.startswith("pass")]
    refine = [e - b for (s, b), e in zip(marks, ends) if s.startswith("output-error")]
    ref = fr.refinement
    out.update(
        choices=(marks[0][1] if marks else t1) - t0, passes=sum(d for _, d in passes), pass_count=len(passes),
        pass_times=[d for _, d in passes], refinement=sum(refine), fit=t1 - t0, verdict=t2 - t1, folder=t3 - t2,
        theta=mdl.theta_of(fr.A_est, fr.B_est).tolist(), theta_avg=mdl.theta_of(*fr.observer_estimate).tolist(),
        estimate_kind=fr.estimate_kind,
        refinement_message=None if ref is None else ref.message, evaluations=None if ref is None else ref.evaluations,
        level=v.level, reasons=[r.message for r in v.reasons],
    )
    return out


def memory_limit(value: str) -> float:
    """--memory-limit in GB; "auto": 3/4 of the machine's memory; 0: none."""
    if value != "auto":
        return float(value)
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return 0.75 * int(line.split()[1]) / 2**20
    except OSError:
        pass
    return 0.0


def stages_of(stderr: str | bytes | None) -> list[tuple[float, str]]:
    """The @stage lines of a child's stderr: (seconds since it began, what began)."""
    text = stderr.decode(errors="replace") if isinstance(stderr, bytes) else (stderr or "")
    return [(float(x.split(" ", 2)[1]), x.split(" ", 2)[2]) for x in text.splitlines() if x.startswith("@stage ")]


def rss_of(pid: int) -> tuple[float, float]:
    """(VmRSS, VmHWM: the resident set size now and its peak so far) of a running process in MB;
    zeros when it is gone."""
    got = {"VmRSS:": 0.0, "VmHWM:": 0.0}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            key = line.split(" ", 1)[0].split("\t", 1)[0]
            if key in got:
                got[key] = int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return got["VmRSS:"], got["VmHWM:"]


def child(n: int, method: str, args) -> dict:
    """``one`` in a fresh interpreter: its JSON, or {"timeout": seconds} / {"memory": GB} / {"error": ...},
    with the stages it began ("stages") and the peak RSS seen from outside ("rss_seen", VmHWM, polled).
    It is killed past --timeout or when its resident set passes --memory-limit (polled every 0.2 s;
    a limit on its address space instead, RLIMIT_AS, can leave OpenBLAS spinning on a failed allocation)."""
    argv = [sys.executable, str(Path(__file__).resolve()), "--one", str(n), "--method", method, "--samples", str(args.samples),
            "--seed", str(args.seed), "--tones", args.tones, "--figures-max", str(args.figures_max)]
    limit = memory_limit(args.memory_limit) * 1024.0  # MB
    t0 = time.perf_counter()
    seen, killed = 0.0, None
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(argv, stdout=out, stderr=err, text=True)
        while True:
            try:
                proc.wait(timeout=0.2)
                break
            except subprocess.TimeoutExpired:
                now, hwm = rss_of(proc.pid)
                seen = max(seen, hwm)
                if time.perf_counter() - t0 > args.timeout:
                    killed = {"timeout": args.timeout}
                elif limit > 0 and now > limit:
                    killed = {"memory": limit / 1024.0}
                if killed:
                    proc.kill()  # this child only, by its own handle
                    proc.wait()
                    break
        wall = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    stages = stages_of(stderr)
    if killed:
        return {**killed, "stages": stages, "rss_seen": seen}
    lines = [x for x in stdout.splitlines() if x.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = ([x for x in stderr.strip().splitlines() if not x.startswith("@stage ")] or ["no output"])[-1]
        return {"error": f"exit {proc.returncode}: {tail}", "stages": stages, "rss_seen": seen}
    got = json.loads(lines[-1])
    got.update(wall=wall, stages=stages, rss_seen=seen)
    return got


# -- the run and its tables --------------------------------------------------------------------------

def sec(x) -> str:
    if x is None:
        return "—"
    return f"{x * 1e3:.0f} ms" if x < 1 else f"{x:.2f} s" if x < 100 else f"{x:.0f} s"


CATEGORY = {"the record": "record", "choices": "choices", "output-error refinement": "refinement", "verdict": "verdict",
            "folder": "folder", "figures": "figures"}


def category(stage: str) -> str:
    return "passes" if stage.startswith("pass ") else "fit" if stage.startswith("fit, method") else CATEGORY.get(stage, stage)


def last_stage(r: dict) -> str:
    st = r.get("stages") or []
    return st[-1][1] if st else "start-up"


def not_run(r: dict) -> str | None:
    """Why a result has no estimate (killed, out of memory, failed, skipped), else None."""
    if "timeout" in r:
        return f"did not finish in {r['timeout']:g} s (killed in: {last_stage(r)})"
    if "memory" in r:
        return f"killed at the memory limit ({r['memory']:.3g} GB resident) in: {last_stage(r)}"
    if "error" in r:
        return f"failed in {last_stage(r)} ({r['error']})"
    if "skipped" in r:
        return r["skipped"]
    return None


def partial_cells(r: dict, columns: list[str]) -> dict[str, str]:
    """The stage cells of a process that did not finish: the stages it completed, from its @stage
    lines, then where it stopped, then dashes."""
    st = r.get("stages") or []
    done: dict[str, float] = {}
    for (t, name), (t_next, _) in zip(st, st[1:]):
        done[category(name)] = done.get(category(name), 0.0) + (t_next - t)
    where = category(st[-1][1]) if st else None
    cells = {}
    for col in columns:
        if col == where:
            cells[col] = (f"killed after about {r['timeout'] - st[-1][0]:.0f} s" if "timeout" in r else
                          "killed at the memory limit" if "memory" in r else "failed")
        elif col in done:
            cells[col] = sec(done[col])
        else:
            cells[col] = "—"
    if where not in columns:
        cells[columns[0]] += f" ({not_run(r)})"
    if all(k in done for k in ("choices", "passes", "refinement")):
        cells["fit"] = sec(done["choices"] + done["passes"] + done["refinement"])
    return cells


def measure(args) -> list[str]:
    sizes = [int(s) for s in args.sizes.split(",")]
    rows = []
    for n in sizes:
        res = {}
        for method in METHODS:
            if method == "ukf" and n > args.ukf_max:
                res[method] = {"skipped": f"not run (n > --ukf-max = {args.ukf_max})"}
                continue
            res[method] = child(n, method, args)
            r = res[method]
            print(f"  n = {n:2d} {method:8s}: " + (not_run(r) or f"{sec(r['wall'])} wall, fit {sec(r['fit'])}, peak RSS {r['rss_peak']:.0f} MB"),
                  flush=True)
        t0 = time.perf_counter()
        c = case(n, args.samples, args.seed, args.tones, simulate=False)
        from adaptid import parse_config

        mdl = parse_config({"model": {"n": n, "m": c["m"], "p": n, "A": np.zeros((n, n)).tolist(),
                                      "B": np.zeros((n, c["m"])).tolist()}}).model
        theta = mdl.theta_of(c["A"], c["B"])
        F = fisher(c["A"], c["B"], c["input"]["phasors"], c["sigma"], args.samples, mdl.rows, mdl.cols)
        b = bound(F)
        crb = {"rel": float(np.sqrt(b["diag"].sum()) / np.linalg.norm(theta)), "cond": b["cond"], "seconds": time.perf_counter() - t0}
        print(f"  n = {n:2d} CRB: sqrt(trace F^-1) / |theta| = {crb['rel']:.2e}, cond F = {crb['cond']:.2e} ({sec(crb['seconds'])})", flush=True)
        for method, r in res.items():
            if not not_run(r):
                r["err"] = errors(r["theta"], theta, F, b["diag"])
                if "theta_avg" in r:
                    r["err_avg"] = errors(r["theta_avg"], theta, F, b["diag"])
        rows.append((n, mdl.q, c["K"], crb, res))
    return report(rows, args)


def report(rows, args) -> list[str]:
    def err(e):
        return f"{e['rel']:.2e} | {e['norm']:.3g} | {e['xcrb']:.3g}"

    def mb(x):
        return "—" if x is None else f"{x:.0f} MB"

    stage_cols = ["choices", "passes", "refinement", "verdict", "folder", "figures"]
    L = ["## Time and memory of the default fit", "",
         "`choices` = checks, choices from the data, prefilter, design (to the first pass); `passes` with their number; "
         "`fit` = choices + passes + refinement, what `adaptid.fit` costs; `verdict` = `fr.verdict`; `folder` = "
         "`save_fit(plots=False)`; `figures` = the extra time of `save_fit(plots=True)` (up to n = "
         f"{args.figures_max}). Peak RSS: getrusage ru_maxrss of the size's own process after the fit, after the verdict "
         "and after the folder; `before` = the same before the fit (the interpreter, numpy and scipy, the record). A process "
         "killed at the time limit shows the stages it completed and the peak RSS seen until then (VmHWM).", "",
         "| n | unknowns | tones per input | choices | passes | refinement | fit | verdict | folder | figures | peak RSS: fit | + verdict | + folder | before |",
         "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for n, q, K, crb, res in rows:
        r = res["adaptive"]
        if not_run(r):
            c = partial_cells(r, stage_cols)
            seen = r.get("rss_seen") or None
            L.append(f"| {n} | {q} | {K} | {c['choices']} | {c['passes']} | {c['refinement']} | {c.get('fit', '—')} | {c['verdict']} | {c['folder']} | "
                     f"{c['figures']} | {'at least ' + mb(seen) if seen else '—'} | | | |")
            continue
        L.append(f"| {n} | {q} | {K} | {sec(r['choices'])} | {sec(r['passes'])} ({r['pass_count']}) | {sec(r['refinement'])} | "
                 f"{sec(r['fit'])} | {sec(r['verdict'])} | {sec(r['folder'])} | {sec(r.get('figures'))} | {mb(r['rss_fit'])} | "
                 f"{mb(r['rss_verdict'])} | {mb(r['rss_peak'])} | {mb(r['rss_before'])} |")
    L += ["", "## Parameter error against the Cramér–Rao bound", "",
          "Per estimate: the relative error |θ̂ − θ| / |θ|; the normalized error (θ̂ − θ)ᵀF(θ̂ − θ) / q, about 1 ± sqrt(2/q) for an "
          "efficient estimator; RMS(θ̂ − θ) / sqrt(mean diag F⁻¹) (× CRB). `CRB` = sqrt(trace F⁻¹) / |θ|, the bound on the relative "
          "error; F in the frequency domain, the initial state known (the docstring of benchmarks/scaling.py). `returned` = what "
          "the default fit returns (fr.A_est, fr.B_est), `observer` = the observer's averaged estimate before the refinement.", "",
          "| n | CRB | cond F | returned: rel. | norm. | × CRB | observer: rel. | norm. | × CRB | LS: rel. | norm. | × CRB | LS time | UKF: rel. | norm. | × CRB | UKF time |",
          "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for n, q, K, crb, res in rows:
        cells = [f"{n}", f"{crb['rel']:.2e}", f"{crb['cond']:.2g}"]
        a = res["adaptive"]
        cells += [err(a["err"]), err(a["err_avg"])] if not not_run(a) else [not_run(a) + " | | ", " | | "]
        for mth in ("ls", "ukf"):
            r = res[mth]
            cells += [err(r["err"]) + f" | {sec(r['fit'])}"] if not not_run(r) else [not_run(r) + " | | | "]
        L.append("| " + " | ".join(cells) + " |")
    L += ["", "## Refinement and verdict", "", "| n | estimate | refinement | simulations | verdict | reasons |", "|---:|---|---|---:|---|---|"]
    for n, q, K, crb, res in rows:
        r = res["adaptive"]
        if not_run(r):
            L.append(f"| {n} | {not_run(r)} | | | | |")
            continue
        reasons = "; ".join(r["reasons"]).replace("|", "\\|") or "—"
        L.append(f"| {n} | {r['estimate_kind']} | {r['refinement_message']} | {r['evaluations']} | {r['level']} | {reasons} |")
    done = [(n, res) for n, _, _, _, res in rows if not not_run(res["adaptive"])]
    if done:
        L += ["", "Passes (seconds each): " + "; ".join(f"n = {n}: " + ", ".join(f"{d:.2f}" for d in res["adaptive"]["pass_times"])
                                                   for n, res in done) + "."]
    base = [f"n = {n}: " + ", ".join(f"{m} {res[m]['rss_peak']:.0f} MB" for m in ("ls", "ukf") if not not_run(res[m]))
            for n, _, _, _, res in rows if any(not not_run(res[m]) for m in ("ls", "ukf"))]
    if base:
        L += ["", "Peak RSS of the baselines' processes: " + "; ".join(base) + "."]
    return L


def document(cmd: str, args, lines: list[str]) -> str:
    """The Markdown file of --write: what produced it and on what machine, then the tables."""
    head = ["# Scaling: the default fit from 2 to 50 states", "",
            f"Measured by `{cmd}` on {machine()}, one BLAS thread, {datetime.date.today().isoformat()}. "
            f"Random stable plants with m = {M_INPUTS} inputs, every state measured and every entry of A and B unknown; "
            f"{args.samples:,} samples at {RATE:g} Hz ({args.samples / RATE:g} s) of multisines from the periodic steady state, "
            f"{100 * NOISE:g} % white measurement noise; each size and method in its own process, killed after {args.timeout:g} s. "
            "How the plants, the inputs and the bound are made: the docstring of benchmarks/scaling.py.", ""]
    return "\n".join(head + lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="2,5,10,20,50", help="numbers of states, comma-separated")
    ap.add_argument("--samples", type=int, default=20000, help="samples per record, at 50 Hz")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per size and method before its process is killed")
    ap.add_argument("--ukf-max", type=int, default=10, help="the UKF baseline up to this many states")
    ap.add_argument("--figures-max", type=int, default=10, help="time save_fit with figures up to this many states")
    ap.add_argument("--tones", default="auto", help="tones per input, or auto: max(12, ceil((n + m) / 2))")
    ap.add_argument("--memory-limit", default="auto", help="GB of resident memory per process before it is killed (auto: 3/4 of the machine's; 0: none)")
    ap.add_argument("--check", action="store_true", help="compare the frequency-domain Fisher information with the time-domain one and stop")
    ap.add_argument("--write", type=Path, help="write the tables as Markdown to this file")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--method", default="adaptive", choices=METHODS, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one is not None:
        import warnings

        warnings.simplefilter("ignore")
        got = one(args.one, args.method, args)
        print(json.dumps(got))
        return 0
    if args.check:
        check([int(s) for s in args.sizes.split(",")], args.samples, args.seed, args.tones)
        return 0
    cmd = "python benchmarks/scaling.py " + " ".join(sys.argv[1:])
    print(f"random stable plants, m = {M_INPUTS}, p = n, every entry unknown; {args.samples} samples at {RATE:g} Hz, "
          f"{100 * NOISE:g} % noise; each size in its own process (timeout {args.timeout:g} s)", flush=True)
    lines = measure(args)
    print("\n" + "\n".join(lines))
    if args.write:
        args.write.write_text(document(cmd, args, lines), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
