"""Fleets: where the time of one fit goes, and recordings per second on 1 and 2 workers.

    python benchmarks/fleet.py [--write docs/fleet.md] [--count 1000] [--quick]

Measures, in one run on this machine:

1. The cost of one default fit in-process (warm: the modules loaded, one fit done before),
   stage by stage, for two records: the paper's system with a trim bias (examples/trim_bias.toml,
   25 s at 50 Hz, 1,251 samples, 2 % noise, 8 unknowns) and the flight-test short-period
   segment (examples/flight_test.toml, 1,250 samples with bias): reading the file, the
   choices and prefilter (plan), the observer's passes, the output-error refinement, the
   verdict, the fleet row (fit % on the estimation data), and the fit folder without
   figures (what --per-record-out writes). Also the cold start: `import adaptid` and the first
   fit in a new interpreter, which every worker pays once.
2. Recordings per second over ``--count`` recordings of each of two kinds: the 1,250-sample
   records with bias, and 10,000-sample records of the paper's system (examples/defaults.toml,
   the default pipeline with every choice from the data), written as Parquet:
   - local processes, 1 and 2 (engine "processes");
   - a Dask LocalCluster of 1 and 2 worker processes (the default of adaptid fleet);
   - a `dask scheduler` with 2 `dask worker` processes on 127.0.0.1 (--scheduler);
   and the scaling efficiency rate(2) / (2 rate(1)).
3. The scheduler's cost per task (10,000 empty tasks through the scheduler of item 2), and from
   it and the per-record cost what a cluster of 100 nodes would give.

The tables of item 2 count the whole run of adaptid.apps.fleet.run_fleet: hashing the files,
starting the cluster, fitting, the journal, writing the table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

import adaptid
from adaptid.apps.fleet import Task, empty_row, fill_row, run_fleet
from adaptid.inputs.config import load, parse

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
# what the fleet's own LocalCluster sets (apps/engine.py WORKER_CONFIG), for `dask worker`: a Dask
# configuration file in the folder that DASK_CONFIG names (docs/fleet.md)
WORKER_YAML = """distributed:
  nanny:
    pre-spawn-environ:
      MALLOC_TRIM_THRESHOLD_: null
  worker:
    profile:
      enabled: false
"""


def write_records(folder: Path, kind: str, count: int) -> tuple[Path, list[Path]]:
    """``count`` recordings of one kind as Parquet files, and the configuration that fits them."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from adaptid.simulation.truth import run_simulation

    folder.mkdir(parents=True, exist_ok=True)
    if kind == "bias":
        d = tomllib.loads((ROOT / "examples" / "trim_bias.toml").read_text())
        d["simulation"].update(duration=25.0, measurement_noise=0.02)
        bias, cfg_path = True, ROOT / "examples" / "trim_bias.toml"
    else:
        d = tomllib.loads((ROOT / "examples" / "defaults.toml").read_text())
        bias, cfg_path = False, ROOT / "examples" / "defaults.toml"
    cfg = parse(d)
    paths = []
    for k in range(count):
        sim = run_simulation(cfg.simulation, cfg.truth_A, cfg.truth_B, 2, seed=k, bias=bias)
        cols = {"t": sim.t, "u": sim.u[:, 0], "x1": sim.y[:, 0], "x2": sim.y[:, 1]}
        p = folder / f"{kind}{k:05d}.parquet"
        pq.write_table(pa.table(cols), p)
        paths.append(p)
    return cfg_path, paths


def flight_segment(folder: Path) -> tuple[Path, Path]:
    """The flight-test log's first manoeuvre as its own file (1,250 samples) and a config without
    data.segments and data.validation."""
    import pyarrow.parquet as pq

    subprocess.run([sys.executable, str(ROOT / "examples" / "flight_test.py"), str(folder)], check=True, stdout=subprocess.DEVNULL)
    table = pq.read_table(folder / "flight_test.parquet")
    t = table.column("time").to_numpy()
    keep = (t >= 1200.0) & (t < 1225.0)
    seg = folder / "segment.parquet"
    pq.write_table(table.filter(keep), seg)
    text = (ROOT / "examples" / "flight_test.toml").read_text().splitlines()
    cfg = folder / "segment.toml"
    cfg.write_text("\n".join(line for line in text if not line.startswith(("segments", "validation"))) + "\n")
    return cfg, seg


# -- 1. one fit, stage by stage -----------------------------------------------------------------------

def breakdown(cfg_path: Path, path: Path, repeats: int) -> dict:
    """Median seconds of each stage of a fleet row over ``repeats`` warm runs."""
    from adaptid.apps.fitfiles import fit_warnings, read_for_fit, write_fit
    from adaptid.identify.pipeline import fit_segments
    from adaptid.threads import one_blas_thread

    cfg = load(cfg_path)
    stages: dict[str, list[float]] = {}

    def one(out: Path) -> None:
        marks: list[tuple[str, float]] = []

        def tell(what: str, done: float) -> None:
            stage = "passes" if what.startswith("pass") else "refinement" if what.startswith("output-error") else what
            if not marks or marks[-1][0] != stage:
                marks.append((stage, time.perf_counter()))

        with one_blas_thread(), np.errstate(all="ignore"):
            t0 = time.perf_counter()
            data = read_for_fit(cfg, [str(path)], None)
            t1 = time.perf_counter()
            marks.append(("plan", t1))
            fr = fit_segments(cfg, data.segments, progress=tell)
            t2 = time.perf_counter()
            fr.verdict
            t3 = time.perf_counter()
            row = empty_row(cfg, Task(0, str(path), None, "k"))
            fill_row(row, cfg, fr, data)
            fit_warnings(fr)
            t4 = time.perf_counter()
            write_fit(str(out), fr, str(path), False, [], {})
            t5 = time.perf_counter()
        marks.append(("end", t2))
        got = {"read": t1 - t0}
        for (name, a), (_, b) in zip(marks[:-1], marks[1:]):
            got[name] = got.get(name, 0.0) + (b - a)
        got.update(verdict=t3 - t2, row=t4 - t3, folder=t5 - t4)
        for k, v in got.items():
            stages.setdefault(k, []).append(v)

    with tempfile.TemporaryDirectory() as tmp:
        one(Path(tmp) / "warm")
        stages.clear()
        for i in range(repeats):
            one(Path(tmp) / f"f{i}")
    med = {k: statistics.median(v) for k, v in stages.items()}
    med["fit"] = sum(med.get(k, 0.0) for k in ("read", "plan", "passes", "refinement"))
    med["row total"] = med["fit"] + med["verdict"] + med["row"]
    return med


def cold_start(cfg_path: Path, path: Path) -> dict:
    """Seconds of `import adaptid` and of the first fit in a new interpreter, and of a whole
    `adaptid fit --no-plots` (medians of 3)."""
    code = ("import time; t0 = time.perf_counter(); import adaptid, adaptid.apps.fleet as f; t1 = time.perf_counter(); "
            f"cfg = adaptid.load_config({str(cfg_path)!r}); r = f.fit_record(cfg, f.Task(0, {str(path)!r}, None, 'k')); t2 = time.perf_counter(); "
            "print(t1 - t0, t2 - t1)")
    imports, first, cli = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(3):
            out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout.split()
            imports.append(float(out[0]))
            first.append(float(out[1]))
            t0 = time.perf_counter()
            subprocess.run([str(BIN / "adaptid"), "fit", str(cfg_path), "--data", str(path), "--out", str(Path(tmp) / "fit"), "--no-plots"],
                           check=True, capture_output=True)
            cli.append(time.perf_counter() - t0)
    return {"import": statistics.median(imports), "first fit": statistics.median(first), "cli": statistics.median(cli)}


# -- 2. recordings per second -------------------------------------------------------------------------------

def rate(cfg_path: Path, files: list[Path], out: Path, **kw) -> tuple[float, float, dict]:
    """(recordings per second, seconds, counts) of one fleet run over ``files`` into a new table."""
    out.unlink(missing_ok=True)
    cfg = load(cfg_path)
    t0 = time.perf_counter()
    run = run_fleet(cfg, [str(p) for p in files], out=out, config_name=str(cfg_path), **kw)
    dt = time.perf_counter() - t0
    return len(files) / dt, dt, run.counts


class Cluster:
    """A `dask scheduler` and ``workers`` `dask worker` processes on 127.0.0.1."""

    def __init__(self, folder: Path, workers: int) -> None:
        sf = folder / "scheduler.json"
        sf.unlink(missing_ok=True)
        self.procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(sf)],
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)]
        end = time.monotonic() + 60
        while not (sf.exists() and sf.stat().st_size > 0):
            if time.monotonic() > end:
                raise RuntimeError("the scheduler did not start")
            time.sleep(0.05)
        self.address = json.loads(sf.read_text())["address"]
        (folder / "dask-config").mkdir(exist_ok=True)
        (folder / "dask-config" / "adaptid.yaml").write_text(WORKER_YAML)
        env = {**os.environ, "DASK_CONFIG": str(folder / "dask-config")}
        self.procs += [subprocess.Popen([str(BIN / "dask"), "worker", "--scheduler-file", str(sf), "--nworkers", "1", "--nthreads", "1", "--no-dashboard"],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True, env=env) for _ in range(workers)]
        from distributed import Client

        with Client(self.address, timeout="30s") as c:
            c.wait_for_workers(workers, timeout=60)

    def close(self) -> None:
        for p in self.procs[::-1]:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs:
            p.wait(20)


def _noop(i):
    return i


def task_overhead(address: str, tasks: int) -> float:
    """Seconds per empty task submitted, run and gathered through the scheduler at ``address``."""
    from distributed import Client

    with Client(address) as c:
        c.gather(c.map(_noop, range(100), pure=False))  # warm
        t0 = time.perf_counter()
        c.gather(c.map(_noop, range(tasks), pure=False))
        return (time.perf_counter() - t0) / tasks


def update_performance(lines: list[str]) -> None:
    """The breakdown of one fit (item 1 of the module docstring) into docs/performance.md as its
    section "One default fit, stage by stage" (benchmarks/run.py writes the same section when
    make bench rewrites that file), in place of that section or before the machine line."""
    perf = ROOT / "docs" / "performance.md"
    if not perf.exists():
        return
    start = next(i for i, line in enumerate(lines) if line.startswith("## One fit, stage by stage"))
    end = next(i for i, line in enumerate(lines) if line.startswith("## Recordings per second"))
    marker = "## One default fit, stage by stage (in-process)"
    section = [marker, ""] + lines[start + 2 : end] + [
        f"Measured by `python benchmarks/fleet.py --write docs/fleet.md`; recordings per second on 1 and 2 workers are in "
        "[fleet.md](fleet.md).", "", ""]
    text = perf.read_text(encoding="utf-8")
    if marker in text:
        a = text.index(marker)
        b = text.index("\n## ", a + len(marker)) + 1
    else:
        a = b = text.index("Machine: ")
    perf.write_text(text[:a] + "\n".join(section) + text[b:], encoding="utf-8")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", default=None, help="write the tables into this Markdown file")
    ap.add_argument("--count", type=int, default=1000, help="recordings of 1,251 samples (default 1000)")
    ap.add_argument("--long-count", type=int, default=1000, help="recordings of 10,001 samples (default 1000)")
    ap.add_argument("--quick", action="store_true", help="40 recordings of each kind, fewer repeats: a check that it runs")
    args = ap.parse_args()
    count = 40 if args.quick else args.count
    long_count = 40 if args.quick else args.long_count
    repeats = 5 if args.quick else 20
    lines: list[str] = []

    def say(line: str = "") -> None:
        print(line, flush=True)
        lines.append(line)

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        fcfg, fseg = flight_segment(tmp / "flight")
        bcfg, bias = write_records(tmp / "bias", "bias", count)
        lcfg, long = write_records(tmp / "long", "long", long_count)

        say("## One fit, stage by stage (in-process, warm; median of %d)" % repeats)
        say()
        say("One BLAS thread (threads.py). `fit` = read + plan + passes + refinement, what `adaptid.fit(config, path)` costs; "
            "a fleet's row adds the verdict and the fit % of the returned model; `folder` is the fit folder without figures (--per-record-out).")
        say()
        cases = [("flight-test segment, 1,250 samples, bias (8 unknowns)", fcfg, fseg), ("trim_bias.toml, 1,251 samples, bias (8 unknowns)", bcfg, bias[0]),
                 ("defaults.toml, 10,001 samples (6 unknowns)", lcfg, long[0])]
        order = ["read", "plan", "passes", "refinement", "fit", "verdict", "row", "row total", "folder"]
        say("| record | " + " | ".join(order) + " |")
        say("|---|" + "---:|" * len(order))
        fits = []
        for name, c, p in cases:
            b = breakdown(c, p, repeats)
            say(f"| {name} | " + " | ".join(f"{1e3 * b.get(k, 0.0):.1f} ms" for k in order) + " |")
            if "bias" in name:
                fits.append(b["fit"])
        cold = cold_start(fcfg, fseg)
        say()
        say(f"Cold start of a worker (new interpreter, flight-test segment): `import adaptid` and the fleet module {1e3 * cold['import']:.0f} ms, "
            f"the first fit {1e3 * cold['first fit']:.0f} ms (scipy's and the pipeline's modules load on first use); a whole "
            f"`adaptid fit --no-plots` of the segment {cold['cli']:.2f} s of wall time.")
        say()
        say(f"## Recordings per second (Parquet files)")
        say()
        say("| recordings | engine | 1 worker | 2 workers | efficiency |")
        say("|---|---|---:|---:|---:|")
        per_record = {}
        efficiency = []
        for label, c, files in ((f"{count:,} x 1,251 samples with bias", bcfg, bias), (f"{long_count:,} x 10,001 samples", lcfg, long)):
            for engine, name in (("processes", "local processes"), ("dask", "Dask LocalCluster")):
                r1, t1, counts = rate(c, files, tmp / "t.parquet", engine=engine, workers=1)
                r2, t2, _ = rate(c, files, tmp / "t.parquet", engine=engine, workers=2)
                assert counts.get("ok") == len(files), counts
                say(f"| {label} | {name} | {r1:.1f} /s ({t1:.1f} s) | {r2:.1f} /s ({t2:.1f} s) | {r2 / (2 * r1):.2f} |")
                efficiency.append((f"{label}, {name}", r2 / (2 * r1)))
                per_record[label] = 1.0 / r1
            cl = Cluster(tmp, 2)
            try:
                r2, t2, counts = rate(c, files, tmp / "t.parquet", scheduler=cl.address)
                assert counts.get("ok") == len(files), counts
            finally:
                cl.close()
            say(f"| {label} | `dask scheduler` + 2 `dask worker` | | {r2:.1f} /s ({t2:.1f} s) | {r2 / (2 / per_record[label]):.2f} |")
        cl = Cluster(tmp, 2)
        try:
            over = task_overhead(cl.address, 2000 if args.quick else 10000)
        finally:
            cl.close()
        say()
        say("Efficiency: the 2-worker rate over twice the 1-worker rate of the same engine (the scheduler row: over twice the "
            "LocalCluster's 1-worker rate). One worker of local processes is the command's own process (no pool). The workers "
            "of the `dask worker` rows are started with `DASK_CONFIG` naming a folder with a Dask configuration file that unsets "
            "the nanny's MALLOC_TRIM_THRESHOLD_ and turns the worker's profiler off, what the fleet's own LocalCluster sets "
            "(apps/engine.py): with the nanny's default MALLOC_TRIM_THRESHOLD_ of 64 KiB a fit of a 10,001-sample record took "
            "twice as long.")
        say()
        say("## A cluster of 100 nodes")
        say()
        say(f"The scheduler's own cost, measured: {1e6 * over:.0f} µs per task (10,000 empty tasks through the scheduler above, "
            f"submitted, run on 2 workers and gathered). One scheduler thus passes at most about {1 / over:,.0f} tasks/s.")
        say()
        for label, cost in per_record.items():
            cores = 100 * 2
            say(f"- {label}: {1e3 * cost:.0f} ms per recording on one worker; 100 nodes of 2 cores: "
                f"{cores / cost:,.0f} recordings/s from the workers, capped by the scheduler at {1 / over:,.0f}/s, so about "
                f"{min(cores / cost, 1 / over):,.0f} recordings/s" + (" (scheduler-bound: batch several recordings per task)" if cores / cost > 1 / over else "")
                + f"; 100,000 recordings in {1e5 / min(cores / cost, 1 / over):.0f} s.")
    say()
    say("## Targets")
    say()
    say("| target | measured | |")
    say("|---|---|---|")
    worst = max(fits)
    say(f"| <= 50 ms for one default fit of a 1,250-sample 2-state record with bias, in-process | {1e3 * worst:.0f} ms | {'met' if worst <= 0.05 else 'NOT MET'} |")
    for what, e in efficiency:
        say(f"| scaling efficiency >= 0.8 from 1 to 2 workers: {what} | {e:.2f} | {'met' if e >= 0.8 else 'NOT MET'} |")
    if args.write:
        update_performance(lines)
        head = (f"# Fleets\n\nMeasured by `python benchmarks/fleet.py --write docs/fleet.md` on {platform.platform()}, "
                f"{os.cpu_count()} cores, Python {platform.python_version()}, adaptid {adaptid.__version__}, "
                f"{time.strftime('%Y-%m-%d')}.\n\n")
        Path(args.write).write_text(head + "\n".join(lines) + "\n", encoding="utf-8")
        print(f"wrote {args.write}")


if __name__ == "__main__":
    main()
