"""Change alarms on a stream's estimates (identify/alarms.py, `adaptid stream --alarms`): a step
in the plant raises one alarm soon after it and names the entries that moved; a record without
a change raises none; the alarms do not depend on how the stream is cut; the stream's column
and notes, and the configurations the test cannot run."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import A_PAPER, B_PAPER, PAPER_INPUT, full_state_config
from test_stream import stream

from adaptid import ConfigError, parse_config
from adaptid.identify import startup
from adaptid.identify.alarms import ChangeAlarm
from adaptid.simulation.signals import make_components
from adaptid.simulation.truth import simulate

DEFAULTS = {
    "model": {"n": 2, "m": 1, "A": [[0, 0], [0, 0]], "B": [[0], [0]]},
    "data": {"time": "t", "inputs": ["u"], "outputs": ["x1", "x2"]},
}
A_AFTER = A_PAPER * np.array([[1.0, 1.0], [1.25, 1.0]])  # A[2,1] 25 % larger
B_AFTER = B_PAPER * np.array([[1.0], [0.75]])  # B[2,1] 25 % smaller


def record(duration=240.0, step_at=None, noise=0.02, seed=0, rate=50.0):
    """The paper's plant, its A[2,1] and B[2,1] stepped at ``step_at`` (None: no change)."""
    t = np.arange(int(round(duration * rate)) + 1) / rate
    comps = make_components(PAPER_INPUT, 1, 0.0, float(t[-1]))
    k = len(t) if step_at is None else int(np.searchsorted(t, step_at))
    first = simulate(A_PAPER, B_PAPER, comps, t[: k + 1], [1.0, 5.0], p=2)
    x = first.x
    if k < len(t):
        second = simulate(A_AFTER, B_AFTER, comps, t[k:], first.x[-1], p=2)
        x = np.vstack([first.x[:-1], second.x])
    x, u = x[: len(t)], np.vstack([first.u[:-1], second.u])[: len(t)] if k < len(t) else first.u
    rng = np.random.default_rng(seed)
    y = x + noise * np.std(x, axis=0) * rng.standard_normal(x.shape)
    return t, u, y


def estimates(t, u, y):
    cfg = parse_config(DEFAULTS)
    s = startup.choose(cfg, t[:2000], y[:2000], u[:2000])
    _, theta, *_ = s.observer.feed(t, y, u)
    return cfg, theta, s.picked["memory_s"]


def test_a_step_raises_one_alarm_soon_and_names_what_moved():
    t, u, y = record(step_at=120.0)
    cfg, theta, memory = estimates(t, u, y)
    al = ChangeAlarm(cfg.model.parameter_names(), memory)
    flags = al.feed(t, theta)
    assert len(al.alarms) == 1 and flags.sum() == 1
    a = al.alarms[0]
    assert 120.0 < a.t < 120.0 + 5 * memory  # within a few memories (and of the plant's slowest mode, 0.67 s)
    assert t[a.sample] == a.t and flags[a.sample]
    assert set(a.entries[:2]) & {"A[2,1]", "B[2,1]", "A[2,2]"} and "A[1,1]" not in a.entries
    assert all(abs(z) > 3 for z in a.z) and "change at t = " in a.text()


def test_no_change_raises_no_alarm():
    t, u, y = record(duration=1200.0, seed=3)
    cfg, theta, memory = estimates(t, u, y)
    al = ChangeAlarm(cfg.model.parameter_names(), memory)
    al.feed(t, theta)
    assert al.armed and al.alarms == []


def test_the_alarms_do_not_depend_on_how_the_stream_is_cut():
    t, u, y = record(step_at=120.0, seed=1)
    cfg, theta, memory = estimates(t, u, y)
    whole = ChangeAlarm(cfg.model.parameter_names(), memory)
    f_whole = whole.feed(t, theta)
    rng = np.random.default_rng(0)
    cuts = np.unique(np.concatenate([[0], rng.integers(1, len(t), 60), [len(t)]]))
    cut = ChangeAlarm(cfg.model.parameter_names(), memory)
    f_cut = np.concatenate([cut.feed(t[a:b], theta[a:b]) for a, b in zip(cuts[:-1], cuts[1:])])
    assert np.array_equal(f_whole, f_cut) and len(whole.alarms) == len(cut.alarms) == 1
    for a, b in zip(whole.alarms, cut.alarms):  # the spread's sums group the samples by block: z to rounding
        assert (a.t, a.sample, a.entries) == (b.t, b.sample, b.entries)
        np.testing.assert_allclose(a.z, b.z, rtol=1e-12)


def test_the_stream_writes_the_count_and_notes_each_alarm():
    t, u, y = record(step_at=120.0)
    text = "t,u,x1,x2\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in np.column_stack([t, u, y])) + "\n"
    stats, out, err = stream(parse_config(DEFAULTS), text, every=100, alarms=True)
    lines = out.splitlines()
    assert lines[0].split(",")[-1] == "alarms"
    counts = np.array([float(r.split(",")[-1]) for r in lines[1:]])
    times = np.array([float(r.split(",")[0]) for r in lines[1:]])
    assert np.all(counts[times < 120.0] == 0) and np.all(counts[times > 130.0] == 1)
    notes = [line for line in err.splitlines() if "change at t = " in line]
    assert len(notes) == 1 and notes[0].startswith("adaptid: <stdin> line ")


def test_a_test_without_a_memory_is_refused_before_any_line():
    cfg = parse_config(full_state_config())  # every gain given, the regressor not whitened
    with pytest.raises(ConfigError, match="--alarms needs the estimates' memory"):
        stream(cfg, "t,u,x1,x2\n0,0,1,5\n", alarms=True)
    with pytest.raises(ValueError, match="positive memory"):
        ChangeAlarm(["a"], 0.0)
