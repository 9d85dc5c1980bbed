"""Fitting recordings: bias terms, segments, validation, excitation, the report, python-control."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import A_PAPER, B_PAPER, full_state_config, paper_simulation
from test_cli import run_main, write_config

from adaptid import Recording, fit, fit_segments, parse_config, split
from adaptid.inputs.config import DataSpec
from adaptid.inputs.recording import write_csv
from adaptid.identify.excitation import excitation
from adaptid.model.structure import ModelStructure
from adaptid.identify.validation import residual_statistics, validate

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _bias_config() -> dict:
    d = tomllib.loads((EXAMPLES / "trim_bias.toml").read_text())
    return d


def test_bias_column_identified_without_noise(tmp_path, capsys):
    cfg_path = EXAMPLES / "trim_bias.toml"
    data = tmp_path / "tb.csv"
    code, out, err = run_main(["simulate", cfg_path, "--out", data], capsys)
    assert code == 0, err
    header = data.read_text().splitlines()[0]
    assert header == "t,u,x1,x2,x1_true,x2_true"  # the constant input is not a column
    code, out, err = run_main(["fit", cfg_path, "--data", data, "--out", tmp_path / "r"], capsys)
    assert code == 0, err
    est = json.loads((tmp_path / "r" / "estimates.json").read_text())
    np.testing.assert_allclose(est["bias_hat_avg"], [0.5, -1.0], atol=1e-3)
    np.testing.assert_allclose(est["A_hat_avg"], A_PAPER, atol=1e-3)
    assert "bias[1]" in out and est["model"]["m"] == 2
    cfg = parse_config(_bias_config())
    assert cfg.model.bias and cfg.model.inputs == 1 and cfg.model.parameter_names()[3] == "bias[1]"


def test_bias_rows_follow_assumption_3_1():
    d = full_state_config()
    d["model"].update({"n": 2, "p": 1, "A": [[0.0, 1.0], [-4.0, -2.0]], "unknown_A": [[1, 0], [0, 0]], "unknown_B": [[1], [0]], "bias": True})
    d["observer"] = {"L1": -5.0, "Q": 1.0, "gamma_A": 1.0, "gamma_B": 1.0}
    d["data"]["outputs"] = ["x1"]
    d["truth"]["B"] = [[1.0], [2.0]]  # without the bias column: no bias
    cfg = parse_config(d)
    assert cfg.model.unknown_B[:, -1].tolist() == [True, False]
    assert cfg.truth_B.shape == (2, 2) and cfg.truth_B[:, -1].tolist() == [0.0, 0.0]


def test_segments_carry_the_estimates():
    cfg = parse_config(full_state_config(gamma_A=40.0, gamma_B=10.0))
    sim = paper_simulation(duration=60.0)
    rec = Recording(sim.t, sim.u, sim.y)
    segs, _ = split(rec, DataSpec("t", ("u",), ("x1", "x2"), segments=((0.0, 29.0), (31.0, 60.0))))
    both = fit_segments(cfg, segs)
    alone = fit(cfg, segs[1])
    assert len(both.segments) == 1 and both.recording is not segs[0]
    truth = np.hstack([A_PAPER, B_PAPER])
    err = lambda f: np.abs(np.hstack([f.A_hat, f.B_hat]) - truth).max()  # noqa: E731
    assert err(both) < 0.5 * err(alone)  # the second segment starts where the first ended
    # the second segment's observer starts at its own first measurement
    np.testing.assert_allclose(both.result.x_hat[0], segs[1].y[0], atol=1e-9)
    np.testing.assert_allclose(cfg.model.A, 0.0)  # the configuration itself is unchanged


def test_validation_of_the_true_model_and_residual_whiteness():
    sim = paper_simulation(duration=40.0, noise=0.05, seed=4)
    v = validate(A_PAPER, B_PAPER, sim.t, sim.u, sim.y)
    assert np.all(v.fit_percent > 88.0)  # 100 (1 - 0.05 / std(y)) with std(y) about 0.6
    assert all(abs(r.bias) < 0.01 and r.std == pytest.approx(0.05, rel=0.1) for r in v.residuals)
    wrong = validate(A_PAPER * 0.7, B_PAPER, sim.t, sim.u, sim.y)
    assert np.all(wrong.fit_percent < v.fit_percent)
    # white measurement noise passes the Ljung-Box test at the 5 % level in about 95 % of the
    # records; the residuals of a wrong model are coloured and fail it
    white_true, white_wrong = [], []
    for seed in range(20):
        s = paper_simulation(duration=40.0, noise=0.05, seed=seed)
        white_true += [r.white for r in validate(A_PAPER, B_PAPER, s.t, s.u, s.y).residuals]
        white_wrong += [r.white for r in validate(A_PAPER * 0.7, B_PAPER, s.t, s.u, s.y).residuals]
    assert np.mean(white_true) >= 0.85 and not any(white_wrong)
    r = residual_statistics(np.sin(np.linspace(0, 50, 2000)))
    assert not r.white and r.ljung_box_p < 1e-6


def test_excitation_names_the_poorly_excited_entries():
    mdl = ModelStructure(2, 1, 2, np.zeros((2, 2)), np.zeros((2, 1)), "all", "all")
    t = np.linspace(0, 100, 5001)
    x1, x2 = np.sin(t), np.cos(0.5 * t)
    e = excitation(mdl, t, np.column_stack([x1, x2, x1 + 1e-5 * np.cos(3 * t)]))
    assert set(e.poorly_excited()) == {"A[1,1]", "B[1,1]", "A[2,1]", "B[2,1]"}
    assert "A[1,1]" in e.warning() and e.kappa_max > 1e6
    good = excitation(mdl, t, np.column_stack([x1, x2, np.sign(np.sin(0.3 * t))]))
    assert good.poorly_excited() == [] and good.warning() is None and np.all(good.index > 0.9)
    assert len(good.t) == len(good.alpha) >= 20 and good.window == pytest.approx(5.0)


def _fit_files(tmp_path, capsys, extra_data=None, args=()):
    d = full_state_config(gamma_A=40.0, gamma_B=10.0)
    if extra_data:
        d["data"].update(extra_data)
    cfg = write_config(tmp_path / "c.toml", d)
    sim = paper_simulation(duration=60.0, noise=0.02, seed=1)
    data = tmp_path / "d.csv"
    write_csv(data, ["t", "u", "x1", "x2"], np.column_stack([sim.t, sim.u, sim.y]))
    code, out, err = run_main(["fit", cfg, "--data", data, "--out", tmp_path / "r", *args], capsys)
    return cfg, data, code, out, err


def test_fit_with_a_validation_range_and_the_report(tmp_path, capsys):
    cfg, data, code, out, err = _fit_files(tmp_path, capsys, {"validation": [45.0, 60.0]})
    assert code == 0, err
    assert "validation on" in out and "fit x1" in out
    est = json.loads((tmp_path / "r" / "estimates.json").read_text())
    val = est["validation"]
    assert val["samples"] == 750 and min(val["fit_percent"]) > 80.0  # [45, 60) s at 50 Hz
    assert est["samples"] == 2250  # the fit saw only the samples before the validation range
    assert set(est["excitation"]) >= {"alpha_min", "kappa_record", "index", "poorly_excited"}
    html = (tmp_path / "r" / "report.html").read_text()
    for part in ("Design checks", "Estimates", "Excitation", "Validation on", "Configuration", "data:image/png;base64,"):
        assert part in html
    assert "src=\"http" not in html and "<script" not in html  # self-contained
    assert (tmp_path / "r" / "validation.png").exists() and (tmp_path / "r" / "diagnostics.png").exists()


def test_validate_command(tmp_path, capsys):
    cfg, data, code, out, err = _fit_files(tmp_path, capsys)
    assert code == 0, err
    code, out, err = run_main(["validate", cfg, "--estimates", tmp_path / "r", "--data", data, "--out", tmp_path / "v"], capsys)
    assert code == 0, err
    doc = json.loads((tmp_path / "v" / "validation.json").read_text())
    assert doc["which"] == "estimate" and min(doc["fit_percent"]) > 80.0 and len(doc["residuals"]) == 2
    code, out, err = run_main(["validate", cfg, "--estimates", tmp_path / "nowhere", "--data", data], capsys)
    assert code == 2 and "no such file" in err and len(err.strip().splitlines()) == 1
    for text, message in (
        ('{"A_hat_avg": [[1, 2]]}', "A_hat_avg is 1x2; the configuration needs 2x2"),
        ('{"A_hat_avg": [[1, 2], [3, 4]]}', "no B_hat_avg matrix"),
        ('{"A_hat_avg": [[1, null], [3, 4]], "B_hat_avg": [[1], [2]]}', "A_hat_avg must be a 2x2 matrix of numbers"),
        ('{"A_hat_avg": [[1, "nan"], [3, 4]], "B_hat_avg": [[1], [2]]}', "A_hat_avg must be a 2x2 matrix of numbers"),
        ('{"A_hat_avg": [[1, 2], [3, 4]], "B_hat_avg": [[true], [2]]}', "B_hat_avg must be a 2x1 matrix of numbers"),
        ('{"A_hat_avg": 3, "B_hat_avg": [[1], [2]]}', "A_hat_avg is a single number"),
    ):
        (tmp_path / "bad.json").write_text(text)
        code, out, err = run_main(["validate", cfg, "--estimates", tmp_path / "bad.json", "--data", data, "--out", tmp_path / "vbad"], capsys)
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "vbad").exists()
    # an unstable model: simulated in pieces, each from its own initial state, and said so
    (tmp_path / "unstable.json").write_text('{"A_hat_avg": [[1, 0], [0, 1]], "B_hat_avg": [[1], [2]]}')
    code, out, err = run_main(["validate", cfg, "--estimates", tmp_path / "unstable.json", "--data", data, "--out", tmp_path / "vu"], capsys)
    assert code == 0 and "pieces, each from its own initial state: the model is unstable" in out
    doc = json.loads((tmp_path / "vu" / "validation.json").read_text())
    assert doc["pieces"] > 1 and max(doc["fit_percent"]) < 80.0
    # a model whose simulation diverges even in pieces: reported as such, no figure promised or written
    (tmp_path / "wild.json").write_text('{"A_hat_avg": [[1e6, 0], [0, 1]], "B_hat_avg": [[1], [2]]}')
    code, out, err = run_main(["validate", cfg, "--estimates", tmp_path / "wild.json", "--data", data, "--out", tmp_path / "vw"], capsys)
    assert code == 0 and "diverges" in out and "validation.png" not in out
    doc = json.loads((tmp_path / "vw" / "validation.json").read_text())
    assert doc["stable"] is False and doc["fit_percent"] == [None, None] and not (tmp_path / "vw" / "validation.png").exists()


def test_fit_validate_file_and_conflict(tmp_path, capsys):
    cfg, data, code, out, err = _fit_files(tmp_path, capsys, args=())
    assert code == 0
    code, out, err = run_main(["fit", cfg, "--data", data, "--validate", data, "--out", tmp_path / "r2", "--no-plots"], capsys)
    assert code == 0 and "validation on" in out
    assert not (tmp_path / "r2" / "report.html").exists()
    d = full_state_config()
    d["data"]["validation"] = [50.0, 60.0]
    cfg2 = write_config(tmp_path / "c2.toml", d)
    code, out, err = run_main(["fit", cfg2, "--data", data, "--validate", data, "--out", tmp_path / "r3"], capsys)
    assert code == 2 and "give one" in err and not (tmp_path / "r3").exists()


def test_python_control_conversion():
    control = pytest.importorskip("control")
    cfg = parse_config(full_state_config(gamma_A=40.0, gamma_B=10.0))
    sim = paper_simulation(duration=60.0)
    fr = fit(cfg, Recording(sim.t, sim.u, sim.y))
    ss = fr.to_statespace()
    assert isinstance(ss, control.StateSpace)
    np.testing.assert_allclose(ss.A, fr.A_est)
    assert fr.estimate_kind == "refined" and not np.allclose(fr.A_est, fr.A_hat_avg)
    np.testing.assert_allclose(fr.to_statespace("average").B, fr.B_hat_avg)
    np.testing.assert_allclose(fr.to_statespace("final").A, fr.A_hat)
    with pytest.raises(ValueError, match="which must be one of"):
        fr.to_statespace("best")
    np.testing.assert_allclose(ss.C, np.eye(2))
    truth = control.ss(A_PAPER, B_PAPER, np.eye(2), np.zeros((2, 1)))
    cfg2 = parse_config({k: v for k, v in full_state_config().items() if k != "truth"}).with_truth(truth)
    np.testing.assert_array_equal(cfg2.truth_A, A_PAPER)
    with pytest.raises(Exception, match="the truth system is 3x1"):
        cfg2.with_truth(control.ss(np.eye(3), np.ones((3, 1)), np.eye(3), np.zeros((3, 1))))


def test_progress_stages_and_quiet_off_a_terminal(tmp_path, capsys):
    cfg = parse_config(full_state_config(gamma_A=40.0, gamma_B=10.0) | {"passes": {"count": 2, "tolerance": 1e-12}})
    sim = paper_simulation(duration=20.0)
    segs, _ = split(Recording(sim.t, sim.u, sim.y), DataSpec("t", ("u",), ("x1", "x2"), segments=((0.0, 9.0), (10.0, 20.0))))
    seen: list[tuple[str, float]] = []
    fit_segments(cfg, segs, progress=lambda what, done: seen.append((what, done)))
    passes = [s for s in seen if "pass" in s[0]]
    starts = [s for i, s in enumerate(passes) if i == 0 or s[0] != passes[i - 1][0]]
    assert starts == [("segment 1 of 2, pass 1 of 2", 0.0), ("segment 1 of 2, pass 2 of 2", 0.25),
                      ("segment 2 of 2, pass 1 of 2", 0.5), ("segment 2 of 2, pass 2 of 2", 0.75)]
    assert len(passes) == 8  # a tick inside each pass of 450 samples (chunks of at least 256)
    shares = [d for _, d in passes]
    assert shares == sorted(shares) and shares[-1] < 1.0
    refinement = seen[len(passes):]  # then the refinement, from 0 by its simulations
    assert refinement[0] == ("output-error refinement", 0.0) and len(refinement) > 2
    assert all(w == "output-error refinement" for w, _ in refinement)
    shares = [d for _, d in refinement]
    assert shares == sorted(shares) and 0 < shares[-1] <= 1
    _, _, code, out, err = _fit_files(tmp_path, capsys)
    assert code == 0 and "\r" not in err  # standard error is not a terminal here: no progress line


def test_flight_test_example_from_parquet_and_mat(tmp_path, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("flight_test", EXAMPLES / "flight_test.py")
    ft = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ft)
    assert ft.main([str(tmp_path)]) == 0
    cfg = EXAMPLES / "flight_test.toml"
    code, out, err = run_main(["fit", cfg, "--data", tmp_path / "flight_test.parquet", "--out", tmp_path / "fit"], capsys)
    assert code == 0, err
    est = json.loads((tmp_path / "fit" / "estimates.json").read_text())
    truth_B = np.array([[0.232], [0.0203]])
    rel = lambda a, b: np.abs(np.asarray(a) - b).max() / np.abs(b).max()  # noqa: E731
    A_true = np.array([[-0.313, 56.7], [-0.0139, -0.426]])
    # the observer's averaged estimates: each entry of A within 10 %
    assert np.all(np.abs(np.array(est["A_hat_avg"]) - A_true) <= 0.1 * np.abs(A_true))
    assert rel(np.array(est["B_hat_avg"])[:, :1], truth_B) < 0.05
    np.testing.assert_allclose(est["bias_hat_avg"], [0.004, -0.0005], rtol=0.1)
    # refined by output error over both doublets: each entry of A within 2 %, of B within 3 %
    assert est["estimate"] == "refined"
    assert np.all(np.abs(np.array(est["A_hat_est"]) - A_true) <= 0.02 * np.abs(A_true))
    assert np.all(np.abs(np.array(est["B_hat_est"])[:, :1] - truth_B) <= 0.03 * np.abs(truth_B))
    np.testing.assert_allclose(est["bias_hat_est"], [0.004, -0.0005], rtol=0.03)
    assert len(est["segments"]) == 2 and min(est["validation"]["fit_percent"]) > 95.0
    # the same log from the MATLAB file: one matrix, columns by 0-based index, degrees scaled
    d = tomllib.loads(cfg.read_text())
    deg = float(np.pi / 180)
    d["data"] = {"variable": "fdata", "time": 0, "inputs": [3], "outputs": [1, 2], "scale": {"1": deg, "2": deg, "3": deg},
                 "segments": d["data"]["segments"], "validation": d["data"]["validation"]}
    mat_cfg = write_config(tmp_path / "mat.toml", d)
    code, out, err = run_main(["fit", mat_cfg, "--data", tmp_path / "flight_test.mat", "--out", tmp_path / "fit_mat", "--no-plots"], capsys)
    assert code == 0, err
    est_mat = json.loads((tmp_path / "fit_mat" / "estimates.json").read_text())
    np.testing.assert_allclose(est_mat["A_hat_avg"], est["A_hat_avg"], rtol=1e-9)
    np.testing.assert_allclose(est_mat["A_hat_est"], est["A_hat_est"], rtol=1e-6)


def test_several_files_are_segments(tmp_path, capsys):
    d = full_state_config(gamma_A=40.0, gamma_B=10.0)
    cfg = write_config(tmp_path / "c.toml", d)
    sim = paper_simulation(duration=40.0, noise=0.02, seed=2)
    half = len(sim.t) // 2
    for name, sl in (("a.csv", slice(0, half)), ("b.csv", slice(half + 10, None))):
        write_csv(tmp_path / name, ["t", "u", "x1", "x2"], np.column_stack([sim.t, sim.u, sim.y])[sl])
    code, out, err = run_main(["fit", cfg, "--data", tmp_path / "a.csv", tmp_path / "b.csv", "--out", tmp_path / "r", "--no-plots"], capsys)
    assert code == 0, err
    est = json.loads((tmp_path / "r" / "estimates.json").read_text())
    assert [s["data"] for s in est["segments"]] == [str(tmp_path / "a.csv"), str(tmp_path / "b.csv")]
    assert "2 segments" in out


def test_validate_a_bias_model_through_the_api():
    A, B = A_PAPER, np.hstack([B_PAPER, [[0.5], [-1.0]]])
    from adaptid.simulation.truth import simulate
    from adaptid.simulation.signals import PiecewiseConstant, make_components

    t = np.arange(0, 30.0001, 0.02)
    comps = make_components([{"type": "sine", "omega": 1.0}], 2, 0.0, 30.0) + [PiecewiseConstant(1, np.array([0.0]), np.array([1.0]), 0.0)]
    sim = simulate(A, B, comps, t, [0.0, 0.0])
    v = validate(A, B, sim.t, sim.u[:, :1], sim.y)  # u without the constant input: validate appends it
    assert np.all(v.fit_percent > 99.9)


def test_with_truth_refuses_what_is_not_a_continuous_model_of_the_states():
    control = pytest.importorskip("control")
    cfg = parse_config({k: v for k, v in full_state_config().items() if k != "truth"})
    with pytest.raises(Exception, match="discrete-time"):
        cfg.with_truth(control.ss(A_PAPER, B_PAPER, np.eye(2), np.zeros((2, 1)), 0.02))
    with pytest.raises(Exception, match=r"C must be \[I_p 0\]"):
        cfg.with_truth(control.ss(A_PAPER, B_PAPER, [[0.0, 1.0], [1.0, 0.0]], np.zeros((2, 1))))
    with pytest.raises(Exception, match="D must be 0"):
        cfg.with_truth(control.ss(A_PAPER, B_PAPER, np.eye(2), [[1.0], [0.0]]))
    with pytest.raises(Exception, match="a state-space system"):
        cfg.with_truth(control.tf([1.0], [1.0, 1.0]))


def test_clock_times_baselines_and_time_ranges(tmp_path, capsys):
    """A log whose time column is clock seconds near 1.7e9: the rounding of the
    intervals does not stop the baselines, and the ranges print in full."""
    d = full_state_config(gamma_A=40.0, gamma_B=10.0)
    d["data"]["segments"] = [[1.7e9 + 0.0, 1.7e9 + 20.0], [1.7e9 + 20.0, 1.7e9 + 40.0]]
    cfg = write_config(tmp_path / "c.toml", d)
    sim = paper_simulation(duration=40.0, noise=0.02, seed=3)
    data = tmp_path / "epoch.csv"
    write_csv(data, ["t", "u", "x1", "x2"], np.column_stack([1.7e9 + sim.t, sim.u, sim.y]))
    code, out, err = run_main(["fit", cfg, "--data", data, "--out", tmp_path / "r", "--no-plots"], capsys)
    assert code == 0, err
    assert "segment 2 [1700000020, 1700000040) s" in json.loads((tmp_path / "r" / "estimates.json").read_text())["segments"][1]["data"]
    d.pop("truth")
    d["data"].pop("segments")
    one = write_config(tmp_path / "one.toml", d)
    for method in ("ls", "ukf"):
        code, out, err = run_main(["fit", one, "--data", data, "--out", tmp_path / method, "--no-plots", "--method", method], capsys)
        assert code == 0, err
        est = json.loads((tmp_path / method / "estimates.json").read_text())
        assert np.abs(np.array(est["A_hat_avg"]) - A_PAPER).max() < 0.1, method


def test_plot_thinning_keeps_the_envelope():
    from adaptid.outputs.drawing import MAX_POINTS, thin as _thin

    t = np.linspace(0, 100, 1_000_001)
    v = np.sin(t) + (np.arange(len(t)) == 123_457) * 5.0  # one spike
    tt, vv = _thin(t, v)
    assert len(tt) <= MAX_POINTS + 2 and np.all(np.diff(tt) > 0)
    assert vv.max() == v.max() and vv.min() == v.min() and tt[0] == t[0] and tt[-1] == t[-1]
    short = np.arange(10.0)
    assert _thin(short, short)[0] is short


def test_a_stop_after_a_complete_pass_keeps_the_best_complete_pass():
    from adaptid.errors import FitInterrupted

    cfg = parse_config(full_state_config(gamma_A=40.0, gamma_B=10.0) | {"passes": {"count": 3, "tolerance": 1e-12}})
    sim = paper_simulation(duration=20.0)

    def ctrl_c_before_pass_2(what, done):
        if what.startswith("pass 2"):
            raise KeyboardInterrupt

    with pytest.raises(FitInterrupted) as info:
        fit(cfg, Recording(sim.t, sim.u, sim.y), progress=ctrl_c_before_pass_2)
    part = info.value.partial
    assert part is not None and not part.complete and part.stopped["reason"] == "interrupted"
    assert "best of the 1 complete pass" in str(info.value) and part.result.samples == len(sim.t)


def test_a_divergence_in_a_later_segment_keeps_the_earlier_ones(tmp_path, capsys):
    from adaptid.errors import DivergenceError

    cfg = parse_config(full_state_config(gamma_A=400.0, gamma_B=100.0, A_H=-40.0, Q=80.0))
    fine = paper_simulation(duration=20.0)
    coarse = paper_simulation(duration=40.0, rate=5.0)  # too coarse for A_H = -40 I
    segs = [Recording(fine.t, fine.u, fine.y, source="a"), Recording(coarse.t[100:], coarse.u[100:], coarse.y[100:], source="b")]
    with pytest.raises(DivergenceError) as info:
        fit_segments(cfg, segs)
    assert str(info.value).startswith("segment 2 of 2 (b): ")
    part = info.value.partial
    assert part is not None and len(part.segments) == 1 and part.segments[0].complete and part.stopped["segment"] == 2


def test_montecarlo_divergence_exits_3_naming_the_seed(tmp_path, capsys):
    from test_cli import small_config

    d = small_config(duration=10.0, noise=0.1)
    d["observer"]["gamma_A"] = 1e9
    cfg = write_config(tmp_path / "mc.toml", d)
    code, out, err = run_main(["montecarlo", cfg, "--runs", "3", "--out", tmp_path / "mc"], capsys)
    assert code == 3 and "simulation seed" in err and "nothing was written" in err and not (tmp_path / "mc").exists()


def test_validate_refuses_to_replace_a_fit(tmp_path, capsys):
    cfg, data, code, out, err = _fit_files(tmp_path, capsys)
    assert code == 0
    code, out, err = run_main(["validate", cfg, "--estimates", tmp_path / "r", "--data", data, "--out", tmp_path / "r"], capsys)
    assert code == 2 and "holds a fit" in err and (tmp_path / "r" / "trajectories.csv").exists()


def test_observer_of_a_bias_model_takes_the_measured_inputs():
    from adaptid import make_observer

    d = full_state_config(gamma_A=40.0, gamma_B=10.0)
    d["model"]["bias"] = True
    obs = make_observer(parse_config(d))
    sim = paper_simulation(duration=10.0)
    whole = obs.run(sim.t, sim.y, sim.u)  # u (N, 1): the 1 is appended
    same = obs.run(sim.t, sim.y, np.hstack([sim.u, np.ones((len(sim.t), 1))]))
    np.testing.assert_array_equal(whole.theta, same.theta)
    obs.reset()
    for k in range(len(sim.t)):
        out = obs.step(sim.t[k], sim.y[k], sim.u[k])
    np.testing.assert_allclose(np.hstack([out.A_hat, out.B_hat]).ravel()[[0, 1, 2, 3]], whole.theta[-1][[0, 1, 2, 3]], rtol=1e-12)


def test_outputs_by_index_are_labelled_with_the_file_names(tmp_path, capsys):
    d = full_state_config(gamma_A=40.0, gamma_B=10.0)
    d["data"] = {"time": 0, "inputs": [1], "outputs": [2, 3], "validation": [45.0, 60.0], "scale": {"3": 2.0}}
    cfg = write_config(tmp_path / "c.toml", d)
    sim = paper_simulation(duration=60.0, noise=0.02, seed=1)
    data = tmp_path / "d.csv"
    write_csv(data, ["time", "elevator", "alpha", "q_half"], np.column_stack([sim.t, sim.u, sim.y[:, 0], sim.y[:, 1] / 2]))
    code, out, err = run_main(["fit", cfg, "--data", data, "--out", tmp_path / "r"], capsys)
    assert code == 0, err
    assert "fit alpha " in out and "q_half x 2 " in out
    assert "<td class=\"l\">alpha</td>" in (tmp_path / "r" / "report.html").read_text()


def test_the_observer_over_segments_combines_them():
    """[refine] output_error = false, two segments, one richly excited and one nearly constant:
    in either order the observer's estimate of the two is about as good as the better segment
    alone, where the last segment's own average, which the fit returned before, is several times
    worse when that segment is the poor one."""
    from adaptid.simulation.signals import make_components
    from adaptid.simulation.truth import simulate

    cfg = parse_config({"model": {"n": 2, "m": 1, "A": [[0, 0], [0, 0]], "B": [[0], [0]], "unknown_A": "all", "unknown_B": "all"},
                        "data": {"time": "t", "inputs": ["u"], "outputs": ["x1", "x2"]}, "refine": {"output_error": False}})
    truth = np.hstack([A_PAPER, B_PAPER])

    def err(A, B):
        return float((np.abs(np.hstack([A, B]) - truth) / np.abs(truth)).max())

    def record(rich: bool, t0: float, seed: int) -> Recording:
        t = t0 + np.arange(1501) / 50.0
        specs = [{"type": "multisine", "frequencies_hz": [0.1, 0.25, 0.5, 0.8, 1.2]}] if rich else \
            [{"type": "step", "time": t0}, {"type": "sine", "freq_hz": 0.3, "amplitude": 0.02}]
        s = simulate(A_PAPER, B_PAPER, make_components(specs, 1, float(t[0]), float(t[-1])), t, [0.0, 0.0])
        noise = 0.02 * s.y.std(axis=0) * np.random.default_rng(seed).standard_normal(s.y.shape)
        return Recording(t, s.u, s.y + noise, source="rich" if rich else "poor")

    for order in ((True, False), (False, True)):
        segs = [record(rich, 40.0 * i, i + 1) for i, rich in enumerate(order)]
        alone = [err(f.A_est, f.B_est) for f in (fit(cfg, s) for s in segs)]
        both = fit_segments(cfg, segs)
        assert both.estimate_kind == "segments" and both.combined is not None
        assert err(both.A_est, both.B_est) <= 1.25 * min(alone)
        if not order[-1]:  # the poor segment last: its own average is several times worse
            assert err(both.A_hat_avg, both.B_hat_avg) > 5 * err(both.A_est, both.B_est)


def test_segments_per_file(tmp_path, capsys):
    """data.segments as a table: each data file its own ranges (by its name or its path as
    given); a file not named is fitted whole; a name that is none of the files is an error."""
    d = full_state_config(gamma_A=40.0, gamma_B=10.0)
    sim = paper_simulation(duration=40.0, noise=0.02, seed=2)
    half = len(sim.t) // 2
    for name, sl in (("a.csv", slice(0, half)), ("b.csv", slice(half + 10, None)), ("c.csv", slice(0, half))):
        write_csv(tmp_path / name, ["t", "u", "x1", "x2"], np.column_stack([sim.t, sim.u, sim.y])[sl])
    d["data"]["segments"] = {"a.csv": [[0.0, 8.0], [10.0, 19.0]], str(tmp_path / "b.csv"): [[25.0, 35.0]]}
    cfg = write_config(tmp_path / "c.toml", d)
    files = [tmp_path / "a.csv", tmp_path / "b.csv", tmp_path / "c.csv"]
    code, out, err = run_main(["fit", cfg, "--data", *files, "--out", tmp_path / "r", "--no-plots"], capsys)
    assert code == 0, err
    est = json.loads((tmp_path / "r" / "estimates.json").read_text())
    assert [s["duration"] for s in est["segments"]] == pytest.approx([7.98, 8.98, 9.98, sim.t[half - 1]])
    assert "4 segments" in out
    d["data"]["segments"] = {"a.csv": [[0.0, 8.0]], "nowhere.csv": [[0.0, 8.0]]}
    cfg = write_config(tmp_path / "c2.toml", d)
    code, out, err = run_main(["fit", cfg, "--data", *files[:2], "--out", tmp_path / "r2", "--no-plots"], capsys)
    assert code == 2 and "data.segments names the file 'nowhere.csv', which is not among the data files" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "r2").exists()
    d["data"]["segments"] = {"a.csv": [[8.0, 0.0]]}
    code, out, err = run_main(["fit", write_config(tmp_path / "c3.toml", d), "--data", *files[:1], "--out", tmp_path / "r3"], capsys)
    assert code == 2 and "data.segments.a.csv[0]: the end 0 must be after the start 8" in err
