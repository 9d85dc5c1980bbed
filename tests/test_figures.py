"""Figures and the report as a user sees them: labels from the recording, legends off the data,
the returned estimate with its band, the figure formats, the trajectories' names and Parquet,
several models in one compare plot, and the page in headless Chromium at 700 and 1280 px."""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from test_cli import run_main

from adaptid.apps.cli import main

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
CONFIG = EXAMPLES / "flight_test.toml"


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """The flight-test example's log and its default fit with figures (about 5 s)."""
    root = tmp_path_factory.mktemp("flight")
    spec = importlib.util.spec_from_file_location("flight_test", EXAMPLES / "flight_test.py")
    ft = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ft)
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert ft.main([str(root)]) == 0
        assert main(["fit", str(CONFIG), "--data", str(root / "flight_test.parquet"), "--out", str(root / "fit")]) == 0
    return root


def _overlaps(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def _legends_clear_of_axes(fig) -> None:
    """Every legend of ``fig`` lies outside every axes that holds data."""
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    assert legends
    for lg in legends:
        box = lg.get_window_extent(r)
        for ax in fig.axes:
            if ax.has_data():
                assert not _overlaps(box, ax.get_window_extent(r)), (lg.get_texts()[0].get_text(), ax.get_title())


def test_parameter_figure_names_entries_by_columns_and_shows_the_returned_estimate_with_its_band():
    """Subplot titles name what an entry couples (recording columns); the returned estimate is
    a line with dashed edges at ±2σ; the averaging window is shaded and explained in the legend."""
    import matplotlib.pyplot as plt

    from adaptid.model.structure import ModelStructure
    from adaptid.outputs.plots import parameters_figure

    mdl = ModelStructure(2, 1, 2, np.zeros((2, 2)), np.zeros((2, 1)), np.ones((2, 2), bool), np.ones((2, 1), bool))
    labels = mdl.parameter_labels(["alpha", "q"], ["elevator"])
    assert labels[:3] == ["A[1,1] (alpha → alpha')", "A[1,2] (q → alpha')", "B[1,1] (elevator → alpha')"]
    t = np.linspace(0, 10, 501)
    theta = np.outer(1 - np.exp(-t), np.arange(1.0, 7.0))
    est, se = np.arange(1.0, 7.0), np.full(6, 0.05)
    fig = parameters_figure(t, theta, labels, truth=est + 0.01, average_from=5.0, estimate=est, std_errors=se, estimate_kind="refined")
    titles = [ax.get_title() for ax in fig.axes if ax.has_data()]
    assert titles == labels
    ax = fig.axes[1]
    levels = sorted(float(line.get_ydata()[0]) for line in ax.lines if len(set(line.get_ydata())) == 1)
    assert np.allclose(levels, [2.0 - 0.1, 2.0, 2.01, 2.0 + 0.1])  # -2σ, the estimate, the truth, +2σ
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "refined estimate ± 2σ" in legend and "true value" in legend
    assert any(s.startswith("averaging window (t ≥ 5 s)") for s in legend)
    _legends_clear_of_axes(fig)
    plt.close(fig)


def test_states_and_kalman_figures_keep_traces_apart_and_legends_off_the_data():
    import matplotlib.pyplot as plt

    from adaptid.outputs.plots import kalman_states_figure, states_figure

    t = np.linspace(0, 40, 2001)
    x = np.column_stack([np.sin(t), np.cos(t)])
    fig = states_figure(t, x + 0.01, x, ["pos [m]", "vel [m/s]"])
    assert [fig.axes[i].get_ylabel() for i in (0, 2)] == ["pos [m]", "vel [m/s]"]
    styles = {line.get_linestyle() for line in fig.axes[0].lines}
    assert len(styles) == 2  # the estimate is dashed over the solid measurement
    assert fig.axes[1].lines[0].get_xdata()[-1] == t[-1]  # the difference over the whole record
    _legends_clear_of_axes(fig)
    plt.close(fig)
    fig = kalman_states_figure(t, x, np.full_like(x, 0.1), x, x[:, :1], ["pos [m]", "x2 (not measured)"])
    assert [ax.get_ylabel() for ax in fig.axes] == ["pos [m]", "x2 (not measured)"]
    _legends_clear_of_axes(fig)
    plt.close(fig)


def test_fit_folder_holds_every_figure_and_the_report_inlines_them(flight):
    fit = flight / "fit"
    for stem in ("states", "parameters", "diagnostics", "kalman_states", "validation", "autocorrelation", "bode", "step"):
        assert (fit / f"{stem}.png").stat().st_size > 5000, stem
    page = (fit / "report.html").read_text(encoding="utf-8")
    assert page.count('src="data:image/png;base64,') == 8
    assert page.index("Verdict:") < page.index("<h2>")  # the verdict at the top
    assert "A[1,2] (q_dps → alpha_deg&#x27;)" in page  # entries named by the recording's columns
    assert "λ<sub>min</sub>(Q)" in page and "A<sub>H</sub>" in page  # math as math
    assert not re.search(r"lambda_min|sigma~|A_H\b|P~", page.split("<h2>Configuration</h2>")[0])


@pytest.mark.parametrize("fmt", ["svg", "pdf"])
def test_figure_format_and_dpi(flight, tmp_path, capsys, fmt):
    code, out, err = run_main(["fit", CONFIG, "--data", flight / "flight_test.parquet", "--out", tmp_path / "f", "--figure-format", fmt,
                               "--dpi", "200", "--trajectories-every", "0"], capsys)
    assert code == 0, err
    files = sorted(p.name for p in (tmp_path / "f").iterdir() if p.suffix in (".png", ".svg", ".pdf"))
    assert files and all(f.endswith("." + fmt) for f in files)
    head = (tmp_path / "f" / f"states.{fmt}").read_bytes()[:200]
    assert head.startswith(b"%PDF") if fmt == "pdf" else b"<svg" in head or b"<?xml" in head
    page = (tmp_path / "f" / "report.html").read_text(encoding="utf-8")
    # svg inlined as it is; a pdf cannot be shown inline, so the report carries a png of it
    assert page.count("data:image/svg+xml;base64," if fmt == "svg" else "data:image/png;base64,") == len(files)


def test_dpi_sets_the_resolution(flight, tmp_path, capsys):
    from PIL import Image

    sizes = []
    for dpi in ("50", "100"):
        code, _, err = run_main(["fit", CONFIG, "--data", flight / "flight_test.parquet", "--out", tmp_path / dpi, "--dpi", dpi,
                                 "--trajectories-every", "0"], capsys)
        assert code == 0, err
        sizes.append(Image.open(tmp_path / dpi / "states.png").size)
    assert sizes[1][0] == pytest.approx(2 * sizes[0][0], abs=2)


def test_bad_figure_format_is_one_line(flight, tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["fit", str(CONFIG), "--data", str(flight / "flight_test.parquet"), "--out", str(tmp_path / "f"), "--figure-format", "jpg"])
    err = capsys.readouterr().err
    assert "argument --figure-format: invalid choice: 'jpg'" in err and "Traceback" not in err


def test_trajectories_named_after_the_recording_and_in_parquet(flight, tmp_path, capsys):
    import pyarrow.parquet as pq

    csv_head = (flight / "fit" / "trajectories.csv").read_text().splitlines()[0].split(",")
    for c in ("time", "de_deg", "alpha_deg", "alpha_deg_prefiltered", "q_dps_hat", "A1_2", "error_alpha_deg",
              "alpha_deg_smoothed", "q_dps_smoothed_sd", "innovation_q_dps"):
        assert c in csv_head, c
    code, out, err = run_main(["fit", CONFIG, "--data", flight / "flight_test.parquet", "--out", tmp_path / "p", "--no-plots",
                               "--trajectories-format", "parquet", "--trajectories-every", "3"], capsys)
    assert code == 0, err
    assert not (tmp_path / "p" / "trajectories.csv").exists()
    table = pq.read_table(tmp_path / "p" / "trajectories.parquet")
    assert table.column_names == csv_head
    full = np.loadtxt(flight / "fit" / "trajectories.csv", delimiter=",", skiprows=1)
    got = np.column_stack([table.column(c).to_numpy() for c in csv_head])
    np.testing.assert_array_equal(got, full[::3])


def test_validate_several_models_in_one_compare_plot(flight, tmp_path, capsys):
    import matplotlib.pyplot as plt

    code, _, err = run_main(["fit", CONFIG, "--data", flight / "flight_test.parquet", "--out", tmp_path / "ls", "--method", "ls",
                             "--no-plots", "--trajectories-every", "0"], capsys)
    assert code == 0, err
    code, out, err = run_main(["validate", CONFIG, "--estimates", flight / "fit", tmp_path / "ls", "--data", flight / "flight_test.parquet",
                               "--out", tmp_path / "v", "--figure-format", "svg"], capsys)
    assert code == 0, err
    assert out.count("validate ") == 2 and "validation.svg" in out and "autocorrelation.svg" in out
    doc = json.loads((tmp_path / "v" / "validation.json").read_text())
    assert [m["estimates"] for m in doc["models"]] == [str(flight / "fit" / "estimates.json"), str(tmp_path / "ls" / "estimates.json")]
    assert doc["fit_percent"] == doc["models"][0]["fit_percent"] != doc["models"][1]["fit_percent"]
    assert (tmp_path / "v" / "validation.svg").stat().st_size > 5000
    plt.close("all")


def _measure(page: Path, width: int) -> dict:
    """The page laid out by headless Chromium in a window ``width`` px wide: the window's
    width, the page's scroll width, and the scroll boxes whose table is cut off."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    js = ("<script>window.addEventListener('load',function(){var c=[];document.querySelectorAll('.tw').forEach(function(w,i){"
          "if(w.scrollWidth>w.clientWidth+1)c.push(i)});document.body.setAttribute('data-measure',JSON.stringify({inner:window.innerWidth,"
          "scroll:document.documentElement.scrollWidth,clipped:c}))});</script>")
    probe = page.with_name(f"probe{width}.html")
    probe.write_text(page.read_text(encoding="utf-8").replace("</body>", js + "</body>"), encoding="utf-8")
    done = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", f"--window-size={width},900",
                           "--virtual-time-budget=5000", "--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=120)
    found = re.search(r'data-measure="([^"]*)"', done.stdout)
    assert found, done.stderr[-2000:]
    import html

    return json.loads(html.unescape(found.group(1)))


@pytest.mark.skipif(not (shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")),
                    reason="headless Chromium is not installed (.ci/run installs it)")
@pytest.mark.parametrize("width", [700, 1280])
def test_report_fits_the_window_in_chromium(flight, width):
    """No sideways scrolling of the page, and no table cut off in its box, at 700 and 1280 px."""
    m = _measure(flight / "fit" / "report.html", width)
    assert m["inner"] == width
    assert m["scroll"] <= width, m
    assert m["clipped"] == [], m


def test_writing_tells_each_file(flight, tmp_path):
    """write_fit's progress hears of every file it writes, the share done rising."""
    from adaptid.apps.fitfiles import fit_prepared, read_for_fit, write_fit
    from adaptid.inputs.config import load

    cfg = load(CONFIG)
    data = read_for_fit(cfg, [str(flight / "flight_test.parquet")])
    fr = fit_prepared(cfg, data)
    heard = []
    write_fit(str(tmp_path / "w"), fr, "flight", True, progress=lambda what, done: heard.append((what, done)))
    names = [w.rsplit("/", 1)[-1] for w, _ in heard]
    assert names[:2] == ["trajectories.csv", "model.mat"] and names[-2:] == ["report.html", "estimates.json"]
    assert {"states.png", "parameters.png", "bode.png", "validation.png"} <= set(names)
    shares = [d for _, d in heard]
    assert shares == sorted(shares) and shares[-1] < 1.0


def test_figures_and_folder_from_python(tmp_path):
    """Notebook use: adaptid.figures gives the Figures by name, labelled with a DataFrame's
    column names; adaptid.save_fit writes the folder adaptid fit writes; bad options are errors."""
    import matplotlib.pyplot as plt
    import pandas as pd
    from conftest import paper_simulation

    import adaptid

    sim = paper_simulation(duration=40.0, noise=0.01, seed=4)
    df = pd.DataFrame({"force": sim.u[:, 0], "pos": sim.y[:, 0], "vel": sim.y[:, 1]}, index=pd.Index(sim.t, name="time"))
    fr = adaptid.fit(df.index, df[["force"]], df[["pos", "vel"]])
    figs = adaptid.figures(fr)
    assert {"parameters", "bode", "step", "states", "diagnostics", "kalman_states"} <= set(figs)
    assert figs["states"].axes[0].get_ylabel() == "pos"
    assert any("force → pos" in ax.get_title() for ax in figs["bode"].axes)
    assert any(ax.get_title() == "B[2,1] (force → vel')" for ax in figs["parameters"].axes)
    for f in figs.values():
        plt.close(f)
    adaptid.save_fit(fr, tmp_path / "o", figure_format="svg", trajectories_format="parquet")
    names = {p.name for p in (tmp_path / "o").iterdir()}
    assert {"estimates.json", "report.html", "trajectories.parquet", "bode.svg", "model.mat"} <= names
    with pytest.raises(adaptid.ConfigError, match="figure_format must be one of png, svg, pdf, got 'gif'"):
        adaptid.save_fit(fr, tmp_path / "x", figure_format="gif")
    assert not (tmp_path / "x").exists()


def test_large_models_get_figures_of_a_bounded_size():
    """A 30-state model: the parameters figure draws MAX_PANELS entries and the state figures
    half as many, each title saying what was left out; one subplot per output's error signal."""
    import matplotlib.pyplot as plt

    from adaptid.outputs.plots import MAX_PANELS, diagnostics_figure, parameters_figure, states_figure

    t = np.linspace(0, 10, 201)
    fig = parameters_figure(t, np.ones((201, 900)), [f"e{k}" for k in range(900)])
    assert sum(ax.has_data() for ax in fig.axes) == MAX_PANELS and "the first 24 of 900 entries" in fig._suptitle.get_text()
    plt.close(fig)
    fig = states_figure(t, np.zeros((201, 30)), np.ones((201, 30)), [f"s{k}" for k in range(30)])
    assert len(fig.axes) == 2 * (MAX_PANELS // 2) and "the first 12 of 30 states" in fig._suptitle.get_text()
    plt.close(fig)
    exc = type("Exc", (), {"t": t[::20], "alpha": np.ones(11), "kappa": np.ones(11), "window": 1.0})
    fig = diagnostics_figure(t, np.column_stack([np.sin(t), 1e-6 * np.cos(t)]), None, exc, ["a", "b"])
    assert [ax.get_ylabel() for ax in fig.axes[:2]] == ["e of a", "e of b"]
    plt.close(fig)
