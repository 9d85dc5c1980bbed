"""Figures of an identified model x' = A x + B u, y = [I_p 0] x (D = 0).

Each function returns a ``matplotlib.figure.Figure`` (matplotlib imported on use, the
non-interactive backend); the caller saves it in the format and resolution asked for.

* :func:`bode_figure`: magnitude [dB] and phase [deg] of every input -> output pair over
  frequency [Hz], one column per input and two rows (magnitude, phase) per output.
* :func:`step_figure`: the unit step response of every input -> output pair, with the
  steady state (the DC gain -C A^-1 B) of a stable model.
* :func:`autocorrelation_figure`: the sample autocorrelation of the residuals of each
  output at lags 1..L against the 95 % band +-1.96/sqrt(N) of white noise, the same
  r_k and the same count as ``identify.validation.residual_statistics``.
* :func:`compare_figure`: the measured outputs against the simulated outputs of one or
  more models, with each model's fit % in the legend.

The 95 % bands of the Bode and step figures come from the covariance of the unknown
entries theta of [A B], as the output-error refinement estimates it (linear-Gaussian
assumption: theta ~ N(theta_hat, covariance)). ``samples`` draws are taken,
``np.random.default_rng(seed).multivariate_normal(theta_hat, covariance, samples,
method="eigh")``, each turned into (A, B) by ``matrices_of``; the response of each draw
is computed and the band is the 2.5-97.5 percentile of magnitude, phase or step response
at each frequency or time. For a stable model the draws that are not stable are left out
(the legend says how many were used); for a model that is not stable all are used. The
band is a picture of the parameter uncertainty propagated through the model, not a
confidence statement about the plant beyond that assumption.

The nominal curves are computed with python-control (``control.frequency_response``,
``control.step_response``); the draws with the same formulas vectorized in numpy and
scipy (G(jw) = C (jwI - A)^-1 B; the exact zero-order-hold discretization that
``control.c2d`` makes, stepped forward), many times faster than a python-control call
per draw.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from .drawing import MAX_POINTS, pyplot, thin

MAX_SIDE = 4  # at most this many inputs and this many outputs in a Bode or step grid
MIN_DRAWS = 10  # fewer usable draws than this: no band
_STYLES = ("-", "--", "-.", ":")
_COLOURS = ("C0", "C1", "C2", "C3", "C4", "C5", "C6", "C8", "C9")  # C7 (grey) is the measurement
_LINE = "C0"  # the nominal curve and its band


# -- the model and its draws ----------------------------------------------


def _system(A, B, p: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    B = np.asarray(B, dtype=float).reshape(n, -1)
    if A.shape != (n, n) or not 1 <= p <= n:
        raise ValueError(f"A must be square and 1 <= p <= n, got A {A.shape} and p = {p}")
    return A, B, np.eye(p, n)  # C = [I_p 0]


def _stable(A: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(A))) and float(np.linalg.eigvals(A).real.max()) < 0.0


def _status(A: np.ndarray) -> str:
    """The note for the title of a model that is not asymptotically stable."""
    top = float(np.linalg.eigvals(A).real.max())
    return "unstable model" if top > 0 else "" if top < 0 else "marginally stable model (eigenvalue on the imaginary axis)"


def _shown(input_labels: Sequence[str], output_labels: Sequence[str], m: int, p: int) -> tuple[int, int, str]:
    """How many inputs and outputs are drawn, and the note for the title on those left out."""
    if len(input_labels) != m or len(output_labels) != p:
        raise ValueError(f"{m} input and {p} output labels are needed, got {len(input_labels)} and {len(output_labels)}")
    mi, po = min(m, MAX_SIDE), min(p, MAX_SIDE)
    left = [f"{what} {', '.join(labels[k:])}" for what, labels, k in (("inputs", input_labels, mi), ("outputs", output_labels, po))
            if len(labels) > k]
    return mi, po, (" and ".join(left) + " not shown") if left else ""


def _suptitle(fig, *parts: str) -> None:
    text = "\n".join(s for s in parts if s)
    if text:
        fig.suptitle(text)


def _draws(A, B, covariance, theta_of, matrices_of, samples: int, seed: int) -> tuple[list, str]:
    """The (A, B) of the draws of theta ~ N(theta_of(A, B), covariance) that the band is made of,
    and a note when there is no band to draw."""
    if covariance is None:
        return [], ""
    if theta_of is None or matrices_of is None:
        raise ValueError("a covariance needs theta_of and matrices_of to draw models from it")
    theta = np.asarray(theta_of(A, B), dtype=float).ravel()
    cov = np.asarray(covariance, dtype=float)
    if cov.shape != (theta.size, theta.size):
        raise ValueError(f"covariance must be {theta.size}x{theta.size} (the unknowns theta), got {cov.shape}")
    if not np.all(np.isfinite(cov)):
        return [], "no band: covariance not finite"
    rng = np.random.default_rng(seed)
    thetas = rng.multivariate_normal(theta, (cov + cov.T) / 2, size=int(samples), method="eigh", check_valid="ignore")
    stable = _stable(A)
    drawn = [tuple(np.asarray(M, dtype=float) for M in matrices_of(th)) for th in thetas]
    used = [(As, Bs.reshape(B.shape)) for As, Bs in drawn if np.all(np.isfinite(As)) and (not stable or _stable(As))]
    if len(used) < MIN_DRAWS:
        return [], f"no band: {len(used)} of {len(thetas)} samples stable"
    skipped = len(thetas) - len(used)
    return used, f"95 % band ({len(used)} of {len(thetas)} samples" + (f", {skipped} unstable left out)" if skipped else ")")


def _band_handles(ax_handles: list, note: str, band: bool):
    """The figure legend's handles: the model, and the band or the note why there is none."""
    from matplotlib.patches import Patch

    handles = list(ax_handles)
    if note:
        handles.append(Patch(facecolor=_LINE, alpha=0.25 if band else 0.0, edgecolor="none", label=note))
    return handles


# -- Bode ----------------------------------------------------------------------


def _omega(A: np.ndarray) -> np.ndarray:
    """400 frequencies [rad/s] from a decade below the slowest nonzero |eig(A)| to a decade above the fastest."""
    mags = np.abs(np.linalg.eigvals(A))
    nz = mags[mags > 1e-9 * max(float(mags.max()), 1.0)]
    lo, hi = (float(nz.min()) / 10, float(nz.max()) * 10) if nz.size else (1e-2, 1e2)
    return np.logspace(np.log10(lo), np.log10(hi), 400)


def _frequency_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(p, m, W) complex C (jwI - A)^-1 B."""
    n = A.shape[0]
    G = np.linalg.solve(1j * w[:, None, None] * np.eye(n) - A, np.broadcast_to(B.astype(complex), (len(w),) + B.shape))
    return np.moveaxis(C @ G, 0, -1)


def _db(mag: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        out = 20 * np.log10(mag)
    return np.where(np.isfinite(out), out, np.nan)


def bode_figure(
    A: np.ndarray, B: np.ndarray, *, p: int, covariance: np.ndarray | None = None,
    theta_of: Callable | None = None, matrices_of: Callable | None = None,
    input_labels: Sequence[str], output_labels: Sequence[str], title: str = "",
    samples: int = 200, seed: int = 0, omega: np.ndarray | None = None,
):
    """Bode diagram of every input -> output pair of x' = A x + B u, y = [I_p 0] x.

    One column per input, two rows per output: magnitude [dB] above phase [deg], against
    frequency [Hz] on a log axis; at most MAX_SIDE inputs and outputs (the title names those
    left out). The frequencies are ``omega`` [rad/s] when given, else a decade below the
    slowest nonzero |eig(A)| to a decade above the fastest. The phase is unwrapped along
    frequency, starting in (-180, 180] at the lowest frequency.

    With ``covariance`` (q x q, of theta = theta_of(A, B)) and ``matrices_of`` (theta ->
    (A, B)) a 95 % band is shaded: the 2.5-97.5 percentiles over ``samples`` draws (module
    docstring), each draw's phase unwrapped and put on the model's branch at the lowest
    frequency. Returns the Figure.
    """
    import control

    plt = pyplot()
    A, B, C = _system(A, B, p)
    mi, po, left = _shown(input_labels, output_labels, B.shape[1], p)
    w = _omega(A) if omega is None else np.sort(np.asarray(omega, dtype=float).ravel())
    if w.size < 2 or w[0] <= 0:
        raise ValueError("omega must hold at least two positive frequencies [rad/s]")
    resp = control.frequency_response(control.ss(A, B, C, np.zeros((p, B.shape[1]))), w, squeeze=False)
    mag, phase = _db(resp.magnitude), np.rad2deg(np.unwrap(resp.phase, axis=-1))
    draws, note = _draws(A, B, covariance, theta_of, matrices_of, samples, seed)
    bands = (None, None)
    if draws:
        G = np.stack([_frequency_response(As, Bs, C, w) for As, Bs in draws])  # (S, p, m, W)
        ph = np.rad2deg(np.unwrap(np.angle(G), axis=-1))
        ph -= 360 * np.round((ph[..., :1] - phase[..., :1]) / 360)  # onto the model's branch
        bands = (np.nanpercentile(_db(np.abs(G)), [2.5, 97.5], axis=0), np.percentile(ph, [2.5, 97.5], axis=0))
    hz = w / (2 * np.pi)
    fig, axes = plt.subplots(2 * po, mi, figsize=(max(6.0, 3.6 * mi), 2.3 * 2 * po + 1.0), sharex="col", squeeze=False,
                             layout="constrained")
    from matplotlib.ticker import MaxNLocator

    for i in range(po):
        for j in range(mi):
            am, ap = axes[2 * i, j], axes[2 * i + 1, j]
            am.set_title(f"{input_labels[j]} → {output_labels[i]}")
            if not np.any(resp.magnitude[i, j] > 1e-12 * max(float(np.max(resp.magnitude)), 1e-300)):
                for ax in (am, ap):
                    ax.text(0.5, 0.5, "no path (zero response)", transform=ax.transAxes, ha="center", va="center", color="0.4")
                    ax.set_xscale("log")
                    ax.set_xlim(hz[0], hz[-1])
                    ax.set_yticks([])
            else:
                for ax, nominal, band in ((am, mag[i, j], bands[0]), (ap, phase[i, j], bands[1])):
                    if band is not None:
                        ax.fill_between(hz, band[0, i, j], band[1, i, j], color=_LINE, alpha=0.25, linewidth=0)
                    ax.semilogx(hz, nominal, color=_LINE, linewidth=1.5, label="model")
                    ax.grid(True, which="both", alpha=0.3)
                ap.yaxis.set_major_locator(MaxNLocator(nbins=6, steps=[1, 1.5, 3, 4.5, 9, 10]))
            am.set_ylabel("magnitude [dB]")
            ap.set_ylabel("phase [deg]")
            ap.set_xlabel("frequency [Hz]")
            ap.tick_params(labelbottom=True)  # each output's frequency axis under its phase
    _suptitle(fig, title, _status(A), left)
    from matplotlib.lines import Line2D

    handles = _band_handles([Line2D([], [], color=_LINE, linewidth=1.5, label="model")], note, bool(draws))
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), frameon=False)
    return fig


# -- step ----------------------------------------------------------------------


def _span(A: np.ndarray) -> float:
    """About 5 time constants of the slowest decaying mode (10 / the fastest |eig| when none
    decays); for an unstable model the time its fastest growing mode grows by e^3 (about 20x)
    if shorter; at most 100 periods of the fastest oscillation and 1e5 / the fastest |eig|."""
    lam = np.linalg.eigvals(A)
    scale = max(float(np.abs(lam).max()), 1e-12)
    decay = -lam.real[lam.real < -1e-12 * scale]
    T = 5.0 / float(decay.min()) if decay.size else 10.0 / (scale if scale > 1e-9 else 1.0)
    if lam.real.max() > 0:
        T = min(T, 3.0 / float(lam.real.max()))
    osc = np.abs(lam.imag).max()
    if osc > 1e-12 * scale:
        T = min(T, 100 * 2 * np.pi / osc)
    return min(T, 1e5 / scale)


def _step_draws(draws: list, C: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(S, p, m, T) unit step responses of the draws on the uniform grid t: the exact
    zero-order-hold discretization (as control.c2d, all draws in one batched expm) stepped forward."""
    from scipy.linalg import expm

    n, m = draws[0][1].shape
    M = np.zeros((len(draws), n + m, n + m))
    M[:, :n, :n] = [As for As, _ in draws]
    M[:, :n, n:] = [Bs for _, Bs in draws]
    E = expm(M * (t[1] - t[0]))
    Ad, Bd = E[:, :n, :n], E[:, :n, n:]
    X = np.zeros(Bd.shape)  # the state of each input's step, as columns
    Y = np.empty((len(draws), C.shape[0], m, len(t)))
    for k in range(len(t)):
        Y[..., k] = C @ X
        X = Ad @ X + Bd
    return Y


def step_figure(
    A: np.ndarray, B: np.ndarray, *, p: int, covariance: np.ndarray | None = None,
    theta_of: Callable | None = None, matrices_of: Callable | None = None,
    input_labels: Sequence[str], output_labels: Sequence[str], title: str = "",
    samples: int = 200, seed: int = 0, t_final: float | None = None,
):
    """Unit step response of every input -> output pair of x' = A x + B u, y = [I_p 0] x,
    from x(0) = 0.

    One row per output, one column per input (at most MAX_SIDE each; the title names those
    left out), over [0, t_final] s (by default about 5 time constants of the slowest mode,
    see _span). A stable model's steady state, the DC gain -C A^-1 B, is drawn dotted; a
    model with an eigenvalue with positive real part is drawn over a short span and the
    title says it is unstable. With ``covariance``, ``theta_of`` and ``matrices_of`` the
    95 % band of the draws is shaded (module docstring). Returns the Figure.
    """
    import control

    plt = pyplot()
    A, B, C = _system(A, B, p)
    m = B.shape[1]
    mi, po, left = _shown(input_labels, output_labels, m, p)
    T = _span(A) if t_final is None else float(t_final)
    if not T > 0:
        raise ValueError(f"t_final must be positive, got {t_final}")
    t = np.linspace(0.0, T, 2001)
    y = control.step_response(control.ss(A, B, C, np.zeros((p, m))), t, squeeze=False).outputs  # (p, m, T)
    stable, unstable = _stable(A), float(np.linalg.eigvals(A).real.max()) > 0
    draws, note = _draws(A, B, covariance, theta_of, matrices_of, samples, seed)
    band = np.percentile(_step_draws(draws, C, t), [2.5, 97.5], axis=0) if draws else None
    dc = -C @ np.linalg.solve(A, B) if stable else None
    fig, axes = plt.subplots(po, mi, figsize=(max(6.0, 3.6 * mi), 2.6 * po + 1.0), sharex=True, squeeze=False,
                             layout="constrained")
    for i in range(po):
        for j in range(mi):
            ax = axes[i, j]
            if band is not None:
                ax.fill_between(t, band[0, i, j], band[1, i, j], color=_LINE, alpha=0.25, linewidth=0)
            ax.plot(t, y[i, j], color=_LINE, linewidth=1.5, label="model")
            if dc is not None:
                ax.axhline(dc[i, j], color="0.35", linestyle=":", linewidth=1.0)
            ax.set_title(f"{input_labels[j]} → {output_labels[i]}")
            ax.set_ylabel(output_labels[i])
            ax.grid(True, alpha=0.3)
        axes[i, 0].set_xlim(0, T)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    status = f"unstable model: step response over the first {T:.3g} s only" if unstable else _status(A)
    _suptitle(fig, title, status, left)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=_LINE, linewidth=1.5, label="model")]
    if dc is not None:
        handles.append(Line2D([], [], color="0.35", linestyle=":", linewidth=1.0, label="steady state (DC gain)"))
    handles = _band_handles(handles, note, band is not None)
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles) if mi > 1 else min(len(handles), 2), frameon=False)
    return fig


# -- residual autocorrelation -----------------------------------------------------


def _autocorrelation(e: np.ndarray, lags: int) -> tuple[np.ndarray, float]:
    """r_k, k = 1..L (validation.autocorrelation; zeros for a constant e), and the band 1.96/sqrt(N)."""
    from ..identify.validation import autocorrelation

    r = autocorrelation(e, lags)
    return (np.zeros(max(1, min(lags, len(e) // 4))) if r is None else r), 1.96 / np.sqrt(len(e))


def autocorrelation_figure(residuals: np.ndarray, *, labels: Sequence[str], lags: int = 25, title: str = ""):
    """Sample autocorrelation of the residuals (N, p) of a model on a record, one subplot per
    output.

    r_k = sum(d[:-k] d[k:]) / sum(d d), d = e - mean(e), at lags k = 1..L, L = min(lags, N // 4)
    (at least 1), drawn as stems against the shaded band +-1.96/sqrt(N) in which 95 % of
    the r_k of white noise fall; the lags outside are marked and counted in the subplot
    title, the same share as ``residual_statistics(e, lags).whiteness_outside``. Returns
    the Figure.
    """
    plt = pyplot()
    E = np.asarray(residuals, dtype=float)
    E = E.reshape(len(E), -1)
    if len(labels) != E.shape[1]:
        raise ValueError(f"{E.shape[1]} labels are needed, got {len(labels)}")
    fig, axes = plt.subplots(E.shape[1], 1, figsize=(8.0, 2.3 * E.shape[1] + 1.0), squeeze=False, layout="constrained")
    for i, ax in enumerate(axes[:, 0]):
        r, bound = _autocorrelation(E[:, i], lags)
        k = np.arange(1, len(r) + 1)
        out = np.abs(r) > bound
        ax.axhspan(-bound, bound, color="0.6", alpha=0.3, linewidth=0)
        stems = ax.stem(k, r, linefmt="C0-", markerfmt="C0o", basefmt="none")
        stems.markerline.set_markersize(4)
        ax.plot(k[out], r[out], "o", color="C3", markersize=5, zorder=3)
        ax.axhline(0.0, color="0.3", linewidth=0.8)
        ax.set_xlim(0.3, len(r) + 0.7)
        ax.set_ylim(1.15 * min(float(r.min()), -bound), 1.15 * max(float(r.max()), bound))
        ax.set_title(f"{labels[i]}: {int(out.sum())} of {len(r)} lags outside the band ({100 * out.mean():.0f} %)")
        ax.set_ylabel("$r_k$")
        ax.set_xlabel("lag k [samples]")
        ax.grid(True, axis="y", alpha=0.3)
    _suptitle(fig, title)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Line2D([], [], color="C0", marker="o", markersize=4, label="autocorrelation $r_k$"),
               Line2D([], [], color="C3", marker="o", linestyle="none", markersize=5, label="outside the band"),
               Patch(facecolor="0.6", alpha=0.3, label=f"95 % band of white noise ±1.96/√N, N = {len(E)}")]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, frameon=False)
    return fig


# -- measured against simulated ---------------------------------------------------


def compare_figure(t: np.ndarray, y: np.ndarray, models: Sequence[tuple], *, labels: Sequence[str], title: str = ""):
    """The measured outputs y (N, p) against the simulated outputs of models, one subplot
    per output.

    ``models`` is a list of (name, y_sim (N, p), fit_percent (p,)). The measurement is grey,
    each model has its own colour and line style (solid, dashed, dash-dot, dotted, cycling),
    so that coinciding traces stay visible; the legend, to the right of the axes, reads
    "name (fit 97.3 %)". Traces longer than MAX_POINTS are thinned to the minimum and
    maximum of each bucket. Returns the Figure.
    """
    plt = pyplot()
    t = np.asarray(t, dtype=float)
    Y = np.asarray(y, dtype=float).reshape(len(t), -1)
    p = Y.shape[1]
    if len(labels) != p:
        raise ValueError(f"{p} labels are needed, got {len(labels)}")
    fig, axes = plt.subplots(p, 1, figsize=(10.0, 2.6 * p + 0.8), sharex=True, squeeze=False, layout="constrained")
    for i, ax in enumerate(axes[:, 0]):
        ax.plot(*thin(t, Y[:, i]), color="0.6", linewidth=2.0, label="measured", zorder=1)
        for k, (name, y_sim, fit) in enumerate(models):
            ys = np.asarray(y_sim, dtype=float).reshape(len(t), -1)[:, i]
            f = float(np.ravel(fit)[i])
            text = f"fit {f:.1f} %" if np.isfinite(f) else "fit n/a"
            ax.plot(*thin(t, ys), color=_COLOURS[k % len(_COLOURS)], linestyle=_STYLES[k % len(_STYLES)], linewidth=1.3,
                    label=f"{name} ({text})", zorder=2 + k)
        ax.set_ylabel(labels[i])
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize="small")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 0].set_xlim(t[0], t[-1])
    _suptitle(fig, title)
    return fig


__all__ = ["autocorrelation_figure", "bode_figure", "compare_figure", "step_figure"]
