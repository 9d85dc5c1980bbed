"""Noisy paper example (Sec. IV.1, sigma = 0.1, 200 s): accuracy of pipelines over seeds.

    python benchmarks/paper_noise.py [--seeds 10]

Prints, for each pipeline, the median and range over the seeds of the max abs
error of the final and of the time-averaged estimates. The first rows are the
shipped paper configuration (examples/full_state.toml, the paper's gains) and
variants of it; then adaptid's default pipeline (examples/defaults.toml: only
[model] and [data], every choice from the data) and the baselines on the same
configuration. Asserts that the shipped pipeline's median averaged error is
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args()
    base = example_config("full-state")
    sims = [run_simulation(base.simulation, base.truth_A, base.truth_B, 2, seed=s) for s in range(args.seeds)]
    print(f"noisy full-state example, sigma = 0.1, 200 s, {args.seeds} seeds: max abs error of (A^, B^)")
    print(f"{'pipeline':48} {'final median':>13} {'averaged median':>16} {'averaged range':>18}")
    medians = {}
    for label, cfg, method in pipelines(base):
        fin, avg = [], []
        for sim in sims:
            e = fit(cfg, Recording(sim.t, sim.u, sim.y), method=method).errors()
            fin.append(e["final"])
            avg.append(e["average"])
        medians[label] = float(np.median(avg))
        print(f"{label:48} {np.median(fin):13.4f} {medians[label]:16.4f}   [{min(avg):.4f}, {max(avg):.4f}]", flush=True)
    print("paper's reported estimates (one run): 0.561")
    shipped = medians["shipped: Butterworth 2 Hz on y and u, u2 on"]
    default = medians["default pipeline (examples/defaults.toml)"]
    best = min((v, k) for k, v in medians.items() if k.startswith("baseline"))
    print(f"default pipeline / best baseline ({best[1]}): {default / best[0]:.2f}")
    assert shipped <= 0.15, f"shipped pipeline median {shipped:.3f} > 0.15"
    assert default <= 0.10, f"default pipeline median {default:.3f} > 0.10"


if __name__ == "__main__":
    main()
