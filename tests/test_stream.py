"""adaptid stream: samples from a pipe, garbage lines skipped, estimates out."""

from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
from conftest import full_state_config, paper_simulation

from adaptid import parse_config
from adaptid.observer.observer import Observer
from adaptid.identify.configure import make_observer
from adaptid.apps.stream import run_stream


def csv_lines(sim, start=0, stop=None):
    rows = np.column_stack([sim.t, sim.u, sim.y])[start:stop]
    return [",".join(repr(float(v)) for v in r) for r in rows]


def stream(cfg, text: str, every=1, **kw):
    out, err = io.StringIO(), io.StringIO()
    stats = run_stream(cfg, io.BytesIO(text.encode()), out, err, every=every, **kw)
    return stats, out.getvalue(), err.getvalue()


def test_garbage_lines_are_reported_and_skipped():
    sim = paper_simulation(duration=20.0, noise=0.1, seed=2)
    cfg = parse_config(full_state_config(robust=True))
    lines = csv_lines(sim)
    bad = {
        10: "garbage",  # wrong number of fields
        20: "0.3,abc,1,2",  # not a number
        30: f"{float(sim.t[29])!r},nan,1,2",  # not finite
        40: f"{float(sim.t[5])!r},0.1,1,2",  # time goes back
        50: "",  # empty
        60: "# a comment",
    }
    text_lines = ["t,u,x1,x2"]
    for k, line in enumerate(lines):
        if k in bad:
            text_lines.append(bad[k])
        text_lines.append(line)
    stats, out, err = stream(cfg, "\n".join(text_lines) + "\n")
    assert stats.accepted == len(lines) and stats.skipped == 4
    msgs = err.strip().splitlines()
    assert len(msgs) == 4 and all(m.startswith("adaptid: <stdin> line ") and m.endswith("; skipped") for m in msgs)
    assert "1 fields, the header has 4" in msgs[0] and "line 12:" in msgs[0]  # header is line 1
    assert "not a number: 'abc'" in msgs[1] and "a value is not finite" in msgs[2] and "does not increase" in msgs[3]
    # the estimates equal a run over the good samples
    ref = Observer(make_observer(cfg).spec).run(sim.t, sim.y, sim.u)
    rows = np.loadtxt(io.StringIO(out), delimiter=",", skiprows=1)
    assert out.splitlines()[0] == "t,x_hat1,x_hat2,A1_1,A1_2,B1_1,A2_1,A2_2,B2_1"
    np.testing.assert_allclose(rows[:, 0], sim.t)
    np.testing.assert_allclose(rows[:, 3:], ref.theta, rtol=1e-10, atol=1e-11)


def test_every_k_and_resume_from_a_state_file(tmp_path):
    sim = paper_simulation(duration=20.0, noise=0.1, seed=3)
    cfg = parse_config(full_state_config(robust=True) | {"prefilter": {"method": "causal-butterworth", "cutoff_hz": 2.0}})
    lines = csv_lines(sim)
    _, whole, _ = stream(cfg, "\n".join(["t,u,x1,x2"] + lines) + "\n", every=7)
    state = tmp_path / "state.json"
    _, first, _ = stream(cfg, "\n".join(["t,u,x1,x2"] + lines[:350]) + "\n", every=7, save=str(state))
    _, second, _ = stream(cfg, "\n".join(["t,u,x1,x2"] + lines[350:]) + "\n", every=7, resume=str(state))
    w = whole.splitlines()
    assert len(w) - 1 == len(lines) // 7
    # the resumed stream counts its samples from its start: compare by time
    tail = {r.split(",")[0]: r for r in second.splitlines()[1:]}
    for r in w[1:]:
        if r.split(",")[0] in tail:
            assert tail[r.split(",")[0]] == r
    assert len(first.splitlines()) - 1 == 350 // 7


def run_cli(args, stdin: str):
    return subprocess.run([sys.executable, "-m", "adaptid", *args], input=stdin, capture_output=True, text=True, timeout=120)


def test_stream_command_through_a_pipe(tmp_path):
    from test_cli import to_toml

    cfg = tmp_path / "s.toml"
    cfg.write_text(to_toml(full_state_config()), encoding="utf-8")
    sim = paper_simulation(duration=4.0)
    text = "\n".join(["t,u,x1,x2"] + csv_lines(sim)[:100] + ["1,2,3"] + csv_lines(sim)[100:]) + "\n"
    r = run_cli(["stream", str(cfg), "--every", "10"], text)
    assert r.returncode == 0, r.stderr
    assert len(r.stdout.splitlines()) == 1 + len(sim.t) // 10
    err = r.stderr.strip().splitlines()
    assert err[0] == "adaptid: <stdin> line 102: 3 fields, the header has 4; skipped"
    assert err[-1].startswith(f"adaptid: stream: {len(sim.t)} samples, 1 line skipped")
    # errors before any sample are one line, exit 2
    r = run_cli(["stream", str(cfg)], "a,b,c\n1,2,3\n")
    assert r.returncode == 2 and r.stderr.strip().startswith("adaptid: error: <stdin>: line 1: missing column 't'")
    r = run_cli(["stream", str(cfg)], "")
    assert r.returncode == 2 and "no header line" in r.stderr
    zp = tmp_path / "zp.toml"
    zp.write_text(to_toml(full_state_config() | {"prefilter": {"method": "butterworth", "cutoff_hz": 2.0}}), encoding="utf-8")
    r = run_cli(["stream", str(zp)], "t,u,x1,x2\n")
    assert r.returncode == 2 and "needs the whole record" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_gap_longer_than_the_stable_step_is_held_across():
    sim = paper_simulation(duration=10.0, noise=0.0)
    cfg = parse_config(full_state_config())
    lines = csv_lines(sim)
    shifted = [",".join([repr(float(v.split(",")[0]) + 100.0)] + v.split(",")[1:]) for v in lines[250:]]
    stats, out, err = stream(cfg, "\n".join(["t,u,x1,x2"] + lines[:250] + shifted) + "\n")
    assert stats.accepted == len(lines) and stats.skipped == 0
    msgs = err.strip().splitlines()
    assert len(msgs) == 1 and "line 252: a gap of 100.02 s, longer than the stable step" in msgs[0] and "held" in msgs[0]
    rows = np.loadtxt(io.StringIO(out), delimiter=",", skiprows=1)
    np.testing.assert_array_equal(rows[250, 1:], rows[249, 1:])  # held at the gap
    assert np.all(np.isfinite(rows)) and not np.array_equal(rows[-1, 1:], rows[250, 1:])  # and going on after it


def test_ctrl_c_saves_a_state_that_resumes_exactly(tmp_path):
    """Ctrl-C while the stream waits for input: exit 130 with the state saved, the
    estimates written so far matching it; resuming with the whole log fed again
    gives, line for line, what one uninterrupted stream writes."""
    import os
    import signal
    import time

    from test_cli import to_toml

    cfg_path = tmp_path / "s.toml"
    cfg_path.write_text(to_toml(full_state_config(robust=True)), encoding="utf-8")
    sim = paper_simulation(duration=40.0, noise=0.1, seed=4)
    lines = csv_lines(sim)
    text = "\n".join(["t,u,x1,x2"] + lines) + "\n"
    whole = run_cli(["stream", str(cfg_path), "--every", "3"], text)
    assert whole.returncode == 0
    state = tmp_path / "state.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "adaptid", "stream", str(cfg_path), "--every", "3", "--save", str(state)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    proc.stdin.write("\n".join(["t,u,x1,x2"] + lines[:1200]) + "\n")
    proc.stdin.flush()
    first = [proc.stdout.readline()]
    while len(first) < 1 + 1200 // 3:  # every estimate of the lines sent has come out
        first.append(proc.stdout.readline())
    time.sleep(0.2)
    os.kill(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == f"adaptid: error: stream interrupted; state saved to {state}"
    rest = run_cli(["stream", str(cfg_path), "--every", "3", "--resume", str(state)], text)
    assert rest.returncode == 0, rest.stderr
    assert "1200 lines up to the resumed time" in rest.stderr
    combined = first + out.splitlines(keepends=True) + rest.stdout.splitlines(keepends=True)[1:]
    assert "".join(combined) == whole.stdout


def test_stream_columns_by_index_scale_and_bias(tmp_path):
    """A stream takes [data] columns by index with scale factors, and gives a bias model its 1."""
    from test_cli import to_toml

    d = full_state_config(gamma_A=40.0, gamma_B=10.0)
    d["model"]["bias"] = True
    d["data"] = {"time": 0, "inputs": [1], "outputs": ["x1", "x2"], "scale": {"x2": 0.5}}
    cfg = tmp_path / "s.toml"
    cfg.write_text(to_toml(d), encoding="utf-8")
    sim = paper_simulation(duration=60.0)
    lines = [f"{t:.17g},{u[0]:.17g},{y[0]:.17g},{2 * y[1]:.17g}" for t, u, y in zip(sim.t, sim.u, sim.y)]  # x2 logged twice its size
    r = run_cli(["stream", str(cfg), "--every", "500"], "\n".join(["time,u,x1,x2"] + lines) + "\n")
    assert r.returncode == 0, r.stderr
    header, *rows = r.stdout.strip().splitlines()
    assert header.split(",")[-1] == "bias2"
    last = np.array(rows[-1].split(","), dtype=float)
    theta = dict(zip(header.split(","), last))
    assert abs(theta["A2_1"] + 4.0) < 0.05 and abs(theta["bias1"]) < 0.05 and abs(theta["bias2"]) < 0.05


def test_one_corrupted_time_stamp_is_dropped_and_the_stream_goes_on():
    """0, 0.02, 0.04, 99, 0.08, ...: the 99 is dropped, every other line runs; the same with
    the bad stamp at the end of a block (fed a line at a time); a real jump of the clock
    (every line after it later too) is kept."""
    sim = paper_simulation(duration=20.0, noise=0.05, seed=3)
    cfg = parse_config(full_state_config(robust=True))
    lines = csv_lines(sim)
    for k in (3, 300):
        bad = list(lines)
        bad[k] = ",".join(["99" if k == 3 else "1e9"] + bad[k].split(",")[1:])
        stats, out, err = stream(cfg, "t,u,x1,x2\n" + "\n".join(bad) + "\n")
        assert stats.skipped == 1 and stats.accepted == len(lines) - 1, err
        assert f"line {k + 2}: time" in err and "corrupted time stamp" in err
        # a line at a time: every block ends on a line that waits for the next
        out1, err1 = io.StringIO(), io.StringIO()
        chunks = [("t,u,x1,x2\n" + "\n".join(bad[:k + 1]) + "\n").encode()] + [(ln + "\n").encode() for ln in bad[k + 1:]]

        class Slow(io.RawIOBase):
            def readable(self):
                return True

            def readinto(self, b):
                if not chunks:
                    return 0
                c = chunks.pop(0)
                b[: len(c)] = c
                return len(c)

        s1 = run_stream(cfg, io.BufferedReader(Slow(), buffer_size=1 << 16), out1, err1)
        assert s1.skipped == 1 and s1.accepted == len(lines) - 1 and out1.getvalue() == out
    jump = lines[:100] + [",".join([repr(float(v) + 50.0) if i == 0 else v for i, v in enumerate(ln.split(","))]) for ln in lines[100:]]
    stats, out, err = stream(cfg, "t,u,x1,x2\n" + "\n".join(jump) + "\n")
    assert stats.skipped == 0 and stats.accepted == len(lines) and "a gap of 50" in err


def test_a_stream_that_skips_many_lines_exits_with_an_error(tmp_path):
    sim = paper_simulation(duration=4.0)
    lines = csv_lines(sim)
    text = "t,u,x1,x2\n" + "\n".join(ln if k % 5 else "garbage" for k, ln in enumerate(lines)) + "\n"
    cfg = tmp_path / "c.toml"
    from test_cli import write_config

    write_config(cfg, full_state_config(robust=True))
    r = subprocess.run([sys.executable, "-m", "adaptid", "stream", str(cfg)], input=text, capture_output=True, text=True)
    assert r.returncode == 2 and "were skipped, more than 5 %" in r.stderr.strip().splitlines()[-1]
    assert "Traceback" not in r.stderr


def test_a_number_with_an_underscore_is_not_a_number():
    """As the CSV reader of a fit: "1_0" is skipped, not read as 10."""
    sim = paper_simulation(duration=2.0)
    cfg = parse_config(full_state_config(robust=True))
    lines = csv_lines(sim)
    lines[5] = ",".join(lines[5].split(",")[:2] + ["1_0", lines[5].split(",")[3]])
    stats, out, err = stream(cfg, "t,u,x1,x2\n" + "\n".join(lines) + "\n")
    assert stats.skipped == 1 and "line 7: not a number: '1_0'" in err


def test_every_beyond_its_range_is_one_line_error():
    import pytest

    from adaptid.errors import DataError

    cfg = parse_config(full_state_config(robust=True))
    with pytest.raises(DataError, match="--every must be between 1 and 2147483647, got 9223372036854775808"):
        stream(cfg, "t,u,x1,x2\n0,1,1,5\n", every=2**63)


def test_a_line_without_an_end_is_skipped_and_not_kept():
    """16 MB with no newline between two samples: one line skipped, its bytes never joined up."""
    cfg = parse_config(full_state_config(robust=True))
    text = "t,u,x1,x2\n0,1,1,5\n" + "7" * (16 << 20) + "\n0.02,1,1,5\n0.04,1,1,5\n"
    stats, out, err = stream(cfg, text)
    assert stats.accepted == 3 and stats.skipped == 1 and "line 3: longer than 1048576 bytes; skipped" in err


def test_a_reader_that_goes_away_leaves_the_state_at_the_output_it_got(tmp_path):
    """`adaptid stream --save s | head`: when a block's estimates cannot be written any more,
    the state saved is the one before that block, not after it."""
    import json

    import pytest

    sim = paper_simulation(duration=4.0)
    cfg = parse_config(full_state_config(robust=True))
    lines = csv_lines(sim)
    chunks = [("t,u,x1,x2\n" + "\n".join(lines[:100]) + "\n").encode(), ("\n".join(lines[100:]) + "\n").encode()]

    class Blocks:  # what one read of a pipe returns: a block at a time
        def read(self, size):
            return chunks.pop(0) if chunks else b""

    class Head(io.StringIO):
        writes = 0

        def write(self, s):
            Head.writes += 1
            if Head.writes > 2:  # the header, the first block, then the reader is gone
                raise BrokenPipeError
            return super().write(s)

    state = tmp_path / "s.json"
    with pytest.raises(BrokenPipeError):
        run_stream(cfg, Blocks(), Head(), io.StringIO(), save=str(state))
    assert json.loads(state.read_text())["t"] == pytest.approx(float(sim.t[99]))


def test_the_writer_formats_as_python_does():
    from adaptid.apps.stream import DIGITS, csv_rows

    rng = np.random.default_rng(0)
    vals = rng.standard_normal(6000) * 10.0 ** rng.integers(-300, 300, 6000)
    vals[:14] = [0.0, -0.0, np.nan, -np.nan, np.inf, -np.inf, 5e-324, 1.7976931348623157e308, 1e16,
                 123456789012.5, 0.1, 1 / 3, 1e-5, 99999999999.95]
    block = vals.reshape(-1, 3)
    fmt = ",".join([f"%.{DIGITS}g"] * 3)
    assert csv_rows(block).decode() == "".join(fmt % tuple(r) + "\n" for r in block.tolist())
    assert csv_rows(block[:0]) == b""
    assert csv_rows(block[:, 1:][::2]).decode() == "".join(f"%.{DIGITS}g,%.{DIGITS}g\n" % tuple(r) for r in block[::2, 1:].tolist())


def test_the_writers_short_path_spells_every_value_as_python_does():
    """The C writer's short path (scaled by a power of ten, rounded away from the halves) against
    Python's "%g" at every precision, over the magnitudes a stream writes, the values just off
    the powers of ten, rounded decimals and exact halves of the last digit."""
    from adaptid.observer.compiled import native

    if native is None:
        pytest.skip("the compiled extension is not built")
    rng = np.random.default_rng(1)
    p10 = 10.0 ** np.arange(-20, 25)
    vals = np.concatenate([
        rng.standard_normal(20000) * 10.0 ** rng.integers(-25, 25, 20000),
        np.round(rng.standard_normal(5000) * 1e6) / 10.0 ** rng.integers(0, 8, 5000),
        (rng.integers(0, 10**13, 5000) + 0.5) / 10.0 ** rng.integers(0, 14, 5000),
        p10, p10 * (1 - 2**-52), -p10 * (1 + 2**-52), [9.99999999999995, 999999999999.5, 0.00012345, 1e-4, 1e23],
    ])
    for digits in range(1, 18):
        got = native.csv_rows(vals.reshape(-1, 1), digits).decode().splitlines()
        assert got == [f"%.{digits}g" % v for v in vals.tolist()], digits


def test_a_tab_separated_stream_gives_the_comma_separated_estimates():
    sim = paper_simulation(duration=4.0, noise=0.01, seed=3)
    cfg = parse_config(full_state_config())
    lines = csv_lines(sim)
    _, comma, _ = stream(cfg, "\n".join(["t,u,x1,x2"] + lines) + "\n")
    tabbed = [ln.replace(",", "\t") for ln in lines]
    tabbed[50] = "1\t2"  # a bad line is still found and skipped
    stats, tab, err = stream(cfg, "\n".join(["t\tu\tx1\tx2"] + tabbed) + "\n")
    assert stats.skipped == 1 and "line 52: 2 fields, the header has 4" in err
    keep = [k for k in range(len(lines)) if k != 50]
    np.testing.assert_array_equal(np.loadtxt(io.StringIO(tab), delimiter=",", skiprows=1)[:, 0], sim.t[keep])
    # a time column named in milliseconds is warned of at the header
    ms = parse_config(full_state_config() | {"data": {"time": "t_ms", "inputs": ["u"], "outputs": ["x1", "x2"]}})
    _, _, err = stream(ms, "t_ms;u;x1;x2\n")
    assert "adaptid: warning: <stdin>: the time column 't_ms' is in ms by its name" in err
