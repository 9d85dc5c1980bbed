"""The command-line tool: adaptid.cli.main([...]) and a few real subprocesses.

User errors must give exit status 2, one line on stderr starting with
"adaptid: error:", no traceback, and no output files.
"""

from __future__ import annotations

import copy
import json
import math
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import A_PAPER, B_PAPER, PAPER_INPUT, full_state_config, paper_simulation, partial_state_config

import adaptid
from adaptid.apps.cli import main

EXAMPLES = Path(adaptid.__file__).parent / "examples"

# ---------------------------------------------------------------------------
# a tiny TOML writer (enough for the config dicts of these tests)

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, np.ndarray):
        return _value(v.tolist())
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _is_table_array(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def to_toml(data: dict) -> str:
    lines: list[str] = []

    def emit(table: dict, prefix: str) -> None:
        for k, v in table.items():
            if not isinstance(v, dict) and not _is_table_array(v):
                lines.append(f"{_key(k)} = {_value(v)}")
        for k, v in table.items():
            name = f"{prefix}.{_key(k)}" if prefix else _key(k)
            if isinstance(v, dict):
                lines.append("")
                lines.append(f"[{name}]")
                emit(v, name)
            elif _is_table_array(v):
                for item in v:
                    lines.append("")
                    lines.append(f"[[{name}]]")
                    emit(item, name)

    emit(data, "")
    return "\n".join(lines) + "\n"


def write_config(path: Path, data: dict) -> Path:
    path.write_text(to_toml(data), encoding="utf-8")
    return path


def sim_table(duration=10.0, noise=0.0, seed=0) -> dict:
    return {
        "duration": duration,
        "rate_hz": 50.0,
        "x0": [1.0, 5.0],
        "measurement_noise": noise,
        "seed": seed,
        "input": copy.deepcopy(PAPER_INPUT),
    }


def small_config(duration=10.0, noise=0.0, **observer) -> dict:
    d = full_state_config(**observer)
    d["simulation"] = sim_table(duration, noise)
    return d


def test_toml_writer_roundtrip():
    d = small_config(projection={"theta_max": 3.0})
    d["prefilter"] = {"method": "savgol", "window": 11, "order": 3}
    d["weird key"] = {"flag": True, "name": 'a "b"'}
    assert tomllib.loads(to_toml(d)) == d


# ---------------------------------------------------------------------------
# helpers


def run_main(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(err: str, *fragments: str) -> None:
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert err.endswith("\n")
    assert lines[0].startswith("adaptid: error: "), err
    for f in fragments:
        assert f in lines[0], (f, lines[0])


def assert_no_output(out_dir: Path) -> None:
    assert not (out_dir / "estimates.json").exists()
    if out_dir.exists():
        assert out_dir.is_dir()
        leftovers = sorted(str(p.relative_to(out_dir)) for p in out_dir.rglob("*"))
        assert leftovers == [], leftovers


def run_cli_subprocess(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "adaptid", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


@pytest.fixture
def cfg_path(tmp_path) -> Path:
    """A small full-state config with [data], [truth] and a 10 s [simulation], no prefilter."""
    return write_config(tmp_path / "small.toml", small_config())


@pytest.fixture
def good_csv(tmp_path, cfg_path, capsys) -> Path:
    out = tmp_path / "rec.csv"
    code, _, err = run_main(["simulate", cfg_path, "--out", out], capsys)
    assert code == 0, err
    return out


HEADER = "t,u,x1,x2\n"


def csv_rows(n=20, dt=0.02):
    return "".join(f"{k * dt:.2f},{math.sin(k * dt):.6f},{1.0 + 0.01 * k:.6f},{5.0 - 0.01 * k:.6f}\n" for k in range(n))


# ---------------------------------------------------------------------------
# design


@pytest.mark.parametrize("name", ["full_state.toml", "partial_state.toml"])
def test_design_examples(name, capsys):
    code, out, err = run_main(["design", EXAMPLES / name], capsys)
    assert code == 0, err
    assert err == ""
    assert "[holds]" in out
    assert "[holds] A_H Hurwitz (Theorem 2.6)" in out
    assert "[holds] Q symmetric positive definite" in out
    assert "FAILS" not in out
    assert "the observer can run" in out


def test_design_checks_the_sample_time_whenever_a_rate_is_known(capsys):
    # [simulation] rate_hz = 50 of the example: checked, and it holds
    code, out, _ = run_main(["design", EXAMPLES / "full_state.toml"], capsys)
    assert "[holds] sample time short enough (sampled data)" in out and "with h = 0.02 s" in out
    assert out.rstrip().endswith("the observer can run at 50 Hz")
    # --rate: at 1 Hz its integrator is unstable, as the fit would find at once
    code, out, _ = run_main(["design", EXAMPLES / "full_state.toml", "--rate", "1"], capsys)
    assert code == 0 and "[does not hold] sample time short enough" in out and "with h = 1 s; RK4 needs < 2.78" in out
    assert "the observer cannot run at 1 Hz: its integrator is unstable" in out
    with pytest.raises(SystemExit):
        run_main(["design", EXAMPLES / "full_state.toml", "--rate", "-1"], capsys)
    assert "argument --rate: invalid positive number value: '-1'" in capsys.readouterr().err


def test_design_full_state_content(capsys):
    code, out, _ = run_main(["design", EXAMPLES / "full_state.toml"], capsys)
    assert code == 0
    assert "Section II: all states measured (n = 2, m = 1, p = 2)" in out
    assert "unknowns (6): A[1,1] A[1,2] B[1,1] A[2,1] A[2,2] B[2,1]" in out
    assert "sigma* = 2 sigma_bar_P (sigma_bar_A + 2) = 13" in out  # P = I, sigma_A = 4.5


def test_design_partial_state_content(capsys):
    code, out, _ = run_main(["design", EXAMPLES / "partial_state.toml"], capsys)
    assert code == 0
    assert "Section III: the first p states measured (n = 2, m = 1, p = 1)" in out
    assert "unknowns (2): A[1,1] B[1,1]" in out
    assert "L = [L1; -A3] (Fact 3.12):" in out


def test_design_not_hurwitz(tmp_path, capsys):
    p = write_config(tmp_path / "c.toml", full_state_config(A_H=1.0))
    code, out, err = run_main(["design", p], capsys)
    assert code == 2
    assert out == ""
    assert_one_line_error(err, "A_H Hurwitz")


def test_design_Q_not_spd(tmp_path, capsys):
    p = write_config(tmp_path / "c.toml", full_state_config(Q=[[1.0, 2.0], [2.0, 1.0]]))
    code, _, err = run_main(["design", p], capsys)
    assert code == 2
    assert_one_line_error(err, "Q symmetric positive definite")


# ---------------------------------------------------------------------------
# simulate and fit


def test_simulate_writes_csv(tmp_path, cfg_path, capsys):
    out = tmp_path / "rec.csv"
    code, stdout, err = run_main(["simulate", cfg_path, "--out", out], capsys)
    assert code == 0, err
    assert f"wrote {out}: 501 samples over 10 s" in stdout
    lines = out.read_text(encoding="utf-8").splitlines()
    assert lines[0] == "t,u,x1,x2,x1_true,x2_true"
    assert len(lines) == 502
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    np.testing.assert_allclose(data[0], [0.0, 0.0, 1.0, 5.0, 1.0, 5.0])
    np.testing.assert_array_equal(data[:, 2:4], data[:, 4:6])  # no measurement noise
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())  # no temporary file left


def test_simulate_seed_option(tmp_path, capsys):
    cfg = write_config(tmp_path / "c.toml", small_config(noise=0.1))
    a, b, c = tmp_path / "a.csv", tmp_path / "b.csv", tmp_path / "c.csv"
    assert run_main(["simulate", cfg, "--out", a], capsys)[0] == 0
    assert run_main(["simulate", cfg, "--out", b, "--seed", "0"], capsys)[0] == 0
    code, out, _ = run_main(["simulate", cfg, "--out", c, "--seed", "7"], capsys)
    assert code == 0 and "(seed 7)" in out
    assert a.read_text() == b.read_text()
    assert a.read_text() != c.read_text()


def test_simulate_without_simulation_table(tmp_path, capsys):
    cfg = write_config(tmp_path / "c.toml", full_state_config())
    out = tmp_path / "rec.csv"
    code, _, err = run_main(["simulate", cfg, "--out", out], capsys)
    assert code == 2
    assert_one_line_error(err, "no [simulation] table")
    assert not out.exists()


def test_simulate_out_is_directory(tmp_path, cfg_path, capsys):
    d = tmp_path / "somedir"
    d.mkdir()
    code, _, err = run_main(["simulate", cfg_path, "--out", d], capsys)
    assert code == 2
    assert_one_line_error(err, "is a directory")
    assert list(d.iterdir()) == []


def test_simulate_out_in_missing_directory(tmp_path, cfg_path, capsys):
    out = tmp_path / "missing" / "rec.csv"
    code, _, err = run_main(["simulate", cfg_path, "--out", out], capsys)
    assert code == 2
    assert_one_line_error(err, "cannot write")
    assert not (tmp_path / "missing").exists()


def test_simulate_then_fit(tmp_path, good_csv, cfg_path, capsys):
    out_dir = tmp_path / "out"
    code, out, err = run_main(["fit", cfg_path, "--data", good_csv, "--out", out_dir], capsys)
    assert code == 0, err
    assert err == ""
    assert f"estimates in {out_dir}/estimates.json" in out
    assert "501 samples over 10 s" in out
    assert "max abs error vs [truth]" in out
    est = json.loads((out_dir / "estimates.json").read_text(encoding="utf-8"))
    for key in ("A_hat", "B_hat", "A_hat_avg", "B_hat_avg", "design", "samples", "duration"):
        assert key in est, key
    for key in ("P", "sigma_star", "conditions"):
        assert key in est["design"], key
    assert np.shape(est["A_hat"]) == (2, 2) and np.shape(est["B_hat"]) == (2, 1)
    assert np.shape(est["A_hat_avg"]) == (2, 2) and np.shape(est["B_hat_avg"]) == (2, 1)
    assert est["samples"] == 501
    assert est["duration"] == pytest.approx(10.0)
    np.testing.assert_allclose(est["design"]["P"], np.eye(2), atol=1e-12)
    assert est["design"]["sigma_star"] == pytest.approx(13.0)
    names = [c["name"] for c in est["design"]["conditions"]]
    assert "A_H Hurwitz (Theorem 2.6)" in names
    assert all(c["holds"] for c in est["design"]["conditions"] if c["required"])
    assert est["complete"] is True
    assert est["data"] == str(good_csv)
    # the other outputs, and no temporary folder left behind
    assert (out_dir / "trajectories.csv").is_file()
    assert (out_dir / "states.png").is_file()
    assert (out_dir / "parameters.png").is_file()
    assert not any(p.name.startswith(".adaptid-tmp") for p in out_dir.iterdir())


def test_fit_no_plots(tmp_path, good_csv, cfg_path, capsys):
    out_dir = tmp_path / "out"
    code, _, err = run_main(["fit", cfg_path, "--data", good_csv, "--out", out_dir, "--no-plots"], capsys)
    assert code == 0, err
    assert sorted(p.name for p in out_dir.iterdir() if p.name != ".adaptid-manifest.json") == ["estimates.json", "model.json", "model.mat", "trajectories.csv"]


def test_trajectories_decimated_or_off(tmp_path, good_csv, cfg_path, capsys):
    full = tmp_path / "full"
    assert run_main(["fit", cfg_path, "--data", good_csv, "--out", full, "--no-plots"], capsys)[0] == 0
    rows = (full / "trajectories.csv").read_text().splitlines()
    every = tmp_path / "every"
    assert run_main(["fit", cfg_path, "--data", good_csv, "--out", every, "--no-plots", "--trajectories-every", "10"], capsys)[0] == 0
    some = (every / "trajectories.csv").read_text().splitlines()
    assert some[0] == rows[0] and some[1:] == rows[1::10]  # every 10th sample, from the first
    assert run_main(["fit", cfg_path, "--data", good_csv, "--out", every, "--no-plots", "--trajectories-every", "0"], capsys)[0] == 0
    assert not (every / "trajectories.csv").exists() and (every / "estimates.json").exists()  # the older one removed
    with pytest.raises(SystemExit):
        run_main(["fit", cfg_path, "--data", good_csv, "--out", every, "--trajectories-every", "-1"], capsys)
    assert "argument --trajectories-every: invalid whole number >= 0 value: '-1'" in capsys.readouterr().err


def test_fit_partial_state(tmp_path, capsys):
    d = partial_state_config()
    d["simulation"] = sim_table(10.0)
    cfg = write_config(tmp_path / "p.toml", d)
    csv = tmp_path / "rec.csv"
    assert run_main(["simulate", cfg, "--out", csv], capsys)[0] == 0
    assert csv.read_text().splitlines()[0] == "t,u,x1,x1_true,x2_true"
    out_dir = tmp_path / "out"
    code, _, err = run_main(["fit", cfg, "--data", csv, "--out", out_dir, "--no-plots"], capsys)
    assert code == 0, err
    est = json.loads((out_dir / "estimates.json").read_text())
    assert est["model"]["unknowns"] == ["A[1,1]", "B[1,1]"]
    assert est["design"]["sigma_star"] is None


def test_noise_free_200s_recovers_truth(tmp_path, capsys):
    d = full_state_config(noise_free=True)
    d["simulation"] = sim_table(200.0, noise=0.0)
    d["simulation"]["measurement_noise"] = 0
    cfg = write_config(tmp_path / "nf.toml", d)
    parsed = adaptid.load_config(cfg)
    assert parsed.observer.noise_free and not parsed.observer.robust
    csv = tmp_path / "rec.csv"
    code, _, err = run_main(["simulate", cfg, "--out", csv], capsys)
    assert code == 0, err
    out_dir = tmp_path / "out"
    code, _, err = run_main(["fit", cfg, "--data", csv, "--out", out_dir, "--no-plots"], capsys)
    assert code == 0, err
    est = json.loads((out_dir / "estimates.json").read_text())
    assert est["samples"] == 10001
    assert est["observer"]["u2"] == "off"
    assert est["observer"]["prefilter"]["method"] == "none"
    np.testing.assert_allclose(est["A_hat"], A_PAPER, atol=1e-3, rtol=0)
    np.testing.assert_allclose(est["B_hat"], B_PAPER, atol=1e-3, rtol=0)
    assert est["truth"]["max_abs_error"]["final"] <= 1e-3


# ---------------------------------------------------------------------------
# fit: error cases (exit 2, one line, no output files)


def fit_error(tmp_path, capsys, cfg, data, *fragments, out_dir=None):
    out_dir = tmp_path / "out" if out_dir is None else out_dir
    code, out, err = run_main(["fit", cfg, "--data", data, "--out", out_dir], capsys)
    assert code == 2, (out, err)
    assert_one_line_error(err, *fragments)
    assert "estimates in" not in out
    assert_no_output(out_dir)
    return err


def test_fit_csv_missing_column(tmp_path, cfg_path, capsys):
    data = tmp_path / "d.csv"
    data.write_text("t,u,x1\n" + "".join(f"{k * 0.02:.2f},0.0,1.0\n" for k in range(20)), encoding="utf-8")
    fit_error(tmp_path, capsys, cfg_path, data, str(data), "line 1", "missing column 'x2'")


def test_fit_csv_non_numeric_cell(tmp_path, cfg_path, capsys):
    data = tmp_path / "d.csv"
    rows = csv_rows(20).splitlines(keepends=True)
    rows[1] = "0.02,abc,1.0,5.0\n"  # line 3 of the file
    data.write_text(HEADER + "".join(rows), encoding="utf-8")
    fit_error(tmp_path, capsys, cfg_path, data, str(data), "line 3", "column 'u'", "not a number", "'abc'")


@pytest.mark.parametrize("bad", ["nan", "NaN", "inf", "-inf"])
def test_fit_csv_not_finite(tmp_path, cfg_path, capsys, bad):
    data = tmp_path / "d.csv"
    rows = csv_rows(20).splitlines(keepends=True)
    rows[4] = f"0.08,0.1,{bad},5.0\n"  # line 6
    data.write_text(HEADER + "".join(rows), encoding="utf-8")
    fit_error(tmp_path, capsys, cfg_path, data, "line 6", "column 'x1'", "not finite")


def test_fit_csv_decreasing_time(tmp_path, cfg_path, capsys):
    data = tmp_path / "d.csv"
    rows = csv_rows(20).splitlines(keepends=True)
    rows[5], rows[6] = rows[6], rows[5]
    data.write_text(HEADER + "".join(rows), encoding="utf-8")
    fit_error(tmp_path, capsys, cfg_path, data, "column 't'", "time decreases")


def test_fit_csv_repeated_time(tmp_path, cfg_path, capsys):
    data = tmp_path / "d.csv"
    rows = csv_rows(20).splitlines(keepends=True)
    rows[3] = rows[2]
    data.write_text(HEADER + "".join(rows), encoding="utf-8")
    fit_error(tmp_path, capsys, cfg_path, data, "time repeats")


def test_fit_csv_single_row(tmp_path, cfg_path, capsys):
    data = tmp_path / "d.csv"
    data.write_text(HEADER + "0.0,0.0,1.0,5.0\n", encoding="utf-8")
    fit_error(tmp_path, capsys, cfg_path, data, str(data), "at least 2 samples, got 1")


def test_fit_csv_header_only(tmp_path, cfg_path, capsys):
    data = tmp_path / "d.csv"
    data.write_text(HEADER, encoding="utf-8")
    fit_error(tmp_path, capsys, cfg_path, data, str(data), "no data rows")


def test_fit_csv_empty(tmp_path, cfg_path, capsys):
    data = tmp_path / "d.csv"
    data.write_text("", encoding="utf-8")
    fit_error(tmp_path, capsys, cfg_path, data, str(data), "empty file")


def test_fit_csv_wrong_field_count(tmp_path, cfg_path, capsys):
    data = tmp_path / "d.csv"
    rows = csv_rows(20).splitlines(keepends=True)
    rows[2] = "0.04,0.1,1.0\n"  # line 4
    data.write_text(HEADER + "".join(rows), encoding="utf-8")
    fit_error(tmp_path, capsys, cfg_path, data, "line 4", "3 fields, the header has 4")


def test_fit_csv_not_utf8(tmp_path, cfg_path, capsys):
    data = tmp_path / "d.csv"
    data.write_bytes(b"\xff\xfe" + (HEADER + csv_rows(20)).encode())
    fit_error(tmp_path, capsys, cfg_path, data, "not UTF-8")


def test_fit_data_is_directory(tmp_path, cfg_path, capsys):
    d = tmp_path / "datadir"
    d.mkdir()
    fit_error(tmp_path, capsys, cfg_path, d, str(d), "is a directory")


def test_fit_data_missing(tmp_path, cfg_path, capsys):
    fit_error(tmp_path, capsys, cfg_path, tmp_path / "nope.csv", "no such file")


def test_fit_config_unknown_key(tmp_path, good_csv, capsys):
    cfg = write_config(tmp_path / "typo.toml", full_state_config(gama_A=40.0))
    fit_error(tmp_path, capsys, cfg, good_csv, str(cfg), "unknown key 'observer.gama_A'")


def test_fit_config_not_found(tmp_path, good_csv, capsys):
    cfg = tmp_path / "missing.toml"
    fit_error(tmp_path, capsys, cfg, good_csv, str(cfg), "no such file")


def test_fit_config_without_data_table(tmp_path, good_csv, capsys):
    d = full_state_config()
    del d["data"]
    cfg = write_config(tmp_path / "nodata.toml", d)
    fit_error(tmp_path, capsys, cfg, good_csv, "no [data] table")


def test_fit_config_not_hurwitz(tmp_path, good_csv, capsys):
    cfg = write_config(tmp_path / "nh.toml", full_state_config(A_H=[[-10.0, 0.0], [0.0, 1.0]]))
    fit_error(tmp_path, capsys, cfg, good_csv, "A_H Hurwitz")


def test_fit_too_short_for_butterworth(tmp_path, cfg_path, capsys):
    d = full_state_config()
    d["prefilter"] = {"method": "butterworth", "cutoff_hz": 2.0, "order": 4}
    cfg = write_config(tmp_path / "bw.toml", d)
    data = tmp_path / "d.csv"
    data.write_text(HEADER + csv_rows(10), encoding="utf-8")
    fit_error(tmp_path, capsys, cfg, data, "zero-phase Butterworth needs more than")


def test_fit_out_is_regular_file(tmp_path, good_csv, cfg_path, capsys):
    out = tmp_path / "out.txt"
    out.write_text("keep me\n", encoding="utf-8")
    before = sorted(p.name for p in tmp_path.iterdir())
    code, stdout, err = run_main(["fit", cfg_path, "--data", good_csv, "--out", out, "--no-plots"], capsys)
    assert code == 2
    assert_one_line_error(err, str(out), "exists and is not a directory")
    assert "estimates in" not in stdout
    assert out.read_text(encoding="utf-8") == "keep me\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_fit_existing_out_dir_keeps_other_files_on_error(tmp_path, cfg_path, capsys):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "notes.txt").write_text("mine\n")
    data = tmp_path / "d.csv"
    data.write_text(HEADER + "0.0,0.0,1.0,5.0\n", encoding="utf-8")
    code, _, err = run_main(["fit", cfg_path, "--data", data, "--out", out_dir], capsys)
    assert code == 2
    assert_one_line_error(err, "at least 2 samples")
    assert sorted(p.name for p in out_dir.iterdir()) == ["notes.txt"]


def test_simulate_input_unknown_key(tmp_path, capsys):
    d = small_config()
    d["simulation"]["input"] = [{"type": "sine", "omega": 1.0, "omgea": 5.0}]
    cfg = write_config(tmp_path / "c.toml", d)
    out = tmp_path / "rec.csv"
    code, _, err = run_main(["simulate", cfg, "--out", out], capsys)
    assert code == 2
    assert_one_line_error(err, "simulation.input[1]", "unknown key 'omgea'")
    assert not out.exists()


def test_fit_out_dir_with_directory_named_estimates_json(tmp_path, good_csv, cfg_path, capsys):
    out_dir = tmp_path / "out"
    (out_dir / "estimates.json").mkdir(parents=True)
    code, _, err = run_main(["fit", cfg_path, "--data", good_csv, "--out", out_dir, "--no-plots"], capsys)
    assert code == 2
    assert_one_line_error(err, "estimates.json")
    assert sorted(p.name for p in out_dir.iterdir()) == ["estimates.json"]  # no new file, no temporary folder
    assert (out_dir / "estimates.json").is_dir()


# ---------------------------------------------------------------------------
# subprocess: the real entry point


def test_subprocess_config_not_found(tmp_path):
    r = run_cli_subprocess("design", tmp_path / "missing.toml")
    assert r.returncode == 2
    assert r.stdout == ""
    assert "Traceback" not in r.stderr
    assert len(r.stderr.splitlines()) == 1, r.stderr
    assert r.stderr.startswith("adaptid: error:")
    assert "missing.toml: no such file" in r.stderr


def test_subprocess_csv_non_numeric(tmp_path, cfg_path):
    data = tmp_path / "d.csv"
    rows = csv_rows(20).splitlines(keepends=True)
    rows[7] = "0.14,0.1,1.0,oops\n"  # line 9
    data.write_text(HEADER + "".join(rows), encoding="utf-8")
    out_dir = tmp_path / "out"
    r = run_cli_subprocess("fit", cfg_path, "--data", data, "--out", out_dir)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert len(r.stderr.splitlines()) == 1, r.stderr
    assert r.stderr.startswith("adaptid: error:")
    assert "line 9, column 'x2': not a number: 'oops'" in r.stderr
    assert_no_output(out_dir)


def test_subprocess_invalid_toml(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[model\nn = 2\n", encoding="utf-8")
    r = run_cli_subprocess("design", cfg)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert len(r.stderr.splitlines()) == 1, r.stderr
    assert r.stderr.startswith("adaptid: error:")
    assert "invalid TOML" in r.stderr


def test_subprocess_ragged_array_no_traceback(tmp_path):
    text = (EXAMPLES / "full_state.toml").read_text(encoding="utf-8").replace("x0_hat = [0.0, 0.0]", "x0_hat = [0.0, [0.0]]")
    cfg = tmp_path / "ragged.toml"
    cfg.write_text(text, encoding="utf-8")
    r = run_cli_subprocess("design", cfg)
    assert "Traceback" not in r.stderr
    assert r.returncode == 2
    assert len(r.stderr.splitlines()) == 1, r.stderr
    assert r.stderr.startswith("adaptid: error:")
    assert "observer.x0_hat" in r.stderr


# ---------------------------------------------------------------------------
# argparse


@pytest.mark.parametrize(
    "argv",
    [
        ["design", "--bogus", "c.toml"],
        ["fit", "c.toml", "--data", "d.csv"],  # --out missing
        ["simulate", "c.toml"],  # --out missing
        ["frobnicate"],
        [],
        ["reproduce", "no-such-example", "--out", "x"],
        ["simulate", "c.toml", "--out", "x.csv", "--seed", "abc"],
    ],
)
def test_argparse_errors_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as ei:
        main(argv)
    assert ei.value.code == 2
    _, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("adaptid: error: ")
    assert "--help" in lines[0]
    assert "Traceback" not in err


def test_unknown_option_subprocess(tmp_path):
    r = run_cli_subprocess("design", "--bogus", EXAMPLES / "full_state.toml")
    assert r.returncode == 2
    assert "unrecognized arguments: --bogus" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("sub", [[], ["design"], ["simulate"], ["fit"], ["reproduce"]])
def test_help_exits_0(sub, capsys):
    with pytest.raises(SystemExit) as ei:
        main(sub + ["--help"])
    assert ei.value.code == 0
    out, err = capsys.readouterr()
    assert out.startswith("usage: adaptid")
    assert err == ""


def test_version(capsys):
    with pytest.raises(SystemExit) as ei:
        main(["--version"])
    assert ei.value.code == 0
    assert capsys.readouterr().out.strip() == f"adaptid {adaptid.__version__}"


# ---------------------------------------------------------------------------
# cases found in review: malformed CSV, bad --seed, divergence, overflow, unstable truth


def test_fit_csv_unterminated_quote(tmp_path, cfg_path, capsys):
    data = tmp_path / "d.csv"
    data.write_text(HEADER + csv_rows(5) + '0.10,"1,2,3\n', encoding="utf-8")
    fit_error(tmp_path, capsys, cfg_path, data, str(data), "line 7", "malformed CSV")


def test_simulate_negative_seed(tmp_path, cfg_path, capsys):
    code, _, err = run_main(["simulate", cfg_path, "--out", tmp_path / "s.csv", "--seed", "-1"], capsys)
    assert code == 2
    assert_one_line_error(err, "--seed must be an integer >= 0")
    assert not (tmp_path / "s.csv").exists()


def test_fit_diverging_gains_are_diagnosed(tmp_path, good_csv, capsys):
    """A_H = -300 at 50 Hz is beyond RK4's stability: the fit stops at the sample where
    the estimates blow up, names the estimate and the likely cause, keeps the
    trajectory up to there marked incomplete, and exits with status 3."""
    cfg = write_config(tmp_path / "fast.toml", full_state_config(A_H=-300.0, Q=600.0))
    out_dir = tmp_path / "out"
    code, out, err = run_main(["fit", cfg, "--data", good_csv, "--out", out_dir, "--no-plots"], capsys)
    assert code == 3
    assert_one_line_error(err, "diverged at t = ", "RK4 needs < 2.78", "marked incomplete")
    assert re.search(r"(x\^_\d|[AB]\[\d,\d\]) = ", err)
    est = json.loads((out_dir / "estimates.json").read_text())
    assert est["complete"] is False and est["stopped"]["reason"] == "diverged"
    rows = (out_dir / "trajectories.csv").read_text().splitlines()
    assert 2 < len(rows) - 1 < 501 and len(rows) - 1 == est["samples_used"]
    assert est["stopped"]["sample"] == est["samples_used"] + 1


def test_fit_csv_with_huge_values(tmp_path, cfg_path, capsys):
    data = tmp_path / "d.csv"
    data.write_text(HEADER + "".join(f"{k * 0.02:.2f},0.5,1e200,5.0\n" for k in range(200)), encoding="utf-8")
    code, out, err = run_main(["fit", cfg_path, "--data", data, "--out", tmp_path / "out"], capsys)
    assert code in (2, 3)
    assert_one_line_error(err)
    assert "diverged" in err or "overflow" in err or "not finite" in err


def test_simulate_unstable_truth_is_refused(tmp_path, capsys):
    d = small_config(duration=400.0)
    d["truth"]["A"] = [[2.0, 0.0], [0.0, 2.0]]  # e^(2 * 400) overflows
    cfg = write_config(tmp_path / "unstable.toml", d)
    code, _, err = run_main(["simulate", cfg, "--out", tmp_path / "s.csv"], capsys)
    assert code == 2
    assert_one_line_error(err, "overflow", "truth.A stable")
    assert not (tmp_path / "s.csv").exists()


def test_fit_sampling_condition_reported(tmp_path, good_csv, cfg_path, capsys):
    out_dir = tmp_path / "out"
    code, _, err = run_main(["fit", cfg_path, "--data", good_csv, "--out", out_dir, "--no-plots"], capsys)
    assert code == 0, err
    est = json.loads((out_dir / "estimates.json").read_text())
    cond = {c["name"]: c for c in est["design"]["conditions"]}["sample time short enough (sampled data)"]
    assert cond["holds"] and "h = 0.02 s" in cond["detail"]
    assert np.array(est["design"]["P"]).shape == (2, 2) and np.array(est["design"]["P_tilde"]).shape == (2, 2)


def test_defaults_example_fits_with_every_choice_from_the_data(tmp_path, capsys):
    """examples/defaults.toml (only [model] and [data] for the fit): simulate, fit, and
    the fit says what it picked; 200 s with the paper's noise gives a small error."""
    rec = tmp_path / "rec.csv"
    assert run_main(["simulate", EXAMPLES / "defaults.toml", "--out", rec], capsys)[0] == 0
    code, out, err = run_main(["fit", EXAMPLES / "defaults.toml", "--data", rec, "--out", tmp_path / "o", "--no-plots"], capsys)
    assert code == 0, err
    assert "picked from the data: prefilter butterworth" in out and "regressor_gain = whiten" in out
    est = json.loads((tmp_path / "o" / "estimates.json").read_text())
    assert est["picked"]["regressor_gain"] == "whiten" and 2 <= len(est["passes"]) <= 4
    assert sum(p["selected"] for p in est["passes"]) == 1
    assert all(p["fit_percent"][0] > 90 for p in est["passes"])
    assert est["truth"]["max_abs_error"]["average"] < 0.05


def test_the_progress_bar_on_a_narrow_terminal_ticks_through_every_stage(tmp_path):
    """On a 50-column terminal: reading, each pass by its samples, the refinement by its
    simulations and writing are shown, every line fits the width, and the bar is gone at the end."""
    import fcntl
    import pty
    import re
    import select
    import struct
    import termios

    sim = paper_simulation(duration=60.0, noise=0.01, seed=3)
    from adaptid.inputs.recording import write_csv

    write_csv(tmp_path / "r.csv", ["t", "u", "x1", "x2"], np.column_stack([sim.t, sim.u, sim.y]))
    cfg = tmp_path / "c.toml"
    cfg.write_text(to_toml({"model": full_state_config()["model"], "data": {"time": "t", "inputs": ["u"], "outputs": ["x1", "x2"]}}), encoding="utf-8")
    main_fd, term = pty.openpty()
    fcntl.ioctl(term, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 50, 0, 0))
    proc = subprocess.Popen([sys.executable, "-m", "adaptid", "fit", str(cfg), "--data", str(tmp_path / "r.csv"), "--out", str(tmp_path / "o")],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=term)
    os.close(term)
    raw = b""
    while True:
        ready, _, _ = select.select([main_fd], [], [], 0.2)
        if ready:
            try:
                chunk = os.read(main_fd, 65536)
            except OSError:  # the other end closed
                break
            if not chunk:
                break
            raw += chunk
        elif proc.poll() is not None:
            break
    out = proc.communicate(timeout=300)[0].decode()
    os.close(main_fd)
    assert proc.returncode == 0 and out.startswith("fit ")
    shown = [re.sub(r"\x1b\[[0-9;]*[A-Za-z]", "", s) for s in re.split(r"[\r\n]", raw.decode("utf-8", "replace"))]
    assert max(len(s) for s in shown) <= 50
    text = "\n".join(shown)
    for stage in ("fit: reading", "pass 1 of", "pass 2 of", "output-error refinement", "fit: writing"):
        assert stage in text, stage
    ticks = {s.split("%")[0][-3:].strip() for s in shown if "output-error refinement" in s}
    assert len(ticks) > 2  # it moves inside the refinement
    ticks = {s.split("%")[0][-3:].strip() for s in shown if "pass 1 of" in s}
    assert len(ticks) > 2  # and inside a pass, by samples
    assert shown[-1].strip() == ""  # the bar is removed at the end
