"""The identified model against the data (validate.py) and the choice of the pass a fit returns."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import A_PAPER, B_PAPER, paper_simulation
from scipy.signal import StateSpace, lsim

from adaptid import Recording, fit, parse_config
from adaptid.errors import ConfigError
from adaptid.simulation.lti import fit_percent, simulate_model

A3 = np.array([[-0.5, 1.0, 0.0], [-1.0, -0.4, 0.3], [0.2, 0.0, -2.0]])
B3 = np.array([[1.0, 0.0], [0.0, 0.5], [0.3, 1.0]])


def reference(A, B, t, u, x0):
    """scipy's lsim with u linear between samples (exact for such inputs)."""
    n, m = B.shape
    _, _, x = lsim(StateSpace(A, B, np.eye(n), np.zeros((n, m))), u, t, X0=x0, interp=True)
    return x


def piecewise_linear_input(t, m, seed=0):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(scale=0.2, size=(len(t), m)), axis=0)


def test_uniform_grid_matches_lsim_and_recovers_x0():
    t = np.arange(3001) * 0.01
    u = piecewise_linear_input(t, 2)
    x0 = np.array([1.0, -2.0, 0.5])
    x = reference(A3, B3, t, u, x0)
    sim = simulate_model(A3, B3, t, u, y=x)
    assert sim.stable
    np.testing.assert_allclose(sim.x0, x0, atol=1e-9)
    assert np.abs(sim.x - x).max() < 1e-9
    np.testing.assert_allclose(sim.fit_percent(x), 100.0, atol=1e-6)
    assert sim.score(x) < 1e-18


def test_partial_measurement_recovers_the_unmeasured_initial_state():
    t = np.arange(4001) * 0.01
    u = piecewise_linear_input(t, 2, seed=1)
    x0 = np.array([0.3, 2.0, -1.0])
    x = reference(A3, B3, t, u, x0)
    sim = simulate_model(A3, B3, t, u, y=x[:, :1])  # only x1 measured; (A3, e1) is observable
    np.testing.assert_allclose(sim.x0, x0, atol=1e-7)
    assert sim.y.shape == (len(t), 1)


def test_non_uniform_samples_match_a_fine_uniform_simulation():
    rng = np.random.default_rng(3)
    fine = np.arange(20001) * 0.001  # the non-uniform times are a subset of the fine grid
    keep = np.sort(np.concatenate([[0, len(fine) - 1], rng.choice(np.arange(1, len(fine) - 1), 2500, replace=False)]))
    t = fine[keep]
    u = piecewise_linear_input(t, 2, seed=4)
    u_fine = np.column_stack([np.interp(fine, t, u[:, j]) for j in range(2)])  # the same input, linear between t
    x0 = np.array([1.0, 0.0, -1.0])
    x = reference(A3, B3, fine, u_fine, x0)[keep]
    sim = simulate_model(A3, B3, t, u, x0=x0)
    assert np.abs(sim.x - x).max() < 1e-8


def test_an_unstable_model_scores_infinitely_bad():
    t = np.arange(20001) * 0.01
    u = np.sin(t)[:, None]
    sim = simulate_model(np.array([[0.5]]), np.array([[1.0]]), t, u, y=np.zeros((len(t), 1)))
    assert not sim.stable and sim.score(np.zeros((len(t), 1))) == np.inf
    assert np.isnan(sim.y).all()


def test_fit_percent_is_zero_for_the_mean_and_100_for_exact():
    y = np.column_stack([np.sin(np.arange(100.0)), np.cos(np.arange(100.0))])
    np.testing.assert_allclose(fit_percent(y, y), 100.0)
    np.testing.assert_allclose(fit_percent(y, np.broadcast_to(y.mean(axis=0), y.shape)), 0.0, atol=1e-12)


def paper_config(**passes):
    d = {
        "model": {"n": 2, "m": 1, "p": 2, "A": [[0.0, 0.0], [0.0, 0.0]], "B": [[0.0], [0.0]]},
        "truth": {"A": A_PAPER.tolist(), "B": B_PAPER.tolist()},
    }
    if passes:
        d["passes"] = passes
    return parse_config(d)


def test_the_pass_returned_is_the_one_whose_model_fits_best():
    sim = paper_simulation(noise=0.1, seed=8)
    rec = Recording(sim.t, sim.u, sim.y)
    fr = fit(paper_config(tolerance=1e-12), rec)
    assert len(fr.passes) == 4
    scores = [p["output_error"] for p in fr.passes]
    chosen = [p["selected"] for p in fr.passes]
    assert chosen.count(True) == 1 and chosen.index(True) == int(np.argmin(scores))
    last = fit(paper_config(tolerance=1e-12, select="last"), rec)
    assert [p["selected"] for p in last.passes] == [False, False, False, True]
    # the returned estimates are the chosen pass's
    assert fr.errors()["average"] == pytest.approx(fr.passes[chosen.index(True)]["error"])


def test_later_passes_lower_the_gain():
    sim = paper_simulation(noise=0.1, seed=2)
    rec = Recording(sim.t, sim.u, sim.y)
    fr = fit(paper_config(tolerance=1e-12, select="last", gain_factor=1.0), rec)
    low = fit(paper_config(tolerance=1e-12, select="last", gain_factor=0.1), rec)
    # with a smaller gain the estimates move less within the last pass
    spread = lambda f: np.ptp(f.result.theta[len(f.result.theta) // 2 :], axis=0).max()  # noqa: E731
    assert spread(low) < 0.3 * spread(fr)


@pytest.mark.parametrize("bad,fragment", [({"gain_factor": 2.0}, "passes.gain_factor must be in (0, 1]"),
                                          ({"gain_factor": 0.0}, "passes.gain_factor"),
                                          ({"select": "best"}, "passes.select")])
def test_pass_options_are_checked(bad, fragment):
    with pytest.raises(ConfigError, match=fragment.replace("(", r"\(").replace("]", r"\]")):
        paper_config(**bad)


def test_validation_splits_a_record_at_its_time_gaps():
    """Validation data with a gap (the fit's rule: an interval 20 times the median) is simulated
    part by part, each from its own initial state, as a fit's segments; across the gap one
    simulation would integrate an input nobody recorded."""
    from adaptid.identify.validation import validate

    sim = paper_simulation(duration=40.0)
    keep = (sim.t < 15.0) | (sim.t >= 22.0)  # 7 s missing, and the state moved on meanwhile
    keep[-200] = False  # a short one too, under the rule: no gap
    t, u, y = sim.t[keep], sim.u[keep], sim.y[keep]
    v = validate(A_PAPER, B_PAPER, t, u, y)
    assert v.parts == 2 and v.simulation.pieces == 2 and v.as_dict()["parts"] == 2
    assert np.all(v.fit_percent > 99.0)
    across = simulate_model(A_PAPER, B_PAPER, t, u, y, hold="auto")  # one initial state across the gap
    assert np.all(fit_percent(y, across.y) < v.fit_percent - 1.0)
    one = validate(A_PAPER, B_PAPER, np.r_[t[:700], t[-1] + 100.0], np.vstack([u[:700], u[-1:]]),
                   np.vstack([y[:700], y[-1:]]))  # a last part of one sample
    assert one.parts == 2 and one.simulation.stable
