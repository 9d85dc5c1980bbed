"""Automatic gains on systems no benchmark row contains: random stable plants.

    python benchmarks/random_systems.py [--trials 12] [--noise 0.0] [--seed 42]

Each trial draws a plant x' = Ax + Bu with n = 2..5 states, m = 1..2 inputs,
all states measured, A a Gaussian matrix shifted to be stable with a margin of
0.2..2, B Gaussian; each input a Schroeder multisine of 6 random frequencies in
0.02..1.5 Hz; 120 s at 50 Hz from x(0) = 0, with white measurement noise of
``--noise`` times each output's standard deviation. The configuration gives only
[model] (zeros, every entry unknown) and [data]: every choice comes from the
data. Prints the max relative error max|theta^ - theta| / max|theta| per trial
of the estimates the fit returns (refined by output error) and of the observer's
averaged estimates, the output-error criterion (-2 log L / N) at the returned
model and at the truth (lower: fits the record better), and their medians; asserts that every noise-free trial is
within 1e-2.
"""

from __future__ import annotations

import argparse

import numpy as np

from adaptid import Recording, fit, parse_config
from adaptid.identify.refine import _likelihood, _residuals
from adaptid.simulation.lti import effective_hold
from adaptid.simulation.signals import make_components
from adaptid.simulation.truth import simulate


def trial(rng: np.random.Generator, noise: float) -> tuple[int, int, float, float]:
    n, m = int(rng.integers(2, 6)), int(rng.integers(1, 3))
    M = rng.standard_normal((n, n))
    A = M - (np.linalg.eigvals(M).real.max() + rng.uniform(0.2, 2.0)) * np.eye(n)
    B = rng.standard_normal((n, m))
    dur, rate = 120.0, 50.0
    t = np.arange(int(dur * rate) + 1) / rate
    specs = [{"type": "multisine", "frequencies_hz": sorted(rng.uniform(0.02, 1.5, 6).tolist()), "channel": c + 1} for c in range(m)]
    clean = simulate(A, B, make_components(specs, m, 0.0, dur), t, np.zeros(n))
    y = clean.y + noise * np.std(clean.y, axis=0) * rng.standard_normal(clean.y.shape)
    cfg = parse_config({
        "model": {"n": n, "m": m, "p": n, "A": np.zeros((n, n)).tolist(), "B": np.zeros((n, m)).tolist()},
        "data": {"time": "t", "inputs": [f"u{i}" for i in range(m)], "outputs": [f"x{i}" for i in range(n)]},
    })
    fr = fit(cfg, Recording(t, clean.u, y))
    truth = np.hstack([A, B])

    def rel(A_hat, B_hat) -> float:
        return float(np.abs(np.hstack([A_hat, B_hat]) - truth).max() / np.abs(truth).max())

    # the criterion of the output-error search at the returned model and at the truth (-2 log L / N):
    # a returned model that fits better than the truth is the criterion's optimum, not a search stopped short
    mdl, rec = fr.config.model, fr.recording
    recs, holds = [(rec.t, rec.u, rec.y)], [effective_hold(rec.t, rec.u, "auto")]
    lik = _likelihood(_residuals(mdl, recs, mdl.theta_of(fr.A_est, fr.B_est), holds))
    lik_true = _likelihood(_residuals(mdl, recs, mdl.theta_of(A, B), holds))
    return n, m, rel(fr.A_est, fr.B_est), rel(fr.A_hat_avg, fr.B_hat_avg), lik, lik_true


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--noise", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=42)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    errs, avgs = [], []
    print(f"random stable plants, 120 s at 50 Hz, noise {args.noise:g} x std(y), no gain given")
    for k in range(args.trials):
        n, m, e, a, lik, lik_true = trial(rng, args.noise)
        errs.append(e)
        avgs.append(a)
        print(f"  trial {k:2d}: n = {n}, m = {m}: max relative error {e:.2e} (observer's averaged estimate {a:.2e});"
              f" -2 log L / N {lik:.6g}, at the truth {lik_true:.6g}", flush=True)
    print(f"returned estimates: median {np.median(errs):.2e}, max {max(errs):.2e}; "
          f"observer's averaged: median {np.median(avgs):.2e}, max {max(avgs):.2e}")
    if args.noise == 0.0:
        assert max(errs) <= 1e-2, f"a noise-free trial is off by {max(errs):.2e} > 1e-2"
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
