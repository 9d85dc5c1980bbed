"""Ctrl-C during a long fit: a consistent result, marked partial.

The fit runs in a child process that sends itself SIGINT while the C core is
busy (a 128-state system with its diagonal unknown, 150,000 samples: several
seconds of work, interrupted half a second after the run starts).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

CHILD = textwrap.dedent(
    """
    import os, signal, sys, threading, json
    # Python's own Ctrl-C, also when the tests were started in the background (a shell's
    # background job inherits SIGINT ignored, and so would this child)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    import numpy as np
    import adaptid, adaptid.inputs.readers
    from adaptid.apps.cli import main

    n, m, N = 128, 1, 150_000
    t = np.arange(N) * 0.01
    y = np.column_stack([np.sin((0.5 + 0.05 * i) * t + i) for i in range(n)])
    u = np.column_stack([np.cos((0.3 + 0.1 * j) * t) for j in range(m)])
    rec = adaptid.Recording(t, u, y, source="long.csv")
    cfg = {
        "model": {"n": n, "m": m, "A": np.zeros((n, n)).tolist(), "B": np.zeros((n, m)).tolist(),
                  "unknown_A": np.eye(n, dtype=int).tolist(), "unknown_B": "none"},
        "observer": {"A_H": -10.0, "Q": 20.0, "gamma_A": 1.0, "gamma_B": 1.0, "robust": False},
        "prefilter": {"method": "none"},
        "data": {"time": "t", "inputs": [f"u{j}" for j in range(m)], "outputs": [f"y{i}" for i in range(n)]},
    }
    mode, out = sys.argv[1], sys.argv[2]
    # Ctrl-C half a second after the observer's run starts (whatever the set-up took)
    import adaptid.observer.compiled as cb
    run = cb.CCore.run
    def run_then_interrupt(self, *a, **k):
        threading.Timer(0.5, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
        return run(self, *a, **k)
    cb.CCore.run = run_then_interrupt
    if mode == "api":
        try:
            adaptid.fit(adaptid.parse_config(cfg), rec)
            print(json.dumps({"outcome": "finished"}))
        except adaptid.errors.FitInterrupted as e:
            p = e.partial
            print(json.dumps({"outcome": "interrupted", "index": e.index, "samples": p.result.samples,
                              "complete": p.complete, "finite": bool(np.all(np.isfinite(p.result.theta)))}))
    else:
        import tomllib
        path = out + ".toml"
        with open(path, "w") as f:
            f.write("[model]\\nn = %d\\nm = %d\\nA = %s\\nB = %s\\n" % (n, m, cfg["model"]["A"], cfg["model"]["B"]))
            f.write('unknown_A = %s\\nunknown_B = "none"\\n' % cfg["model"]["unknown_A"])
            f.write('[observer]\\nA_H = -10.0\\nQ = 20.0\\ngamma_A = 1.0\\ngamma_B = 1.0\\nrobust = false\\n')
            f.write('[prefilter]\\nmethod = "none"\\n')
            f.write('[data]\\ntime = "t"\\ninputs = %s\\noutputs = %s\\n' % (json.dumps(cfg["data"]["inputs"]), json.dumps(cfg["data"]["outputs"])))
        adaptid.inputs.readers.read_recording = lambda path, spec: rec
        sys.exit(main(["fit", path, "--data", "long.csv", "--out", out, "--no-plots"]))
    """
)


def run_child(mode: str, out: str):
    return subprocess.run([sys.executable, "-c", CHILD, mode, out], capture_output=True, text=True, timeout=600)


def test_ctrl_c_in_the_api_gives_a_partial_result(tmp_path):
    r = run_child("api", str(tmp_path / "x"))
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["outcome"] == "interrupted"
    assert 0 < res["samples"] == res["index"] < 150_000
    assert res["complete"] is False and res["finite"]


def test_ctrl_c_in_the_cli_writes_a_consistent_partial_result(tmp_path):
    out = tmp_path / "out"
    r = run_child("cli", str(out))
    assert r.returncode == 130, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("adaptid: error: interrupted at t = ") and "marked incomplete" in lines[0]
    assert "Traceback" not in r.stderr
    est = json.loads((out / "estimates.json").read_text())
    assert est["complete"] is False and est["stopped"]["reason"] == "interrupted"
    rows = (out / "trajectories.csv").read_text().splitlines()
    assert len(rows) - 1 == est["samples_used"] == est["stopped"]["sample"] - 1
    assert sorted(p.name for p in out.iterdir() if p.name != ".adaptid-manifest.json") == ["estimates.json", "model.json", "model.mat", "trajectories.csv"]


def test_ctrl_c_at_random_moments_keeps_the_older_result(tmp_path):
    """A user's Ctrl-C at random moments of `adaptid fit` into a folder that holds a result:
    every one ends with one line and no traceback, and the folder holds one whole result, the
    older one unless the line says the new one was written first. A Ctrl-C that comes while the
    finished command shuts down leaves its status 0 (never death by SIGINT)."""
    import os
    import random
    import signal
    import time

    exe = [sys.executable, "-m", "adaptid"]
    cfg = os.path.join(os.path.dirname(__file__), "..", "src", "adaptid", "examples", "full_state.toml")
    data, out = tmp_path / "rec.csv", tmp_path / "out"
    subprocess.run([*exe, "simulate", cfg, "--out", str(data)], check=True, capture_output=True)
    subprocess.run([*exe, "fit", cfg, "--data", str(data), "--out", str(out)], check=True, capture_output=True)
    before = (out / "estimates.json").read_bytes()
    t0 = time.perf_counter()
    subprocess.run([*exe, "fit", cfg, "--data", str(data), "--out", str(tmp_path / "timing"), "--no-plots"], check=True, capture_output=True)
    whole = time.perf_counter() - t0
    rng = random.Random(11)
    for _ in range(6):
        proc = subprocess.Popen([*exe, "fit", cfg, "--data", str(data), "--out", str(out), "--no-plots"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(rng.uniform(0.15, 0.8) * whole)
        if proc.poll() is not None:  # finished before the Ctrl-C: nothing to check
            proc.communicate()
            subprocess.run([*exe, "fit", cfg, "--data", str(data), "--out", str(out)], check=True, capture_output=True)
            continue
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode in (0, 130), (proc.returncode, err)
        assert "Traceback" not in err, err
        new = proc.returncode == 0 or "complete result was written" in err
        if proc.returncode == 130:
            assert len(err.strip().splitlines()) == 1 and "interrupted" in err, err
        est = json.loads((out / "estimates.json").read_text())
        assert est["complete"] is True
        assert (out / "states.png").is_file() is not new  # the older result's figure: the new one has none
        if not new:
            assert (out / "estimates.json").read_bytes() == before
        else:  # the new result in place: put the older one back for the next Ctrl-C
            subprocess.run([*exe, "fit", cfg, "--data", str(data), "--out", str(out)], check=True, capture_output=True)
            before = (out / "estimates.json").read_bytes()


LATE = textwrap.dedent(
    """
    import atexit, os, signal, sys
    import adaptid.apps.cli as cli
    from adaptid.apps import entry
    when, cfg, data, out = sys.argv[1:5]
    if when == "shutdown":  # the command has ended; the interpreter is shutting down
        atexit.register(lambda: os.kill(os.getpid(), signal.SIGINT))
    else:  # the result is in place; the summary is being printed
        write = cli._write_fit_held
        def interrupt(*a, **k):
            done = write(*a, **k)
            os.kill(os.getpid(), signal.SIGINT)
            return done
        cli._write_fit_held = interrupt
    sys.argv = ["adaptid", "fit", cfg, "--data", data, "--out", out, "--no-plots"]
    entry.run()
    """
)


def test_a_late_ctrl_c_does_not_hide_the_written_result(tmp_path):
    """A Ctrl-C once the result is in place says so (not "nothing was written"); one that comes
    while the finished command shuts down leaves its status 0, no traceback."""
    import os

    exe = [sys.executable, "-m", "adaptid"]
    cfg = os.path.join(os.path.dirname(__file__), "..", "src", "adaptid", "examples", "full_state.toml")
    data = tmp_path / "rec.csv"
    subprocess.run([*exe, "simulate", cfg, "--out", str(data)], check=True, capture_output=True)
    for when in ("summary", "shutdown"):
        out = tmp_path / when
        p = subprocess.run([sys.executable, "-c", LATE, when, cfg, str(data), str(out)], capture_output=True, text=True, timeout=300)
        assert "Traceback" not in p.stderr and "Exception ignored" not in p.stderr, p.stderr
        assert json.loads((out / "estimates.json").read_text())["complete"] is True
        if when == "shutdown":
            assert p.returncode == 0, p.stderr
        else:
            assert p.returncode == 130 and "the complete result was written first" in p.stderr, p.stderr


def test_a_ctrl_c_inside_an_import_lock_callback_comes_again():
    """Raised inside importlib's weak-reference callback of a module lock, a KeyboardInterrupt
    is printed as "Exception ignored" and dropped; the handler instead lets the signal come
    again a moment later, where it interrupts."""
    code = textwrap.dedent(
        """
        import signal, sys, time
        from adaptid.apps.entry import Interrupt
        handler = Interrupt()
        signal.signal(signal.SIGINT, handler)
        ns = {"handler": handler, "sys": sys}
        exec(compile("def cb():\\n    handler(2, sys._getframe())\\n", "<frozen importlib._bootstrap>", "exec"), ns)
        ns["cb"]()  # returns: nothing raised inside the callback
        try:
            time.sleep(5)
            print("not interrupted")
        except KeyboardInterrupt:
            print("interrupted again", handler.interrupted)
        """
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.strip() == "interrupted again True", (p.stdout, p.stderr)
