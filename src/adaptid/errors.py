"""Exception types.

Every problem with user input (configuration, data, design) raises an
:class:`AdaptidError` subclass whose message is one line that names the
problem and where it is. The command-line tool prints that line and exits
with status 2; it never shows a traceback for these.
"""

from __future__ import annotations


class AdaptidError(ValueError):
    """Base class of all errors caused by user input."""


class ConfigError(AdaptidError):
    """A configuration file or configuration value is invalid."""


class DataError(AdaptidError):
    """A recording (CSV file or arrays) is invalid."""


class DesignError(AdaptidError):
    """The observer design violates a condition of the paper that it needs."""


class RunStopped(AdaptidError):
    """The observer stopped before the end of the record.

    ``index`` is the sample at which it stopped (0-based; the samples before it
    were processed), ``t`` its time. ``partial`` holds what was computed up to
    there (an ObserverResult from Observer.run, a FitResult from fit), marked
    incomplete, when there is something to keep.
    """

    def __init__(self, message: str, index: int, t: float, partial=None, what: str | None = None) -> None:
        super().__init__(message)
        self.index = index
        self.t = t
        self.partial = partial
        self.what = what  # for a divergence: the estimate that blew up, "name = value"
        self.arrays = None  # raw per-sample arrays of the core, up to index


class DivergenceError(RunStopped):
    """The estimates became non-finite, or grew beyond any sensible size, at a
    sample (gains too high for the sample time, or data that do not excite
    the parameters)."""


class FitInterrupted(RunStopped):
    """The run was interrupted (Ctrl-C)."""


BRIEF = 60  # characters of a value an error message shows at most


def brief(value, limit: int = BRIEF) -> str:
    """repr(value) cut to at most ``limit`` characters, ending in "…" when cut, so that a
    message never echoes a huge bad value back (a long string, a long list)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def counted(k: int, noun: str, plural: str | None = None) -> str:
    """"1 simulation", "28 simulations": k and the noun, in the plural unless k is 1."""
    return f"{k} {noun if k == 1 else (plural or noun + 's')}"
