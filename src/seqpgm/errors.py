"""Errors a user of seqpgm can cause.

Every problem with user input (arrays, files, configs, command-line options) raises a
:class:`SeqpgmError` or one of its subclasses. The message names the argument, field, file or row
that is wrong and says what would be valid. ``SeqpgmError`` is a :class:`ValueError`, so code that
already catches ``ValueError`` keeps working.
"""

from __future__ import annotations

__all__ = [
    "BackendError",
    "ConfigError",
    "DataError",
    "DependencyError",
    "InputError",
    "InterruptedRunError",
    "NotFittedError",
    "SeqpgmError",
    "SolverError",
]


class SeqpgmError(ValueError):
    """Base class of every error that bad user input can cause in seqpgm."""


class InputError(SeqpgmError):
    """An array or argument passed to a function has the wrong shape, type or values."""


class DataError(SeqpgmError):
    """A data file cannot be read or does not hold what it should."""


class ConfigError(SeqpgmError):
    """A configuration file or mapping has unknown keys or invalid values."""


class BackendError(SeqpgmError):
    """A numerical backend cannot solve the problem as asked (e.g. an integer overflow)."""


class DependencyError(SeqpgmError, ImportError):
    """An optional dependency needed for the requested feature is not installed."""


class SolverError(BackendError):
    """An optimisation sub-problem (e.g. a quadratic program) failed even after a retry."""


class NotFittedError(SeqpgmError, AttributeError):
    """A learner's ``predict`` (or another method that needs learned state) was called before
    ``fit``."""


class InterruptedRunError(SeqpgmError):
    """A run was stopped by SIGINT (Ctrl-C) or SIGTERM after saving what it had.

    The message says where it stopped and how to resume. The command line exits with status
    128 + :attr:`signal_number` (130 for Ctrl-C, 143 for SIGTERM), as shells do.
    """

    def __init__(self, message: str, signal_number: int) -> None:
        super().__init__(message)
        self.signal_number = signal_number
