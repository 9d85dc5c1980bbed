"""Robustness map: where adaptid's default pipeline works, where it does not, and whether its verdict says so.

    python benchmarks/robustness.py [--quick] [--lengths short] [--workers 2] [--write docs/robustness.md] [--json /tmp/rows.json]

Every combination of five systems, five input types, five measurement-noise
levels and two record lengths (250 cells), one fixed seed per cell. In each
cell the same record goes to adaptid's default pipeline (a configuration with
only [model] and [data]: every choice made from the data; for p < n with
observer.coupling = true, the README's recommendation) and to the three
baselines (``method="ls"``, ``"rls"``, ``"ukf"``, their defaults), all with the
same grey-box masks. ``--quick``: 2 systems x 2 inputs x 2 noise levels, short
records (a smoke test, about a minute).

Systems (time constants from the eigenvalues lambda: slowest 1 / min|Re lambda|
of the plant, fastest 1 / max|lambda| of the plant and of the loop the record
comes from; records of 10 (short) and 100 (long) slowest time constants,
sampled at about 30 samples per fastest time constant):

1. ``paper``: the paper's A = [[-1, 1], [-4, -2]], B = [[1], [2]], all of A and
   B unknown (eigenvalues -1.5 +- 1.94j: 0.67 s and 0.41 s; 75 Hz).
2. ``lightly damped``: mass-spring-damper x1' = x2, x2' = -k x1 - c x2 + u,
   k = 4, c = 0.2 (damping ratio 0.05, eigenvalues -0.1 +- 2.0j: 10 s and 0.5 s; 60 Hz);
   the kinematic row known, k, c and the input gain unknown.
3. ``unstable, closed loop``: A = [[-0.5, 1], [2, -0.8]] (eigenvalues +0.77,
   -2.07), B = [[0], [1]], like an aircraft short period without its pitch
   damper; flown under the state feedback u = r - K x, K = [4.85, 1.5]
   (A - B K has the poles -1.4 +- 1.43j, damping 0.7; 1.3 s and 0.48 s; 60 Hz). The closed loop is
   simulated, driven by r (the input signal below), u = r - K x computed from
   the true states (so u carries no measurement noise), and the open-loop
   (A, B) identified from (u, y), all of A and B unknown. Validated as the
   closed loop it was flown in: (A^ - B^ K, B^) simulated from r (an open-loop
   simulation of an unstable model, even the true one, diverges over the record).
4. ``DC motor, 1e4 scales``: speed w (rad/s, about 1e3) and current i (A,
   about 1e-1) of a small motor: w' = -(b/J) w + (Kt/J) i,
   i' = -(Ke/L) w - (R/L) i + V/L with J = 1e-7 kg m^2, b = 5e-8 N m s,
   Kt = Ke = 1e-3, R = 10 Ohm, L = 0.5 H: A = [[-0.5, 1e4], [-2e-3, -20]],
   B = [[0], [2]], input about 1.5 V (eigenvalues -1.59, -18.9: 0.63 s and
   0.053 s; 550 Hz). The suggested J = 1e-4, b = 1e-6, Kt = Ke = 0.01, R = 1,
   L = 1e-3 give time constants of 1 s and 1 ms (30 kHz for 100 s) and in the
   motor's band a speed/current ratio of R/Ke = 100, not 1e4; R/Ke = 1e4 here.
   All of A unknown, B[0, 0] known 0.
5. ``partial state``: the paper's Section IV.2 (examples/partial_state.toml):
   the same plant as 1 with only x1 measured (p = 1), unknowns A[0, 0] and
   B[0, 0], the rest known; adaptid with observer.coupling = true.

Inputs (band [f_lo, f_hi] = [0.3 min|lambda|, 3 max|lambda|] / 2 pi of the loop
the record comes from; amplitude 1, the motor 1.5 V):

- ``multisine``: 6 tones log-spaced over the band, random phases (seeded);
- ``prbs``: +-amplitude, maximal-length sequence, held for a fifth of the
  dominant time constant 1 / min|lambda|;
- ``doublets``: alternating 2-1-1 and 1-1 doublets (unit: the dominant time
  constant), separated by quiet time of 2 slowest time constants;
- ``chirp``: one linear sweep over the band across the record;
- ``near-constant``: a constant (the amplitude) plus a multisine of 1 % of it,
  from the equilibrium of the constant (a trimmed plant barely excited).

Records are simulated exactly (sines, steps, PRBS), the chirp with a
piecewise-linear interpolation on 16 points per sample interval.

Measurement noise: white, 0, 5, 20, 50 and 100 % of each output's standard
deviation (of that record without noise). Validation: a second record of the
same system and input type with another realization (other phases, PRBS seed,
doublet order and signs; the chirp swept downwards) and the same noise level,
noise of another seed; all records start from x = 0 except near-constant.

Per cell and method: the max relative parameter error over the unknown
entries, per entry |est - true| / |true|, a true 0 measured against the largest
|true| entry of its row of [A B]; the validation fit % (mean over the outputs,
-inf when the model's simulation diverges); whether the identified A is
unstable; the wall time of the fit; the verdict (fr.verdict: level and the
rules that fired). adaptid is scored by the estimates it returns (A_est); a
baseline by the better (lower error) of its time-averaged (A_est) and its final
estimates, as benchmarks/accuracy.py does (there over the seeds' median, here
per cell). A fit that raises an AdaptidError is recorded as "error", any other
exception as "crash"; neither stops the map.

It is a measurement: the summary states the targets ((a) adaptid no worse than
the best baseline in 90 % of the cells, (b) no `good` verdict on a model more
than twice as wrong as the best baseline's or unstable for a stable plant) and
what the code reaches; it asserts only that every cell has a result for every
method (and that the error measure gives 0 for the truth).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np

METHODS = ("adaptive", "ls", "rls", "ukf")
BASELINES = ("ls", "rls", "ukf")
INPUTS = ("multisine", "prbs", "doublets", "chirp", "near-constant")
NOISE = (0.0, 0.05, 0.20, 0.50, 1.00)
LENGTHS = ("short", "long")
CYCLES = {"short": 10.0, "long": 100.0}  # record length in slowest time constants
SAMPLES_PER_FAST = 30.0  # samples per fastest time constant (the low end of 30-50: the UKF baseline costs about 1 ms a sample)
MARKER = "<!-- generated above; the rules follow -->"
LEVEL_SHORT = {"good": "good", "questionable": "quest.", "failed": "failed", "error": "error", "crash": "crash", None: "n/a"}


@dataclass(frozen=True)
class System:
    key: str
    name: str
    A: tuple
    B: tuple
    p: int
    known_A: tuple  # the model's A: known entries, zeros at the unknown ones
    known_B: tuple
    unknown_A: tuple  # masks (1 = unknown)
    unknown_B: tuple
    amplitude: float = 1.0
    K: tuple | None = None  # state feedback u = r - K x of the loop the record is flown in
    observer: dict | None = None  # extra settings of adaptid's default pipeline

    @property
    def Am(self) -> np.ndarray:
        return np.array(self.A, dtype=float)

    @property
    def Bm(self) -> np.ndarray:
        return np.array(self.B, dtype=float)

    @property
    def A_loop(self) -> np.ndarray:
        """The dynamics the record comes from: A, or A - B K under feedback."""
        return self.Am if self.K is None else self.Am - self.Bm @ np.array(self.K, dtype=float)

    @property
    def tau_slow(self) -> float:
        return 1.0 / float(np.abs(np.linalg.eigvals(self.Am).real).min())

    @property
    def tau_fast(self) -> float:
        lam = np.concatenate([np.linalg.eigvals(self.Am), np.linalg.eigvals(self.A_loop)])
        return 1.0 / float(np.abs(lam).max())

    @property
    def tau_dom(self) -> float:
        return 1.0 / float(np.abs(np.linalg.eigvals(self.A_loop)).min())

    @property
    def rate_hz(self) -> float:
        r = SAMPLES_PER_FAST / self.tau_fast
        e = 10 ** np.floor(np.log10(r))
        return float(np.round(r / (e / 2)) * (e / 2))  # rounded to half a unit of its leading digit: 80, 85, 100, 750

    @property
    def band_hz(self) -> tuple[float, float]:
        w = np.abs(np.linalg.eigvals(self.A_loop))
        return 0.3 * float(w.min()) / (2 * np.pi), 3.0 * float(w.max()) / (2 * np.pi)

    @property
    def plant_stable(self) -> bool:
        return bool(np.linalg.eigvals(self.Am).real.max() < 0)

    def duration(self, length: str) -> float:
        return CYCLES[length] * self.tau_slow


_Z2 = ((0.0, 0.0), (0.0, 0.0))
SYSTEMS = [
    System("paper", "paper (well damped)", ((-1.0, 1.0), (-4.0, -2.0)), ((1.0,), (2.0,)), 2,
           _Z2, ((0.0,), (0.0,)), ((1, 1), (1, 1)), ((1,), (1,))),
    System("lightly damped", "mass-spring-damper, k = 4, c = 0.2", ((0.0, 1.0), (-4.0, -0.2)), ((0.0,), (1.0,)), 2,
           ((0.0, 1.0), (0.0, 0.0)), ((0.0,), (0.0,)), ((0, 0), (1, 1)), ((0,), (1,))),
    System("unstable", "open-loop unstable, identified in closed loop", ((-0.5, 1.0), (2.0, -0.8)), ((0.0,), (1.0,)), 2,
           _Z2, ((0.0,), (0.0,)), ((1, 1), (1, 1)), ((1,), (1,)), K=((4.85, 1.5),)),
    System("DC motor", "DC motor, speed ~1e3 rad/s and current ~1e-1 A", ((-0.5, 1.0e4), (-2.0e-3, -20.0)), ((0.0,), (2.0,)), 2,
           _Z2, ((0.0,), (0.0,)), ((1, 1), (1, 1)), ((0,), (1,)), amplitude=1.5),
    System("partial state", "paper Sec. IV.2, x1 measured (p = 1), coupling = true", ((-1.0, 1.0), (-4.0, -2.0)), ((1.0,), (2.0,)), 1,
           ((0.0, 1.0), (-4.0, -2.0)), ((0.0,), (2.0,)), ((1, 0), (0, 0)), ((1,), (0,)), observer={"coupling": True}),
]


# ---------------------------------------------------------------------------
# records


def input_specs(s: System, kind: str, duration: float, seed: int, validation: bool) -> list[dict]:
    """The [[simulation.input]] tables of one realization of an input type."""
    a = s.amplitude
    f_lo, f_hi = s.band_hz
    h = 1.0 / s.rate_hz
    rng = np.random.default_rng(seed)
    tones = np.geomspace(f_lo, f_hi, 6).tolist()
    if kind == "multisine":
        return [{"type": "multisine", "frequencies_hz": tones, "amplitude": a, "phases": rng.uniform(0, 2 * np.pi, 6).tolist()}]
    if kind == "prbs":
        hold = max(h, round(s.tau_dom / 5 / h) * h)
        count = int(np.ceil(duration / hold)) + 1
        bits = int(min(16, max(5, np.ceil(np.log2(count + 1)))))
        return [{"type": "prbs", "hold": hold, "bits": bits, "seed": int(rng.integers(1, 2**bits - 1)), "amplitude": a}]
    if kind == "doublets":
        unit = max(h, round(s.tau_dom / h) * h)
        quiet = 2.0 * s.tau_slow
        t = round((0.3 + 0.4 * rng.uniform()) * s.tau_slow / h) * h
        specs, k = [], 1 if validation else 0
        sign = -1.0 if validation else 1.0
        while True:
            steps = [(0, 1), (2, -2), (3, 2), (4, -1)] if k % 2 == 0 else [(0, 1), (1, -2), (2, 1)]  # 2-1-1, 1-1
            if t + steps[-1][0] * unit > duration:
                break
            specs += [{"type": "step", "time": t + i * unit, "amplitude": sign * a * c} for i, c in steps]
            t += steps[-1][0] * unit + quiet
            k += 1
            sign = -sign
        return specs or [{"type": "step", "time": 0.0, "amplitude": 0.0}]
    if kind == "chirp":
        f0, f1 = (f_hi, f_lo) if validation else (f_lo, f_hi)
        return [{"type": "chirp", "f0_hz": f0, "f1_hz": f1, "period": duration * (1 + 1e-9), "amplitude": a}]
    if kind == "near-constant":
        return [{"type": "step", "time": 0.0, "amplitude": a},
                {"type": "multisine", "frequencies_hz": tones, "amplitude": 0.01 * a, "phases": rng.uniform(0, 2 * np.pi, 6).tolist()}]
    raise ValueError(kind)


def make_record(s: System, kind: str, length: str, noise: float, input_seed: int, noise_seed: int, validation: bool):
    """(t, u, y, x, r): the plant input u, the noisy measurements y, the true states x and the
    reference r (= u in open loop)."""
    from adaptid.simulation.signals import make_components
    from adaptid.simulation.truth import measurement_noise_only, simulate

    duration = s.duration(length)
    t = np.arange(int(round(duration * s.rate_hz)) + 1) / s.rate_hz
    comps = make_components(input_specs(s, kind, float(t[-1]), input_seed, validation), 1, 0.0, float(t[-1]))
    A_loop, B = s.A_loop, s.Bm
    x0 = np.zeros(2)
    if kind == "near-constant":
        x0 = -np.linalg.solve(A_loop, B[:, 0] * s.amplitude)  # the equilibrium of the constant
    clean = simulate(A_loop, B, comps, t, x0, p=s.p, chirp_substeps=16)
    sd = np.std(clean.y, axis=0)
    sim = measurement_noise_only(clean, noise * sd, noise_seed)  # = simulate(..., measurement_noise=noise * sd, seed=noise_seed)
    r = sim.u
    u = r if s.K is None else r - sim.x @ np.array(s.K, dtype=float).T
    return t, u, sim.y, sim.x, r


# ---------------------------------------------------------------------------
# fits and scores


def config_for(s: System, method: str):
    from adaptid import parse_config

    d = {
        "model": {"n": 2, "m": 1, "p": s.p, "A": [list(r) for r in s.known_A], "B": [list(r) for r in s.known_B],
                  "unknown_A": [list(r) for r in s.unknown_A], "unknown_B": [list(r) for r in s.unknown_B]},
        "data": {"time": "t", "inputs": ["u"], "outputs": [f"x{i + 1}" for i in range(s.p)]},
    }
    if method == "adaptive" and s.observer:
        d["observer"] = dict(s.observer)
    return parse_config(d)


def rel_error(s: System, A_hat, B_hat) -> float:
    """max over the unknown entries of |est - true| / |true| (a true 0: / the largest |true| of its row of [A B])."""
    T = np.hstack([s.Am, s.Bm])
    E = np.hstack([np.asarray(A_hat, dtype=float), np.asarray(B_hat, dtype=float)])
    mask = np.hstack([np.array(s.unknown_A), np.array(s.unknown_B)]).astype(bool)
    scale = np.where(T != 0, np.abs(T), np.abs(T).max(axis=1, keepdims=True))
    with np.errstate(invalid="ignore"):
        err = np.abs(E - T) / scale
    v = err[mask]
    return float(np.max(v)) if np.all(np.isfinite(v)) else float("inf")


def validation_fit(s: System, A_hat, B_hat, val) -> float:
    """Mean validation fit % over the outputs (-inf when the simulation diverges); under feedback
    the closed loop (A^ - B^ K, B^) driven by r."""
    from adaptid import validate

    t, u, y, _, r = val
    A_hat, B_hat = np.asarray(A_hat, dtype=float), np.asarray(B_hat, dtype=float)
    if not (np.all(np.isfinite(A_hat)) and np.all(np.isfinite(B_hat))):
        return float("nan")
    if s.K is not None:
        A_hat, u = A_hat - B_hat @ np.array(s.K, dtype=float), r
    v = validate(A_hat, B_hat, t, u, y)
    if not v.simulation.stable:
        return float("-inf")
    return float(np.mean(v.fit_percent))


def verdict_of(fr) -> tuple[str | None, list[str], list[str]]:
    """(level, rules, messages) of fr.verdict; (None, [], []) while FitResult has no verdict."""
    v = getattr(fr, "verdict", None)
    if v is None:
        return None, [], []
    reasons = tuple(getattr(v, "reasons", ()) or ())
    return str(v.level), [f"{r.rule}:{r.level}" for r in reasons], [str(r.message) for r in reasons]


def unstable(A) -> bool:
    A = np.asarray(A, dtype=float)
    if not np.all(np.isfinite(A)):
        return True
    return bool(np.linalg.eigvals(A).real.max() > 0)


def seeds_of(si: int, ii: int, li: int, ni: int) -> tuple[int, int, int, int]:
    """(input seed fit, input seed validation, noise seed fit, noise seed validation): fixed per cell;
    the input realization shared by the noise levels of a row."""
    base = 10_000 * (si + 1) + 100 * ii + 10 * li
    return base + 1, base + 2, 7 * (base + ni) + 3, 7 * (base + ni) + 5


def one_cell(task) -> dict:
    si, ii, li, ni = task
    import adaptid
    from adaptid import Recording, fit

    s, kind, length, noise = SYSTEMS[si], INPUTS[ii], LENGTHS[li], NOISE[ni]
    is_fit, is_val, ns_fit, ns_val = seeds_of(si, ii, li, ni)
    cell = {"system": si, "input": ii, "length": li, "noise": ni, "methods": {}}
    t0 = time.perf_counter()
    try:
        rec_fit = make_record(s, kind, length, noise, is_fit, ns_fit, validation=False)
        rec_val = make_record(s, kind, length, noise, is_val, ns_val, validation=True)
    except Exception as e:  # noqa: BLE001 - a measurement: record, never stop the map
        for m in METHODS:
            cell["methods"][m] = {"status": "crash", "message": f"simulation: {type(e).__name__}: {e}"[:300]}
        return cell
    t, u, y, _, _ = rec_fit
    cell["samples"] = int(len(t))
    rec = Recording(t, u.reshape(len(t), 1), y)
    for m in METHODS:
        out: dict = {"status": "ok"}
        c0 = time.perf_counter()
        try:
            fr = fit(config_for(s, m), rec, method=m)
            out["seconds"] = time.perf_counter() - c0
            cands = [("estimate", fr.A_est, fr.B_est)]
            if m != "adaptive":
                cands.append(("final", fr.A_hat, fr.B_hat))
            errs = [rel_error(s, A, B) for _, A, B in cands]
            k = int(np.argmin(errs))
            which, A_hat, B_hat = cands[k]
            out.update(error=errs[k], which=which, unstable=unstable(A_hat), fit=validation_fit(s, A_hat, B_hat, rec_val),
                       A=np.asarray(A_hat).tolist(), B=np.asarray(B_hat).tolist())
            out["verdict"], out["rules"], out["messages"] = verdict_of(fr)
            if m == "adaptive":
                out["estimate_kind"] = fr.estimate_kind
                out["complete"] = fr.complete
        except adaptid.AdaptidError as e:
            out = {"status": "error", "seconds": time.perf_counter() - c0, "message": f"{type(e).__name__}: {e}"[:300]}
        except Exception as e:  # noqa: BLE001
            out = {"status": "crash", "seconds": time.perf_counter() - c0,
                   "message": f"{type(e).__name__}: {e}"[:300], "trace": traceback.format_exc()[-1500:]}
        cell["methods"][m] = out
    cell["seconds"] = time.perf_counter() - t0
    return cell


# ---------------------------------------------------------------------------
# summary


def err_of(cell, m) -> float:
    r = cell["methods"][m]
    return r["error"] if r["status"] == "ok" else float("inf")


def best_baseline(cell) -> tuple[str | None, float]:
    errs = {m: err_of(cell, m) for m in BASELINES}
    m = min(errs, key=lambda k: errs[k])
    return (m, errs[m]) if np.isfinite(errs[m]) else (None, float("inf"))


def level_of(cell) -> str | None:
    r = cell["methods"]["adaptive"]
    return r["status"] if r["status"] != "ok" else r.get("verdict")


def fmt(v: float) -> str:
    if not np.isfinite(v):
        return "inf"
    if v == 0:
        return "0"
    if v < 1e-3:
        return f"{v:.0e}"
    return f"{v:.2g}" if v < 10 else f"{v:.0f}"


def false_good(cell) -> str | None:
    """Why a `good` verdict is false (the model twice as wrong as the best baseline's, or unstable
    for a stable plant), else None."""
    r = cell["methods"]["adaptive"]
    if r["status"] != "ok" or r.get("verdict") != "good":
        return None
    _, be = best_baseline(cell)
    why = []
    if r["error"] > 2 * be:
        why.append(f"error {fmt(r['error'])} > 2 x best baseline {fmt(be)}")
    if r["unstable"] and SYSTEMS[cell["system"]].plant_stable:
        why.append("unstable model of a stable plant")
    return "; ".join(why) or None


def cell_name(cell) -> str:
    return f"{SYSTEMS[cell['system']].key}, {INPUTS[cell['input']]}, {LENGTHS[cell['length']]}, noise {NOISE[cell['noise']]:.0%}"


def report(cells: list[dict], args, elapsed: float, load: float = float("nan")) -> list[str]:
    lines: list[str] = []

    def out(s=""):
        lines.append(s)

    sys_idx = sorted({c["system"] for c in cells})
    in_idx = sorted({c["input"] for c in cells})
    len_idx = sorted({c["length"] for c in cells})
    nz_idx = sorted({c["noise"] for c in cells})
    by = {(c["system"], c["input"], c["length"], c["noise"]): c for c in cells}
    N = len(cells)

    ad = np.array([err_of(c, "adaptive") for c in cells])
    bb = np.array([best_baseline(c)[1] for c in cells])
    no_worse = ad <= bb
    near = no_worse | (ad <= 1.1 * bb) | ((ad < 0.01) & (bb < 0.01))
    fg = [(c, false_good(c)) for c in cells]
    fg = [(c, w) for c, w in fg if w]

    out("## Summary")
    out()
    out(f"{N} cells ({len(sys_idx)} systems x {len(in_idx)} inputs x {len(len_idx)} lengths x {len(nz_idx)} noise levels), one seed each.")
    out()
    out(f"- **(a) adaptid no worse than the best baseline** (max relative parameter error <= the lowest of ls, rls, ukf): "
        f"**{no_worse.mean():.0%}** of the cells ({int(no_worse.sum())} of {N}; target 90 %). Counting as ties the cells within "
        f"10 % of it or with both errors below 0.01: {near.mean():.0%}.")
    harmless = sum(1 for c, _ in fg if err_of(c, "adaptive") < 0.05)
    out(f"- **(b) false `good` verdicts** (a `good` model more than twice as wrong as the best baseline's, or unstable while the "
        f"plant is stable): **{len(fg)}** (target 0){f'; {harmless} of them with an error below 0.05' if fg else ''}.")
    for c, why in fg:
        r = c["methods"]["adaptive"]
        bm, _ = best_baseline(c)
        out(f"  - {cell_name(c)}: {why} (best baseline {bm}; validation fit {r['fit']:.1f} %)")
    out("- **(c) the verdict against the error**:")
    out()
    out("  | verdict | cells | median error | 90th percentile | error < 0.05 | error > 2 x best baseline |")
    out("  |---|---|---|---|---|---|")
    for lev in ("good", "questionable", "failed", "error", "crash", None):
        sel = [i for i, c in enumerate(cells) if level_of(c) == lev]
        if not sel:
            if lev in ("good", "questionable", "failed"):
                out(f"  | {lev} | 0 | - | - | - | - |")
            continue
        e = ad[sel]
        fin = e[np.isfinite(e)]
        med = fmt(float(np.median(e))) if len(e) else "-"
        p90 = fmt(float(np.percentile(e, 90))) if len(fin) == len(e) else (fmt(float(np.percentile(e, 90))) if len(fin) else "inf")
        worse = int(np.sum(ad[sel] > 2 * bb[sel]))
        out(f"  | {lev or 'n/a (no verdict)'} | {len(sel)} | {med} | {p90} | {np.mean(e < 0.05):.0%} | {worse} |")
    out()
    out(f"- **(d) adaptid's error below 0.05**: {np.mean(ad < 0.05):.0%} of the cells; **below 0.2**: {np.mean(ad < 0.2):.0%} "
        f"(the best baseline in each cell: {np.mean(bb < 0.05):.0%} and {np.mean(bb < 0.2):.0%}).")
    out()

    # where adaptid loses most
    ratio = np.where(np.isfinite(ad) & np.isfinite(bb), ad / np.maximum(bb, 1e-300), np.where(np.isfinite(ad), 0.0, np.inf))
    worst = [i for i in np.argsort(-ratio, kind="stable") if ratio[i] > 1][:12]
    if worst:
        out("### Where adaptid loses to the best baseline most")
        out()
        out("| cell | adaptid | best baseline | ratio | verdict | validation fit % (adaptid / baseline) |")
        out("|---|---|---|---|---|---|")
        for i in worst:
            c = cells[i]
            r = c["methods"]["adaptive"]
            bm, be = best_baseline(c)
            fa = f"{r['fit']:.1f}" if r["status"] == "ok" else r["status"]
            fb = f"{c['methods'][bm]['fit']:.1f}" if bm else "-"
            ae = fmt(ad[i]) if r["status"] == "ok" else f"{r['status']} ({r.get('message', '')[:80]})"
            out(f"| {cell_name(c)} | {ae} | {bm} {fmt(be)} | {fmt(ratio[i])} | {LEVEL_SHORT[level_of(c)]} | {fa} / {fb} |")
        out()

    # verdict rules
    counts: dict[str, list[int]] = {}
    for c in cells:
        r = c["methods"]["adaptive"]
        for rule in r.get("rules", []) or []:
            counts.setdefault(rule, [0, 0])
            counts[rule][0] += 1
            counts[rule][1] += int(r["error"] < 0.05)
    if counts:
        out("### Which verdict rules fired (adaptid's fits)")
        out()
        out("| rule:level | cells | of them with error < 0.05 |")
        out("|---|---|---|")
        for rule, (k, small) in sorted(counts.items(), key=lambda kv: -kv[1][0]):
            out(f"| {rule} | {k} | {small} |")
        out()

    # per system
    out("## The map")
    out()
    out("Each cell: adaptid's max relative parameter error / the best baseline and its error · adaptid's verdict")
    out("(quest. = questionable). ⚠ marks a false `good` (b). Rows: input and record length; columns: measurement noise")
    out("as a share of each output's standard deviation.")
    out()
    for si in sys_idx:
        s = SYSTEMS[si]
        lam = np.linalg.eigvals(s.Am)
        f_lo, f_hi = s.band_hz
        out(f"### {si + 1}. {s.name}")
        out()
        out(f"A = {np.array(s.A).tolist()}, B = {np.array(s.B).tolist()}, eigenvalues {', '.join(_eig(z) for z in _uniq(lam))}"
            + (f"; flown under u = r - K x, K = {list(s.K[0])} (closed-loop eigenvalues {', '.join(_eig(z) for z in _uniq(np.linalg.eigvals(s.A_loop)))})" if s.K else "")
            + f". {int(np.sum(s.unknown_A) + np.sum(s.unknown_B))} unknowns; slowest time constant {s.tau_slow:.3g} s, fastest {s.tau_fast:.3g} s; "
            f"{s.rate_hz:g} Hz; records of {s.duration('short'):.3g} s and {s.duration('long'):.3g} s; input band {f_lo:.2g}-{f_hi:.2g} Hz"
            + (f"; observer {s.observer}" if s.observer else "") + ".")
        out()
        out("| input, length | " + " | ".join(f"{NOISE[n]:.0%}" for n in nz_idx) + " |")
        out("|---|" + "---|" * len(nz_idx))
        for ii in in_idx:
            for li in len_idx:
                row = []
                for ni in nz_idx:
                    c = by[(si, ii, li, ni)]
                    r = c["methods"]["adaptive"]
                    bm, be = best_baseline(c)
                    a_txt = fmt(r["error"]) if r["status"] == "ok" else r["status"]
                    b_txt = f"{bm} {fmt(be)}" if bm else "all failed"
                    if r["status"] == "ok" and np.isfinite(be) and r["error"] <= be:
                        a_txt = f"**{a_txt}**"
                    mark = " ⚠" if false_good(c) else ""
                    row.append(f"{a_txt} / {b_txt} · {LEVEL_SHORT[level_of(c)]}{mark}")
                out(f"| {INPUTS[ii]}, {LENGTHS[li]} | " + " | ".join(row) + " |")
        out()
    out("Bold: adaptid no worse than the best baseline.")
    out()

    # per method overall
    out("## Per method, over all cells")
    out()
    out("| method | median error | error < 0.05 | error < 0.2 | median validation fit % | unstable models (stable plants) | errors | median wall time (s) | max wall time (s) |")
    out("|---|---|---|---|---|---|---|---|---|")
    for m in METHODS:
        rs = [c["methods"][m] for c in cells]
        e = np.array([err_of(c, m) for c in cells])
        fits = np.array([r["fit"] for r in rs if r["status"] == "ok"])
        fits = fits[~np.isnan(fits)]
        unst = sum(1 for c in cells if c["methods"][m]["status"] == "ok" and c["methods"][m]["unstable"] and SYSTEMS[c["system"]].plant_stable)
        nerr = sum(1 for r in rs if r["status"] != "ok")
        secs = np.array([r.get("seconds", np.nan) for r in rs], dtype=float)
        label = "adaptid (defaults)" if m == "adaptive" else m
        note = " (better of averaged and final)" if m != "adaptive" else ""
        out(f"| {label}{note} | {fmt(float(np.median(e)))} | {np.mean(e < 0.05):.0%} | {np.mean(e < 0.2):.0%} | "
            f"{np.median(fits) if len(fits) else float('nan'):.1f} | {unst} | {nerr} | {np.nanmedian(secs):.2g} | {np.nanmax(secs):.3g} |")
    out()
    bad = [(c, m, c["methods"][m]) for c in cells for m in METHODS if c["methods"][m]["status"] != "ok"]
    if bad:
        out("### Fits that raised")
        out()
        shown = {}
        for c, m, r in bad:
            shown.setdefault((m, r["status"], r.get("message", "")[:60]), []).append(c)
        for (m, st, msg), cs in sorted(shown.items(), key=lambda kv: -len(kv[1])):
            out(f"- {m}, {st}, {len(cs)} cell(s) (e.g. {cell_name(cs[0])}): {cs[0]['methods'][m].get('message', '')[:200]}")
        out()
    out(f"{N} cells, {N * len(METHODS)} fits in {elapsed:.0f} s on {args.workers} processes "
        f"(sum of the cells' times {sum(c.get('seconds', 0.0) for c in cells):.0f} s; load average {load:.1f} at the start: "
        "the wall times are of a shared machine).")
    return lines


def _uniq(lam):
    out = []
    for z in lam:
        if z.imag < -1e-12:
            continue
        out.append(z)
    return out


def _eig(z: complex) -> str:
    return f"{z.real:.3g}" if abs(z.imag) < 1e-12 else f"{z.real:.3g} ± {abs(z.imag):.3g}j"


# ---------------------------------------------------------------------------
# figure


def plot(cells: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    sys_idx = sorted({c["system"] for c in cells})
    in_idx = sorted({c["input"] for c in cells})
    len_idx = sorted({c["length"] for c in cells})
    nz_idx = sorted({c["noise"] for c in cells})
    by = {(c["system"], c["input"], c["length"], c["noise"]): c for c in cells}
    rows = [(ii, li) for ii in in_idx for li in len_idx]
    ncol = min(3, len(sys_idx))
    nrow = int(np.ceil(len(sys_idx) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 0.5 * len(rows) * nrow + 1.6 * nrow + 0.6), squeeze=False)
    norm = TwoSlopeNorm(vmin=-2.0, vcenter=0.0, vmax=2.0)
    cmap = plt.get_cmap("RdBu_r")
    letter = {"good": "G", "questionable": "Q", "failed": "F", "error": "E", "crash": "C", None: "?"}
    im = None
    for k, si in enumerate(sys_idx):
        ax = axes[k // ncol, k % ncol]
        Z = np.full((len(rows), len(nz_idx)), np.nan)
        for r, (ii, li) in enumerate(rows):
            for j, ni in enumerate(nz_idx):
                c = by[(si, ii, li, ni)]
                a, (_, b) = err_of(c, "adaptive"), best_baseline(c)
                if np.isfinite(a) and np.isfinite(b):
                    z = np.log10(max(a, 1e-12) / max(b, 1e-12))
                elif np.isfinite(a):
                    z = -2.0
                else:
                    z = 2.0
                Z[r, j] = np.clip(z, -2, 2)
                lev = level_of(c)
                fgm = "!" if false_good(c) else ""
                txt = f"{letter[lev]}{fgm}\n{fmt(a) if np.isfinite(a) else '-'}"
                ax.text(j, r, txt, ha="center", va="center", fontsize=7,
                        color="white" if abs(Z[r, j]) > 1.3 else "black", fontweight="bold" if fgm else "normal")
        im = ax.imshow(Z, cmap=cmap, norm=norm, aspect="auto")
        ax.set_xticks(range(len(nz_idx)), [f"{NOISE[n]:.0%}" for n in nz_idx], fontsize=8)
        ax.set_yticks(range(len(rows)), [f"{INPUTS[ii]}, {LENGTHS[li]}" for ii, li in rows], fontsize=8)
        ax.set_xlabel("measurement noise (share of output std)", fontsize=8)
        ax.set_title(f"{si + 1}. {SYSTEMS[si].name}", fontsize=9)
        for r in range(1, len(rows)):
            if len(len_idx) > 1 and r % len(len_idx) == 0:
                ax.axhline(r - 0.5, color="k", lw=0.6)
    for k in range(len(sys_idx), nrow * ncol):
        axes[k // ncol, k % ncol].axis("off")
    fig.suptitle("adaptid's default pipeline against the best of ls, rls, ukf (colour: log10 of the ratio of their max relative\n"
                 "parameter errors); text: adaptid's verdict (G good, Q questionable, F failed, E error, C crash; ! a false good) "
                 "and its error", fontsize=9)
    fig.tight_layout(rect=(0, 0, 0.9, 0.95))
    if im is not None:
        cax = fig.add_axes([0.91, 0.15, 0.012, 0.7])
        cb = fig.colorbar(im, cax=cax)
        cb.set_label("log10(adaptid error / best baseline error)\n< 0: adaptid better (blue), > 0: worse (red)", fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------


def _version() -> str:
    """The commit of the package, and whether its src/ had uncommitted changes."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "src"], cwd=root, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown commit"
    return f"commit {head}" + (" with uncommitted changes in src/" if dirty else "") if head else "unknown commit"


def _crashed(tk, message: str) -> dict:
    return {"system": tk[0], "input": tk[1], "length": tk[2], "noise": tk[3],
            "methods": {m: {"status": "crash", "message": message[:300]} for m in METHODS}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", type=Path, help="write the Markdown report here (and the figure beside it, .png)")
    ap.add_argument("--quick", action="store_true", help="2 systems x 2 inputs x 2 noise levels, short records: a smoke test")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--json", type=Path, help="dump every cell's results (estimates, verdict messages) here")
    ap.add_argument("--lengths", default="short,long", help="record lengths to run, of short,long (long records take about 10 times longer)")
    args = ap.parse_args()

    for s in SYSTEMS:  # the error measure is 0 at the truth
        assert rel_error(s, s.Am, s.Bm) == 0.0

    if args.quick:
        tasks = [(si, ii, 0, ni) for si in (0, 4) for ii in (0, 1) for ni in (0, 3)]
    else:
        lens = [LENGTHS.index(x) for x in args.lengths.split(",")]
        tasks = [(si, ii, li, ni) for si in range(len(SYSTEMS)) for ii in range(len(INPUTS))
                 for li in lens for ni in range(len(NOISE))]
    # the whole package imported once, before the workers fork: every cell runs the same code, even while src/ is edited
    import importlib
    import pkgutil

    import adaptid

    for mod in pkgutil.walk_packages(adaptid.__path__, "adaptid."):
        if not mod.name.endswith("__main__"):
            try:
                importlib.import_module(mod.name)
            except Exception as e:  # noqa: BLE001 - an optional part (a plotting app) may not import
                print(f"note: {mod.name} does not import ({type(e).__name__}: {e})", file=sys.stderr)
    version = _version()

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    # the long records first, so that the pool does not end on them
    todo = sorted(tasks, key=lambda tk: -SYSTEMS[tk[0]].duration(LENGTHS[tk[2]]) * SYSTEMS[tk[0]].rate_hz)
    t0 = time.perf_counter()
    cells = []
    for attempt in range(3):  # a worker that dies (a crash in compiled code) breaks the pool: the rest run again
        broken = []
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            futs = {pool.submit(one_cell, tk): tk for tk in todo}
            for f in as_completed(futs):
                tk = futs[f]
                try:
                    c = f.result()
                except BrokenProcessPool as e:
                    if attempt < 2:
                        broken.append(tk)
                        continue
                    c = _crashed(tk, f"worker died: {e}")
                except Exception as e:  # noqa: BLE001 - record it, go on
                    c = _crashed(tk, f"worker: {type(e).__name__}: {e}")
                cells.append(c)
                r = c["methods"]["adaptive"]
                bm, be = best_baseline(c)
                print(f"[{len(cells):3d}/{len(tasks)} {time.perf_counter() - t0:6.0f} s] {cell_name(c):55s} adaptid "
                      f"{fmt(r['error']) if r['status'] == 'ok' else r['status']:>7s} ({LEVEL_SHORT[level_of(c)]}), "
                      f"best baseline {bm} {fmt(be)}  [{c.get('seconds', 0):.1f} s]", flush=True)
        if not broken:
            break
        print(f"a worker died; running the {len(broken)} unfinished cells again", flush=True)
        todo = broken
    elapsed = time.perf_counter() - t0
    cells.sort(key=lambda c: (c["system"], c["input"], c["length"], c["noise"]))

    # every cell has a result for every method (a value, or "error"/"crash" recorded)
    assert len(cells) == len(tasks) and {(c["system"], c["input"], c["length"], c["noise"]) for c in cells} == set(tasks)
    for c in cells:
        for m in METHODS:
            r = c["methods"].get(m)
            assert r is not None and r["status"] in ("ok", "error", "crash"), (cell_name(c), m)
            assert r["status"] != "ok" or (isinstance(r["error"], float) and not np.isnan(r["error"])), (cell_name(c), m)

    lines = report(cells, args, elapsed, load)
    print("\n".join(lines))
    if any(c["methods"]["adaptive"].get("status") == "ok" and c["methods"]["adaptive"].get("verdict") is None for c in cells):
        print("WARNING: FitResult has no verdict in this version of adaptid; the verdict columns say n/a", file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps(cells, indent=1, default=lambda o: None if o is None else str(o)))
        print(f"wrote {args.json}")
    if args.write:
        png = args.write.with_suffix(".png")
        plot(cells, png)
        cmd = ("python benchmarks/robustness.py" + (" --quick" if args.quick else "") + f" --workers {args.workers} --write {args.write}"
               + ("" if args.quick or args.lengths == "short,long" else f" --lengths {args.lengths}"))
        header = [
            "# Robustness map: where adaptid's default pipeline works, and whether its verdict says so",
            "",
            f"Regenerated by `{cmd}` ({elapsed / 60:.0f} minutes on {args.workers} processes; machine: {os.cpu_count()} cores, "
            f"{platform.machine()}, Python {platform.python_version()}; {_dt.date.today().isoformat()}; adaptid {version}).",
            "The systems, inputs, noise, record lengths and scores are described in the script's docstring and below. adaptid runs its",
            "default pipeline (a configuration with only [model] and [data]; for p < n with `observer.coupling = true`) and is scored by",
            "the estimates it returns (`FitResult.A_est`); the baselines (`method = \"ls\" | \"rls\" | \"ukf\"`, their defaults) by the",
            "better (lower error) of their time-averaged and final estimates, as benchmarks/accuracy.py does. Error: the max over the",
            "unknown entries of |est - true| / |true| (a true 0 measured against the largest |true| entry of its row of [A B]). One fixed",
            "seed per cell; a measurement, not a test: the targets below are goals, not assertions.",
            "",
            f"![the map: log10(adaptid error / best baseline error) per cell, with the verdict]({png.name})",
            "",
        ]
        tail = ""
        if args.write.exists():
            old = args.write.read_text()
            if MARKER in old:
                tail = old[old.index(MARKER) + len(MARKER):]
        args.write.write_text("\n".join(header + lines) + "\n\n" + MARKER + (tail if tail else "\n"))
        print(f"wrote {args.write} and {png}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
    sys.exit(main())
