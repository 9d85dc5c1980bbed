"""The verdict on every fit (identify/verdict.py), fit --strict, and the robust default:
the output-error search from several starts and the prefilter cutoff from the outputs' spectrum."""

from __future__ import annotations

import json

import numpy as np
import pytest

from adaptid import Recording, fit, parse_config
from adaptid.apps.cli import main
from adaptid.identify.auto import signal_band_hz
from adaptid.identify.refine import refine_starts
from adaptid.identify.verdict import FAILED, GOOD, QUESTIONABLE
from adaptid.simulation.signals import make_components
from adaptid.simulation.truth import simulate
from conftest import paper_simulation

DEFAULTS = {
    "model": {"n": 2, "m": 1, "A": [[0, 0], [0, 0]], "B": [[0], [0]], "unknown_A": "all", "unknown_B": "all"},
    "data": {"time": "t", "inputs": ["u"], "outputs": ["x1", "x2"]},
}
A_MSD = np.array([[0.0, 1.0], [-4.0, -0.8]])  # k = 4, c = 0.8, m = 1
B_MSD = np.array([[0.0], [1.0]])


def msd_steps(noise: float, seed: int = 1, duration: float = 60.0):
    """The mass-spring-damper driven by random force steps every 0.5 s, 100 Hz, noise as a share of each output's std."""
    t = np.arange(int(round(duration * 100)) + 1) / 100.0
    comps = make_components([{"type": "prbs", "amplitude": 1.0, "hold": 0.5, "seed": 3}], 1, 0.0, duration)
    sim = simulate(A_MSD, B_MSD, comps, t, [0.0, 0.0])
    rng = np.random.default_rng(seed)
    y = sim.y + noise * sim.y.std(axis=0) * rng.standard_normal(sim.y.shape)
    return Recording(t, sim.u, y)


def with_truth(d: dict, A, B) -> dict:
    return {**d, "truth": {"A": np.asarray(A).tolist(), "B": np.asarray(B).tolist()}}


def rules(fr) -> set[str]:
    return {r.rule for r in fr.verdict.reasons}


def test_a_good_fit_is_good():
    sim = paper_simulation(duration=100.0, noise=0.01)
    fr = fit(parse_config(DEFAULTS), Recording(sim.t, sim.u, sim.y))
    assert fr.verdict.level == GOOD and fr.verdict.reasons == ()
    assert "verdict: good" in fr.verdict.text()


def test_steps_with_noise_are_identified_and_the_verdict_is_not_failed():
    """30 % noise on a step-driven plant: the cutoff follows the outputs' band, not the input's,
    and the search from several starts reaches the optimum (the observer alone was unstable)."""
    rec = msd_steps(0.3)
    fr = fit(parse_config(with_truth(DEFAULTS, A_MSD, B_MSD)), rec)
    assert 1.0 < fr.picked["prefilter"]["cutoff_hz"] < 4.0  # the input's band is about 19 Hz
    assert fr.estimate_kind == "refined" and np.linalg.eigvals(fr.A_est).real.max() < 0
    assert fr.errors(relative=True)["estimate"] < 0.03
    assert fr.verdict.level != FAILED and not {"fit", "unstable", "initial-state"} & rules(fr)


def test_a_model_that_does_not_explain_the_record_fails():
    """The same record through the observer alone with a prefilter at the input's band: an
    unstable model, which the verdict calls failed (fit below 0 %) and unstable."""
    cfg = parse_config({**DEFAULTS, "prefilter": {"method": "butterworth", "cutoff_hz": 19.0}, "refine": {"output_error": False}})
    fr = fit(cfg, msd_steps(0.3))
    assert np.linalg.eigvals(fr.A_est).real.max() > 0
    assert fr.verdict.level == FAILED
    assert {"fit", "unstable"} <= rules(fr)
    assert any(r.level == FAILED and "does not explain" in r.message for r in fr.verdict.reasons)


def test_the_search_from_several_starts_keeps_the_best_and_says_which():
    rec = msd_steps(0.3)
    cfg = parse_config(DEFAULTS)
    mdl = cfg.model
    unstable = mdl.theta_of(np.array([[1.0, 1.0], [-4.0, 2.0]]), B_MSD)
    ls = mdl.theta_of(A_MSD * 1.1, B_MSD * 0.9)
    r = refine_starts(mdl, [(rec.t, rec.u, rec.y)], {"average": unstable, "least-squares": ls})
    assert r.accepted and r.start == "least-squares" and "from the least-squares estimate" in r.message
    assert "average unstable" in r.message
    assert dict((k, v) for k, v, _ in r.starts)["average"] is None
    assert np.abs(r.theta - mdl.theta_of(A_MSD, B_MSD)).max() < 0.1
    # from the unstable start alone the search runs in pieces (multiple shooting) and reaches the stable truth
    alone = refine_starts(mdl, [(rec.t, rec.u, rec.y)], {"average": unstable})
    assert alone.accepted and alone.pieces > 1 and "multiple shooting" in alone.message
    assert np.abs(alone.theta - mdl.theta_of(A_MSD, B_MSD)).max() < 0.1
    assert np.linalg.eigvals(alone.A).real.max() < 0


def test_the_signal_band_follows_the_noise():
    rec = msd_steps(0.3)
    loud = signal_band_hz(rec.t, msd_steps(1.0).y)
    assert 0.5 < loud < signal_band_hz(rec.t, rec.y) < 5.0
    clean = msd_steps(0.0)
    assert signal_band_hz(clean.t, clean.y) == pytest.approx(50.0)  # no noise floor: Nyquist


def test_time_stamps_in_milliseconds_and_short_records_are_questioned():
    sim = paper_simulation(duration=100.0, rate=50.0, noise=0.01)
    t_ms = np.round(sim.t * 1000.0)
    fr = fit(parse_config(DEFAULTS), Recording(t_ms, sim.u, sim.y))
    assert fr.verdict.level == QUESTIONABLE and "time-units" in rules(fr)
    assert "data.scale" in " ".join(r.message for r in fr.verdict.reasons)
    slow = np.array([[-0.05, 0.2], [-0.2, -0.05]])  # time constant 20 s, a record of 10 s
    t = np.arange(501) / 50.0
    sim = simulate(slow, B_MSD + 1.0, make_components([{"type": "multisine", "frequencies_hz": [0.1, 0.4, 1.0]}], 1, 0.0, 10.0), t, [0.5, -0.5])
    fr = fit(parse_config(DEFAULTS), Recording(t, sim.u, sim.y))
    assert "short-record" in rules(fr) and fr.verdict.level == QUESTIONABLE


def test_a_stopped_fit_is_failed():
    from adaptid import DivergenceError

    sim = paper_simulation(duration=20.0)
    cfg = parse_config({**DEFAULTS, "observer": {"A_H": -10.0, "Q": 20.0, "gamma_A": 1e4, "gamma_B": 1e4, "robust": False},
                        "prefilter": {"method": "none"}, "passes": {"count": 1}})
    with pytest.raises(DivergenceError) as e:
        fit(cfg, Recording(sim.t, sim.u, sim.y))
    p = e.value.partial
    assert p is not None and p.verdict.level == FAILED and "stopped" in rules(p)


def test_strict_exit_status_and_the_verdict_in_the_files(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[model]\nn = 2\nm = 1\nA = [[0, 0], [0, 0]]\nB = [[0], [0]]\nunknown_A = "all"\nunknown_B = "all"\n'
                   '[data]\ntime = "t"\ninputs = ["u"]\noutputs = ["x1", "x2"]\n')
    sim = paper_simulation(duration=100.0, noise=0.01)
    good = tmp_path / "good.csv"
    np.savetxt(good, np.column_stack([sim.t, sim.u, sim.y]), delimiter=",", header="t,u,x1,x2", comments="")
    assert main(["fit", str(cfg), "--data", str(good), "--out", str(tmp_path / "g"), "--strict"]) == 0
    out = capsys.readouterr().out
    assert out.rstrip().splitlines()[-1].startswith("verdict: good")
    est = json.loads((tmp_path / "g" / "estimates.json").read_text())
    assert est["verdict"] == "good" and est["reasons"] == []
    page = (tmp_path / "g" / "report.html").read_text()
    assert "v-good" in page and '<span class="ok">complete</span>' in page

    ms = tmp_path / "ms.csv"  # the same record stamped in milliseconds
    np.savetxt(ms, np.column_stack([np.round(sim.t * 1000), sim.u, sim.y]), delimiter=",", header="t,u,x1,x2", comments="")
    assert main(["fit", str(cfg), "--data", str(ms), "--out", str(tmp_path / "q"), "--no-plots"]) == 0
    assert main(["fit", str(cfg), "--data", str(ms), "--out", str(tmp_path / "s"), "--strict"]) == 4
    out = capsys.readouterr().out
    assert "verdict: questionable" in out and "milliseconds" in out
    est = json.loads((tmp_path / "s" / "estimates.json").read_text())  # written all the same
    assert est["verdict"] == "questionable" and "time-units" in [r["rule"] for r in est["reasons"]]
    page = (tmp_path / "s" / "report.html").read_text()
    assert "v-questionable" in page and '<span class="ok">complete</span>' not in page


def test_the_relative_error_measures_entries_of_very_different_scale():
    cfg = parse_config(with_truth(DEFAULTS, [[-1000.0, 0.0], [0.0, -0.001]], [[1.0], [0.001]]))
    sim = paper_simulation(duration=10.0)
    fr = fit(cfg, Recording(sim.t, sim.u, sim.y))
    th = cfg.model.theta_of(cfg.truth_A, cfg.truth_B)
    est = cfg.model.theta_of(fr.A_est, fr.B_est)
    rows = np.abs(np.hstack([cfg.truth_A, cfg.truth_B])).max(axis=1)[cfg.model.rows]
    expect = np.max(np.abs(est - th) / np.where(th != 0, np.abs(th), rows))
    assert fr.errors(relative=True)["estimate"] == pytest.approx(expect)


def test_the_same_record_in_other_units_gives_the_same_physical_model():
    """A DC motor (speed in rad/s, around 1e3; current in A): in rpm and mA the pipeline returns
    the same physical model to 1e-6 relative, entry by entry against its row's size."""
    J, b, Kt, R, L = 1e-4, 1e-6, 0.01, 1.0, 1e-2
    A = np.array([[-b / J, Kt / J], [-Kt / L, -R / L]])
    B = np.array([[0.0], [1 / L]])
    t = np.arange(5001) * 0.002
    comps = make_components([{"type": "multisine", "frequencies_hz": [0.1, 0.3, 0.7, 1.5, 3.0, 6.0], "amplitude": 2.0},
                             {"type": "step", "time": 0.0, "amplitude": 10.0}], 1, 0.0, 10.0)
    sim = simulate(A, B, comps, t, [0.0, 0.0])
    y = sim.y + 0.01 * sim.y.std(axis=0) * np.random.default_rng(0).standard_normal(sim.y.shape)
    cfg = parse_config({"model": {"n": 2, "m": 1, "A": [[0, 0], [0, 0]], "B": [[0], [0]], "unknown_A": "all", "unknown_B": [[0], [1]]},
                        "data": {"time": "t", "inputs": ["u"], "outputs": ["w", "i"]}})
    models = []
    for D in (np.eye(2), np.diag([60 / (2 * np.pi), 1000.0])):
        fr = fit(cfg, Recording(t, sim.u, y @ D.T))
        assert fr.estimate_kind == "refined"
        models.append((np.linalg.solve(D, fr.A_est @ D), np.linalg.solve(D, fr.B_est)))
    (A1, B1), (A2, B2) = models
    assert np.max(np.abs(A1 - A2) / np.abs(A1).max(axis=1, keepdims=True)) < 1e-6
    assert np.max(np.abs(B1 - B2)) < 1e-6 * np.abs(B1).max()
    assert np.max(np.abs(A1 - A) / np.abs(A).max(axis=1, keepdims=True)) < 0.02


A_UNSTABLE = np.array([[-0.5, 1.0], [2.0, -0.8]])  # eigenvalues +0.77, -2.07: a short period without its damper
K_LOOP = np.array([[4.85, 1.5]])  # u = r - K x: closed-loop poles -1.4 +- 1.43j


def closed_loop(duration: float, noise: float, seed: int = 2):
    """The unstable plant flown under state feedback, driven by a multisine r; (u, y) recorded at 60 Hz."""
    from adaptid.simulation.lti import simulate_model

    t = np.arange(int(round(duration * 60)) + 1) / 60.0
    f = np.geomspace(0.1, 1.0, 6)
    ph = np.random.default_rng(seed).uniform(0, 2 * np.pi, 6)
    r = np.sin(2 * np.pi * f[None, :] * t[:, None] + ph).sum(axis=1, keepdims=True) / 3.0
    x = simulate_model(A_UNSTABLE - B_MSD @ K_LOOP, B_MSD, t, r, x0=np.zeros(2), hold="cubic").x
    u = r - x @ K_LOOP.T
    rng = np.random.default_rng(seed + 1)
    return Recording(t, u, x + noise * x.std(axis=0) * rng.standard_normal(x.shape))


def test_pieces_reproduce_the_whole_record_and_validate_an_unstable_model():
    from adaptid.identify.validation import validate
    from adaptid.simulation.lti import piece_bounds, shooting_pieces, simulate_model

    sim = paper_simulation(duration=20.0)
    from conftest import A_PAPER, B_PAPER

    whole = simulate_model(A_PAPER, B_PAPER, sim.t, sim.u, sim.y, hold="cubic")
    cut = simulate_model(A_PAPER, B_PAPER, sim.t, sim.u, sim.y, hold="cubic", pieces=4)
    assert cut.pieces == 4 and whole.pieces == 1
    assert np.abs(cut.y - whole.y).max() < 1e-6 * np.abs(sim.y).max()
    assert [b - a for a, b in piece_bounds(10, 3)] == [3, 4, 3]
    assert shooting_pieces(A_PAPER, sim.t) == 1  # a stable model: the whole record
    rec = closed_loop(130.0, 0.0)
    k = shooting_pieces(A_UNSTABLE, rec.t)  # e^(0.77 * 130) over the record: pieces of growth <= 1e3
    assert 10 <= k <= 20
    assert not simulate_model(A_UNSTABLE, B_MSD, rec.t, rec.u, rec.y).stable
    v = validate(A_UNSTABLE, B_MSD, rec.t, rec.u, rec.y)
    assert v.simulation.pieces == k and np.all(v.fit_percent > 99.0)
    assert v.as_dict()["pieces"] == k


def test_an_unstable_plant_in_closed_loop_is_refined_in_pieces():
    """A long closed-loop record of an open-loop unstable plant: the output-error search from the
    least-squares start runs in pieces (multiple shooting) and keeps the unstable truth; the
    verdict says the model is unstable, not that it fails to explain the record."""
    rec = closed_loop(130.0, 0.05)
    fr = fit(parse_config(with_truth(DEFAULTS, A_UNSTABLE, B_MSD)), rec)
    ref = fr.refinement
    assert ref.accepted and ref.pieces > 5 and "multiple shooting" in ref.message
    assert fr.errors(relative=True)["estimate"] < 0.03
    assert np.linalg.eigvals(fr.A_est).real.max() > 0.5
    assert fr.verdict.level == QUESTIONABLE and "unstable" in rules(fr)
    assert not {"fit", "initial-state"} & rules(fr)


def test_estimates_that_still_swing_over_the_averaging_window_are_questionable():
    """The observer path ([refine] output_error = false): gains ten times the paper's on its noisy
    record swing the estimates over the averaging window, and the verdict says so; on the
    noise-free record at the paper's gains they settle, and the rule is quiet."""
    from conftest import full_state_config

    noisy = paper_simulation(duration=200.0, noise=0.1, seed=1)
    d = full_state_config(gamma_A=400.0, gamma_B=10.0)
    d["refine"] = {"output_error": False}
    fr = fit(parse_config(d), Recording(noisy.t, noisy.u, noisy.y))
    assert "unsettled" in rules(fr) and fr.verdict.level != GOOD
    assert any("still swing over the averaging window" in r.message for r in fr.verdict.reasons)
    clean = paper_simulation(duration=200.0)
    d = full_state_config()
    d["refine"] = {"output_error": False}
    assert "unsettled" not in rules(fit(parse_config(d), Recording(clean.t, clean.u, clean.y)))


def lagged_sensors() -> Recording:
    """The paper's plant seen through sensors with a lag of their own (0.2 s), 1 % noise."""
    from scipy.signal import lfilter

    sim = paper_simulation(duration=100.0, noise=0.0)
    a = np.exp(-0.02 / 0.2)
    lagged = lfilter([1 - a], [1, -a], sim.y - sim.y[0], axis=0) + sim.y[0]
    y = lagged + 0.01 * sim.y.std(axis=0) * np.random.default_rng(4).standard_normal(sim.y.shape)
    return Recording(sim.t, sim.u, y)


def test_state_estimates_whose_innovations_are_coloured_are_questionable():
    """Sensors with a lag that the model does not have: the Kalman filter's innovations are
    coloured, and the verdict says the state bands do not hold. The same plant with white noise
    (test_a_good_fit_is_good) has no such reason."""
    fr = fit(parse_config(DEFAULTS), lagged_sensors())
    assert fr.states is not None and fr.states.checks()
    assert "states" in rules(fr) and fr.verdict.level != GOOD
    assert any("state estimates' checks fail" in r.message for r in fr.verdict.reasons)


def test_the_verdict_checks_the_states_without_their_smoother_and_bands():
    """The verdict looks at the noise covariances and the filter's innovations
    (FitResult.state_filter), not at the smoother and the bands (FitResult.states, left
    uncomputed): the same checks, and the same reason."""
    fr = fit(parse_config(DEFAULTS), lagged_sensors())
    reasons = fr.verdict.reasons
    assert "states" not in fr.__dict__ and "state_filter" in fr.__dict__
    st, sf = fr.states, fr.state_filter
    assert st.checks() and st.checks() == sf.checks() and (st.whiteness, st.nis_mean, st.nis_band) == (sf.whiteness, sf.nis_mean, sf.nis_band)
    assert np.array_equal(st.x_filtered, sf.x_filtered) and np.array_equal(st.process_noise, sf.process_noise)
    assert [r.message for r in reasons if r.rule == "states"] == ["the state estimates' checks fail: " + "; ".join(st.checks())]


def test_a_noise_free_record_does_not_question_the_states():
    """Without noise the innovations are rounding and their colour says nothing (the same
    exception as the residuals'): no 'states' reason."""
    sim = paper_simulation(duration=60.0, noise=0.0)
    fr = fit(parse_config(DEFAULTS), Recording(sim.t, sim.u, sim.y))
    assert fr.states is not None and fr.states.checks()  # coloured rounding
    assert "states" not in rules(fr)
