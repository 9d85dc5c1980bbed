"""Output-error refinement of the observer's estimate: the stage after the passes.

The adaptive observer's averaged estimate θ̄ (Eq. 4 / Eq. 19 averaged over the
record, the passes of passes.py) minimises no criterion of the measurements: under
measurement noise it carries the noise of x̂_f in its regressor (an
errors-in-variables effect, NOTES §5). The maximum-likelihood estimate for white
measurement noise is the output-error estimate

    θ* = argmin_θ  Σ_records Σ_k Σ_i ((y_i[k] - ŷ_i[k](θ)) / σ_i)²,

ŷ(θ) the model x' = A(θ) x + B(θ) u, y = [I_p 0] x simulated over the record
(validate.simulate_model) from the initial state that fits the record best in
least squares (eliminated from the search: variable projection), σ_i the
standard deviation of output i's residual at the start. The criterion is not
convex and its search needs a start close to θ*; the observer supplies it. The
search is Levenberg–Marquardt (scipy's MINPACK) on the unknown entries of the
grey-box masks only, from θ̄, with forward-difference Jacobians.

The refined estimate is kept only when its simulation is stable and fits better
than the start's; otherwise the fit returns the observer's estimate and says
why. Its standard errors are those of the output-error method, the square
roots of the diagonal of s² (JᵀJ)⁻¹ (J the Jacobian of the weighted residuals
at θ*, s² their mean square per degree of freedom): right for white residuals,
too small for coloured ones (process noise, a model too simple). theory.md §15
gives the measurements and why this is not in the paper.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..inputs.config import RefineSpec
from ..model.structure import ModelStructure
from ..simulation.lti import effective_hold, simulate_model

PENALTY = 1e3  # residual scale (in sigmas) of a model whose simulation blows up: pushes the search back
MIN_GAIN = 1e-8  # a search stopped by its budget keeps its best model only when it lowered the output error
# by more than this share (the probes of a finite-difference Jacobian move it by less)


class _Stop(Exception):
    """The search reached RefineSpec.seconds or its simulation count."""


@dataclass(frozen=True, eq=False)
class Refinement:
    """The outcome of the output-error search (refine)."""

    theta: np.ndarray  # (q,) the unknown entries: refined when accepted, else the start
    A: np.ndarray
    B: np.ndarray
    start_cost: float  # mean over outputs of (residual / sigma)^2 at the start (1 when sigma fits)
    cost: float  # the same at theta
    accepted: bool
    hold: str  # how u was taken between samples: "linear", "cubic", "zoh", or per record "mixed: ..."
    evaluations: int  # simulations of the records
    message: str
    std_errors: np.ndarray | None = None  # (q,) of theta when accepted after a complete search (module
    # docstring); inf for an entry J does not determine; None when the search was stopped early
    start: str = "average"  # the start of the search: "average" or "final" (refine)

    @property
    def improvement(self) -> float:
        """Relative decrease of the output error, 1 - cost / start_cost."""
        return 1.0 - self.cost / self.start_cost if self.start_cost > 0 else 0.0


Record = tuple[np.ndarray, np.ndarray, np.ndarray]  # (t (N,), u (N, m), y (N, p))


def _residuals(mdl: ModelStructure, records: Sequence[Record], theta: np.ndarray, holds: Sequence[str]):
    """(y - ŷ(theta)) stacked over the records, (N_total, p); None when a simulation is unstable."""
    A, B = mdl.matrices_of(theta)
    out = []
    for (t, u, y), hold in zip(records, holds):
        sim = simulate_model(A, B, t, u, y, hold=hold)
        if not sim.stable or not np.isfinite(sim.y).all():
            return None
        out.append(y - sim.y)
    return np.vstack(out)


def _likelihood(r: np.ndarray | None) -> float:
    """-2 log L / N of white Gaussian residuals with unknown per-output variances: sum_i log mean(r_i^2)."""
    if r is None:
        return float("inf")
    with np.errstate(divide="ignore"):
        return float(np.sum(np.log(np.mean(r**2, axis=0))))


def refine(
    mdl: ModelStructure,
    records: Sequence[Record],
    theta0: np.ndarray,
    spec: RefineSpec = RefineSpec(),
    alternative: np.ndarray | None = None,
) -> Refinement:
    """The output-error estimate (module docstring) over one or more records, from theta0 (the
    observer's averaged estimate) or from ``alternative`` (its final estimate) when that one's
    simulation fits the records better (_likelihood)."""
    from scipy.optimize import least_squares

    began = time.perf_counter()
    holds = [effective_hold(t, u, spec.hold) for t, u, _ in records]
    hold = holds[0] if len(set(holds)) == 1 else "mixed: " + ", ".join(holds)
    theta0 = np.asarray(theta0, dtype=float)
    start_kind = "average"
    r0 = _residuals(mdl, records, theta0, holds) if mdl.q else None
    if alternative is not None and mdl.q:
        alternative = np.asarray(alternative, dtype=float)
        r1 = _residuals(mdl, records, alternative, holds)
        if _likelihood(r1) < _likelihood(r0):
            theta0, r0, start_kind = alternative, r1, "final"
    A0, B0 = mdl.matrices_of(theta0)

    def keep(message: str, start_cost: float = float("nan"), evaluations: int = 1) -> Refinement:
        return Refinement(theta0, A0, B0, start_cost, start_cost, False, hold, evaluations, message, start=start_kind)

    if mdl.q == 0:
        return keep("no unknown entries")
    if r0 is None:
        return keep("the observer's model is unstable over the record: no output-error search")
    sigma = np.sqrt(np.mean(r0**2, axis=0))
    if not np.all(sigma > 0):
        return keep("the observer's model fits the record exactly", 0.0)

    def cost(r: np.ndarray) -> float:
        return float(np.mean(r**2))

    start = cost(r0 / sigma)
    one = (time.perf_counter() - began) / (2 if alternative is not None else 1)  # about one simulation
    if (mdl.q + 1) * one > spec.seconds:
        return keep(f"skipped: one Jacobian ({mdl.q + 1} simulations of the record) would take about {(mdl.q + 1) * one:.3g} s, "
                    f"more than refine.seconds = {spec.seconds:g}", start)
    budget = spec.iterations * (mdl.q + 1)
    evaluations = 0
    best = [start, theta0]  # the lowest output error seen: the result of a search stopped early
    y_scale = np.vstack([y for _, _, y in records]) / sigma

    def fun(theta):
        nonlocal evaluations
        if evaluations >= budget or time.perf_counter() - began > spec.seconds:
            raise _Stop
        evaluations += 1
        r = _residuals(mdl, records, theta, holds)
        if r is None:  # an unstable model: a large residual, so that the search backs off
            return PENALTY * (1.0 + np.abs(y_scale)).ravel()
        r = (r / sigma).ravel()
        c = cost(r)
        if c < best[0]:
            best[:] = [c, np.array(theta, dtype=float)]
        return r

    source = "" if start_kind == "average" else " (from the final estimate, which fits better than the averaged one)"
    try:
        sol = least_squares(fun, theta0, method="lm", x_scale="jac", max_nfev=budget)
    except _Stop:
        why = f"refine.seconds = {spec.seconds:g}" if evaluations < budget else f"refine.iterations = {spec.iterations} ({budget} simulations)"
        if not best[0] < start * (1.0 - MIN_GAIN):
            return keep(f"stopped at {why} before it found a better fit than the observer's", start, evaluations)
        A, B = mdl.matrices_of(best[1])
        message = f"stopped at {why}; output error {100 * (1 - best[0] / start):.3g} % lower{source}"
        return Refinement(best[1], A, B, start, best[0], True, hold, evaluations, message, start=start_kind)
    except (ValueError, np.linalg.LinAlgError) as e:
        return keep(f"the output-error search failed ({e})", start, evaluations)
    r = _residuals(mdl, records, sol.x, holds)
    if r is None:
        return keep("the output-error search ended at an unstable model", start, evaluations)
    end = cost(r / sigma)
    if not end < start:
        return keep("the output-error search found no better fit than the observer's", start, evaluations)
    A, B = mdl.matrices_of(sol.x)
    message = f"output error {100 * (1 - end / start):.3g} % lower{source}"
    return Refinement(sol.x, A, B, start, end, True, hold, evaluations, message, standard_errors(sol.jac, r / sigma, mdl.q), start_kind)


def standard_errors(J: np.ndarray, r: np.ndarray, q: int) -> np.ndarray:
    """sqrt(diag(s² (JᵀJ)⁻¹)), s² = Σ r² / (len(r) - q), through the SVD of J; inf for an entry
    with a component along a direction J does not determine (a singular value below 1e-12 of
    the largest)."""
    dof = max(r.size - q, 1)
    s2 = float(np.sum(r**2)) / dof
    _, sv, Vt = np.linalg.svd(np.asarray(J, dtype=float), full_matrices=False)
    if sv.size == 0 or not sv[0] > 0:
        return np.full(q, np.inf)
    kept = sv > sv[0] * 1e-12
    se = np.sqrt(s2 * np.sum((Vt[kept].T / sv[kept]) ** 2, axis=1))
    null = np.abs(Vt[~kept]).max(axis=0) if (~kept).any() else np.zeros(q)
    return np.where(null > 1e-8, np.inf, se)


__all__ = ["Refinement", "refine", "standard_errors"]
