"""A catalogue of bad input, each case through the API and through the CLI.

Every case must give one line that names the problem and where it is (file,
line, key), exit status 2, no traceback, and no output files.
"""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from conftest import full_state_config, partial_state_config
from test_cli import HEADER, assert_no_output, csv_rows, run_main, to_toml

from adaptid import AdaptidError, fit, load_config, read_csv

GOOD = full_state_config()


def with_(d: dict, path: str, value) -> dict:
    d = copy.deepcopy(d)
    *parents, last = path.split(".")
    node = d
    for k in parents:
        node = node.setdefault(k, {})
    node[last] = value
    return d


def rows(n=40, **replace):
    lines = csv_rows(n).splitlines(keepends=True)
    for k, v in replace.items():
        lines[int(k[1:])] = v
    return HEADER + "".join(lines)


# name: (config dict or raw bytes, csv text or raw bytes or None, fragments that the message must contain)
CASES = {
    "empty data file": (GOOD, "", ["{data}", "empty file"]),
    "header only": (GOOD, HEADER, ["{data}", "no data rows"]),
    "missing column": (GOOD, "t,u,x1\n0,0,1\n0.02,0,1\n", ["{data}", "line 1", "missing column 'x2'"]),
    "NaN sample": (GOOD, rows(r3="0.06,0.1,nan,5\n"), ["{data}", "line 5", "column 'x1'", "not finite"]),
    "infinite sample": (GOOD, rows(r7="0.14,inf,1,5\n"), ["{data}", "line 9", "column 'u'", "not finite"]),
    "duplicate time": (GOOD, rows(r4="0.06,0.1,1,5\n"), ["{data}", "line 6, column 't': time repeats"]),
    "decreasing time": (GOOD, rows(r6="0.01,0.1,1,5\n"), ["{data}", "line 8, column 't': time decreases"]),
    "single sample": (GOOD, HEADER + "0,0,1,5\n", ["{data}", "at least 2 samples"]),
    "non-numeric cell": (GOOD, rows(r2="0.04,zero,1,5\n"), ["{data}", "line 4", "column 'u'", "not a number: 'zero'"]),
    "wrong field count": (GOOD, rows(r2="0.04,1,5\n"), ["{data}", "line 4", "3 fields"]),
    "overflowing values": (GOOD, rows(r5="0.10,0.1,1e200,5\n"), ["{data}", "line 7", "beyond 1e+150"]),
    "matrix of the wrong shape": (with_(GOOD, "model.A", [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]), None, ["{config}", "model.A must be 2x2"]),
    "A_H not Hurwitz": (with_(GOOD, "observer.A_H", [[1.0, 0.0], [0.0, -1.0]]), None, ["{config}", "A_H Hurwitz"]),
    "Q not symmetric positive definite": (with_(GOOD, "observer.Q", [[1.0, 2.0], [2.0, 1.0]]), None, ["{config}", "Q symmetric positive definite"]),
    "zero gain": (with_(GOOD, "observer.gamma_A", 0.0), None, ["{config}", "observer.gamma_A must be > 0"]),
    "negative gain": (with_(GOOD, "observer.gamma_B", -1.0), None, ["{config}", "observer.gamma_B must be > 0"]),
    "p > n": (with_(GOOD, "model.p", 3), None, ["{config}", "model.p must satisfy 1 <= p <= n = 2"]),
    "p < 1": (with_(GOOD, "model.p", 0), None, ["{config}", "model.p must be >= 1"]),
    "unknown outside the identifiable block": (
        with_(partial_state_config(), "model.unknown_A", [[1, 0], [1, 0]]), None,
        ["{config}", "A[2,1]", "p^2 + pm = 2"],
    ),
    "theta_max <= 0": (with_(partial_state_config(), "observer.projection", {"theta_max": 0.0}), None, ["{config}", "theta_max must be > 0"]),
    "unknown config key (typo)": (with_(GOOD, "observer.gama_A", 40.0), None, ["{config}", "unknown key 'observer.gama_A'"]),
    "wrong type": (with_(GOOD, "observer.robust", "yes"), None, ["{config}", "observer.robust must be true or false"]),
    "config not UTF-8": (b"[model]\nn = 2 # \xff\xfe\n", None, ["{config}", "not UTF-8"]),
    "data not UTF-8": (GOOD, b"t,u,x1,x2\n0,\xff,1,5\n", ["{data}", "not UTF-8"]),
    "TOML syntax error": (b"[model\nn = 2\n", None, ["{config}", "invalid TOML"]),
    "config is a directory": ("DIR", None, ["{config}", "is a directory"]),
    "data is a directory": (GOOD, "DIR", ["{data}", "is a directory"]),
    "output folder cannot be written": (GOOD, rows(), ["cannot write the output folder"]),
}


def materialise(tmp_path: Path, name: str):
    cfg, data, frags = CASES[name]
    cfg_path = tmp_path / "cfg.toml"
    if cfg == "DIR":
        cfg_path = tmp_path / "cfgdir"
        cfg_path.mkdir()
    elif isinstance(cfg, bytes):
        cfg_path.write_bytes(cfg)
    else:
        cfg_path.write_text(to_toml(cfg), encoding="utf-8")
    data_path = tmp_path / "data.csv"
    if data is None:
        data_path.write_text(rows(), encoding="utf-8")
    elif data == "DIR":
        data_path = tmp_path / "datadir"
        data_path.mkdir()
    elif isinstance(data, bytes):
        data_path.write_bytes(data)
    else:
        data_path.write_text(data, encoding="utf-8")
    out = tmp_path / "out"
    if name == "output folder cannot be written":
        blocker = tmp_path / "a_file"
        blocker.write_text("x")
        out = blocker / "out"  # a folder under a regular file cannot be made, even as root
    frags = [f.format(config=cfg_path, data=data_path) for f in frags]
    return cfg_path, data_path, out, frags


def test_catalogue_has_at_least_20_cases():
    assert len(CASES) >= 20


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_through_the_api(tmp_path, name):
    cfg_path, data_path, out, frags = materialise(tmp_path, name)
    if name == "output folder cannot be written":
        from adaptid.outputs.files import OutputDir

        with pytest.raises(AdaptidError) as ei:
            with OutputDir(out):
                pass
    else:
        with pytest.raises(AdaptidError) as ei:
            cfg = load_config(cfg_path)
            fit(cfg, read_csv(data_path, cfg.data))
    msg = str(ei.value)
    assert "\n" not in msg
    for f in frags:
        assert f in msg, (f, msg)


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_through_the_cli(tmp_path, capsys, name):
    cfg_path, data_path, out, frags = materialise(tmp_path, name)
    code, stdout, err = run_main(["fit", cfg_path, "--data", data_path, "--out", out, "--no-plots"], capsys)
    assert code == 2, (stdout, err)
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("adaptid: error: "), err
    for f in frags:
        assert f in lines[0], (f, lines[0])
    assert_no_output(out)
