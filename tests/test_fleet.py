"""adaptid fleet: one row per recording, the same estimates as adaptid fit file by file, broken
recordings in their rows, resuming by content hash, and the engines (serial, local processes,
Dask) giving the same table; on a real Dask scheduler with two worker processes, a worker
killed mid-run loses no recording and duplicates none, and a fleet interrupted with Ctrl-C
and resumed gives the table of an uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import adaptid
from adaptid.apps.cli import main
from adaptid.apps.fleet import JOURNAL_SUFFIX, read_rows

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "examples" / "trim_bias.toml"  # the paper's system with a trim bias: 8 unknowns
BIN = Path(sys.executable).parent
pd = pytest.importorskip("pandas")


def write_recordings(folder: Path, count: int, duration: float = 25.0, first_seed: int = 0) -> list[Path]:
    """``count`` simulated recordings of CONFIG's [truth] (2 % noise), one CSV each."""
    import tomllib

    from adaptid.inputs.recording import write_csv
    from adaptid.simulation.truth import run_simulation

    d = tomllib.loads(CONFIG.read_text())
    d["simulation"].update(duration=duration, measurement_noise=0.02)
    cfg = adaptid.parse_config(d)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(first_seed, first_seed + count):
        sim = run_simulation(cfg.simulation, cfg.truth_A, cfg.truth_B, 2, seed=k, bias=True)
        p = folder / f"rec{k:03d}.csv"
        write_csv(p, ["t", "u", "x1", "x2"], [sim.t[:, None], sim.u[:, :1], sim.y])
        paths.append(p)
    return paths


def broken_recordings(folder: Path) -> dict[str, str]:
    """Files that cannot be fitted, and a word of the error each must give."""
    (folder / "b_missing_column.csv").write_text("t,u,x1\n0,1,2\n0.02,1,2\n")
    (folder / "b_empty.csv").write_text("")
    (folder / "b_text.csv").write_text("t,u,x1,x2\n0,1,2,abc\n0.02,1,2,3\n")
    return {"b_missing_column.csv": "missing column", "b_empty.csv": "", "b_text.csv": "abc"}


def table(path: Path):
    return pd.read_parquet(path).drop(columns=["seconds"])


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """A folder of 4 good and 3 broken recordings and its table, fitted in this process."""
    d = tmp_path_factory.mktemp("fleet")
    good = write_recordings(d / "recs", 4)
    broken = broken_recordings(d / "recs")
    out = d / "results.parquet"
    assert main([ "fleet", str(CONFIG), "--data", str(d / "recs" / "*.csv"), "--out", str(out), "--engine", "serial"]) == 0
    return d, good, broken, out


def test_a_row_per_recording_with_the_estimates_of_adaptid_fit(fleet):
    d, good, broken, out = fleet
    df = table(out)
    assert len(df) == len(good) + len(broken)
    assert list(df.file) == sorted(str(p) for p in (d / "recs").glob("*.csv"))  # the files' order
    cfg = adaptid.load_config(CONFIG)
    names = cfg.model.column_names()
    for p in good:
        row = df[df.file == str(p)].iloc[0]
        assert row.status == "ok" and row.verdict in ("good", "questionable", "failed") and row.samples == 1251
        fr = adaptid.fit(cfg, p)
        theta = cfg.model.theta_of(fr.A_est, fr.B_est)
        np.testing.assert_array_equal(row[names].to_numpy(dtype=float), theta)  # the same code, the same numbers
        np.testing.assert_array_equal(row[[f"{n}_se" for n in names]].to_numpy(dtype=float), fr.std_errors)
        assert row.verdict == fr.verdict.level
        assert row.fit_on == "estimation" and 80 < row.fit_x1 <= 100 and 80 < row.fit_x2 <= 100
    for name, word in broken.items():
        row = df[df.file == str(d / "recs" / name)].iloc[0]
        assert row.status == "error" and row.error and word in row.error, row.error
        assert np.isnan(row[names].to_numpy(dtype=float)).all() and row.verdict == ""
    assert not Path(str(out) + JOURNAL_SUFFIX).exists()  # the journal goes once the table is written


def test_the_cli_prints_a_summary_and_lists_the_broken(fleet, tmp_path, capsys):
    d, good, broken, _ = fleet
    missing = tmp_path / "not_there.csv"
    out = tmp_path / "t.csv"
    assert main(["fleet", str(CONFIG), "--data", str(good[0]), str(missing), "--out", str(out), "--engine", "serial"]) == 0
    text = capsys.readouterr().out
    assert "2 recordings" in text and "1 error, 1 ok" in text and "not_there.csv: cannot read" in text
    rows = read_rows(out)  # a CSV table reads back
    assert [r["status"] for r in rows] == ["ok", "error"]


def test_rerun_skips_what_is_done_and_refits_what_changed(tmp_path, capsys):
    paths = write_recordings(tmp_path / "r", 3)
    out = tmp_path / "res.parquet"
    args = ["fleet", str(CONFIG), "--data", str(tmp_path / "r" / "*.csv"), "--out", str(out), "--engine", "serial"]
    assert main(args) == 0
    first = table(out)
    capsys.readouterr()
    assert main(args) == 0
    assert "nothing to fit" in capsys.readouterr().out and table(out).equals(first)
    # a changed file: that one is fitted again, the others kept
    data = paths[1].read_text().splitlines()
    data[5] = data[5].rsplit(",", 1)[0] + ",0.5"
    paths[1].write_text("\n".join(data) + "\n")
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "1 fitted" in text and "2 already done" in text
    again = table(out)
    assert (again.key != first.key).tolist() == [False, True, False]
    # a changed configuration file (any byte of it): every file again
    cfg2 = tmp_path / "c.toml"
    cfg2.write_text(CONFIG.read_text() + "\n# the same model, another campaign\n")
    assert main(["fleet", str(cfg2)] + args[2:]) == 0
    assert "3 fitted" in capsys.readouterr().out


def test_engines_give_the_same_table(fleet, tmp_path):
    d, _, _, out = fleet
    ref = table(out)
    for engine in ("processes", "dask"):
        o = tmp_path / f"{engine}.parquet"
        assert main(["fleet", str(CONFIG), "--data", str(d / "recs" / "*.csv"), "--out", str(o), "--engine", engine, "--workers", "2"]) == 0
        pd.testing.assert_frame_equal(table(o), ref)


def test_fit_fleet_returns_a_dataframe_and_writes_folders(fleet, tmp_path):
    d, good, _, out = fleet
    df = adaptid.fit_fleet([str(p) for p in good[:2]], str(CONFIG), engine="serial", per_record_out=tmp_path / "fits")
    assert isinstance(df, pd.DataFrame) and len(df) == 2 and (df.status == "ok").all()
    ref = table(out).set_index("file").loc[df.file]
    np.testing.assert_array_equal(df["A1_1"].to_numpy(), ref["A1_1"].to_numpy())
    for p in good[:2]:
        est = json.loads((tmp_path / "fits" / p.stem / "estimates.json").read_text())
        assert est["verdict"] in ("good", "questionable", "failed")
        assert not (tmp_path / "fits" / p.stem / "report.html").exists()  # no figures unless asked for


def test_bad_fleet_arguments_are_one_line_errors(tmp_path, capsys):
    cases = [
        (["--data", str(tmp_path / "none*.csv"), "--out", str(tmp_path / "o.parquet")], "no file matches"),
        (["--data", str(tmp_path / "x.csv"), "--out", str(tmp_path / "o.txt")], ".parquet or .csv"),
        (["--out", str(tmp_path / "o.parquet")], "no recordings given"),
        (["--data", "x.csv", "--out", str(tmp_path / "o.parquet"), "--workers", "0"], "--workers must be >= 1"),
        (["--data", "x.csv", "--out", str(tmp_path / "o.parquet"), "--engine", "processes", "--scheduler", "tcp://127.0.0.1:1"], "needs engine dask"),
    ]
    for extra, word in cases:
        assert main(["fleet", str(CONFIG)] + extra) == 2
        err = capsys.readouterr().err
        assert word in err and err.count("\n") == 1 and "Traceback" not in err, err
    assert not (tmp_path / "o.parquet").exists()


def test_fleet_report_draws_the_page_and_flags_outliers(fleet, tmp_path, capsys):
    d, _, _, out = fleet
    rows = read_rows(out)
    odd = dict(next(r for r in rows if r["status"] == "ok"))
    odd.update(file=str(d / "odd.csv"), key="odd", A1_1=odd["A1_1"] + 5.0)  # a recording far from the others
    from adaptid.apps.fleet import write_table

    t = tmp_path / "with_odd.parquet"
    write_table(t, adaptid.load_config(CONFIG), rows + [odd])
    meta = tmp_path / "meta.csv"
    meta.write_text("file,tail\n" + "\n".join(f"{Path(r['file']).name},T{i % 2}" for i, r in enumerate(rows + [odd])) + "\n")
    assert main(["fleet-report", str(t), "--out", str(tmp_path / "rep"), "--by", "tail", "--meta", str(meta)]) == 0
    assert "1 outlying estimate in 1 recording" in capsys.readouterr().out
    page = (tmp_path / "rep" / "fleet.html").read_text()
    assert "odd.csv" in page and "A1_1" in page and "Recordings not fitted" in page
    for f in ("distributions.png", "against.png"):
        assert (tmp_path / "rep" / f).stat().st_size > 5000
    assert main(["fleet-report", str(t), "--out", str(tmp_path / "rep2"), "--by", "nope"]) == 2
    assert "no such column" in capsys.readouterr().err


# -- a real cluster: a scheduler and two worker processes on 127.0.0.1 ----------------------------------

def _start(cmd: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(cmd, stdout=open(log, "w"), stderr=subprocess.STDOUT, start_new_session=True)


def _stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)


def _wait(cond, seconds: float, what: str) -> None:
    end = time.monotonic() + seconds
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _journal_rows(out: Path) -> int:
    j = Path(str(out) + JOURNAL_SUFFIX)
    return len(j.read_text().splitlines()) if j.exists() else 0


@pytest.fixture()
def cluster(tmp_path):
    """A `dask scheduler` and two `dask worker` processes (one thread each) on 127.0.0.1."""
    pytest.importorskip("distributed")
    sf = tmp_path / "scheduler.json"
    procs = [_start([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(sf)], tmp_path / "s.log")]
    try:
        _wait(lambda: sf.exists() and sf.stat().st_size > 0, 60, "the scheduler")
        address = json.loads(sf.read_text())["address"]
        workers = [_start([str(BIN / "dask"), "worker", "--scheduler-file", str(sf), "--nworkers", "1", "--nthreads", "1", "--no-dashboard"],
                          tmp_path / f"w{i}.log") for i in range(2)]
        procs += workers
        from distributed import Client

        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield address, workers
    finally:
        _stop(procs)


@pytest.fixture(scope="module")
def many(tmp_path_factory):
    """16 recordings and their table from one uninterrupted run in this process."""
    d = tmp_path_factory.mktemp("many")
    write_recordings(d / "recs", 16, duration=60.0)
    out = d / "ref.parquet"
    assert main(["fleet", str(CONFIG), "--data", str(d / "recs" / "*.csv"), "--out", str(out), "--engine", "serial"]) == 0
    return d, table(out)


def _fleet(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([str(BIN / "adaptid"), "fleet", str(CONFIG)] + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_on_a_scheduler_with_two_workers_one_killed_mid_run(many, cluster, tmp_path):
    d, ref = many
    address, workers = cluster
    out = tmp_path / "res.parquet"
    run = _fleet(["--data", str(d / "recs" / "*.csv"), "--out", str(out), "--scheduler", address])
    _wait(lambda: _journal_rows(out) >= 2 or run.poll() is not None, 180, "the first rows")
    done_at_kill = _journal_rows(out)
    assert run.poll() is None and done_at_kill < len(ref), "the fleet ended before a worker could be killed"
    os.killpg(workers[0].pid, signal.SIGKILL)  # the worker and its nanny: gone for good, its task with it
    stdout, stderr = run.communicate(timeout=600)
    assert run.returncode == 0, stderr
    got = table(out)
    assert len(got) == len(ref) and got.key.is_unique and (got.status == "ok").all()
    pd.testing.assert_frame_equal(got, ref)
    assert f"at {address}" in stdout


def test_ctrl_c_and_resume_give_the_table_of_one_run(many, tmp_path):
    pytest.importorskip("distributed")
    d, ref = many
    out = tmp_path / "res.parquet"
    args = ["--data", str(d / "recs" / "*.csv"), "--out", str(out), "--workers", "2"]  # a local Dask cluster
    run = _fleet(args)
    _wait(lambda: _journal_rows(out) >= 3 or run.poll() is not None, 180, "the first rows")
    assert run.poll() is None, "the fleet ended before it could be interrupted"
    run.send_signal(signal.SIGINT)
    stdout, stderr = run.communicate(timeout=120)
    assert run.returncode == 130, stderr
    assert "interrupted" in stderr and "run the same command again" in stderr and "Traceback" not in stderr
    assert not out.exists()  # no table that looks complete
    kept = _journal_rows(out)
    assert 3 <= kept < len(ref)
    again = _fleet(args)
    stdout, stderr = again.communicate(timeout=600)
    assert again.returncode == 0, stderr
    assert f"{kept} already done" in stdout
    pd.testing.assert_frame_equal(table(out), ref)


def test_without_dask_the_fleet_runs_on_local_processes(fleet, monkeypatch, tmp_path):
    import adaptid.apps.fleet as fleet_module
    from adaptid.apps.fleet import run_fleet

    d, good, _, out = fleet
    monkeypatch.setattr(fleet_module, "have_dask", lambda: False)  # as when dask[distributed] is not installed
    run = run_fleet(adaptid.load_config(CONFIG), [str(p) for p in good[:2]], out=tmp_path / "t.parquet", workers=2)
    assert run.engine == "processes" and run.workers == 2
    ref = table(out).set_index("file").loc[[str(p) for p in good[:2]]].reset_index()
    # the same rows; the keys differ as the configuration is hashed from the Config here, from its file there
    pd.testing.assert_frame_equal(table(tmp_path / "t.parquet").drop(columns="key"), ref.drop(columns="key"))


def test_each_segment_is_a_row_and_a_file_without_segments_is_one(fleet, tmp_path):
    d, good, _, out = fleet
    seg_cfg = tmp_path / "seg.toml"
    seg_cfg.write_text(CONFIG.read_text().replace('outputs = ["x1", "x2"]', 'outputs = ["x1", "x2"]\nsegments = [[0.0, 12.0], [12.0, 25.0]]'))
    o = tmp_path / "segs.csv"
    assert main(["fleet", str(seg_cfg), "--data", str(good[0]), "--out", str(o), "--engine", "serial", "--each-segment"]) == 0
    rows = read_rows(o)
    assert [r["segment"] for r in rows] == ["1: [0, 12) s", "2: [12, 25) s"] and all(r["status"] == "ok" for r in rows)
    assert rows[0]["samples"] == 600 and rows[0]["key"] != rows[1]["key"]
    o2 = tmp_path / "whole.csv"
    assert main(["fleet", str(CONFIG), "--data", str(good[0]), "--out", str(o2), "--engine", "serial", "--each-segment"]) == 0
    (row,) = read_rows(o2)
    assert row["segment"] == "" and row["status"] == "ok" and row["samples"] == 1251
