"""Noisy paper example (Sec. IV.1, sigma = 0.1, 200 s): accuracy of pipelines over seeds.

    python benchmarks/paper_noise.py [--seeds 10]

Prints, for each pipeline, the median and range over the seeds of the max abs
error of the final and of the time-averaged estimates. The first row is the
shipped configuration (examples/full_state.toml). Asserts that the shipped
pipeline's median averaged error is <= 0.15.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from adaptid.data import Recording
from adaptid.fit import fit
from adaptid.prefilter import PrefilterSpec
from adaptid.reproduce import example_config
from adaptid.simulate import run_simulation


def pipelines(base):
    ob = base.observer
    pre = base.prefilter
    yield "shipped: Butterworth 2 Hz on y and u, u2 on", base
    yield "same, u not filtered", replace(base, prefilter=replace(pre, inputs=False))
    yield "same, u2 off", replace(base, observer=replace(ob, robust=False))
    yield "no prefilter (raw measurements), u2 on", replace(base, prefilter=PrefilterSpec())
    yield "Savitzky-Golay 51/3 on y and u, u2 on", replace(base, prefilter=PrefilterSpec("savgol", window=51, order=3))
    yield "causal Butterworth 2 Hz on y and u, u2 on", replace(base, prefilter=PrefilterSpec("causal-butterworth", cutoff_hz=2.0))
    yield "causal Butterworth 2 Hz on y only, u2 on", replace(base, prefilter=PrefilterSpec("causal-butterworth", cutoff_hz=2.0, inputs=False))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args()
    base = example_config("full-state")
    sims = [run_simulation(base.simulation, base.truth_A, base.truth_B, 2, seed=s) for s in range(args.seeds)]
    print(f"noisy full-state example, sigma = 0.1, 200 s, {args.seeds} seeds: max abs error of (A^, B^)")
    print(f"{'pipeline':48} {'final median':>13} {'averaged median':>16} {'averaged range':>18}")
    shipped = None
    for label, cfg in pipelines(base):
        fin, avg = [], []
        for sim in sims:
            e = fit(cfg, Recording(sim.t, sim.u, sim.y)).errors()
            fin.append(e["final"])
            avg.append(e["average"])
        med = float(np.median(avg))
        shipped = med if shipped is None else shipped
        print(f"{label:48} {np.median(fin):13.3f} {med:16.3f}   [{min(avg):.3f}, {max(avg):.3f}]")
    print("paper's reported estimates (one run): 0.561")
    assert shipped <= 0.15, f"shipped pipeline median {shipped:.3f} > 0.15"


if __name__ == "__main__":
    main()
