"""Configuration files (TOML): parsing and validation.

Every table and key is listed here; an unknown key is an error, never
ignored. Errors name the file and the key. The README documents the keys;
``examples/`` holds the paper's two examples.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..limits import read_limited
from ..errors import AdaptidError, ConfigError, brief
from ..model.structure import ModelStructure
from ..observer.prefilter import CUTOFF_HZ_RANGE, PrefilterSpec
from ..simulation.signals import make_components

MAX_VALUE = 1e150  # configuration numbers beyond this overflow in the observer's products
MIN_VALUE = 1.0 / MAX_VALUE  # non-zero numbers below this overflow when inverted (Q, P, a gain)

_SCHEMA: dict[str, set[str]] = {
    "": {"model", "observer", "prefilter", "averaging", "passes", "refine", "data", "truth", "simulation", "ls", "rls", "ukf"},
    "model": {"n", "m", "p", "A", "B", "unknown_A", "unknown_B", "sigma_A", "bias"},
    "observer": {
        "A_H", "L1", "Q", "gamma_A", "gamma_B", "robust", "noise_free", "integrator", "input_hold", "coupling",
        "regressor_gain", "adaptation_signal", "x0_hat", "projection", "memory_s",
    },
    "observer.projection": {"enabled", "theta_max", "epsilon"},
    "prefilter": {"method", "cutoff_hz", "order", "window", "inputs", "trim"},
    "averaging": {"fraction", "seconds"},
    "passes": {"count", "tolerance", "gain_factor", "select"},
    "refine": {"output_error", "hold", "iterations", "seconds"},
    "ls": {"window", "order"},
    "rls": {"forgetting", "filter_hz", "damping"},
    "ukf": {"measurement_noise", "parameter_noise", "state_noise", "alpha", "beta", "kappa"},
    "data": {"time", "inputs", "outputs", "scale", "variable", "segments", "validation", "detrend", "missing", "delimiter"},
    "truth": {"A", "B"},
    "simulation": {"duration", "rate_hz", "x0", "process_noise", "measurement_noise", "seed", "input"},
}


@dataclass(frozen=True, eq=False)
class ObserverConfig:
    """The [observer] table. Matrices stay as given (numbers or nested lists)
    until the design checks them against the model. None (or "auto") marks a
    choice left to adaptid (auto.py)."""

    Q: Any = None
    A_H: Any = None
    L1: Any = None
    gamma_A: Any = "auto"
    gamma_B: Any = "auto"
    robust: bool = False
    noise_free: bool = False
    integrator: str = "rk4"
    input_hold: str = "linear"
    coupling: bool = False
    regressor_gain: Any = None  # None: "whiten" with automatic gains, else "none"
    adaptation_signal: str | None = None
    x0_hat: np.ndarray | None = None
    projection: tuple[float, float] | str | None = None  # (theta_max, epsilon), or "auto" (p < n)
    memory_s: float | None = None  # the estimates' tracking time constant that sets the automatic gammas (auto.py)


@dataclass(frozen=True)
class AveragingSpec:
    """Trailing window of the time-averaged estimates: a fraction of the
    record (default: the second half) or a number of seconds."""

    fraction: float | None = 0.5
    seconds: float | None = None

    def mask(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        span = self.seconds if self.seconds is not None else float(self.fraction) * (t[-1] - t[0])
        return t >= t[-1] - span - 1e-12 * max(1.0, abs(t[-1]))


@dataclass(frozen=True)
class PassesSpec:
    """Passes over the record (fit.py). Pass 1 runs from the configured initial
    values; every later pass starts from the averaged estimates of the one
    before, pass k >= 3 with the adaptation gain K times ``gain_factor``^(k-2).
    At most ``count`` passes; they stop early when the averaged estimates change
    by less than ``tolerance`` (relative). ``select``: "output-error" returns
    the pass whose averaged model, simulated over the record, fits the
    filtered measurements best (validate.py); "last" returns the last pass."""

    count: int = 4
    tolerance: float = 1e-3
    gain_factor: float = 0.25
    select: str = "output-error"


@dataclass(frozen=True)
class RefineSpec:
    """The output-error refinement after the passes (refine.py). ``output_error``:
    run it; ``hold``: u between samples in its simulations, "auto" (from the record,
    validate.choose_hold: held for piecewise-constant inputs, cubic for a smooth
    input on a uniform grid, else linear), "linear", "cubic" or "zoh"; ``iterations``: the search stops after iterations x (q + 1)
    simulations of the record (q unknowns; an exact Jacobian counts as one simulation, forward
    differences as q + 1);
    ``seconds``: its time budget (skipped when one Jacobian would take longer,
    else stopped there with the best model found)."""

    output_error: bool = True
    hold: str = "auto"
    iterations: int = 20
    seconds: float = 60.0


Column = str | int  # a column name, or its 0-based index


@dataclass(frozen=True)
class DataSpec:
    """Where the samples are in a recording (readers.py): outputs are the p measured states in order.

    Columns are names or 0-based indices; ``scale`` multiplies a column by a factor (keys as the
    columns are written, indices as strings); ``variable`` is the matrix of a .mat file whose
    columns the indices select; ``segments`` are [start, end) time ranges fitted one after the
    other with the estimates carried; ``validation`` a [start, end) range held out of the fit
    and used to validate it; ``detrend`` "none", "mean" or "linear" (per segment)."""

    time: Column
    inputs: tuple[Column, ...]
    outputs: tuple[Column, ...]
    scale: tuple[tuple[str, float], ...] = ()
    variable: str | None = None
    segments: tuple[tuple[float, float], ...] = ()
    validation: tuple[float, float] | None = None
    detrend: str = "none"
    missing: str = "error"  # or "drop": rows with an empty, NaN or null cell are left out
    delimiter: str = "auto"  # of a CSV file: ",", ";", "\t" or "|"; "auto": the one that finds the columns in the header
    file_segments: tuple[tuple[str, tuple[tuple[float, float], ...]], ...] = ()  # data.segments as a table:
    # per data file (its path as given, or its name) its own ranges; a file not named is fitted whole

    def factor(self, col: Column) -> float:
        return dict(self.scale).get(str(col), 1.0)

    def file_key(self, path: str) -> str | None:
        """The key of data.segments (a table) that names the file ``path``, or None."""
        from pathlib import Path

        for key, _ in self.file_segments:
            if key == str(path) or key == Path(path).name or Path(key) == Path(path):
                return key
        return None

    def segments_of(self, path: str | None) -> tuple[tuple[float, float], ...]:
        """The [start, end) ranges of the file ``path``: data.segments, or its entry when that is a table."""
        if not self.file_segments:
            return self.segments
        key = None if path is None else self.file_key(path)
        return dict(self.file_segments).get(key, ()) if key is not None else ()


@dataclass(frozen=True, eq=False)
class SimulationSpec:
    duration: float
    rate_hz: float
    x0: np.ndarray
    process_noise: Any = 0.0
    measurement_noise: Any = 0.0
    seed: int = 0
    inputs: tuple[dict, ...] = ()

    @property
    def times(self) -> np.ndarray:
        N = int(round(self.duration * self.rate_hz))
        return np.arange(N + 1) / self.rate_hz


@dataclass(frozen=True, eq=False)
class Config:
    """A parsed configuration file.

    Attributes
    ----------
    model
        the [model] table: sizes, known entries and unknown-entry masks (ModelStructure)
    observer
        the [observer] table: gains and options of the observer
    sigma_A
        Assumption 2.2 bound
    prefilter
        the [prefilter] table (PrefilterSpec)
    averaging
        the [averaging] table: the trailing window of the averaged estimates
    data
        the [data] table: the columns of a recording (None without one)
    truth_A
        (n, n) the true A of [truth], when known
    truth_B
        (n, m) the true B of [truth], when known
    simulation
        the [simulation] table, when given
    passes
        the [passes] table: repeated passes over the record and the one returned
    refine
        the [refine] table: the output-error refinement
    method_options
        [ls], [rls], [ukf] tables as given
    source
        the file it was read from
    """

    model: ModelStructure
    observer: ObserverConfig
    sigma_A: float | None = None
    prefilter: PrefilterSpec = field(default_factory=PrefilterSpec)
    averaging: AveragingSpec = field(default_factory=AveragingSpec)
    data: DataSpec | None = None
    truth_A: np.ndarray | None = None
    truth_B: np.ndarray | None = None
    simulation: SimulationSpec | None = None
    passes: "PassesSpec" = field(default_factory=lambda: PassesSpec())
    refine: RefineSpec = field(default_factory=RefineSpec)
    method_options: dict = field(default_factory=dict)
    source: str = "<config>"

    @property
    def has_truth(self) -> bool:
        """True when [truth] gives the true A and B."""
        return self.truth_A is not None

    def state_labels(self, names: tuple[str, ...] | None = None, units: tuple[str, ...] | None = None) -> list[str]:
        """One label per state: the measured ones as output_labels, then "x{i} (not measured)"."""
        return self.output_labels(names, units) + [f"x{i + 1} (not measured)" for i in range(self.model.p, self.model.n)]

    def output_labels(self, names: tuple[str, ...] | None = None, units: tuple[str, ...] | None = None) -> list[str]:
        """The measured outputs as the file names them (``names``: the recording's time, input
        and output column names) or as [data] does ("y1".. without [data]), with the file's unit
        when it has a units row (``units``, in the same order: "pos [m]"); a column read through
        a scale factor names the unit it converts to when it is degrees <-> radians ("alpha_deg
        [rad]") and is marked otherwise ("pos x 0.001"), as its values are no longer in the file's unit."""
        if self.data is None:
            return [f"y{i + 1}" for i in range(self.model.p)]
        return self._labels(self.data.outputs, 1 + len(self.data.inputs), names, units)

    def input_labels(self, names: tuple[str, ...] | None = None, units: tuple[str, ...] | None = None) -> list[str]:
        """The measured inputs labelled as output_labels labels the outputs ("u1".. without [data])."""
        if self.data is None:
            return [f"u{i + 1}" for i in range(self.model.m - int(self.model.bias))]
        return self._labels(self.data.inputs, 1, names, units)

    def _labels(self, columns, first: int, names, units) -> list[str]:
        file_names = list(names[first:]) if names is not None else None
        file_units = list(units[first:]) if units is not None else None
        out = []
        for k, c in enumerate(columns):
            label = c if isinstance(c, str) else (file_names[k] if file_names else f"column #{c}")
            unit = file_units[k] if file_units else ""
            f = self.data.factor(c)
            to = next((u for v, u in ((np.pi / 180, "rad"), (180 / np.pi, "deg")) if abs(f / v - 1) < 1e-4), None)
            if f != 1.0 and to is not None:
                out.append(f"{label} [{to}]")
            else:
                out.append(label + (f" [{unit}]" if unit else "") + (f" x {f:.6g}" if f != 1.0 else ""))
        return out

    def with_truth(self, system) -> "Config":
        """This configuration with the truth taken from a python-control ``StateSpace``
        (or anything with ``A`` and ``B``); a B without the bias column of a biased
        model gets a zero one."""
        from dataclasses import replace

        if not (hasattr(system, "A") and hasattr(system, "B")):
            raise ConfigError(f"the truth must be a state-space system with A and B (a control.StateSpace), got {type(system).__name__}")
        dt = getattr(system, "dt", 0)
        if dt not in (0, None) and dt is not False:
            raise ConfigError(f"the truth system is discrete-time (dt = {dt}); give the continuous-time one (dt = 0), e.g. control.d2c")
        A = np.asarray(system.A, dtype=float)
        B = np.asarray(system.B, dtype=float)
        n, m = self.model.n, self.model.m
        if self.model.bias and B.shape == (n, m - 1):
            B = np.hstack([B, np.zeros((n, 1))])
        if A.shape != (n, n) or B.shape != (n, m):
            raise ConfigError(f"the truth system is {A.shape[0]}x{B.shape[1] if B.ndim == 2 else 0} (states x inputs); the model has n = {n}, m = {m}")
        C = getattr(system, "C", None)
        if C is not None and np.asarray(C).size:
            C = np.asarray(C, dtype=float)
            p = self.model.p
            if C.shape != (p, n) or not np.allclose(C, np.eye(p, n)):
                raise ConfigError(f"the truth system's C must be [I_p 0] ({p}x{n}): adaptid's states are the measured outputs first")
            D = np.asarray(getattr(system, "D", np.zeros((p, m - self.model.bias))), dtype=float)
            if D.size and np.any(D != 0):
                raise ConfigError("the truth system's D must be 0 (the measured states do not see u directly)")
        return replace(self, truth_A=A, truth_B=B)


# ---------------------------------------------------------------------------


class _Table:
    """A TOML table with typed getters that name the key in their errors."""

    def __init__(self, data: dict, path: str) -> None:
        self.data = data
        self.path = path
        unknown = set(data) - _SCHEMA[path]
        if unknown:
            key = sorted(unknown)[0]
            where = f"[{path}]" if path else "the top level"
            allowed = ", ".join(sorted(_SCHEMA[path]))
            raise ConfigError(f"unknown key {brief(self._key(key))} in {where} (allowed: {allowed})")

    def _key(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = None) -> Any:
        return self.data.get(key, default)

    def table(self, key: str, required: bool = False) -> "_Table | None":
        if key not in self.data:
            if required:
                raise ConfigError(f"missing table [{self._key(key)}]")
            return None
        v = self.data[key]
        if not isinstance(v, dict):
            raise ConfigError(f"{self._key(key)} must be a table")
        return _Table(v, self._key(key))

    def integer(self, key: str, default: int | None = None, minimum: int | None = None, maximum: int | None = None) -> int:
        if key not in self.data:
            if default is None:
                raise ConfigError(f"missing key {self._key(key)}")
            return default
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"{self._key(key)} must be an integer, got {brief(v)}")
        if minimum is not None and v < minimum:
            raise ConfigError(f"{self._key(key)} must be >= {minimum}, got {v}")
        if maximum is not None and v > maximum:
            raise ConfigError(f"{self._key(key)} must be <= {maximum}, got {v}")
        return v

    def number(self, key: str, default: float | None = None, positive: bool = False, nonneg: bool = False) -> float | None:
        if key not in self.data:
            return default
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(f"{self._key(key)} must be a number, got {brief(v)}")
        v = float(v)
        if not np.isfinite(v):
            raise ConfigError(f"{self._key(key)} must be finite, got {v}")
        if abs(v) > MAX_VALUE:
            raise ConfigError(f"{self._key(key)} = {v:g} is beyond {MAX_VALUE:.0e}, where the observer overflows")
        if 0 < abs(v) < MIN_VALUE:
            raise ConfigError(f"{self._key(key)} = {v:g} is below {MIN_VALUE:.0e} in magnitude (give 0 or a larger value): its reciprocal overflows")
        if positive and v <= 0:
            raise ConfigError(f"{self._key(key)} must be > 0, got {v:g}")
        if nonneg and v < 0:
            raise ConfigError(f"{self._key(key)} must be >= 0, got {v:g}")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        if key not in self.data:
            return default
        v = self.data[key]
        if not isinstance(v, bool):
            raise ConfigError(f"{self._key(key)} must be true or false, got {brief(v)}")
        return v

    def string(self, key: str, default: str | None, choices: tuple[str, ...] | None = None) -> str | None:
        if key not in self.data:
            return default
        v = self.data[key]
        if not isinstance(v, str):
            raise ConfigError(f"{self._key(key)} must be a string, got {brief(v)}")
        if choices is not None and v not in choices:
            raise ConfigError(f"{self._key(key)} must be one of {', '.join(repr(c) for c in choices)}; got {brief(v)}")
        return v

    def numeric(self, key: str, default: Any = None) -> Any:
        """A number, a list of numbers or a matrix (nested lists of equal length) of finite numbers."""
        if key not in self.data:
            return default
        v = self.data[key]
        if not _is_numeric(v):
            raise ConfigError(f"{self._key(key)} must be a number or a (nested) list of numbers, got {brief(v)}")
        try:
            arr = np.array(v, dtype=float)
        except ValueError:
            raise ConfigError(f"{self._key(key)} must be a number, a list or a matrix with rows of equal length") from None
        if not np.all(np.isfinite(arr)):
            raise ConfigError(f"{self._key(key)} contains a value that is not finite")
        if np.any(np.abs(arr) > MAX_VALUE):
            raise ConfigError(f"{self._key(key)} contains a value beyond {MAX_VALUE:.0e}, where the observer overflows")
        tiny = arr[(arr != 0) & (np.abs(arr) < MIN_VALUE)]
        if tiny.size:
            raise ConfigError(f"{self._key(key)} contains {tiny.flat[0]:g}, below {MIN_VALUE:.0e} in magnitude (give 0 or a larger value): its reciprocal overflows")
        return v

    def columns(self, key: str) -> tuple[Column, ...]:
        if key not in self.data:
            raise ConfigError(f"missing key {self._key(key)}")
        v = self.data[key]
        if isinstance(v, (str, int)) and not isinstance(v, bool):
            v = [v]
        ok = lambda c: (isinstance(c, str) and c) or (isinstance(c, int) and not isinstance(c, bool) and c >= 0)  # noqa: E731
        if not isinstance(v, list) or not v or not all(ok(c) for c in v):
            raise ConfigError(f"{self._key(key)} must be a column (a name, or a 0-based index) or a non-empty list of columns")
        return tuple(v)

    def range(self, key: str, value: Any) -> tuple[float, float]:
        pair = isinstance(value, list) and len(value) == 2 and all(_is_numeric(x) and not isinstance(x, list) for x in value)
        if not (pair and all(np.isfinite(value))):
            raise ConfigError(f"{self._key(key)} must be a [start, end] pair of times, got {brief(value)}")
        a, b = float(value[0]), float(value[1])
        if not b > a:
            raise ConfigError(f"{self._key(key)}: the end {b:.12g} must be after the start {a:.12g}")
        return a, b

    def names(self, key: str) -> tuple[str, ...]:
        if key not in self.data:
            raise ConfigError(f"missing key {self._key(key)}")
        v = self.data[key]
        if isinstance(v, str):
            v = [v]
        if not isinstance(v, list) or not v or not all(isinstance(s, str) and s for s in v):
            raise ConfigError(f"{self._key(key)} must be a column name or a non-empty list of column names")
        return tuple(v)


def cut(name: str, limit: int = 60) -> str:
    """A name (a key, a column) cut to at most ``limit`` characters for a message, "…" marking the cut."""
    return name if len(name) <= limit else name[: limit - 1] + "…"


def _is_numeric(v: Any) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, (int, float)):
        return True
    if isinstance(v, list) and v:
        return all(_is_numeric(x) for x in v)
    return False


def _prefix(path: str, err: AdaptidError) -> ConfigError:
    return ConfigError(f"{path}: {err}")


def load(path: str | Path, overrides: dict[str, Any] | None = None) -> Config:
    """Read and validate a configuration file. ``overrides``: dotted keys and values that take
    the place of the file's (``{"observer.gamma_A": 10.0}``; a gain sweep), validated as if
    they were written in the file."""
    p = Path(path)
    name = str(path)
    if p.is_dir():
        raise ConfigError(f"{name}: is a directory, not a configuration file")
    try:
        raw = read_limited(p, "configuration", ConfigError)
    except FileNotFoundError:
        raise ConfigError(f"{name}: no such file") from None
    except OSError as e:
        raise ConfigError(f"{name}: cannot read ({e.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise ConfigError(f"{name}: not UTF-8 text (byte {e.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{name}: invalid TOML: {e}") from None
    for key, value in (overrides or {}).items():
        *tables, last = key.split(".")
        where = data
        for k, t in enumerate(tables):
            where = where.setdefault(t, {})
            if not isinstance(where, dict):
                raise ConfigError(f"{name}: {'.'.join(tables[: k + 1])} is not a table, so {key} cannot be set")
        where[last] = value
    if overrides:
        name += " with " + ", ".join(f"{k} = {v!r}" for k, v in overrides.items())
    try:
        return parse(data, source=name)
    except AdaptidError as e:
        raise _prefix(name, e) from None


def parse(data: dict, source: str = "<config>") -> Config:
    """Validate a configuration already read into a dict.

    The tables are checked in this order (so that of several errors, the first
    one in this order is raised): [model], [observer], [prefilter], [passes],
    [refine], [ls]/[rls]/[ukf], [averaging], [data], [truth], [simulation]."""
    top = _Table(data, "")
    model, sigma_A = _model(top.table("model", required=True))
    n, m = model.n, model.m - int(model.bias)  # m: the measured inputs, without a bias column
    observer = _observer(top.table("observer") or _Table({}, "observer"), model, sigma_A)
    prefilter = _prefilter_for(observer, _prefilter(top.table("prefilter")))
    passes = _passes(top.table("passes"))
    refine = _refine(top.table("refine"))
    method_options = {}
    for key in ("ls", "rls", "ukf"):
        tb = top.table(key)
        if tb is not None:
            method_options[key] = _method_options(tb, model)
    averaging = _averaging(top.table("averaging"))
    data_spec = _data(top.table("data"), m, model.p)
    truth_A, truth_B = _truth(top.table("truth"), model, m)
    simulation = _simulation(top.table("simulation"), n, m, truth_A is not None)
    return Config(
        model=model,
        observer=observer,
        sigma_A=sigma_A,
        prefilter=prefilter,
        averaging=averaging,
        data=data_spec,
        truth_A=truth_A,
        truth_B=truth_B,
        simulation=simulation,
        passes=passes,
        refine=refine,
        method_options=method_options,
        source=source,
    )


def _model(mt: _Table) -> tuple[ModelStructure, float | None]:
    """The [model] table: the structure, and the bound sigma_A of Assumption 2.2 (or None)."""
    missing = [k for k in ("n", "m", "A", "B") if not mt.has(k)]
    if missing:  # every one at once
        what = {"n": "states", "m": "inputs", "A": "known values and initial values of the unknown entries", "B": "the same for B"}
        raise ConfigError(f"missing key{'s' if len(missing) > 1 else ''} " + ", ".join(f"model.{k} ({what[k]})" for k in missing))
    n = mt.integer("n", minimum=1)
    m = mt.integer("m", minimum=1)
    p = mt.integer("p", default=n, minimum=1)
    A = mt.numeric("A")
    B = mt.numeric("B")
    uA = mt.raw("unknown_A", "all")
    uB = mt.raw("unknown_B", "all")
    if mt.boolean("bias", False):  # B gains a column for the constant input 1 (flight-test trim terms)
        model = ModelStructure.biased(n, m, p, A, B, uA, uB)
    else:
        model = ModelStructure(n, m, p, A, B, uA, uB)
    return model, mt.number("sigma_A", nonneg=True)


def _observer(ot: _Table, model: ModelStructure, sigma_A: float | None) -> ObserverConfig:
    """The [observer] table, checked against the model (p = n: Section II; p < n: Section III)."""
    _check_gammas(ot)
    if model.full_state and ot.has("L1"):
        raise ConfigError("observer.L1 is for p < n; with p = n give observer.A_H (Eq. 2)")
    if not model.full_state and ot.has("A_H"):
        raise ConfigError("observer.A_H is for p = n; with p < n give observer.L1 (Fact 3.12)")
    rg = _regressor_gain(ot)
    x0 = _x0_hat(ot, model.n)
    robust, noise_free = _robustness(ot, model, sigma_A)
    proj = _projection(ot.table("projection"), model)
    observer = ObserverConfig(
        Q=ot.numeric("Q"),
        A_H=ot.numeric("A_H"),
        L1=ot.numeric("L1"),
        gamma_A=ot.raw("gamma_A", "auto") if isinstance(ot.raw("gamma_A", "auto"), str) else ot.numeric("gamma_A"),
        gamma_B=ot.raw("gamma_B", "auto") if isinstance(ot.raw("gamma_B", "auto"), str) else ot.numeric("gamma_B"),
        robust=robust,
        noise_free=noise_free,
        integrator=ot.string("integrator", "rk4", ("rk4", "euler")),
        input_hold=ot.string("input_hold", "linear", ("linear", "zoh")),
        coupling=ot.boolean("coupling", False),
        regressor_gain=rg,
        adaptation_signal=ot.string("adaptation_signal", None, ("filtered", "measured")),
        x0_hat=x0,
        projection=proj,
        memory_s=_memory(ot),
    )
    if observer.coupling and model.full_state:
        raise ConfigError("observer.coupling applies only when p < n (Section III)")
    return observer


def _check_gammas(ot: _Table) -> None:
    """observer.gamma_A and observer.gamma_B: "auto", or positive gains."""
    for key in ("gamma_A", "gamma_B"):
        g = ot.raw(key, "auto")
        if isinstance(g, str):
            if g != "auto":
                raise ConfigError(f'observer.{key} must be a positive number, a list, a matrix or "auto"; got {brief(g)}')
            continue
        g = ot.numeric(key)
        if np.ndim(g) == 0 and g <= 0:
            raise ConfigError(f"observer.{key} must be > 0, got {g}")


def _memory(ot: _Table) -> float | None:
    """observer.memory_s: a positive time in seconds, which sets the gammas left to adaptid."""
    if not ot.has("memory_s"):
        return None
    tau = ot.number("memory_s")
    if not (np.isfinite(tau) and tau > 0):
        raise ConfigError(f"observer.memory_s must be a positive number of seconds, got {tau}")
    if not any(isinstance(ot.raw(k, "auto"), str) for k in ("gamma_A", "gamma_B")):
        raise ConfigError("observer.memory_s sets gamma_A and gamma_B, and both are given: give memory_s or the gammas")
    return float(tau)


def _regressor_gain(ot: _Table) -> Any:
    """observer.regressor_gain: None, "none", "whiten" or a matrix."""
    rg = ot.raw("regressor_gain", None)
    if isinstance(rg, str):
        if rg not in ("none", "whiten"):
            raise ConfigError(f'observer.regressor_gain must be "none", "whiten" or a matrix; got {brief(rg)}')
    elif rg is not None:
        rg = ot.numeric("regressor_gain")
    return rg


def _x0_hat(ot: _Table, n: int) -> np.ndarray | None:
    """observer.x0_hat: None or n numbers."""
    x0 = ot.numeric("x0_hat")
    if x0 is not None:
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (n,):
            raise ConfigError(f"observer.x0_hat must be a list of n = {n} numbers")
    return x0


def _robustness(ot: _Table, model: ModelStructure, sigma_A: float | None) -> tuple[bool, bool]:
    """observer.robust and observer.noise_free (Sec. II-G), as (robust, noise_free)."""
    robust = ot.boolean("robust", False)
    noise_free = ot.boolean("noise_free", False)
    if noise_free and ot.has("robust") and robust:
        raise ConfigError("observer.noise_free = true means u2 = 0 (Sec. II-G); it conflicts with observer.robust = true")
    if noise_free:
        robust = False
    if robust and model.full_state and sigma_A is None:
        raise ConfigError("observer.robust = true with p = n needs model.sigma_A, the bound ||A|| <= sigma_A (Assumption 2.2)")
    return robust, noise_free


def _projection(pt: _Table | None, model: ModelStructure) -> tuple[float, float] | str | None:
    """The [observer.projection] sub-table (Definition 3.9): (theta_max, epsilon), "auto" or None."""
    if pt is not None and pt.boolean("enabled", True):
        th = pt.number("theta_max", positive=True)
        ep = pt.number("epsilon", 1.0, positive=True)
        if th is None:
            raise ConfigError("missing key observer.projection.theta_max (Definition 3.9)")
        return (th, ep)
    if pt is None and not model.full_state:
        return "auto"  # Definition 3.9 with a generous set chosen from the data (auto.py)
    return None


def _prefilter(ft: _Table | None) -> PrefilterSpec:
    """The [prefilter] table (absent: "auto")."""
    if ft is None:
        return PrefilterSpec("auto")
    method = ft.string("method", "auto")
    applies = {
        "auto": {"inputs", "trim"},
        "none": set(),
        "butterworth": {"cutoff_hz", "order", "inputs", "trim"},
        "causal-butterworth": {"cutoff_hz", "order", "inputs"},
        "savgol": {"window", "order", "inputs", "trim"},
    }.get(method)
    if applies is not None:
        extra = sorted(set(ft.data) - applies - {"method"})
        if extra:
            raise ConfigError(f"prefilter.{extra[0]} does not apply to method {method!r}")
    return PrefilterSpec(
        method=method,
        cutoff_hz=ft.number("cutoff_hz"),
        order=ft.integer("order", default=(4 if method != "savgol" else 3), minimum=0),
        window=ft.integer("window", default=0) or None,
        inputs=ft.boolean("inputs", True),
        trim=ft.number("trim", nonneg=True),
    )


def _prefilter_for(observer: ObserverConfig, prefilter: PrefilterSpec) -> PrefilterSpec:
    """The prefilter checked against the observer's input hold and noise_free (Sec. II-G)."""
    if observer.input_hold == "zoh" and prefilter.method not in ("none", "auto") and prefilter.inputs:
        raise ConfigError(
            'observer.input_hold = "zoh" holds the raw input between samples, but prefilter.inputs = true makes it '
            'continuous: use input_hold = "linear", or prefilter.inputs = false'
        )
    if observer.noise_free and prefilter.method not in ("none", "auto"):
        raise ConfigError("observer.noise_free = true uses the measurement as x^_f (Sec. II-G); set prefilter.method = \"none\"")
    if observer.noise_free:
        return PrefilterSpec("none")
    return prefilter


def _passes(pst: _Table | None) -> PassesSpec:
    """The [passes] table."""
    if pst is None:
        return PassesSpec()
    gf = pst.number("gain_factor", 0.25, positive=True)
    if gf > 1.0:
        raise ConfigError(f"passes.gain_factor must be in (0, 1], got {gf:g}")
    return PassesSpec(
        count=pst.integer("count", default=4, minimum=1),
        tolerance=pst.number("tolerance", 1e-3, positive=True),
        gain_factor=gf,
        select=pst.string("select", "output-error", ("output-error", "last")),
    )


def _refine(rt: _Table | None) -> RefineSpec:
    """The [refine] table."""
    if rt is None:
        return RefineSpec()
    return RefineSpec(
        output_error=rt.boolean("output_error", True),
        hold=rt.string("hold", "auto", ("auto", "linear", "cubic", "zoh")),
        iterations=rt.integer("iterations", default=20, minimum=1, maximum=1000),
        seconds=rt.number("seconds", 60.0, positive=True),
    )


def _method_options(tb: _Table, model: ModelStructure) -> dict:
    """One [ls], [rls] or [ukf] table: every option checked against its range
    (METHOD_OPTION_RANGES), integers kept as integers, the rest as floats."""
    return check_method_options(tb.path, tb.data, ukf_dimension(model))


# The options of the baselines ([ls], [rls], [ukf]; identify/baselines.py LSOptions,
# RLSOptions, UKFOptions) and their valid ranges, closed unless "(": checked when the
# configuration is parsed, and again when an options object is made in Python.
#   ls.window             odd integer >= 3, > ls.order (and at most the record's length: at fit time)
#   ls.order              integer in [1, 10] (order 0 would make every derivative 0)
#   rls.forgetting        [0.9, 1]: a memory 1 / (1 - forgetting) of at least 10 samples
#   rls.filter_hz         [1e-9, 1e9] Hz (and at fit time at least 1 / the record's length)
#   rls.damping           [0.1, 10]: the state-variable filter neither rings nor becomes two lags
#   ukf.measurement_noise > 0 (a std, in the outputs' units; at most MAX_VALUE)
#   ukf.parameter_noise   [0, 1] (relative to the prior std, per sqrt(s))
#   ukf.state_noise       [0, 1] (relative to the signal std, per sqrt(s))
#   ukf.alpha             [1e-4, 1] (the sigma-point spread)
#   ukf.beta              [0, 10] (2 is optimal for Gaussian priors)
#   ukf.kappa             [min(0, 3 - L), 100], L = n + q the UKF's state dimension (3 - L: Julier's choice)
METHOD_OPTION_RANGES: dict[str, dict[str, tuple[float, float, str]]] = {
    "ls": {"window": (3, np.inf, "an odd integer >= 3"), "order": (1, 10, "[1, 10]")},
    "rls": {
        "forgetting": (0.9, 1.0, "[0.9, 1]"),
        "filter_hz": (CUTOFF_HZ_RANGE[0], CUTOFF_HZ_RANGE[1], "[1e-9, 1e9] Hz"),
        "damping": (0.1, 10.0, "[0.1, 10]"),
    },
    "ukf": {
        "measurement_noise": (0.0, MAX_VALUE, "> 0"),  # 0 excluded: the UKF needs R > 0
        "parameter_noise": (0.0, 1.0, "[0, 1]"),
        "state_noise": (0.0, 1.0, "[0, 1]"),
        "alpha": (1e-4, 1.0, "[1e-4, 1]"),
        "beta": (0.0, 10.0, "[0, 10]"),
        "kappa": (-np.inf, 100.0, "[min(0, 3 - L), 100]"),  # the lower bound depends on L
    },
}
_INTEGER_OPTIONS = {("ls", "window"), ("ls", "order")}
LS_DEFAULT_ORDER = 3  # LSOptions.order


def ukf_dimension(model: ModelStructure) -> int:
    """L = n + q: the dimension of the UKF's augmented state [x; theta]."""
    return int(model.n + model.q)


def check_method_options(method: str, options: dict, L: int | None = None) -> dict:
    """The options of one baseline (``method`` "ls", "rls" or "ukf") checked against
    METHOD_OPTION_RANGES, as a new dict; a value out of range raises a ConfigError such as
    "ukf.alpha must be in [1e-4, 1], got 1e-12". ``L`` (n + q), when known, bounds ukf.kappa
    from below; None values (left to the data) pass."""
    ranges = METHOD_OPTION_RANGES[method]
    out: dict = {}
    for k, v in options.items():
        key = f"{method}.{cut(str(k))}"
        if k not in ranges:
            raise ConfigError(f"unknown option {key} (allowed: {', '.join(sorted(ranges))})")
        if v is None:
            out[k] = None
            continue
        lo, hi, text = ranges[k]
        if (method, k) in _INTEGER_OPTIONS:
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
                raise ConfigError(f"{key} must be an integer, got {brief(v)}")
            v = int(v)
        else:
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ConfigError(f"{key} must be a number, got {brief(v)}")
            v = float(v)
            if not np.isfinite(v):
                raise ConfigError(f"{key} must be a finite number, got {v}")
        if method == "ukf" and k == "kappa" and L is not None:
            lo = min(0.0, 3.0 - L)
            text = f"[{lo:g}, 100] (min(0, 3 - L), L = n + q = {L})"
        if method == "ukf" and k == "measurement_noise":
            if not v > 0:
                raise ConfigError(f"{key} must be > 0 (the std of the measurement noise), got {v:g}")
            if v > hi:
                raise ConfigError(f"{key} = {v:g} is beyond {MAX_VALUE:.0e}, where the filter overflows")
        elif method == "ls" and k == "window":
            if v < 3 or v % 2 == 0:
                raise ConfigError(f"{key} must be an odd integer >= 3 (samples), got {v}")
        elif not lo <= v <= hi:
            raise ConfigError(f"{key} must be in {text}, got {v:g}")
        out[k] = v
    if method == "ls" and out.get("window") is not None:
        order = out.get("order", LS_DEFAULT_ORDER)
        if out["window"] <= order:
            raise ConfigError(f"ls.window must be more than ls.order ({order}), got {out['window']}")
    return out


def _averaging(at: _Table | None) -> AveragingSpec:
    """The [averaging] table: one of fraction and seconds."""
    if at is None:
        return AveragingSpec()
    fr = at.number("fraction", positive=True)
    sec = at.number("seconds", positive=True)
    if fr is not None and sec is not None:
        raise ConfigError("give only one of averaging.fraction and averaging.seconds")
    if fr is not None and fr > 1:
        raise ConfigError(f"averaging.fraction must be in (0, 1], got {fr:g}")
    return AveragingSpec(fraction=fr if sec is None else None, seconds=sec) if (fr or sec) else AveragingSpec()


DELIMITERS = (",", ";", "\t", "|")  # data.delimiter of a CSV file; "auto" tries them in this order


def _data(dt_: _Table | None, m: int, p: int) -> DataSpec | None:
    """The [data] table, checked against the model's m inputs and p outputs."""
    if dt_ is None:
        return None
    missing = [k for k in ("inputs", "outputs") if not dt_.has(k)]
    if len(missing) > 1:  # both at once
        raise ConfigError("missing keys data.inputs, data.outputs (the columns of the inputs and of the measured states)")
    tcol = dt_.raw("time", "t")
    if not ((isinstance(tcol, str) and tcol) or (isinstance(tcol, int) and not isinstance(tcol, bool) and tcol >= 0)):
        raise ConfigError(f"data.time must be one column (a name, or a 0-based index), got {brief(tcol)}")
    scale = _data_scale(dt_)
    segments, file_segments = _data_segments(dt_)
    val = dt_.raw("validation")
    variable = dt_.string("variable", None)
    data = DataSpec(
        time=tcol,
        inputs=dt_.columns("inputs"),
        outputs=dt_.columns("outputs"),
        scale=tuple((str(k), float(v)) for k, v in scale.items()),
        variable=variable,
        segments=segments,
        file_segments=file_segments,
        validation=None if val is None else dt_.range("validation", val),
        detrend=dt_.string("detrend", "none", ("none", "mean", "linear")),
        missing=dt_.string("missing", "error", ("error", "drop")),
        delimiter=dt_.string("delimiter", "auto", ("auto",) + DELIMITERS),
    )
    _check_data_columns(data, m, p)
    return data


def _data_scale(dt_: _Table) -> dict:
    """data.scale: a table of column = finite, non-zero factor."""
    scale = dt_.raw("scale", {})
    if not isinstance(scale, dict):
        raise ConfigError("data.scale must be a table of column = factor")
    for k, v in scale.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v == 0:
            raise ConfigError(f"data.scale.{cut(str(k))} must be a finite, non-zero number, got {brief(v)}")
    return scale


def _data_segments(dt_: _Table) -> tuple[tuple, tuple]:
    """data.segments: [start, end) time ranges, in order and not overlapping; or a table of
    file = such ranges, per data file. Returns (ranges, ()) or ((), per-file ranges)."""
    segs = dt_.raw("segments", [])
    if isinstance(segs, dict):
        if not segs:
            raise ConfigError("data.segments is an empty table: name a data file and its [start, end] time ranges")
        return (), tuple((str(k), _ranges(dt_, f"segments.{cut(str(k))}", v)) for k, v in segs.items())
    return _ranges(dt_, "segments", segs), ()


def _ranges(dt_: _Table, key: str, segs) -> tuple[tuple[float, float], ...]:
    if not isinstance(segs, list):
        raise ConfigError(f"data.{key} must be a list of [start, end] time ranges" + (" (or a table of file = such a list)" if key == "segments" else ""))
    segments = tuple(dt_.range(f"{key}[{i}]", s_) for i, s_ in enumerate(segs))
    for i in range(1, len(segments)):
        if segments[i][0] < segments[i - 1][1]:
            raise ConfigError(f"data.{key}[{i}] starts at {segments[i][0]:.12g}, before the segment before it ends ({segments[i - 1][1]:.12g})")
    return segments


def _check_data_columns(data: DataSpec, m: int, p: int) -> None:
    """The columns of [data]: m inputs, p outputs, each named once, scale only on them."""
    if len(data.inputs) != m:
        raise ConfigError(f"data.inputs names {len(data.inputs)} columns, but model.m = {m}")
    if len(data.outputs) != p:
        raise ConfigError(f"data.outputs names {len(data.outputs)} columns, but model.p = {p} (the measured states in order)")
    cols = (data.time,) + data.inputs + data.outputs
    dup = sorted({str(c) for c in cols if cols.count(c) > 1})
    if dup:
        raise ConfigError(f"data: column {brief(dup[0])} is named more than once")
    stray = sorted(set(dict(data.scale)) - {str(c) for c in cols})
    if stray:
        raise ConfigError(f"data.scale.{cut(stray[0])}: not one of the columns in data.time, data.inputs, data.outputs")


def _truth(tt: _Table | None, model: ModelStructure, m: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The [truth] table: (A, B), B with a zero bias column when the model has one and B has not."""
    truth_A = truth_B = None
    if tt is None:
        return truth_A, truth_B
    n = model.n
    for key, shape in (("A", (n, n)), ("B", (n, model.m))):
        if not tt.has(key):
            raise ConfigError(f"missing key truth.{key}")
        arr = np.asarray(tt.numeric(key), dtype=float)
        if key == "B" and model.bias and arr.shape == (n, m):
            arr = np.hstack([arr, np.zeros((n, 1))])  # a truth without its bias column: no bias
        if arr.shape != shape:
            raise ConfigError(f"truth.{key} must be {shape[0]}x{shape[1]}, got shape {'x'.join(map(str, arr.shape))}")
        if key == "A":
            truth_A = arr
        else:
            truth_B = arr
    return truth_A, truth_B


def _simulation(st: _Table | None, n: int, m: int, has_truth: bool) -> SimulationSpec | None:
    """The [simulation] table with its [[simulation.input]] array; it needs [truth]."""
    if st is None:
        return None
    dur = st.number("duration", positive=True)
    rate = st.number("rate_hz", positive=True)
    if dur is None or rate is None:
        raise ConfigError("[simulation] needs duration (s) and rate_hz")
    x0s = st.numeric("x0")
    if x0s is None:
        raise ConfigError("missing key simulation.x0")
    x0s = np.asarray(x0s, dtype=float)
    if x0s.shape != (n,):
        raise ConfigError(f"simulation.x0 must be a list of n = {n} numbers")
    inputs = _simulation_inputs(st, m, dur)
    if dur * rate > 5e7:
        raise ConfigError(f"simulation.duration * rate_hz = {dur * rate:.3g} samples is too many (at most 5e7)")
    simulation = SimulationSpec(
        duration=dur,
        rate_hz=rate,
        x0=x0s,
        process_noise=st.numeric("process_noise", 0.0),
        measurement_noise=st.numeric("measurement_noise", 0.0),
        seed=st.integer("seed", default=0, minimum=0) if st.has("seed") else 0,
        inputs=tuple(inputs),
    )
    if not has_truth:
        raise ConfigError("[simulation] needs [truth] A and B (the system to simulate)")
    return simulation


def _simulation_inputs(st: _Table, m: int, duration: float) -> list[dict]:
    """The [[simulation.input]] array: at least one table, every key checked now."""
    inputs = st.raw("input", [])
    if not isinstance(inputs, list) or not all(isinstance(c, dict) for c in inputs):
        raise ConfigError("simulation.input must be an array of tables [[simulation.input]]")
    if not inputs:
        raise ConfigError("[simulation] needs at least one [[simulation.input]]")
    make_components(inputs, m, 0.0, duration)  # checks every key of every input now
    return inputs
