"""Trial-by-trial learning for a real machine: no plant model, only law (3).

    learner = TrialByTrial(law, reference)
    u = learner.input            # run this trial on the machine ...
    u = learner.record(y)        # ... pass the measured outputs, get the next input
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import _validate
from .law import LearningLaw


class TrialByTrial:
    """Holds the learning state between trials on hardware.

    ``reference`` is y_d (m, n+1); ``u0`` the first input (r, n), zero by default.
    After each trial, :meth:`record` takes the measured outputs y_i (m, n+1), applies
    law (3) and returns u_{i+1}. The per-trial max |e| per output is kept in
    ``max_abs_error``.
    """

    def __init__(self, law: LearningLaw, reference: Any, u0: Any = None):
        if not isinstance(law, LearningLaw):
            raise _validate.ArgumentTypeError(f"law: expected an ilc.LearningLaw, got {type(law).__name__}")
        r, m = law.shape
        self.law = law
        self.reference = _validate.array("reference", reference, (m, None), "(m, n+1)")
        n = self.reference.shape[1] - 1
        if n < 1:
            raise _validate.DimensionError(f"reference: needs at least 2 time steps, got shape {self.reference.shape}")
        law.checked_gain(n)
        self._u = np.zeros((r, n)) if u0 is None else _validate.array("u0", u0, (r, n), "(r, n)")
        self._max_abs_error: list[np.ndarray] = []

    @property
    def trial(self) -> int:
        """The index i of the trial to run next."""
        return len(self._max_abs_error)

    @property
    def input(self) -> np.ndarray:
        """u_i, the input to apply in the next trial (a copy), shape (r, n)."""
        return self._u.copy()

    @property
    def max_abs_error(self) -> np.ndarray:
        """(trials recorded, m): max over k of |e_i(k)| per output."""
        m = self.reference.shape[0]
        return np.array(self._max_abs_error).reshape(-1, m)

    def record(self, y: Any) -> np.ndarray:
        """Takes the measured outputs of the trial just run, returns the next input."""
        y = _validate.array("y", y, self.reference.shape, "(m, n+1), like the reference")
        e = self.reference - y
        self._u = self.law.update(self._u, e)
        self._max_abs_error.append(np.abs(e).max(axis=1))
        return self.input
