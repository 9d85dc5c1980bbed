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

from .observer.batch import Run, run_many
from .inputs.config import Config, load as load_config, parse as parse_config
from .inputs.recording import Recording
from .model.design import Condition, Design, design
from .observer.spec import EngineSpec, ObserverResult, ObserverState, StepOutput, Truth
from .observer.observer import Observer
from .errors import AdaptidError, ConfigError, DataError, DesignError, DivergenceError
from .identify.result import FitResult
from .identify.pipeline import fit, fit_many, fit_segments
from .identify.configure import make_observer
from .identify.validation import Validation, validate
from .inputs.readers import from_table, read_csv, read_recording, split
from .model.gains import gain_matrix, gram_matrix
from .model.structure import ModelStructure
from .observer.prefilter import PrefilterSpec
from .simulation.truth import SimulationResult, simulate

__all__ = [
    "AdaptidError", "Condition", "Config", "ConfigError", "DataError", "Design", "DesignError", "DivergenceError",
    "EngineSpec", "FitResult", "ModelStructure", "Observer", "ObserverResult", "ObserverState", "PrefilterSpec",
    "Recording", "Run", "SimulationResult", "StepOutput", "Truth", "design", "fit", "fit_many", "fit_segments",
    "from_table", "gain_matrix", "gram_matrix", "load_config", "make_observer", "parse_config", "read_csv", "read_recording",
    "run_many", "simulate", "split", "validate", "Validation",
]
