"""The memory of `adaptid fit` against the record's length, measured in one run.

    python benchmarks/memory.py [--samples 200000,1000000] [--keep DIR]

For each length it simulates the paper's full-state example (examples/full_state.toml with
simulation.duration set, 50 Hz) to a CSV, fits it in a child process with the default
pipeline (`adaptid fit ... --no-plots`), and reads the child's peak resident set size
(getrusage). It prints the peak, the CSV's size, their ratio, and the slope between the two
lengths: the memory a sample costs, without the fixed cost of the interpreter and its
libraries. A fit holds the record, its prefiltered copy and the observer's trajectories
(x^, theta, e for every sample); trajectories.csv is written a block at a time.
"""

from __future__ import annotations

import argparse
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "src" / "adaptid" / "examples" / "full_state.toml"
RATE = 50.0  # Hz, the example's


def peak_of_child(argv: list[str]) -> tuple[float, float]:
    """(peak RSS in bytes, wall seconds) of one child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    if after <= before:  # ru_maxrss of children is the largest child so far: run lengths in increasing order
        raise SystemExit("memory.py: give the lengths in increasing order")
    return after * 1024.0, wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", default="200000,1000000", help="record lengths, comma-separated, increasing")
    ap.add_argument("--keep", help="a folder to keep the CSVs and results in (default: a temporary one)")
    args = ap.parse_args()
    lengths = [int(float(s)) for s in args.samples.split(",")]
    if lengths != sorted(lengths) or len(set(lengths)) != len(lengths) or lengths[0] < 1000:
        ap.error("--samples: increasing lengths of at least 1000")
    exe = str(Path(sys.executable).with_name("adaptid"))
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="adaptid-memory-"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    try:
        text = EXAMPLE.read_text()
        for n in lengths:
            cfg = work / f"fs_{n}.toml"
            cfg.write_text(re.sub(r"(?m)^duration\s*=.*$", f"duration = {(n - 1) / RATE!r}", text, count=1))
            data = work / f"rec_{n}.csv"
            subprocess.run([exe, "simulate", str(cfg), "--out", str(data)], check=True, stdout=subprocess.DEVNULL)
            peak, wall = peak_of_child([exe, "fit", str(cfg), "--data", str(data), "--out", str(work / f"out_{n}"), "--no-plots"])
            rows.append((n, data.stat().st_size, peak, wall))
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    print(f"{'samples':>10} {'CSV MB':>8} {'peak MB':>8} {'peak/CSV':>8} {'s':>6}")
    for n, size, peak, wall in rows:
        print(f"{n:>10} {size / 1e6:>8.0f} {peak / 1e6:>8.0f} {peak / size:>8.2f} {wall:>6.1f}")
    if len(rows) >= 2:
        (n0, s0, p0, _), (n1, s1, p1, _) = rows[0], rows[-1]
        per = (p1 - p0) / (n1 - n0)
        print(f"per sample: {per:.0f} bytes ({per / ((s1 - s0) / (n1 - n0)):.1f} times its {(s1 - s0) / (n1 - n0):.0f} bytes of CSV);"
              f" fixed: {(p0 - per * n0) / 1e6:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
