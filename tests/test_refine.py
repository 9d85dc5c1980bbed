"""The output-error refinement after the passes (refine.py) and the cubic input hold (validate.py)."""

from __future__ import annotations

import functools
import importlib
import json

import numpy as np
import pytest
from conftest import A_PAPER, B_PAPER, paper_simulation, partial_state_config
from test_cli import assert_one_line_error, run_main

from adaptid import Recording, fit, parse_config
from adaptid.inputs.config import RefineSpec
from adaptid.errors import ConfigError, FitInterrupted
from adaptid.identify.pipeline import fit_segments
from adaptid.identify.refine import refine
from adaptid.simulation.signals import make_components
from adaptid.simulation.truth import simulate
from adaptid.simulation.lti import choose_hold, simulate_model

DEFAULTS = {
    "model": {"n": 2, "m": 1, "p": 2, "A": [[0.0, 0.0], [0.0, 0.0]], "B": [[0.0], [0.0]]},
    "data": {"time": "t", "inputs": ["u"], "outputs": ["x1", "x2"]},
    "truth": {"A": A_PAPER.tolist(), "B": B_PAPER.tolist()},
}


def truth_theta(cfg):
    return cfg.model.theta_of(A_PAPER, B_PAPER)


def test_cubic_hold_simulates_a_smooth_input_to_its_order():
    sim = paper_simulation(duration=60.0)  # u = sin t + sin 5t, simulated exactly
    assert choose_hold(sim.t, sim.u) == "cubic"
    lin = simulate_model(A_PAPER, B_PAPER, sim.t, sim.u, sim.y, hold="linear")
    cub = simulate_model(A_PAPER, B_PAPER, sim.t, sim.u, sim.y, hold="cubic")
    auto = simulate_model(A_PAPER, B_PAPER, sim.t, sim.u, sim.y, hold="auto")
    e_lin, e_cub = np.abs(lin.y - sim.y).max(), np.abs(cub.y - sim.y).max()
    assert e_lin > 1e-4 and e_cub < 2e-6, (e_lin, e_cub)
    np.testing.assert_array_equal(auto.y, cub.y)
    np.testing.assert_allclose(cub.x0, [1.0, 5.0], atol=1e-5)


def test_hold_is_zoh_for_steps_linear_for_noise_and_uneven_samples():
    t = np.arange(2001) * 0.02
    step = np.where(t > 10.0, 1.0, 0.0)[:, None]
    assert choose_hold(t, step) == "zoh"
    smooth = np.sin(t)[:, None]
    noisy = smooth + 0.01 * np.random.default_rng(0).standard_normal(smooth.shape)
    assert choose_hold(t, smooth) == "cubic" and choose_hold(t, noisy) == "linear"
    t2 = t.copy()
    t2[5:] += 0.005  # one longer interval
    assert choose_hold(t2, smooth) == "linear"
    # a constant column (the 1 of a bias model) does not decide
    assert choose_hold(t, np.hstack([smooth, np.ones_like(smooth)])) == "cubic"
    # the cubic request on an uneven grid falls back to the linear hold
    np.testing.assert_array_equal(
        simulate_model(A_PAPER, B_PAPER, t2, smooth, x0=[1.0, 0.0], hold="cubic").y,
        simulate_model(A_PAPER, B_PAPER, t2, smooth, x0=[1.0, 0.0], hold="linear").y,
    )


def test_refinement_removes_the_error_of_the_linear_hold_without_noise():
    sim = paper_simulation(duration=100.0)
    cfg = parse_config(DEFAULTS)
    fr = fit(cfg, Recording(sim.t, sim.u, sim.y))
    assert fr.refinement is not None and fr.refinement.accepted and fr.refinement.hold == "cubic"
    assert fr.estimate_kind == "refined"
    assert fr.errors()["estimate"] < 1e-5
    lin = refine(cfg.model, [(sim.t, sim.u, sim.y)], truth_theta(cfg), RefineSpec(hold="linear"))
    assert np.abs(lin.theta - truth_theta(cfg)).max() > 1e-3  # u linear between samples biases the optimum


@functools.lru_cache(maxsize=1)
def noisy_paper_fits(seeds: int = 20):
    """(record, fit) of the noisy paper example (sigma = 0.1, 200 s) with the defaults, seeds 0.."""
    cfg = parse_config(DEFAULTS)
    sims = [paper_simulation(noise=0.1, seed=seed) for seed in range(seeds)]
    return cfg, [(sim, fit(cfg, Recording(sim.t, sim.u, sim.y))) for sim in sims]


def test_refinement_reaches_the_output_error_optimum_and_beats_the_averaged_estimate():
    cfg, fits = noisy_paper_fits()
    th = truth_theta(cfg)
    refined, averaged = [], []
    for sim, fr in fits[:4]:
        ref = fr.refinement
        assert ref.accepted and ref.cost < ref.start_cost and 0.0 < ref.improvement < 0.01
        optimum = refine(cfg.model, [(sim.t, sim.u, sim.y)], th).theta  # the same search from the truth
        est = cfg.model.theta_of(fr.A_est, fr.B_est)
        assert np.abs(est - optimum).max() < 1e-4
        refined.append(np.abs(est - th).max())
        averaged.append(np.abs(cfg.model.theta_of(fr.A_hat_avg, fr.B_hat_avg) - th).max())
    assert np.sqrt(np.mean(np.square(refined))) < np.sqrt(np.mean(np.square(averaged)))


def test_known_entries_stay_and_the_partial_state_model_is_refined():
    sim = paper_simulation(duration=200.0, p=1, noise=0.02, seed=3)
    cfg = parse_config(partial_state_config())
    fr = fit(cfg, Recording(sim.t, sim.u, sim.y))
    assert fr.refinement.accepted
    known = ~np.array(cfg.model.unknown_A, dtype=bool)
    np.testing.assert_array_equal(fr.A_est[known], np.array(cfg.model.A)[known])
    assert fr.errors()["estimate"] < 0.01


def test_an_unstable_start_is_kept_with_a_reason():
    sim = paper_simulation(duration=20.0)
    cfg = parse_config(DEFAULTS)
    th = cfg.model.theta_of(np.array([[1.0, 0.0], [0.0, 2.0]]), B_PAPER)  # grows by e^40 over the record
    r = refine(cfg.model, [(sim.t, sim.u, sim.y)], th)
    assert not r.accepted and "unstable" in r.message
    np.testing.assert_array_equal(r.theta, th)


def test_segments_are_refined_together_each_from_its_own_state():
    a = paper_simulation(duration=60.0, noise=0.05, seed=1)
    b = paper_simulation(duration=60.0, noise=0.05, seed=2, t=np.arange(3001) / 50.0 + 100.0)
    cfg = parse_config(DEFAULTS)
    segs = [Recording(a.t, a.u, a.y, source="a"), Recording(b.t, b.u, b.y, source="b")]
    fr = fit_segments(cfg, segs)
    assert fr.segments[0].refinement is None and fr.refinement.accepted
    joint = refine(cfg.model, [(s.t, s.u, s.y) for s in segs], cfg.model.theta_of(*fr.observer_estimate))
    np.testing.assert_allclose(fr.A_est, joint.A)
    alone = refine(cfg.model, [(b.t, b.u, b.y)], cfg.model.theta_of(*fr.observer_estimate))
    assert not np.allclose(joint.theta, alone.theta)


def test_bias_model_is_refined_with_its_constant_input():
    t = np.arange(6001) / 50.0
    bias = np.array([0.5, -1.0])
    comps = make_components([{"type": "sine", "omega": 1.0}, {"type": "sine", "omega": 5.0}, {"type": "step", "time": 0.0, "amplitude": 1.0, "channel": 2}], 2, 0.0, 120.0)
    sim = simulate(A_PAPER, np.hstack([B_PAPER, bias[:, None]]), comps, t, [1.0, 5.0], measurement_noise=0.01, seed=4)
    cfg = parse_config({**DEFAULTS, "model": {**DEFAULTS["model"], "bias": True}, "truth": {"A": A_PAPER.tolist(), "B": np.hstack([B_PAPER, bias[:, None]]).tolist()}})
    fr = fit(cfg, Recording(t, sim.u[:, :1], sim.y))
    assert fr.refinement.accepted and fr.B_est.shape == (2, 2)
    np.testing.assert_allclose(fr.B_est[:, -1], bias, atol=5e-3)


def test_refinement_off_and_config_errors():
    sim = paper_simulation(duration=20.0)
    fr = fit(parse_config({**DEFAULTS, "refine": {"output_error": False}}), Recording(sim.t, sim.u, sim.y))
    assert fr.refinement is None and fr.estimate_kind == "average"
    np.testing.assert_array_equal(fr.A_est, fr.A_hat_avg)
    with pytest.raises(ConfigError, match="refine.hold"):
        parse_config({**DEFAULTS, "refine": {"hold": "spline"}})
    with pytest.raises(ConfigError, match="refine"):
        parse_config({**DEFAULTS, "refine": {"output-error": True}})
    with pytest.raises(ConfigError, match="refine.iterations"):
        parse_config({**DEFAULTS, "refine": {"iterations": 0}})
    with pytest.raises(ConfigError, match="refine.iterations must be <= 1000"):
        parse_config({**DEFAULTS, "refine": {"iterations": 10**9}})


def test_baselines_are_not_refined():
    sim = paper_simulation(duration=20.0)
    fr = fit(parse_config(DEFAULTS), Recording(sim.t, sim.u, sim.y), method="ls")
    assert fr.refinement is None


def test_ctrl_c_in_the_refinement_keeps_the_observer_estimate(monkeypatch):
    sim = paper_simulation(duration=20.0)

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(importlib.import_module("adaptid.identify.pipeline"), "refine_starts", interrupted)
    with pytest.raises(FitInterrupted, match="output-error refinement") as e:
        fit(parse_config(DEFAULTS), Recording(sim.t, sim.u, sim.y))
    p = e.value.partial
    assert not p.complete and p.estimate_kind == "average" and p.result.samples == len(p.result.t)


def test_cli_reports_the_refinement_and_validate_uses_the_returned_estimate(tmp_path, capsys):
    sim = paper_simulation(duration=60.0, noise=0.05, seed=5)
    data = tmp_path / "d.csv"
    np.savetxt(data, np.column_stack([sim.t, sim.u, sim.y]), delimiter=",", header="t,u,x1,x2", comments="")
    cfg = tmp_path / "c.toml"
    cfg.write_text('[model]\nn = 2\nm = 1\np = 2\nA = [[0.0, 0.0], [0.0, 0.0]]\nB = [[0.0], [0.0]]\n'
                   '[data]\ntime = "t"\ninputs = ["u"]\noutputs = ["x1", "x2"]\n')
    code, out, err = run_main(["fit", cfg, "--data", data, "--out", tmp_path / "r", "--no-plots"], capsys)
    assert code == 0, err
    assert "output-error refinement (u cubic between samples" in out
    assert any(line.split() == ["final", "average", "refined", "std.", "error"] for line in out.splitlines()), out
    doc = json.loads((tmp_path / "r" / "estimates.json").read_text())
    assert doc["estimate"] == "refined" and doc["refinement"]["accepted"] and doc["refinement"]["hold"] == "cubic"
    assert doc["A_hat_est"] != doc["A_hat_avg"]
    assert doc["parameters"]["A[1,1]"]["estimate"] == doc["A_hat_est"][0][0]
    assert doc["parameters"]["A[1,1]"]["std_error"] == doc["refinement"]["std_errors"][0] > 0
    fits = {}
    for flag in ([], ["--average"], ["--final"]):
        code, out, err = run_main(["validate", cfg, "--estimates", tmp_path / "r", "--data", data, *flag], capsys)
        assert code == 0, err
        fits[tuple(flag)] = out
    assert "returned (refined) estimates" in fits[()] and "averaged estimates" in fits[("--average",)]
    with pytest.raises(SystemExit) as ei:
        run_main(["validate", cfg, "--estimates", tmp_path / "r", "--data", data, "--final", "--average"], capsys)
    assert ei.value.code == 2
    assert_one_line_error(capsys.readouterr().err, "not allowed with argument")


def test_standard_errors_match_the_spread_over_seeds():
    """The output-error standard errors against the spread of the refined estimates over 20
    noise seeds (white noise: they should agree; the spread of 20 seeds is itself uncertain by
    some 16 %), and the coverage of +-2 standard errors."""
    cfg, fits = noisy_paper_fits()
    th = truth_theta(cfg)
    est = np.array([cfg.model.theta_of(fr.A_est, fr.B_est) for _, fr in fits])
    se = np.array([fr.std_errors for _, fr in fits])
    ratio = se.mean(axis=0) / est.std(axis=0, ddof=1)
    assert np.all((ratio > 0.6) & (ratio < 1.7)), ratio
    assert np.mean(np.abs(est - th) <= 2 * se) >= 0.85


def test_standard_errors_are_infinite_where_the_jacobian_is_singular():
    from adaptid.identify.refine import standard_errors

    J = np.array([[1.0, 2.0], [2.0, 4.0], [3.0, 6.0]])
    assert np.all(np.isinf(standard_errors(J, np.ones(3), 2)))
    se = standard_errors(np.eye(3)[:, :2] * 2.0, np.array([1.0, -1.0, 1.0]), 2)
    np.testing.assert_allclose(se, np.sqrt(3.0) / 2.0)
    # one undetermined entry does not hide the others
    se = standard_errors(np.array([[1.0, 0, 0], [0, 1, 0], [1, 0, 0], [0, 1, 0]]), np.array([1.0, -1, 1, -1]), 3)
    assert np.all(np.isfinite(se[:2])) and np.isinf(se[2])


def test_time_budget_skips_or_stops_the_search(monkeypatch):
    sim = paper_simulation(duration=60.0, noise=0.05, seed=2)
    rec = Recording(sim.t, sim.u, sim.y)
    fr = fit(parse_config({**DEFAULTS, "refine": {"seconds": 1e-9}}), rec)
    assert fr.estimate_kind == "average" and fr.refinement.message.startswith("skipped: one Jacobian (about 7 simulations")
    assert fr.std_errors is None

    clock = iter(range(10**6))  # a clock that advances one second per reading
    refine_module = importlib.import_module("adaptid.identify.refine")
    monkeypatch.setattr(refine_module.time, "perf_counter", lambda: float(next(clock)))
    # from a far start (the exact Jacobian's search from the observer's estimate ends within 12 readings)
    mdl = parse_config(DEFAULTS).model
    ref = refine(mdl, [(sim.t, sim.u, sim.y)], mdl.theta_of(np.zeros((2, 2)), B_PAPER), RefineSpec(seconds=12))
    assert ref.message.startswith("stopped at refine.seconds = 12; output error") and ref.accepted
    assert ref.cost < ref.start_cost and ref.evaluations < 14 and ref.std_errors is None
    monkeypatch.setattr(refine_module, "EXACT_JACOBIAN_STATES", 0)  # and with forward differences, through the fit
    fr = fit(parse_config({**DEFAULTS, "refine": {"seconds": 12}}), rec)
    ref = fr.refinement
    assert ref.message.startswith("stopped at refine.seconds = 12; output error") and ref.accepted
    assert ref.cost < ref.start_cost and ref.evaluations < 14 and fr.std_errors is None
    with pytest.raises(ConfigError, match="refine.seconds"):
        parse_config({**DEFAULTS, "refine": {"seconds": 0}})


def test_far_stable_starts_reach_the_optimum_and_an_unstable_one_is_kept():
    """With the eliminated initial state in the criterion's own weights (variable projection),
    the search from stable starts far from the truth reaches the optimum on the paper's record;
    an unstable start is not searched from, and says so."""
    sim = paper_simulation(duration=20.0)
    cfg = parse_config(DEFAULTS)
    for A in (np.zeros((2, 2)), -5.0 * np.eye(2), np.array([[0.0, 5.0], [-5.0, 0.0]])):
        r = refine(cfg.model, [(sim.t, sim.u, sim.y)], cfg.model.theta_of(A, B_PAPER))
        assert r.accepted and r.cost < r.start_cost
        assert np.abs(r.theta - truth_theta(cfg)).max() < 1e-4
    r = refine(cfg.model, [(sim.t, sim.u, sim.y)], cfg.model.theta_of(np.eye(2), B_PAPER))
    assert not r.accepted and "unstable" in r.message


def test_piecewise_constant_inputs_are_refined_with_a_zero_order_hold():
    """A PRBS switching at sample times: u is held between samples, and the refinement with
    the hold chosen from the record (zoh) recovers the system; a linear hold would bias it."""
    t = np.arange(6001) / 50.0
    comps = make_components([{"type": "prbs", "hold": 0.5, "seed": 3}], 1, 0.0, 120.0)
    sim = simulate(A_PAPER, B_PAPER, comps, t, [1.0, 5.0])
    assert choose_hold(t, sim.u) == "zoh"
    cfg = parse_config(DEFAULTS)
    fr = fit(cfg, Recording(t, sim.u, sim.y))
    assert fr.refinement.hold == "zoh" and fr.estimate_kind == "refined"
    assert fr.errors()["estimate"] < 1e-5
    lin = refine(cfg.model, [(t, sim.u, sim.y)], truth_theta(cfg), RefineSpec(hold="linear"))
    assert np.abs(lin.theta - truth_theta(cfg)).max() > 1e-2


def test_the_search_starts_from_the_final_estimate_when_it_fits_better():
    """A slightly unstable plant (growth e^10 over the record): the observer's average lags its
    final estimate, whose simulation fits far better, so the search starts there."""
    A = np.array([[0.0, 1.0], [-4.0, 0.1]])
    t = np.arange(10001) / 50.0
    comps = make_components([{"type": "sine", "omega": 1.0}, {"type": "sine", "omega": 5.0}], 1, 0.0, 200.0)
    sim = simulate(A, B_PAPER, comps, t, [0.1, 0.1], measurement_noise=0.1, seed=0)
    cfg = parse_config({**DEFAULTS, "truth": {"A": A.tolist(), "B": B_PAPER.tolist()}})
    fr = fit(cfg, Recording(t, sim.u, sim.y))
    assert fr.refinement.start == "final" and "from the final estimate" in fr.refinement.message
    e = fr.errors()
    assert e["estimate"] < 0.01 and e["average"] > 0.3


def test_iterations_cap_the_simulations_and_the_hold_reported_is_the_one_used():
    sim = paper_simulation(duration=30.0)
    cfg = parse_config(DEFAULTS)
    far = cfg.model.theta_of(np.zeros((2, 2)), B_PAPER)
    r = refine(cfg.model, [(sim.t, sim.u, sim.y)], far, RefineSpec(iterations=1))
    assert r.evaluations <= cfg.model.q + 1 and "refine.iterations = 1 (7 simulations)" in r.message
    uneven = sim.t.copy()
    uneven[10:] += 0.001
    r = refine(cfg.model, [(uneven, sim.u, sim.y)], truth_theta(cfg), RefineSpec(hold="cubic"))
    assert r.hold == "linear"  # cubic needs a uniform grid
    r = refine(cfg.model, [(sim.t, sim.u, sim.y), (uneven, sim.u, sim.y)], truth_theta(cfg))
    assert r.hold == "mixed: cubic, linear"


def test_segments_result_keeps_the_configured_refinement():
    a = paper_simulation(duration=40.0, noise=0.05, seed=1)
    segs = [Recording(a.t[:1000], a.u[:1000], a.y[:1000]), Recording(a.t[1000:], a.u[1000:], a.y[1000:])]
    fr = fit_segments(parse_config(DEFAULTS), segs)
    assert fr.config.refine.output_error and fr.estimate_kind == "refined"


# -- the exact Jacobian of the search (refine._jacobian, simulation.lti.simulate_sensitivities) ----------


def _jacobian_case(name: str):
    """(model, records at the truth without noise, the same with noise, holds, truth) of one case:
    the paper system over 10 s at 50 Hz under each hold, on an uneven grid, measuring one state
    of two, with a bias column, and as two records."""
    from adaptid.model.structure import ModelStructure

    rng = np.random.default_rng(7)
    t = np.arange(501) / 50.0
    A, B, x0 = A_PAPER, B_PAPER, np.array([1.0, -0.5])
    mdl = ModelStructure(2, 1, 2, np.zeros((2, 2)), np.zeros((2, 1)), "all", "all")
    hold, p, times = {"zoh": "zoh", "cubic": "cubic"}.get(name, "linear"), 2, [t]
    if name == "uneven":
        times = [np.concatenate([[0.0], np.cumsum(rng.uniform(0.01, 0.03, 400))])]
    elif name == "partial":
        d = partial_state_config()["model"]
        mdl, p = ModelStructure(2, 1, 1, d["A"], d["B"], d["unknown_A"], d["unknown_B"]), 1
    elif name == "bias":
        mdl, B = mdl.with_bias(), np.hstack([B_PAPER, [[0.5], [-1.0]]])
    elif name == "two records":
        times = [t, 3.0 + np.arange(301) / 40.0]
    clean, noisy = [], []
    for tt in times:
        u = mdl.with_one((np.sin(tt) + np.sin(5 * tt)) if name != "zoh" else np.sign(np.sin(2 * tt)), record=True).reshape(len(tt), -1)
        y = simulate_model(A, B, tt, u, x0=x0, hold=hold).y[:, :p]
        clean.append((tt, u, y))
        noisy.append((tt, u, y + 0.05 * rng.standard_normal(y.shape)))
    return mdl, clean, noisy, [hold] * len(times), mdl.theta_of(A, B)


def _central(f, theta, step=1e-5):
    """Central differences of f at theta, step relative to each entry (at least absolute)."""
    cols = []
    for j in range(theta.size):
        h = step * max(abs(theta[j]), 1.0)
        e = np.zeros_like(theta)
        e[j] = h
        cols.append((f(theta + e) - f(theta - e)) / (2 * h))
    return np.stack(cols, axis=-1)


JACOBIAN_CASES = ["zoh", "linear", "cubic", "uneven", "partial", "bias", "two records"]


@pytest.mark.parametrize("name", JACOBIAN_CASES)
def test_exact_jacobian_matches_central_differences(name):
    """Away from the optimum (the truth moved by 5 %, a noisy record): the forward sensitivities
    at a fixed initial state equal central differences of the weighted residual with that state
    held; and central differences of the search's residual (the initial state eliminated,
    variable projection) equal Kaufman's Jacobian plus the term it leaves out,
    -(Psi^+)^T dPsi_j^T r (Psi the weighted free response), to ~1e-6."""
    from adaptid.identify.refine import _jacobian, _residuals
    from adaptid.simulation.lti import simulate_sensitivities

    mdl, _, recs, holds, truth = _jacobian_case(name)
    theta = truth * (1.0 + 0.05 * np.where(np.arange(mdl.q) % 2, 1.0, -1.0)) + 0.02
    w = 1.0 / np.array([0.05, 0.08])[: recs[0][2].shape[1]]

    def sens(th, rec, hold, x0=None):
        return simulate_sensitivities(*mdl.matrices_of(th), *rec, mdl.rows, mdl.cols, hold, w, x0)

    x0s = [sens(theta, rec, h)[2] for rec, h in zip(recs, holds)]
    fixed = np.vstack([-(sens(theta, rec, h)[1] * w[:, None]).reshape(-1, mdl.q) for rec, h in zip(recs, holds)])

    def held(th):  # the weighted residual from each record's initial state at theta, held fixed
        A, B = mdl.matrices_of(th)
        return np.concatenate([((y - simulate_model(A, B, t, u, x0=x0, hold=h).y[:, : y.shape[1]]) * w).ravel()
                               for (t, u, y), h, x0 in zip(recs, holds, x0s)])

    scale = np.abs(fixed).max()
    np.testing.assert_allclose(fixed, _central(held, theta), rtol=0, atol=1e-6 * scale)

    def vp(th):  # the search's residual (refine.fun)
        return (_residuals(mdl, recs, th, holds, w) * w).ravel()

    r = vp(theta)
    J = _jacobian(mdl, recs, theta, holds, w)
    left_out, at = [], 0
    for rec, h in zip(recs, holds):
        Psi = lambda th: (sens(th, rec, h)[3] * w[:, None]).reshape(-1, mdl.n)  # noqa: E731
        dPsi = _central(Psi, theta)  # (N p, n, q)
        rk = r[at : at + len(Psi(theta))]
        at += len(rk)
        left_out.append(-np.linalg.pinv(Psi(theta)).T @ np.einsum("kiq,k->iq", dPsi, rk))
    full = _central(vp, theta)
    np.testing.assert_allclose(J + np.vstack(left_out), full, rtol=0, atol=1e-6 * scale)
    assert np.abs(np.vstack(left_out)).max() > 1e-4 * scale  # the term is there: Kaufman's J is not the full one here


@pytest.mark.parametrize("name", JACOBIAN_CASES)
def test_kaufman_jacobian_is_the_variable_projection_one_up_to_the_residual(name):
    """On a record without noise at the truth moved by 1e-3: Kaufman's Jacobian equals central
    differences of the search's residual within what the left-out term can be, column by column
    |dPsi_j^T r| / sigma_min(Psi) per record (it is proportional to the residual), plus 1e-6."""
    from adaptid.identify.refine import _jacobian, _residuals
    from adaptid.simulation.lti import simulate_sensitivities

    mdl, recs, _, holds, truth = _jacobian_case(name)
    theta = truth * (1.0 + 1e-3 * np.where(np.arange(mdl.q) % 2, 1.0, -1.0)) + 1e-3
    w = 1.0 / np.array([0.05, 0.08])[: recs[0][2].shape[1]]
    vp = lambda th: (_residuals(mdl, recs, th, holds, w) * w).ravel()  # noqa: E731
    r = vp(theta)
    J = _jacobian(mdl, recs, theta, holds, w)
    full = _central(vp, theta)
    bound = np.zeros(mdl.q)
    at = 0
    for rec, h in zip(recs, holds):
        Psi = lambda th: (simulate_sensitivities(*mdl.matrices_of(th), *rec, mdl.rows, mdl.cols, h, w)[3] * w[:, None]).reshape(-1, mdl.n)  # noqa: E731
        P = Psi(theta)
        rk = r[at : at + len(P)]
        at += len(P)
        bound += np.linalg.norm(np.einsum("kiq,k->iq", _central(Psi, theta), rk), axis=0) / np.linalg.svd(P, compute_uv=False)[-1]
    err = np.linalg.norm(J - full, axis=0)
    assert np.all(err <= bound + 1e-6 * np.linalg.norm(J, axis=0)), (err, bound)
    assert np.all(bound < 1e-2 * np.linalg.norm(J, axis=0))  # a small residual: Kaufman's J is nearly the full one


def _aircraft_record():
    """(config dict, record) of examples/flight_test: the short period with its trim term (bias),
    the first doublet (1,250 samples), in radians as examples/flight_test.toml reads it."""
    import importlib.util
    import tomllib
    from pathlib import Path

    examples = Path(__file__).resolve().parents[1] / "examples"
    spec = importlib.util.spec_from_file_location("flight_test", examples / "flight_test.py")
    ft = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ft)
    log = ft.simulate()
    keep = log["time"] < 1225.0
    d = tomllib.loads((examples / "flight_test.toml").read_text())
    d["data"] = {"time": "t", "inputs": ["de"], "outputs": ["alpha", "q"]}
    y = np.radians(np.column_stack([log["alpha_deg"], log["q_dps"]])[keep])
    return d, (log["time"][keep], np.radians(log["de_deg"][keep])[:, None], y)


@pytest.mark.parametrize("system", ["paper", "aircraft"])
def test_the_exact_jacobian_reaches_the_same_estimate_in_fewer_simulations(system, monkeypatch):
    """On a noisy record, from the observer's averaged estimate: the search with the exact
    Jacobian ends where the one with forward differences does (to the search's tolerance, far
    inside a standard error) and simulates the record fewer times."""
    refine_module = importlib.import_module("adaptid.identify.refine")
    if system == "paper":
        sim = paper_simulation(duration=100.0, noise=0.1, seed=3)
        d, (t, u, y) = DEFAULTS, (sim.t, sim.u, sim.y)
    else:
        d, (t, u, y) = _aircraft_record()
    cfg = parse_config(d)
    mdl = cfg.model
    assert mdl.n * (mdl.q + 1) <= refine_module.EXACT_JACOBIAN_STATES
    fr = fit(parse_config({**d, "refine": {"output_error": False}}), Recording(t, u, y))
    start = mdl.theta_of(fr.A_hat_avg, fr.B_hat_avg)
    rec = (t, mdl.with_one(u, record=True), y)
    exact = refine(mdl, [rec], start)
    monkeypatch.setattr(refine_module, "EXACT_JACOBIAN_STATES", 0)  # forward differences
    fd = refine(mdl, [rec], start)
    assert exact.accepted and fd.accepted and exact.std_errors is not None
    gap = np.abs(exact.theta - fd.theta) / exact.std_errors
    assert np.all(gap <= 1e-4), gap
    assert exact.cost == pytest.approx(fd.cost, rel=1e-8)
    np.testing.assert_allclose(exact.std_errors, fd.std_errors, rtol=1e-3)  # Kaufman's J against differences of the full one
    assert exact.evaluations < fd.evaluations / 2, (exact.evaluations, fd.evaluations)
