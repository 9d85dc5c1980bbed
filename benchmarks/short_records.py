"""Short records: what several passes over the data buy (issue: multi-pass).

    python benchmarks/short_records.py [--seeds 10]

The paper's full-state system (Sec. IV.1, u = sin t + sin 5t, 50 Hz) with white
measurement noise, records of 20, 30, 60 and 200 s, adaptid's default pipeline
(examples/defaults.toml: no gain given) with one pass and with the default
[passes] (up to four, the best by output error returned). Prints the median and
the range over the seeds of the max abs error of the observer's averaged
estimates, the median fit % of the averaged model on the (noisy) record, the
passes run, and the median error of the estimates the fit returns (refined by
output error from the averaged ones). Asserts that the passes do not make the
median averaged error worse on any row.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from adaptid.inputs.config import PassesSpec, load
from adaptid.inputs.recording import Recording
from adaptid.identify.pipeline import fit
from adaptid.simulation.truth import run_simulation
from adaptid.identify.validation import validate

DEFAULTS = Path(__file__).resolve().parents[1] / "src" / "adaptid" / "examples" / "defaults.toml"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args()
    base = load(DEFAULTS)
    truth = np.hstack([base.truth_A, base.truth_B])
    print(f"{'record':>7} {'noise':>6}  {'passes':<8} {'median err':>10} {'range':>19} {'fit %':>6} {'passes run':>10} {'refined':>8}")
    worse = []
    for noise in (0.05, 0.1):
        for dur in (20.0, 30.0, 60.0, 200.0):
            sim_spec = replace(base.simulation, duration=dur, measurement_noise=noise)
            rows = {}
            for label, passes in (("1", PassesSpec(count=1)), ("default", base.passes)):
                cfg = replace(base, simulation=sim_spec, passes=passes)
                errs, fits, runs, refined = [], [], [], []
                for seed in range(args.seeds):
                    sim = run_simulation(sim_spec, base.truth_A, base.truth_B, base.model.p, seed=seed)
                    fr = fit(cfg, Recording(sim.t, sim.u, sim.y))
                    errs.append(np.abs(np.hstack([fr.A_hat_avg, fr.B_hat_avg]) - truth).max())
                    fits.append(float(np.mean(validate(fr.A_hat_avg, fr.B_hat_avg, sim.t, sim.u, sim.y).fit_percent)))
                    runs.append(max(1, len(fr.passes)))
                    refined.append(np.abs(np.hstack([fr.A_est, fr.B_est]) - truth).max())
                med = float(np.median(errs))
                rows[label] = med
                print(f"{dur:6g}s {noise:6g}  {label:<8} {med:10.4f} [{min(errs):8.4f}, {max(errs):8.4f}] {np.median(fits):6.1f} {np.mean(runs):10.1f} {np.median(refined):8.4f}")
            if rows["default"] > rows["1"] * 1.05:
                worse.append((dur, noise))
    assert not worse, f"the default passes are worse than one pass at {worse}"
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
