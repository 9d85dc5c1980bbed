"""The observer of a configuration, before any data: its design, engine constants and the
sampled-data condition (identify stage 0; the stream runs this alone)."""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError, DesignError
from ..inputs.config import Config
from ..model.design import Condition, Design, design
from ..model.gains import gain_matrix
from ..observer import prefilter as pf
from ..observer.observer import Observer
from ..observer.spec import EngineSpec


def make_design(config: Config) -> Design:
    """The design of the configured observer (no data needed); errors name the file.

    Choices left to the data (A_H or L1, Q) must have been made (auto.resolve).
    """
    ob = config.observer
    missing = [k for k in (("A_H" if config.model.full_state else "L1"), "Q") if getattr(ob, k) is None]
    if missing:
        raise ConfigError(f"{config.source}: {_left_to_data(missing)}")
    try:
        return _design(config, ob)
    except DesignError as e:
        raise DesignError(f"{config.source}: {e}") from None


def _design(config: Config, ob) -> Design:
    return design(
        config.model,
        Q=ob.Q,
        A_H=ob.A_H,
        L1=ob.L1,
        sigma_A=config.sigma_A,
        coupling=ob.coupling,
        A_true=config.truth_A,
    )


def left_to_data(config: Config) -> list[str]:
    """The observer's keys that the configuration leaves to the data (auto.py chooses them
    from a record, or a stream from its first samples)."""
    ob = config.observer
    keys = [k for k in (("A_H" if config.model.full_state else "L1"), "Q") if getattr(ob, k) is None]
    keys += [k for k in ("gamma_A", "gamma_B", "projection") if isinstance(getattr(ob, k), str)]
    return keys


def _left_to_data(keys: list[str]) -> str:
    return (f"observer.{', observer.'.join(keys)} {'is' if len(keys) == 1 else 'are'} chosen from the data (a fit's record, "
            "a stream's first samples); give them in the configuration to design without data")


def adaptation_signal(config: Config) -> str:
    """The signal s of the adaptation law: "filtered" (y^_f, Eq. 4) unless configured.

    Eq. (21) writes the true output y for p < n; only the noisy measurement is
    available, and using it in both the error and the regressor biases the
    estimates by the noise variance (docs/theory.md). "measured" gives the
    literal form.
    """
    return config.observer.adaptation_signal or "filtered"


RK4_LIMIT = 2.78  # h |lambda| on the negative real axis where classical RK4 stops being stable
EULER_LIMIT = 2.0


def fastest_mode(spec: EngineSpec) -> float:
    """max |eig| of the observer's error dynamics A_H - kappa_eff P~^-1 C^T C
    (kappa_eff = sigma*/2, or sigma~* at the initial estimate, with u2 on)."""
    kap = 0.0
    if spec.u2 == "constant":
        kap = spec.kappa
    elif spec.u2 == "adaptive":
        kap = spec.kappa * (float(np.linalg.norm(spec.L)) + 2.0)
    M = spec.A_H - kap * spec.G_u2 @ spec.model.C
    return float(np.abs(np.linalg.eigvals(M)).max())


def longest_stable_step(spec: EngineSpec) -> float:
    """The sample interval beyond which the integrator is unstable for the fastest mode."""
    return (EULER_LIMIT if spec.integrator == "euler" else RK4_LIMIT) / fastest_mode(spec)


def sampling_condition(spec: EngineSpec, t: np.ndarray) -> Condition:
    """Whether the sample time is short enough for the observer's fastest mode:
    RK4 (Euler) is stable for h |lambda| below about 2.78 (2)."""
    rho = fastest_mode(spec)
    h = float(np.max(np.diff(t)))
    limit = EULER_LIMIT if spec.integrator == "euler" else RK4_LIMIT
    return Condition(
        "sample time short enough (sampled data)",
        h * rho < limit,
        f"h max|eig(A_H - kappa P~^-1 C^T C)| = {h * rho:.3g} with h = {h:.3g} s; {spec.integrator.upper()} needs < {limit:g}",
        False,
        f"sample faster than {rho / limit:.3g} Hz, or slow the observer down (A_H or L1, Q; u2's kappa with observer.robust)",
    )


def design_sampling(config: Config, d: Design, rate_hz: float) -> Condition:
    """The sampling condition of a design at a sample rate, before any data: the gains do not
    enter the observer's fastest mode, so they are left out (K = I)."""
    ob = config.observer
    spec = EngineSpec.from_design(d, np.eye(config.model.q), robust=ob.robust, integrator=ob.integrator,
                                  adaptation=adaptation_signal(config), projection=ob.projection, x0_hat=ob.x0_hat,
                                  input_hold=ob.input_hold)
    return sampling_condition(spec, np.array([0.0, 1.0 / rate_hz]))


def make_spec(config: Config, d: Design, gram: np.ndarray | None = None, scale: float = 1.0) -> EngineSpec:
    """Engine constants for the configuration; ``gram`` is needed for whitening.

    ``scale`` is the size of the data (largest |y|, |u|); an estimate beyond
    1e12 times it and the model's entries counts as divergence.
    """
    ob = config.observer
    keys = left_to_data(config)
    if keys:
        raise ConfigError(f"{config.source}: {_left_to_data(keys)}")
    rg = "none" if ob.regressor_gain is None else ob.regressor_gain
    K = gain_matrix(config.model, ob.gamma_A, ob.gamma_B, rg, gram)
    return EngineSpec.from_design(
        d,
        K,
        robust=ob.robust,
        integrator=ob.integrator,
        adaptation=adaptation_signal(config),
        projection=ob.projection,
        x0_hat=ob.x0_hat,
        input_hold=ob.input_hold,
        limit=min(1e300, 1e12 * max(1.0, scale, float(np.abs(config.model.A).max()), float(np.abs(config.model.B).max()))),
    )


def make_observer(config: Config, gram: np.ndarray | None = None, backend: str = "c") -> Observer:
    """A streaming observer; the prefilter must be causal ("none" or "causal-butterworth").
    A configuration that leaves choices to the data needs them (every key named in one error):
    adaptid.choose_observer(config, t, y, u) makes them from a stream's first samples."""
    keys = left_to_data(config)
    if keys:
        raise ConfigError(f"{config.source}: {_left_to_data(keys)}, or let adaptid.choose_observer(config, t, y, u) choose them"
                          " from the first samples")
    spec = make_spec(config, make_design(config), gram)
    pre = config.prefilter
    if pre.method == "auto":
        pre = pf.PrefilterSpec("none")  # a stream cannot look at the record first
    if not pre.causal:
        raise ConfigError(f"{config.source}: prefilter.method = {pre.method!r} needs the whole record; a stream needs \"none\" or \"causal-butterworth\"")
    filt = pf.StreamPrefilter(pre, config.model.p, config.model.m) if pre.method != "none" else None
    return Observer(spec, filt, backend=backend)
