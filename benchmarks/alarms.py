"""Change alarms (identify/alarms.py): the delay on steps and ramps, and the false alarms on
long records without a change.

    python benchmarks/alarms.py [--seeds 4] [--hours 3] [--quick] [--write docs/alarms.md]

The plants and changes of benchmarks/tracking.py (a step of 25 % in two entries at the middle of
the record, a ramp of the same size over the middle third), white measurement noise of 0, 2
and 5 %. The observer is the one `adaptid stream` chooses from the first 2,000 samples of a
configuration with only [model] and [data]; the alarms follow its estimates with its memory
(ChangeAlarm, as `adaptid stream --alarms` runs them). Reported: the share of records whose
change raised an alarm, the median delay (from the step, or from the ramp's start), the share of
the first alarms that named a changed entry (among the entries whose |z| > 3, and as the first of
them: the largest z; a changed row's other entries move with it while the estimates adapt), the alarms before the change (false), and,
on records of ``--hours`` hours without any change (simulated at the plant's rate), the false
alarms per 10^4 s. The slowest mode of each plant is given for scale (the issue's "a few time
constants of the slowest mode").
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))
from tracking import PLANTS, STARTUP, config_for, simulate  # noqa: E402

NOISE = (0.0, 0.02, 0.05)


def _alarms(plant, t, y, u):
    from adaptid.identify.alarms import ChangeAlarm
    from adaptid.identify.startup import choose

    cfg = config_for(plant)
    s = choose(cfg, t[:STARTUP], y[:STARTUP], u[:STARTUP])
    _, theta, *_ = s.observer.feed(t, y, u)
    al = ChangeAlarm(cfg.model.parameter_names(), s.picked["memory_s"])
    al.feed(t, theta)
    return al.alarms, s.picked["memory_s"], cfg.model.parameter_names()


def changed_names(plant) -> set[str]:
    names = config_for(plant).model.parameter_names()
    (ia, ja), (ib, jb) = plant.changed
    return {n for n in names if n in (f"A[{ia + 1},{ja + 1}]", f"B[{ib + 1},{jb + 1}]")}


def one_change(args) -> dict:
    pi, change, noise, seed = args
    plant = PLANTS[pi]
    t, u, y, *_ = simulate(plant, change, noise, seed)
    alarms, memory, _ = _alarms(plant, t, y, u)
    start = 0.5 * t[-1] if change == "step" else t[-1] / 3
    before = [a for a in alarms if a.t < start]
    after = [a for a in alarms if a.t >= start]
    first = after[0] if after else None
    return {"plant": pi, "change": change, "noise": noise, "seed": seed, "memory": memory, "false": len(before),
            "detected": first is not None, "delay": first.t - start if first else np.nan,
            "named": bool(first and first.entries and first.entries[0] in changed_names(plant)),
            "among": bool(first and set(first.entries) & changed_names(plant))}


def one_long(args) -> dict:
    """A record of ``hours`` without a change: the false alarms."""
    pi, noise, hours, seed = args
    from adaptid.simulation.signals import make_components
    from adaptid.simulation.truth import simulate as simulate_lti

    plant = PLANTS[pi]
    n, m = np.array(plant.B).shape
    t = np.arange(int(round(hours * 3600 * plant.rate_hz)) + 1) / plant.rate_hz
    comps = make_components(plant.inputs, m, 0.0, float(t[-1]))
    clean = simulate_lti(plant.A, plant.B, comps, t[: 20 * STARTUP], np.zeros(n), p=n)
    sd = noise * np.std(clean.y, axis=0)
    sim = simulate_lti(plant.A, plant.B, comps, t, np.zeros(n), p=n, measurement_noise=sd, seed=seed)
    t0 = time.perf_counter()
    alarms, memory, _ = _alarms(plant, sim.t, sim.y, sim.u)
    return {"plant": pi, "noise": noise, "seconds": float(t[-1]), "alarms": len(alarms), "memory": memory,
            "first": alarms[0].text() if alarms else "", "rate": len(t) / (time.perf_counter() - t0)}


def slowest_mode(plant) -> float:
    return float(1.0 / np.min(np.abs(np.linalg.eigvals(np.array(plant.A)).real)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--hours", type=float, default=3.0, help="length of each record without a change")
    ap.add_argument("--quick", action="store_true", help="2 % noise, 2 seeds, half an hour")
    ap.add_argument("--write", type=Path)
    args = ap.parse_args()
    noises = (0.02,) if args.quick else NOISE
    seeds = 2 if args.quick else args.seeds
    hours = 0.5 if args.quick else args.hours
    t0 = time.perf_counter()
    with ProcessPoolExecutor() as ex:
        changes = list(ex.map(one_change, [(pi, ch, nz, sd) for pi in range(len(PLANTS)) for ch in ("step", "ramp") for nz in noises for sd in range(seeds)]))
        longs = list(ex.map(one_long, [(pi, nz, hours, 100 + i) for i, (pi, nz) in enumerate((pi, nz) for pi in range(len(PLANTS)) for nz in noises)]))
    lines = []

    def out(text: str = "") -> None:
        lines.append(text)

    out("# Change alarms")
    out()
    out(f"Regenerated by `python benchmarks/alarms.py{' --quick' if args.quick else f' --seeds {seeds} --hours {hours:g}'} --write docs/alarms.md` "
        f"({time.perf_counter() - t0:.0f} s). The test: docs/theory.md §21 and identify/alarms.py; the cases: the docstring of benchmarks/alarms.py.")
    out()
    out("## Changes: detection and delay")
    out()
    out("| plant | slowest mode (s) | memory (s) | noise | change | detected | median delay (s) | named a changed entry | ... first | alarms before the change |")
    out("|---|---|---|---|---|---|---|---|---|---|")
    for pi, plant in enumerate(PLANTS):
        for nz in noises:
            for ch in ("step", "ramp"):
                rows = [r for r in changes if r["plant"] == pi and r["noise"] == nz and r["change"] == ch]
                det = [r for r in rows if r["detected"]]
                delay = float(np.median([r["delay"] for r in det])) if det else float("nan")
                out(f"| {plant.name} | {slowest_mode(plant):.2g} | {np.median([r['memory'] for r in rows]):.2g} | {nz:.0%} | {ch} | "
                    f"{len(det)}/{len(rows)} | {delay:.3g} | {sum(r['among'] for r in det)}/{len(det)} | {sum(r['named'] for r in det)}/{len(det)} | "
                    f"{sum(r['false'] for r in rows)} |")
    out()
    out("The delay of a ramp counts from its start; the ramp reaches its full 25 % a third of the record later.")
    out()
    out(f"## No change: false alarms ({hours:g} h per plant and noise level)")
    out()
    out("| plant | noise | memory (s) | seconds | alarms | per 10^4 s | samples/s (observer and alarms) | first alarm |")
    out("|---|---|---|---|---|---|---|---|")
    total_s = total_a = 0.0
    for r in longs:
        total_s += r["seconds"]
        total_a += r["alarms"]
        out(f"| {PLANTS[r['plant']].name} | {r['noise']:.0%} | {r['memory']:.2g} | {r['seconds']:.0f} | {r['alarms']} | {r['alarms'] / r['seconds'] * 1e4:.2g} | "
            f"{r['rate'] / 1e3:.0f} k | {r['first'] or '-'} |")
    out()
    out(f"All together: {int(total_a)} false alarms in {total_s:.0f} s ({total_a / total_s * 1e4:.2g} per 10^4 s).")
    text = "\n".join(lines) + "\n"
    if args.write:
        args.write.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
