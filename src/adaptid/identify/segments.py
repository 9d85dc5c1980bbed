"""What several segments (manoeuvres) found together: the observer's estimates combined.

fit_segments (pipeline.py) runs the observer over the segments one after the other,
each starting from the estimates of the one before. The last segment's averaged
estimate alone would let a later, poorly excited segment overwrite what an earlier
one determined. The estimate of the segments together is chosen by the criterion
the passes and the refinement use, the output error of the model simulated over
every segment, each from its own least-squares initial state (refine._likelihood),
among

- the information-weighted mean of the segments' averaged estimates: per row i of
  [A B], θ_i = (Σ_j T_j G_ij)⁻¹ Σ_j T_j G_ij θ_ij, G_ij the time-averaged Gram
  matrix of the regressor [x; u] of segment j over the row's unknown entries, T_j
  its duration (what least squares over the stacked segments would weigh them by;
  a row with an unknown entry in an unmeasured state, whose Gram the record does
  not give, is weighed by T_j alone);
- each segment's own averaged estimate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..simulation.lti import effective_hold
from .refine import _likelihood, _residuals


@dataclass(frozen=True)
class Combined:
    """The segments' estimate: A, B, and which candidate it is, in words."""

    A: np.ndarray
    B: np.ndarray
    which: str  # "information-weighted mean of the N segments" or "segment j"
    likelihoods: tuple  # per candidate: (name, -2 log L / N over the segments; None when a simulation diverges)


def weighted_mean(results: Sequence, mdl) -> tuple[np.ndarray, np.ndarray]:
    """The information-weighted mean of the results' averaged estimates (module docstring)."""
    n, p = mdl.n, mdl.p
    AB = np.zeros((n, n + mdl.m))
    known = np.hstack([mdl.A, mdl.B])
    unknown = np.hstack([mdl.unknown_A, mdl.unknown_B])
    for i in range(n):
        cols = np.flatnonzero(unknown[i])
        AB[i] = known[i]
        if not len(cols):
            continue
        gram_cols = [c if c < p else (p + c - n if c >= n else None) for c in cols]
        M = np.zeros((len(cols), len(cols)))
        v = np.zeros(len(cols))
        for fr in results:
            th = np.hstack([fr.A_hat_avg, fr.B_hat_avg])[i, cols]
            T = max(float(fr.duration), 1e-300)
            if any(g is None for g in gram_cols) or fr.gram.shape[0] != p + mdl.m:
                W = T * np.eye(len(cols))
            else:
                W = T * fr.gram[np.ix_(gram_cols, gram_cols)]
            M += W
            v += W @ th
        AB[i, cols] = np.linalg.lstsq(M, v, rcond=None)[0]
    return AB[:, :n], AB[:, n:]


def combine(results: Sequence, records: Sequence[tuple], mdl, hold: str = "auto") -> Combined:
    """The estimate of the segments together (module docstring). ``results``: each segment's
    FitResult, in order; ``records``: their (t, u, y), u with a bias model's constant column."""
    holds = [effective_hold(t, u, hold) for t, u, _ in records]
    S = len(results)
    cands = {f"the information-weighted mean of the {S} segments": weighted_mean(results, mdl)}
    for j, fr in enumerate(results):
        cands[f"segment {j + 1}"] = (fr.A_hat_avg, fr.B_hat_avg)
    liks = {}
    for k, (A, B) in cands.items():
        th = mdl.theta_of(A, B)
        liks[k] = _likelihood(_residuals(mdl, records, th, holds)) if np.all(np.isfinite(th)) else float("inf")
    best = min(cands, key=lambda k: liks[k])  # the mean on a tie; every simulation diverging: the mean
    A, B = cands[best]
    return Combined(np.asarray(A, dtype=float), np.asarray(B, dtype=float), best,
                    tuple((k, v if np.isfinite(v) else None) for k, v in liks.items()))


__all__ = ["Combined", "combine", "weighted_mean"]
