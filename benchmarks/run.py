"""Speed of the C core against the NumPy reference and a plain C loop, measured in one run.

    python benchmarks/run.py [--write docs/performance.md] [--quick]

Measures, on fixed data, after checking that the results agree:

1. ns per sample on the paper's full-state and partial-state examples (Sec. IV):
   the C core through the Python binding, the NumPy reference, their ratio,
   and the C core alone beside a hand-written plain C loop (benchmarks/bench_core.c);
2. time per sample against n (n = 2, 8, 32, 128, m = max(1, n/8), all states
   measured, every entry unknown);
3. Monte Carlo throughput: 1,000 runs x 10,000 samples of the paper's example
   (adaptid.run_many, all cores);
4. `adaptid stream` through a pipe, samples per second.

With --write the table and the machine go into the given Markdown file.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import adaptid
from adaptid.observer.batch import Run, run_many
from adaptid.model.design import design
from adaptid.observer.spec import EngineSpec
from adaptid.observer.observer import Observer
from adaptid.model.gains import gain_matrix
from adaptid.model.structure import ModelStructure
from adaptid.simulation.signals import make_components
from adaptid.simulation.truth import simulate

ROOT = Path(__file__).resolve().parents[1]
A_PAPER = np.array([[-1.0, 1.0], [-4.0, -2.0]])
B_PAPER = np.array([[1.0], [2.0]])


def paper_data(N: int, p: int, noise: float = 0.0, seed: int = 0):
    t = np.arange(N) * 0.02
    comps = make_components([{"type": "sine", "omega": 1.0}, {"type": "sine", "omega": 5.0}], 1, 0.0, float(t[-1]))
    return simulate(A_PAPER, B_PAPER, comps, t, [1.0, 5.0], p=p, measurement_noise=noise, seed=seed)


def paper_spec(p: int) -> EngineSpec:
    if p == 2:
        mdl = ModelStructure(2, 1, 2, np.zeros((2, 2)), np.zeros((2, 1)), "all", "all")
        d = design(mdl, Q=20.0, A_H=-10.0, sigma_A=4.5)
        return EngineSpec.from_design(d, gain_matrix(mdl, 40.0, 1.0), robust=True)
    mdl = ModelStructure(2, 1, 1, np.array([[0.0, 1.0], [-4.0, -2.0]]), np.array([[0.0], [2.0]]), [[1, 0], [0, 0]], [[1], [0]])
    d = design(mdl, Q=1.0, L1=-5.0)
    return EngineSpec.from_design(d, gain_matrix(mdl, 10.0, 1.0), robust=True, projection=(10.0, 1.0))


def best_of(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def time_core(spec: EngineSpec, sim, repeat: int = 5) -> tuple[float, np.ndarray]:
    """ns per sample of the C core's batch run (binding, outputs written), and theta."""
    obs = Observer(spec, backend="c")
    core = obs._core
    t, y, u = sim.t, np.ascontiguousarray(sim.y), np.ascontiguousarray(sim.u)
    out = {}

    def go():
        core.reset()
        out["r"] = core.run(t, y, y, u)

    sec = best_of(go, repeat)
    return sec / len(t) * 1e9, out["r"][1]


def time_numpy(spec: EngineSpec, sim, repeat: int = 2) -> tuple[float, np.ndarray]:
    from adaptid.observer.reference import NumpyCore

    core = NumpyCore(spec)
    out = {}

    def go():
        core.reset()
        out["r"] = core.run(sim.t, sim.y, sim.y, sim.u)

    sec = best_of(go, repeat)
    return sec / len(sim.t) * 1e9, out["r"][1]


def plain_c_loop(N: int) -> tuple[float, float]:
    """Compile and run benchmarks/bench_core.c: (core ns/sample, plain loop ns/sample)."""
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        return float("nan"), float("nan")
    with tempfile.TemporaryDirectory() as tmp:
        exe = Path(tmp) / "bench_core"
        subprocess.run(
            [cc, "-O3", "-std=c99", "-I", str(ROOT / "core/include"), str(ROOT / "benchmarks/bench_core.c"),
             str(ROOT / "core/src/adaptid.c"), "-lm", "-o", str(exe)],
            check=True,
        )
        res = subprocess.run([str(exe), str(N)], capture_output=True, text=True)
        if res.returncode != 0:
            raise SystemExit(f"bench_core failed (results of the core and the plain loop differ?):\n{res.stdout}{res.stderr}")
        vals = {line.split()[0]: float(line.split()[1]) for line in res.stdout.splitlines()}
        return vals["core"], vals["plain"]


def scaling_case(n: int, N: int):
    m = max(1, n // 8)
    # the cost per sample does not depend on the data: smooth signals of the right sizes
    mdl = ModelStructure(n, m, n, np.zeros((n, n)), np.zeros((n, m)), "all", "all")
    d = design(mdl, Q=20.0, A_H=-10.0)
    spec = EngineSpec.from_design(d, gain_matrix(mdl, 1.0, 1.0), robust=False)
    t = np.arange(N) * 0.01
    u = np.column_stack([np.sin((1 + 0.3 * j) * t) for j in range(m)])
    x = np.column_stack([np.sin((0.7 + 0.1 * i) * t + i) for i in range(n)])
    return spec, type("Sim", (), {"t": t, "y": x, "u": u})()


def monte_carlo(runs: int, N: int) -> tuple[float, int]:
    spec = paper_spec(2)
    sim = paper_data(N, 2)
    rng = np.random.default_rng(0)
    recs = [Run(sim.t, sim.x + 0.1 * rng.standard_normal(sim.x.shape), sim.u) for _ in range(runs)]
    run_many(spec, recs[:4])  # warm up
    t0 = time.perf_counter()
    res = run_many(spec, recs)
    sec = time.perf_counter() - t0
    assert len(res) == runs and all(np.all(np.isfinite(r.theta)) for r in res)
    return sec, os.cpu_count() or 1


def stream_throughput(N: int, every: int, causal: bool = False, filtered: bool = False, chosen: bool = False, alarms: bool = False) -> float:
    """Samples per second of `adaptid stream` with CSV lines through a pipe (cat | adaptid stream);
    ``causal``: with the causal Butterworth prefilter (2 Hz, order 4) on y and u; ``filtered``:
    with --filtered (the Kalman filter of the current model); ``chosen``: a configuration with
    only [model] and [data], the observer chosen from the first 2000 samples; ``alarms``: with
    --alarms (the change test on the estimates). A record with 1 % noise for the last three."""
    sim = paper_data(N, 2, noise=0.01 if filtered or chosen or alarms else 0.0)
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "rec.csv"
        with open(data, "w") as f:
            f.write("t,u,x1,x2\n")
            np.savetxt(f, np.column_stack([sim.t, sim.u, sim.y]), delimiter=",", fmt="%.10g")
        cfg = Path(tmp) / "stream.toml"
        data_table = '[data]\ntime = "t"\ninputs = ["u"]\noutputs = ["x1", "x2"]\n'
        model = "[model]\nn = 2\nm = 1\nA = [[0.0, 0.0], [0.0, 0.0]]\nB = [[0.0], [0.0]]\n"
        cfg.write_text(model + data_table if chosen else (
            model + "sigma_A = 4.5\n[observer]\nA_H = -10.0\nQ = 20.0\ngamma_A = 40.0\ngamma_B = 1.0\n" + data_table
            + ('[prefilter]\nmethod = "causal-butterworth"\ncutoff_hz = 2.0\n' if causal else '[prefilter]\nmethod = "none"\n')
        ))
        cmd = f"cat {data} | {sys.executable} -m adaptid stream {cfg} --every {every}{' --filtered' if filtered else ''}{' --alarms' if alarms else ''} > /dev/null 2> {tmp}/err"
        t0 = time.perf_counter()
        subprocess.run(cmd, shell=True, check=True)
        sec = time.perf_counter() - t0
        assert f"{N} samples, 0 lines skipped" in (Path(tmp) / "err").read_text()
    return N / sec


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cc = shutil.which("cc") or "cc"
    try:
        ccv = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    except (OSError, IndexError):
        ccv = "unknown compiler"
    return (
        f"{cpu}, {os.cpu_count()} cores; {platform.system()} {platform.release()}; Python {platform.python_version()}, "
        f"NumPy {np.__version__}; {ccv}; adaptid {adaptid.__version__}"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", type=Path, help="write the results as Markdown to this file")
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a smoke test, not the documented figures)")
    args = ap.parse_args()
    N_c = 200_000 if args.quick else 1_000_000
    N_np = 2_000 if args.quick else 10_000
    lines = []

    def out(s: str = "") -> None:
        print(s)
        lines.append(s)

    out("## Per sample on the paper's examples (RK4, measurements and u linear between samples, u2 on)")
    out()
    out("| example | C core (binding) | NumPy reference | NumPy / C | C core alone | plain C loop | core / plain |")
    out("|---|---|---|---|---|---|---|")
    core_alone, plain = plain_c_loop(N_c)
    ratios = {}
    for name, p in (("full state (Sec. IV.1)", 2), ("partial state (Sec. IV.2)", 1)):
        spec = paper_spec(p)
        sim_c = paper_data(N_c, p, noise=0.1)
        ns_c, th_c = time_core(spec, sim_c)
        sim_np = paper_data(N_np, p, noise=0.1)
        ns_np, th_np = time_numpy(spec, sim_np)
        _, th_c_short = time_core(spec, sim_np, repeat=1)
        rel = np.abs(th_c_short - th_np).max() / np.abs(th_np).max()
        assert rel < 1e-12, f"{name}: C and NumPy differ by {rel:.2e}"
        ratios[p] = ns_np / ns_c
        if p == 2:
            rate_full = 1e9 / ns_c
        alone = f"{core_alone:.0f} ns" if p == 2 else "—"
        pl = f"{plain:.0f} ns" if p == 2 else "—"
        cp = f"{core_alone / plain:.2f}" if p == 2 else "—"
        out(f"| {name} | {ns_c:.0f} ns ({1e3 / ns_c:.1f} M samples/s) | {ns_np / 1e3:.1f} µs | {ns_np / ns_c:.0f}x | {alone} | {pl} | {cp} |")
    out()
    out(f"C and NumPy agree to {1e-12:.0e} relative on the same data (checked in this run). The C core alone and")
    out("the plain C loop (benchmarks/bench_core.c) run the full-state step with u2 off, the plain loop having none;")
    out("their ratio compares like with like.")
    out()
    out("## Time per sample against n (all states measured, every entry of A and B unknown, m = max(1, n/8))")
    out()
    out("| n | m | unknowns | C core per sample | per unknown | growth from the previous n | n² growth |")
    out("|---|---|---|---|---|---|---|")
    prev = None
    sizes = (2, 8, 32, 128)
    per = {}
    for n in sizes:
        N = {2: N_c, 8: N_c // 5, 32: N_c // 50, 128: max(N_c // 500, 400)}[n]
        spec, sim = scaling_case(n, N)
        ns, _ = time_core(spec, sim, repeat=7)
        per[n] = ns
        grow = f"{ns / per[prev]:.1f}x" if prev else "—"
        n2 = f"{(n / prev) ** 2:.0f}x" if prev else "—"
        q = n * n + n * max(1, n // 8)
        out(f"| {n} | {max(1, n // 8)} | {q} | {ns / 1e3:.3f} µs | {ns / q:.2f} ns | {grow} | {n2} |")
        prev = n
    out()
    out(f"From n = 32 to n = 128 the time grows {per[128] / per[32]:.1f}x; n² grows 16x, and so does the number of")
    out("unknowns (n² + nm): the work per sample is linear in the unknowns, so the growth sits at the n² line and")
    out("the side it falls on in one run depends on cache effects and timing noise (about 15x to 17x over repeated runs).")
    out()
    runs, N = (200, 10_000) if args.quick else (1000, 10_000)
    sec, cores = monte_carlo(runs, N)
    out("## Monte Carlo throughput (adaptid.run_many)")
    out()
    out(f"{runs} runs x {N} samples of the paper's full-state example on {cores} cores: {sec:.2f} s "
        f"({runs * N / sec / 1e6:.1f} M samples/s), the records simulated beforehand (the observer runs only; "
        "`adaptid montecarlo` also simulates every seed).")
    out()
    Ns = 200_000 if args.quick else 1_000_000
    out("## Streaming through a pipe (`cat rec.csv | adaptid stream CONFIG`)")
    out()
    out("Lines parsed and checked in blocks, each block through the C core; the time includes starting the tool.")
    out()
    out("| prefilter | estimates written | samples per second |")
    out("|---|---|---|")
    stream = {}
    for every in (1, 100):
        stream[every] = stream_throughput(Ns, every)
        out(f"| none | every {every} sample{'s' if every > 1 else ''} | {stream[every] / 1e3:.0f} k |")
    filtered = stream_throughput(Ns, 1, filtered=True)
    out(f"| none, with `--filtered` (the Kalman filter's states too) | every sample | {filtered / 1e3:.0f} k |")
    chosen = stream_throughput(Ns, 1, chosen=True)
    out(f"| chosen from the first 2,000 samples (only [model] and [data]; causal Butterworth, run block by block) | every sample | {chosen / 1e3:.0f} k |")
    alarmed = stream_throughput(Ns, 1, chosen=True, alarms=True)
    out(f"| chosen from the first 2,000 samples, with `--alarms` (the change test on the estimates) | every sample | {alarmed / 1e3:.0f} k |")
    causal = stream_throughput(Ns, 1, causal=True)
    out(f"| causal Butterworth (order 4, on y and u; filtered block by block in the C recursion) | every sample | {causal / 1e3:.0f} k |")
    out()
    out("## One default fit, stage by stage (in-process)")
    out()
    import fleet  # benchmarks/fleet.py: the same measurement, with the fleet's throughput

    with tempfile.TemporaryDirectory() as tmp:
        fcfg, fseg = fleet.flight_segment(Path(tmp) / "flight")
        bcfg, (brec,) = fleet.write_records(Path(tmp) / "bias", "bias", 1)
        reps = 5 if args.quick else 20
        order = ["read", "plan", "passes", "refinement", "fit", "verdict", "row", "row total", "folder"]
        out(f"Warm (the modules loaded, one fit before), one BLAS thread, median of {reps}. `fit` = read + plan (checks, choices "
            "from the data, prefilter, design) + passes + output-error refinement: `adaptid.fit(config, path)`; a fleet's row adds "
            "the verdict and the fit % of the returned model; `folder`: the fit folder without figures. `python benchmarks/fleet.py` "
            "measures the same with the fleet's recordings per second ([fleet.md](fleet.md)).")
        out()
        out("| record | " + " | ".join(order) + " |")
        out("|---|" + "---:|" * len(order))
        stages = {}
        for name, c, rec in (("flight-test segment, 1,250 samples, bias", fcfg, fseg), ("trim_bias.toml, 1,251 samples, bias", bcfg, brec)):
            stages[name] = fleet.breakdown(c, rec, reps)
            out(f"| {name} | " + " | ".join(f"{1e3 * stages[name].get(k, 0.0):.1f} ms" for k in order) + " |")
        cold = fleet.cold_start(fcfg, fseg)
        out()
        out(f"A new interpreter (a worker's start, one `adaptid fit`): `import adaptid` {1e3 * cold['import']:.0f} ms, its first fit "
            f"{1e3 * cold['first fit']:.0f} ms (the modules of the pipeline load on first use); `adaptid fit --no-plots` of the flight-test "
            f"segment {cold['cli']:.2f} s of wall time, the interpreter's start included.")
        out()
    fit_ms = 1e3 * max(v["fit"] for v in stages.values())
    out(f"Machine: {machine()}.")
    out()
    targets = [
        (">= 300x the NumPy reference (full state)", f"{ratios[2]:.0f}x", ratios[2] >= 300),
        (">= 300x the NumPy reference (partial state)", f"{ratios[1]:.0f}x", ratios[1] >= 300),
        (">= 10 M samples/s single-threaded, full state", f"{rate_full / 1e6:.1f} M/s", rate_full >= 10e6),
        ("growth no faster than n² from n = 32 to 128 (16x)", f"{per[128] / per[32]:.1f}x", per[128] / per[32] <= 16.0),
        ("1,000 x 10,000 Monte Carlo in <= 2 s on 2 cores", f"{sec:.2f} s on {cores} cores", sec <= 2.0),
        (">= 200,000 samples/s through a pipe, every estimate written", f"{stream[1] / 1e3:.0f} k/s", stream[1] >= 200e3),
        (">= 200,000 samples/s through a pipe with --filtered, every estimate written", f"{filtered / 1e3:.0f} k/s", filtered >= 200e3),
        (">= 200,000 samples/s through a pipe, the observer chosen from the stream", f"{chosen / 1e3:.0f} k/s", chosen >= 200e3),
        (">= 200,000 samples/s through a pipe, the observer chosen and the alarms on", f"{alarmed / 1e3:.0f} k/s", alarmed >= 200e3),
        ("<= 50 ms for one default fit of a 1,250-sample 2-state record with bias, in-process, one core", f"{fit_ms:.0f} ms", fit_ms <= 50.0),
    ]
    out("## Targets")
    out()
    out("| target | measured | |")
    out("|---|---|---|")
    for what, got, ok in targets:
        out(f"| {what} | {got} | {'met' if ok else 'NOT MET'} |")
    if args.write:
        header = [
            "# Performance",
            "",
            "Measured by `make bench` (`python benchmarks/run.py --write docs/performance.md`), which rewrites this",
            "file. Every figure below comes from one run on the machine named at the end; ratios are measured side",
            "by side in that run. The C core alone and the plain C loop are compiled with `cc -O3` from",
            "`benchmarks/bench_core.c`; the C core behind the binding is the package build (CMake Release, -O3).",
            "",
        ]
        args.write.write_text("\n".join(header + lines) + "\n")
        print(f"wrote {args.write}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
