"""adaptid: adaptive parameter identification and state estimation.

Plant (Eq. 1 / Eq. 14 of Mallikarjunan & Madyastha):

    x' = A x + B u + w,      y = C x (+ v),    C = [I_p 0],

with unknown entries in A and B. Adaptive observer (Eq. 17; Eq. 2 for p = n):

    x^' = A_H x^ + (A^_0 - L) y^_f + B^ u - u2,        A_H = A_bar + L C Hurwitz,
    theta' = Proj_K(theta, g),   g = P e phi^T at the unknown entries,
    e = s - C x^ (measurement minus estimate),  phi = [s; u],

with P from P A_H + A_H^T P = -Q (Eq. 3 / Eq. 18). See docs/theory.md; the layers of the
package are in docs/architecture.md.
"""

__version__ = "0.1.0"

# The names below are loaded when first used (PEP 562), so that ``import adaptid`` is quick and
# the command line can take over Ctrl-C before numpy and scipy load (apps/entry.py).
_WHERE = {
    "Run": "observer.batch", "run_many": "observer.batch",
    "Config": "inputs.config", "load_config": "inputs.config:load", "parse_config": "inputs.config:parse",
    "Recording": "inputs.recording",
    "Condition": "model.design", "Design": "model.design", "design": "model.design",
    "EngineSpec": "observer.spec", "ObserverResult": "observer.spec", "ObserverState": "observer.spec",
    "StepOutput": "observer.spec", "Truth": "observer.spec",
    "Observer": "observer.observer",
    "AdaptidError": "errors", "ConfigError": "errors", "DataError": "errors", "DesignError": "errors", "DivergenceError": "errors",
    "FitResult": "identify.result",
    "fit": "identify.api", "fit_many": "identify.pipeline", "fit_segments": "identify.pipeline", "fit_fleet": "apps.fleet",
    "save_fit": "apps.fitfiles", "figures": "apps.fitfiles",
    "make_observer": "identify.configure", "OnlineStates": "identify.online", "choose_observer": "identify.startup:choose",
    "ChangeAlarm": "identify.alarms", "Alarm": "identify.alarms",
    "choose_tracker": "identify.trackers", "RLSTracker": "identify.trackers", "UKFTracker": "identify.trackers",
    "Validation": "identify.validation", "validate": "identify.validation",
    "from_table": "inputs.readers", "read_csv": "inputs.readers", "read_recording": "inputs.readers", "split": "inputs.readers",
    "gain_matrix": "model.gains", "gram_matrix": "model.gains",
    "ModelStructure": "model.structure",
    "PrefilterSpec": "observer.prefilter",
    "SimulationResult": "simulation.truth", "simulate": "simulation.truth",
}


def __getattr__(name: str):
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module 'adaptid' has no attribute {name!r}")
    import importlib

    module, _, attr = where.partition(":")
    value = getattr(importlib.import_module(f".{module}", __name__), attr or name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))


__all__ = [
    "AdaptidError", "Condition", "Config", "ConfigError", "DataError", "Design", "DesignError", "DivergenceError",
    "Alarm", "ChangeAlarm", "EngineSpec", "FitResult", "ModelStructure", "Observer", "ObserverResult", "OnlineStates", "ObserverState", "PrefilterSpec",
    "Recording", "RLSTracker", "Run", "SimulationResult", "StepOutput", "Truth", "UKFTracker", "choose_observer", "choose_tracker", "design", "fit", "fit_many", "fit_segments",
    "figures", "fit_fleet", "from_table", "gain_matrix", "gram_matrix", "load_config", "make_observer", "parse_config", "read_csv", "read_recording",
    "run_many", "save_fit", "simulate", "split", "validate", "Validation",
]
