"""The result of a fit: the observer's estimates, the refinement, the passes and the segments."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..inputs.config import Config
from ..inputs.recording import Recording
from ..model.design import Design
from ..model.gains import whitening_condition
from ..observer import prefilter as pf
from ..observer.spec import EngineSpec, ObserverResult
from .refine import Refinement
from .segments import Combined
from .validation import Validation


def signal_names(mdl, names: tuple[str, ...] | None) -> tuple[list[str], list[str], list[str]]:
    """The names of the inputs, outputs and states of model ``mdl`` from a recording's columns
    (``names``: time, inputs, outputs): a measured state is named after its output, an
    unmeasured one "x{i}"; without them "u1".., "y1".. and the states "x1"..; the constant input
    of a bias model is "1"."""
    m = mdl.m - int(mdl.bias)
    if names is not None and len(names) == 1 + m + mdl.p and len(set(names)) == len(names):
        inputs, outputs = list(names[1 : 1 + m]), list(names[1 + m :])
        states = outputs + [f"x{i + 1}" for i in range(mdl.p, mdl.n)]
    else:
        inputs, outputs = [f"u{i + 1}" for i in range(m)], [f"y{i + 1}" for i in range(mdl.p)]
        states = [f"x{i + 1}" for i in range(mdl.n)]
    if len(set(states)) < len(states):
        states = [f"x{i + 1}" for i in range(mdl.n)]
    return inputs + (["1"] if mdl.bias else []), outputs, states


@dataclass(frozen=True, eq=False)
class FitResult:
    """Everything a fit produced. ``A_est``, ``B_est`` are the estimates it returns
    (``estimate_kind``), ``std_errors`` their standard errors, ``verdict`` whether to trust
    them, ``states`` the state estimates, ``to_statespace()`` the model for python-control.

    Attributes
    ----------
    config
        the configuration of the fit (Config)
    recording
        the recording fitted (the last segment's, with several)
    prefiltered
        what the observer ran on (trimmed, filtered)
    design
        the observer's design (Design: A_H, Q, P and the paper's conditions); None for the baselines
    spec
        the observer's constants (EngineSpec); None for the baselines
    result
        the returned pass's run over the record (ObserverResult): x_hat, theta, e over time
    gram
        (p+m, p+m) Gram matrix of the regressor [s; u]
    average_from
        start time of the averaging window
    A_hat, B_hat
        (n, n), (n, m) the observer's final estimates (at the end of the returned pass)
    A_hat_avg, B_hat_avg
        (n, n), (n, m) the observer's estimates time-averaged over the trailing window (average_from on)
    stopped
        why the run ended early: reason, t, sample, message
    method
        "adaptive" (the observer) or a baseline: "ls", "rls", "ukf"
    picked
        the choices made from the data (auto.py)
    passes
        per pass: {"pass", "change", and "error" when the truth is known}
    segments
        the FitResults of the segments before this one (fit_segments)
    validation
        the model against held-out data (validation.py)
    refinement
        the output-error refinement (refine.py), when it ran
    combined
        with several segments: their averaged estimates together (segments.py)
    """

    config: Config
    recording: Recording
    prefiltered: pf.Prefiltered
    design: Design | None
    spec: EngineSpec | None
    result: ObserverResult
    gram: np.ndarray
    average_from: float
    A_hat: np.ndarray
    B_hat: np.ndarray
    A_hat_avg: np.ndarray
    B_hat_avg: np.ndarray
    stopped: dict | None = None
    method: str = "adaptive"
    picked: dict = field(default_factory=dict)
    passes: tuple = ()
    segments: tuple = ()
    validation: Validation | None = None
    refinement: Refinement | None = None
    combined: Combined | None = None

    @property
    def estimate_kind(self) -> str:
        """Which estimates the fit returns: "refined" (the output-error refinement, when it ran and
        fitted better), "segments" (with several segments and no refinement: what the segments'
        averaged estimates say together, segments.combine) or "average" (the observer's
        time-averaged estimates)."""
        if self.refinement is not None and self.refinement.accepted:
            return "refined"
        return "segments" if self.combined is not None else "average"

    @property
    def observer_estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """The observer's estimate of the whole fit: the segments' combination, else the averaged one."""
        return (self.combined.A, self.combined.B) if self.combined is not None else (self.A_hat_avg, self.B_hat_avg)

    @property
    def std_errors(self) -> np.ndarray | None:
        """(q,) standard errors of the refined unknown entries (refine.standard_errors); None when
        the estimate returned is not the refined one."""
        return self.refinement.std_errors if self.estimate_kind == "refined" else None

    @property
    def A_est(self) -> np.ndarray:
        """Â the fit returns (estimate_kind)."""
        return self.refinement.A if self.estimate_kind == "refined" else self.observer_estimate[0]

    @property
    def B_est(self) -> np.ndarray:
        """B̂ the fit returns (estimate_kind)."""
        return self.refinement.B if self.estimate_kind == "refined" else self.observer_estimate[1]

    def to_statespace(self, which: str = "estimate"):
        """The identified model as a python-control ``StateSpace``: x' = A x + B u,
        y = [I_p 0] x. ``which``: "estimate" (A_est, B_est), "average" or "final". With a
        bias column (``[model] bias``) the last input is the constant 1."""
        import control

        mdl = self.config.model
        mats = {"estimate": (self.A_est, self.B_est), "average": (self.A_hat_avg, self.B_hat_avg), "final": (self.A_hat, self.B_hat)}
        if which not in mats:
            raise ValueError(f"which must be one of {', '.join(mats)}, got {which!r}")
        A, B = mats[which]
        C = np.eye(mdl.p, mdl.n)
        inputs, outputs, states = self.signal_names()
        return control.ss(A, B, C, np.zeros((mdl.p, mdl.m)), inputs=inputs, outputs=outputs, states=states,
                          name=f"adaptid {self.method} {which}")

    def signal_names(self) -> tuple[list[str], list[str], list[str]]:
        """The names of the inputs, outputs and states, from the recording's columns
        (signal_names)."""
        return signal_names(self.config.model, self.recording.names)

    def parameter_labels(self) -> list[str]:
        """The unknown entries named with the recording's columns, as figures and the report
        show them: ``A[1,2] (q → alpha')`` (ModelStructure.parameter_labels)."""
        inputs, _, states = self.signal_names()
        return self.config.model.parameter_labels(states, inputs)

    def __repr__(self) -> str:
        """A short summary: the model's size, the record, the estimate returned and the verdict
        (the arrays are in the attributes; ``adaptid fit`` writes the whole report)."""
        mdl = self.config.model
        with np.printoptions(precision=4, suppress=True, threshold=30, linewidth=1000):
            A, B = (" ".join(np.array2string(M, separator=", ").split()) for M in (self.A_est, self.B_est))
        state = "" if self.complete else f", stopped at t = {self.result.t[self.result.samples - 1]:.6g} s"
        verdict = self.verdict.level
        return (f"FitResult({self.method}, n={mdl.n} (p={mdl.p} measured), m={mdl.m}, {self.samples} samples over "
                f"{self.duration:.6g} s{state}, estimate {self.estimate_kind}, verdict {verdict}; A_est={A}, B_est={B})")

    def excitation(self, window: float | None = None):
        """The excitation of the regressor the estimates came from (excitation.py)."""
        from .excitation import excitation  # on use: the result does not need it

        pre = self.prefiltered
        s = pre.y_f if self.spec is not None and self.spec.adaptation == "filtered" else pre.y
        k = self.result.samples
        return excitation(self.config.model, pre.t[:k], np.hstack([s, pre.u])[:k], window)

    @property
    def complete(self) -> bool:
        """False when the observer stopped before the end of the record."""
        return self.stopped is None

    @property
    def samples(self) -> int:
        """Samples in the recording."""
        return self.recording.samples

    @property
    def duration(self) -> float:
        """Duration of the recording (s)."""
        return self.recording.duration

    @property
    def samples_used(self) -> int:
        """Samples the observer ran on (after the prefilter's edge trim)."""
        return self.result.samples

    @property
    def regressor_condition(self) -> float:
        """kappa = lambda_max / lambda_min of the regressor's Gram matrix (NOTES §5)."""
        return whitening_condition(self.gram)

    @cached_property
    def states(self):
        """The Kalman-filtered and RTS-smoothed states of the returned model (A_est, B_est) over the
        samples the observer used, the noise covariances estimated by maximum likelihood
        (identify/states.py): a StateEstimate; None when the model gives none (not finite, or
        fewer than 3 samples) and for models of more than states.MAX_STATES states."""
        from .states import complete_states

        sf = self.state_filter
        if sf is None:
            return None
        try:
            with np.errstate(all="ignore"):
                st = complete_states(sf)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            return None
        finite = all(np.all(np.isfinite(a)) for a in (st.x_filtered, st.x_smoothed, st.sd_filtered, st.sd_smoothed))
        return st if finite else None

    @cached_property
    def state_filter(self):
        """The part of ``states`` that its checks need: the noise covariances and the Kalman filter's
        innovations, without the smoother and the bands (states.StateFilter, whose checks() are
        states.checks()); what the verdict looks at, cached here for ``states`` to go on from.
        None as ``states``, or when the filter's own estimates are not finite."""
        from .states import MAX_STATES

        if self.result.samples < 3 or self.config.model.n > MAX_STATES or not (np.all(np.isfinite(self.A_est)) and np.all(np.isfinite(self.B_est))):
            return None
        try:
            with np.errstate(all="ignore"):
                sf = self.estimate_states(filter_only=True)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            return None
        return sf if np.all(np.isfinite(sf.x_filtered)) and np.all(np.isfinite(sf.sd_filtered)) else None

    def estimate_states(self, process_noise=None, measurement_noise=None, filter_only: bool = False):
        """states, with the process noise Q_c (n, n) or its diagonal and the measurement noise R
        (p, p) or its diagonal given where known (the other estimated). ``filter_only``: its first
        part (states.filter_states, as state_filter)."""
        from .states import estimate_states, filter_states

        rec, keep, k = self.recording, self.prefiltered.keep, self.result.samples
        ref = self.refinement
        hold = ref.hold if ref is not None and ref.hold in ("linear", "cubic", "zoh") else "auto"
        mdl = self.config.model
        params = None
        if ref is not None and ref.accepted and ref.covariance is not None:
            params = (mdl.theta_of(self.A_est, self.B_est), ref.covariance, mdl.matrices_of)
        return (filter_states if filter_only else estimate_states)(
            self.A_est, self.B_est, rec.t[keep][:k], rec.u[keep][:k], rec.y[keep][:k], hold=hold,
            process_noise=process_noise, measurement_noise=measurement_noise, parameters=params)

    @cached_property
    def verdict(self):
        """good, questionable or failed, with the reasons in words (verdict.judge: no truth needed;
        the validation, when the result has one, counts)."""
        from .verdict import judge  # on use: the verdict simulates the model over the record

        return judge(self)

    def errors(self, relative: bool = False) -> dict[str, float] | None:
        """Max error of the unknown entries, when the truth is known: of the final, the averaged
        and the returned estimates ("final", "average", "estimate"). Absolute, or with
        ``relative`` per entry, |theta^_k - theta_k| / |theta_k| (entries of very different
        scale; a true 0 counts against the largest true entry of its row of [A B])."""
        cfg = self.config
        if not cfg.has_truth:
            return None
        mdl = cfg.model
        th = mdl.theta_of(cfg.truth_A, cfg.truth_B)
        denom = 1.0
        if relative:
            row_scale = np.abs(np.hstack([cfg.truth_A, cfg.truth_B])).max(axis=1)[mdl.rows]
            denom = np.where(th != 0, np.abs(th), np.where(row_scale > 0, row_scale, max(float(np.abs(th).max()), 1e-300)))

        def err(A, B) -> float:
            return float((np.abs(mdl.theta_of(A, B) - th) / denom).max())

        return {"final": err(self.A_hat, self.B_hat), "average": err(self.A_hat_avg, self.B_hat_avg), "estimate": err(self.A_est, self.B_est)}
