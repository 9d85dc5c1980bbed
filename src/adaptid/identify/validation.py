"""The identified model against the data: output error, fit %, residual statistics.

The model is simulated over the record from its least-squares initial state
(simulation/lti.py, as MATLAB's ``compare``) and compared with the
measurements. An unstable model, whose simulation over a long record grows
beyond what the samples pin down, is simulated in pieces, each from its own
least-squares initial state (multiple shooting, simulation.lti.shooting_pieces);
the validation says in how many. The passes of a fit are ranked by the same simulation
(passes.py): the output error of the simulated model is the criterion of
maximum likelihood for white measurement noise, which the observer's own error
signal is not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..inputs.recording import gap_parts
from ..simulation.lti import ModelSimulation, piece_bounds, shooting_pieces, simulate_model


WHITENESS_LAGS = 25  # lags of the residual autocorrelation tested for whiteness


@dataclass(frozen=True, eq=False)
class Residuals:
    """Statistics of the residual e = y - y_sim of one output."""

    bias: float  # mean of e
    std: float  # standard deviation of e
    whiteness_outside: float  # fraction of the autocorrelations at lags 1..L outside +-1.96/sqrt(N)
    ljung_box_p: float  # p-value of the Ljung-Box test over L lags (small: e is not white)

    @property
    def white(self) -> bool:
        """The Ljung-Box test does not reject whiteness at the 5 % level."""
        return self.ljung_box_p > 0.05


def autocorrelation(e: np.ndarray, lags: int = WHITENESS_LAGS) -> np.ndarray | None:
    """The sample autocorrelation r_k = sum(d[:-k] d[k:]) / sum(d d), d = e - mean(e), of a
    residual sequence e (N,) at lags k = 1..L, L = min(lags, N // 4) (at least 1); None for a
    constant e. The 95 % band of white noise is ±1.96/√N."""
    e = np.asarray(e, dtype=float)
    L = max(1, min(lags, len(e) // 4))
    d = e - e.mean()
    c0 = float(d @ d)
    if c0 <= 0.0:
        return None
    return np.array([float(d[:-k] @ d[k:]) / c0 for k in range(1, L + 1)])


def residual_statistics(e: np.ndarray, lags: int = WHITENESS_LAGS) -> Residuals:
    """Bias, spread and whiteness of a residual sequence e (N,)."""
    from scipy.special import chdtrc  # chi2.sf without scipy.stats' 0.3 s of import

    e = np.asarray(e, dtype=float)
    N = len(e)
    r = autocorrelation(e, lags)
    if r is None:
        return Residuals(float(e.mean()), 0.0, 0.0, 1.0)
    L = len(r)
    d = e - e.mean()
    Q = N * (N + 2) * float(np.sum(r**2 / (N - np.arange(1, L + 1))))
    return Residuals(float(e.mean()), float(d.std()), float(np.mean(np.abs(r) > 1.96 / np.sqrt(N))), float(chdtrc(L, Q)))


@dataclass(frozen=True, eq=False)
class Validation:
    """An identified model against one record: per output fit % and residual statistics.

    Attributes
    ----------
    source
        the record validated on
    simulation
        the model simulated over the record
    y
        (N, p) the measured outputs compared
    fit_percent
        (p,)
    residuals
        one per output
    parts
        the parts of the record between its time gaps, each simulated from its own initial state
    """

    source: str
    simulation: ModelSimulation
    y: np.ndarray
    fit_percent: np.ndarray
    residuals: tuple[Residuals, ...]
    parts: int = 1

    def as_dict(self) -> dict:
        """For JSON: null where a number is undefined (an unstable model)."""

        def num(v: float) -> float | None:
            return float(v) if np.isfinite(v) else None

        return {
            "data": self.source,
            "samples": int(len(self.y)),
            "stable": self.simulation.stable,
            "pieces": self.simulation.pieces,
            "parts": self.parts,
            "fit_percent": [num(v) for v in self.fit_percent],
            "residuals": [
                {"bias": num(r.bias), "std": num(r.std), "whiteness_outside": r.whiteness_outside, "ljung_box_p": r.ljung_box_p,
                 "white": r.white if self.simulation.stable else None}
                for r in self.residuals
            ],
        }


def validate(
    A: np.ndarray, B: np.ndarray, t: np.ndarray, u: np.ndarray, y: np.ndarray, source: str = "<data>", hold: str = "auto",
    pieces: int | None = None,
) -> Validation:
    """Simulate x' = A x + B u from the least-squares initial state over (t, u) and compare with y
    (u between samples as ``hold`` says, simulate_model), in ``pieces`` pieces (by default as
    many as the model needs, shooting_pieces: one for a stable model). A record with gaps
    (the fit's rule, inputs.recording.gap_parts) is split at them, each part simulated
    from its own initial state.

    A B with one column more than u is a model with a bias column (ModelStructure.with_bias):
    the constant input 1 is appended to u."""
    B = np.asarray(B, dtype=float)
    u = np.asarray(u, dtype=float).reshape(len(t), -1)
    if B.ndim == 2 and B.shape[1] == u.shape[1] + 1:
        u = np.hstack([u, np.ones((len(t), 1))])
    bounds = []
    parts = gap_parts(t)
    for a, b in parts:  # a record with gaps: each part from its own initial state
        k = shooting_pieces(A, t[a:b]) if pieces is None else pieces
        bounds += [(a + i, a + j) for i, j in piece_bounds(b - a, k)]
    sim = simulate_model(A, B, t, u, y, hold=hold, pieces=bounds)
    y = np.asarray(y, dtype=float)
    parts = len(parts)
    if not sim.stable:
        p = y.shape[1]
        return Validation(source, sim, y, np.full(p, -np.inf), tuple(Residuals(np.nan, np.nan, 1.0, 0.0) for _ in range(p)), parts)
    res = tuple(residual_statistics(y[:, i] - sim.y[:, i]) for i in range(y.shape[1]))
    return Validation(source, sim, y, sim.fit_percent(y), res, parts)


__all__ = ["Residuals", "Validation", "residual_statistics", "validate"]
