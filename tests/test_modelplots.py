"""The model figures (outputs/modelplots.py): what they draw, read back from the Figure."""

from __future__ import annotations

import re

import matplotlib

matplotlib.use("Agg", force=True)
import matplotlib.pyplot as plt
import numpy as np
import pytest

from adaptid.identify.validation import residual_statistics
from adaptid.model.structure import ModelStructure
from adaptid.outputs.modelplots import autocorrelation_figure, bode_figure, compare_figure, step_figure

A2 = np.array([[-0.5, 1.0], [-1.0, -0.8]])
B2 = np.array([[0.0], [1.0]])
A3 = np.array([[-1.0, 1.0, 0.0], [0.0, -2.0, 1.0], [0.5, 0.0, -3.0]])
B3 = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.5]])
A_UNSTABLE = np.array([[0.5, 1.0], [-1.0, 0.2]])

FULL = ModelStructure(2, 1, 2, A2, B2, "all", "all")  # q = 6
PARTIAL = ModelStructure(3, 2, 1, A3, B3, [[1, 0, 0], [0, 0, 0], [0, 0, 0]], [[1, 1], [0, 0], [0, 0]])  # q = 3
LABELS2 = dict(input_labels=["u"], output_labels=["y1", "y2"])
LABELS3 = dict(input_labels=["valve", "heater"], output_labels=["T"])


def _band_of(structure, scale):
    return dict(covariance=scale * np.eye(structure.q), theta_of=structure.theta_of, matrices_of=structure.matrices_of)


@pytest.fixture
def figs():
    """Figures made in a test, closed after it."""
    made = []
    yield made
    for fig in made:
        plt.close(fig)


def _response(A, B, p, w):
    """(p, m, W) C (jwI - A)^-1 B computed directly."""
    n = A.shape[0]
    C = np.eye(p, n)
    return np.stack([C @ np.linalg.solve(1j * x * np.eye(n) - A, B) for x in w], axis=-1)


def _axes(fig, title):
    (ax,) = [ax for ax in fig.axes if ax.get_title() == title]
    return ax


def _model(ax):
    (line,) = [line for line in ax.get_lines() if line.get_label() == "model"]
    return line.get_xdata(), line.get_ydata()


def _band(ax, x):
    """(lo, hi) of the shaded band at the abscissae x, or None when the axes has no band."""
    if not ax.collections:
        return None
    (coll,) = ax.collections
    v = coll.get_paths()[0].vertices
    lo, hi = np.empty(len(x)), np.empty(len(x))
    for k, xk in enumerate(x):
        ys = v[np.isclose(v[:, 0], xk, rtol=1e-12, atol=0), 1]
        lo[k], hi[k] = ys.min(), ys.max()
    return lo, hi


def _legend_texts(fig):
    return [t.get_text() for legend in fig.legends for t in legend.get_texts()]


def _used_draws(A, B, structure, cov, samples, seed):
    """The number of stable draws, made as the module docstring says."""
    theta = structure.theta_of(A, B)
    thetas = np.random.default_rng(seed).multivariate_normal(theta, cov, size=samples, method="eigh", check_valid="ignore")
    return sum(np.linalg.eigvals(structure.matrices_of(th)[0]).real.max() < 0 for th in thetas)


# -- Bode -------------------------------------------------------------------


def test_bode_draws_the_frequency_response_of_the_model(figs):
    fig = bode_figure(A2, B2, p=2, title="run 7", **LABELS2)
    figs.append(fig)
    assert fig.get_suptitle() == "run 7"
    eig = np.abs(np.linalg.eigvals(A2))
    for i in range(2):
        am = _axes(fig, f"u → y{i + 1}")
        ap = fig.axes[fig.axes.index(am) + 1]  # the phase axes under it (one column)
        hz, mag = _model(am)
        _, phase = _model(ap)
        G = _response(A2, B2, 2, 2 * np.pi * hz)[i, 0]
        np.testing.assert_allclose(mag, 20 * np.log10(np.abs(G)), atol=1e-9)
        np.testing.assert_allclose(phase, np.rad2deg(np.unwrap(np.angle(G))), atol=1e-7)
        # default span: a decade below the slowest |eig| to a decade above the fastest, in Hz
        assert hz[0] == pytest.approx(eig.min() / 10 / (2 * np.pi)) and hz[-1] == pytest.approx(eig.max() * 10 / (2 * np.pi))
        assert am.get_xscale() == "log" and ap.get_xscale() == "log"
        assert am.get_ylabel() == "magnitude [dB]" and ap.get_ylabel() == "phase [deg]" and ap.get_xlabel() == "frequency [Hz]"
        assert _band(am, hz) is None and _band(ap, hz) is None  # no covariance, no band
    # y1 = 1 / (s^2 + 1.3 s + 1.4): the phase runs from 0 towards -180 without a jump
    _, phase = _model(fig.axes[1])
    assert -10 < phase[0] < 0 and -180 < phase[-1] < -150 and np.all(np.abs(np.diff(phase)) < 5)


def test_bode_band_contains_the_model_and_narrows_with_the_covariance(figs):
    wide = bode_figure(A2, B2, p=2, samples=100, **_band_of(FULL, 1e-3), **LABELS2)
    narrow = bode_figure(A2, B2, p=2, samples=100, **_band_of(FULL, 1e-5), **LABELS2)
    zero = bode_figure(A2, B2, p=2, samples=100, **_band_of(FULL, 0.0), **LABELS2)
    figs += [wide, narrow, zero]
    for k in range(4):  # magnitude and phase axes of both outputs
        x, nominal = _model(wide.axes[k])
        widths = []
        for fig in (wide, narrow, zero):
            lo, hi = _band(fig.axes[k], x)
            assert np.all(lo <= nominal + 1e-9) and np.all(nominal <= hi + 1e-9)
            widths.append(np.mean(hi - lo))
        assert widths[0] > widths[1] > 0 and widths[2] == pytest.approx(0.0, abs=1e-9)
    assert any("95 % band (100 of 100 samples)" in s for s in _legend_texts(wide))


def test_bode_three_states_two_inputs_one_output(figs):
    fig = bode_figure(A3, B3, p=1, **_band_of(PARTIAL, 1e-3), **LABELS3)
    figs.append(fig)
    assert len(fig.axes) == 4  # 2 rows (magnitude, phase) x 2 inputs
    for j, name in enumerate(["valve", "heater"]):
        am = _axes(fig, f"{name} → T")
        ap = fig.axes[fig.axes.index(am) + 2]  # two columns
        hz, mag = _model(am)
        G = _response(A3, B3, 1, 2 * np.pi * hz)[0, j]
        np.testing.assert_allclose(mag, 20 * np.log10(np.abs(G)), atol=1e-9)
        for ax in (am, ap):
            lo, hi = _band(ax, hz)
            _, nominal = _model(ax)
            assert np.all(lo <= nominal + 1e-9) and np.all(nominal <= hi + 1e-9) and np.all(hi - lo > 0)


def test_bode_legend_counts_the_stable_samples_used(figs):
    cov = 0.2 * np.eye(FULL.q)  # wide enough that some draws are unstable
    used = _used_draws(A2, B2, FULL, cov, 200, 3)
    assert 10 <= used < 200
    fig = bode_figure(A2, B2, p=2, covariance=cov, theta_of=FULL.theta_of, matrices_of=FULL.matrices_of, seed=3, **LABELS2)
    figs.append(fig)
    assert f"95 % band ({used} of 200 samples, {200 - used} unstable left out)" in _legend_texts(fig)


def test_bode_given_frequencies_and_simple_callables(figs):
    w = np.logspace(-1, 1, 50)
    fig = bode_figure(A2, B2, p=2, omega=w, covariance=1e-4 * np.eye(6), samples=30,
                      theta_of=lambda A, B: np.concatenate([A.ravel(), B.ravel()]),
                      matrices_of=lambda th: (th[:4].reshape(2, 2), th[4:].reshape(2, 1)), **LABELS2)
    figs.append(fig)
    hz, _ = _model(fig.axes[0])
    np.testing.assert_allclose(hz, w / (2 * np.pi))
    assert _band(fig.axes[0], hz) is not None


def test_bode_grid_is_capped_and_the_title_names_what_is_left_out(figs):
    n = 5
    A = -np.eye(n) + 0.1 * np.diag(np.ones(n - 1), 1)
    fig = bode_figure(A, np.eye(n), p=n, title="big", input_labels=[f"u{k}" for k in range(1, 6)],
                      output_labels=[f"y{k}" for k in range(1, 6)])
    figs.append(fig)
    assert len(fig.axes) == 8 * 4
    titles = {ax.get_title() for ax in fig.axes}
    assert "u4 → y4" in titles and not any("u5" in s or "y5" in s for s in titles)
    assert fig.get_suptitle() == "big\ninputs u5 and outputs y5 not shown"


def test_bad_covariance_is_refused():
    with pytest.raises(ValueError, match="theta_of and matrices_of"):
        bode_figure(A2, B2, p=2, covariance=np.eye(6), **LABELS2)
    with pytest.raises(ValueError, match="6x6"):
        step_figure(A2, B2, p=2, covariance=np.eye(5), theta_of=FULL.theta_of, matrices_of=FULL.matrices_of, **LABELS2)
    with pytest.raises(ValueError, match="labels"):
        bode_figure(A2, B2, p=2, input_labels=["u"], output_labels=["y1"])
    plt.close("all")


# -- step ---------------------------------------------------------------------


def test_step_settles_at_the_dc_gain(figs):
    dc = -np.eye(2, 2) @ np.linalg.solve(A2, B2)
    fig = step_figure(A2, B2, p=2, t_final=40.0, **LABELS2)
    default = step_figure(A2, B2, p=2, **LABELS2)
    figs += [fig, default]
    for i in range(2):
        t, y = _model(_axes(fig, f"u → y{i + 1}"))
        assert t[0] == 0 and t[-1] == pytest.approx(40.0) and y[0] == pytest.approx(0.0, abs=1e-12)
        assert y[-1] == pytest.approx(dc[i, 0], rel=1e-6)
        ax = _axes(default, f"u → y{i + 1}")
        t, y = _model(ax)
        assert t[-1] == pytest.approx(5 / 0.65)  # 5 time constants of Re(eig) = -0.65
        assert abs(y[-1] - dc[i, 0]) < 0.05 * abs(dc[i, 0])
        assert ax.get_ylabel() == f"y{i + 1}"
        assert any(np.allclose(line.get_ydata(), dc[i, 0]) for line in ax.get_lines())  # the steady state drawn
    assert default.axes[-1].get_xlabel() == "t [s]"
    assert not any("unstable" in s for s in [default.get_suptitle()])


def test_step_band_three_states_two_inputs(figs):
    fig = step_figure(A3, B3, p=1, t_final=10.0, samples=40, **_band_of(PARTIAL, 1e-3), **LABELS3)
    none = step_figure(A3, B3, p=1, t_final=10.0, **LABELS3)
    figs += [fig, none]
    dc = -(np.eye(1, 3) @ np.linalg.solve(A3, B3))[0]
    for j, name in enumerate(["valve", "heater"]):
        ax = _axes(fig, f"{name} → T")
        t, y = _model(ax)
        assert y[-1] == pytest.approx(dc[j], rel=1e-3)
        lo, hi = _band(ax, t[1:])  # at t = 0 every draw is 0
        assert np.all(lo <= y[1:] + 1e-9) and np.all(y[1:] <= hi + 1e-9) and np.all(hi - lo > 0)
        assert _band(_axes(none, f"{name} → T"), t) is None


def test_unstable_model_is_drawn_over_a_short_span(figs):
    rate = np.linalg.eigvals(A_UNSTABLE).real.max()
    fig = step_figure(A_UNSTABLE, B2, p=2, **_band_of(FULL, 1e-4), samples=50, **LABELS2)
    bode = bode_figure(A_UNSTABLE, B2, p=2, **_band_of(FULL, 1e-4), samples=50, **LABELS2)
    figs += [fig, bode]
    assert "unstable" in fig.get_suptitle() and "unstable" in bode.get_suptitle()
    t, y = _model(fig.axes[0])
    assert t[-1] == pytest.approx(3 / rate) and np.all(np.isfinite(y))
    assert _band(fig.axes[0], t) is not None  # an unstable model's draws are all used
    assert "95 % band (50 of 50 samples)" in _legend_texts(bode)


# -- residual autocorrelation --------------------------------------------------


def _ar1(N, a, rng):
    e = np.zeros(N)
    w = rng.standard_normal(N)
    for k in range(1, N):
        e[k] = a * e[k - 1] + w[k]
    return e


@pytest.mark.parametrize("N, lags", [(2000, 25), (60, 25), (500, 40)])
def test_autocorrelation_share_outside_equals_residual_statistics(figs, N, lags):
    rng = np.random.default_rng(N)
    E = np.column_stack([rng.standard_normal(N), _ar1(N, 0.8, rng)])
    fig = autocorrelation_figure(E, labels=["white", "ar1"], lags=lags, title="residuals")
    figs.append(fig)
    L = min(lags, N // 4)
    for i, ax in enumerate(fig.axes):
        outside, total = map(int, re.search(r"(\d+) of (\d+) lags outside", ax.get_title()).groups())
        assert total == L
        assert outside / total == residual_statistics(E[:, i], lags).whiteness_outside
        k, r = ax.containers[0].markerline.get_data()  # the stems: r_k at lags 1..L
        d = E[:, i] - E[:, i].mean()
        np.testing.assert_allclose(k, np.arange(1, L + 1))
        np.testing.assert_allclose(r, [d[:-j] @ d[j:] / (d @ d) for j in range(1, L + 1)])
        (band,) = [p for p in ax.patches]
        assert band.get_extents() is not None  # the shaded +-1.96/sqrt(N) band
        lo, hi = band.get_path().transformed(band.get_patch_transform()).get_extents().intervaly
        assert (lo, hi) == pytest.approx((-1.96 / np.sqrt(N), 1.96 / np.sqrt(N)))
    assert residual_statistics(E[:, 1], lags).whiteness_outside > 0.1  # the AR(1) sequence is caught


# -- measured against simulated -------------------------------------------------


def test_compare_one_line_per_model_and_output_with_fit_in_the_legend(figs):
    t = np.linspace(0, 10, 501)
    y = np.column_stack([np.sin(t), np.cos(t)])
    models = [("refined", y, [97.3, 96.14]), ("observer", 0.9 * y, [88.0, 85.0]), ("arx", y, [97.3, -np.inf])]
    fig = compare_figure(t, y, models, labels=["y1", "y2"], title="run 8")
    figs.append(fig)
    assert len(fig.axes) == 2 and fig.get_suptitle() == "run 8"
    fig.canvas.draw()
    for i, ax in enumerate(fig.axes):
        lines = ax.get_lines()
        assert len(lines) == 1 + len(models)
        texts = [s.get_text() for s in ax.get_legend().get_texts()]
        assert texts[0] == "measured"
        assert texts[1:] == [f"refined (fit {[97.3, 96.1][i]} %)", f"observer (fit {[88.0, 85.0][i]} %)",
                             "arx (fit 97.3 %)" if i == 0 else "arx (fit n/a)"]
        styles = [line.get_linestyle() for line in lines[1:]]
        colours = [line.get_color() for line in lines[1:]]
        assert len(set(styles)) == len(models) and len(set(colours)) == len(models)
        assert lines[0].get_color() not in colours
        np.testing.assert_allclose(lines[2].get_ydata(), 0.9 * y[:, i])
        assert ax.get_ylabel() == f"y{i + 1}"
        # the legend is outside the axes, to the right, and inside the figure
        box = ax.get_legend().get_window_extent()
        assert box.x0 >= ax.get_window_extent().x1 and box.x1 <= fig.bbox.x1
    assert fig.axes[-1].get_xlabel() == "t [s]"


def test_compare_thins_long_records_keeping_the_envelope(figs):
    N = 100_001
    t = np.arange(N) * 1e-3
    rng = np.random.default_rng(0)
    y = rng.standard_normal(N)
    y[54321] = 9.0  # a spike must survive
    fig = compare_figure(t, y, [("model", np.zeros(N), [0.0])], labels=["y"])
    figs.append(fig)
    measured = fig.axes[0].get_lines()[0]
    x, v = measured.get_data()
    assert len(x) <= 20_002 and np.all(np.diff(x) > 0)
    assert x[0] == t[0] and x[-1] == t[-1] and v.max() == 9.0 and v.min() == y.min()


# -- files ----------------------------------------------------------------------


def test_figures_save_to_png_svg_and_pdf(figs, tmp_path):
    """The step figure in all three formats, each other figure in one (drawing a figure costs
    about half a second; each format and each figure is written at least once)."""
    t = np.linspace(0, 5, 200)
    y = np.column_stack([np.sin(t), np.cos(t)])
    made = [
        ("step", step_figure(A3, B3, p=1, samples=30, **_band_of(PARTIAL, 1e-4), **LABELS3), ("png", "svg", "pdf")),
        ("bode", bode_figure(A2, B2, p=2, samples=30, **_band_of(FULL, 1e-4), **LABELS2), ("svg",)),
        ("acf", autocorrelation_figure(y, labels=["y1", "y2"]), ("pdf",)),
        ("compare", compare_figure(t, y, [("m", y, [100.0, 100.0])], labels=["y1", "y2"]), ("png",)),
    ]
    figs += [fig for _, fig, _ in made]
    magic = {"png": b"\x89PNG", "svg": b"<?xml", "pdf": b"%PDF"}
    for name, fig, formats in made:
        for ext in formats:
            path = tmp_path / f"{name}.{ext}"
            fig.savefig(path, dpi=60)
            assert path.read_bytes().startswith(magic[ext])
