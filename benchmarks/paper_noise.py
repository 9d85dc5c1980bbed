"""Noisy paper example (Sec. IV.1, sigma = 0.1, 200 s): accuracy of pipelines over seeds.

    python benchmarks/paper_noise.py [--seeds 100] [--first 0] [--workers 2]

(100 seeds take about 4 minutes on 2 cores; ten seeds do not separate estimators
that all approach the Cramér-Rao bound, see the reference row.)

Prints, for each pipeline, the median, range and RMS over the seeds of the max
abs error of the final estimates and of the estimates the fit returns (the
time-averaged ones, or, where the output-error refinement ran, the refined ones:
FitResult.A_est). The first rows are the shipped paper configuration
(examples/full_state.toml, the paper's gains, no refinement) and variants of it;
then adaptid's default pipeline (examples/defaults.toml: only [model] and [data],
every choice from the data, the observer's averaged estimate refined by output
error), the same without the refinement, and the baselines on the same
configuration. Two reference rows: the output-error optimum found from the true
parameters, and how far the default pipeline's estimate lies from it; and the
Cramér-Rao bound: the max abs error of an unbiased estimator whose error is
N(0, J^-1), J the Fisher information of theta in the noise-free record (the
initial state a nuisance parameter), drawn 100,000 times. Then, per baseline
and per estimate of it (final, returned), the paired comparison with the
default pipeline on the same seeds: the mean difference of the errors with its
standard error, and the share of seeds on which the default is better. Also
the calibration of the default's standard errors: their mean over the seeds
against the spread of the estimates, and the share within two of the truth. Asserts that the shipped pipeline's median error is
<= 0.15 and the default pipeline's <= 0.10.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from adaptid.inputs.config import RefineSpec, load
from adaptid.inputs.recording import Recording
from adaptid.identify.pipeline import fit
from adaptid.observer.prefilter import PrefilterSpec
from adaptid.identify.refine import refine
from adaptid.apps.reproduce import example_config
from adaptid.simulation.truth import run_simulation
from adaptid.simulation.lti import simulate_model


DEFAULTS = Path(__file__).resolve().parents[1] / "src" / "adaptid" / "examples" / "defaults.toml"
DEFAULT = "default pipeline (examples/defaults.toml)"
REFERENCE = "reference: output-error optimum from the truth"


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
    yield DEFAULT, defaults, "adaptive"
    yield "same, observer only ([refine] output_error = false)", replace(defaults, refine=RefineSpec(output_error=False)), "adaptive"
    yield "baseline: least squares (--method ls)", defaults, "ls"
    yield "baseline: RLS (--method rls)", defaults, "rls"
    yield "baseline: UKF (--method ukf)", defaults, "ukf"


def one_seed(seed: int) -> tuple[dict[str, tuple[float, float]], np.ndarray, np.ndarray]:
    """label -> (max abs error of the final, of the returned estimates) on one seed's record, the
    reference row: (distance of the default's estimate from the optimum, error of the optimum);
    and the default's error per unknown entry with its reported standard errors."""
    base = example_config("full-state")
    sim = run_simulation(base.simulation, base.truth_A, base.truth_B, 2, seed=seed)
    rec = Recording(sim.t, sim.u, sim.y)
    out, theta, se = {}, None, None
    for label, cfg, method in pipelines(base):
        fr = fit(cfg, rec, method=method)
        e = fr.errors()
        out[label] = (e["final"], e["estimate"])
        if label == DEFAULT:
            theta = cfg.model.theta_of(fr.A_est, fr.B_est)
            se = fr.std_errors
    mdl = load(DEFAULTS).model
    th_true = mdl.theta_of(base.truth_A, base.truth_B)
    opt = refine(mdl, [(sim.t, sim.u, sim.y)], th_true).theta
    out[REFERENCE] = (float(np.abs(theta - opt).max()), float(np.abs(opt - th_true).max()))
    return out, theta - th_true, se


def cramer_rao(draws: int = 100_000) -> np.ndarray:
    """Max abs errors of draws from N(0, J^-1) (module docstring), J from central differences of
    the outputs simulated from their least-squares initial state (validate.simulate_model)."""
    base = example_config("full-state")
    clean = run_simulation(replace(base.simulation, measurement_noise=0.0), base.truth_A, base.truth_B, 2)
    mdl = load(DEFAULTS).model
    th = mdl.theta_of(base.truth_A, base.truth_B)

    def outputs(theta):
        A, B = mdl.matrices_of(theta)
        return simulate_model(A, B, clean.t, clean.u, clean.y, hold="cubic").y.ravel()

    d = 1e-6
    J = np.column_stack([(outputs(th + d * e) - outputs(th - d * e)) / (2 * d) for e in np.eye(mdl.q)])
    crb = np.linalg.inv(J.T @ J / float(base.simulation.measurement_noise) ** 2)
    draws = np.random.default_rng(0).multivariate_normal(np.zeros(mdl.q), crb, size=draws)
    return np.abs(draws).max(axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--first", type=int, default=0, help="the first seed")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    seeds = list(range(args.first, args.first + args.seeds))
    with ProcessPoolExecutor(args.workers) as ex:
        results = list(ex.map(one_seed, seeds))
    runs = [r for r, _, _ in results]
    dev = np.array([d for _, d, _ in results])  # the default's error per entry (seeds, q)
    se = np.array([s for _, _, s in results])
    print(f"noisy full-state example, sigma = 0.1, 200 s, seeds {seeds[0]}..{seeds[-1]}: max abs error of (A^, B^)")
    print(f"{'pipeline':52} {'final median':>13} {'returned median':>16} {'returned range':>18}")
    est = {label: np.array([r[label][1] for r in runs]) for label in runs[0]}
    for label in runs[0]:
        if label == REFERENCE:
            continue
        fin = np.array([r[label][0] for r in runs])
        v = est[label]
        print(f"{label:52} {np.median(fin):13.4f} {np.median(v):16.4f}   [{v.min():.4f}, {v.max():.4f}]  rms {np.sqrt(np.mean(v**2)):.4f}")
    ref = est[REFERENCE]
    dist = np.array([r[REFERENCE][0] for r in runs])
    print(f"{REFERENCE:52} {'':13} {np.median(ref):16.4f}   [{ref.min():.4f}, {ref.max():.4f}]  rms {np.sqrt(np.mean(ref**2)):.4f}; "
          f"the default's estimate lies a median {np.median(dist):.1e} from it")
    cr = cramer_rao()
    print(f"{'reference: the Cramér-Rao bound (unbiased, efficient)':52} {'':13} {np.median(cr):16.4f}   "
          f"[{np.percentile(cr, 5):.4f}, {np.percentile(cr, 95):.4f}] (5-95 %)  rms {np.sqrt(np.mean(cr**2)):.4f}")
    print("paper's reported estimates (one run): 0.561")
    ratio = se.mean(axis=0) / dev.std(axis=0, ddof=1)
    print(f"standard errors of the default's estimates: mean reported / spread over the seeds per entry "
          f"{np.array2string(ratio, precision=2)}; within 2 standard errors of the truth: {np.mean(np.abs(dev) <= 2 * se) * 100:.0f} %")
    d = est[DEFAULT]
    print("paired with the default pipeline on the same seeds (error of the default minus the baseline's):")
    for label in est:
        if label.startswith("baseline"):
            for which, k in (("final", 0), ("returned", 1)):
                b = np.array([r[label][k] for r in runs])
                diff = d - b
                print(f"  {label[10:]:32} {which:8} mean {diff.mean():+.4f} +- {diff.std(ddof=1) / np.sqrt(len(diff)):.4f} (standard error); "
                      f"the default better on {np.mean(diff < 0) * 100:.0f} % of the seeds; medians {np.median(d):.4f} vs {np.median(b):.4f}, "
                      f"rms {np.sqrt(np.mean(d**2)):.4f} vs {np.sqrt(np.mean(b**2)):.4f}")
    shipped = float(np.median(est["shipped: Butterworth 2 Hz on y and u, u2 on"]))
    default = float(np.median(d))
    assert shipped <= 0.15, f"shipped pipeline median {shipped:.3f} > 0.15"
    assert default <= 0.10, f"default pipeline median {default:.3f} > 0.10"


if __name__ == "__main__":
    main()
