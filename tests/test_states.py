"""State estimates from the identified model (identify/kalman.py, identify/states.py): the
steady-gain shortcut against the sample-by-sample recursion, the noise covariances found by
maximum likelihood, the bands' coverage, the checks that fire on a wrong model, and the
outputs of a fit."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import A_PAPER, B_PAPER, full_state_config, paper_simulation
from test_cli import run_main, write_config

import adaptid
from adaptid.identify import kalman as km
from adaptid.identify.states import estimate_states
from adaptid.simulation.lti import discretize

H = 0.02


def plant(N=10001, Qc=np.diag([0.05, 0.2]), sd_v=(0.03, 0.05), p=2, seed=0):
    """The paper's plant with process noise of intensity Qc and measurement noise sd_v."""
    rng = np.random.default_rng(seed)
    t = np.arange(N) * H
    u = (np.sin(t) + np.sin(5 * t))[:, None]
    F, G0, G1 = discretize(A_PAPER, B_PAPER, H)
    L = np.linalg.cholesky(km.process_noise(A_PAPER, Qc, H) + 1e-300 * np.eye(2)) if np.any(Qc) else np.zeros((2, 2))
    x = np.zeros((N, 2))
    x[0] = [1.0, 5.0]
    for k in range(N - 1):
        x[k + 1] = F @ x[k] + G0 @ u[k] + G1 @ (u[k + 1] - u[k]) + L @ rng.standard_normal(2)
    y = x[:, :p] + rng.standard_normal((N, p)) * np.asarray(sd_v)[:p]
    return t, u, x, y


def test_process_noise_matches_its_integral():
    Qc = np.array([[0.3, 0.1], [0.1, 0.2]])
    s = np.linspace(0, H, 2001)
    from scipy.linalg import expm

    vals = np.array([expm(A_PAPER * a) @ Qc @ expm(A_PAPER * a).T for a in s])
    assert np.allclose(km.process_noise(A_PAPER, Qc, H), np.trapezoid(vals, s, axis=0), rtol=1e-6, atol=0)


@pytest.mark.parametrize("p", [2, 1])
def test_the_steady_gain_gives_the_sample_by_sample_filter_and_smoother(monkeypatch, p):
    t, u, x, y = plant(N=3000, p=p)
    R = np.diag([0.03, 0.05][:p]) ** 2
    args = (A_PAPER, B_PAPER, np.diag([0.05, 0.2]), R, t, u, y, np.zeros(2), 30 * np.eye(2))
    fast = km.kalman(*args)
    assert fast.settled_at < 1000
    monkeypatch.setattr(km, "SETTLED", -1.0)  # never steady: every sample by the covariance recursion
    monkeypatch.setattr(km, "_transient", lambda *a: None)  # ... sample by sample, not the closed form
    slow = km.kalman(*args)
    assert slow.settled_at == len(t)
    for a, b in ((fast.x_filtered, slow.x_filtered), (fast.x_smoothed, slow.x_smoothed), (fast.innovations, slow.innovations)):
        assert np.abs(a - b).max() <= 1e-11 * np.abs(b).max()
    assert np.allclose(fast.P_smoothed, slow.P_smoothed, rtol=1e-10, atol=0)
    assert np.abs(fast.nis - slow.nis).max() <= 1e-10 * slow.nis.max() and abs(fast.neg2_loglik - slow.neg2_loglik) <= 1e-10 * abs(slow.neg2_loglik)


def textbook_kalman(A, B, Qc, R, t, u, y, x0, P0):
    """The Kalman filter and RTS smoother as the textbook writes them, every sample by itself
    (the forcing and Q_d of kalman.py, linear hold): x_(k|k), its variances, x_(k|N), its
    variances, the innovations and the NIS."""
    N, n, p = len(t), A.shape[0], y.shape[1]
    C = np.eye(n)[:p]
    F, w, h = km._forcing(A, B, t, u, "linear")
    if h is None:
        Fs, which, lengths = F
        F_of, Q_of = (lambda k: Fs[which[k]]), (lambda k: km.process_noise(A, Qc, lengths[which[k]]))
    else:
        Qd = km.process_noise(A, Qc, h)
        F_of, Q_of = (lambda k: F), (lambda k: Qd)
    xf, Pf, xp, Pp, nu, nis = [], [], [], [], [], []
    x, P = x0, P0
    for k in range(N):
        if k:
            x = F_of(k - 1) @ xf[-1] + w[k - 1]
            P = F_of(k - 1) @ Pf[-1] @ F_of(k - 1).T + Q_of(k - 1)
        S = C @ P @ C.T + R
        K = P @ C.T @ np.linalg.inv(S)
        xp.append(x), Pp.append(P), nu.append(y[k] - C @ x), nis.append(nu[-1] @ np.linalg.inv(S) @ nu[-1])
        xf.append(x + K @ nu[-1]), Pf.append((np.eye(n) - K @ C) @ P)
    xs, Ps = [xf[-1]], [Pf[-1]]
    for k in range(N - 2, -1, -1):
        J = Pf[k] @ F_of(k).T @ np.linalg.inv(Pp[k + 1])
        xs.insert(0, xf[k] + J @ (xs[0] - xp[k + 1]))
        Ps.insert(0, Pf[k] + J @ (Ps[0] - Pp[k + 1]) @ J.T)
    diag = lambda Ms: np.array([np.diag(M) for M in Ms])  # noqa: E731
    return np.array(xf), diag(Pf), np.array(xs), diag(Ps), np.array(nu), np.array(nis)


@pytest.mark.parametrize("case", ["measured", "x1 measured", "unstable", "three states", "non-uniform", "never steady"])
def test_the_filter_and_smoother_are_the_textbook_ones(monkeypatch, case):
    """The closed-form covariances and the steady gain's recursion give the textbook filter and
    smoother, sample by sample, to 1e-9 (each state's largest value)."""
    rng = np.random.default_rng(3)
    A, B, p, N = A_PAPER, B_PAPER, 2, 400
    t = np.arange(N) * H
    if case == "unstable":
        A = np.array([[0.1, 1.0], [-4.0, 0.05]])
    if case == "three states":
        A, B = np.diag([-0.05, -3.0, -20.0]) + 0.3 * rng.standard_normal((3, 3)), rng.standard_normal((3, 1))
    if case == "non-uniform":
        t = np.sort(rng.choice(np.arange(2 * N) * H / 2, N, replace=False))
    if case == "never steady":
        monkeypatch.setattr(km, "SETTLED", -1.0)  # the closed form over the whole record
    n = A.shape[0]
    p = 1 if case in ("x1 measured", "unstable") else 2
    u = np.sin(t)[:, None] + np.sin(5 * t)[:, None]
    y = np.cumsum(rng.standard_normal((N, p)), axis=0) * 0.05
    args = (A, B, np.diag(np.geomspace(0.01, 0.2, n)), np.diag([0.03, 0.05][:p]) ** 2, t, u, y, np.zeros(n), 4 * np.eye(n))
    run = km.kalman(*args, hold="linear")
    assert (run.settled_at < N) == (case not in ("non-uniform", "never steady"))
    for got, want in zip((run.x_filtered, run.P_filtered, run.x_smoothed, run.P_smoothed, run.innovations, run.nis), textbook_kalman(*args)):
        assert np.all(np.abs(got - want) <= 1e-9 * np.abs(want).max(axis=0)), np.abs(got - want).max(axis=0) / np.abs(want).max(axis=0)
    states = km.kalman(*args, hold="linear", variances=False)
    assert states.P_smoothed is None and np.array_equal(states.x_smoothed, run.x_smoothed)
    later = km.smoothed(km.kalman(*args, hold="linear", smooth=False))
    assert np.array_equal(later.x_smoothed, run.x_smoothed) and np.array_equal(later.P_smoothed, run.P_smoothed)


def test_the_gain_settles_on_tiny_measurement_noise(monkeypatch):
    """Measurement noise of 1e-10 of the states' (a noise-free record's estimate): the filtered
    covariance, a difference of nearly equal matrices sample by sample, changes by its rounding
    and never settled; from the steady solution it settles within a few samples, and the
    states are the loop's."""
    t, u, x, y = plant(N=2000, Qc=np.diag([1e-10, 1e-10]), sd_v=(1e-10, 1e-10))
    args = (A_PAPER, B_PAPER, np.diag([1e-10, 3e-10]), np.diag([1e-20, 3e-20]), t, u, y, np.zeros(2), np.diag([0.3, 0.2]))
    fast = km.kalman(*args)
    monkeypatch.setattr(km, "_transient", lambda *a: None)
    slow = km.kalman(*args)
    assert fast.settled_at < 20 and slow.settled_at == len(t)
    for a, b in ((fast.x_filtered, slow.x_filtered), (fast.x_smoothed, slow.x_smoothed)):
        assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max()


@pytest.mark.parametrize("q", [1e-4, 1e-2, 1.0])
def test_the_riccati_solutions_are_scipys(q):
    """The doubling algorithm, and Newton's method from the solution of a nearby equation (the
    likelihood search's), give scipy's solution of the Riccati equation to 1e-10; Newton's
    method refuses a start whose gain does not stabilize (the doubling then)."""
    from scipy.linalg import solve_discrete_are

    rng = np.random.default_rng(5)
    for A, p in ((A_PAPER, 2), (A_PAPER, 1), (np.diag([-0.5, -3.0, -8.0]) + 0.1 * rng.standard_normal((3, 3)), 2),
                 (np.array([[0.1, 1.0], [-4.0, 0.05]]), 1)):  # the last one unstable
        n = A.shape[0]
        F = discretize(A, np.zeros((n, 1)), H)[0]
        Qd, R = km.process_noise(A, q * np.eye(n), H), 1e-3 * np.eye(p)
        ref = solve_discrete_are(F.T, np.eye(n)[:p].T, Qd, R)
        P = km.steady_prediction_covariance(F, Qd, R)
        assert np.abs(P - ref).max() <= 1e-10 * np.abs(ref).max()
        near = km.steady_prediction_covariance(F, 1.5 * Qd, 0.7 * R)
        newton = km._newton_riccati(F, Qd, R, near)
        assert newton is not None and np.abs(newton - ref).max() <= 1e-10 * np.abs(ref).max()
        assert np.abs(km.steady_prediction_covariance(F, Qd, R, start=near) - ref).max() <= 1e-10 * np.abs(ref).max()
    F = discretize(np.array([[0.1, 1.0], [-4.0, 0.05]]), np.zeros((2, 1)), H)[0]
    Qd, R = km.process_noise(A_PAPER, q * np.eye(2), H), 1e-3 * np.eye(1)
    assert km._newton_riccati(F, Qd, R, np.zeros((2, 2))) is None  # no gain: F itself, unstable
    assert np.allclose(km.steady_prediction_covariance(F, Qd, R, start=np.zeros((2, 2))), solve_discrete_are(F.T, np.eye(2)[:1].T, Qd, R), rtol=1e-10)


def test_the_likelihood_is_the_steady_filters():
    """-2 log L / N of the likelihood search: the steady-state filter (scipy's Riccati solution)
    run sample by sample from the first predicted state."""
    from scipy.linalg import solve_discrete_are

    t, u, x, y = plant(N=1500, p=1)
    Qc, R, x0 = np.diag([0.05, 0.2]), np.diag([0.03**2]), np.array([0.9, 5.2])
    F, w, h = km._forcing(A_PAPER, B_PAPER, t, u, "linear")
    Qd = km.process_noise(A_PAPER, Qc, h)
    P = solve_discrete_are(F.T, np.eye(2)[:1].T, Qd, R)
    S = P[:1, :1] + R
    K = P[:, :1] @ np.linalg.inv(S)
    xp, total = x0, 0.0
    for k in range(len(t)):
        nu = y[k] - xp[:1]
        total += float(nu @ np.linalg.solve(S, nu))
        if k < len(t) - 1:
            xp = F @ (xp + K @ nu) + w[k]
    want = np.log(np.linalg.det(S)) + total / len(t)
    f = km.SteadyLikelihood(A_PAPER, B_PAPER, t, u, y, x0, "linear")
    assert abs(f(Qd, R) - want) <= 1e-10 * abs(want)
    assert abs(f(1.3 * Qd, R) - km.steady_neg2_loglik(A_PAPER, B_PAPER, 1.3 * Qc, R, t, u, y, x0, "linear")) <= 1e-12 * abs(want)  # from the last solution


def test_the_states_come_in_two_parts(monkeypatch):
    """filter_states (what the checks need) and complete_states give estimate_states, the bands'
    runs (the process noise the test left out, here forced, and the parameters' term) included."""
    import adaptid.identify.states as S
    from adaptid.identify.states import complete_states, filter_states
    from adaptid.model.structure import ModelStructure

    monkeypatch.setattr(S, "PROCESS_P", 0.0)
    t, u, x, y = plant(N=2000)
    mdl = ModelStructure(n=2, m=1, p=2, A=np.zeros((2, 2)), B=np.zeros((2, 1)), unknown_A=np.ones((2, 2), bool), unknown_B=np.ones((2, 1), bool))
    theta = mdl.theta_of(A_PAPER, B_PAPER)
    params = (theta, np.diag((0.02 * np.abs(theta)) ** 2), mdl.matrices_of)
    whole = estimate_states(A_PAPER, B_PAPER, t, u, y, hold="linear", parameters=params)
    first = filter_states(A_PAPER, B_PAPER, t, u, y, hold="linear", parameters=params)
    assert first.checks() == whole.checks() and (first.whiteness, first.nis_mean, first.nis_band) == (whole.whiteness, whole.nis_mean, whole.nis_band)
    assert np.array_equal(first.x_filtered, whole.x_filtered) and np.array_equal(first.process_noise, whole.process_noise)
    both = complete_states(first)
    for name in ("x_filtered", "sd_filtered", "x_smoothed", "sd_smoothed", "innovations", "nis"):
        assert np.array_equal(getattr(both, name), getattr(whole, name)), name
    assert both.parameters_included and first.bands is not None and both.as_dict() == whole.as_dict()


def test_noise_found_by_maximum_likelihood_and_bands_that_hold():
    t, u, x, y = plant()
    st = estimate_states(A_PAPER, B_PAPER, t, u, y, hold="linear")
    assert st.noise_source == "estimated"
    assert np.allclose(np.diag(st.process_noise), [0.05, 0.2], rtol=0.3)
    assert np.allclose(np.sqrt(np.diag(st.measurement_noise)), [0.03, 0.05], rtol=0.1)
    assert st.white and st.consistent and st.checks() == []
    half = slice(len(t) // 2, None)
    raw = np.sqrt(np.mean((y - x)[half] ** 2, axis=0))
    filt = np.sqrt(np.mean((st.x_filtered - x)[half] ** 2, axis=0))
    smooth = np.sqrt(np.mean((st.x_smoothed - x)[half] ** 2, axis=0))
    assert np.all(smooth < filt) and np.all(filt < raw)
    for xe, sd in ((st.x_filtered, st.sd_filtered), (st.x_smoothed, st.sd_smoothed)):
        cover = np.mean(np.abs(xe - x) <= 1.96 * sd, axis=0)
        assert np.all((cover > 0.92) & (cover < 0.98)), cover


def test_no_process_noise_is_kept_without_evidence_and_the_bands_still_hold_it(monkeypatch):
    """Without process noise the likelihood's small optimum is not kept (the estimate is the
    model's); where the test leaves a real process noise out (here forced, PROCESS_P = 0), the
    estimate is the filter without it and the bands are the filter's with it."""
    import adaptid.identify.states as S

    t, u, x, y = plant(N=4000, Qc=np.zeros((2, 2)), sd_v=(0.05, 0.05))
    st = estimate_states(A_PAPER, B_PAPER, t, u, y, hold="linear")
    assert np.all(np.diag(st.process_noise) < 1e-10) and st.checks() == []
    t, u, x, y = plant(N=4000)
    kept = estimate_states(A_PAPER, B_PAPER, t, u, y, hold="linear")
    assert np.all(np.diag(kept.process_noise) > 1e-3)
    assert np.all(np.diag(kept.process_noise_bands) >= np.diag(kept.process_noise))  # each state's bound: at least the estimate
    monkeypatch.setattr(S, "PROCESS_P", 0.0)  # the test keeps no process noise
    left = estimate_states(A_PAPER, B_PAPER, t, u, y, hold="linear")
    assert np.all(np.diag(left.process_noise) < 1e-10)
    assert np.all(np.diag(left.process_noise_bands) >= np.diag(kept.process_noise) * (1 - 1e-6))  # at least the noise found
    # the bands: the larger of the two filters' variances (without a parameters' term)
    assert np.all(left.sd_smoothed >= kept.sd_smoothed * (1 - 1e-9))
    assert np.median(left.sd_smoothed / kept.sd_smoothed) < 1 + 1e-6
    assert not np.allclose(left.x_smoothed, kept.x_smoothed)
    assert left.as_dict()["process_noise_of_the_bands_diagonal"] is not None


def test_the_parameters_term_and_the_bands_process_noise_count_once(monkeypatch):
    """Both explain the same error of the model: the bands take the larger addition, not the sum."""
    import adaptid.identify.states as S
    from adaptid.model.structure import ModelStructure

    t, u, x, y = plant(N=3000)
    mdl = ModelStructure(n=2, m=1, p=2, A=np.zeros((2, 2)), B=np.zeros((2, 1)), unknown_A=np.ones((2, 2), bool), unknown_B=np.ones((2, 1), bool))
    theta = mdl.theta_of(A_PAPER, B_PAPER)
    params = (theta, np.diag((0.02 * np.abs(theta)) ** 2), mdl.matrices_of)
    monkeypatch.setattr(S, "PROCESS_P", 0.0)  # the process noise found goes to the bands
    both = estimate_states(A_PAPER, B_PAPER, t, u, y, hold="linear", parameters=params)
    bands = estimate_states(A_PAPER, B_PAPER, t, u, y, hold="linear")
    Q, R = both.process_noise, both.measurement_noise
    par = estimate_states(A_PAPER, B_PAPER, t, u, y, hold="linear", process_noise=Q, measurement_noise=R, parameters=params)
    own = estimate_states(A_PAPER, B_PAPER, t, u, y, hold="linear", process_noise=Q, measurement_noise=R)
    assert both.parameters_included and both.process_noise_bands is not None
    expect = own.sd_smoothed**2 + np.maximum(bands.sd_smoothed**2 - own.sd_smoothed**2, par.sd_smoothed**2 - own.sd_smoothed**2)
    np.testing.assert_allclose(both.sd_smoothed**2, expect, rtol=1e-9)
    assert np.any(both.sd_smoothed**2 < bands.sd_smoothed**2 + par.sd_smoothed**2 - own.sd_smoothed**2 - 1e-12)


def test_the_parameters_term_is_the_first_order_variance_even_for_wide_uncertainty():
    """S cov S^T with S the states' derivative in each entry: with standard deviations of 30 %
    of each entry (a step of one of them is far outside the linear range) the term is the one
    of the derivative by a central difference 1e-5 standard deviations wide, to 1 %."""
    from adaptid.model.structure import ModelStructure

    t, u, x, y = plant(N=2000, Qc=np.zeros((2, 2)))
    mdl = ModelStructure(n=2, m=1, p=2, A=np.zeros((2, 2)), B=np.zeros((2, 1)), unknown_A=np.ones((2, 2), bool), unknown_B=np.ones((2, 1), bool))
    theta = mdl.theta_of(A_PAPER, B_PAPER)  # the filter measures x1 only: the unmeasured x2 depends on every entry
    sd = 0.3 * np.abs(theta)
    noise = {"process_noise": [1e-6, 1e-6], "measurement_noise": [0.03**2]}
    own = estimate_states(A_PAPER, B_PAPER, t, u, y[:, :1], hold="linear", **noise)
    with_par = estimate_states(A_PAPER, B_PAPER, t, u, y[:, :1], hold="linear", parameters=(theta, np.diag(sd**2), mdl.matrices_of), **noise)
    expect = np.zeros_like(own.x_smoothed)
    for j in range(len(theta)):
        step = 1e-5 * sd[j]
        moved = [estimate_states(*mdl.matrices_of(theta + sign * step * np.eye(len(theta))[j]), t, u, y[:, :1], hold="linear", **noise).x_smoothed
                 for sign in (1.0, -1.0)]
        expect += (sd[j] * (moved[0] - moved[1]) / (2 * step)) ** 2
    got = with_par.sd_smoothed**2 - own.sd_smoothed**2
    np.testing.assert_allclose(got.mean(axis=0), expect.mean(axis=0), rtol=1e-2)


def test_an_unmeasured_state_is_estimated_with_its_band():
    t, u, x, y = plant(p=1)
    st = estimate_states(A_PAPER, B_PAPER, t, u, y, hold="linear")
    cover = np.mean(np.abs(st.x_smoothed[:, 1] - x[:, 1]) <= 1.96 * st.sd_smoothed[:, 1])
    assert 0.92 < cover < 0.98
    assert np.all(st.sd_smoothed[:, 1] > st.sd_smoothed[:, 0])  # the one not measured is known less well


def test_given_noise_is_used_as_given():
    t, u, x, y = plant(N=2000)
    st = estimate_states(A_PAPER, B_PAPER, t, u, y, hold="linear", process_noise=[0.05, 0.2], measurement_noise=[0.03**2, 0.05**2])
    assert st.noise_source == "given" and np.array_equal(np.diag(st.process_noise), [0.05, 0.2])
    with pytest.raises(ValueError, match="process_noise: a symmetric positive semi-definite"):
        estimate_states(A_PAPER, B_PAPER, t, u, y, process_noise=[-1.0, 0.2])
    with pytest.raises(ValueError, match="measurement_noise"):
        estimate_states(A_PAPER, B_PAPER, t, u, y, measurement_noise=np.eye(3))


def test_a_wrong_model_fails_the_checks():
    """A model 30 % off in A: the innovations are coloured and the check says so."""
    t, u, x, y = plant(Qc=np.zeros((2, 2)), sd_v=(0.01, 0.01))
    st = estimate_states(A_PAPER * 1.3, B_PAPER, t, u, y, hold="linear")
    assert not st.white and any("not white" in c for c in st.checks())


def test_a_non_uniform_grid_runs_the_loop():
    t, u, x, y = plant(N=2001)
    keep = np.ones(len(t), bool)
    keep[np.random.default_rng(3).choice(np.arange(1, len(t) - 1), 300, replace=False)] = False
    st = estimate_states(A_PAPER, B_PAPER, t[keep], u[keep], y[keep], hold="linear")
    assert st.settled_at == keep.sum()  # no steady gain on a non-uniform grid
    cover = np.mean(np.abs(st.x_smoothed - x[keep]) <= 1.96 * st.sd_smoothed)
    assert 0.9 < cover < 0.99 and st.consistent


def test_a_fit_gives_its_states_beside_the_observers(tmp_path, capsys):
    """The default pipeline's states: better than the observer's x^ and than the measurement
    itself; the trajectories and estimates.json carry them."""
    sim = paper_simulation(duration=100.0, noise=0.05)
    cfg = full_state_config()
    cfg.pop("observer"), cfg.pop("prefilter"), cfg.pop("passes")
    fr = adaptid.fit(adaptid.parse_config(cfg), adaptid.Recording(sim.t, sim.u, sim.y))
    st = fr.states
    x = sim.x[fr.prefiltered.keep][: fr.result.samples]
    half = fr.result.t >= fr.result.t[0] + 0.5 * (fr.result.t[-1] - fr.result.t[0])
    err = lambda xe: np.sqrt(np.mean((xe[half] - x[half]) ** 2))  # noqa: E731
    y = sim.y[fr.prefiltered.keep][: fr.result.samples]
    assert err(st.x_smoothed) < 0.3 * err(fr.result.x_hat) and err(st.x_smoothed) < 0.3 * err(y)
    assert st.parameters_included == (fr.refinement is not None and fr.refinement.accepted and fr.refinement.covariance is not None)
    path = write_config(tmp_path / "c.toml", cfg)
    data = tmp_path / "rec.csv"
    from adaptid.inputs.recording import write_csv

    write_csv(data, ["t", "u", "x1", "x2"], [sim.t[:, None], sim.u, sim.y])
    code, out, err_ = run_main(["fit", str(path), "--data", str(data), "--out", str(tmp_path / "o"), "--no-plots"], capsys)
    assert code == 0, err_
    head = (tmp_path / "o" / "trajectories.csv").read_text().splitlines()[0].split(",")
    for c in ("x1_filtered", "x2_filtered_sd", "x2_smoothed", "x1_smoothed_sd", "innovation_x2"):
        assert c in head
    doc = json.loads((tmp_path / "o" / "estimates.json").read_text())["states"]
    assert doc["noise_source"] == "estimated" and len(doc["process_noise_diagonal"]) == 2 and doc["checks"] == []


def test_validate_gives_the_states_of_another_record(tmp_path, capsys):
    """`adaptid validate --out` writes the held-out record's filtered and smoothed states
    (states.csv) with the fit's noise covariances."""
    from adaptid.inputs.recording import write_csv

    cfg = full_state_config()
    cfg.pop("observer"), cfg.pop("prefilter"), cfg.pop("passes")
    path = write_config(tmp_path / "c.toml", cfg)
    for name, seed in (("fit.csv", 0), ("other.csv", 1)):
        sim = paper_simulation(duration=60.0, noise=0.03, seed=seed)
        write_csv(tmp_path / name, ["t", "u", "x1", "x2"], [sim.t[:, None], sim.u, sim.y])
    code, out, err = run_main(["fit", str(path), "--data", str(tmp_path / "fit.csv"), "--out", str(tmp_path / "f"), "--no-plots"], capsys)
    assert code == 0, err
    code, out, err = run_main(["validate", str(path), "--estimates", str(tmp_path / "f"), "--data", str(tmp_path / "other.csv"),
                               "--out", str(tmp_path / "v")], capsys)
    assert code == 0, err
    assert "states: Kalman filter and RTS smoother of these estimates, the noise of the fit" in out
    rows = (tmp_path / "v" / "states.csv").read_text().splitlines()
    assert rows[0].split(",")[:2] == ["t", "x1_filtered"] and len(rows) - 1 == len(sim.t)
    doc = json.loads((tmp_path / "v" / "validation.json").read_text())["states"]
    fitted = json.loads((tmp_path / "f" / "estimates.json").read_text())["states"]
    assert doc["noise_source"] == "given" and doc["process_noise_diagonal"] == fitted["process_noise_diagonal"]
    assert (tmp_path / "v" / "kalman_states.png").is_file()
    x_s = np.loadtxt(tmp_path / "v" / "states.csv", delimiter=",", skiprows=1)[:, 5:7]
    assert np.sqrt(np.mean((x_s - sim.x) ** 2)) < 0.3 * 0.03 * np.std(sim.y)  # well below the measurement noise


def test_a_model_of_twenty_states_gets_its_states_with_shared_noise_factors():
    """Above SHARED_ABOVE states the likelihood searches one factor for Q_c and one for R."""
    import adaptid.identify.states as S

    n, m, N = 20, 2, 3000
    rng = np.random.default_rng(0)
    M = rng.standard_normal((n, n))
    A = M - (np.abs(np.linalg.eigvals(M)).max() + 0.5) * np.eye(n)
    B = rng.standard_normal((n, m))
    t = np.arange(N) * H
    u = np.column_stack([np.sin(t * (j + 1)) + np.sin(3.1 * t * (j + 1)) for j in range(m)])
    F, G0, G1 = discretize(A, B, H)
    x = np.zeros((N, n))
    for k in range(N - 1):
        x[k + 1] = F @ x[k] + G0 @ u[k] + G1 @ (u[k + 1] - u[k])
    sd = 0.02 * np.std(x, axis=0)
    y = x + sd * rng.standard_normal((N, n))
    assert n > S.SHARED_ABOVE and n <= S.MAX_STATES
    st = estimate_states(A, B, t, u, y, hold="linear")
    R = np.diag(st.measurement_noise)
    ratio = R / sd**2
    assert np.allclose(ratio, ratio[0], rtol=0.5)  # one factor on the fourth-difference reference
    assert np.all((ratio > 0.5) & (ratio < 2.0))
    late = slice(N // 2, None)
    assert np.sqrt(np.mean((st.x_smoothed[late] - x[late]) ** 2)) < 0.5 * np.sqrt(np.mean((y[late] - x[late]) ** 2))
    assert st.checks() == []


def test_the_bands_process_noise_is_each_states_profile_bound():
    """Each state's process noise in the bands is raised from the likelihood's maximum until
    -2 log L of the search's samples rises by min(BANDS_CRIT, LR): just there, not beyond."""
    import adaptid.identify.states as S
    from adaptid.identify.kalman import kalman

    t, u, x, y = plant(N=3000)
    sf = S.filter_states(A_PAPER, B_PAPER, t, u, y, hold="linear")
    b = sf.bands
    assert b is not None and b.start == 0 and b.ratio > 0
    crit = min(b.ratio, S.BANDS_CRIT)
    A, B, u_, y_, hold, x0, P0, _ = sf.model
    bound = S._profile_bounds(A, B, t, u_, y_, b.x0, P0, hold, b, crit)
    q_ml = np.diag(b.Q)
    assert np.all(bound >= q_ml)

    def excess(q):
        return len(t) * (kalman(A, B, np.diag(q), b.R, t, u_, y_, b.x0, P0, hold=hold, smooth=False).neg2_loglik
                         - kalman(A, B, np.diag(q_ml), b.R, t, u_, y_, b.x0, P0, hold=hold, smooth=False).neg2_loglik)

    for i in range(2):
        at, past = q_ml.copy(), q_ml.copy()
        at[i], past[i] = bound[i], bound[i] * 1.05
        assert excess(at) <= crit + 0.3 and excess(past) > crit - 0.3  # the steady filter's criterion against the full one
    st = S.complete_states(sf)
    np.testing.assert_allclose(np.diag(st.process_noise_bands), bound)
    own = S.estimate_states(A_PAPER, B_PAPER, t, u, y, hold="linear", process_noise=sf.process_noise, measurement_noise=sf.measurement_noise)
    assert np.all(st.sd_smoothed >= own.sd_smoothed * (1 - 1e-9)) and np.median(st.sd_smoothed / own.sd_smoothed) > 1.001  # the bands widen
    np.testing.assert_array_equal(st.x_smoothed, own.x_smoothed)  # the estimates are the same
    assert np.all(S._profile_bounds(A, B, t, u_, y_, b.x0, P0, hold, b, 0.0) == q_ml)  # no evidence: the maximum itself
