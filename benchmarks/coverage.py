"""Do the standard errors hold? Coverage of the 2-sigma intervals over seeds.

    python benchmarks/coverage.py [--seeds 100] [--workers 2] [--cases paper,noisy-input]

For each case and seed a record is simulated, adaptid's default pipeline (a
configuration with only [model] and [data]) fits it, and each refined entry's
interval theta^ +- 2 se (FitResult.std_errors) is checked against the truth.
Printed per case: the share of intervals (entries x seeds) that cover the
truth, the share per entry, the mean reported standard error over the spread of
the estimates across the seeds (1 when the error bars are right), which
covariance was used (white residuals, or corrected for coloured ones) and how
often the verdict's noisy-input rule fired. The target is 90 % coverage.

Cases (the paper's plant A = [[-1, 1], [-4, -2]], B = [[1], [2]], every entry
unknown, u = sin t + sin 5t (Sec. IV.1), 50 Hz, from x(0) = [1, 5]):

- ``paper``: the noisy paper example, 200 s, white noise of sigma = 0.1 on both
  measured states (as benchmarks/paper_noise.py);
- ``noisy-input``: 100 s, 5 % noise on the states and white noise of 5 % of
  the input's standard deviation on the measured input (the plant driven by
  the exact one): the errors-in-variables case the verdict warns of.

A fit whose refinement was not kept has no standard errors and counts as not
covering. Seeds 0..N-1; a measurement, not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

A = np.array([[-1.0, 1.0], [-4.0, -2.0]])
B = np.array([[1.0], [2.0]])
CASES = ("paper", "noisy-input")
CONFIG = {
    "model": {"n": 2, "m": 1, "A": [[0.0, 0.0], [0.0, 0.0]], "B": [[0.0], [0.0]]},
    "data": {"time": "t", "inputs": ["u"], "outputs": ["x1", "x2"]},
}


def record(case: str, seed: int):
    from adaptid import Recording
    from adaptid.simulation.signals import make_components
    from adaptid.simulation.truth import simulate

    duration = 200.0 if case == "paper" else 100.0
    t = np.arange(int(duration * 50) + 1) / 50.0
    comps = make_components([{"type": "sine", "omega": 1.0}, {"type": "sine", "omega": 5.0}], 1, 0.0, duration)
    sim = simulate(A, B, comps, t, [1.0, 5.0])
    rng = np.random.default_rng(1000 + seed)
    if case == "paper":
        y = sim.y + 0.1 * rng.standard_normal(sim.y.shape)
        u = sim.u
    else:
        y = sim.y + 0.05 * sim.y.std(axis=0) * rng.standard_normal(sim.y.shape)
        u = sim.u + 0.05 * sim.u.std(axis=0) * rng.standard_normal(sim.u.shape)
    return Recording(t, u, y)


def one(task):
    case, seed = task
    from adaptid import fit, parse_config

    cfg = parse_config(CONFIG)
    fr = fit(cfg, record(case, seed))
    th = cfg.model.theta_of(fr.A_est, fr.B_est)
    truth = cfg.model.theta_of(A, B)
    se = fr.std_errors
    rules = {r.rule for r in fr.verdict.reasons}
    kind = fr.refinement.std_error_kind if fr.refinement is not None else ""
    return case, seed, th - truth, (np.full(len(th), np.nan) if se is None else np.asarray(se)), kind, "noisy-input" in rules


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cases", default=",".join(CASES))
    args = ap.parse_args()
    cases = args.cases.split(",")
    for c in cases:
        if c not in CASES:
            ap.error(f"--cases: unknown case {c!r} (there are: {', '.join(CASES)})")
    from adaptid import parse_config

    names = parse_config(CONFIG).model.parameter_names()
    t0 = time.perf_counter()
    tasks = [(c, s) for c in cases for s in range(args.seeds)]
    with ProcessPoolExecutor(args.workers) as ex:
        out = list(ex.map(one, tasks))
    print(f"coverage of theta^ +- 2 se over {args.seeds} seeds per case ({time.perf_counter() - t0:.0f} s on {args.workers} processes); target 90 %")
    for c in cases:
        rows = [r for r in out if r[0] == c]
        dev = np.array([r[2] for r in rows])
        se = np.array([r[3] for r in rows])
        cover = np.abs(dev) <= 2 * se  # NaN (no standard errors) counts as not covering
        ratio = np.nanmean(se, axis=0) / dev.std(axis=0, ddof=1)
        kinds = {}
        for r in rows:
            k = r[4].split(":")[0] if r[4] else "none"
            kinds[k] = kinds.get(k, 0) + 1
        print(f"\n{c}: {100 * cover.mean():.1f} % of the intervals cover the truth "
              f"({100 * np.mean(cover.all(axis=1)):.0f} % of the seeds with every entry covered)")
        print("  per entry: " + ", ".join(f"{n} {100 * v:.0f} %" for n, v in zip(names, cover.mean(axis=0))))
        print("  mean se / spread of the estimates: " + ", ".join(f"{n} {v:.2f}" for n, v in zip(names, ratio)))
        print("  mean error / spread (bias): " + ", ".join(f"{n} {v:+.2f}" for n, v in zip(names, dev.mean(axis=0) / dev.std(axis=0, ddof=1))))
        print(f"  covariance: {', '.join(f'{k} {v}' for k, v in kinds.items())}; noisy-input rule fired on {sum(r[5] for r in rows)} of {len(rows)}; "
              f"no standard errors on {int(np.isnan(se[:, 0]).sum())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
