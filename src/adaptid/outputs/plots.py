"""Figures of a fit (matplotlib imported lazily, non-interactive backend). Each ``*_figure``
function returns a matplotlib Figure; :class:`FigureSet` saves them in the format and at the
resolution asked for (``--figure-format png|svg|pdf``, ``--dpi``) and keeps what the report
embeds.

* :func:`states_figure`: in the manner of the paper's Fig. 1 and Fig. 2: per state, the
  measured (or true) state and the observer's estimate x̂ over the first seconds, and beside
  it their difference over the whole record.
* :func:`parameters_figure`: the observer's estimates of the unknown entries over time, the
  averaging window shaded, the estimate the fit returns with its ±2σ band, the truth when known.
* :func:`diagnostics_figure`: the error signal, V(t) and the excitation level.
* :func:`kalman_states_figure`: the Kalman-filtered and RTS-smoothed states with 95 % bands.
* :func:`validation_figure`: measured outputs against the model's simulation
  (modelplots.compare_figure with one model).

Labels come from the recording's column names and units (Config.state_labels,
FitResult.parameter_labels); legends sit outside the axes so that no trace is hidden.
"""

from __future__ import annotations

import base64
import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .drawing import MAX_POINTS, pyplot, thin

FORMATS = ("png", "svg", "pdf")
REPORT_DPI = 110  # the PNG a report embeds when the figures are PDF
MAX_PANELS = 24  # at most this many entries in the parameters figure, and half as many states or outputs
# in the others (a model of 50 states would draw thousands of axes); the title says what was left out


def _shown(k: int, cap: int, what: str) -> tuple[int, str]:
    """How many of k panels are drawn, and the note for the title when not all are."""
    return (k, "") if k <= cap else (cap, f" (the first {cap} of {k} {what}; all are in the trajectories)")


def _line(ax, t: np.ndarray, v: np.ndarray, *args, semilog: bool = False, **kw):
    tt, vv = thin(np.asarray(t), np.asarray(v))
    return (ax.semilogy if semilog else ax.plot)(tt, vv, *args, **kw)


def _legend_below(fig, handles, labels, ncol: int | None = None) -> None:
    """One legend for the whole figure, under the axes (constrained layout makes room for it)."""
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncol=ncol or min(len(handles), 4), fontsize=8, frameon=False)


@dataclass
class FigureSet:
    """Where the figures of one result go: ``folder``/<stem>.<fmt> at ``dpi``. ``embedded``
    keeps, per stem, the image the report shows (the file itself for png and svg; a PNG drawn
    at REPORT_DPI for pdf, which a page cannot show inline)."""

    folder: Path
    fmt: str = "png"
    dpi: float = 110
    tick: Callable[[str], None] | None = None  # told the name of each figure before it is drawn to its file
    embedded: dict[str, tuple[str, bytes]] = field(default_factory=dict)
    written: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.fmt not in FORMATS:
            raise ValueError(f"figure format must be one of {', '.join(FORMATS)}, got {self.fmt!r}")
        self.folder = Path(self.folder)

    def save(self, fig, stem: str) -> Path:
        """Write ``fig`` as <stem>.<fmt> and close it."""
        plt = pyplot()
        path = self.folder / f"{stem}.{self.fmt}"
        if self.tick is not None:
            self.tick(path.name)
        try:
            fig.savefig(path, dpi=self.dpi)
            if self.fmt == "pdf":
                buf = io.BytesIO()
                fig.savefig(buf, format="png", dpi=REPORT_DPI)
                self.embedded[stem] = ("image/png", buf.getvalue())
            else:
                self.embedded[stem] = ("image/svg+xml" if self.fmt == "svg" else "image/png", path.read_bytes())
        finally:
            plt.close(fig)
        self.written.append(path.name)
        return path

    def html(self, stem: str, alt: str) -> str:
        """An <img> of the figure, inlined as a data URI; "" when it was not drawn."""
        if stem not in self.embedded:
            return ""
        import html

        mime, data = self.embedded[stem]
        return f'<figure><img alt="{html.escape(alt)}" src="data:{mime};base64,{base64.b64encode(data).decode("ascii")}"></figure>'


def states_figure(t: np.ndarray, x_hat: np.ndarray, reference: np.ndarray, labels: list[str], *,
                  reference_label: str = "measured", title: str = "", zoom: float = 30.0):
    """Per state (a row each): the reference (measured or true, grey) and the observer's
    estimate x̂ (dashed) over the first ``zoom`` seconds, where the transient is; beside it
    reference − x̂ over the whole record. reference (N, k): the true states (k = n) or the
    measured ones (k = p); labels: one per state."""
    plt = pyplot()
    k, note = _shown(reference.shape[1], MAX_PANELS // 2, "states")
    fig, axes = plt.subplots(k, 2, figsize=(9, 1.9 * k + 1.2), squeeze=False, layout="constrained",
                             gridspec_kw={"width_ratios": [3, 2]})
    first = t <= t[0] + zoom
    for i in range(k):
        ax, er = axes[i]
        _line(ax, t[first], reference[first, i], "-", color="0.55", lw=2.0, label=reference_label)
        _line(ax, t[first], x_hat[first, i], "--", color="C0", lw=1.1, label="observer estimate x̂")
        ax.set_ylabel(labels[i] if i < len(labels) else f"x{i + 1}", fontsize=9)
        _line(er, t, reference[:, i] - x_hat[:, i], color="C3", lw=0.6, label=f"{reference_label} − x̂")
        er.set_ylabel("difference", fontsize=9)
        for a in (ax, er):
            a.grid(alpha=0.3)
            a.tick_params(labelsize=8)
    axes[0, 0].set_title(f"first {zoom:g} s", fontsize=9)
    axes[0, 1].set_title("whole record", fontsize=9)
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    h1, l1 = axes[0, 0].get_legend_handles_labels()
    h2, l2 = axes[0, 1].get_legend_handles_labels()
    _legend_below(fig, h1 + h2, l1 + l2)
    fig.suptitle((title or f"{reference_label} states and the observer's estimate x̂") + note)
    return fig


def parameters_figure(t: np.ndarray, theta: np.ndarray, labels: list[str], *, truth: np.ndarray | None = None,
                      average_from: float | None = None, estimate: np.ndarray | None = None,
                      std_errors: np.ndarray | None = None, estimate_kind: str = "", title: str = ""):
    """The observer's estimates θ̂(t) of each unknown entry (a subplot each, titled with its
    label). Shaded: the averaging window, over which θ̂ is averaged into the averaged estimate.
    ``estimate``: the value the fit returns (``estimate_kind``: refined, average, segments),
    drawn as a line, with its ±2σ band when ``std_errors`` are given; ``truth`` dashed."""
    plt = pyplot()
    q, note = _shown(theta.shape[1], MAX_PANELS, "entries")
    cols = 2 if q > 1 else 1
    rows = int(np.ceil(q / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(9, 1.7 * rows + 1.4), sharex=True, squeeze=False, layout="constrained")
    handles: dict[str, object] = {}
    kind = estimate_kind or "returned"
    for k in range(rows * cols):
        ax = axes[k // cols][k % cols]
        if k >= q:
            ax.axis("off")
            continue
        if average_from is not None:
            handles[f"averaging window (t ≥ {average_from:.4g} s): θ̂ is averaged here"] = ax.axvspan(average_from, t[-1], color="0.92", lw=0, zorder=0)
        (h,) = _line(ax, t, theta[:, k], color="C0", lw=1.0)
        handles["observer estimate θ̂(t)"] = h
        if estimate is not None:
            e = float(estimate[k])
            if std_errors is not None and np.isfinite(std_errors[k]):
                s = 2.0 * float(std_errors[k])
                ax.axhspan(e - s, e + s, facecolor="C1", alpha=0.12, lw=0)
                for edge in (e - s, e + s):
                    ax.axhline(edge, color="C1", lw=0.7, ls=(0, (2, 2)))
            handles[f"{kind} estimate" if std_errors is None else f"{kind} estimate ± 2σ"] = ax.axhline(e, color="C1", lw=1.4)
        if truth is not None:
            handles["true value"] = ax.axhline(truth[k], color="k", ls=(0, (4, 3)), lw=1.0)
        ax.set_title(labels[k], fontsize=9)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    _legend_below(fig, list(handles.values()), list(handles))
    fig.suptitle((title or "estimated entries") + note)
    return fig


def diagnostics_figure(t: np.ndarray, error: np.ndarray, V: np.ndarray | None, exc, labels: list[str]):
    """The error signal e(t) of each measured output (Eq. 6 / 19; a subplot each, so that
    outputs of different scales do not hide each other), V(t) of Eq. (8) / (23) when known,
    and the excitation level: the smallest eigenvalue and the condition number of the windowed
    Gram matrix (excitation.py)."""
    plt = pyplot()
    p, note = _shown(error.shape[1], MAX_PANELS // 2, "outputs")
    rows = p + (2 if V is not None else 1)
    fig, axes = plt.subplots(rows, 1, figsize=(9, 1.7 * p + 2.4 * (rows - p) + 0.8), layout="constrained",
                             gridspec_kw={"height_ratios": [1.0] * p + [1.4] * (rows - p)})
    for i in range(p):
        ax = axes[i]
        _line(ax, t, error[:, i], lw=0.7, color=f"C{i % 10}")
        ax.set_ylabel(f"e of {labels[i] if i < len(labels) else f'y{i + 1}'}", fontsize=9)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    axes[0].set_title("error signal of the observer (measurement − estimate)" + note, fontsize=9)
    axes[p - 1].set_xlabel("t [s]")
    if V is not None:
        ax = axes[p]
        _line(ax, t, np.maximum(V, 1e-300), lw=1.0, semilog=True)
        ax.set_ylabel("V(t)")
        ax.set_title("Lyapunov function V", fontsize=9)
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    ax = axes[-1]
    ax.semilogy(exc.t, np.maximum(exc.alpha, 1e-300), "o-", ms=3, lw=1.0, label=r"$\lambda_{min}$ of the window's Gram matrix")
    ax.set_ylabel(r"$\lambda_{min}$")
    ax.set_xlabel(f"t [s] (windows of {exc.window:.3g} s)")
    ax.set_title("excitation", fontsize=9)
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.semilogy(exc.t, exc.kappa, "s--", ms=3, lw=0.8, color="tab:red", label=r"condition number $\kappa$")
    ax2.set_ylabel(r"$\kappa$", color="tab:red")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    _legend_below(fig, h1 + h2, l1 + l2)
    return fig


def kalman_states_figure(t: np.ndarray, x_smoothed: np.ndarray, sd_smoothed: np.ndarray, x_filtered: np.ndarray,
                         y: np.ndarray, names: list[str], *, title: str = "", zoom: float = 30.0):
    """Each state: the measurement (the first p), the Kalman-filtered estimate and the RTS-smoothed
    one with its 95 % band (1.96 standard deviations), over the first ``zoom`` seconds (as
    states_figure). ``names``: one label per state (the recording's column for a measured one)."""
    plt = pyplot()
    first = t <= t[0] + zoom
    t, x_smoothed, sd_smoothed, x_filtered, y = t[first], x_smoothed[first], sd_smoothed[first], x_filtered[first], y[first]
    (n, note), p = _shown(x_smoothed.shape[1], MAX_PANELS // 2, "states"), y.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(9, 1.9 * n + 1.2), squeeze=False, sharex=True, layout="constrained")
    handles: dict[str, object] = {}
    for i in range(n):
        ax = axes[i, 0]
        if i < p:
            (handles["measured"],) = _line(ax, t, y[:, i], "-", color="0.7", lw=0.6)
        lo, hi = x_smoothed[:, i] - 1.96 * sd_smoothed[:, i], x_smoothed[:, i] + 1.96 * sd_smoothed[:, i]
        if len(t) <= MAX_POINTS:
            handles["95 % band of the smoothed state"] = ax.fill_between(t, lo, hi, color="C0", alpha=0.25, lw=0)
        else:  # a long record: the band's edges through their thinned envelopes
            (handles["95 % band of the smoothed state"],) = _line(ax, t, lo, "-", color="C0", lw=0.4, alpha=0.6)
            _line(ax, t, hi, "-", color="C0", lw=0.4, alpha=0.6)
        (handles["Kalman-filtered"],) = _line(ax, t, x_filtered[:, i], "--", color="C1", lw=0.8)
        (handles["RTS-smoothed"],) = _line(ax, t, x_smoothed[:, i], "-", color="C0", lw=1.0)
        ax.set_ylabel(names[i] if i < len(names) else f"x{i + 1}", fontsize=9)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    axes[-1, 0].set_xlabel(f"t [s] (first {zoom:g} s)")
    _legend_below(fig, list(handles.values()), list(handles))
    fig.suptitle((title or "states from the returned model: Kalman filter and RTS smoother") + note)
    return fig


def validation_figure(t: np.ndarray, y: np.ndarray, y_sim: np.ndarray, fit: np.ndarray, names: list[str], *, title: str = "",
                      model: str = "model"):
    """Measured outputs and the identified model's simulated outputs, with the fit % of each
    (modelplots.compare_figure with one model)."""
    from .modelplots import compare_figure

    return compare_figure(t, y, [(model, y_sim, fit)], labels=names, title=title)


__all__ = ["FORMATS", "FigureSet", "diagnostics_figure", "kalman_states_figure", "parameters_figure", "states_figure", "validation_figure"]
