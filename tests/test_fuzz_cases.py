"""Inputs found by fuzzing that gave a traceback or were accepted silently, and a small
seeded fuzzer of configuration values.

Bad input must end in one line ``adaptid: error: ...`` naming the problem (exit status 2),
never in a traceback; a value that is legal, however extreme, must give a clean run (or a
clean refusal with its reason). Every run here uses a 4 s record at 50 Hz.
"""

from __future__ import annotations

import copy
import math
import os
import signal
import time
import traceback
from pathlib import Path

import numpy as np
import pytest
from conftest import full_state_config, paper_simulation, partial_state_config
from test_cli import assert_one_line_error, run_main, write_config

import adaptid
from adaptid.apps.cli import main

# ---------------------------------------------------------------------------
# a short record and the configurations that fit it


@pytest.fixture(scope="module")
def rec_csv(tmp_path_factory) -> Path:
    """4 s of the paper's system at 50 Hz, a little noise: t, u, x1, x2."""
    sim = paper_simulation(duration=4.0, noise=0.01)
    path = tmp_path_factory.mktemp("fuzz") / "rec.csv"
    rows = "".join(f"{t:.17g},{u:.17g},{a:.17g},{b:.17g}\n" for t, u, a, b in zip(sim.t, sim.u[:, 0], sim.y[:, 0], sim.y[:, 1]))
    path.write_text("t,u,x1,x2\n" + rows, encoding="utf-8")
    return path


def base_config() -> dict:
    """The paper's full-state example without the refinement: quick on 4 s."""
    d = full_state_config()
    d["refine"] = {"output_error": False}
    return d


def run_fit(tmp_path, capsys, cfg: dict, data: Path, method: str | None = None):
    path = write_config(tmp_path / "c.toml", cfg)
    argv = ["fit", path, "--data", data, "--out", tmp_path / "out", "--no-plots"]
    if method is not None:
        argv += ["--method", method]
    return run_main(argv, capsys)


def with_(d: dict, dotted: str, value) -> dict:
    d = copy.deepcopy(d)
    *head, last = dotted.split(".")
    t = d
    for k in head:
        t = t.setdefault(k, {})
    t[last] = value
    return d


def assert_error(code: int, out: str, err: str, *fragments: str) -> None:
    assert code == 2, (code, out, err)
    assert_one_line_error(err, *fragments)


# ---------------------------------------------------------------------------
# the cases


# the same column by name and by index: x1 is column 2 of t,u,x1,x2
@pytest.mark.parametrize("data", [
    {"outputs": ["x1", 2]},
    {"time": 0, "inputs": ["t"]},
    {"inputs": [3]},  # column 3 is x2, also an output
])
def test_same_column_by_name_and_index(tmp_path, capsys, rec_csv, data):
    cfg = base_config()
    cfg["data"].update(data)
    code, out, err = run_fit(tmp_path, capsys, cfg, rec_csv)
    assert_error(code, out, err, "rec.csv", "more than once", "by name and by index")


def test_same_column_by_name_and_index_in_a_table():
    cfg = adaptid.parse_config(with_(base_config(), "data.outputs", ["x1", 2]))
    sim = paper_simulation(duration=1.0)
    table = {"t": sim.t, "u": sim.u[:, 0], "x1": sim.y[:, 0], "x2": sim.y[:, 1]}
    with pytest.raises(adaptid.DataError, match="more than once"):
        adaptid.from_table(table, cfg.data)


@pytest.mark.parametrize("prefilter, fragments", [
    ({"method": "butterworth", "cutoff_hz": 1e-12}, ("prefilter.cutoff_hz", "[1e-9, 1e9] Hz", "1e-12")),
    ({"method": "causal-butterworth", "cutoff_hz": 1e100}, ("prefilter.cutoff_hz", "[1e-9, 1e9] Hz", "1e+100")),
    ({"method": "causal-butterworth", "cutoff_hz": 1e-12}, ("prefilter.cutoff_hz", "1e-12")),
    # legal, but below what a 4 s record resolves: the filter would leave only its mean
    ({"method": "butterworth", "cutoff_hz": 1e-6, "trim": 0.0}, ("prefilter.cutoff_hz = 1e-06 Hz", "1 / the record's length")),
    ({"method": "causal-butterworth", "cutoff_hz": 1e-6}, ("prefilter.cutoff_hz = 1e-06 Hz", "1 / the record's length")),
    ({"method": "butterworth", "cutoff_hz": 1e-6}, ("prefilter.cutoff_hz = 1e-06 Hz", "1 / the record's length")),
])
def test_prefilter_cutoff_extremes(tmp_path, capsys, rec_csv, prefilter, fragments):
    code, out, err = run_fit(tmp_path, capsys, with_(base_config(), "prefilter", prefilter), rec_csv)
    assert_error(code, out, err, *fragments)


def test_causal_cutoff_above_nyquist_is_refused_by_the_fit(tmp_path, capsys, rec_csv):
    cfg = with_(base_config(), "prefilter", {"method": "causal-butterworth", "cutoff_hz": 1e6})
    code, out, err = run_fit(tmp_path, capsys, cfg, rec_csv)
    assert_error(code, out, err, "prefilter.cutoff_hz = 1e+06 Hz", "Nyquist frequency 25 Hz")


# An initial value of 1e10 is legal. The UKF centres its prior on it and diverges (a
# traceback with A of 1e10 too): it now says so, with the cause.
@pytest.mark.parametrize("A", [None, [[1e10, 0.0], [0.0, 0.0]]], ids=["B", "A-and-B"])
def test_initial_B_of_1e10_ukf(tmp_path, capsys, rec_csv, A):
    cfg = with_(base_config(), "model.B", [[1e10], [0.0]])
    if A is not None:
        cfg["model"]["A"] = A
    code, out, err = run_fit(tmp_path, capsys, cfg, rec_csv, "ukf")
    assert_error(code, out, err, "the UKF diverged", "initial values in [model] A and B", "1e+10")


# ... while the observer and the regressions start from it and fit: a clean run (these ran
# cleanly before too; they hold the choice to accept such a start)
@pytest.mark.parametrize("A", [None, [[1e10, 0.0], [0.0, 0.0]]], ids=["B", "A-and-B"])
@pytest.mark.parametrize("method", ["adaptive", "ls", "rls"])
def test_initial_B_of_1e10_fits(tmp_path, capsys, rec_csv, method, A):
    cfg = with_(base_config(), "model.B", [[1e10], [0.0]])
    if A is not None:
        cfg["model"]["A"] = A
    code, out, err = run_fit(tmp_path, capsys, cfg, rec_csv, method)
    assert "Traceback" not in err
    assert code == 0, err
    assert (tmp_path / "out" / "estimates.json").exists()


@pytest.mark.parametrize("table, value, method, fragments", [
    ("ls.order", -1, "ls", ("ls.order must be in [1, 10], got -1",)),
    ("ls.order", 0, "ls", ("ls.order must be in [1, 10], got 0",)),
    ("ls.order", 2.5, "ls", ("ls.order must be an integer, got 2.5",)),
    ("ls.window", 10, "ls", ("ls.window must be an odd integer >= 3", "got 10")),
    ("ls.window", 3, "ls", ("ls.window must be more than ls.order (3)", "got 3")),
    ("ukf.alpha", 1e-12, "ukf", ("ukf.alpha must be in [1e-4, 1], got 1e-12",)),
    ("ukf.parameter_noise", 1e9, "ukf", ("ukf.parameter_noise must be in [0, 1], got 1e+09",)),
    ("ukf.measurement_noise", -1, "ukf", ("ukf.measurement_noise must be > 0", "got -1")),
    ("ukf.measurement_noise", 0, "ukf", ("ukf.measurement_noise must be > 0", "got 0")),
    ("ukf.state_noise", -0.5, "ukf", ("ukf.state_noise must be in [0, 1], got -0.5",)),
    ("ukf.beta", -5, "ukf", ("ukf.beta must be in [0, 10], got -5",)),
    ("ukf.kappa", -7, "ukf", ("ukf.kappa must be in [-5, 100]", "got -7")),
    ("rls.forgetting", 1e-3, "rls", ("rls.forgetting must be in [0.9, 1], got 0.001",)),
    ("rls.damping", 0, "rls", ("rls.damping must be in [0.1, 10], got 0",)),
    ("rls.filter_hz", 1e100, "rls", ("rls.filter_hz must be in [1e-9, 1e9] Hz", "got 1e+100")),
])
def test_baseline_options_out_of_range(tmp_path, capsys, rec_csv, table, value, method, fragments):
    cfg = with_(base_config(), table, value)
    with pytest.raises(adaptid.ConfigError) as e:  # refused when the configuration is parsed
        adaptid.parse_config(cfg)
    for f in fragments:
        assert f in str(e.value)
    code, out, err = run_fit(tmp_path, capsys, cfg, rec_csv, method)
    assert_error(code, out, err, *fragments)


def test_rls_filter_below_the_record_is_refused(tmp_path, capsys, rec_csv):
    cfg = with_(base_config(), "rls.filter_hz", 1e-6)
    code, out, err = run_fit(tmp_path, capsys, cfg, rec_csv, "rls")
    assert_error(code, out, err, "rls.filter_hz = 1e-06 Hz", "1 / the record's length")


def test_baseline_options_in_python_are_checked():
    from adaptid.identify.baselines import LSOptions, UKFOptions

    with pytest.raises(adaptid.ConfigError, match=r"ukf\.alpha must be in \[1e-4, 1\], got 1e-12"):
        UKFOptions(alpha=1e-12)
    with pytest.raises(adaptid.ConfigError, match=r"ls\.order must be in \[1, 10\], got -1"):
        LSOptions(order=-1)


@pytest.mark.parametrize("column", ["u", "x1", "t"])
def test_parquet_uint64_max(tmp_path, capsys, column):
    """2**64 - 1 in a uint64 column is read as the nearest double, as the CSV reader reads
    18446744073709551615; the run then ends cleanly (a time that decreases is refused)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    sim = paper_simulation(duration=4.0, noise=0.01)
    cols = {"t": sim.t, "u": sim.u[:, 0], "x1": sim.y[:, 0], "x2": sim.y[:, 1]}
    arr = {k: pa.array(v) for k, v in cols.items()}
    vals = np.arange(len(sim.t), dtype=np.uint64)
    vals[5] = np.uint64(2**64 - 1)
    arr[column] = pa.array(vals, type=pa.uint64())
    path = tmp_path / "rec.parquet"
    pq.write_table(pa.table(arr), path)
    code, out, err = run_fit(tmp_path, capsys, base_config(), path)
    assert "Traceback" not in err
    assert code in (0, 2, 3), err
    if column == "t":
        assert_error(code, out, err, "data row 7, column 't': time decreases")
    cfg = adaptid.parse_config(base_config())
    rec = adaptid.read_recording(path, cfg.data) if column != "t" else None
    if rec is not None:
        got = rec.u[5, 0] if column == "u" else rec.y[5, 0]
        assert got == float(2**64 - 1)


# found by the fuzzer below
@pytest.mark.parametrize("dotted, value, fragments", [
    ("data.segments", [[[0.0, 2.0], [2.0, 4.0]]], ("data.segments[0] must be a [start, end] pair of times",)),
    ("data.segments", [[[[0.0, 2.0]], [2.0, 0.0]]], ("data.segments[0] must be a [start, end] pair of times",)),
    ("data.validation", [[1.0], 2.0], ("data.validation must be a [start, end] pair of times",)),
    ("observer.Q", 1e-308, ("observer.Q contains 1e-308, below 1e-150",)),
])
def test_found_by_random_configs(tmp_path, capsys, rec_csv, dotted, value, fragments):
    code, out, err = run_fit(tmp_path, capsys, with_(base_config(), dotted, value), rec_csv)
    assert_error(code, out, err, *fragments)


HUGE = "x" * 100_000


@pytest.mark.parametrize("dotted, value", [
    ("observer.integrator", HUGE),
    ("ukf.alpha", HUGE),
    ("model.A", [[HUGE, 0.0], [0.0, 0.0]]),
    ("data.time", [HUGE] * 3),
    ("data.validation", [HUGE, 1.0]),
    ("prefilter.method", HUGE),
    (HUGE, 1.0),  # an unknown key
    ("observer." + HUGE, 1.0),
    ("data.scale." + HUGE, 2.0),
    ("data.outputs", [HUGE, "x2"]),  # a missing column
    ("data.segments", {"r.csv": [[HUGE, 1.0]]}),
])
def test_messages_do_not_echo_huge_values(tmp_path, capsys, rec_csv, dotted, value):
    code, out, err = run_fit(tmp_path, capsys, with_(base_config(), dotted, value), rec_csv)
    assert_error(code, out, err)
    assert len(err) < 400, err[:1000]
    assert "…" in err


def test_csv_cell_is_not_echoed_whole(tmp_path, capsys):
    path = tmp_path / "rec.csv"
    path.write_text("t,u,x1,x2\n0,0,1,5\n0.02," + "7" * 5000 + "x,1,5\n0.04,0,1,5\n", encoding="utf-8")
    code, out, err = run_fit(tmp_path, capsys, base_config(), path)
    assert_error(code, out, err, "line 3, column 'u': not a number")
    assert len(err) < 400 and "…" in err


# ---------------------------------------------------------------------------
# a small fuzzer of configuration values

FUZZ_SECONDS = float(os.environ.get("ADAPTID_FUZZ_SECONDS", "20"))  # longer runs to explore: set it
FUZZ_SEED = int(os.environ.get("ADAPTID_FUZZ_SEED", "20240531"))
RUN_SECONDS = 6.0  # a run longer than this is stopped and counted as slow, not as a failure


class _Slow(BaseException):
    pass


def _bases() -> list[tuple[dict, str | None]]:
    full = base_config()
    full["prefilter"] = {"method": "butterworth", "cutoff_hz": 5.0, "order": 4, "trim": 0.2}
    full["averaging"] = {"fraction": 0.5}
    full["passes"] = {"count": 2, "tolerance": 1e-3, "gain_factor": 0.25, "select": "output-error"}
    full["refine"] = {"output_error": False, "hold": "auto", "iterations": 3, "seconds": 5.0}
    full["observer"].update({"integrator": "rk4", "input_hold": "linear", "regressor_gain": "none"})
    partial = partial_state_config()
    partial["refine"] = {"output_error": False}
    defaults = {k: copy.deepcopy(full_state_config()[k]) for k in ("model", "data")}
    defaults["refine"] = {"output_error": True, "iterations": 2, "seconds": 2.0}
    defaults["data"]["segments"] = [[0.0, 2.0], [2.0, 4.0]]
    ls = base_config() | {"ls": {"window": 11, "order": 3}}
    rls = base_config() | {"rls": {"forgetting": 0.999, "filter_hz": 3.0, "damping": 0.9}}
    ukf = base_config() | {"ukf": {"measurement_noise": 0.01, "parameter_noise": 1e-6, "state_noise": 1e-3, "alpha": 1.0, "beta": 2.0, "kappa": 0.0}}
    return [(full, None), (partial, None), (defaults, None), (ls, "ls"), (rls, "rls"), (ukf, "ukf")]


def _leaves(d, path=()):
    """Paths to every value of a nested config (dict keys, list indices), lists included."""
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(d, list):
        yield path
        for i, v in enumerate(d):
            yield from _leaves(v, path + (i,))
    else:
        yield path


def _mutant(rng: np.random.Generator, value):
    numbers = [0, -1, 1, 0.0, -0.0, 1e308, -1e308, 1e-308, 5e-324, 1e-12, 1e12, 1e150, 2**63 - 1, -(2**63),
               math.nan, math.inf, -math.inf, 0.5, 3, 7, 1e5]
    others = ["nan", "inf", "-1", "", "x", "auto", "none", "all", "x" * 300, True, False, [], [1.0], [[1.0]], {"a": 1}]
    if isinstance(value, list):
        choices = [value[:-1], value + value[-1:], [], [value], value * 3, value[0] if value else 0]
        choices += [rng.choice(numbers)] if rng.random() < 0.3 else []
        return choices[rng.integers(len(choices))]
    if isinstance(value, (int, float)) and not isinstance(value, bool) and rng.random() < 0.7:
        if rng.random() < 0.3:
            return float(value) * float(rng.choice([-1.0, 1e-9, 1e9, 1e100, 1e-100]))
        v = numbers[rng.integers(len(numbers))]
        return v
    pool = numbers + others
    return pool[rng.integers(len(pool))]


def test_config_fuzzer(tmp_path, rec_csv, capsys):
    rng = np.random.default_rng(FUZZ_SEED)
    bases = _bases()
    for base, method in bases:  # every base runs cleanly
        adaptid.parse_config(base)
    failures: list[str] = []
    runs = slow = 0
    codes: dict[int, int] = {}

    def on_alarm(signum, frame):
        raise _Slow

    old = signal.signal(signal.SIGALRM, on_alarm)
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < FUZZ_SECONDS and runs < 400 * max(1.0, FUZZ_SECONDS / 20):
            base, method = bases[rng.integers(len(bases))]
            if rng.random() < 0.15:  # a baseline over any configuration
                method = [None, "ls", "rls", "ukf"][rng.integers(4)]
            cfg = copy.deepcopy(base)
            leaves = list(_leaves(cfg))
            for _ in range(int(rng.integers(1, 4))):
                path = leaves[rng.integers(len(leaves))]
                current, parent = cfg, None
                for k in path:
                    ok = (isinstance(current, dict) and k in current) or (isinstance(current, list) and isinstance(k, int) and k < len(current))
                    if not ok:
                        break  # a mutation before made this path go away
                    parent, current = current, current[k]
                else:
                    parent[path[-1]] = _mutant(rng, current)
            try:
                path = write_config(tmp_path / f"fuzz{runs}.toml", cfg)
            except TypeError:
                continue  # something the little TOML writer cannot write
            out_dir = tmp_path / f"out{runs}"
            argv = ["fit", str(path), "--data", str(rec_csv), "--out", str(out_dir), "--no-plots"]
            if method is not None:
                argv += ["--method", method]
            runs += 1
            signal.setitimer(signal.ITIMER_REAL, RUN_SECONDS)
            try:
                code = main(argv)
            except SystemExit as e:  # argparse
                code = e.code
            except _Slow:
                slow += 1
                capsys.readouterr()
                continue
            except BaseException as e:  # noqa: BLE001 - a traceback: what this test looks for
                signal.setitimer(signal.ITIMER_REAL, 0)
                tb = traceback.format_exc(limit=-4)
                failures.append(f"{path.read_text(encoding='utf-8')[:3000]}\n--> {type(e).__name__}: {str(e)[:300]}\n{tb}")
                capsys.readouterr()
                continue
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
            _, err = capsys.readouterr()
            codes[code] = codes.get(code, 0) + 1
            if code not in (0, 2, 3, 4) or "Traceback" in err:
                failures.append(f"{path.read_text(encoding='utf-8')[:3000]}\n--> exit {code}\n{err[-2000:]}")
            elif code == 2:
                lines = [ln for ln in err.splitlines() if ln.startswith("adaptid: error: ")]
                if len(lines) != 1 or len(lines[0]) > 600:
                    failures.append(f"{path.read_text(encoding='utf-8')[:3000]}\n--> exit 2 without one short error line\n{err[-2000:]}")
    finally:
        signal.signal(signal.SIGALRM, old)
    print(f"fuzzer: {runs} runs, exit codes {codes}, {slow} slow, {len(failures)} failures")
    assert runs >= 10, f"only {runs} runs in {FUZZ_SECONDS} s"
    assert not failures, f"{len(failures)} of {runs} runs failed (exit codes {codes}, {slow} slow):\n\n" + "\n\n".join(failures[:3])


def test_endless_and_oversized_files_are_refused_at_their_limit(tmp_path, capsys, monkeypatch):
    """`adaptid design /dev/zero` and a data file beyond the limit: one line, not the OOM killer."""
    code, out, err = run_main(["design", "/dev/zero"], capsys)
    assert code == 2
    assert_one_line_error(err, "/dev/zero", "larger than the 16 MiB read for a configuration file", "ADAPTID_MAX_READ_MB")
    monkeypatch.setenv("ADAPTID_MAX_READ_MB", "1")
    from adaptid.inputs.readers import read_recording
    from adaptid.inputs.config import DataSpec
    from adaptid.errors import DataError

    big = tmp_path / "big.csv"
    big.write_text("t,u,x1,x2\n" + "0,0,0,0\n" * 200_000)
    with pytest.raises(DataError, match="big.csv: larger than the 1 MiB read for a data file"):
        read_recording(big, DataSpec("t", ("u",), ("x1", "x2")))


# ---------------------------------------------------------------------------
# a small fuzzer of files: data (CSV, Parquet, .mat), state files, estimates.json

FILE_FUZZ_SECONDS = float(os.environ.get("ADAPTID_FUZZ_SECONDS", "20"))


def _mutate_bytes(rng: np.random.Generator, raw: bytes) -> bytes:
    b = bytearray(raw)
    for _ in range(int(rng.integers(1, 6))):
        kind = rng.integers(5)
        if not b:
            b += b"0"
        k = int(rng.integers(len(b)))
        if kind == 0:
            b[k] = int(rng.integers(256))  # a byte changed
        elif kind == 1:
            del b[k : k + int(rng.integers(1, 64))]  # bytes cut
        elif kind == 2:
            b[k:k] = bytes(rng.choice(list(b",.\n-e+x9_\"'# \x00\xff"), int(rng.integers(1, 16))))  # bytes put in
        elif kind == 3:
            b = b[: int(rng.integers(len(b) + 1))]  # truncated
        else:
            j = int(rng.integers(len(b)))
            b[k:k] = b[j : j + int(rng.integers(1, 200))]  # a piece repeated
    return bytes(b)


def _mutate_json(rng: np.random.Generator, doc):
    """A value deep in a JSON document replaced by a wrong one."""
    wrong = [None, True, "x", -1, 0, 1e308, float("nan"), [], {}, [[1, 2], [3]], "1e400", 2**70]
    if isinstance(doc, dict) and doc:
        k = list(doc)[int(rng.integers(len(doc)))]
        doc[k] = _mutate_json(rng, doc[k]) if rng.random() < 0.6 else wrong[int(rng.integers(len(wrong)))]
        return doc
    if isinstance(doc, list) and doc:
        i = int(rng.integers(len(doc)))
        doc[i] = _mutate_json(rng, doc[i]) if rng.random() < 0.6 else wrong[int(rng.integers(len(wrong)))]
        return doc
    return wrong[int(rng.integers(len(wrong)))]


def test_file_fuzzer(tmp_path, capsys):
    """Mutated recordings (CSV, Parquet, .mat), state files and estimates.json through fit,
    validate and stream: every run ends with exit 0, 2, 3 or 4 and no traceback."""
    import io
    import json
    import sys

    import scipy.io

    rng = np.random.default_rng(FUZZ_SEED + 1)
    sim = paper_simulation(duration=4.0, noise=0.05, seed=3)
    cols = np.column_stack([sim.t, sim.u, sim.y])
    cfg_d = full_state_config()
    cfg_d["refine"] = {"output_error": False}
    cfg = write_config(tmp_path / "c.toml", cfg_d)
    stream_d = full_state_config(robust=True)
    stream_d.pop("prefilter", None)
    scfg = write_config(tmp_path / "s.toml", stream_d)
    csv = tmp_path / "r.csv"
    csv.write_text("t,u,x1,x2\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in cols) + "\n")
    import pyarrow as pa
    import pyarrow.parquet as pq

    pqf = tmp_path / "r.parquet"
    pq.write_table(pa.table({"t": cols[:, 0], "u": cols[:, 1], "x1": cols[:, 2], "x2": cols[:, 3]}), pqf)
    matf = tmp_path / "r.mat"
    scipy.io.savemat(matf, {"t": cols[:, 0], "u": cols[:, 1], "x1": cols[:, 2], "x2": cols[:, 3]})
    assert main(["fit", str(cfg), "--data", str(csv), "--out", str(tmp_path / "fit"), "--no-plots"]) == 0
    state = tmp_path / "state.json"
    old_stdin = sys.stdin
    try:
        sys.stdin = io.TextIOWrapper(io.BytesIO(csv.read_bytes()))
        assert main(["stream", str(scfg), "--save", str(state)]) == 0
    finally:
        sys.stdin = old_stdin
    capsys.readouterr()
    originals = {"csv": csv.read_bytes(), "parquet": pqf.read_bytes(), "mat": matf.read_bytes(),
                 "state": state.read_bytes(), "estimates": (tmp_path / "fit" / "estimates.json").read_bytes()}
    failures, runs, codes = [], 0, {}
    t0 = time.monotonic()
    while time.monotonic() - t0 < FILE_FUZZ_SECONDS and runs < 2000 * max(1.0, FILE_FUZZ_SECONDS / 20):
        kind = list(originals)[int(rng.integers(len(originals)))]
        raw = originals[kind]
        if kind in ("state", "estimates") and rng.random() < 0.7:
            bad = json.dumps(_mutate_json(rng, json.loads(raw)), allow_nan=True).encode()
        else:
            bad = _mutate_bytes(rng, raw)
        f = tmp_path / f"m{runs}.{ {'csv': 'csv', 'parquet': 'parquet', 'mat': 'mat', 'state': 'json', 'estimates': 'json'}[kind] }"
        f.write_bytes(bad)
        stdin = None
        if kind in ("csv", "parquet", "mat"):
            argv = ["fit", str(cfg), "--data", str(f), "--out", str(tmp_path / f"o{runs}"), "--no-plots"]
        elif kind == "state":
            argv = ["stream", str(scfg), "--resume", str(f)]
            stdin = io.TextIOWrapper(io.BytesIO(originals["csv"]))
        else:
            argv = ["validate", str(cfg), "--estimates", str(f), "--data", str(csv)]
        runs += 1
        old_stdin = sys.stdin
        try:
            if stdin is not None:
                sys.stdin = stdin
            code = main(argv)
        except SystemExit as e:
            code = e.code
        except BaseException as e:  # noqa: BLE001 - a traceback: what this test looks for
            failures.append(f"{kind} {f}: {type(e).__name__}: {str(e)[:300]}\n{traceback.format_exc(limit=-4)}")
            capsys.readouterr()
            continue
        finally:
            sys.stdin = old_stdin
        _, err = capsys.readouterr()
        codes[code] = codes.get(code, 0) + 1
        if code not in (0, 2, 3, 4) or "Traceback" in err:
            failures.append(f"{kind} {f}: exit {code}\n{err[-1500:]}")
    print(f"file fuzzer: {runs} runs, exit codes {codes}, {len(failures)} failures")
    assert runs >= 10
    assert not failures, f"{len(failures)} of {runs} runs failed:\n\n" + "\n\n".join(failures[:3])
