"""A stream's observer with its choices made from the stream's first samples.

A fit makes the choices a configuration leaves out (auto.py: the prefilter, the observer speed
a, A_H or L1, Q, the regressor gain and Gamma_A, Gamma_B, the projection set) from the whole
record. A stream has no record: ``adaptid stream`` with such a configuration holds its first
STARTUP_SAMPLES accepted samples (the start-up window), makes the same choices from them, and
then runs the observer over the window and on. Where the fit would choose the zero-phase
Butterworth prefilter, the stream takes the causal one of the same cutoff and order (a stream
cannot look ahead; both are the same filter on y and u, Assumption 2.3 / 3.6). The regressor's
Gram matrix of the whitening gain is that of the window (through the causal prefilter when there
is one). What was chosen travels with a saved state (:func:`as_saved`, :func:`from_saved`), so
that a resumed stream runs the same observer.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import ConfigError, DataError
from ..inputs.config import Config
from ..inputs.recording import Recording
from ..model.gains import gram_matrix
from ..observer import prefilter as pf
from ..observer.observer import Observer
from . import auto
from .configure import adaptation_signal, make_design, make_spec

STARTUP_SAMPLES = 2000  # the start-up window of a stream whose configuration leaves choices to the data
MIN_STARTUP = 50  # a stream that ends sooner cannot choose
KEYS = ("A_H", "L1", "Q", "gamma_A", "gamma_B", "regressor_gain", "projection")


@dataclass(frozen=True, eq=False)
class Startup:
    """The observer chosen from a start-up window, what was picked, and the window's Gram matrix."""

    observer: Observer
    config: Config  # with every choice made
    picked: dict
    gram: np.ndarray | None
    samples: int


def needs_startup(config: Config) -> bool:
    """True when the configuration leaves an observer key to the data (or whitens the regressor,
    whose Gram matrix only data give). The prefilter is then chosen too when it is "auto"; with
    every gain given, an "auto" prefilter is none on a stream (as before there was a start-up)."""
    ob = config.observer
    gain_missing = (ob.A_H is None) if config.model.full_state else (ob.L1 is None)
    auto_keys = isinstance(ob.gamma_A, str) or isinstance(ob.gamma_B, str) or isinstance(ob.projection, str)
    whiten = isinstance(ob.regressor_gain, str) and ob.regressor_gain == "whiten"
    return gain_missing or ob.Q is None or auto_keys or whiten


def stream_problems(config: Config) -> list[str]:
    """What in the configuration a stream cannot run, all of it (empty: it can): a prefilter
    that needs the whole record, and the design's objection to the gains that are given."""
    from ..errors import DesignError

    out = []
    pre = config.prefilter
    if pre.method not in ("auto", "none") and not pre.causal:
        out.append(f"prefilter.method = {pre.method!r} needs the whole record; a stream needs \"none\", \"causal-butterworth\" or \"auto\"")
    if not needs_startup(config):
        try:
            make_design(config)
        except (ConfigError, DesignError) as e:
            msg = str(e)
            out.append(msg[len(config.source) + 2 :] if msg.startswith(config.source + ": ") else msg)
    return out


def choose(config: Config, t, y, u, backend: str = "c") -> Startup:
    """The observer of ``config`` with its choices made from the samples (t, y, u): the start-up
    window. ``u`` holds the measured inputs (the bias column's 1 is added)."""
    from .plan import check_sizes, with_bias_input

    t = np.asarray(t, dtype=float)
    if len(t) < MIN_STARTUP:
        raise ConfigError(f"{config.source}: the stream ended after {len(t)} samples; choosing the observer from the data needs {MIN_STARTUP} at least")
    rec = with_bias_input(config, Recording(t, np.asarray(u, dtype=float).reshape(len(t), -1), np.asarray(y, dtype=float).reshape(len(t), -1)))
    check_sizes(config, rec)
    resolved, picked = auto.resolve(config, rec, causal=True)
    return _build(resolved, picked, rec, backend)


def _build(config: Config, picked: dict, rec: Recording | None, backend: str, gram=None) -> Startup:
    pre = config.prefilter
    filt = pf.StreamPrefilter(pre, config.model.p, config.model.m) if pre.method != "none" else None
    if gram is None and rec is not None:
        y_f, u_f = rec.y, rec.u
        if filt is not None:  # the window through the causal prefilter, as the observer will see it
            y_f, u_f = filt.block(rec.t, rec.y, rec.u)
            filt.reset()
        s = y_f if adaptation_signal(config) == "filtered" else rec.y
        gram = gram_matrix(rec.t, np.hstack([s, u_f]))
    scale = 1.0 if rec is None else float(max(np.abs(rec.y).max(), np.abs(rec.u).max()))
    d = make_design(config)
    try:
        spec = make_spec(config, d, gram, scale=scale)
    except DataError:
        if picked.get("regressor_gain") != "whiten":
            raise
        config, picked = auto.without_whitening(config, picked, gram)
        spec = make_spec(config, d, gram, scale=scale)
    return Startup(Observer(spec, filt, backend=backend), config, picked, gram, 0 if rec is None else len(rec.t))


def as_saved(s: Startup) -> dict:
    """What was chosen, as JSON values for a saved state (floats round-trip exactly)."""
    return choice_dict(s.config, s.gram, s.picked, s.samples)


def choice_dict(config: Config, gram, picked: dict, samples: int) -> dict:
    """A resolved configuration's observer keys, prefilter and the regressor's Gram matrix as
    JSON values: what a saved state (as_saved) and a fit's estimates.json ("stream") keep, so
    that a stream can run that observer again (from_saved, from_fit)."""
    ob, pre = config.observer, config.prefilter

    def plain(v):
        if isinstance(v, np.ndarray):
            return v.tolist()
        if isinstance(v, tuple):
            return list(v)
        return v

    return {"observer": {k: plain(getattr(ob, k)) for k in KEYS},
            "prefilter": {"method": pre.method, "cutoff_hz": pre.cutoff_hz, "order": pre.order, "inputs": pre.inputs},
            "gram": None if gram is None else np.asarray(gram).tolist(), "picked": picked, "samples": samples}


def from_saved(config: Config, saved: dict, backend: str = "c", causal: bool = False) -> Startup:
    """The observer that a saved choice gives (choice_dict), for a resumed stream; ``causal``:
    a zero-phase Butterworth (a fit's) becomes the causal one of the same cutoff and order."""
    try:
        ob = dict(saved["observer"])
        if isinstance(ob.get("projection"), list):
            ob["projection"] = tuple(ob["projection"])
        p = saved["prefilter"]
        method = "causal-butterworth" if causal and p["method"] == "butterworth" else p["method"]
        pre = pf.PrefilterSpec(method, cutoff_hz=p["cutoff_hz"], order=p["order"], inputs=p["inputs"])
        gram = None if saved["gram"] is None else np.asarray(saved["gram"], dtype=float)
        cfg = replace(config, observer=replace(config.observer, **{k: ob[k] for k in KEYS}), prefilter=pre)
        return _build(cfg, saved.get("picked", {}), None, backend, gram=gram)
    except (KeyError, TypeError, ValueError) as e:
        raise ConfigError(f"the state's start-up choice cannot be read ({type(e).__name__}: {e})") from None


def from_fit(config: Config, path, backend: str = "c") -> tuple[Startup, np.ndarray | None]:
    """The observer of a fit (its folder or estimates.json: the observer keys, prefilter and Gram
    matrix it ran with, "stream"), started at the fit's returned estimates; and the fit's
    measurement noise R (diagonal, from its state estimates) for the stream's Kalman filter, or
    None. The zero-phase prefilter of the fit becomes the causal one of the same cutoff."""
    from ..inputs.estimates import estimate_matrices, read_estimates

    doc, est = read_estimates(path)
    saved = doc.get("stream")
    if not isinstance(saved, dict):
        raise ConfigError(f"{est}: no observer to stream with (\"stream\"): the fit ran another method, or an older adaptid wrote it")
    fitted = doc.get("model", {})
    mdl = config.model
    if not isinstance(fitted, dict) or [fitted.get(k) for k in ("n", "m", "p", "unknowns")] != [mdl.n, mdl.m, mdl.p, mdl.parameter_names()]:
        raise ConfigError(f"{est}: the fit's model (n, m, p and unknowns) is not this configuration's")
    A, B, _ = estimate_matrices(doc, mdl, "estimate", est)
    s = from_saved(config, saved, backend, causal=True)
    obs = s.observer
    st = obs.get_state()
    obs.set_state(replace(st, theta=mdl.theta_of(A, B) - obs.spec.theta0))
    R = None
    states = doc.get("states")
    if isinstance(states, dict):
        try:
            r = np.asarray(states.get("measurement_noise_diagonal"), dtype=float)
            R = r if r.shape == (mdl.p,) and np.all(np.isfinite(r)) and np.all(r > 0) else None
        except (TypeError, ValueError):
            R = None
    picked = dict(s.picked, from_fit=str(est))
    if isinstance(picked.get("prefilter"), dict):
        picked["prefilter"] = dict(picked["prefilter"], method=s.config.prefilter.method)
    return replace(s, samples=0, picked=picked), R


__all__ = ["MIN_STARTUP", "STARTUP_SAMPLES", "Startup", "as_saved", "choose", "choice_dict", "from_fit", "from_saved", "needs_startup", "stream_problems"]
