"""The Python API in the manner of python-control and scipy: adaptid.fit with arrays and keyword
options or with a configuration and a recording in any form; names kept; a short repr; docstrings."""

from __future__ import annotations

import dataclasses
import inspect
import re

import numpy as np
import pandas as pd
import pytest
from conftest import full_state_config, paper_simulation

import adaptid
from adaptid import AdaptidError, ConfigError, DataError

SIM = paper_simulation(duration=30.0, noise=0.01, seed=1)
TRUE_A = np.array([[-1.0, 1.0], [-4.0, -2.0]])
COLUMNS = {"data": {"time": "time", "inputs": ["force"], "outputs": ["pos", "vel"]}}


def _frame() -> pd.DataFrame:
    return pd.DataFrame({"force": SIM.u[:, 0], "pos": SIM.y[:, 0], "vel": SIM.y[:, 1]}, index=pd.Index(SIM.t, name="time"))


def test_fit_with_arrays_and_keyword_options_needs_no_config():
    fr = adaptid.fit(SIM.t, SIM.u, SIM.y)
    assert np.max(np.abs(fr.A_est - TRUE_A)) < 0.02
    assert fr.config.model.n == 2 and fr.config.model.m == 1 and fr.recording.names == ("t", "u1", "y1", "y2")
    # a 1-D input, a known entry, a table as a keyword: the same as a configuration file says
    known = np.array([[-1.0, 0.0], [0.0, 0.0]])
    fr2 = adaptid.fit(SIM.t, SIM.u[:, 0], SIM.y, A=known, unknown_A=[[0, 1], [1, 1]], refine={"output_error": False})
    assert fr2.A_est[0, 0] == -1.0 and fr2.refinement is None
    assert np.max(np.abs(fr2.A_est - TRUE_A)) < 0.1


def test_pandas_inputs_keep_their_names_to_the_state_space_model():
    df = _frame()
    fr = adaptid.fit(df.index, df[["force"]], df[["pos", "vel"]])
    assert fr.recording.names == ("time", "force", "pos", "vel")
    ss = fr.to_statespace()
    assert ss.input_labels == ["force"] and ss.output_labels == ["pos", "vel"] and ss.state_labels == ["pos", "vel"]
    np.testing.assert_array_equal(ss.A, fr.A_est)
    # unmeasured states and a bias input are named too
    partial = adaptid.fit(SIM.t, SIM.u, SIM.y[:, :1], n=2, A=[[0, 1], [-4, -2]], B=[[0], [2]], unknown_A=[[1, 0], [0, 0]],
                          unknown_B=[[1], [0]], bias=True)
    ss = partial.to_statespace("average")
    assert ss.input_labels == ["u1", "1"] and ss.output_labels == ["y1"] and ss.state_labels == ["y1", "x2"]


def test_fit_takes_a_config_and_a_dataframe_a_path_or_a_dict(tmp_path):
    cfg = adaptid.parse_config(full_state_config() | COLUMNS)
    df = _frame()
    by_frame = adaptid.fit(cfg, df)  # the time index named as data.time
    ref = adaptid.fit(cfg, adaptid.from_table(df.reset_index(), cfg.data))
    np.testing.assert_array_equal(by_frame.A_est, ref.A_est)
    csv = tmp_path / "r.csv"
    df.to_csv(csv)
    np.testing.assert_allclose(adaptid.fit(cfg, csv).A_est, ref.A_est, rtol=1e-9)
    np.testing.assert_allclose(adaptid.fit(full_state_config() | COLUMNS, str(csv)).A_est, ref.A_est, rtol=1e-9)
    # a date-time index is time too (seconds since 1970 UTC)
    dated = df.set_axis(pd.date_range("2026-01-01", periods=len(df), freq="20ms", tz="Europe/Berlin"))
    fr = adaptid.fit(cfg, dated)
    assert fr.recording.t[0] == pd.Timestamp("2026-01-01", tz="Europe/Berlin").timestamp()
    np.testing.assert_allclose(np.diff(fr.recording.t), 0.02, atol=1e-6)


@pytest.mark.parametrize("call, error, words", [
    (lambda cfg: adaptid.fit(cfg, _frame(), n=3), ConfigError, "n is an option of fit(t, u, y, ...)"),
    (lambda cfg: adaptid.fit(SIM.t, SIM.u, SIM.y, gains=1), ConfigError, "unknown option 'gains'"),
    (lambda cfg: adaptid.fit(SIM.t, SIM.u.T, SIM.y), DataError, "one row per sample is expected (transpose it)"),
    (lambda cfg: adaptid.fit(SIM.t, SIM.u, SIM.y, n=1), ConfigError, "n must be a whole number of states >= p = 2"),
    (lambda cfg: adaptid.fit(SIM.t), DataError, "give fit(t, u, y, ...) with arrays"),
    (lambda cfg: adaptid.fit(cfg), DataError, "no recording given"),
    (lambda cfg: adaptid.fit({k: v for k, v in full_state_config().items() if k != "data"}, _frame()), ConfigError, "no [data] table"),
    (lambda cfg: adaptid.fit(cfg, _frame().reset_index(drop=True)), DataError, "the DataFrame's index is used as time when it is named 'time'"),
    (lambda cfg: adaptid.fit(cfg, "no/such.csv"), DataError, "no such file"),
])
def test_bad_calls_get_one_line_errors(call, error, words):
    cfg = adaptid.parse_config(full_state_config() | COLUMNS)
    with pytest.raises(error) as e:
        call(cfg)
    assert words in str(e.value) and "\n" not in str(e.value) and isinstance(e.value, AdaptidError)


def test_the_repr_of_a_result_is_short():
    fr = adaptid.fit(SIM.t, SIM.u, SIM.y)
    text = repr(fr)
    assert len(text) < 400 and "\n" not in text
    assert text.startswith("FitResult(adaptive, n=2 (p=2 measured), m=1, 1501 samples over 30 s, estimate refined, verdict ")
    assert "A_est=[[" in text and "B_est=[[" in text


def _public_members(cls):
    for name, value in vars(cls).items():
        if name.startswith("_"):
            continue
        if isinstance(value, property):
            yield name, value.fget
        elif isinstance(value, (classmethod, staticmethod)):
            yield name, value.__func__
        elif inspect.isfunction(value) or type(value).__name__ == "cached_property":
            yield name, getattr(value, "func", value)


def test_every_public_name_has_a_docstring():
    missing = []
    for name in adaptid.__all__:
        obj = getattr(adaptid, name)
        if not (obj.__doc__ or "").strip():
            missing.append(name)
        if not inspect.isclass(obj):
            continue
        doc = obj.__doc__ or ""
        if dataclasses.is_dataclass(obj):  # each field named in the class docstring (its Attributes)
            missing += [f"{name}.{f.name}" for f in dataclasses.fields(obj) if not f.name.startswith("_") and f.name not in doc]
        missing += [f"{name}.{k}" for k, f in _public_members(obj) if not (f.__doc__ or "").strip()]
    assert missing == []


def test_the_reports_choices_are_a_table_of_rounded_numbers(tmp_path):
    from adaptid.outputs.report import picked_rows, render

    rows = dict(picked_rows({"prefilter": {"method": "causal-butterworth", "cutoff_hz": 20.000000000000426}, "Q": [[1.0, 0.0], [0.0, 2.00000001]],
                             "regressor_gain": "whiten"}))
    assert rows == {"prefilter": "causal-butterworth", "prefilter cut-off (Hz)": "20", "Q": "[[1., 0.], [0., 2.]]", "regressor gain": "whiten"}
    fr = adaptid.fit(SIM.t, SIM.u, SIM.y)  # every choice left to the data
    page = render(fr, "<arrays>")
    section = page.split("<h2>Choices made from the data</h2>")[1].split("<h2>")[0]
    assert section.startswith('<div class="tw"><table') and "observer speed a (rad/s)" in section and "memory of the estimates (s)" in section
    assert "<pre>" not in section and not re.search(r"\d\.\d{6,}", section)  # no float noise


def test_the_fit_command_exports_the_model_for_matlab_and_as_json(tmp_path, capsys):
    import json

    import scipy.io
    from test_cli import run_main, to_toml

    from adaptid.inputs.recording import write_csv

    write_csv(tmp_path / "r.csv", ["time", "force", "pos", "vel"], np.column_stack([SIM.t, SIM.u, SIM.y]))
    cfg = tmp_path / "c.toml"
    cfg.write_text(to_toml({"model": full_state_config()["model"]} | COLUMNS), encoding="utf-8")
    code, _, err = run_main(["fit", cfg, "--data", tmp_path / "r.csv", "--out", tmp_path / "o", "--no-plots"], capsys)
    assert code == 0, err
    est = json.loads((tmp_path / "o" / "estimates.json").read_text())
    doc = json.loads((tmp_path / "o" / "model.json").read_text())
    np.testing.assert_array_equal(doc["A"], est["A_hat_est"])
    assert doc["inputs"] == ["force"] and doc["outputs"] == ["pos", "vel"] and doc["states"] == ["pos", "vel"]
    assert doc["columns"] == est["model"]["columns"] == ["A1_1", "A1_2", "B1_1", "A2_1", "A2_2", "B2_1"]
    assert np.shape(doc["covariance"]) == (6, 6) and doc["estimate"] == "refined"
    mat = scipy.io.loadmat(tmp_path / "o" / "model.mat")
    np.testing.assert_array_equal(mat["A"], est["A_hat_est"])
    np.testing.assert_array_equal(mat["C"], np.eye(2))
    assert mat["D"].shape == (2, 1)
    assert [str(x[0]) for x in mat["inputs"].ravel()] == ["force"] and [str(x[0]) for x in mat["states"].ravel()] == ["pos", "vel"]
    np.testing.assert_allclose(mat["covariance"], doc["covariance"], rtol=1e-15)
