"""The passes on poorly excited plants: which pass the fit returns, and whether the data could
have told a better one.

    python benchmarks/passes.py [--seeds 20]

Random stable plants of 6 states and 2 inputs (all states measured), 120 s at 50 Hz from
x(0) = 0, each input a multisine of few tones (the variants below; the second input weaker in
some), 2 % white measurement noise of each output's std. The observer alone (refine.output_error
= false) with a = 3 max|eig A|: A_H = -a I, Q = 2a, gamma_A = gamma_B = a^2 / 4, the regressor
whitened; the prefilter, the passes and their selection at their defaults. The error is
max |theta^ - theta| / max |theta| over the entries of A and B.

Per variant: the median error of each pass's averaged estimate; of the pass returned
(output-error selection) and of a single pass (passes.count = 1: the first pass); how often a
single pass is better / worse; the best pass in hindsight (the truth known); and, where the
returned pass is not the most accurate one, the z of the output-error difference between the
two (the mean of the per-sample difference over its Newey-West standard error): a z above 2
says the record itself prefers the pass returned, so that no rule on the data could have
returned the more accurate one. Also the first pass's error without noise (how far the
estimate is from having settled after one pass), and the share of the fits (adaptid.fit, the
same configuration) whose verdict is not "good".
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

DUR, RATE, NOISE = 120.0, 50.0, 0.02
VARIANTS = {  # tones per input, amplitude per input
    "4 + 2 tones, u2 x 0.2": ((4, 2), (1.0, 0.2)),
    "6 + 6 tones, u2 x 0.1": ((6, 6), (1.0, 0.1)),
    "2 + 2 tones": ((2, 2), (1.0, 1.0)),
    "3 + 1 tones, u2 x 0.1": ((3, 1), (1.0, 0.1)),
}


def plant(seed: int, tones, amps, noise: float, n: int = 6, m: int = 2):
    from adaptid import Recording
    from adaptid.simulation.signals import make_components
    from adaptid.simulation.truth import simulate

    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    A = M - (np.linalg.eigvals(M).real.max() + rng.uniform(0.2, 2.0)) * np.eye(n)
    B = rng.standard_normal((n, m))
    t = np.arange(int(DUR * RATE) + 1) / RATE
    specs = [{"type": "multisine", "frequencies_hz": sorted(rng.uniform(0.02, 1.5, k).tolist()), "channel": c + 1, "amplitude": a}
             for c, (k, a) in enumerate(zip(tones, amps))]
    clean = simulate(A, B, make_components(specs, m, 0.0, DUR), t, np.zeros(n))
    y = clean.y + noise * np.std(clean.y, axis=0) * rng.standard_normal(clean.y.shape)
    return A, B, Recording(t, clean.u, y)


def config(A, B):
    from adaptid import parse_config

    n, m = B.shape
    a = 3.0 * float(np.abs(np.linalg.eigvals(A)).max())
    return parse_config({
        "model": {"n": n, "m": m, "p": n, "A": np.zeros((n, n)).tolist(), "B": np.zeros((n, m)).tolist()},
        "observer": {"A_H": -a, "Q": 2 * a, "gamma_A": a * a / 4, "gamma_B": a * a / 4, "regressor_gain": "whiten"},
        "data": {"time": "t", "inputs": [f"u{i}" for i in range(m)], "outputs": [f"x{i}" for i in range(n)]},
        "refine": {"output_error": False},
    })


def passes_of(cfg, rec):
    """Every pass of the fit (as run_passes runs them), the index of the one returned, the plan."""
    from adaptid.identify.passes import Passes, one_pass
    from adaptid.identify.plan import make_plan

    plan = make_plan(cfg, rec)
    ps = Passes(plan)
    ps.add(one_pass(plan, "c"))
    while not ps.done:
        ps.add(one_pass(plan, "c", len(ps.fits) + 1, start=ps.start()))
    chosen = [e["selected"] for e in ps.result().passes].index(True)
    return plan, ps, chosen


def error(A, B, fr) -> float:
    th, te = np.hstack([A, B]), np.hstack([fr.A_hat_avg, fr.B_hat_avg])
    return float(np.abs(te - th).max() / np.abs(th).max())


def paired_z(y, sim_a, sim_b) -> float:
    """z of mean(c_a - c_b), c the per-sample share of the output-error score (mean over the
    outputs of (r / std y)^2), with a Newey-West (Bartlett) standard error up to the lag where the
    difference's autocorrelation falls inside 2 / sqrt(N)."""
    sd = np.maximum(np.std(y, axis=0), 1e-300)
    d = np.mean(((y - sim_a.y) / sd) ** 2, axis=1) - np.mean(((y - sim_b.y) / sd) ** 2, axis=1)
    N = len(d)
    x = d - d.mean()
    n2 = int(2 ** np.ceil(np.log2(2 * N)))
    ac = np.fft.irfft(np.abs(np.fft.rfft(x, n=n2)) ** 2, n=n2)[: N // 10 + 1] / N
    inside = np.abs(ac[1:] / ac[0]) < 2 / np.sqrt(N)
    L = int(np.argmax(inside)) + 1 if inside.any() else N // 10
    var = ac[0] + 2 * np.sum((1 - np.arange(1, L + 1) / (L + 1)) * ac[1 : L + 1])
    return float(d.mean() / np.sqrt(max(var, 1e-300) / N))


def main() -> int:
    import adaptid

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    args = ap.parse_args()
    t0 = time.perf_counter()
    print(f"python benchmarks/passes.py --seeds {args.seeds}: 6 states, 2 inputs, {NOISE:.0%} noise, the observer alone\n")
    print("| variant | median error, passes 1 / 2 / 3 / 4 | returned | single pass | single better / worse | best pass in hindsight "
          "| returned not the most accurate: its output error better by z (median; share z > 2) | pass 1 without noise: median (share > 0.05) "
          "| verdict not good |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, (tones, amps) in VARIANTS.items():
        per_pass, returned, single, best, zs, clean1, flagged = [], [], [], [], [], [], []
        for s in range(args.seeds):
            A, B, rec = plant(s, tones, amps, NOISE)
            plan, ps, k = passes_of(config(A, B), rec)
            flagged.append(adaptid.fit(config(A, B), rec).verdict.level != "good")
            e = [error(A, B, f) for f in ps.fits]
            per_pass.append(e + [np.nan] * (4 - len(e)))
            returned.append(e[k])
            single.append(e[0])
            best.append(min(e))
            j = int(np.argmin(e))
            if j != k and ps.sims[j] is not None and ps.sims[j].stable:
                zs.append(paired_z(plan.prefiltered.y_f, ps.sims[j], ps.sims[k]))
            A0, B0, rec0 = plant(s, tones, amps, 0.0)
            _, ps0, _ = passes_of(config(A0, B0), rec0)
            clean1.append(error(A0, B0, ps0.fits[0]))
        pp = np.nanmedian(np.array(per_pass), axis=0)
        r, s1 = np.array(returned), np.array(single)
        zt = f"{np.median(zs):.1f} ({np.mean(np.array(zs) > 2):.0%} of {len(zs)})" if zs else "-"
        print(f"| {name} | {' / '.join(f'{v:.3f}' for v in pp)} | {np.median(r):.3f} | {np.median(s1):.3f} | "
              f"{int(np.sum(s1 < r - 1e-12))} / {int(np.sum(s1 > r + 1e-12))} | {np.median(best):.3f} | {zt} | "
              f"{np.median(clean1):.3f} ({np.mean(np.array(clean1) > 0.05):.0%}) | {np.mean(flagged):.0%} |", flush=True)
    print(f"\n{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
