"""The methods users would pick instead of the adaptive observer, on the same data.

All three respect the grey-box masks (only the unknown entries are estimated,
the known ones are held) and return the same trajectory type as the observer
(:class:`~adaptid.observer.spec.ObserverResult`), so that fit, output and benchmark
treat every method alike.

``ls``   equation-error least squares on Savitzky-Golay smoothed and differentiated
         states (identify/equation_error.py). Batch.
``rls``  recursive least squares with exponential forgetting on a state-variable filter
         (identify/trackers.py). Streaming: here over whole records.
``ukf``  an unscented Kalman filter on the augmented state [x; theta], theta a random walk
         (identify/trackers.py). Streaming: here over whole records.

For p < n the unmeasured states (rows without unknowns, Assumption 3.1) are reconstructed
for ls and rls from their known dynamics x2' = A3 x1 + A4 x2 + B2 u, started at zero: the
same open-loop part the observer runs (it needs A4 Hurwitz, like Fact 3.12).
"""

from __future__ import annotations

from typing import Sequence

from ..errors import ConfigError, DataError, DivergenceError
from ..model.structure import ModelStructure
from ..observer.spec import ObserverResult
from .equation_error import (LSOptions, input_band, least_squares, least_squares_segments, noise_std,
                             reconstruct_states, trajectory)
from .trackers import AugmentedUKF, RLSOptions, RLSTracker, UKFOptions, UKFTracker

METHODS = ("adaptive", "ls", "rls", "ukf")


def recursive_least_squares(mdl: ModelStructure, t, y, u, opts: RLSOptions = RLSOptions()) -> ObserverResult:
    """Exponentially weighted RLS per row over a record, sample by sample (trackers.RLSTracker)."""
    return _over_record("rls", mdl, t, y, u, opts, None)[0]


def unscented_kalman(mdl: ModelStructure, t, y, u, opts: UKFOptions = UKFOptions()) -> ObserverResult:
    """The augmented-state UKF over a record (trackers.UKFTracker)."""
    return _over_record("ukf", mdl, t, y, u, opts, None)[0]


def _over_record(method: str, mdl: ModelStructure, t, y, u, opts, carried):
    """One tracker over one record, started from the record itself as its window and from
    ``carried`` (what the record before left: theta and its covariance) when given; the
    trajectory and what it carries on. A divergence is a DataError naming the time."""
    cls = RLSTracker if method == "rls" else UKFTracker
    tracker = cls.start(mdl, opts, t, y, u, carried)
    try:
        xs, ths = tracker.feed(t, y, u)
    except DivergenceError as e:
        raise DataError(str(e)) from None
    return trajectory(mdl, t, xs, ths), tracker.carried


def run_baseline_segments(method: str, mdl: ModelStructure, records: Sequence[tuple], options=None) -> list[ObserverResult]:
    """A baseline over several records (t, y, u) that share one model, one trajectory each: least
    squares stacks their regressions; RLS and the UKF run over them in order, each record
    starting where the one before left the estimate and its covariance (the state afresh)."""
    if method == "ls":
        return least_squares_segments(mdl, records, options or LSOptions())
    if method not in ("rls", "ukf"):
        raise ConfigError(f"method must be one of {', '.join(METHODS)}; got {method!r}")
    opts = options or (RLSOptions() if method == "rls" else UKFOptions())
    out, carried = [], None
    for t, y, u in records:
        res, carried = _over_record(method, mdl, t, y, u, opts, carried)
        out.append(res)
    return out


def run_baseline(method: str, mdl: ModelStructure, t, y, u, options=None) -> ObserverResult:
    """Dispatch to one of ls, rls, ukf."""
    if method == "ls":
        return least_squares(mdl, t, y, u, options or LSOptions())
    if method == "rls":
        return recursive_least_squares(mdl, t, y, u, options or RLSOptions())
    if method == "ukf":
        return unscented_kalman(mdl, t, y, u, options or UKFOptions())
    raise ConfigError(f"method must be one of {', '.join(METHODS)}; got {method!r}")


__all__ = ["AugmentedUKF", "LSOptions", "METHODS", "RLSOptions", "UKFOptions", "input_band", "least_squares",
           "least_squares_segments", "noise_std", "reconstruct_states", "recursive_least_squares", "run_baseline",
           "run_baseline_segments", "unscented_kalman"]
