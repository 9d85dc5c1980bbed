"""The online Kalman filter of the observer's current model (identify/online.py) and
`adaptid stream --filtered`: the C recursion against the sample-by-sample loop, the same
estimates however the stream is cut, the offline filter's estimates once the gain is steady,
a gap, and the bands on an adapting stream."""

from __future__ import annotations

import io

import numpy as np
import pytest
from conftest import A_PAPER, B_PAPER, full_state_config, partial_state_config, paper_simulation
from test_stream import csv_lines, run_cli, stream

from adaptid import parse_config
from adaptid.identify import online
from adaptid.identify.configure import make_observer
from adaptid.identify.kalman import kalman
from adaptid.identify.online import OnlineStates


def adapting(cfg_dict, noise=0.05, duration=100.0, p=2, seed=0, t=None):
    """A noisy record of the paper's plant and the observer's estimates along it."""
    cfg = parse_config(cfg_dict | {"prefilter": {"method": "none"}})
    sim = paper_simulation(duration=duration, noise=noise, p=p, seed=seed, t=t)
    obs = make_observer(cfg)
    xs, ths, *_ = obs.feed(sim.t, sim.y, sim.u)
    return cfg, sim, xs, ths


@pytest.mark.parametrize("which", ["full", "partial"])
def test_the_c_recursion_gives_the_python_loop(which):
    t = np.arange(5001) * 0.02
    t[3000:] += 1.0  # a gap of 1 s: a covariance step of its own
    t[4000:4100] += np.linspace(0, 2e-3, 100)  # jitter: intervals of their own with the steady gain
    cfg_d, p = (full_state_config(), 2) if which == "full" else (partial_state_config(), 1)
    cfg, sim, xs, ths = adapting(cfg_d, p=p, t=t)
    out = {}
    for backend in ("c", "numpy"):
        f = OnlineStates(cfg.model, backend=backend)
        out[backend] = f.feed(sim.t, sim.y, sim.u, ths, xs)
    for a, b in zip(out["c"], out["numpy"]):
        assert np.all(np.isfinite(a[1:])) and np.abs(a[1:] - b[1:]).max() <= 1e-12 * np.abs(b[1:]).max()
    assert np.isnan(out["c"][1][0]).all()  # the first sample's bands: unknown


def test_the_estimates_do_not_depend_on_how_the_stream_is_cut():
    cfg, sim, xs, ths = adapting(partial_state_config(), p=1, duration=60.0)
    whole = OnlineStates(cfg.model).feed(sim.t, sim.y, sim.u, ths, xs)
    f = OnlineStates(cfg.model)
    cuts = np.sort(np.random.default_rng(3).choice(np.arange(1, len(sim.t)), 300, replace=False))
    parts = [f.feed(sim.t[a:b], sim.y[a:b], sim.u[a:b], ths[a:b], xs[a:b]) for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(sim.t)])]
    for j in (0, 1):
        got = np.vstack([q[j] for q in parts])
        assert np.allclose(got[1:], whole[j][1:], rtol=0, atol=1e-12 * np.abs(whole[j][1:]).max())


def test_with_the_true_model_it_is_the_offline_filter_once_steady():
    """theta fixed at the truth and the noise given: the offline filter's x_(k|k) once its gain
    has settled (the online one is steady from the start)."""
    cfg, sim, xs, _ = adapting(partial_state_config(), p=1, duration=60.0)
    theta = np.tile(cfg.model.theta_of(A_PAPER, B_PAPER), (len(sim.t), 1))
    Qc, R = np.diag([1e-3, 1e-3]), np.array([[0.05**2]])
    f = OnlineStates(cfg.model, process_noise=np.diag(Qc), measurement_noise=np.diag(R))
    x_on, sd_on = f.feed(sim.t, sim.y, sim.u, theta, xs)
    run = kalman(A_PAPER, B_PAPER, Qc, R, sim.t, sim.u, sim.y, x_on[0], np.diag([1e-6, 25.0]), hold="linear", smooth=False)
    late = slice(len(sim.t) // 2, None)
    assert run.settled_at < len(sim.t) // 2
    assert np.abs(x_on[late] - run.x_filtered[late]).max() <= 1e-9 * np.abs(run.x_filtered).max()
    assert np.allclose(sd_on[late], np.sqrt(run.P_filtered[late]), rtol=1e-9)
    assert f.refreshes == 1 and f.q_scale == 1.0  # nothing moved, the noise given: one gain throughout


@pytest.mark.parametrize("which", ["full", "partial"])
def test_on_an_adapting_stream_the_bands_hold_and_the_noise_is_filtered(which):
    cfg_d, p = (full_state_config(robust=True), 2) if which == "full" else (partial_state_config(robust=True), 1)
    noise = 0.05
    cfg, sim, xs, ths = adapting(cfg_d, p=p, noise=noise, duration=200.0, seed=1)
    x, sd = OnlineStates(cfg.model).feed(sim.t, sim.y, sim.u, ths, xs)
    late = slice(len(sim.t) // 2, None)
    err = x[late] - sim.x[late]
    cover = np.mean(np.abs(err) <= 1.96 * sd[late], axis=0)
    assert np.all(cover >= 0.85) and np.all(cover <= 0.995), cover
    rmse = np.sqrt(np.mean(err**2, axis=0))
    assert np.all(rmse[:p] < 0.8 * noise), rmse  # the measured states: below the measurement noise


def test_process_noise_follows_the_innovations():
    """A model far from the plant: the innovations are too large for the reference noise, and
    the process noise grows until they are not."""
    cfg, sim, xs, ths = adapting(full_state_config(), duration=60.0)
    wrong = np.tile(cfg.model.theta_of(0.5 * A_PAPER, 2.0 * B_PAPER), (len(sim.t), 1))
    f = OnlineStates(cfg.model)
    x, sd = f.feed(sim.t, sim.y, sim.u, wrong, xs)
    assert f.q_scale > 10.0
    late = slice(len(sim.t) // 2, None)
    assert np.mean(np.abs(x[late] - sim.x[late]) <= 1.96 * sd[late]) >= 0.85


def test_bad_arguments_are_one_line_errors():
    cfg = parse_config(full_state_config())
    with pytest.raises(ValueError, match="hold"):
        OnlineStates(cfg.model, hold="cubic")
    with pytest.raises(ValueError, match="backend"):
        OnlineStates(cfg.model, backend="gpu")
    with pytest.raises(ValueError, match="process_noise"):
        OnlineStates(cfg.model, process_noise=[1.0, -1.0])


def test_stream_filtered_writes_the_filter_beside_the_observer(tmp_path):
    from test_cli import to_toml

    cfg_d = full_state_config()
    sim = paper_simulation(duration=20.0, noise=0.05)
    text = "\n".join(["t,u,x1,x2"] + csv_lines(sim)) + "\n"
    stats, out, err = stream(parse_config(cfg_d), text, filtered=True)
    head, *rows = out.splitlines()
    assert head.split(",")[-2:] == ["x_filtered1", "x_filtered2"] and head.count(",") == 2 + 2 + 6
    got = np.loadtxt(io.StringIO("\n".join(rows)), delimiter=",")
    cfg, sim2, xs, ths = adapting(cfg_d, t=sim.t, noise=0.05)
    want = OnlineStates(cfg.model).feed(sim.t, sim.y, sim.u, ths, xs)[0]
    assert np.allclose(got[:, -2:], want, rtol=1e-10, atol=1e-10)
    assert np.allclose(got[:, 1:3], xs, rtol=1e-10, atol=1e-10)
    path = tmp_path / "s.toml"
    path.write_text(to_toml(cfg_d), encoding="utf-8")
    r = run_cli(["stream", str(path), "--filtered", "--every", "5"], text)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == head and len(lines) == 1 + len(sim.t) // 5
    np.testing.assert_allclose(np.loadtxt(io.StringIO("\n".join(lines[1:])), delimiter=","), got[4::5], rtol=1e-11, atol=1e-12)


def test_refresh_points_are_counted_from_the_first_sample():
    pts = [g for g in range(1, 3 * online.GAIN_EVERY + 1) if online._refresh_point(g)]
    assert pts[:3] == [1, 2, 4] and pts[-3:] == [online.GAIN_EVERY, 2 * online.GAIN_EVERY, 3 * online.GAIN_EVERY]
    for g in range(3 * online.GAIN_EVERY):
        nxt = online._next_refresh_point(g)
        assert nxt > g and online._refresh_point(nxt) and not any(online._refresh_point(j) for j in range(g + 1, nxt))


def test_a_new_sample_rate_becomes_the_gains_interval():
    """50 Hz, then 200 Hz: once the last intervals are the new ones, the gain is refreshed for
    them and the filter goes on steady, finite and close to the truth."""
    t = np.concatenate([np.arange(3000) * 0.02, 60.0 + np.arange(1, 8001) * 0.005])
    cfg, sim, xs, ths = adapting(full_state_config(), t=t, noise=0.02)
    f = OnlineStates(cfg.model)
    x, sd = f.feed(sim.t, sim.y, sim.u, ths, xs)
    assert f._gain.h == pytest.approx(0.005, rel=1e-9)
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(sd[1:]))
    late = slice(-2000, None)
    assert np.sqrt(np.mean((x[late] - sim.x[late]) ** 2)) < 0.02


@pytest.mark.parametrize("q", [1e-10, 1e-4, 1.0])
def test_the_doubling_algorithm_solves_the_riccati_equation(q):
    from scipy.linalg import solve_discrete_are

    from adaptid.identify.kalman import process_noise, steady_prediction_covariance
    from adaptid.simulation.lti import discretize

    rng = np.random.default_rng(5)
    for A, p in ((A_PAPER, 2), (A_PAPER, 1), (np.diag([-0.01, -3.0, -50.0]) + 0.1 * rng.standard_normal((3, 3)), 2),
                 (np.array([[0.1, 1.0], [-4.0, 0.05]]), 1)):  # the last one unstable
        n = A.shape[0]
        F = discretize(A, np.zeros((n, 1)), 0.02)[0]
        Qd, R = process_noise(A, q * np.eye(n), 0.02), 1e-3 * np.eye(p)
        P = steady_prediction_covariance(F, Qd, R)
        C = np.eye(n)[:p]
        residual = F @ P @ F.T - F @ P @ C.T @ np.linalg.solve(C @ P @ C.T + R, C @ P @ F.T) + Qd - P
        assert np.abs(residual).max() <= 1e-10 * np.abs(P).max()
        assert np.allclose(P, solve_discrete_are(F.T, C.T, Qd, R), rtol=1e-6, atol=1e-9 * np.abs(P).max())
    # no doubling: scipy's solution (an unstable, detectable model)
    F, Qd, R = np.diag([1.5, 0.5]), 1e-4 * np.eye(2), 1e-3 * np.eye(1)
    assert np.allclose(steady_prediction_covariance(F, Qd, R, most=0), solve_discrete_are(F.T, np.eye(2)[:1].T, Qd, R))
