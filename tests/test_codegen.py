"""adaptid codegen: the generated C project builds with -Wall -Wextra -Werror in C99 and, on a
record, reproduces the Python stream's observer: to 1e-12 in double (here bit for bit) and to
FLOAT_TOL of each column's largest value in float."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from adaptid.apps.cli import main
from adaptid.identify.configure import make_observer
from adaptid.identify.startup import from_fit
from adaptid.inputs.config import load

pytestmark = pytest.mark.skipif(shutil.which("make") is None or shutil.which("cc") is None, reason="needs make and a C compiler")

FLOAT_TOL = 1e-4  # float: relative to the largest magnitude of each output column


def _config(tmp_path, example: str, **edits) -> str:
    from importlib.resources import files

    text = (files("adaptid") / "examples" / example).read_text()
    text = re.sub(r"\[prefilter\].*?\n\n", '[prefilter]\nmethod = "none"\n\n', text, flags=re.S)
    text = text.replace("duration = 200.0", "duration = 40.0")
    for old, new in edits.items():
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / example
    path.write_text(text)
    return str(path)


def _build_and_run(project, record, float_build: bool) -> np.ndarray:
    subprocess.run(["make", "-B", "-C", str(project)] + (["FLOAT=1"] if float_build else []), check=True, capture_output=True, text=True)
    run = subprocess.run([str(project / "adaptid_model"), str(record)], check=True, capture_output=True, text=True)
    assert run.stderr == ""
    return np.loadtxt(run.stdout.splitlines(), delimiter=",", skiprows=1)


def _python_stream(cfg, record, fit=None) -> np.ndarray:
    d = np.genfromtxt(record, delimiter=",", names=True)
    spec = cfg.data
    t = d[spec.time]
    u = np.column_stack([d[c] for c in spec.inputs])
    y = np.column_stack([d[c] for c in spec.outputs])
    obs = make_observer(cfg) if fit is None else from_fit(cfg, fit)[0].observer
    xs, ths, *_ = obs.feed(t, y, u)
    return np.column_stack([t, xs, ths])


def _rel(a: np.ndarray, ref: np.ndarray) -> float:
    assert a.shape == ref.shape
    return float(np.max(np.abs(a - ref) / np.maximum(np.abs(ref).max(axis=0), 1e-300)))


@pytest.mark.parametrize("example", ["full_state.toml", "partial_state.toml"])
def test_the_generated_project_reproduces_the_stream(tmp_path, example, capsys):
    path = _config(tmp_path, example)
    record = tmp_path / "rec.csv"
    assert main(["simulate", path, "--out", str(record)]) == 0
    assert main(["codegen", path, "--out", str(tmp_path / "c")]) == 0
    assert "wrote 9 files" in capsys.readouterr().out
    ref = _python_stream(load(path), record)
    assert _rel(_build_and_run(tmp_path / "c", record, False), ref) <= 1e-12
    assert _rel(_build_and_run(tmp_path / "c", record, True), ref) <= FLOAT_TOL
    # the header names the estimates as the stream does
    head = subprocess.run([str(tmp_path / "c" / "adaptid_model"), str(record)], capture_output=True, text=True).stdout.split("\n")[0]
    assert head.split(",")[1 + load(path).model.n :] == load(path).model.column_names()


def test_the_generated_project_starts_at_a_fits_estimates(tmp_path):
    path = _config(tmp_path, "full_state.toml")
    record = tmp_path / "rec.csv"
    assert main(["simulate", path, "--out", str(record)]) == 0
    assert main(["fit", path, "--data", str(record), "--out", str(tmp_path / "fit"), "--no-plots"]) in (0, 1)
    assert main(["codegen", path, "--estimates", str(tmp_path / "fit"), "--out", str(tmp_path / "c")]) == 0
    cfg = load(path)
    ref = _python_stream(cfg, record, fit=str(tmp_path / "fit"))
    got = _build_and_run(tmp_path / "c", record, False)
    assert _rel(got, ref) <= 1e-12
    fresh = _python_stream(cfg, record)
    assert np.max(np.abs(got[0, 3:] - fresh[0, 3:])) > 0.1  # the fit's start, not the configuration's


def test_a_refused_sample_leaves_the_generated_observer_as_it_was(tmp_path):
    path = _config(tmp_path, "full_state.toml")
    assert main(["codegen", path, "--out", str(tmp_path / "c")]) == 0
    lines = ["t,u,x1,x2", "0,1,1,5", "0.02,1,1,5", "0.02,1,1,5", "0.04,nan,1,5", "0.06,1,1,5"]
    good = ["t,u,x1,x2", "0,1,1,5", "0.02,1,1,5", "0.06,1,1,5"]
    (tmp_path / "bad.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "good.csv").write_text("\n".join(good) + "\n")
    subprocess.run(["make", "-C", str(tmp_path / "c")], check=True, capture_output=True)
    bad = subprocess.run([str(tmp_path / "c" / "adaptid_model"), str(tmp_path / "bad.csv")], capture_output=True, text=True)
    ok = subprocess.run([str(tmp_path / "c" / "adaptid_model"), str(tmp_path / "good.csv")], capture_output=True, text=True)
    assert bad.returncode == 0 and "line 4: refused (code -6)" in bad.stderr and "line 5: refused (code -4)" in bad.stderr
    assert bad.stdout == ok.stdout  # the refused samples changed nothing


def test_a_stream_prefilter_is_refused_in_one_line(tmp_path, capsys):
    path = _config(tmp_path, "full_state.toml")
    text = open(path).read().replace('[prefilter]\nmethod = "none"', '[prefilter]\nmethod = "causal-butterworth"\ncutoff_hz = 2.0')
    open(path, "w").write(text)
    assert main(["codegen", path, "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "no C version" in err and 'prefilter.method = "none"' in err
    assert not (tmp_path / "c").exists()
