"""Measurements behind the design choices in docs/theory.md.

    python benchmarks/design_choices.py

1. Noise-free full-state example: error against the duration (why 200 s),
   and RK4 against forward Euler.
2. Noisy partial-state example: the signal of the adaptation law (Eq. 21
   literally, "measured", against "filtered"), 3 seeds.
3. A 6-state, 2-input system excited up to 2.1 Hz, noise-free, 4 Hz
   zero-phase Butterworth: filtering u with the same filter, and trimming.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from adaptid import Recording, fit, parse_config
from adaptid.observer.prefilter import PrefilterSpec
from adaptid.apps.reproduce import example_config, noise_free
from adaptid.simulation.signals import make_components
from adaptid.simulation.truth import run_simulation, simulate


def duration_sweep() -> None:
    cfg = noise_free(example_config("full-state"))
    print("1. noise-free full-state example (Sec. II-G, RK4, 50 Hz): max abs error of the final estimates")
    for T in (50.0, 100.0, 200.0):
        c = replace(cfg, simulation=replace(cfg.simulation, duration=T))
        sim = run_simulation(c.simulation, c.truth_A, c.truth_B, 2)
        print(f"   {T:5.0f} s: {fit(c, Recording(sim.t, sim.u, sim.y)).errors()['final']:.2e}")


def integrators() -> None:
    base = noise_free(example_config("full-state"))
    sim = run_simulation(base.simulation, base.truth_A, base.truth_B, 2)
    print("1b. the same, 200 s, by integrator between samples (NOTES §2)")
    for integ in ("rk4", "euler"):
        c = replace(base, observer=replace(base.observer, integrator=integ))
        print(f"   {integ:5}: {fit(c, Recording(sim.t, sim.u, sim.y)).errors()['final']:.2e}")


def adaptation_signal() -> None:
    base = example_config("partial-state")
    print("2. noisy partial-state example (paper's gains, u2 on), median over seeds 0-2 of the final A1*, B1* (true -1, 1)")
    for sig in ("measured", "filtered"):
        vals = []
        for seed in range(3):
            c = replace(base, observer=replace(base.observer, adaptation_signal=sig), simulation=replace(base.simulation, seed=seed))
            sim = run_simulation(c.simulation, c.truth_A, c.truth_B, 1)
            fr = fit(c, Recording(sim.t, sim.u, sim.y))
            vals.append([fr.A_hat[0, 0], fr.B_hat[0, 0]])
        a, b = np.median(vals, axis=0)
        print(f"   adaptation_signal = {sig!r:11}: A1* {a:+.3f}, B1* {b:+.3f}")


def filter_inputs() -> None:
    rng = np.random.default_rng(3)
    n, m = 6, 2
    M = rng.standard_normal((n, n))
    A = M - (np.linalg.eigvals(M).real.max() + 1.0) * np.eye(n)
    B = rng.standard_normal((n, m))
    T = 300.0
    t = np.arange(0, T + 1e-9, 0.01)
    inputs = [
        {"type": "multisine", "channel": 1, "frequencies_hz": [0.05, 0.13, 0.31, 0.7, 1.1, 1.7]},
        {"type": "multisine", "channel": 2, "frequencies_hz": [0.07, 0.19, 0.43, 0.83, 1.3, 2.1]},
    ]
    sim = simulate(A, B, make_components(inputs, m, 0, T), t, np.zeros(n))
    base = parse_config(
        {
            "model": {"n": n, "m": m, "p": n, "A": np.zeros((n, n)).tolist(), "B": np.zeros((n, m)).tolist()},
            "observer": {"A_H": -10.0, "Q": 20.0, "gamma_A": 25.0, "gamma_B": 25.0, "robust": False, "regressor_gain": "whiten"},
            "truth": {"A": A.tolist(), "B": B.tolist()},
        }
    )
    rec = Recording(sim.t, sim.u, sim.y)
    scale = np.abs(base.model.theta_of(A, B)).max()
    print("3. 6-state, 2-input system, noise-free, whitened gains, 300 s: max relative error (final / averaged)")
    for label, pre in (
        ("no prefilter", PrefilterSpec()),
        ("Butterworth 4 Hz on y only, trimmed", PrefilterSpec("butterworth", cutoff_hz=4.0, inputs=False)),
        ("Butterworth 4 Hz on y and u, not trimmed", PrefilterSpec("butterworth", cutoff_hz=4.0, trim=0.0)),
        ("Butterworth 4 Hz on y and u, trimmed (default)", PrefilterSpec("butterworth", cutoff_hz=4.0)),
    ):
        e = fit(replace(base, prefilter=pre), rec).errors()
        print(f"   {label:48}: {e['final'] / scale:.2e} / {e['average'] / scale:.2e}")


if __name__ == "__main__":
    duration_sweep()
    integrators()
    adaptation_signal()
    filter_inputs()
