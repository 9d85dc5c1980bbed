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


class DivergenceError(AdaptidError):
    """The estimates became non-finite at a sample (gains too high for the
    sample time, or data that do not excite the parameters)."""

    def __init__(self, message: str, index: int, t: float) -> None:
        super().__init__(message)
        self.index = index  # the sample at which the step failed (0-based)
        self.t = t
