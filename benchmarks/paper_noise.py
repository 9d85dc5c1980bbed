"""Noisy paper example (Sec. IV.1, sigma = 0.1, 200 s): accuracy of pipelines over seeds.

    python benchmarks/paper_noise.py [--seeds 10]

Prints, for each pipeline, the median and range over the seeds of the max abs
error of the final and of the time-averaged estimates. The first rows are the
shipped paper configuration (examples/full_state.toml, the paper's gains) and
variants of it; then adaptid's default pipeline (examples/defaults.toml: only
[model] and [data], every choice from the data) and the baselines on the same
configuration. A last reference row: the output-error estimate (the model whose
simulation, from its least-squares initial state, fits the raw measurements best:
the maximum-likelihood estimate for white measurement noise), found by
Levenberg-Marquardt from the default pipeline's estimate. RMS errors are printed
beside the medians. Asserts that the shipped pipeline's median averaged error is
<= 0.15 and the default pipeline's <= 0.10.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from pathlib import Path

from adaptid.config import load
from adaptid.data import Recording
from adaptid.fit import fit
from adaptid.prefilter import PrefilterSpec
from adaptid.reproduce import example_config
from adaptid.simulate import run_simulation
from adaptid.validate import simulate_model


DEFAULTS = Path(__file__).resolve().parents[1] / "src" / "adaptid" / "examples" / "defaults.toml"


def pipelines(base):
    """(label, configuration, method)."""
    ob = base.observer
    pre = base.prefilter
    yield "shipped: Butterworth 2 Hz on y and u, u2 on", base, "adaptive"
    yield "same, u not filtered", replace(base, prefilter=replace(pre, inputs=False)), "adaptive"
    yield "same, u2 off", replace(base, observer=replace(ob, robust=False)), "adaptive"
    yield "no prefilter (raw measurements), u2 on", replace(base, prefilter=PrefilterSpec()), "adaptive"
    yield "Savitzky-Golay 51/3 on y and u, u2 on", replace(base, prefilter=PrefilterSpec("savgol", window=51, order=3)), "adaptive"
    yield "causal Butterworth 2 Hz on y and u, u2 on", replace(base, prefilter=PrefilterSpec("causal-butterworth", cutoff_hz=2.0)), "adaptive"
    yield "causal Butterworth 2 Hz on y only, u2 on", replace(base, prefilter=PrefilterSpec("causal-butterworth", cutoff_hz=2.0, inputs=False)), "adaptive"
    defaults = load(DEFAULTS)
    yield "default pipeline (examples/defaults.toml)", defaults, "adaptive"
    yield "baseline: least squares (--method ls)", defaults, "ls"
    yield "baseline: RLS (--method rls)", defaults, "rls"
    yield "baseline: UKF (--method ukf)", defaults, "ukf"


def output_error_estimate(mdl, sim, theta0: np.ndarray) -> np.ndarray:
    """Levenberg-Marquardt on y - y_sim(theta) (validate.simulate_model) from theta0."""
    from scipy.optimize import least_squares

    def residual(th):
        A, B = mdl.matrices_of(th)
        return (sim.y - simulate_model(A, B, sim.t, sim.u, sim.y).y).ravel()

    return least_squares(residual, theta0, method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12, diff_step=1e-5).x


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args()
    base = example_config("full-state")
    sims = [run_simulation(base.simulation, base.truth_A, base.truth_B, 2, seed=s) for s in range(args.seeds)]
    print(f"noisy full-state example, sigma = 0.1, 200 s, {args.seeds} seeds: max abs error of (A^, B^)")
    print(f"{'pipeline':48} {'final median':>13} {'averaged median':>16} {'averaged range':>18}")
    medians = {}
    default_theta = []
    for label, cfg, method in pipelines(base):
        fin, avg = [], []
        for sim in sims:
            fr = fit(cfg, Recording(sim.t, sim.u, sim.y), method=method)
            e = fr.errors()
            fin.append(e["final"])
            avg.append(e["average"])
            if label.startswith("default"):
                default_theta.append(cfg.model.theta_of(fr.A_hat_avg, fr.B_hat_avg))
        medians[label] = float(np.median(avg))
        rms = float(np.sqrt(np.mean(np.square(avg))))
        print(f"{label:48} {np.median(fin):13.4f} {medians[label]:16.4f}   [{min(avg):.4f}, {max(avg):.4f}]  rms {rms:.4f}", flush=True)
    mdl = load(DEFAULTS).model
    th_true = mdl.theta_of(base.truth_A, base.truth_B)
    oe, dist = [], []
    for sim, th0 in zip(sims, default_theta):
        th = output_error_estimate(mdl, sim, th0)
        oe.append(float(np.abs(th - th_true).max()))
        dist.append(float(np.abs(th - th0).max()))
    print(f"{'reference: output-error estimate (max. likelihood)':48} {'':13} {np.median(oe):16.4f}   [{min(oe):.4f}, {max(oe):.4f}]  "
          f"rms {np.sqrt(np.mean(np.square(oe))):.4f}; median distance from the default's estimate {np.median(dist):.4f}")
    print("paper's reported estimates (one run): 0.561")
    shipped = medians["shipped: Butterworth 2 Hz on y and u, u2 on"]
    default = medians["default pipeline (examples/defaults.toml)"]
    best = min((v, k) for k, v in medians.items() if k.startswith("baseline"))
    print(f"default pipeline / best baseline ({best[1]}): {default / best[0]:.2f}")
    assert shipped <= 0.15, f"shipped pipeline median {shipped:.3f} > 0.15"
    assert default <= 0.10, f"default pipeline median {default:.3f} > 0.10"


if __name__ == "__main__":
    main()
