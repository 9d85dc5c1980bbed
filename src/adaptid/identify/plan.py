"""Stage 1 of a fit: everything before the observer runs (the plan).

The record is checked (sizes, gaps), the automatic choices are made (auto.py),
the recorded estimate x^_f = prefilter(y) is formed (Assumption 2.3 / 3.6, the
same filter on u, edges trimmed), and the design (P, the conditions of Section
II or III) and the gain K (with the Gram matrix of the regressor for
whitening) are set.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import ConfigError, DataError, DesignError
from ..inputs.config import Config
from ..inputs.recording import GAP_FACTOR, Recording
from ..model.design import Condition, Design
from ..model.gains import gram_matrix
from ..observer import prefilter as pf
from ..observer.spec import EngineSpec, Truth
from . import auto
from .configure import adaptation_signal, make_design, make_spec, sampling_condition


@dataclass(frozen=True, eq=False)
class Plan:
    """Everything before the observer runs: prefiltered record, design, gain."""

    config: Config  # with every automatic choice made
    recording: Recording
    prefiltered: pf.Prefiltered
    design: Design
    spec: EngineSpec
    gram: np.ndarray
    sampling: Condition
    truth: Truth | None
    picked: dict


def with_bias_input(config: Config, rec: Recording) -> Recording:
    """``rec`` with the constant input 1 appended when the model has a bias column
    (ModelStructure.with_one) and the recording holds only the measured inputs."""
    u = config.model.with_one(rec.u, record=True)
    return rec if u is rec.u else replace(rec, u=u)


def check_sizes(config: Config, rec: Recording) -> None:
    mdl = config.model
    if rec.u.shape[1] != mdl.m or rec.y.shape[1] != mdl.p:
        raise ConfigError(
            f"the recording has {rec.u.shape[1]} inputs and {rec.y.shape[1]} outputs; the model needs m = {mdl.m}, p = {mdl.p}"
        )




def check_gaps(rec: Recording) -> None:
    """Refuse a record with a gap: integrating (and prefiltering) across it would be garbage."""
    dt = np.diff(rec.t)
    med = float(np.median(dt))
    k = int(np.argmax(dt))
    if dt[k] > GAP_FACTOR * med:
        raise DataError(
            f"{rec.source}: a gap of {dt[k]:g} s between {rec.row_kind}s {rec.row(k)} and {rec.row(k + 1)} (t = {rec.t[k]:.12g} to "
            f"{rec.t[k + 1]:.12g}), {dt[k] / med:.0f} times the median sample interval: fit the parts on either side as segments "
            "(data.segments)"
        )


def make_plan(config: Config, rec: Recording, x_true: np.ndarray | None = None) -> Plan:
    try:
        return _plan_checked(config, rec, x_true)
    except DataError as e:
        raise DataError(str(e) if str(e).startswith(rec.source) else f"{rec.source}: {e}") from None
    except (ConfigError, DesignError) as e:
        msg = str(e)
        raise type(e)(msg if msg.startswith(config.source) else f"{config.source}: {msg}") from None


def _plan_checked(config: Config, rec: Recording, x_true: np.ndarray | None = None) -> Plan:
    check_sizes(config, rec)
    check_gaps(rec)
    config, picked = auto.resolve(config, rec)
    d = make_design(config)
    pre = pf.prepare(config.prefilter, rec.t, rec.y, rec.u)
    if config.model.bias:  # the constant input stays exactly 1 through any prefilter
        u = pre.u.copy()
        u[:, -1] = 1.0
        pre = replace(pre, u=u)
    sec = config.averaging.seconds
    if sec is not None and sec > pre.t[-1] - pre.t[0]:
        raise ConfigError(f"averaging.seconds = {sec:g} is longer than the record ({pre.t[-1] - pre.t[0]:g} s used)")
    s = pre.y_f if adaptation_signal(config) == "filtered" else pre.y
    gram = gram_matrix(pre.t, np.hstack([s, pre.u]))
    scale = float(max(np.abs(pre.y).max(), np.abs(pre.u).max()))
    try:
        spec = make_spec(config, d, gram, scale=scale)
    except DataError:
        if picked.get("regressor_gain") != "whiten":
            raise  # whitening asked for in the configuration: its error stands
        config, picked = auto.without_whitening(config, picked, gram)
        spec = make_spec(config, d, gram, scale=scale)
    sampling = sampling_condition(spec, pre.t)
    truth = None
    if config.has_truth:
        truth = Truth(config.truth_A, config.truth_B, None if x_true is None else np.asarray(x_true)[pre.keep])
    d = replace(d, conditions=d.conditions + (sampling,))
    return Plan(config, rec, pre, d, spec, gram, sampling, truth, picked)
