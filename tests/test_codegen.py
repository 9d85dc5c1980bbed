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


def _config(tmp_path, example: str, prefilter: str = 'method = "none"', **edits) -> str:
    from importlib.resources import files

    text = (files("adaptid") / "examples" / example).read_text()
    if prefilter is not None:
        text = re.sub(r"\[prefilter\].*?\n\n", f"[prefilter]\n{prefilter}\n\n", text, flags=re.S)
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


@pytest.mark.parametrize("prefilter", ['method = "none"', 'method = "causal-butterworth"\ncutoff_hz = 2.0'])
def test_a_refused_sample_leaves_the_generated_observer_as_it_was(tmp_path, prefilter):
    path = _config(tmp_path, "full_state.toml", prefilter=prefilter)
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


CAUSAL = 'method = "causal-butterworth"\ncutoff_hz = 2.0\norder = 4'


@pytest.mark.parametrize("jitter", [0.0, 0.2])
def test_the_generated_prefilter_is_the_streams(tmp_path, jitter):
    """The stream's causal Butterworth on y and u, in C: at the nominal interval with the stream's
    own discretization, at any other interval (jittered sample times) by the generated
    balanced matrix exponential."""
    path = _config(tmp_path, "full_state.toml", prefilter=CAUSAL)
    record = tmp_path / "rec.csv"
    assert main(["simulate", path, "--out", str(record)]) == 0
    if jitter:
        d = np.genfromtxt(record, delimiter=",", names=True)
        h = d["t"][1] - d["t"][0]
        t = d["t"] + np.random.default_rng(3).uniform(-jitter * h, jitter * h, len(d))
        t[0] = 0.0
        np.savetxt(record, np.column_stack([t, d["u"], d["x1"], d["x2"]]), delimiter=",", header="t,u,x1,x2", comments="", fmt="%.17g")
    assert main(["codegen", path, "--out", str(tmp_path / "c")]) == 0
    ref = _python_stream(load(path), record)
    assert _rel(_build_and_run(tmp_path / "c", record, False), ref) <= 1e-12
    assert _rel(_build_and_run(tmp_path / "c", record, True), ref) <= FLOAT_TOL


@pytest.mark.parametrize("example", ["partial_state.toml", "defaults.toml"])
def test_a_fit_with_the_zero_phase_prefilter_streams_with_its_causal_one(tmp_path, example):
    """The paper's partial-state example and the default pipeline (every choice made from the
    data: prefilter, gains as row blocks, A_H, Q): the fit's observer in C."""
    path = _config(tmp_path, example, prefilter=None)  # the example's zero-phase Butterworth, or the data's choice
    record = tmp_path / "rec.csv"
    assert main(["simulate", path, "--out", str(record)]) == 0
    assert main(["fit", path, "--data", str(record), "--out", str(tmp_path / "fit"), "--no-plots"]) in (0, 1)
    assert main(["codegen", path, "--estimates", str(tmp_path / "fit"), "--out", str(tmp_path / "c")]) == 0
    assert "PF_N 4" in (tmp_path / "c" / "adaptid_model.c").read_text()
    ref = _python_stream(load(path), record, fit=str(tmp_path / "fit"))
    assert _rel(_build_and_run(tmp_path / "c", record, False), ref) <= 1e-12


def test_codegen_refuses_what_it_cannot_generate_in_one_line(tmp_path, capsys):
    path = _config(tmp_path, "full_state.toml", prefilter=None)  # zero-phase: not a stream's
    assert main(["codegen", path, "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "causal-butterworth" in err
    assert not (tmp_path / "c").exists()
    path = _config(tmp_path, "full_state.toml")
    assert main(["codegen", path, "--out", str(tmp_path / "c"), "--name", "1bad"]) == 2
    assert "C identifier" in capsys.readouterr().err
    assert main(["codegen", path, "--out", str(tmp_path / "c"), "--estimates", str(tmp_path / "nowhere")]) == 2
    assert "no such fit" in capsys.readouterr().err
    from importlib.resources import files

    assert main(["codegen", str(files("adaptid") / "examples" / "defaults.toml"), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "give --estimates DIR" in err and "observer.A_H" in err
    assert not (tmp_path / "c").exists()


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None or shutil.which("qemu-system-arm") is None,
                    reason="needs arm-none-eabi-gcc and qemu-system-arm (make test-embedded names the packages)")
@pytest.mark.parametrize("prefilter", ['method = "none"', CAUSAL])
def test_the_target_example_runs_on_the_cortex_m4f(tmp_path, prefilter):
    """The generated project's target example (-DADAPTID_MODEL_TARGET: the samples of samples.h),
    built in float for a Cortex-M4F in the smallest configuration and run under QEMU: init
    accepts its static workspace (32-bit pointers, float) and no sample is refused (exit 0)."""
    from pathlib import Path

    emb = Path(__file__).resolve().parents[1] / "core" / "embedded"
    path = _config(tmp_path, "full_state.toml", prefilter=prefilter)
    proj = tmp_path / "c"
    assert main(["codegen", path, "--out", str(proj)]) == 0
    fixed = re.search(r"DEFS := (-DADAPTID_FIXED_N=\d+ -DADAPTID_FIXED_P=\d+ -DADAPTID_FIXED_M=\d+)", (proj / "Makefile").read_text()).group(1)
    elf = tmp_path / "example.elf"
    subprocess.run(["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-Os", "-DADAPTID_SMALL_CODE",
                    "-std=c99", "-Wall", "-Wextra", "-Werror", "-DADAPTID_FLOAT", "-DADAPTID_NO_STDIO", "-DADAPTID_MODEL_TARGET", *fixed.split(),
                    f"-I{proj}", "-nostartfiles", "-T", str(emb / "mps2-an386.ld"), "--specs=nosys.specs", str(emb / "startup.c"),
                    str(proj / "main.c"), str(proj / "adaptid_model.c"), str(proj / "adaptid.c"), "-lm", "-o", str(elf)],
                   check=True, capture_output=True, text=True)
    run = subprocess.run([str(emb / "qemu-run"), str(elf)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr


@pytest.mark.parametrize("prefilter", ['method = "none"', CAUSAL])
def test_a_gap_is_held_as_the_stream_holds_it(tmp_path, prefilter):
    """Two seconds missing from the record (longer than the integrator's stable step): the
    generated observer holds its estimates across the gap and restarts the prefilter, as
    `adaptid stream` does; compared with the stream's own output (12 significant digits)."""
    import sys

    path = _config(tmp_path, "full_state.toml", prefilter=prefilter)
    record = tmp_path / "rec.csv"
    assert main(["simulate", path, "--out", str(record)]) == 0
    lines = record.read_text().splitlines()
    d = np.genfromtxt(record, delimiter=",", names=True)
    keep = [lines[0]] + [ln for ln, t in zip(lines[1:], d["t"]) if not 10.0 < t < 12.0]
    (tmp_path / "gap.csv").write_text("\n".join(keep) + "\n")
    with open(tmp_path / "gap.csv") as f:
        stream = subprocess.run([sys.executable, "-m", "adaptid", "stream", path], stdin=f, capture_output=True, text=True)
    assert stream.returncode == 0, stream.stderr
    assert "a gap of 2 s" in stream.stderr
    ref = np.loadtxt(stream.stdout.splitlines(), delimiter=",", skiprows=1)
    project = tmp_path / "c"
    assert main(["codegen", path, "--out", str(project)]) == 0
    got = _build_and_run(project, tmp_path / "gap.csv", False)
    assert _rel(got, ref) <= 1e-11  # the stream's 12 digits
    after = np.searchsorted(got[:, 0], 12.0)
    assert np.array_equal(got[after, 3:], got[after - 1, 3:])  # held across the gap
