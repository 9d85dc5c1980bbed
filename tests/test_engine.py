"""The observer engine: truth recovery, integration, Lyapunov function, streaming."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import A_PAPER, B_PAPER, full_state_config, paper_simulation, partial_state_config

from adaptid import DataError, Recording, Truth, fit, make_observer, parse_config
from adaptid.model.design import design
from adaptid.observer.spec import EngineSpec
from adaptid.observer.observer import Observer
from adaptid.model.gains import gain_matrix
from adaptid.model.structure import ModelStructure


def paper_spec(integrator="rk4", robust=False):
    mdl = ModelStructure(2, 1, 2, np.zeros((2, 2)), np.zeros((2, 1)), "all", "all")
    d = design(mdl, Q=20.0, A_H=-10.0, sigma_A=4.5)
    return EngineSpec.from_design(d, gain_matrix(mdl, 40.0, 1.0), robust=robust, integrator=integrator)


def max_err(res, A=A_PAPER, B=B_PAPER):
    return max(np.abs(res.A_hat[-1] - A).max(), np.abs(res.B_hat[-1] - B).max())


def test_noise_free_truth_recovery_rk4(paper_noise_free):
    """Sec. II-G on the paper's system, 50 Hz, 200 s: |error| <= 1e-3 with RK4."""
    sim = paper_noise_free
    res = Observer(paper_spec("rk4")).run(sim.t, sim.y, sim.u)
    assert max_err(res) <= 1e-3
    # the state estimate converges to the state (e -> 0)
    assert np.abs(res.x_hat[-500:] - sim.x[-500:]).max() < 1e-3


def test_euler_shows_its_bias(paper_noise_free):
    """Forward Euler with the signals held at the sample is biased (NOTES §2)."""
    sim = paper_noise_free
    res = Observer(paper_spec("euler")).run(sim.t, sim.y, sim.u)
    assert 0.05 < max_err(res) < 0.5
    assert res.A_hat[-1, 0, 0] < -1.05  # A[1,1] drifts to about -1.11


def test_lyapunov_non_increasing_noise_free(paper_noise_free):
    """V(t) of Eq. (8) is non-increasing without noise, up to integration error."""
    sim = paper_noise_free
    res = Observer(paper_spec()).run(sim.t, sim.y, sim.u, truth=Truth(A_PAPER, B_PAPER))
    V = res.V
    assert V[0] == pytest.approx(26.0 + 22.0 / 40.0 + 5.0)  # e^T P e + tr(A~^T A~)/40 + tr(B~^T B~)/1
    assert np.diff(V).max() <= 1e-6 * V[0]
    assert V[-1] < 1e-5 * V[0]


def test_lyapunov_partial_state_without_coupling_term():
    """Eq. (23) is non-increasing when A_2 = 0 (then phi = 0 and the proof is exact)."""
    A = np.array([[-1.0, 0.0], [-4.0, -2.0]])
    from adaptid.simulation.signals import make_components
    from adaptid.simulation.truth import simulate

    t = np.arange(0, 200.0 + 1e-9, 0.02)
    comps = make_components([{"type": "sine", "omega": 1.0}, {"type": "sine", "omega": 5.0}], 1, 0, 200)
    sim = simulate(A, B_PAPER, comps, t, [1.0, 5.0], p=1)
    cfg = parse_config(partial_state_config(gamma_A=50.0, gamma_B=5.0) | {"truth": {"A": A.tolist(), "B": B_PAPER.tolist()}})
    cfg = _with_model_A(cfg, [[0.0, 0.0], [-4.0, -2.0]])
    fr = fit(cfg, Recording(sim.t, sim.u, sim.y), x_true=sim.x)
    V = fr.result.V
    assert V is not None
    assert np.diff(V).max() <= 1e-6 * V[0]
    assert abs(fr.A_hat[0, 0] + 1.0) < 1e-2 and abs(fr.B_hat[0, 0] - 1.0) < 1e-2


def _with_model_A(cfg, A):
    from dataclasses import replace

    m = cfg.model
    return replace(cfg, model=ModelStructure(m.n, m.m, m.p, np.array(A), m.B, m.unknown_A, m.unknown_B))


def test_streaming_equals_batch_exactly():
    sim = paper_simulation(duration=20.0, noise=0.1, seed=3)
    spec = paper_spec(robust=True)
    batch = Observer(spec).run(sim.t, sim.y, sim.u)
    obs = Observer(spec)
    xs, ths = [], []
    for k in range(len(sim.t)):
        out = obs.step(sim.t[k], sim.y[k], sim.u[k])
        xs.append(out.x_hat)
        ths.append(np.concatenate([out.A_hat.ravel(), out.B_hat.ravel()]))
    np.testing.assert_array_equal(np.array(xs), batch.x_hat)
    np.testing.assert_array_equal(np.array(ths), np.hstack([batch.A_hat.reshape(len(sim.t), -1), batch.B_hat.reshape(len(sim.t), -1)]))


def test_copy_and_state_resume_identically():
    sim = paper_simulation(duration=10.0, noise=0.1, seed=4)
    cfg = parse_config(full_state_config() | {"prefilter": {"method": "causal-butterworth", "cutoff_hz": 2.0}})
    obs = make_observer(cfg)
    half = len(sim.t) // 2
    for k in range(half):
        obs.step(sim.t[k], sim.y[k], sim.u[k])
    twin = obs.copy()
    state = obs.get_state()
    third = make_observer(cfg)
    third.set_state(state)
    outs = []
    for o in (obs, twin, third):
        for k in range(half, len(sim.t)):
            last = o.step(sim.t[k], sim.y[k], sim.u[k])
        outs.append(last)
    for o in outs[1:]:
        np.testing.assert_array_equal(o.x_hat, outs[0].x_hat)
        np.testing.assert_array_equal(o.A_hat, outs[0].A_hat)


def test_non_uniform_sample_times_recover_truth():
    rng = np.random.default_rng(0)
    dt = 0.02 * (0.5 + rng.random(10000))
    t = np.concatenate([[0.0], np.cumsum(dt)])
    t = t[t <= 200.0]
    sim = paper_simulation(t=t)
    res = Observer(paper_spec()).run(sim.t, sim.y, sim.u)
    assert max_err(res) <= 2e-3


def test_step_rejects_bad_samples():
    obs = Observer(paper_spec())
    obs.step(0.0, [1.0, 5.0], [0.0])
    with pytest.raises(DataError, match="must increase"):
        obs.step(0.0, [1.0, 5.0], [0.0])
    with pytest.raises(DataError, match="y must have 2 entries"):
        obs.step(0.1, [1.0], [0.0])
    with pytest.raises(DataError, match="not finite"):
        obs.step(0.1, [np.nan, 1.0], [0.0])


def test_noisy_estimates_stay_bounded():
    """With raw noisy measurements (sigma = 0.3, no prefilter) the errors stay
    bounded (Sec. II-F): after the initial transient they do not grow."""
    sim = paper_simulation(duration=400.0, noise=0.3, seed=11)
    theta_star = np.array([-1.0, 1.0, 1.0, -4.0, -2.0, 2.0])  # row-major over [A B]
    for robust in (True, False):
        res = Observer(paper_spec(robust=robust)).run(sim.t, sim.y, sim.u)
        assert np.all(np.isfinite(res.theta)) and np.all(np.isfinite(res.x_hat))
        err = np.abs(res.theta - theta_star).max(axis=1)
        windows = [err[(sim.t >= a) & (sim.t < a + 50.0)].max() for a in range(50, 400, 50)]
        assert max(windows) < 12.0
        assert windows[-1] <= 1.5 * windows[0]
        xerr = np.abs(res.x_hat - sim.x).max(axis=1)
        assert xerr[sim.t >= 50.0].max() < 2.0


def test_partial_state_coupling_recovers_truth_noise_free():
    """NOTES §4: with A_2 x^_2 kept in the observer the bias goes away."""
    sim = paper_simulation(p=1)
    cfg = parse_config(partial_state_config(gamma_A=100.0, gamma_B=10.0, coupling=True))
    fr = fit(cfg, Recording(sim.t, sim.u, sim.y))
    assert abs(fr.A_hat[0, 0] + 1.0) < 1e-4
    assert abs(fr.B_hat[0, 0] - 1.0) < 1e-4
    # and the paper's design leaves a bias (NOTES §4 table: -1.034, 1.048)
    paper = fit(parse_config(partial_state_config(gamma_A=100.0, gamma_B=10.0)), Recording(sim.t, sim.u, sim.y))
    assert paper.A_hat[0, 0] == pytest.approx(-1.034, abs=2e-3)
    assert paper.B_hat[0, 0] == pytest.approx(1.048, abs=2e-3)


def test_streaming_bad_time_leaves_the_causal_prefilter_untouched():
    """A repeated or decreasing time stamp is refused before the prefilter moves:
    the stream then goes on exactly as if the bad sample had never come."""
    sim = paper_simulation(duration=4.0, noise=0.1, seed=5)
    cfg = parse_config(full_state_config() | {"prefilter": {"method": "causal-butterworth", "cutoff_hz": 2.0}})
    for backend in ("c", "numpy"):
        clean, dirty = make_observer(cfg, backend=backend), make_observer(cfg, backend=backend)
        for k in range(len(sim.t)):
            a = clean.step(sim.t[k], sim.y[k], sim.u[k])
            b = dirty.step(sim.t[k], sim.y[k], sim.u[k])
            if k in (50, 120):
                for bad_t in (sim.t[k], sim.t[k] - 0.5):
                    with pytest.raises(DataError, match="must increase"):
                        dirty.step(bad_t, sim.y[k] + 3.0, sim.u[k])
        np.testing.assert_array_equal(a.x_hat, b.x_hat)
        np.testing.assert_array_equal(a.A_hat, b.A_hat)


def test_zero_order_hold_inputs_are_recovered():
    """PRBS inputs are piecewise constant: with input_hold = "zoh" RK4 holds u over
    each interval and the estimates are exact to O(h^2); linear interpolation of
    the jumps leaves an O(h) bias."""
    from adaptid.simulation.signals import make_components
    from adaptid.simulation.truth import simulate

    rng = np.random.default_rng(4)
    M = rng.standard_normal((3, 3))
    A = M - (np.linalg.eigvals(M).real.max() + 1) * np.eye(3)
    B = rng.standard_normal((3, 2))
    t = np.arange(20001) / 100.0
    comps = make_components([{"type": "prbs", "channel": 1, "hold": 0.2, "seed": 1}, {"type": "prbs", "channel": 2, "hold": 0.3, "seed": 2}], 2, 0, 200)
    sim = simulate(A, B, comps, t, np.zeros(3))
    errs = {}
    for hold in ("linear", "zoh"):
        cfg = parse_config(
            {
                "model": {"n": 3, "m": 2, "A": np.zeros((3, 3)).tolist(), "B": np.zeros((3, 2)).tolist()},
                "observer": {"A_H": -10.0, "Q": 20.0, "gamma_A": 25.0, "gamma_B": 25.0, "robust": False, "regressor_gain": "whiten", "input_hold": hold},
                "truth": {"A": A.tolist(), "B": B.tolist()},
            }
        )
        errs[hold] = fit(cfg, Recording(sim.t, sim.u, sim.y)).errors()["final"]
    assert errs["zoh"] < 2e-3
    assert errs["linear"] > 50 * errs["zoh"]


@pytest.mark.parametrize("backend", ["c", "numpy"])
def test_state_file_resume_is_identical(tmp_path, backend):
    """A stream saves its complete state to a file; a new observer resumes from it
    with results identical to the uninterrupted run (causal prefilter included)."""
    sim = paper_simulation(duration=20.0, noise=0.1, seed=6)
    cfg = parse_config(full_state_config(robust=True) | {"prefilter": {"method": "causal-butterworth", "cutoff_hz": 2.0}})
    whole = make_observer(cfg, backend=backend)
    first = make_observer(cfg, backend=backend)
    half = 437
    for k in range(len(sim.t)):
        a = whole.step(sim.t[k], sim.y[k], sim.u[k])
        if k < half:
            first.step(sim.t[k], sim.y[k], sim.u[k])
    path = tmp_path / "state.json"
    first.save_state(path)
    resumed = make_observer(cfg, backend=backend)
    resumed.load_state(path)
    for k in range(half, len(sim.t)):
        b = resumed.step(sim.t[k], sim.y[k], sim.u[k])
    np.testing.assert_array_equal(a.x_hat, b.x_hat)
    np.testing.assert_array_equal(a.A_hat, b.A_hat)
    other = make_observer(parse_config(full_state_config(robust=True, gamma_A=41.0) | {"prefilter": {"method": "causal-butterworth", "cutoff_hz": 2.0}}), backend=backend)
    with pytest.raises(DataError, match="another configuration"):
        other.load_state(path)
    path.write_text("{not json", encoding="utf-8")
    with pytest.raises(DataError, match="not an observer state file"):
        resumed.load_state(path)


@pytest.mark.parametrize("backend", ["c", "numpy"])
def test_divergence_keeps_the_trajectory_up_to_the_failing_sample(backend):
    from adaptid import DivergenceError

    sim = paper_simulation(duration=20.0)
    cfg = parse_config(full_state_config(A_H=-300.0, Q=600.0))
    with pytest.raises(DivergenceError) as ei:
        fit(cfg, Recording(sim.t, sim.u, sim.y), backend=backend)
    e = ei.value
    assert e.what is not None and " = " in e.what
    part = e.partial
    assert part is not None and not part.complete
    assert part.result.samples == e.index and np.all(np.isfinite(part.result.theta))
    assert part.stopped["reason"] == "diverged" and part.stopped["sample"] == e.index + 1
    assert sim.t[e.index] == pytest.approx(e.t)


def test_divergence_at_the_same_sample_in_both_backends():
    from adaptid import DivergenceError

    sim = paper_simulation(duration=20.0)
    cfg = parse_config(full_state_config(A_H=-300.0, Q=600.0))
    idx = []
    for backend in ("c", "numpy"):
        with pytest.raises(DivergenceError) as ei:
            fit(cfg, Recording(sim.t, sim.u, sim.y), backend=backend)
        idx.append((ei.value.index, ei.value.what.split(" = ")[0]))
    assert idx[0] == idx[1]


def test_a_state_file_fits_only_its_prefilter_and_every_damage_is_named(tmp_path):
    """The state of a stream under a 2 Hz causal prefilter does not resume under 5 Hz, under
    order 2 or under none; a damaged field (a wrong shape, a NaN, a missing key, a wrong type)
    is a one-line DataError naming the file and the field."""
    import json

    sim = paper_simulation(duration=4.0, noise=0.1, seed=6)
    base = full_state_config(robust=True)

    def observer(prefilter):
        return make_observer(parse_config(base | ({"prefilter": prefilter} if prefilter else {})))

    obs = observer({"method": "causal-butterworth", "cutoff_hz": 2.0, "order": 4})
    for k in range(50):
        obs.step(sim.t[k], sim.y[k], sim.u[k])
    path = tmp_path / "state.json"
    obs.save_state(path)
    for other, words in (({"method": "causal-butterworth", "cutoff_hz": 5.0, "order": 4}, "at 5 Hz"),
                         ({"method": "causal-butterworth", "cutoff_hz": 2.0, "order": 2}, "order 2"),
                         (None, "this configuration has none")):
        with pytest.raises(DataError, match="saved under the prefilter") as ei:
            observer(other).load_state(path)
        assert words in str(ei.value) and str(path) in str(ei.value)
    good = json.loads(path.read_text())
    same = observer({"method": "causal-butterworth", "cutoff_hz": 2.0, "order": 4})
    for change, words in ((lambda d: d["x_hat"].append(1.0), "x_hat must be a list of 2 numbers"),
                          (lambda d: d["theta"].__setitem__(0, float("nan")), "theta holds a value that is not finite"),
                          (lambda d: d.pop("last"), "no 'last'"),
                          (lambda d: d.__setitem__("t", "soon"), "t must be a finite number or null"),
                          (lambda d: d["prefilter"]["z"].pop(), "prefilter z must be 4 rows of 3 numbers"),
                          (lambda d: d["prefilter"].__setitem__("v", [1.0, 2.0, float("inf")]), "prefilter v holds a value that is not finite"),
                          (lambda d: d["last"].__setitem__(2, [1.0, 2.0]), "last[2] must be a list of 1 numbers")):
        d = json.loads(json.dumps(good))
        change(d)
        path.write_text(json.dumps(d))
        with pytest.raises(DataError, match="damaged observer state file") as ei:
            same.load_state(path)
        assert words in str(ei.value) and str(path) in str(ei.value) and "\n" not in str(ei.value)
    path.write_text(json.dumps(good))
    same.load_state(path)  # the undamaged file still resumes
    np.testing.assert_array_equal(same.theta, obs.theta)


def test_an_endless_state_file_is_refused_at_its_limit(tmp_path, monkeypatch):
    obs = make_observer(parse_config(full_state_config(robust=True)))
    monkeypatch.setenv("ADAPTID_MAX_READ_MB", "1")
    with pytest.raises(DataError, match=r"/dev/zero: larger than the 1 MiB read for a state file \(set ADAPTID_MAX_READ_MB"):
        obs.load_state("/dev/zero")
    big = tmp_path / "big.json"
    big.write_text(" " * (2 << 20) + "{}")
    with pytest.raises(DataError, match="larger than the 1 MiB"):
        obs.load_state(big)
    monkeypatch.delenv("ADAPTID_MAX_READ_MB")
    with pytest.raises(DataError, match="not an observer state file"):
        obs.load_state(big)  # within the default limit: read, and refused for what it holds
