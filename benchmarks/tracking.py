"""Tracking parameters that change: adaptid's online observer against RLS with forgetting and
the augmented-state UKF with random-walk parameters, on the same samples.

    python benchmarks/tracking.py [--seeds 2] [--quick] [--write docs/tracking.md]

Plants (benchmarks/accuracy.py's data): the paper's full-state example, an aircraft's short
period (angle of attack and pitch rate of the aircraft-pitch model) and the DC motor. Changes:
a step of 25 % in two entries (one of A, one of B) at the middle of the record, a ramp of the
same size over the middle third, and none. White measurement noise of 0, 2 and 5 % of each
output's standard deviation.

Every method sees the samples once, in order, as a stream feeds them, and chooses what it
needs from the first STARTUP samples (the start-up window of `adaptid stream`):
- adaptid: the observer that `adaptid stream` chooses for a configuration with only [model],
  [data] and observer.memory_s (identify/startup.py; the knob: memory_s, seconds);
- RLS: exponential forgetting per row on a state-variable filter, as `adaptid stream --method rls`
  runs it (identify/trackers.py; the knob: observer.memory_s, which sets the memory
  h / (1 - lambda), seconds); its filter at 3 x the input band of the window;
- UKF: the joint state and parameter UKF, as `adaptid stream --method ukf` runs it
  (identify/trackers.py; the knob: ukf.parameter_noise, the parameters' random-walk intensity
  relative to their prior per sqrt(s)); its measurement noise and prior from the window.

Measures, per run: the relative error of the two entries that change (the larger of
|theta^_j(t) - theta_j(t)| / |theta_j(t)|; the others may be far smaller or larger than they
are, and a norm would hide them) over time (its RMS after the start-up window: the tracking RMSE), the settling time after the
step (from the step until the error stays below 10 %), the steady-state error (the median
error over the second half of the record without a change) and the rate (samples per
second through the method, the start-up choice included). Each method runs at a ladder of its
knob's values; the comparison is at equal steady-state error: for each method the settling
time interpolated (in log-log) at the steady-state error of adaptid's default memory on the
same case. Medians over the seeds. ``--write``: the tables and the figure go into that file
from MARK on (the text above it kept), the figure beside it (.png).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one thread per worker: the workers run side by side

STARTUP = 2000  # samples of the start-up window (identify/startup.py STARTUP_SAMPLES)
MARK = "<!-- benchmarks/tracking.py writes from here on -->"
SETTLE = 0.10  # settled: the relative parameter error stays below this
STEP = 0.25  # the size of the change, relative to each changed entry


@dataclass(frozen=True)
class Plant:
    name: str
    A: list
    B: list
    rate_hz: float
    duration: float
    inputs: list
    changed: tuple  # ((row, column) of A, (row, column) of B): the entries that change
    unknown_A: list | None = None


PLANTS = [
    Plant("paper", [[-1.0, 1.0], [-4.0, -2.0]], [[1.0], [2.0]], 50.0, 240.0,
          [{"type": "sine", "omega": 1.0}, {"type": "sine", "omega": 5.0}], ((1, 0), (1, 0))),
    Plant("aircraft short period", [[-0.313, 56.7], [-0.0139, -0.426]], [[0.232], [0.0203]], 50.0, 240.0,
          [{"type": "multisine", "frequencies_hz": [0.03, 0.07, 0.15, 0.3, 0.6, 1.0], "amplitude": 0.1}], ((1, 1), (1, 0))),
    Plant("DC motor", [[-10.0, 1.0], [-0.02, -2.0]], [[0.0], [2.0]], 100.0, 120.0,
          [{"type": "multisine", "frequencies_hz": [0.05, 0.13, 0.3, 0.7, 1.3, 2.1], "amplitude": 2.0}], ((1, 1), (1, 0)),
          unknown_A=[[1, 1], [1, 1]]),
]
CHANGES = ("step", "ramp", "none")
NOISE = (0.0, 0.02, 0.05)
METHODS = ("adaptid", "rls", "ukf")
LABEL = {"adaptid": "adaptid (observer, memory_s)", "rls": "RLS (forgetting)", "ukf": "UKF (random-walk parameters)"}
# each method's knob ladder: adaptid's memory_s and RLS's memory in seconds, the UKF's random-walk intensity
KNOBS = {"adaptid": (0.5, 1.0, 2.0, 4.0, 8.0, 16.0), "rls": (0.5, 1.0, 2.0, 4.0, 8.0, 16.0), "ukf": (1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4)}
KNOB = {"adaptid": "memory_s (s)", "rls": "memory h/(1-lambda) (s)", "ukf": "parameter_noise"}


def truth_of(plant: Plant, change: str, t: np.ndarray):
    """A(t), B(t) as (N, n, n), (N, n, m) arrays: the change's profile s(t) in [0, 1] times STEP."""
    T = t[-1]
    if change == "step":
        s = (t >= 0.5 * T).astype(float)
    elif change == "ramp":
        s = np.clip((t - T / 3) / (T / 3), 0.0, 1.0)
    else:
        s = np.zeros_like(t)
    A = np.repeat(np.array(plant.A, dtype=float)[None], len(t), axis=0)
    B = np.repeat(np.array(plant.B, dtype=float)[None], len(t), axis=0)
    (ia, ja), (ib, jb) = plant.changed
    A[:, ia, ja] *= 1.0 + STEP * s
    B[:, ib, jb] *= 1.0 - STEP * s
    return A, B


def simulate(plant: Plant, change: str, noise: float, seed: int):
    """(t, u, y, x, A(t), B(t)): RK4 with 8 steps per sample, u evaluated at every stage."""
    from adaptid.simulation.signals import evaluate, make_components

    n, m = np.array(plant.B).shape
    t = np.arange(int(round(plant.duration * plant.rate_hz)) + 1) / plant.rate_hz
    comps = make_components(plant.inputs, m, 0.0, float(t[-1]))
    A, B = truth_of(plant, change, t)
    sub = 8
    h = (t[1] - t[0]) / sub
    x = np.zeros((len(t), n))
    z = np.zeros(n)
    for k in range(len(t) - 1):
        Ak, Bk = A[k], B[k]
        ts = t[k] + h * np.arange(2 * sub + 1) / 2
        us = evaluate(comps, ts, m)
        for j in range(sub):
            u0, u1, u2 = us[2 * j], us[2 * j + 1], us[2 * j + 2]
            k1 = Ak @ z + Bk @ u0
            k2 = Ak @ (z + 0.5 * h * k1) + Bk @ u1
            k3 = Ak @ (z + 0.5 * h * k2) + Bk @ u1
            k4 = Ak @ (z + h * k3) + Bk @ u2
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[k + 1] = z
    u = evaluate(comps, t, m)
    rng = np.random.default_rng(seed)
    y = x + rng.standard_normal(x.shape) * noise * np.std(x, axis=0)
    return t, u, y, x, A, B


def config_for(plant: Plant, memory_s: float | None = None, **tables):
    from adaptid.inputs.config import parse

    n, m = np.array(plant.B).shape
    A, B = np.array(plant.A), np.array(plant.B)
    uA = plant.unknown_A if plant.unknown_A is not None else (A != 0).astype(int).tolist()
    uB = (B != 0).astype(int).tolist()
    ob = {} if memory_s is None else {"observer": {"memory_s": memory_s}}
    return parse({
        "model": {"n": n, "m": m, "p": n, "A": np.zeros((n, n)).tolist(), "B": np.zeros((n, m)).tolist(), "unknown_A": uA, "unknown_B": uB},
        "data": {"time": "t", "inputs": [f"u{j + 1}" for j in range(m)], "outputs": [f"x{i + 1}" for i in range(n)]},
        **ob, **tables,
    })


def run_method(method: str, knob: float, plant: Plant, t, u, y) -> tuple[np.ndarray, float]:
    """theta (N, q) of the method on the samples, and the seconds it took (the choice included):
    each chosen from the start-up window as `adaptid stream [--method rls|ukf]` chooses it."""
    from adaptid.identify.startup import choose
    from adaptid.identify.trackers import choose_tracker

    w = slice(0, STARTUP)
    t0 = time.perf_counter()
    if method == "adaptid":
        s = choose(config_for(plant, knob), t[w], y[w], u[w])
        _, theta, *_ = s.observer.feed(t, y, u)
    else:  # RLS: its forgetting from memory_s = the knob; the UKF: its parameter_noise
        cfg = config_for(plant, knob) if method == "rls" else config_for(plant, ukf={"parameter_noise": knob})
        tracker, _ = choose_tracker(cfg, method, t[w], y[w], u[w])
        _, theta = tracker.feed(t, y, u)
    return np.asarray(theta), time.perf_counter() - t0


def measures(plant: Plant, change: str, t, theta, A, B) -> dict:
    cfg = config_for(plant)
    mdl = cfg.model
    true = np.array([mdl.theta_of(A[k], B[k]) for k in range(len(t))])
    names = mdl.parameter_names()
    (ia, ja), (ib, jb) = plant.changed
    cols = [names.index(f"A[{ia + 1},{ja + 1}]"), names.index(f"B[{ib + 1},{jb + 1}]")]
    err = np.max(np.abs(theta[:, cols] - true[:, cols]) / np.abs(true[:, cols]), axis=1)  # the entries that change
    err = np.where(np.isfinite(err), err, np.inf)
    after = t >= t[min(STARTUP, len(t) - 1)]
    # steady: the no-change record's median error over its second half; the others' over the last fifth (every change over)
    late = t >= (0.5 if change == "none" else 0.8) * t[-1]
    out = {"rmse": float(np.sqrt(np.mean(np.minimum(err[after], 1e3) ** 2))), "steady": float(np.median(err[late]))}
    if change == "step":
        t_step = 0.5 * t[-1]
        above = np.flatnonzero((t >= t_step) & (err > SETTLE))
        out["settle"] = float(t[above[-1]] - t_step) + float(t[1] - t[0]) if len(above) else 0.0
        if len(above) and above[-1] == len(t) - 1:
            out["settle"] = float("inf")
    out["err"] = err
    return out


def one(args) -> list[dict]:
    """Every method at every knob value on one simulated case (plant, change, noise, seed)."""
    pi, change, noise, seed = args
    plant = PLANTS[pi]
    t, u, y, x, A, B = simulate(plant, change, noise, seed)
    keep = np.linspace(0, len(t) - 1, 600).astype(int)
    out = []
    for method in METHODS:
        for knob in KNOBS[method]:
            row = {"plant": pi, "change": change, "noise": noise, "seed": seed, "method": method, "knob": knob}
            try:
                theta, sec = run_method(method, knob, plant, t, u, y)
                m = measures(plant, change, t, theta, A, B)
            except Exception as e:  # a method that fails on a case is reported, not hidden
                out.append({**row, "failed": f"{type(e).__name__}: {e}"})
                continue
            err = m.pop("err")
            out.append({**row, "rate": len(t) / sec, "t": t[keep], "err": err[keep], **m})
    return out


def at_equal_steady(rows: list[dict], target: float) -> dict:
    """Settling time and tracking RMSE of one method interpolated (log-log) at the steady-state error target."""
    pts = sorted((r["steady"], r.get("settle", np.nan), r["rmse"], r["knob"]) for r in rows if np.isfinite(r["steady"]))
    if not pts:
        return {"settle": np.nan, "rmse": np.nan, "knob": np.nan, "reached": False}
    s = np.array([p[0] for p in pts])
    if target < s[0] or target > s[-1]:
        best = pts[0] if target < s[0] else pts[-1]
        return {"settle": best[1], "rmse": best[2], "knob": best[3], "reached": False, "steady": best[0]}
    j = int(np.clip(np.searchsorted(s, target), 1, len(s) - 1))  # the two values of the ladder around the target
    w = 0.0 if s[j] == s[j - 1] else float(np.log(target / s[j - 1]) / np.log(s[j] / s[j - 1]))
    out = {"reached": True, "steady": target}
    for key, col in (("settle", 1), ("rmse", 2), ("knob", 3)):
        a, b = float(pts[j - 1][col]), float(pts[j][col])
        if not (np.isfinite(a) and np.isfinite(b)):
            out[key] = float("inf")  # a neighbour never settled
        elif a <= 0 or b <= 0:
            out[key] = (1 - w) * a + w * b
        else:
            out[key] = float(np.exp((1 - w) * np.log(a) + w * np.log(b)))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="the paper's plant, 2 % noise, one seed")
    ap.add_argument("--write", type=Path, help="write the tables and figures to this markdown file")
    args = ap.parse_args()
    plants = [0] if args.quick else list(range(len(PLANTS)))
    noises = (0.02,) if args.quick else NOISE
    seeds = 1 if args.quick else args.seeds
    jobs = [(pi, ch, nz, sd) for pi in plants for ch in CHANGES for nz in noises for sd in range(seeds)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor() as ex:
        res = [r for rows in ex.map(one, jobs, chunksize=1) for r in rows]
    lines: list[str] = []

    def out(text: str = "") -> None:
        lines.append(text)
    failed = [r for r in res if "failed" in r]
    ok = [r for r in res if "failed" not in r]

    def med(rows, key):
        v = [r[key] for r in rows if key in r]
        return float(np.median(v)) if v else float("nan")

    out(MARK)
    out()
    out(f"Regenerated by `python benchmarks/tracking.py{' --quick' if args.quick else f' --seeds {seeds}'} --write docs/tracking.md` "
        f"({len(res)} runs, {time.perf_counter() - t0:.0f} s). The cases and measures: the docstring of benchmarks/tracking.py.")
    out()
    figs = []
    for pi in plants:
        plant = PLANTS[pi]
        for nz in noises:
            out(f"## {plant.name}, noise {nz:.0%}")
            out()
            out("Each method at each value of its knob: median over the seeds of the steady-state error (no change), the settling time after the step "
                "(within 10 %), the tracking RMSE (step, ramp, none) and the rate.")
            out()
            out("| method | knob | steady-state error | settling after the step (s) | tracking RMSE: step | ramp | none | samples/s |")
            out("|---|---|---|---|---|---|---|---|")
            per: dict = {}
            for me in METHODS:
                for kn in KNOBS[me]:
                    cell = {ch: [r for r in ok if r["plant"] == pi and r["noise"] == nz and r["method"] == me and r["knob"] == kn and r["change"] == ch] for ch in CHANGES}
                    st = cell["step"]
                    if not st:
                        continue
                    row = {"knob": kn, "steady": med(cell["none"], "steady"), "settle": med(st, "settle"), "rmse": med(st, "rmse")}
                    per.setdefault(me, []).append(row)
                    rate = med([r for ch in CHANGES for r in cell[ch]], "rate")
                    out(f"| {LABEL[me]} | {kn:g} | {row['steady']:.3g} | {row['settle']:.3g} | {row['rmse']:.3g} | {med(cell['ramp'], 'rmse'):.3g} | "
                        f"{med(cell['none'], 'rmse'):.3g} | {rate / 1e3:.0f} k |")
            out()
            default = [r for r in per.get("adaptid", []) if r["knob"] == 4.0]
            if default:
                target = default[0]["steady"]
                out(f"At equal steady-state error ({target:.3g}, adaptid's with memory_s = 4 s): each method's settling time after the step, "
                    "interpolated between its knob's values (a method whose ladder does not reach that error: its nearest value, marked).")
                out()
                out("| method | knob there | settling (s) | tracking RMSE (step) |")
                out("|---|---|---|---|")
                for me in METHODS:
                    q = at_equal_steady(per.get(me, []), target)
                    mark = "" if q["reached"] else f" (nearest: steady-state error {q.get('steady', float('nan')):.3g})"
                    out(f"| {LABEL[me]} | {q['knob']:.3g}{mark} | {q['settle']:.3g} | {q['rmse']:.3g} |")
                out()
            if args.write:
                figs.append((pi, nz))
    if failed:
        out(f"Failed runs: {len(failed)} (for example {failed[0]['method']} on {PLANTS[failed[0]['plant']].name}: {failed[0]['failed'][:200]}).")
    else:
        out("Failed runs: none.")
    out()
    if args.write:
        fig = _figure(ok, plants, noises, args.write)
        out(f"![relative parameter error over time after a step, each method at the knob nearest the equal steady-state error]({fig.name})")
        out()
        old = args.write.read_text() if args.write.exists() else "# Tracking parameters that change\n\n"
        head = old.split(MARK)[0]
        args.write.write_text(head + "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


def _figure(rows, plants, noises, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nz = noises[len(noises) // 2]
    fig, axes = plt.subplots(1, len(plants), figsize=(4.2 * len(plants), 3.4), squeeze=False)
    for ax, pi in zip(axes[0], plants):
        for me, colour in zip(METHODS, ("C0", "C1", "C2")):
            def steady(method, knob):
                v = [r["steady"] for r in rows if r["plant"] == pi and r["noise"] == nz and r["change"] == "none" and r["method"] == method and r["knob"] == knob]
                return float(np.median(v)) if v else np.nan

            cand = [r for r in rows if r["plant"] == pi and r["noise"] == nz and r["change"] == "step" and r["method"] == me and r["seed"] == 0]
            if not cand:
                continue
            target = steady("adaptid", 4.0)
            r = min(cand, key=lambda r: abs(np.log(max(steady(me, r["knob"]), 1e-12) / max(target, 1e-12))) if np.isfinite(target) else 0.0)
            ax.semilogy(r["t"], np.maximum(r["err"], 1e-6), colour, lw=1, label=f"{me} ({r['knob']:g})")
        ax.axhline(SETTLE, color="0.5", lw=0.8, ls="--")
        ax.set_title(f"{PLANTS[pi].name}, {nz:.0%} noise", fontsize=10)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("relative parameter error")
        ax.set_ylim(1e-3, 10)
        ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    out = path.with_suffix(".png")
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


if __name__ == "__main__":
    sys.exit(main())
