"""Output-error refinement of the observer's estimate: the stage after the passes.

The adaptive observer's averaged estimate θ̄ (Eq. 4 / Eq. 19 averaged over the
record, the passes of passes.py) minimises no criterion of the measurements: under
measurement noise it carries the noise of x̂_f in its regressor (an
errors-in-variables effect, NOTES §5). The maximum-likelihood estimate for white
measurement noise is the output-error estimate

    θ* = argmin_θ  Σ_records Σ_k Σ_i ((y_i[k] - ŷ_i[k](θ)) / σ_i)²,

ŷ(θ) the model x' = A(θ) x + B(θ) u, y = [I_p 0] x simulated over the record
(simulation.lti.simulate_model) from the initial state that fits the record best in
least squares (eliminated from the search: variable projection), σ_i the
standard deviation of output i's residual at the start. The criterion is not
convex and its search needs a start close to θ*; the observer supplies it. The
search is Levenberg–Marquardt (scipy's MINPACK) on the unknown entries of the
grey-box masks only, from θ̄. Its Jacobian is exact (_jacobian): the forward
sensitivities of the discretized model (simulation.lti.simulate_sensitivities),
one simulation of a model of n (q + 1) states, with the initial state's
directions projected out (Kaufman's Jacobian of the variable projection); for a
larger augmented model or plant (EXACT_JACOBIAN_STATES, EXACT_JACOBIAN_N) forward differences,
q + 1 simulations.

An unstable start's simulation over a long record grows beyond what the
samples pin down; then the search runs over the records cut into pieces, each
from its own least-squares initial state (multiple shooting, _shooting), so
that an open-loop unstable plant flown under feedback keeps its unstable model.

The refined estimate is kept only when its simulation is finite and fits better
than the start's; otherwise the fit returns the observer's estimate and says
why. Its covariance and standard errors are those of the output-error method,
s² (JᵀJ)⁻¹ (J the Jacobian of the weighted residuals at θ*, s² their mean square
per degree of freedom; with the exact Jacobian the marginal covariance, the
initial states eliminated), right for white residuals; when the residuals are
coloured (process noise, a model too simple) the sandwich correction for
coloured residuals (covariance). Both assume an exact input. theory.md §15
gives the measurements and why this is not in the paper.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..inputs.config import RefineSpec
from ..model.structure import ModelStructure
from ..simulation.lti import effective_hold, piece_bounds, shooting_pieces, simulate_model, simulate_sensitivities

PENALTY = 1e3  # residual scale (in sigmas) of a model whose simulation blows up: pushes the search back
MIN_GAIN = 1e-8  # a search stopped by its budget keeps its best model only when it lowered the output error
# by more than this share (the probes of a finite-difference Jacobian move it by less)
EXACT_JACOBIAN_STATES = 48  # the exact Jacobian (_jacobian) when its augmented model has at most this many
EXACT_JACOBIAN_N = 3  # states, n (q + 1), and the plant at most this many: its matrix exponential grows like
# (n q)^3 and its recursion like (n q)^2 per sample, against q + 1 simulations of n states for forward
# differences (q + 1 times fewer operations, each simulation with its own overhead). Measured (one core,
# whole searches): n = 2 or 3 up to 48 states, the exact search faster on 1,250 and 10,000 samples (8 against
# 36 simulations on the flight-test segment); n = 4, q = 15 faster on 1,250 samples and 1.3x slower on
# 10,000; n = 8, q = 3 or 7 break-even on 1,250 and up to 2x slower on 10,000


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
    covariance: np.ndarray | None = None  # (q, q) of theta, with std_errors
    std_error_kind: str = ""  # how the covariance was formed (covariance)
    start: str = "average"  # the start of the search that won: "average", "final", "least-squares" (refine_starts)
    starts: tuple = ()  # per start considered: (name, -2 log L / N at the start, the same after its search or None)
    pieces: int = 1  # the records were searched in this many pieces in all, each with its own initial state
    # (multiple shooting, _shooting): more than the records when the best start's model is unstable

    @property
    def improvement(self) -> float:
        """Relative decrease of the output error, 1 - cost / start_cost."""
        return 1.0 - self.cost / self.start_cost if self.start_cost > 0 else 0.0


Record = tuple[np.ndarray, np.ndarray, np.ndarray]  # (t (N,), u (N, m), y (N, p))


def _residuals(mdl: ModelStructure, records: Sequence[Record], theta: np.ndarray, holds: Sequence[str], weights=None):
    """(y - ŷ(theta)) stacked over the records, (N_total, p); None when a simulation is unstable.
    ``weights`` (p,): those of the criterion (1 / sigma), so that the initial state eliminated
    minimises the same weighted sum (variable projection); by default 1 / std(y)."""
    A, B = mdl.matrices_of(theta)
    out = []
    for (t, u, y), hold in zip(records, holds):
        sim = simulate_model(A, B, t, u, y, hold=hold, weights=weights)
        if not sim.stable or not np.isfinite(sim.y).all():
            return None
        out.append(y - sim.y)
    return np.vstack(out)


def _jacobian(mdl: ModelStructure, records: Sequence[Record], theta: np.ndarray, holds: Sequence[str], weights: np.ndarray):
    """(N_total p, q) Jacobian of the weighted residuals ((y - ŷ(theta)) weights, raveled row by
    row, as the search's) with each record's initial state eliminated, Kaufman's: per record
    P⊥ J_x0, J_x0 = -weights dŷ/dtheta at that record's least-squares initial state held fixed (the
    forward sensitivities, simulate_sensitivities), P⊥ the projection off the weighted free
    response (weights C F^k), the directions the initial state absorbs. It leaves out the
    term of the full variable-projection Jacobian proportional to the residual (the
    initial state's own change with theta). None when a simulation is unstable."""
    A, B = mdl.matrices_of(theta)
    out = []
    for (t, u, y), hold in zip(records, holds):
        s = simulate_sensitivities(A, B, t, u, y, mdl.rows, mdl.cols, hold, weights)
        if s is None:
            return None
        _, dy, _, Phi = s
        J = -(dy * weights[:, None]).reshape(-1, mdl.q)
        Psi = (Phi * weights[:, None]).reshape(-1, mdl.n)
        # P⊥ J = J - Psi (PsiᵀPsi)⁺ PsiᵀJ through the normal equations, as the initial state is fitted (the
        # same directions left out), and faster than an SVD of the tall Psi
        out.append(J - Psi @ np.linalg.lstsq(Psi.T @ Psi, Psi.T @ J, rcond=None)[0])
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
    began: float | None = None,
    tick: Callable[[float], None] | None = None,
) -> Refinement:
    """The output-error estimate (module docstring) over one or more records, from theta0 (the
    observer's averaged estimate) or from ``alternative`` (its final estimate) when that one's
    simulation fits the records better (_likelihood). ``began``: the perf_counter time from which
    spec.seconds counts (several searches in one budget); now when None. ``tick``, when given, is
    told after each simulation the share of the search's budget used (simulations or seconds)."""
    return _with_errors(*_search(mdl, records, theta0, spec, alternative, began, tick))


def _with_errors(r: Refinement, jr: tuple[np.ndarray, np.ndarray] | None) -> Refinement:
    """r with the covariance and standard errors (covariance) of jr = (J, weighted residuals), when given."""
    if jr is None:
        return r
    cov, se, kind = covariance(*jr, r.theta.size)
    return _replace(r, std_errors=se, covariance=cov, std_error_kind=kind)


def _search(mdl: ModelStructure, records: Sequence[Record], theta0: np.ndarray, spec: RefineSpec, alternative: np.ndarray | None,
            began: float | None, tick: Callable[[float], None] | None,
            first: np.ndarray | None = None) -> tuple[Refinement, tuple[np.ndarray, np.ndarray] | None]:
    """refine without the covariance: (its Refinement, (J, weighted residuals (N, p)) at the
    estimate of an accepted complete search, else None), so that refine_starts forms the
    covariance of the winning search only. ``first``: the residuals at theta0 (_residuals with
    its default weights) when the caller has them already."""
    from scipy.optimize import least_squares

    here = time.perf_counter()
    began = here if began is None else began
    holds = [effective_hold(t, u, spec.hold) for t, u, _ in records]
    hold = holds[0] if len(set(holds)) == 1 else "mixed: " + ", ".join(holds)
    theta0 = np.asarray(theta0, dtype=float)
    start_kind = "average"
    r0 = (first if first is not None else _residuals(mdl, records, theta0, holds)) if mdl.q else None
    if alternative is not None and mdl.q:
        alternative = np.asarray(alternative, dtype=float)
        r1 = _residuals(mdl, records, alternative, holds)
        if _likelihood(r1) < _likelihood(r0):
            theta0, r0, start_kind = alternative, r1, "final"
    A0, B0 = mdl.matrices_of(theta0)

    def keep(message: str, start_cost: float = float("nan"), evaluations: int = 1) -> tuple[Refinement, None]:
        return Refinement(theta0, A0, B0, start_cost, start_cost, False, hold, evaluations, message, start=start_kind), None

    if mdl.q == 0:
        return keep("no unknown entries")
    if r0 is None:
        return keep("the observer's model is unstable over the record: no output-error search")
    sigma = np.sqrt(np.mean(r0**2, axis=0))
    if not np.all(sigma > 0):
        return keep("the observer's model fits the record exactly", 0.0)

    def cost(r: np.ndarray) -> float:
        return float(np.mean(r**2))

    if first is None:
        one = (time.perf_counter() - here) / (2 if alternative is not None else 1)  # about one simulation
    here = time.perf_counter()
    r0 = _residuals(mdl, records, theta0, holds, 1.0 / sigma)  # the initial state in the criterion's weights
    if first is not None:
        one = time.perf_counter() - here
    start = cost(r0 / sigma) if r0 is not None else float("inf")
    # one Jacobian: q + 1 simulations by forward differences; the exact one's simulation of n (q + 1) states
    # costs about as much (measured: 1.7 to 5 simulations for n = 2, 11 to 16 at 64 states)
    if (mdl.q + 1) * one > spec.seconds:
        return keep(f"skipped: one Jacobian (about {mdl.q + 1} simulations of the record) would take about {(mdl.q + 1) * one:.3g} s, "
                    f"more than refine.seconds = {spec.seconds:g}", start)
    budget = spec.iterations * (mdl.q + 1)  # simulations, an exact Jacobian counting as one
    evaluations = 0
    best = [start, theta0]  # the lowest output error seen: the result of a search stopped early
    y_scale = np.vstack([y for _, _, y in records]) / sigma
    last: list = [None, None]  # (theta's bytes, residuals) of the last simulation and of the best: the search
    lowest: list = [None, None]  # ends at one of them, whose residuals need no new simulation

    def count():
        nonlocal evaluations
        spent = time.perf_counter() - began  # one reading of the clock per simulation
        if evaluations >= budget or spent > spec.seconds:
            raise _Stop
        evaluations += 1
        if tick is not None:
            tick(min(1.0, max(evaluations / budget, spent / spec.seconds)))

    def fun(theta):
        count()
        raw = _residuals(mdl, records, theta, holds, 1.0 / sigma)
        if raw is None:  # an unstable model: a large residual, so that the search backs off
            return PENALTY * (1.0 + np.abs(y_scale)).ravel()
        r = (raw / sigma).ravel()
        c = cost(r)
        last[:] = [np.asarray(theta, dtype=float).tobytes(), raw]
        if c < best[0]:
            best[:] = [c, np.array(theta, dtype=float)]
            lowest[:] = last
        return r

    def jac(theta):
        count()  # one simulation (of the augmented model) counts as one, as a residual's does
        J = _jacobian(mdl, records, theta, holds, 1.0 / sigma)
        # unstable where the residual was not (only at GROWTH_LIMIT itself): no direction, the search stops there
        return J if J is not None else np.zeros((y_scale.size, mdl.q))

    exact = mdl.n <= EXACT_JACOBIAN_N and mdl.n * (mdl.q + 1) <= EXACT_JACOBIAN_STATES
    source = "" if start_kind == "average" else " (from the final estimate, which fits better than the averaged one)"
    try:
        sol = least_squares(fun, theta0, jac=jac if exact else "2-point", method="lm", x_scale="jac", max_nfev=budget)
    except _Stop:
        why = f"refine.seconds = {spec.seconds:g}" if evaluations < budget else f"refine.iterations = {spec.iterations} ({budget} simulations)"
        if not best[0] < start * (1.0 - MIN_GAIN):
            return keep(f"stopped at {why} before it found a better fit than the observer's", start, evaluations)
        A, B = mdl.matrices_of(best[1])
        message = f"stopped at {why}; output error {100 * (1 - best[0] / start):.3g} % lower{source}"
        return Refinement(best[1], A, B, start, best[0], True, hold, evaluations, message, start=start_kind), None
    except (ValueError, np.linalg.LinAlgError) as e:
        return keep(f"the output-error search failed ({e})", start, evaluations)
    key = np.asarray(sol.x, dtype=float).tobytes()
    r = lowest[1] if key == lowest[0] else last[1] if key == last[0] else _residuals(mdl, records, sol.x, holds, 1.0 / sigma)
    if r is None:
        return keep("the output-error search ended at an unstable model", start, evaluations)
    end = cost(r / sigma)
    if not end < start:
        return keep("the output-error search found no better fit than the observer's", start, evaluations)
    A, B = mdl.matrices_of(sol.x)
    message = f"output error {100 * (1 - end / start):.3g} % lower{source}"
    return Refinement(sol.x, A, B, start, end, True, hold, evaluations, message, start=start_kind), (sol.jac, r / sigma)


MAX_SEARCHES = 2  # searches run from the best distinct stable starts
SAME_START = 1e-3  # starts whose every entry agrees to this (relative) count as one


def refine_starts(mdl: ModelStructure, records: Sequence[Record], starts: dict[str, np.ndarray], spec: RefineSpec = RefineSpec(),
                  tick: Callable[[float], None] | None = None) -> Refinement:
    """The output-error estimate from several starts (the criterion is not convex): the starts
    are ranked by how well their simulation fits the records (_likelihood; unstable ones last),
    the search (refine) runs from the MAX_SEARCHES best distinct stable ones within one time
    budget, and the result that fits best is kept. It is accepted only when it also fits
    better than the first start (the observer's averaged estimate, what the fit returns
    otherwise). ``starts``: name -> theta, the first the fallback."""
    began = time.perf_counter()
    names = list(starts)
    records, shooting = _shooting(mdl, records, starts, spec)
    holds = [effective_hold(t, u, spec.hold) for t, u, _ in records]
    firsts = {k: _residuals(mdl, records, np.asarray(v, dtype=float), holds) for k, v in starts.items()} if mdl.q else {}
    liks = {k: _likelihood(firsts[k]) if mdl.q else float("inf") for k in starts}
    ranked = sorted((k for k in names if np.isfinite(liks[k])), key=lambda k: liks[k])
    chosen: list[str] = []
    for k in ranked:
        th = np.asarray(starts[k], dtype=float)
        if all(not np.all(np.abs(th - starts[c]) <= SAME_START * np.maximum(np.abs(th), np.abs(starts[c]))) for c in chosen):
            chosen.append(k)
        if len(chosen) == MAX_SEARCHES:
            break
    fallback = names[0]
    if not chosen:
        r = refine(mdl, records, starts[fallback], spec)
        unstable = ", ".join(names)
        msg = r.message if mdl.q == 0 else f"every start ({unstable}) is unstable over the record: no output-error search"
        return _replace(r, message=msg, start=fallback, starts=tuple((k, None, None) for k in names))
    done: dict[str, tuple[Refinement, float]] = {}
    for i, k in enumerate(chosen):
        if done and time.perf_counter() - began > spec.seconds:
            break
        share = None if tick is None else (lambda f, i=i: tick((i + f) / len(chosen)))  # of all the searches
        r, jr = _search(mdl, records, starts[k], spec, None, began, share, first=firsts.get(k))
        r = _replace(r, start=k)
        done[k] = (r, _likelihood(_residuals(mdl, records, r.theta, holds)) if r.accepted else liks[k], jr)
    summary = tuple((k, liks[k] if np.isfinite(liks[k]) else None, (done[k][1] if k in done else None)) for k in names)
    best = min(done, key=lambda k: done[k][1])
    r, lik, jr = done[best]
    r = _with_errors(r, jr)  # the covariance of the search kept only
    base = liks[fallback]
    others = [f"{k} {'unstable' if not np.isfinite(liks[k]) else 'not searched'}" for k in names if k not in done]
    note = f"from the {best} estimate" + (f" ({', '.join(others)})" if others and best != fallback else "")
    if r.accepted and not lik < base:
        r = _replace(r, accepted=False, message=f"the best search ({note}) fits no better than the {fallback} estimate")
    elif r.accepted:
        r = _replace(r, message=f"{r.message}, {note}" if len(starts) > 1 else r.message)
    elif best != fallback:  # nothing better found: the fallback estimate stays
        A0, B0 = mdl.matrices_of(np.asarray(starts[fallback], dtype=float))
        r = _replace(r, theta=np.asarray(starts[fallback], dtype=float), A=A0, B=B0, start=fallback)
    return _replace(r, starts=summary, pieces=len(records), message=r.message + shooting)


def _pieces(records: Sequence[Record], A: np.ndarray) -> list[int]:
    return [shooting_pieces(A, t) for t, _, _ in records]


def _split(records: Sequence[Record], pieces: Sequence[int]) -> list[Record]:
    return [(t[a:b], u[a:b], y[a:b]) for (t, u, y), k in zip(records, pieces) for a, b in piece_bounds(len(t), k)]


def _shooting(mdl: ModelStructure, records: Sequence[Record], starts: dict[str, np.ndarray], spec: RefineSpec) -> tuple[list[Record], str]:
    """The records the search runs over, and a note for its message. An unstable model's
    simulation over a long record grows beyond what the samples pin down
    (simulation.lti.shooting_pieces), so that an output-error search would be pushed to a
    stable, wrong model (an open-loop unstable plant flown under feedback). When a start is
    unstable, the starts are ranked over the records cut into as many pieces as the most
    unstable of them needs; when the best of them is unstable, the search runs over the records
    in the pieces that one needs, each piece with its own initial state (multiple shooting, the
    output error of each piece from its least-squares initial state: still the
    maximum-likelihood criterion for white measurement noise, with n more unknowns per piece)."""
    records = list(records)
    if not mdl.q:
        return records, ""
    need = {k: _pieces(records, mdl.matrices_of(np.asarray(v, dtype=float))[0]) for k, v in starts.items()}
    most = [max(c) for c in zip(*need.values())]
    if sum(most) == len(records):
        return records, ""
    cut = _split(records, most)
    holds = [effective_hold(t, u, spec.hold) for t, u, _ in cut]
    liks = {k: _likelihood(_residuals(mdl, cut, np.asarray(v, dtype=float), holds)) for k, v in starts.items()}
    best = min(liks, key=lambda k: liks[k])
    if not np.isfinite(liks[best]) or sum(need[best]) == len(records):
        return records, ""
    cut = _split(records, need[best])
    A = mdl.matrices_of(np.asarray(starts[best], dtype=float))[0]
    lam = np.linalg.eigvals(A)
    z = lam[np.argmax(lam.real)]
    length = sum(float(t[-1] - t[0]) for t, _, _ in records) / len(cut)
    return cut, (f"; over {len(cut)} pieces of about {length:.3g} s, each from its own initial state (multiple shooting:"
                 f" the {best} estimate is unstable, eigenvalue {z.real:.3g}{f' ± {abs(z.imag):.3g}j' if abs(z.imag) > 1e-12 else ''})")


def _replace(r: Refinement, **kw) -> Refinement:
    from dataclasses import replace

    return replace(r, **kw)


WHITE_P = 0.01  # Ljung-Box p-value (lags 1-25) of a residual below which it counts as coloured


def covariance(J: np.ndarray, r: np.ndarray, q: int) -> tuple[np.ndarray, np.ndarray, str]:
    """(covariance (q, q), standard errors (q,), what they are) of the output-error estimate.

    J (N p, q): the Jacobian of the weighted residuals r (N, p), raveled row by row. White
    residuals (Ljung-Box does not reject at WHITE_P for any output): s² (JᵀJ)⁻¹
    (standard_errors). Coloured ones (process noise, a model too simple): the sandwich
    (JᵀJ)⁻¹ M (JᵀJ)⁻¹ with M the Newey-West sum of the lagged products of the scores
    g_k = Σ_i J_kiᵀ r_ki (Bartlett weights, up to the lag where every output's residual
    autocorrelation has fallen inside ±2/√N), the correction for coloured residuals of the
    flight-test output-error methods (Morelli & Klein's): for white residuals it is the same."""
    from .validation import residual_statistics

    r = np.asarray(r, dtype=float)
    N, p = r.shape
    J = np.asarray(J, dtype=float)
    se_white = standard_errors(J, r.ravel(), q)
    _, sv, Vt = np.linalg.svd(J, full_matrices=False)
    kept = sv > sv[0] * 1e-12 if sv.size and sv[0] > 0 else np.zeros(sv.size, dtype=bool)
    Binv = (Vt[kept].T / sv[kept] ** 2) @ Vt[kept]  # pseudo-inverse of JᵀJ
    dof = max(r.size - q, 1)
    if all(residual_statistics(r[:, i]).ljung_box_p >= WHITE_P for i in range(p)):
        cov = Binv * (float(np.sum(r**2)) / dof)
        return cov, se_white, "white residuals: s² (JᵀJ)⁻¹"
    L = _correlation_length(r)
    g = np.einsum("kiq,ki->kq", J.reshape(N, p, q), r)  # scores (N, q)
    # S = sum_l w_l sum_k g_k g_(k+l)^T in the frequency domain: F^H diag(ifft(w)) F with F the
    # zero-padded FFT of the scores, O(q^2 N) instead of a product per lag
    n2 = int(2 ** np.ceil(np.log2(2 * N)))
    F = np.fft.fft(g, n=n2, axis=0)
    w = np.zeros(n2)
    lags = np.arange(1, L + 1)
    w[lags] = 1.0 - lags / (L + 1.0)  # Bartlett
    S = ((F.conj().T * np.fft.ifft(w)) @ F).real
    M = g.T @ g + S + S.T
    cov = Binv @ M @ Binv * (r.size / dof)
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    se = np.where(np.isinf(se_white), np.inf, se)
    return cov, se, f"coloured residuals: Newey-West sandwich over {L} lags"


def _correlation_length(r: np.ndarray) -> int:
    """The first lag at which every column's autocorrelation lies inside ±2/√N (at most N/10)."""
    N = len(r)
    d = r - r.mean(axis=0)
    n2 = int(2 ** np.ceil(np.log2(2 * N)))
    f = np.fft.rfft(d, n=n2, axis=0)
    ac = np.fft.irfft(np.abs(f) ** 2, n=n2, axis=0)[: N // 10 + 1]
    ac = ac / np.maximum(ac[0], 1e-300)
    inside = np.all(np.abs(ac[1:]) < 2.0 / np.sqrt(N), axis=1)
    return int(np.argmax(inside)) + 1 if inside.any() else N // 10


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


__all__ = ["Refinement", "covariance", "refine", "refine_starts", "standard_errors"]
