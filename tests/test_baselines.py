"""Baselines (least squares, RLS, UKF) and the choices made from the data."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import paper_simulation

from adaptid import Recording, fit, parse_config
from adaptid.apps.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import accuracy  # noqa: E402  (the benchmark's systems and metric)

PAPER = {
    "model": {"n": 2, "m": 1, "A": [[0.0, 0.0], [0.0, 0.0]], "B": [[0.0], [0.0]]},
    "truth": {"A": [[-1.0, 1.0], [-4.0, -2.0]], "B": [[1.0], [2.0]]},
}
GREY = {
    "model": {"n": 2, "m": 1, "A": [[0.0, 1.0], [0.0, 0.0]], "B": [[0.0], [2.0]], "unknown_A": [[1, 0], [1, 1]], "unknown_B": [[1], [0]]},
    "truth": {"A": [[-1.0, 1.0], [-4.0, -2.0]], "B": [[1.0], [2.0]]},
}


@pytest.mark.parametrize(("method", "tol"), [("adaptive", 1e-4), ("ls", 3e-2), ("rls", 6e-2), ("ukf", 3e-3)])
def test_every_method_respects_the_grey_box_mask(method, tol):
    sim = paper_simulation(duration=200.0)
    cfg = parse_config(GREY)
    fr = fit(cfg, Recording(sim.t, sim.u, sim.y), method=method)
    assert fr.method == method
    assert fr.A_hat[0, 1] == 1.0 and fr.B_hat[1, 0] == 2.0  # known entries stay
    assert fr.result.theta.shape[1] == cfg.model.q == 4
    assert fr.errors()["average"] < tol


def test_baselines_through_the_cli(tmp_path, capsys):
    from test_cli import to_toml

    cfg = tmp_path / "c.toml"
    cfg.write_text(to_toml(PAPER | {"data": {"time": "t", "inputs": ["u"], "outputs": ["x1", "x2"]}}), encoding="utf-8")
    sim = paper_simulation(duration=60.0, noise=0.05)
    data = tmp_path / "d.csv"
    rows = np.column_stack([sim.t, sim.u, sim.y]).tolist()
    data.write_text("t,u,x1,x2\n" + "".join(",".join(map(repr, r)) + "\n" for r in rows))
    for method in ("ls", "rls", "ukf", "adaptive"):
        out = tmp_path / method
        code = main(["fit", str(cfg), "--data", str(data), "--out", str(out), "--no-plots", "--method", method])
        text, err = capsys.readouterr()
        assert code == 0, err
        est = json.loads((out / "estimates.json").read_text())
        assert est["method"] == method and est["truth"]["max_abs_error"]["average"] < 1.0  # 60 s: the plumbing
        assert ("design" in est) == (method == "adaptive")
        if method == "adaptive":
            assert "picked from the data: prefilter butterworth" in text and "regressor_gain = whiten" in text


def test_automatic_choices_are_reported():
    clean = paper_simulation(duration=100.0)
    noisy = paper_simulation(duration=100.0, noise=0.1, seed=1)
    cfg = parse_config(PAPER)
    a = fit(cfg, Recording(clean.t, clean.u, clean.y)).picked
    b = fit(cfg, Recording(noisy.t, noisy.u, noisy.y)).picked
    assert a["prefilter"]["method"] == "none" and a["prefilter"]["noise_to_signal"] < 1e-4
    assert b["prefilter"]["method"] == "butterworth" and b["prefilter"]["cutoff_hz"] == pytest.approx(1.2, rel=0.1)
    # the input's band is 5 rad/s (0.8 Hz), the plant's fastest mode 2.45: a = 5.03, the paper's A_H = -10 halved
    assert a["a"] == pytest.approx(2 * np.pi * 0.8, rel=0.1) and a["regressor_gain"] == "whiten"
    assert a["gamma_A"] == pytest.approx(a["a"] ** 2 / 4)


@pytest.mark.parametrize("name", ["DC motor speed", "aircraft pitch", "Boeing 747 lateral", "quadruple tank"])
def test_no_gains_in_the_config_identify_the_published_systems_without_noise(name):
    """Issue: with no gain in the configuration, every benchmark system is
    identified without noise to a max relative parameter error <= 1e-2."""
    s = next(x for x in accuracy.SYSTEMS if x.name == name)
    sim = accuracy.simulate_case(s, 0.0, 0)
    cfg = accuracy.config_for(s, "adaptive")
    fr = fit(cfg, Recording(sim.t, sim.u, sim.y))
    assert accuracy.rel_param_error(cfg, fr.A_hat_avg, fr.B_hat_avg) <= 1e-2


def test_default_pipeline_on_the_noisy_paper_example():
    """sigma = 0.1, 200 s, a configuration with only [model]: the median over 10
    seeds of the max abs error of the returned (refined) estimates is <= 0.10 (the
    issue's target; the paper: 0.56), below the observer's averaged estimates, and
    the mean over the seeds is below least squares' and RLS's (paired; the UKF and
    the Cramér-Rao bound: benchmarks/paper_noise.py)."""
    cfg = parse_config(PAPER)
    errs = {"adaptive": [], "average": [], "ls": [], "rls": []}
    for seed in range(10):
        sim = paper_simulation(noise=0.1, seed=seed)
        rec = Recording(sim.t, sim.u, sim.y)
        for method in ("adaptive", "ls", "rls"):
            e = fit(cfg, rec, method=method).errors()
            errs[method].append(e["estimate"])
            if method == "adaptive":
                errs["average"].append(e["average"])
    med = {k: float(np.median(v)) for k, v in errs.items()}
    mean = {k: float(np.mean(v)) for k, v in errs.items()}
    assert med["adaptive"] <= 0.10
    assert med["adaptive"] < med["average"] and mean["adaptive"] < mean["average"]
    assert mean["adaptive"] < min(mean["ls"], mean["rls"])


@pytest.mark.parametrize("method", ["ls", "rls", "ukf"])
def test_baselines_fit_segments_together(method):
    """Two 30 s segments with a gap between: least squares stacks them, RLS and the UKF carry the
    estimate and its covariance from the first into the second. Together no worse than the
    worse segment alone (the UKF, which carries its covariance, than the better one), the
    second segment starting from the first's estimate, each segment's own trajectory kept."""
    from adaptid.identify.pipeline import fit_segments

    a = paper_simulation(duration=30.0, noise=0.02, seed=1)
    b = paper_simulation(duration=30.0, noise=0.02, seed=2, t=np.arange(1501) / 50.0 + 100.0)
    segs = [Recording(a.t, a.u, a.y, source="a"), Recording(b.t, b.u, b.y, source="b")]
    cfg = parse_config(PAPER)
    truth = np.hstack([cfg.truth_A, cfg.truth_B])

    def err(fr):
        return min(float(np.abs(np.hstack(m) - truth).max()) for m in ((fr.A_est, fr.B_est), (fr.A_hat, fr.B_hat)))

    both = fit_segments(cfg, segs, method=method)
    alone = [fit(cfg, s, method=method) for s in segs]
    assert both.method == method and len(both.segments) == 1 and both.segments[0].recording.source == "a"
    assert both.result.t[0] == 100.0 and len(both.result.t) == 1501
    assert err(both) <= max(err(f) for f in alone)
    if method == "ukf":
        assert err(both) <= min(err(f) for f in alone)
    if method == "ls":  # one estimate from the stacked regressions: neither segment's own
        assert all(np.abs(both.result.theta[0] - f.result.theta[0]).max() > 1e-4 for f in alone)
    else:  # the second segment starts from the first's estimate, not from the initial values
        assert np.abs(both.result.theta[0] - alone[0].result.theta[-1]).max() < 0.5 * np.abs(alone[0].result.theta[-1]).max()
