"""observer/filters.py computes what scipy.signal computes, without its second of import time:
the analog Butterworth in state space, the digital one in sections and its zero-phase
application, Welch's density and the Savitzky-Golay filter, checked against scipy.signal on the
arguments adaptid uses and beyond."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from adaptid.observer.filters import butter_sos, butterworth_lowpass, savgol_filter, sosfiltfilt, welch


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5, 8])
@pytest.mark.parametrize("wc", [0.3, 2 * np.pi * 1.24, 700.0])
def test_butterworth_is_scipys(order, wc):
    z, p, k = scipy.signal.butter(order, wc, btype="low", analog=True, output="zpk")
    ref = scipy.signal.zpk2ss(z, p, k)
    ours = butterworth_lowpass(order, wc)
    for a, b in zip(ours, ref):
        np.testing.assert_allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float), rtol=1e-12, atol=1e-12 * wc**order)
    F, G, H, D = ours
    assert np.all(np.linalg.eigvals(F).real < 0)
    assert float((-H @ np.linalg.solve(F, G))[0, 0]) == pytest.approx(1.0, rel=1e-10)  # unit gain at DC


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5, 6, 8])
@pytest.mark.parametrize(("fc", "fs"), [(2.0, 50.0), (20.0, 50.0), (0.05, 50.0), (0.2, 1000.0), (120.0, 1000.0)])
def test_zero_phase_butterworth_is_scipys(order, fc, fs):
    ours, ref = butter_sos(order, fc, fs), scipy.signal.butter(order, fc, fs=fs, output="sos")
    assert ours.shape == ref.shape
    # the same sections up to their order: the same poles, zeros and gain
    np.testing.assert_allclose(np.sort_complex(np.concatenate([np.roots(s[3:]) for s in ours])),
                               np.sort_complex(np.concatenate([np.roots(s[3:]) for s in ref])), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.prod(ours[:, :3].sum(axis=1) / ours[:, 3:].sum(axis=1)), 1.0, rtol=1e-12)
    rng = np.random.default_rng(order)
    x = np.cumsum(rng.standard_normal((3000, 2)), axis=0) + np.sin(0.01 * np.arange(3000))[:, None]
    got, want = sosfiltfilt(ours, x, axis=0), scipy.signal.sosfiltfilt(ref, x, axis=0)
    # to rounding: 1e-13 of the signal for cutoffs of a few % of the sample rate; the filter's own
    # conditioning (poles within 1e-3 of z = 1) allows 1e-9 at a cutoff of 2e-4 of it
    tol = 1e-13 if fc / fs > 0.01 else 1e-9
    assert np.abs(got - want).max() <= tol * np.abs(want).max()
    with pytest.raises(ValueError, match="longer than padlen"):
        sosfiltfilt(ours, x[:5], axis=0)


@pytest.mark.parametrize(("N", "nper"), [(2000, 250), (2001, 250), (999, 64), (64, 64), (5000, 333)])
def test_welch_is_scipys(N, nper):
    rng = np.random.default_rng(N)
    t = np.arange(N) / 50.0
    x = np.column_stack([np.sin(2 * np.pi * 1.3 * t) + 0.1 * rng.standard_normal(N), rng.standard_normal(N) + 3.0])
    f0, P0 = scipy.signal.welch(x, fs=50.0, nperseg=nper, axis=0)
    f1, P1 = welch(x, 50.0, nper)
    np.testing.assert_allclose(f1, f0, rtol=1e-14)
    np.testing.assert_allclose(P1, P0, rtol=1e-10, atol=1e-14 * np.abs(P0).max())


@pytest.mark.parametrize(("window", "order", "deriv"), [(5, 2, 0), (7, 3, 0), (7, 3, 1), (25, 3, 1), (11, 4, 2), (3, 1, 0)])
def test_savgol_is_scipys(window, order, deriv):
    rng = np.random.default_rng(window)
    x = np.cumsum(rng.standard_normal((400, 3)), axis=0)
    ref = scipy.signal.savgol_filter(x, window, order, deriv=deriv, delta=0.02, axis=0)
    np.testing.assert_allclose(savgol_filter(x, window, order, deriv=deriv, delta=0.02), ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
    one = scipy.signal.savgol_filter(x[:, 0], window, order, deriv=deriv, delta=0.02)
    np.testing.assert_allclose(savgol_filter(x[:, 0], window, order, deriv=deriv, delta=0.02), one, rtol=1e-9, atol=1e-9 * np.abs(one).max())
    with pytest.raises(ValueError, match="longer than the record"):
        savgol_filter(x[: window - 1], window, order)


def test_a_stream_that_chooses_does_not_import_scipy_signal(tmp_path):
    """The start-up of a stream with only [model] and [data] (prefilter, band, plant speed, gains)
    runs without scipy.signal."""
    import subprocess
    import sys

    from conftest import paper_simulation

    sim = paper_simulation(duration=60.0, noise=0.02)
    rec = tmp_path / "r.csv"
    np.savetxt(rec, np.column_stack([sim.t, sim.u, sim.y]), delimiter=",", header="t,u,x1,x2", comments="")
    cfg = tmp_path / "d.toml"
    cfg.write_text('[model]\nn = 2\nm = 1\nA = [[0.0, 0.0], [0.0, 0.0]]\nB = [[0.0], [0.0]]\n'
                   '[data]\ntime = "t"\ninputs = ["u"]\noutputs = ["x1", "x2"]\n', encoding="utf-8")
    code = ("import sys\nfrom adaptid.apps.entry import main\n"
            "main(['stream', sys.argv[1], '--alarms'])\n"
            "print('scipy.signal' in sys.modules, file=sys.stderr)")
    with open(rec, "rb") as f:
        r = subprocess.run([sys.executable, "-c", code, str(cfg)], stdin=f, capture_output=True, text=True)
    err = r.stderr.strip().splitlines()
    assert "chosen from the first 2000 samples" in err[0] and "prefilter causal-butterworth" in err[0], r.stderr
    assert err[-1] == "False", r.stderr
