"""Many runs at once: run_many, fit_many and the montecarlo command."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import full_state_config, paper_simulation

from adaptid import DataError, Recording, parse_config
from adaptid.observer.batch import Run, run_many
from adaptid.apps.cli import main
from adaptid.model.design import design
from adaptid.observer.spec import EngineSpec
from adaptid.observer.observer import Observer
from adaptid.identify.pipeline import fit, fit_many
from adaptid.model.gains import gain_matrix
from adaptid.model.structure import ModelStructure


def specs():
    mdl = ModelStructure(2, 1, 2, np.zeros((2, 2)), np.zeros((2, 1)), "all", "all")
    d = design(mdl, Q=20.0, A_H=-10.0, sigma_A=4.5)
    return [EngineSpec.from_design(d, gain_matrix(mdl, g, 1.0), robust=True) for g in (20.0, 40.0, 80.0)]


def test_run_many_equals_one_by_one_on_all_cores():
    sims = [paper_simulation(duration=20.0, noise=0.1, seed=s) for s in range(6)]
    runs = [Run(s.t, s.y, s.u) for s in sims]
    variants = [specs()[k % 3] for k in range(6)]  # gain variants, one per run
    many = run_many(variants, runs, workers=2)
    for spec, r, got in zip(variants, runs, many):
        ref = Observer(spec).run(r.t, r.y, r.u)
        np.testing.assert_array_equal(got.theta, ref.theta)
        np.testing.assert_array_equal(got.x_hat, ref.x_hat)
    assert not np.array_equal(many[0].theta, many[1].theta)  # the variants differ
    with pytest.raises(DataError, match="3 configurations for 6 recordings"):
        run_many(specs(), runs)


def test_fit_many_equals_fit():
    cfg = parse_config(full_state_config(robust=True) | {"prefilter": {"method": "butterworth", "cutoff_hz": 2.0}})
    recs = [Recording(s.t, s.u, s.y) for s in (paper_simulation(duration=30.0, noise=0.1, seed=k) for k in range(4))]
    many = fit_many(cfg, recs, workers=2)
    for rec, got in zip(recs, many):
        ref = fit(cfg, rec)
        np.testing.assert_array_equal(got.A_hat_avg, ref.A_hat_avg)
        np.testing.assert_array_equal(got.result.V, ref.result.V)
        assert got.refinement.accepted
        np.testing.assert_array_equal(got.A_est, ref.A_est)
    assert all(f.refinement is None for f in fit_many(cfg, recs[:2], refine_output_error=False))


def test_montecarlo_command(tmp_path, capsys):
    from test_cli import small_config, write_config

    d = small_config(duration=60.0, noise=0.1)
    d["observer"]["robust"] = True
    cfg = write_config(tmp_path / "mc.toml", d)
    code = main(["montecarlo", str(cfg), "--runs", "8", "--seed", "3", "--out", str(tmp_path / "mc")])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "8 runs (seeds 3 .. 10)" in out
    summary = json.loads((tmp_path / "mc" / "montecarlo.json").read_text())
    assert summary["runs"] == 8
    rows = (tmp_path / "mc" / "runs.csv").read_text().splitlines()
    assert len(rows) == 9 and rows[1].startswith("3,")
    errs = np.loadtxt(tmp_path / "mc" / "runs.csv", delimiter=",", skiprows=1)[:, -1]
    assert summary["max_abs_error_average"]["median"] == pytest.approx(np.median(errs))
    assert 0.0 < np.median(errs) < 3.0
    code = main(["montecarlo", str(cfg), "--runs", "0", "--out", str(tmp_path / "mc0")])
    assert code == 2 and "--runs must be between 1 and" in capsys.readouterr().err


def test_montecarlo_on_dask_gives_the_seeds_estimates_of_local_threads(tmp_path, capsys):
    pytest.importorskip("distributed")
    from test_cli import small_config, write_config

    d = small_config(duration=30.0, noise=0.1)
    d["observer"]["robust"] = True
    cfg = write_config(tmp_path / "mc.toml", d)
    assert main(["montecarlo", str(cfg), "--runs", "6", "--seed", "2", "--out", str(tmp_path / "local")]) == 0
    assert main(["montecarlo", str(cfg), "--runs", "6", "--seed", "2", "--out", str(tmp_path / "dask"), "--engine", "dask", "--workers", "2"]) == 0
    assert "on Dask" in capsys.readouterr().out
    assert (tmp_path / "local" / "runs.csv").read_text() == (tmp_path / "dask" / "runs.csv").read_text()


def test_a_gain_sweep_is_a_study_per_value(tmp_path, capsys):
    from test_cli import small_config, write_config

    d = small_config(duration=30.0, noise=0.1)
    d["observer"]["robust"] = True
    cfg = write_config(tmp_path / "mc.toml", d)
    assert main(["montecarlo", str(cfg), "--runs", "3", "--out", str(tmp_path / "sw"), "--sweep", "observer.gamma_A=5,50"]) == 0
    out = capsys.readouterr().out
    assert "at each of 2 points" in out and "observer.gamma_A = 5:" in out and "observer.gamma_A = 50:" in out
    doc = json.loads((tmp_path / "sw" / "montecarlo.json").read_text())
    assert doc["sweep"] == {"observer.gamma_A": [5, 50]} and [p["values"] for p in doc["points"]] == [{"observer.gamma_A": 5}, {"observer.gamma_A": 50}]
    runs = np.loadtxt(tmp_path / "sw" / "runs.csv", delimiter=",", skiprows=1)
    assert runs.shape[0] == 6 and runs[:3, 0].tolist() == [5, 5, 5] and runs[3:, 0].tolist() == [50, 50, 50]
    one = tmp_path / "one"
    assert main(["montecarlo", str(write_config(tmp_path / "g5.toml", d | {"observer": d["observer"] | {"gamma_A": 5.0}})), "--runs", "3", "--out", str(one)]) == 0
    ref = np.loadtxt(one / "runs.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(runs[:3, 1:], ref)  # a point of the sweep is the study of that configuration
    for bad, word in ((["--sweep", "observer.gamma_A"], "give KEY=V1,V2"), (["--sweep", "observer.gamma_A=-1"], "gamma_A"),
                      (["--sweep", "model.n.x=1"], "model.n is not a table")):
        assert main(["montecarlo", str(cfg), "--runs", "2", "--out", str(tmp_path / "bad")] + bad) == 2
        err = capsys.readouterr().err
        assert word in err and err.count("\n") == 1, err
    assert not (tmp_path / "bad").exists()
