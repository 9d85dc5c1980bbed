"""A stream whose configuration has only [model] and [data] (identify/startup.py): the observer
chosen from its first samples, the same however the stream is cut, resumed exactly from a
saved state, and every problem of a configuration named at once."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from conftest import A_PAPER, B_PAPER, paper_simulation
from test_stream import csv_lines, run_cli, stream

import adaptid
from adaptid import ConfigError, parse_config
from adaptid.apps.stream import run_stream
from adaptid.identify import startup

DEFAULTS = {
    "model": {"n": 2, "m": 1, "A": [[0, 0], [0, 0]], "B": [[0], [0]]},
    "data": {"time": "t", "inputs": ["u"], "outputs": ["x1", "x2"]},
}


class Blocks(io.RawIOBase):
    """A pipe that returns the text in reads of random sizes."""

    def __init__(self, data: bytes, seed: int) -> None:
        self.data, self.pos, self.rng = data, 0, np.random.default_rng(seed)

    def readable(self) -> bool:
        return True

    def read(self, size: int = -1) -> bytes:
        k = int(self.rng.integers(1, 4000))
        piece = self.data[self.pos : self.pos + min(k, size if size > 0 else k)]
        self.pos += len(piece)
        return piece


def text_of(sim) -> str:
    return "\n".join(["t,u,x1,x2"] + csv_lines(sim)) + "\n"


def rows(out: str) -> np.ndarray:
    return np.loadtxt(io.StringIO(out), delimiter=",", skiprows=1, ndmin=2)


def test_a_stream_with_only_model_and_data_chooses_and_converges():
    sim = paper_simulation(duration=300.0, noise=0.02)
    stats, out, err = stream(parse_config(DEFAULTS), text_of(sim))
    assert stats.accepted == len(sim.t) and stats.written == len(sim.t)
    said = [line for line in err.splitlines() if "chosen from the first" in line]
    assert len(said) == 1 and f"first {startup.STARTUP_SAMPLES} samples" in said[0]
    assert "A_H = -" in said[0] and "gamma_A" in said[0] and "causal-butterworth" in said[0]
    theta = rows(out)[-1, 3:]
    cfg = parse_config(DEFAULTS)
    truth = cfg.model.theta_of(A_PAPER, B_PAPER)
    assert np.max(np.abs(theta - truth) / np.abs(truth)) < 0.05


def test_the_choice_does_not_depend_on_how_the_stream_is_cut():
    sim = paper_simulation(duration=80.0, noise=0.02)
    data = text_of(sim).encode()
    cfg = parse_config(DEFAULTS)
    outs = []
    for seed in (1, 2):
        out, err = io.StringIO(), io.StringIO()
        run_stream(cfg, Blocks(data, seed), out, err)
        outs.append(out.getvalue())
    assert outs[0] == outs[1] == stream(cfg, data.decode())[1]


def test_a_saved_state_keeps_the_choice_and_resumes_exactly(tmp_path):
    sim = paper_simulation(duration=80.0, noise=0.02)
    cfg = parse_config(DEFAULTS)
    lines = csv_lines(sim)
    whole = rows(stream(cfg, text_of(sim))[1])
    state = tmp_path / "s.json"
    stream(cfg, "\n".join(["t,u,x1,x2"] + lines[:3000]) + "\n", save=str(state))
    saved = json.loads(state.read_text())["extra"]["startup"]
    assert saved["samples"] == startup.STARTUP_SAMPLES and saved["gram"] is not None
    stats, out, err = stream(cfg, text_of(sim), resume=str(state))  # the whole log again: the first 3000 passed over
    assert stats.already == 3000 and "chosen from" not in err
    np.testing.assert_array_equal(rows(out), whole[3000:])
    # a state saved by a stream with given gains has no choice to resume with
    given = {**DEFAULTS, "observer": {"A_H": -5.0, "Q": 10.0, "gamma_A": 5.0, "gamma_B": 5.0}, "prefilter": {"method": "none"}}
    other = tmp_path / "o.json"
    stream(parse_config(given), "\n".join(["t,u,x1,x2"] + lines[:100]) + "\n", save=str(other))
    with pytest.raises(adaptid.DataError, match="no start-up choice"):
        stream(cfg, text_of(sim), resume=str(other))


def test_a_short_stream_chooses_from_what_it_has_or_says_why_it_cannot(tmp_path):
    sim = paper_simulation(duration=10.0, noise=0.02)  # 501 samples: fewer than the window
    stats, out, err = stream(parse_config(DEFAULTS), text_of(sim))
    assert stats.written == len(sim.t) and f"chosen from the first {len(sim.t)} samples" in err
    path = tmp_path / "d.toml"
    from test_cli import to_toml

    path.write_text(to_toml(DEFAULTS), encoding="utf-8")
    r = run_cli(["stream", str(path)], "\n".join(["t,u,x1,x2"] + csv_lines(sim)[:20]) + "\n")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "needs 50 at least" in r.stderr
    r = run_cli(["stream", str(path), "--save", str(tmp_path / "s.json")], "t,u,x1,x2\n")
    assert r.returncode == 0 and "no observer was chosen" in r.stderr and not (tmp_path / "s.json").exists()


def test_every_problem_of_a_configuration_is_named_at_once(tmp_path):
    from test_cli import to_toml

    bad = {**DEFAULTS, "observer": {"A_H": [[-1.0, 0.0, 0.0]], "Q": 1.0, "gamma_A": 1.0, "gamma_B": 1.0},
           "prefilter": {"method": "butterworth", "cutoff_hz": 2.0}}
    path = tmp_path / "bad.toml"
    path.write_text(to_toml(bad), encoding="utf-8")
    r = run_cli(["stream", str(path)], "t,u,x1,x2\n")
    msg = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(msg) == 1
    assert "needs the whole record" in msg[0] and "A_H" in msg[0]


def test_the_python_api_chooses_from_the_first_samples():
    sim = paper_simulation(duration=100.0, noise=0.02)
    cfg = parse_config(DEFAULTS)
    with pytest.raises(ConfigError, match="choose_observer"):
        adaptid.make_observer(cfg)
    k = startup.STARTUP_SAMPLES
    s = adaptid.choose_observer(cfg, sim.t[:k], sim.y[:k], sim.u[:k])
    assert s.samples == k and s.config.prefilter.method == "causal-butterworth" and "A_H" in s.picked
    xs, ths, *_ = s.observer.feed(sim.t, sim.y, sim.u)
    got = rows(stream(cfg, text_of(sim))[1])
    np.testing.assert_allclose(got[:, 1:3], xs, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(got[:, 3:], ths, rtol=1e-11, atol=1e-12)


def test_a_stream_starts_from_a_fit(tmp_path, capsys):
    """--from-fit: the fit's observer and gains (its prefilter made causal), started at its
    returned estimates, and its measurement noise for --filtered."""
    from test_cli import run_main, to_toml

    sim = paper_simulation(duration=100.0, noise=0.05)
    cfg_path, data = tmp_path / "d.toml", tmp_path / "rec.csv"
    cfg_path.write_text(to_toml(DEFAULTS), encoding="utf-8")
    data.write_text(text_of(sim), encoding="utf-8")
    assert run_main(["fit", str(cfg_path), "--data", str(data), "--out", str(tmp_path / "fit"), "--no-plots"], capsys)[0] == 0
    doc = json.loads((tmp_path / "fit" / "estimates.json").read_text())
    assert doc["stream"]["observer"]["Q"] is not None and doc["stream"]["gram"] is not None
    r = run_cli(["stream", str(cfg_path), "--from-fit", str(tmp_path / "fit"), "--filtered"], text_of(sim))
    assert r.returncode == 0, r.stderr
    assert "started at its estimates" in r.stderr and "causal-butterworth" in r.stderr and "chosen from" not in r.stderr
    first = np.array(r.stdout.splitlines()[1].split(","), dtype=float)
    cfg = parse_config(DEFAULTS)
    want = cfg.model.theta_of(np.array(doc["A_hat_est"]), np.array(doc["B_hat_est"]))
    np.testing.assert_allclose(first[3:9], want, rtol=1e-11)  # 12 significant digits written
    # one or the other; another model; a fit with no observer
    r = run_cli(["stream", str(cfg_path), "--from-fit", str(tmp_path / "fit"), "--resume", str(tmp_path / "s.json")], "")
    assert r.returncode == 2 and "--from-fit and --resume" in r.stderr
    other = tmp_path / "o.toml"
    other.write_text(to_toml({**DEFAULTS, "model": {**DEFAULTS["model"], "unknown_A": [[1, 1], [0, 1]]}}), encoding="utf-8")
    r = run_cli(["stream", str(other), "--from-fit", str(tmp_path / "fit")], text_of(sim))
    assert r.returncode == 2 and "is not this configuration's" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert run_main(["fit", str(cfg_path), "--data", str(data), "--out", str(tmp_path / "ls"), "--method", "ls", "--no-plots"], capsys)[0] == 0
    r = run_cli(["stream", str(cfg_path), "--from-fit", str(tmp_path / "ls")], text_of(sim))
    assert r.returncode == 2 and "no observer to stream with" in r.stderr


def test_with_every_gain_given_the_stream_starts_at_once():
    """Gains given and no [prefilter] (auto): no start-up window, the prefilter none, as before."""
    cfg = parse_config({**DEFAULTS, "observer": {"A_H": -5.0, "Q": 10.0, "gamma_A": 5.0, "gamma_B": 5.0}})
    assert not startup.needs_startup(cfg)
    sim = paper_simulation(duration=0.5, noise=0.02)  # 26 samples: fewer than a start-up needs
    stats, out, err = stream(cfg, text_of(sim))
    assert stats.written == len(sim.t) and "chosen from" not in err


def _decay_time(sim, memory_s):
    """The observer chosen with observer.memory_s, over a noise-free record from theta = 0: the
    time constant of the parameter error where it is small (from 1 % to 0.1 %), and the choice."""
    cfg = parse_config({**DEFAULTS, "observer": {"memory_s": memory_s}})
    s = startup.choose(cfg, sim.t[:2000], sim.y[:2000], sim.u[:2000])
    _, theta, *_ = s.observer.feed(sim.t, sim.y, sim.u)
    truth = cfg.model.theta_of(A_PAPER, B_PAPER)
    err = np.linalg.norm(theta - truth, axis=1) / np.linalg.norm(truth)

    def last_above(c):
        return sim.t[np.flatnonzero(err > c)[-1]]

    return (last_above(1e-3) - last_above(1e-2)) / np.log(10.0), s


def test_memory_s_is_the_time_constant_of_the_estimates():
    """observer.memory_s sets the gammas so that the averaged parameter error decays with that
    time constant (auto.memory_rates); measured where the error is small, 0.7-1.5 of it."""
    from adaptid.identify.auto import describe

    sim = paper_simulation(duration=200.0)
    for tau in (2.0, 8.0):
        tc, s = _decay_time(sim, tau)
        assert 0.7 * tau < tc < 1.5 * tau, (tau, tc)
        assert s.picked["memory_s"] == pytest.approx(tau) and f"memory_s = {tau:.4g}" in describe(s.picked)
    from adaptid.identify.auto import MIN_MEMORY

    _, quick = _decay_time(sim, 1e-3)  # faster than the observer's error: the fastest direction at the rate a / MIN_MEMORY
    _, quicker = _decay_time(sim, 1e-6)
    assert quick.picked["memory_s"] >= MIN_MEMORY / quick.picked["a"] * (1 - 1e-12)
    assert quick.picked["gamma_A"] == pytest.approx(quicker.picked["gamma_A"], rel=1e-12)


def test_memory_s_is_checked():
    for bad, why in ((0.0, "positive number of seconds"), (-1.0, "positive number of seconds"), ("long", "must be a number")):
        with pytest.raises(ConfigError, match=why):
            parse_config({**DEFAULTS, "observer": {"memory_s": bad}})
    with pytest.raises(ConfigError, match="give memory_s or the gammas"):
        parse_config({**DEFAULTS, "observer": {"memory_s": 2.0, "gamma_A": 1.0, "gamma_B": 1.0}})
    cfg = parse_config({**DEFAULTS, "observer": {"memory_s": 2.0, "gamma_B": 1.0}})  # the gamma left to the data follows it
    assert cfg.observer.memory_s == 2.0
