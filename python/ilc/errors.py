"""The exceptions of ``ilc``: one hierarchy under :class:`IlcError`.

Each subclass also derives from the built-in exception a Python user would expect, so
``except ValueError`` keeps working. The Rust core's errors arrive as these classes.
"""


class IlcError(Exception):
    """Base class of every error raised by ``ilc``."""


class DimensionError(IlcError, ValueError):
    """An array has the wrong shape for the plant, the horizon or the law."""


class ParameterError(IlcError, ValueError):
    """A value is outside its range, or not finite."""


class ArgumentTypeError(IlcError, TypeError):
    """An argument has a type that cannot be used (for example a string for an array)."""


class ConfigError(IlcError, ValueError):
    """A configuration file is missing, malformed, or names unknown keys."""


class LogError(IlcError, ValueError):
    """A trial log cannot be used: another run's, or a record is corrupted or missing."""


class DivergenceError(IlcError, ValueError):
    """A trial produced a non-finite state, output or input.

    Attributes: ``trial`` and ``step`` where it happened, ``completed`` the number of
    trials that finished before it, ``realization`` (in a batch) the realization, and
    (from a learning run) ``result``, those trials as a :class:`~ilc.LearningResult`.
    """

    def __init__(self, message: str, trial: int = -1, step: int = -1, completed: int = 0, realization: int | None = None):
        super().__init__(message)
        self.trial = trial
        self.step = step
        self.completed = completed
        self.realization = realization


class InfeasibleError(IlcError, ValueError):
    """No input of the next trial meets the constrained law's constraints.

    Attributes: ``trial``, the trial the next input was computed from, and ``step``, the
    first time step k at which the constraints cannot all be met (the message names them).
    """

    def __init__(self, message: str, trial: int = -1, step: int = -1):
        super().__init__(message)
        self.trial = trial
        self.step = step


class SolverError(IlcError, RuntimeError):
    """The constrained law's QP solver stopped without a solution (``trial``: the trial
    the next input was computed from)."""

    def __init__(self, message: str, trial: int = -1):
        super().__init__(message)
        self.trial = trial
