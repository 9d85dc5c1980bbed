"""Output-error refinement of the observer's estimate: the stage after the passes.

The adaptive observer's averaged estimate θ̄ (Eq. 4 / Eq. 19 averaged over the
record, the passes of fit.py) minimises no criterion of the measurements: under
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

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .config import RefineSpec
from .model import ModelStructure
from .validate import choose_hold, simulate_model

PENALTY = 1e3  # residual scale (in sigmas) of a model whose simulation blows up: pushes the search back


@dataclass(frozen=True, eq=False)
class Refinement:
    """The outcome of the output-error search (refine)."""

    theta: np.ndarray  # (q,) the unknown entries: refined when accepted, else the start
    A: np.ndarray
    B: np.ndarray
    start_cost: float  # mean over outputs of (residual / sigma)^2 at the start (1 when sigma fits)
    cost: float  # the same at theta
    accepted: bool
    hold: str  # how u was taken between samples: "linear" or "cubic"
    evaluations: int  # simulations of the records
    message: str
    std_errors: np.ndarray | None = None  # (q,) of theta when accepted (module docstring); inf where J is singular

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


def refine(mdl: ModelStructure, records: Sequence[Record], theta0: np.ndarray, spec: RefineSpec = RefineSpec()) -> Refinement:
    """The output-error estimate (module docstring) from theta0, over one or more records."""
    from scipy.optimize import least_squares

    theta0 = np.asarray(theta0, dtype=float)
    holds = [choose_hold(t, u) if spec.hold == "auto" else spec.hold for t, u, _ in records]
    hold = "cubic" if all(h == "cubic" for h in holds) else "linear"
    A0, B0 = mdl.matrices_of(theta0)

    def keep(message: str, start_cost: float = float("nan"), evaluations: int = 1) -> Refinement:
        return Refinement(theta0, A0, B0, start_cost, start_cost, False, hold, evaluations, message)

    if mdl.q == 0:
        return keep("no unknown entries")
    r0 = _residuals(mdl, records, theta0, holds)
    if r0 is None:
        return keep("the observer's model is unstable over the record: no output-error search")
    sigma = np.sqrt(np.mean(r0**2, axis=0))
    if not np.all(sigma > 0):
        return keep("the observer's model fits the record exactly", 0.0)
    evaluations = 1
    y_scale = np.vstack([y for _, _, y in records]) / sigma

    def fun(theta):
        nonlocal evaluations
        evaluations += 1
        r = _residuals(mdl, records, theta, holds)
        if r is None:  # an unstable model: a large residual, so that the search backs off
            return PENALTY * (1.0 + np.abs(y_scale)).ravel()
        return (r / sigma).ravel()

    def cost(r: np.ndarray) -> float:
        return float(np.mean(r**2))

    start = cost(r0 / sigma)
    try:
        sol = least_squares(fun, theta0, method="lm", x_scale="jac", max_nfev=spec.iterations * (mdl.q + 1))
    except (ValueError, np.linalg.LinAlgError) as e:
        return keep(f"the output-error search failed ({e})", start, evaluations)
    r = _residuals(mdl, records, sol.x, holds)
    if r is None:
        return keep("the output-error search ended at an unstable model", start, evaluations)
    end = cost(r / sigma)
    if not end < start:
        return keep("the output-error search found no better fit than the observer's", start, evaluations)
    A, B = mdl.matrices_of(sol.x)
    message = f"output error {100 * (1 - end / start):.2g} % lower"
    return Refinement(sol.x, A, B, start, end, True, hold, evaluations, message, standard_errors(sol.jac, r / sigma, mdl.q))


def standard_errors(J: np.ndarray, r: np.ndarray, q: int) -> np.ndarray:
    """sqrt(diag(s² (JᵀJ)⁻¹)), s² = Σ r² / (len(r) - q); inf for directions J does not determine."""
    dof = max(r.size - q, 1)
    s2 = float(np.sum(r**2)) / dof
    U, sv, Vt = np.linalg.svd(np.asarray(J, dtype=float), full_matrices=False)
    if sv.size == 0 or sv[-1] <= sv[0] * 1e-12:
        return np.full(q, np.inf)
    return np.sqrt(s2 * np.sum((Vt.T / sv) ** 2, axis=1))


__all__ = ["Refinement", "refine", "standard_errors"]
