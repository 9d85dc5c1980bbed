"""State estimates against the truth: the Kalman filter and RTS smoother of the fitted model
(FitResult.states) beside the observer's x^ and the augmented-state UKF.

    python benchmarks/states.py [--seeds 5] [--quick] [--process F] [--write docs/benchmarks.md]

The systems and noise levels of benchmarks/accuracy.py (white measurement noise of 1, 5 and
10 % of each measured signal's standard deviation). For every system, noise and seed: the
default fit (a configuration with only [model] and [data]) and the UKF baseline, and then the
relative state RMSE over the second half of the record (the RMSE of each state divided by its
standard deviation, the largest over the states), separately for the measured and the
unmeasured states; and the share of samples whose 95 % band (1.96 standard deviations) holds
the true state. ``--process F``: process noise too: on each state a white sequence w_i held over each
sample interval with standard deviation F sd(x_i) (simulation/truth.py), whose intensity is
F^2 var(x_i) h for the sample interval h (the bands are then tested where the model's noise matters). Medians over the seeds; the bands' share is the mean over them.
``--write``: the table goes into that file's section for it (from STATES_MARK on; one section
per --process value), the rest of the file kept.
"""

from __future__ import annotations

import argparse
import re
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accuracy import STATES_MARK, SYSTEMS, config_for  # noqa: E402

NOISE = (0.01, 0.05, 0.10)


def simulate_case(s, noise: float, seed: int, process: float):
    from adaptid.simulation.signals import make_components
    from adaptid.simulation.truth import simulate

    n, m = np.array(s.B).shape
    t = np.arange(int(round(s.duration * s.rate_hz)) + 1) / s.rate_hz
    comps = make_components(s.inputs, m, 0.0, float(t[-1]))
    clean = simulate(s.A, s.B, comps, t, np.zeros(n), p=n)
    sd_x = np.std(clean.x, axis=0)
    sd = np.std(clean.y[:, : s.p], axis=0)
    w = process * sd_x if process > 0 else 0.0
    return simulate(s.A, s.B, comps, t, np.zeros(n), p=s.p, measurement_noise=noise * sd, process_noise=w, seed=seed)


def rel_rmse(x_est, x_true, half, cols) -> float:
    if not len(cols):
        return float("nan")
    sd = np.maximum(np.std(x_true[:, cols], axis=0), 1e-12)
    return float(np.max(np.sqrt(np.mean((x_est[half][:, cols] - x_true[half][:, cols]) ** 2, axis=0)) / sd))


def one_case(args) -> dict:
    si, noise, seed, process = args
    from adaptid import Recording, fit

    s = SYSTEMS[si]
    sim = simulate_case(s, noise, seed, process)
    rec = Recording(sim.t, sim.u, sim.y)
    n = np.array(s.A).shape[0]
    meas, unmeas = list(range(s.p)), list(range(s.p, n))
    out = {"system": si, "noise": noise, "seed": seed}
    fr = fit(config_for(s, "adaptive"), rec)
    res = fr.result
    x_true = sim.x[fr.prefiltered.keep][: res.samples]
    half = res.t >= res.t[0] + 0.5 * (res.t[-1] - res.t[0])
    st = fr.states
    for name, x in (("observer", res.x_hat), ("filtered", st.x_filtered), ("smoothed", st.x_smoothed)):
        out[f"{name}_m"], out[f"{name}_u"] = rel_rmse(x, x_true, half, meas), rel_rmse(x, x_true, half, unmeas)
    out["cover_filtered"] = float(np.mean(np.abs(st.x_filtered - x_true) <= 1.96 * st.sd_filtered))
    out["cover_smoothed"] = float(np.mean(np.abs(st.x_smoothed - x_true) <= 1.96 * st.sd_smoothed))
    out["checks"] = len(st.checks())
    fu = fit(config_for(s, "ukf"), rec, method="ukf")
    xu = sim.x[fu.prefiltered.keep][: fu.result.samples]
    hu = fu.result.t >= fu.result.t[0] + 0.5 * (fu.result.t[-1] - fu.result.t[0])
    out["ukf_m"], out["ukf_u"] = rel_rmse(fu.result.x_hat, xu, hu, meas), rel_rmse(fu.result.x_hat, xu, hu, unmeas)
    return out


def write_block(path: Path, title: str, section: list[str]) -> None:
    """Put a "### State estimates..." block into the file's section after STATES_MARK (the
    blocks of other titles kept, in order of their titles; the rest of the file kept)."""
    text = path.read_text() if path.exists() else ""
    head, _, tail = text.partition(STATES_MARK)
    blocks = [b.strip() for b in re.split(r"(?m)^(?=### State estimates)", tail) if b.startswith("### State estimates")]
    blocks = sorted([b for b in blocks if b.splitlines()[0] != title] + ["\n".join(section)])
    intro = ("## State estimates: Kalman filter and RTS smoother of the fitted model\n\n"
             "The observer's x^, the Kalman filter (x_(k|k)) and the RTS smoother (x_(k|N)) of the model the default fit returns "
             "(FitResult.states, docs/theory.md §17), and the augmented-state UKF's states. Ratios: the larger of the measured "
             "and the unmeasured states' RMSE ratio to the UKF's. Online: the Kalman filter of the observer's current model, "
             "sample by sample (OnlineStates, `adaptid stream --filtered`, docs/theory.md §18).")
    path.write_text(head.rstrip("\n") + "\n\n" + STATES_MARK + "\n" + intro + "\n\n" + "\n\n".join(blocks) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="2 seeds, 5 %% noise only")
    ap.add_argument("--process", type=float, default=0.0, help="process noise, F of the docstring (0: none)")
    ap.add_argument("--write", type=Path, help="put the table into this Markdown file's section for it")
    args = ap.parse_args()
    seeds = 2 if args.quick else args.seeds
    noises = (0.05,) if args.quick else NOISE
    jobs = [(si, nz, seed, args.process) for si in range(len(SYSTEMS)) for nz in noises for seed in range(seeds)]
    with ProcessPoolExecutor() as ex:
        rows = list(ex.map(one_case, jobs))
    med = lambda cell, k: float(np.nanmedian([r[k] for r in cell]))  # noqa: E731
    mean = lambda cell, k: float(np.mean([r[k] for r in cell]))  # noqa: E731
    se = lambda cell, k: float(np.std([r[k] for r in cell], ddof=1) / np.sqrt(len(cell))) if len(cell) > 1 else float("nan")  # noqa: E731
    lines = [f"relative state RMSE over the second half of the record, median over {seeds} seeds; measured / unmeasured states; "
             "the bands' coverage is the mean over the seeds and samples (without process noise a record's state error is set by its "
             "parameters' error, so one record's bands hold nearly always or seldom, and only the mean over records is 95 %; ± its "
             "standard error over the records)"
             + (f"; process noise {args.process:g}" if args.process else "; no process noise") + ".", "",
             "| system | noise | observer x^ | Kalman filter | RTS smoother | UKF | filtered / UKF | smoothed / UKF | 95 % band holds, mean (filtered, smoothed) | checks failed |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for si, s in enumerate(SYSTEMS):
        for nz in noises:
            cell = [r for r in rows if r["system"] == si and r["noise"] == nz]
            pair = lambda k: f"{med(cell, k + '_m'):.2g}" + ("" if s.p == np.array(s.A).shape[0] else f" / {med(cell, k + '_u'):.2g}")  # noqa: E731
            ratio = lambda k: max(med(cell, k + "_m") / med(cell, "ukf_m"),  # noqa: E731
                                  med(cell, k + "_u") / med(cell, "ukf_u") if s.p < np.array(s.A).shape[0] else 0.0)
            lines.append(f"| {s.name} | {nz:.0%} | {pair('observer')} | {pair('filtered')} | {pair('smoothed')} | {pair('ukf')} | "
                         f"{ratio('filtered'):.2f} | {ratio('smoothed'):.2f} | {mean(cell, 'cover_filtered'):.1%}, {mean(cell, 'cover_smoothed'):.1%} ± {se(cell, 'cover_smoothed'):.1%} | "
                         f"{sum(r['checks'] > 0 for r in cell)}/{len(cell)} |")
    print("\n".join(lines))
    if args.write:
        command = "python benchmarks/states.py" + (f" --seeds {args.seeds}" if not args.quick else " --quick") + (f" --process {args.process:g}" if args.process else "") + f" --write {args.write}"
        title = f"### State estimates, {'process noise ' + format(args.process, 'g') if args.process else 'no process noise'}"
        write_block(args.write, title, [title, "", f"Regenerated by `{command}`.", ""] + lines)
        print(f"wrote {args.write}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
