"""adaptid: adaptive parameter identification and state estimation.

Plant (Eq. 1 / Eq. 14 of Mallikarjunan & Madyastha):

    x' = A x + B u + w,      y = C x (+ v),    C = [I_p 0],

with unknown entries in A and B. Adaptive observer (Eq. 17; Eq. 2 for p = n):

    x^' = A_H x^ + (A^_0 - L) y^_f + B^ u - u2,        A_H = A_bar + L C Hurwitz,
    theta' = Proj_K(theta, g),   g = P e phi^T at the unknown entries,
    e = s - C x^ (measurement minus estimate),  phi = [s; u],

with P from P A_H + A_H^T P = -Q (Eq. 3 / Eq. 18). See docs/theory.md.
"""

__version__ = "0.1.0"

from .batch import Run, run_many
from .config import Config, load as load_config, parse as parse_config
from .data import Recording
from .design import Condition, Design, design
from .engine import EngineSpec, Observer, ObserverResult, ObserverState, StepOutput, Truth
from .errors import AdaptidError, ConfigError, DataError, DesignError, DivergenceError
from .fit import FitResult, fit, fit_many, fit_segments, make_observer
from .readers import from_table, read_csv, read_recording, split
from .gains import gain_matrix, gram_matrix
from .model import ModelStructure
from .prefilter import PrefilterSpec
from .simulate import SimulationResult, simulate

__all__ = [
    "AdaptidError", "Condition", "Config", "ConfigError", "DataError", "Design", "DesignError", "DivergenceError",
    "EngineSpec", "FitResult", "ModelStructure", "Observer", "ObserverResult", "ObserverState", "PrefilterSpec",
    "Recording", "Run", "SimulationResult", "StepOutput", "Truth", "design", "fit", "fit_many", "fit_segments",
    "from_table", "gain_matrix", "gram_matrix", "load_config", "make_observer", "parse_config", "read_csv", "read_recording",
    "run_many", "simulate", "split",
]
