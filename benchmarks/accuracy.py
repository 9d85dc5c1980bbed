"""Accuracy and speed of adaptid against the methods users would pick instead.

    python benchmarks/accuracy.py [--seeds 10] [--write docs/benchmarks.md] [--quick]

Systems: the paper's two examples and four published linear models of real
plants (sources below). Noise: white measurement noise of 0, 1 %, 5 % and 10 %
of each measured signal's standard deviation. For every system, noise level,
seed and method: the max relative parameter error of the estimates the fit
returns (FitResult.A_est: for adaptid the observer's time-averaged estimates
refined by output error, for the baselines their own), the relative state
RMSE over the second half of the record (for adaptid the observer's x^), and
the time per sample. Methods: adaptid's default pipeline (a configuration
with only [model] and [data]: every choice made from the data), equation-error
least squares, recursive least squares, an augmented-state UKF
(adaptid.baselines), all with the same grey-box masks.

Max relative parameter error: max over the unknown entries of |est - true|
divided by the largest |true| entry in the same row of [A B].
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

METHODS = ("adaptive", "ls", "rls", "ukf")
LABEL = {"adaptive": "adaptid (defaults)", "ls": "least squares", "rls": "RLS", "ukf": "UKF"}
NOISE = (0.0, 0.01, 0.05, 0.10)
STATES_MARK = "<!-- written by benchmarks/states.py -->"  # from here on, the file's section is states.py's


@dataclass(frozen=True)
class System:
    name: str
    source: str
    A: list
    B: list
    p: int
    rate_hz: float
    duration: float
    inputs: list
    unknown_A: list | None = None  # default: the nonzero entries of the measured rows
    unknown_B: list | None = None
    observer: dict | None = None  # extra observer settings of the default pipeline (documented)


def _tanks():
    T = (62.0, 90.0, 23.0, 30.0)
    A1, A2, A3, A4 = 28.0, 32.0, 28.0, 32.0
    k1, k2, g1, g2 = 3.33, 3.35, 0.70, 0.60
    A = np.diag([-1 / T[0], -1 / T[1], -1 / T[2], -1 / T[3]])
    A[0, 2] = A3 / (A1 * T[2])
    A[1, 3] = A4 / (A2 * T[3])
    B = np.array([[g1 * k1 / A1, 0.0], [0.0, g2 * k2 / A2], [0.0, (1 - g2) * k2 / A3], [(1 - g1) * k1 / A4, 0.0]])
    return A.tolist(), B.tolist()


TANK_A, TANK_B = _tanks()

SYSTEMS = [
    System(
        "paper, all states measured",
        "Mallikarjunan & Madyastha, Sec. IV.1",
        [[-1.0, 1.0], [-4.0, -2.0]],
        [[1.0], [2.0]],
        2,
        50.0,
        200.0,
        [{"type": "sine", "omega": 1.0}, {"type": "sine", "omega": 5.0}],
        unknown_A=[[1, 1], [1, 1]],
        unknown_B=[[1], [1]],
    ),
    System(
        "paper, x1 measured",
        "Mallikarjunan & Madyastha, Sec. IV.2",
        [[-1.0, 1.0], [-4.0, -2.0]],
        [[1.0], [2.0]],
        1,
        50.0,
        200.0,
        [{"type": "sine", "omega": 1.0}, {"type": "sine", "omega": 5.0}],
        unknown_A=[[1, 0], [0, 0]],
        unknown_B=[[1], [0]],
        observer={"coupling": True},
    ),
    System(
        "DC motor speed",
        "Control Tutorials for MATLAB and Simulink (Univ. of Michigan), DC Motor Speed: System Modeling "
        "(J = 0.01, b = 0.1, K = 0.01, R = 1, L = 0.5); states speed, current",
        [[-10.0, 1.0], [-0.02, -2.0]],
        [[0.0], [2.0]],
        2,
        100.0,
        60.0,
        [{"type": "multisine", "frequencies_hz": [0.05, 0.13, 0.3, 0.7, 1.3, 2.1], "amplitude": 2.0}],
    ),
    System(
        "aircraft pitch",
        "Control Tutorials for MATLAB and Simulink, Aircraft Pitch: System Modeling (Boeing commercial "
        "aircraft, longitudinal); states angle of attack, pitch rate, pitch angle; theta' = 56.7 q known",
        [[-0.313, 56.7, 0.0], [-0.0139, -0.426, 0.0], [0.0, 56.7, 0.0]],
        [[0.232], [0.0203], [0.0]],
        3,
        50.0,
        120.0,
        [{"type": "multisine", "frequencies_hz": [0.03, 0.07, 0.15, 0.3, 0.6, 1.0], "amplitude": 0.1}],
        unknown_A=[[1, 1, 0], [1, 1, 0], [0, 0, 0]],
        unknown_B=[[1], [1], [0]],
    ),
    System(
        "Boeing 747 lateral",
        "MATLAB Control System Toolbox example 'Yaw Damper for a 747 Jet Transport' (data of Heffley & "
        "Jewell, NASA CR-2144, 1972); states sideslip, yaw rate, roll rate, bank angle; inputs rudder, aileron; "
        "the kinematic bank-angle row known",
        [[-0.0558, -0.9968, 0.0802, 0.0415], [0.598, -0.115, -0.0318, 0.0], [-3.05, 0.388, -0.465, 0.0], [0.0, 0.0805, 1.0, 0.0]],
        [[0.00729, 0.0], [-0.475, 0.00775], [0.153, 0.143], [0.0, 0.0]],
        4,
        20.0,
        600.0,
        [
            {"type": "multisine", "channel": 1, "frequencies_hz": [0.01, 0.03, 0.07, 0.15, 0.3, 0.6], "amplitude": 0.2},
            {"type": "multisine", "channel": 2, "frequencies_hz": [0.02, 0.05, 0.11, 0.2, 0.4, 0.8], "amplitude": 0.2},
        ],
        unknown_A=[[1, 1, 1, 1], [1, 1, 1, 0], [1, 1, 1, 0], [0, 0, 0, 0]],
        unknown_B=[[1, 0], [1, 1], [1, 1], [0, 0]],
    ),
    System(
        "quadruple tank",
        "K. H. Johansson, 'The quadruple-tank process', IEEE Trans. Control Systems Technology 8(3), 2000, "
        "minimum-phase setting (T = 62, 90, 23, 30 s; gamma = 0.7, 0.6); levels in cm, pump voltages in V",
        TANK_A,
        TANK_B,
        4,
        1.0,
        4000.0,
        [
            {"type": "multisine", "channel": 1, "frequencies_hz": [0.001, 0.003, 0.007, 0.015, 0.03, 0.05], "amplitude": 1.0},
            {"type": "multisine", "channel": 2, "frequencies_hz": [0.0015, 0.004, 0.009, 0.02, 0.035, 0.06], "amplitude": 1.0},
        ],
    ),
]


def masks(s: System) -> tuple[np.ndarray, np.ndarray]:
    A, B = np.array(s.A), np.array(s.B)
    if s.unknown_A is not None:
        return np.array(s.unknown_A), np.array(s.unknown_B)
    uA = (A != 0).astype(int)
    uB = (B != 0).astype(int)
    uA[s.p :, :] = 0
    uB[s.p :, :] = 0
    return uA, uB


def config_for(s: System, method: str):
    from adaptid import parse_config

    n, m = np.array(s.B).shape
    uA, uB = masks(s)
    A0 = np.where(uA, 0.0, np.array(s.A))
    B0 = np.where(uB, 0.0, np.array(s.B))
    d = {
        "model": {"n": n, "m": m, "p": s.p, "A": A0.tolist(), "B": B0.tolist(), "unknown_A": uA.tolist(), "unknown_B": uB.tolist()},
        "truth": {"A": s.A, "B": s.B},
    }
    if method == "adaptive" and s.observer:
        d["observer"] = dict(s.observer)
    return parse_config(d)


def simulate_case(s: System, noise: float, seed: int):
    from adaptid.simulation.signals import make_components
    from adaptid.simulation.truth import simulate

    n, m = np.array(s.B).shape
    t = np.arange(int(round(s.duration * s.rate_hz)) + 1) / s.rate_hz
    comps = make_components(s.inputs, m, 0.0, float(t[-1]))
    clean = simulate(s.A, s.B, comps, t, np.zeros(n), p=s.p)
    sd = np.std(clean.y, axis=0)
    return simulate(s.A, s.B, comps, t, np.zeros(n), p=s.p, measurement_noise=noise * sd, seed=seed)


def rel_param_error(cfg, A_hat, B_hat) -> float:
    mdl = cfg.model
    true = mdl.theta_of(cfg.truth_A, cfg.truth_B)
    est = mdl.theta_of(A_hat, B_hat)
    Theta = np.abs(np.hstack([cfg.truth_A, cfg.truth_B]))
    scale = Theta.max(axis=1)[mdl.rows]
    return float(np.max(np.abs(est - true) / scale))


def observer_loop_us(cfg, rec, repeat: int = 5) -> float:
    """Time per sample of one pass of the observer itself (the C core through Observer.run),
    the set-up of the fit (prefilter, automatic choices, design) excluded; best of ``repeat``."""
    import importlib

    from adaptid.observer.observer import Observer

    plan = importlib.import_module("adaptid.identify.plan").make_plan(cfg, rec, None)
    pre = plan.prefiltered
    best = float("inf")
    for _ in range(repeat):
        obs = Observer(plan.spec)
        t0 = time.perf_counter()
        obs.run(pre.t, pre.y, pre.u, y_f=pre.y_f)
        best = min(best, time.perf_counter() - t0)
    return best / len(pre.t) * 1e6


def one_case(args) -> list[dict]:
    si, noise, seed = args
    from adaptid import Recording, fit
    from adaptid.errors import AdaptidError

    s = SYSTEMS[si]
    sim = simulate_case(s, noise, seed)
    rec = Recording(sim.t, sim.u, sim.y)
    out = []
    for method in METHODS:
        cfg = config_for(s, method)
        t0 = time.perf_counter()
        try:
            fr = fit(cfg, rec, method=method)
        except AdaptidError as e:
            out.append({"system": si, "noise": noise, "seed": seed, "method": method, "error": float("nan"), "error_final": float("nan"),
                        "rmse": float("nan"), "us": float("nan"), "loop_us": float("nan"), "failed": str(e)[:120]})
            continue
        sec = time.perf_counter() - t0
        res = fr.result
        x_true = sim.x[fr.prefiltered.keep][: res.samples]
        half = res.t >= res.t[0] + 0.5 * (res.t[-1] - res.t[0])
        sd = np.maximum(np.std(x_true, axis=0), 1e-12)
        rmse = float(np.max(np.sqrt(np.mean((res.x_hat[half] - x_true[half]) ** 2, axis=0)) / sd))
        loop = sec / len(sim.t) * 1e6
        if method == "adaptive":
            loop = observer_loop_us(cfg, rec)
        out.append({"system": si, "noise": noise, "seed": seed, "method": method,
                    "error": rel_param_error(cfg, fr.A_est, fr.B_est), "error_final": rel_param_error(cfg, fr.A_hat, fr.B_hat), "rmse": rmse,
                    "us": sec / len(sim.t) * 1e6, "loop_us": loop})
    return out


def summarise(rows: list[dict]):
    """(system, noise, method) -> rows. A baseline is scored by the better (lower median) of its
    time-averaged and its final estimates (a UKF's natural estimate is its last); such a cell is
    marked "final" (FINAL)."""
    table = {}
    for r in rows:
        table.setdefault((r["system"], r["noise"], r["method"]), []).append(r)
    for (si, noise, method), cell in table.items():
        if method != "adaptive" and np.nanmedian([r["error_final"] for r in cell]) < np.nanmedian([r["error"] for r in cell]):
            table[(si, noise, method)] = [{**r, "error": r["error_final"], "final": True} for r in cell]
    return table


FINAL = " (final)"


def fmt_err(v: list[float]) -> str:
    v = np.asarray(v)
    if np.all(np.isnan(v)):
        return "failed"
    return f"{np.nanmedian(v):.2g} [{np.nanpercentile(v, 10):.2g}, {np.nanpercentile(v, 90):.2g}]"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--write", type=Path, help="write the Markdown report here (and a plot beside it)")
    ap.add_argument("--quick", action="store_true", help="2 seeds, for a smoke test")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    seeds = 2 if args.quick else args.seeds
    tasks = [(si, noise, seed) for si in range(len(SYSTEMS)) for noise in NOISE for seed in range(seeds)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        rows = [r for chunk in pool.map(one_case, tasks) for r in chunk]
    elapsed = time.perf_counter() - t0
    table = summarise(rows)
    lines = []

    def out(s=""):
        print(s)
        lines.append(s)

    out("## Summary")
    out()
    out("Per noise level, over the six systems: how often each method has the best median parameter error,")
    out("and adaptid's median error divided by the best method's (geometric mean over the systems; 1 = best everywhere).")
    out()
    out("| noise | " + " | ".join(f"best: {LABEL[m]}" for m in METHODS) + " | adaptid / best |")
    out("|---|" + "---|" * len(METHODS) + "---|")
    for noise in NOISE:
        wins = dict.fromkeys(METHODS, 0)
        ratios = []
        for si in range(len(SYSTEMS)):
            med = {m: np.nanmedian([r["error"] for r in table[(si, noise, m)]]) for m in METHODS}
            best = min(METHODS, key=lambda m: np.inf if np.isnan(med[m]) else med[m])
            wins[best] += 1
            ratios.append(med["adaptive"] / med[best])
        out(f"| {noise:.0%} | " + " | ".join(str(wins[m]) for m in METHODS) + f" | {np.exp(np.mean(np.log(ratios))):.2f} |")
    out()
    out(f"## Max relative parameter error: median [10th, 90th percentile] over {seeds} seeds")
    out()
    out("| system | noise | " + " | ".join(LABEL[m] for m in METHODS) + " |")
    out("|---|---|" + "---|" * len(METHODS))
    for si, s in enumerate(SYSTEMS):
        for noise in NOISE:
            cells = [fmt_err([r["error"] for r in table[(si, noise, m)]]) + (FINAL if table[(si, noise, m)][0].get("final") else "") for m in METHODS]
            best = int(np.nanargmin([np.nanmedian([r["error"] for r in table[(si, noise, m)]]) for m in METHODS]))
            cells[best] = f"**{cells[best]}**"
            out(f"| {s.name} | {noise:.0%} | " + " | ".join(cells) + " |")
    out()
    out(f"## Relative state RMSE (second half of the record), median over {seeds} seeds")
    out()
    out("| system | noise | " + " | ".join(LABEL[m] for m in METHODS) + " |")
    out("|---|---|" + "---|" * len(METHODS))
    for si, s in enumerate(SYSTEMS):
        for noise in NOISE:
            cells = [f"{np.nanmedian([r['rmse'] for r in table[(si, noise, m)]]):.2g}" for m in METHODS]
            out(f"| {s.name} | {noise:.0%} | " + " | ".join(cells) + " |")
    out()
    out("## Time per sample (µs), median over all runs of a system")
    out()
    out("Whole fit: `fit()` from the record to the estimates, every set-up step included (for adaptid: the")
    out("prefilter, the automatic choices, the design, the passes over the record, the averages, the output-error refinement). Estimator")
    out("loop: for adaptid one pass of the observer (the C core), for the UKF its filter over the record")
    out("(a NumPy implementation, its set-up included: a few ms).")
    out()
    out("| system | samples | " + " | ".join(f"{LABEL[m]}, whole fit" for m in METHODS)
        + " | adaptid, observer loop | UKF / adaptid, whole fit | UKF / adaptid, loop |")
    out("|---|---|" + "---|" * len(METHODS) + "---|---|---|")
    for si, s in enumerate(SYSTEMS):
        med = {m: np.nanmedian([r["us"] for r in rows if r["system"] == si and r["method"] == m]) for m in METHODS}
        loop = {m: np.nanmedian([r["loop_us"] for r in rows if r["system"] == si and r["method"] == m]) for m in ("adaptive", "ukf")}
        out(f"| {s.name} | {int(s.duration * s.rate_hz) + 1} | " + " | ".join(f"{med[m]:.3g}" for m in METHODS)
            + f" | {loop['adaptive']:.3g} | {med['ukf'] / med['adaptive']:.0f}x | {loop['ukf'] / loop['adaptive']:.0f}x |")
    out()
    failed = [r for r in rows if "failed" in r]
    if failed:
        out(f"Failed runs: {len(failed)} (for example {LABEL[failed[0]['method']]} on {SYSTEMS[failed[0]['system']].name}: "
            f"{failed[0]['failed']})")
        out()
    out("## Systems")
    out()
    for s in SYSTEMS:
        n, m = np.array(s.B).shape
        uA, uB = masks(s)
        extra = f"; observer {s.observer}" if s.observer else ""
        out(f"- **{s.name}** (n = {n}, m = {m}, p = {s.p}, {int(uA.sum() + uB.sum())} unknowns, "
            f"{s.duration:g} s at {s.rate_hz:g} Hz{extra}): {s.source}.")
    out()
    out(f"{len(tasks)} cases, {len(rows)} fits in {elapsed:.0f} s on {args.workers} processes.")
    if args.write:
        plot(table, seeds, args.write.with_suffix(".png"))
        header = [
            "# Benchmarks: adaptid against the methods users would pick instead",
            "",
            "Regenerated by `python benchmarks/accuracy.py --write docs/benchmarks.md` (about 5 minutes on 2 cores).",
            "Every method sees the same simulated records and the same grey-box masks. adaptid runs its default",
            "pipeline: a configuration with only [model] and [data], every choice made from the data (identify/auto.py);",
            "for p < n with `coupling = true`, the README's recommendation. The baselines are",
            "`adaptid fit --method ls|rls|ukf` with their defaults (adaptid/identify/baselines.py), each scored by the better",
            "(lower median) of its time-averaged and its final estimates, marked (final) where that is the final one;",
            "adaptid by the estimates it returns (the observer's averaged estimates refined by output error).",
            "Lower is better; the best median of each row is in bold.",
            "",
            f"![max relative parameter error against noise]({args.write.with_suffix('.png').name})",
            "",
        ]
        kept = ""  # the section that benchmarks/states.py writes stays
        if args.write.exists() and STATES_MARK in args.write.read_text():
            kept = "\n" + args.write.read_text()[args.write.read_text().index(STATES_MARK) :]
        args.write.write_text("\n".join(header + lines) + "\n" + kept)
        print(f"wrote {args.write}")
    return 0


def plot(table, seeds, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(12, 7), sharex=True)
    x = np.array(NOISE) * 100
    for si, (s, ax) in enumerate(zip(SYSTEMS, axes.ravel())):
        for m in METHODS:
            med = [np.nanmedian([r["error"] for r in table[(si, nz, m)]]) for nz in NOISE]
            ax.semilogy(x, np.maximum(med, 1e-8), "o-", label=LABEL[m])
        ax.set_title(s.name, fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.set_xlabel("noise (% of signal std)")
        ax.set_ylabel("max rel. parameter error")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"median over {seeds} seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
    sys.exit(main())
