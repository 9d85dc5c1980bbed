"""Persistent excitation of the regressor, measured (the paper's footnote 1, NOTES §5).

The estimates converge when the regressor phi = [x^_f; u] (for p < n: [s; u] with
the p measured states) is persistently exciting: for some window T and alpha > 0,

    (1/T) integral_t^(t+T) phi phi^T dtau >= alpha I   for every t.

:func:`excitation` measures this on a record: the windowed Gram matrix over
sliding windows, its smallest eigenvalue alpha(t) and condition number kappa(t)
(the worst window decides), the Gram matrix of the whole record, and per unknown
entry an *excitation index*: for an entry in row i, the share of its regressor
component's energy that the other components of row i's unknowns do not
explain, 1 - R^2 = 1 / (R_jj (R^-1)_jj) with R the Gram matrix restricted to
those components. An index near 0 means the data cannot tell that entry apart
from the others in its row: the gradient moves along it slowly (NOTES §5), and
whatever the gains, the record does not determine it well.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.gains import gram_matrix, parameter_layout
from ..model.structure import ModelStructure

POOR_INDEX = 1e-2  # an excitation index below this names the entry as poorly excited
WINDOWS = 20  # default number of windows over the record


@dataclass(frozen=True, eq=False)
class Excitation:
    """Excitation of one record (see the module docstring)."""

    window: float  # T in seconds
    t: np.ndarray  # (W,) window centres
    alpha: np.ndarray  # (W,) smallest eigenvalue of each window's Gram matrix (phi in its units, squared)
    kappa: np.ndarray  # (W,) condition number of each window's Gram matrix
    gram: np.ndarray  # (r, r) Gram matrix of the whole record
    names: tuple[str, ...]  # the unknown entries
    index: np.ndarray  # (q,) excitation index of each entry, in [0, 1]

    @property
    def alpha_min(self) -> float:
        return float(self.alpha.min())

    @property
    def kappa_max(self) -> float:
        return float(self.kappa.max())

    @property
    def kappa_record(self) -> float:
        lam = np.linalg.eigvalsh(0.5 * (self.gram + self.gram.T))
        return float(lam.max() / lam.min()) if lam.min() > 0 else float("inf")

    def poorly_excited(self, limit: float = POOR_INDEX) -> list[str]:
        return [n for n, v in zip(self.names, self.index) if not v >= limit]

    def warning(self) -> str | None:
        poor = self.poorly_excited()
        if not poor:
            return None
        worst = ", ".join(f"{n} ({v:.1e})" for n, v in sorted(zip(self.names, self.index), key=lambda z: z[1]) if n in poor)
        return (
            f"poorly excited: {worst} (excitation index 1 - R^2 below {POOR_INDEX:g}: their regressor component is "
            "almost a combination of the others in the row; a richer input, or fixing them as known, would help)"
        )

    def as_dict(self) -> dict:
        return {
            "window_seconds": self.window,
            "alpha_min": self.alpha_min,
            "kappa_max_window": self.kappa_max,
            "kappa_record": self.kappa_record,
            "index": {n: float(v) for n, v in zip(self.names, self.index)},
            "poorly_excited": self.poorly_excited(),
        }


def _index(model: ModelStructure, gram: np.ndarray) -> np.ndarray:
    rows, reg, _ = parameter_layout(model)
    out = np.zeros(len(rows))
    for i in np.unique(rows):
        ks = np.flatnonzero(rows == i)
        J = reg[ks]
        R = gram[np.ix_(J, J)]
        d = np.diag(R).copy()
        if len(J) == 1:
            out[ks] = 1.0 if d[0] > 0 else 0.0
            continue
        with np.errstate(all="ignore"):
            s = np.where(d > 0, 1.0 / np.sqrt(np.where(d > 0, d, 1.0)), 0.0)
            C = R * s[:, None] * s[None, :] + 1e-12 * np.eye(len(J))  # correlation matrix (regularised)
            idx = 1.0 / np.diag(np.linalg.inv(C))
        out[ks] = np.clip(np.where(d > 0, idx, 0.0), 0.0, 1.0)
    return out


def excitation(model: ModelStructure, t: np.ndarray, phi: np.ndarray, window: float | None = None) -> Excitation:
    """The excitation of the regressor phi (N, p + m) sampled at t (N,); ``window`` T in
    seconds (default: the record / 20, at least 10 samples)."""
    t = np.asarray(t, dtype=float)
    phi = np.asarray(phi, dtype=float)
    N = len(t)
    dur = float(t[-1] - t[0])
    dt = dur / max(N - 1, 1)
    T = window if window is not None else max(dur / WINDOWS, 10 * dt)
    T = min(T, dur)
    starts = np.arange(t[0], t[-1] - T + 1e-12 * max(1.0, abs(t[-1])), T / 2) if T < dur else np.array([t[0]])
    a_idx = np.searchsorted(t, starts)
    b_idx = np.minimum(np.searchsorted(t, starts + T), N - 1)
    alpha, kappa, centres = [], [], []
    for a, b in zip(a_idx, b_idx):  # half-overlapping windows
        if b <= a:
            continue
        G = gram_matrix(t[a : b + 1], phi[a : b + 1])
        lam = np.linalg.eigvalsh(0.5 * (G + G.T))
        alpha.append(max(float(lam.min()), 0.0))
        kappa.append(float(lam.max() / lam.min()) if lam.min() > 0 else float("inf"))
        centres.append(0.5 * (t[a] + t[b]))
    gram = gram_matrix(t, phi)
    return Excitation(
        window=float(T),
        t=np.array(centres),
        alpha=np.array(alpha),
        kappa=np.array(kappa),
        gram=gram,
        names=tuple(model.parameter_names()),
        index=_index(model, gram),
    )


__all__ = ["Excitation", "POOR_INDEX", "excitation"]
