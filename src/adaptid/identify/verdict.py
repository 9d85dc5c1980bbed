"""The last stage of a fit: a verdict on the returned model that needs no truth.

Every fit ends with ``good``, ``questionable`` or ``failed`` and the reasons in
words. Each rule below looks only at the record, the returned model (A_est,
B_est) and what the fit computed; its threshold is a named constant, and
docs/robustness.md lists them. A ``failed`` reason means the model does not
explain the record; a ``questionable`` one that it may be wrong, or that its
error bars do not hold, and says which.

- the fit stopped early (divergence, Ctrl-C): failed;
- the model is unstable while the record is bounded, or stable while the
  record grows: questionable;
- fit % of the model simulated over the record (least-squares initial state,
  as MATLAB's compare; an unstable model in pieces, each from its own,
  simulation.lti.shooting_pieces) against the fit % the measurement noise allows
  (100 (1 - sigma_v / sigma_y), sigma_v from the fourth differences): more than
  FIT_QUESTIONABLE points below it questionable, more than FIT_FAILED below or
  under 0 failed; the same on the validation data, and a validation fit more
  than VALIDATION_DROP points below the in-sample one questionable;
- (a model simulated in one piece) the fit % from the measured initial state (x(0) = [y(0); the fitted rest])
  and from the fitted one differ by more than INITIAL_STATE_GAP points:
  questionable (the good fit leans on an initial state the data do not show,
  as with an unstable model);
- the residuals are not white (Ljung-Box rejects at 1 % and an
  autocorrelation at lags 1-25 exceeds COLOURED_R; not when every output fits
  above PERFECT_FIT, where the residual is rounding): questionable, and
  standard errors that assume white residuals are too small;
- entries are poorly excited (excitation index below 0.01): questionable;
- a standard error is larger than its estimate: questionable;
- the input looks noisy (noise/signal above NOISY_INPUT): questionable, the
  standard errors assume an exact input;
- the output-error refinement ran and was not kept: questionable;
- the Kalman filter of the returned model (FitResult.states) has innovations
  that are not white or a mean NIS outside its band (StateEstimate.checks):
  questionable, the model or its noise misses something and the state bands
  do not hold (not when every output fits above PERFECT_FIT, a noise-free
  record, whose innovations are rounding). The checks need only the noise
  covariances and the filter (FitResult.state_filter): the verdict does not
  pay for the smoother and the bands;
- (the observer's estimate returned) an entry's spread over the averaging
  window is more than UNSETTLED of its size: questionable;
- the record is shorter than SHORT_RECORD times the slowest time constant of
  the model: questionable;
- the sample interval is long for the model's fastest mode (h max|lambda| >
  UNDERSAMPLED), or the time column looks like milliseconds (its name or
  unit says ms, us or ns, or its stamps are whole numbers 1 or more apart;
  readers.time_units): questionable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..inputs.readers import time_units
from ..simulation.lti import fit_percent, simulate_model
from .validation import Validation, validate

GOOD, QUESTIONABLE, FAILED = "good", "questionable", "failed"
LEVELS = (GOOD, QUESTIONABLE, FAILED)

FIT_QUESTIONABLE = 15.0  # fit % points below what the noise allows: questionable
FIT_FAILED = 50.0  # ... failed (and any fit below 0 %)
VALIDATION_DROP = 20.0  # validation fit this many points below the in-sample fit: questionable
INITIAL_STATE_GAP = 10.0  # fit % from the measured and from the fitted initial state differ by more
COLOURED_P = 0.01  # Ljung-Box p-value below which the residuals are not white ...
COLOURED_R = 0.2  # ... when an autocorrelation at lags 1..25 is also larger than this
NOISY_INPUT = 0.02  # noise/signal of the input above which the standard errors need an exact input
SHORT_RECORD = 3.0  # the record should last this many slowest time constants of the model
UNDERSAMPLED = 1.0  # h max|eig(A)| above this: fewer than about 6 samples per fastest time constant
GROWING = 10.0  # RMS of the last quarter this many times that of the first: the record grows
UNSTABLE_TOL = 1e-3  # max Re(eig) above this share of max|eig| counts as unstable
UNSETTLED = 0.1  # the observer's estimate swings over the averaging window by more than this share of its size
PERFECT_FIT = 99.99  # fit % above which the residual is rounding (a noise-free record): its colour says nothing


@dataclass(frozen=True)
class Reason:
    """One finding: its rule, its level (questionable or failed) and the words."""

    rule: str
    level: str
    message: str

    def as_dict(self) -> dict:
        return {"rule": self.rule, "level": self.level, "message": self.message}


@dataclass(frozen=True)
class Verdict:
    """good, questionable or failed, with the reasons (none for good)."""

    level: str
    reasons: tuple[Reason, ...]

    @property
    def good(self) -> bool:
        return self.level == GOOD

    def text(self) -> str:
        """One line, then one line per reason."""
        if not self.reasons:
            return "verdict: good (no rule found a problem; docs/robustness.md lists the rules)"
        lines = [f"verdict: {self.level}"]
        lines += [f"  - {r.message}" + (" [failed]" if r.level == FAILED and self.level == FAILED else "") for r in self.reasons]
        return "\n".join(lines)

    def as_dict(self) -> dict:
        return {"verdict": self.level, "reasons": [r.as_dict() for r in self.reasons]}


def _level(reasons) -> str:
    if any(r.level == FAILED for r in reasons):
        return FAILED
    return QUESTIONABLE if reasons else GOOD


def noise_to_signal(y: np.ndarray) -> np.ndarray:
    """Per column: the std of white noise (fourth differences, median based) over the std of the column."""
    from .auto import noise_estimate

    y = np.asarray(y, dtype=float).reshape(len(y), -1)
    sd = np.std(y, axis=0)
    return np.where(sd > 0, noise_estimate(y) / np.maximum(sd, 1e-300), 0.0)


def attainable_fit(y: np.ndarray) -> np.ndarray:
    """The fit % a perfect model reaches under the measurement noise of y: 100 (1 - sigma_v / sigma_y)."""
    return 100.0 * (1.0 - np.minimum(noise_to_signal(y), 1.0))


def _records(fr) -> list:
    """The records the model was fitted on: every segment's, in order."""
    return [s.recording for s in fr.segments] + [fr.recording]


def _fit_rules(name: str, fit: np.ndarray, best: np.ndarray, labels: list[str], where: str) -> list[Reason]:
    out = []
    for i, (f, b) in enumerate(zip(fit, best)):
        what = f"{labels[i]}: fit {f:.1f} % on {where}, where the noise allows about {b:.0f} %"
        if not np.isfinite(f) or f < 0.0 or f < b - FIT_FAILED:
            out.append(Reason(name, FAILED, f"the model does not explain the record ({what})"))
        elif f < b - FIT_QUESTIONABLE:
            out.append(Reason(name, QUESTIONABLE, f"poor fit ({what})"))
    return out


def judge(fr, validation: Validation | None = None) -> Verdict:
    """The verdict on a FitResult (its validation, when given, from ``fr.validation``)."""
    reasons: list[Reason] = []
    mdl = fr.config.model
    labels = fr.config.output_labels(fr.recording.names, fr.recording.units)
    if fr.stopped is not None:
        reasons.append(Reason("stopped", FAILED, f"the fit stopped early: {fr.stopped.get('message', fr.stopped.get('reason'))}"))
    A, B = np.asarray(fr.A_est, dtype=float), np.asarray(fr.B_est, dtype=float)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        reasons.append(Reason("non-finite", FAILED, "the returned model has entries that are not finite"))
        return Verdict(FAILED, tuple(reasons))
    lam = np.linalg.eigvals(A)
    scale = max(float(np.abs(lam).max()), 1e-300)
    unstable = float(lam.real.max()) > UNSTABLE_TOL * scale
    recs = _records(fr)

    # the record against the model's stability
    growth = max(_growth(r.y) for r in recs)
    if unstable and growth < GROWING:
        reasons.append(Reason("unstable", QUESTIONABLE, f"the model is unstable (eigenvalue {_eig(lam[np.argmax(lam.real)])}) while the record stays bounded"
                              " (a plant under feedback can be; an open-loop record of a stable plant cannot)"))
    elif not unstable and growth >= GROWING:
        reasons.append(Reason("stable-growing", QUESTIONABLE, f"the model is stable while the record grows ({growth:.0f} times the RMS of its first quarter in its last)"))

    # fit % over the records, from the fitted and from the measured initial state
    worst_ls = np.full(mdl.p, np.inf)
    worst_best = np.full(mdl.p, np.inf)
    gaps = np.zeros(mdl.p)
    white_p, white_r = 1.0, 0.0
    pieces = 1
    for r in recs:
        v = validate(A, B, r.t, r.u, r.y, source=r.source)
        best = attainable_fit(r.y)
        worst_ls = np.minimum(worst_ls, v.fit_percent)
        worst_best = np.minimum(worst_best, best)
        pieces = max(pieces, v.simulation.pieces)
        if v.simulation.stable and v.simulation.pieces == 1:  # (in pieces, an unstable mode amplifies the noise of y
            # at each piece's start up to PIECE_GROWTH times: no comparison)
            x0 = v.simulation.x0.copy()
            x0[: mdl.p] = r.y[0]
            u = r.u if B.shape[1] == r.u.shape[1] else np.hstack([r.u, np.ones((len(r.t), 1))])
            meas = simulate_model(A, B, r.t, u, r.y, x0=x0, hold="auto")
            f_meas = fit_percent(r.y, meas.y) if meas.stable else np.full(mdl.p, -np.inf)
            gaps = np.maximum(gaps, np.abs(np.nan_to_num(v.fit_percent - f_meas, nan=np.inf, posinf=np.inf, neginf=np.inf)))
        if v.simulation.stable:
            for res in v.residuals:
                white_p = min(white_p, res.ljung_box_p)
            white_r = max(white_r, _max_autocorrelation(r.y - v.simulation.y))
    where = "the record" if len(recs) == 1 else f"the worst of its {len(recs)} segments"
    if pieces > 1:
        where += f" (in up to {pieces} pieces, each from its own initial state: the model is unstable)"
    reasons += _fit_rules("fit", worst_ls, worst_best, labels, where)
    if np.all(np.isfinite(worst_ls)):
        big = [f"{labels[i]} {g:.0f} points" if np.isfinite(g) else f"{labels[i]} (the simulation from the measured state blows up)"
               for i, g in enumerate(gaps) if g > INITIAL_STATE_GAP]
        if big:
            reasons.append(Reason("initial-state", QUESTIONABLE, "the fit % from the measured initial state differs from the one from the fitted "
                                  f"initial state by more than {INITIAL_STATE_GAP:g} points ({', '.join(big)}): the good fit leans on an initial state the data do not show"))

    validation = validation if validation is not None else fr.validation
    if validation is not None:
        best = attainable_fit(validation.y)
        reasons += _fit_rules("validation", validation.fit_percent, best, labels, f"the validation data {validation.source}")
        drop = [f"{labels[i]} {f:.1f} % against {g:.1f} %" for i, (f, g) in enumerate(zip(validation.fit_percent, worst_ls))
                if np.isfinite(f) and np.isfinite(g) and f < g - VALIDATION_DROP]
        if drop:
            reasons.append(Reason("validation-drop", QUESTIONABLE, f"the validation fit is far below the fit on the record ({'; '.join(drop)})"))

    # the residuals and the error bars
    if white_p < COLOURED_P and white_r > COLOURED_R and not np.all(worst_ls > PERFECT_FIT):
        ref = fr.refinement
        bars = (" (the standard errors are corrected for it: " + ref.std_error_kind + ")") if fr.std_errors is not None and ref.std_error_kind.startswith("coloured") \
            else "; standard errors that assume white residuals would be too small"
        reasons.append(Reason("coloured-residuals", QUESTIONABLE, f"the residuals are not white (Ljung-Box p = {white_p:.2g}, autocorrelation up to {white_r:.2f}):"
                              f" the model misses dynamics or the noise is coloured{bars}"))
    swing = _unsettled(fr) if fr.estimate_kind != "refined" and fr.method == "adaptive" else []
    if swing:
        reasons.append(Reason("unsettled", QUESTIONABLE, "the observer's estimates still swing over the averaging window ("
                              + ", ".join(swing) + "): the adaptation gains are too high or the record too short, and the averaged estimate is unreliable"))
    exc = fr.excitation()
    poor = exc.poorly_excited()
    if poor:
        reasons.append(Reason("poorly-excited", QUESTIONABLE, f"poorly excited entries, which the record cannot tell apart from others in their row: {', '.join(poor)}"))
    se = fr.std_errors
    if se is not None:
        th = mdl.theta_of(A, B)
        names = mdl.parameter_names()
        loose = [names[k] for k in range(len(th)) if not (se[k] < abs(th[k]))]
        if loose:
            reasons.append(Reason("std-error", QUESTIONABLE, f"a standard error is larger than its estimate: {', '.join(loose)}"))
        nu = float(np.max(noise_to_signal(np.vstack([r.u[:, : fr.config.model.m - (1 if mdl.bias else 0)] for r in recs])), initial=0.0)) \
            if mdl.m - (1 if mdl.bias else 0) > 0 else 0.0
        if nu > NOISY_INPUT:
            reasons.append(Reason("noisy-input", QUESTIONABLE, f"the input looks noisy (noise/signal {nu:.2g}): the standard errors assume an exact input and are too small"))
    st = fr.state_filter  # the checks of fr.states, without its smoother and bands
    if st is not None and st.checks() and not np.all(worst_ls > PERFECT_FIT):  # (noise-free: the innovations are rounding)
        reasons.append(Reason("states", QUESTIONABLE, "the state estimates' checks fail: " + "; ".join(st.checks())))
    ref = fr.refinement
    if ref is not None and not ref.accepted:
        reasons.append(Reason("refinement", QUESTIONABLE, f"the output-error refinement was not kept ({ref.message}); the estimate is the observer's " + ("segments' combined estimate" if fr.estimate_kind == "segments" else "average")))

    # the record against the model's time scales
    duration = sum(float(r.t[-1] - r.t[0]) for r in recs)
    if not unstable:
        slow = float(np.abs(lam.real).min())
        if slow > 0 and duration < SHORT_RECORD / slow:
            reasons.append(Reason("short-record", QUESTIONABLE, f"the record ({duration:.3g} s) is shorter than {SHORT_RECORD:g} times the slowest time constant of the model ({1 / slow:.3g} s)"))
    h = float(np.median(np.diff(fr.recording.t)))
    if h * scale > UNDERSAMPLED:
        reasons.append(Reason("sample-rate", QUESTIONABLE, f"the sample interval ({h:.3g} s) is long for the model's fastest mode (h max|eig(A)| = {h * scale:.2g}): sample faster or check the time column's units"))
    rec = fr.recording
    said = time_units(fr.config.data, rec.t, rec.names[0] if rec.names else None, rec.units[0] if rec.units else None)
    if said:
        reasons.append(Reason("time-units", QUESTIONABLE, said))
    return Verdict(_level(reasons), tuple(reasons))


def _unsettled(fr) -> list[str]:
    """The unknown entries whose spread over the averaging window (std of the observer's
    estimate) exceeds UNSETTLED times their size (the averaged value, or for a value near 0 the
    largest averaged entry of its row of [A B])."""
    res = fr.result
    if res is None or res.theta is None or res.samples < 3:
        return []
    mdl = fr.config.model
    win = res.theta[int(np.searchsorted(res.t[: res.samples], fr.average_from)) : res.samples]  # a view (t increases)
    if len(win) < 3:
        return []
    mean, sd = win.mean(axis=0), win.std(axis=0)
    rows = mdl.rows
    row_size = {int(i): float(np.abs(mean[rows == i]).max()) for i in np.unique(rows)}
    size = np.maximum(np.abs(mean), np.array([row_size[int(i)] for i in rows]) * 1e-2)
    names = mdl.parameter_names()
    return [f"{names[k]}: std {sd[k]:.3g} against {mean[k]:.3g}" for k in np.flatnonzero(sd > UNSETTLED * np.maximum(size, 1e-300))]


def _eig(z: complex) -> str:
    return f"{z.real:.3g}" if abs(z.imag) < 1e-12 else f"{z.real:.3g} ± {abs(z.imag):.3g}j"


def _growth(y: np.ndarray) -> float:
    """RMS of the last quarter of y (mean of the first quarter removed) over that of the first quarter."""
    y = np.asarray(y, dtype=float)
    q = max(len(y) // 4, 1)
    m = y[:q].mean(axis=0)
    first = np.sqrt(np.mean((y[:q] - m) ** 2, axis=0))
    last = np.sqrt(np.mean((y[-q:] - m) ** 2, axis=0))
    return float(np.max(last / np.maximum(first, 1e-300 + 1e-12 * np.abs(y).max(axis=0))))


def _max_autocorrelation(e: np.ndarray, lags: int = 25) -> float:
    """max |r_k| over lags 1..lags and the columns of e."""
    e = np.asarray(e, dtype=float).reshape(len(e), -1)
    out = 0.0
    for c in e.T:
        d = c - c.mean()
        c0 = float(d @ d)
        if c0 <= 0 or len(d) < 8:
            continue
        L = max(1, min(lags, len(d) // 4))
        out = max(out, max(abs(float(d[:-k] @ d[k:])) / c0 for k in range(1, L + 1)))
    return out
