"""Figures (matplotlib imported lazily, non-interactive backend).

* :func:`plot_states`: in the manner of the paper's Fig. 1 and Fig. 2: one
  subplot per state with the true (or measured) state solid and the estimate
  dotted, and a last subplot with the estimation errors.
* :func:`plot_parameters`: the estimated unknown entries over time, with the
  true values drawn when known and the averaging window shaded.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


MAX_POINTS = 20000  # a line with more samples is drawn through the min and max of each bucket


def _thin(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t, v) reduced to the minimum and maximum of each of MAX_POINTS / 2 buckets, in time
    order: the envelope and the spikes stay, the figure is drawn in a fraction of the time."""
    N = len(t)
    if N <= MAX_POINTS:
        return t, v
    b = -(-N // (MAX_POINTS // 2))
    nb = N // b
    body = v[: nb * b].reshape(nb, b)
    base = np.arange(nb) * b
    idx = np.concatenate([base + np.argmin(body, axis=1), base + np.argmax(body, axis=1), np.arange(nb * b, N)])
    idx = np.unique(np.concatenate([[0, N - 1], idx]))
    return t[idx], v[idx]


def _line(ax, t: np.ndarray, v: np.ndarray, *args, semilog: bool = False, **kw) -> None:
    tt, vv = _thin(np.asarray(t), np.asarray(v))
    (ax.semilogy if semilog else ax.plot)(tt, vv, *args, **kw)


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def plot_states(
    path: Path,
    t: np.ndarray,
    x_hat: np.ndarray,
    reference: np.ndarray,
    *,
    reference_label: str = "true",
    title: str = "",
    zoom: float = 30.0,
) -> None:
    """States (reference solid, estimate dotted) and their errors, like Fig. 1 / Fig. 2.

    reference (N, k) are the true states (k = n) or the measured ones (k = p).
    The state subplots show the first ``zoom`` seconds (where the transient is);
    the error subplot the whole record.
    """
    plt = _plt()
    k = reference.shape[1]
    fig, axes = plt.subplots(k + 1, 1, figsize=(8, 2.2 * (k + 1)))
    first = t <= t[0] + zoom
    for i in range(k):
        ax = axes[i]
        _line(ax, t[first], reference[first, i], "-", lw=1.0, label=f"{reference_label} $x_{i + 1}$")
        _line(ax, t[first], x_hat[first, i], ":", lw=1.4, label=f"estimate $\\hat x_{i + 1}$")
        ax.set_ylabel(f"$x_{i + 1}$")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[k - 1].set_xlabel(f"t [s] (first {zoom:g} s)")
    ax = axes[-1]
    for i in range(k):
        _line(ax, t, reference[:, i] - x_hat[:, i], lw=0.8, label=f"$x_{i + 1} - \\hat x_{i + 1}$")
    ax.set_ylabel("error")
    ax.set_xlabel("t [s]")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_kalman_states(path: Path, t: np.ndarray, x_smoothed: np.ndarray, sd_smoothed: np.ndarray, x_filtered: np.ndarray,
                       y: np.ndarray, names: list[str], *, title: str = "", zoom: float = 30.0) -> None:
    """Each state: the measurement (the first p), the Kalman-filtered estimate and the RTS-smoothed
    one with its 95 % band (1.96 standard deviations), over the first ``zoom`` seconds (as
    plot_states). ``names``: one label per state (the recording's column for a measured one)."""
    plt = _plt()
    first = t <= t[0] + zoom
    t, x_smoothed, sd_smoothed, x_filtered, y = t[first], x_smoothed[first], sd_smoothed[first], x_filtered[first], y[first]
    n, p = x_smoothed.shape[1], y.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.2 * n), squeeze=False)
    for i in range(n):
        ax = axes[i, 0]
        if i < p:
            _line(ax, t, y[:, i], "-", color="0.7", lw=0.6, label="measured")
        tt, lo = _thin(t, x_smoothed[:, i] - 1.96 * sd_smoothed[:, i])
        _, hi = _thin(t, x_smoothed[:, i] + 1.96 * sd_smoothed[:, i])
        if len(tt) == len(t):
            ax.fill_between(t, x_smoothed[:, i] - 1.96 * sd_smoothed[:, i], x_smoothed[:, i] + 1.96 * sd_smoothed[:, i],
                            color="C0", alpha=0.25, lw=0, label="95 % band (smoothed)")
        else:  # a long record: the band's edges through their thinned envelopes
            _line(ax, tt, lo, "-", color="C0", lw=0.4, alpha=0.6, label="95 % band (smoothed)")
            _line(ax, tt, hi, "-", color="C0", lw=0.4, alpha=0.6)
        _line(ax, t, x_filtered[:, i], "--", color="C1", lw=0.8, label="filtered")
        _line(ax, t, x_smoothed[:, i], "-", color="C0", lw=1.0, label="smoothed")
        ax.set_ylabel(names[i] if i < len(names) else f"$x_{i + 1}$")
        ax.grid(alpha=0.3)
        if i == 0:
            ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel(f"t [s] (first {zoom:g} s)")
    if title:
        axes[0, 0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_parameters(
    path: Path,
    t: np.ndarray,
    theta: np.ndarray,
    names: list[str],
    *,
    truth: np.ndarray | None = None,
    average_from: float | None = None,
    title: str = "",
) -> None:
    """Estimated parameters over time; dashed lines at the true values."""
    plt = _plt()
    q = theta.shape[1]
    cols = 2 if q > 1 else 1
    rows = int(np.ceil(q / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(8, 2.0 * rows + 0.6), sharex=True, squeeze=False)
    for k in range(rows * cols):
        ax = axes[k // cols][k % cols]
        if k >= q:
            ax.axis("off")
            continue
        _line(ax, t, theta[:, k], lw=1.0, label="estimate")
        if truth is not None:
            ax.axhline(truth[k], color="k", ls="--", lw=1.0, label="true")
        if average_from is not None:
            ax.axvspan(average_from, t[-1], color="0.9", zorder=0)
        ax.set_ylabel(names[k])
        ax.grid(alpha=0.3)
        if k == 0:
            ax.legend(loc="upper right", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_diagnostics(path: Path, t: np.ndarray, error: np.ndarray, V: np.ndarray | None, exc) -> None:
    """The error signal e(t), V(t) of Eq. (8) / (23) when known, and the excitation level
    (smallest eigenvalue and condition number of the windowed Gram matrix, excitation.py)."""
    plt = _plt()
    rows = 3 if V is not None else 2
    fig, axes = plt.subplots(rows, 1, figsize=(8, 2.3 * rows))
    ax = axes[0]
    for i in range(error.shape[1]):
        _line(ax, t, error[:, i], lw=0.7, label=f"$e_{i + 1}$")
    ax.set_ylabel("error signal")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    if V is not None:
        ax = axes[1]
        _line(ax, t, np.maximum(V, 1e-300), lw=1.0, semilog=True)
        ax.set_ylabel("V(t)")
        ax.grid(alpha=0.3)
    ax = axes[-1]
    ax.semilogy(exc.t, np.maximum(exc.alpha, 1e-300), "o-", ms=3, lw=1.0, label=r"$\lambda_{min}$ of the window Gram matrix")
    ax.set_ylabel(r"$\lambda_{min}$")
    ax.set_xlabel(f"t [s] (windows of {exc.window:.3g} s)")
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.semilogy(exc.t, exc.kappa, "s--", ms=3, lw=0.8, color="tab:red", label=r"condition number $\kappa$")
    ax2.set_ylabel(r"$\kappa$", color="tab:red")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_validation(
    path: Path, t: np.ndarray, y: np.ndarray, y_sim: np.ndarray, fit: np.ndarray, title: str = "", names: list[str] | None = None
) -> None:
    """Measured outputs and the identified model's simulated outputs, with the fit % of each."""
    plt = _plt()
    p = y.shape[1]
    names = names or [f"$y_{i + 1}$" for i in range(p)]
    fig, axes = plt.subplots(p, 1, figsize=(8, 2.2 * p), sharex=True, squeeze=False)
    for i in range(p):
        ax = axes[i][0]
        _line(ax, t, y[:, i], "-", lw=0.8, color="0.4", label=f"measured {names[i]}")
        _line(ax, t, y_sim[:, i], "-", lw=1.2, label=f"model (fit {fit[i]:.1f} %)")
        ax.set_ylabel(names[i])
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1][0].set_xlabel("t [s]")
    if title:
        axes[0][0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
