"""The baselines as streaming trackers (identify/trackers.py, ``adaptid stream --method rls|ukf``):
the same code over a whole record and over a stream, the same estimates however the samples
are cut, chosen from the start-up window like the observer, and refused where they do not apply."""

from __future__ import annotations

import io

import numpy as np
import pytest
from conftest import A_PAPER, B_PAPER, paper_simulation
from test_startup import DEFAULTS, Blocks
from test_stream import csv_lines, run_cli, stream

import adaptid
from adaptid import ConfigError, DataError, parse_config
from adaptid.apps.stream import run_stream
from adaptid.identify import baselines
from adaptid.identify.trackers import RLSOptions, RLSTracker, UKFOptions, UKFTracker, choose_tracker

PARTIAL = {
    "model": {"n": 2, "m": 1, "p": 1, "A": [[0.0, 1.0], [-4.0, -2.0]], "B": [[0.0], [2.0]],
              "unknown_A": [[1, 0], [0, 0]], "unknown_B": [[1], [0]]},
    "data": {"time": "t", "inputs": ["u"], "outputs": ["x1"]},
}


@pytest.mark.parametrize("method", ["rls", "ukf"])
@pytest.mark.parametrize("p", [2, 1])
def test_a_record_cut_anywhere_gives_the_batch_estimates(method, p):
    """The batch baseline is the tracker over the record: fed in blocks of any size (one sample
    among them), it gives the same numbers to the last bit."""
    cfg = parse_config(DEFAULTS if p == 2 else PARTIAL)
    sim = paper_simulation(duration=12.0, noise=0.02, seed=3, p=p)
    t, y, u = sim.t, sim.y, sim.u
    whole = baselines.run_baseline(method, cfg.model, t, y, u)
    cls, opts = (RLSTracker, RLSOptions()) if method == "rls" else (UKFTracker, UKFOptions())
    tracker = cls.start(cfg.model, opts, t, y, u)
    cuts = [0, 1, 2, 37, 38, 300, 451, len(t)]
    parts = [tracker.feed(t[a:b], y[a:b], u[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]
    np.testing.assert_array_equal(np.vstack([q[1] for q in parts]), whole.theta)
    np.testing.assert_array_equal(np.vstack([q[0] for q in parts]), whole.x_hat)
    np.testing.assert_array_equal(tracker.theta, whole.theta[-1])


@pytest.mark.parametrize("method", ["rls", "ukf"])
def test_the_stream_runs_the_tracker_chosen_from_its_first_samples(method):
    """``--method``: the tracker chosen from the first 2000 samples, what it chose on standard
    error, the same estimates as the Python API's choose_tracker + feed, however the pipe
    delivers the lines; and it converges on the paper's plant."""
    cfg = parse_config(DEFAULTS)
    sim = paper_simulation(duration=80.0, noise=0.02, seed=1)
    text = "\n".join(["t,u,x1,x2"] + csv_lines(sim)) + "\n"
    stats, out, err = stream(cfg, text, method=method)
    assert stats.accepted == len(sim.t) and stats.written == len(sim.t)
    first = err.strip().splitlines()[0]
    assert first.startswith("adaptid: stream: chosen from the first 2000 samples") and f"{method}:" in first
    rows = np.loadtxt(io.StringIO(out), delimiter=",", skiprows=1)
    tracker, picked = adaptid.choose_tracker(cfg, method, sim.t[:2000], sim.y[:2000], sim.u[:2000])
    assert picked["method"] == method
    xs, ths = tracker.feed(sim.t, sim.y, sim.u)
    np.testing.assert_allclose(rows[:, 3:], ths, rtol=1e-11, atol=1e-12)  # the 12 digits written
    np.testing.assert_allclose(rows[:, 1:3], xs, rtol=1e-11, atol=1e-12)
    out2 = io.StringIO()
    run_stream(cfg, Blocks(text.encode(), seed=5), out2, io.StringIO(), method=method)
    assert out2.getvalue() == out
    true = cfg.model.theta_of(A_PAPER, B_PAPER)
    assert np.max(np.abs(ths[-1] - true)) < 0.1 * np.max(np.abs(true))


def test_rls_forgetting_follows_memory_s_and_the_table_wins():
    sim = paper_simulation(duration=50.0, noise=0.02, seed=1)
    w = slice(0, 2000)
    _, picked = choose_tracker(parse_config(DEFAULTS | {"observer": {"memory_s": 4.0}}), "rls", sim.t[w], sim.y[w], sim.u[w])
    assert picked["forgetting"] == pytest.approx(1 - 0.02 / 4.0) and picked["memory_s"] == pytest.approx(4.0)
    cfg = parse_config(DEFAULTS | {"observer": {"memory_s": 4.0}, "rls": {"forgetting": 0.999, "filter_hz": 1.5}})
    tracker, picked = choose_tracker(cfg, "rls", sim.t[w], sim.y[w], sim.u[w])
    assert picked["forgetting"] == 0.999 and tracker.filter_hz == 1.5 and picked["memory_s"] == pytest.approx(20.0)


def test_a_gap_restarts_the_filters_and_keeps_the_estimates():
    sim = paper_simulation(duration=60.0, noise=0.0)
    cfg = parse_config(DEFAULTS)
    lines = csv_lines(sim)
    shifted = [",".join([repr(float(v.split(",")[0]) + 100.0)] + v.split(",")[1:]) for v in lines[2500:]]
    stats, out, err = stream(cfg, "\n".join(["t,u,x1,x2"] + lines[:2500] + shifted) + "\n", method="ukf")
    assert stats.accepted == len(lines)
    notes = [m for m in err.splitlines() if "gap" in m]
    assert len(notes) == 1 and "line 2502: a gap of 100.02 s" in notes[0]
    rows = np.loadtxt(io.StringIO(out), delimiter=",", skiprows=1)
    assert np.all(np.isfinite(rows))
    np.testing.assert_allclose(rows[2500, 3:], rows[2499, 3:], rtol=0.02)  # the estimates kept across the gap
    np.testing.assert_allclose(rows[2500, 1:3], sim.y[2500], atol=1e-6)  # the state afresh at the measurement


def test_what_does_not_apply_to_a_tracker_is_one_line_error(tmp_path):
    from test_cli import to_toml

    cfg = tmp_path / "d.toml"
    cfg.write_text(to_toml(DEFAULTS), encoding="utf-8")
    head = "t,u,x1,x2\n"
    for extra, words in ((["--save", str(tmp_path / "s.json")], "--save and --resume"),
                         (["--from-fit", str(tmp_path)], "--from-fit"),
                         (["--alarms"], "--alarms with --method ukf needs")):
        r = run_cli(["stream", str(cfg), "--method", "ukf", *extra], head)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and words in r.stderr, r.stderr
        assert r.stdout == ""
    r = run_cli(["stream", str(cfg), "--method", "lms"], head)
    assert r.returncode == 2 and "invalid choice: 'lms'" in r.stderr
    with pytest.raises(ConfigError, match="--method must be one of adaptive, rls, ukf"):
        stream(parse_config(DEFAULTS), head, method="lms")
    sim = paper_simulation(duration=0.5)
    with pytest.raises(ConfigError, match="starting rls from the data needs 50 at least"):
        stream(parse_config(DEFAULTS), "\n".join(["t,u,x1,x2"] + csv_lines(sim)[:20]) + "\n", method="rls")


def test_rls_alarms_use_its_memory():
    """--alarms with RLS: the change test (identify/alarms.py) runs on the tracker's estimates with
    its memory h / (1 - lambda): the stream's column is the count of the alarms that the test
    raises on the same estimates in Python."""
    from test_alarms import record

    t, u, y = record(duration=400.0, step_at=300.0, noise=0.0)
    text = "\n".join(["t,u,x1,x2"] + [",".join(repr(float(v)) for v in r) for r in np.column_stack([t, u, y])]) + "\n"
    cfg = parse_config(DEFAULTS | {"observer": {"memory_s": 4.0}})
    stats, out, err = stream(cfg, text, method="rls", alarms=True)
    rows = np.loadtxt(io.StringIO(out), delimiter=",", skiprows=1)
    tracker, picked = choose_tracker(cfg, "rls", t[:2000], y[:2000], u[:2000])
    _, ths = tracker.feed(t, y, u)
    alarm = adaptid.ChangeAlarm(cfg.model.parameter_names(), picked["memory_s"])
    flags = alarm.feed(t, ths)
    assert len(alarm.alarms) >= 1 and alarm.alarms[0].t > 300.0  # the step, none before it
    np.testing.assert_array_equal(rows[:, -1], np.cumsum(flags))
    assert sum("change at t = " in m for m in err.splitlines()) == len(alarm.alarms)


def test_a_divergence_is_reported_with_the_estimates_before_it():
    """RLS with a memory of ten samples on a record that stops exciting: the covariance blows up;
    the stream writes what came before and stops with DivergenceError naming the line."""
    sim = paper_simulation(duration=240.0, noise=0.0)
    u = sim.u.copy()
    u[2500:] = 0.0
    y = sim.y.copy()
    y[2500:] = 0.0
    rows = np.column_stack([sim.t, u, y])
    text = "\n".join(["t,u,x1,x2"] + [",".join(repr(float(v)) for v in r) for r in rows]) + "\n"
    cfg = parse_config(DEFAULTS | {"rls": {"forgetting": 0.9}})
    with pytest.raises(adaptid.DivergenceError, match=r"<stdin> line \d+: RLS diverged at t = "):
        stream(cfg, text, method="rls")
    with pytest.raises(DataError, match="RLS diverged at t = "):
        baselines.run_baseline("rls", cfg.model, sim.t, y, u, RLSOptions(forgetting=0.9))
