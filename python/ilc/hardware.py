"""Trial-by-trial learning for a real machine: no plant model, only law (3).

    learner = TrialByTrial(law, reference, log="runs/arm")   # log: optional
    u = learner.input            # run this trial on the machine ...
    u = learner.record(y)        # ... pass the measured outputs, get the next input

With a log directory, every recorded trial (its input, measured outputs and error) is on
disk before ``record`` returns, and a new ``TrialByTrial`` on the same directory (the
next session, after a crash) continues from the last recorded trial.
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
    ``max_abs_error``. With ``log`` (a directory), each trial is recorded there and
    the learner resumes from it (see the module's docstring and :mod:`ilc.log`).
    """

    def __init__(self, law: LearningLaw, reference: Any, u0: Any = None, log: Any = None):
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
        self._log = None
        if log is not None:
            from .log import TrialLog, digest

            description = {"kind": "TrialByTrial", "learning_gain": digest(law.learning_gain),
                           "reference": digest(self.reference), "u0": digest(self._u)}
            # A record: max |e| per output, then the trial's u (r, n), y and e (m, n+1).
            self._log = TrialLog(log, description, m + r * n + 2 * m * (n + 1), resume=True)
            if self._log.completed:
                self._u = self._log.inputs.reshape(r, n).copy()
                self._max_abs_error = list(self._log.metrics[:, :m])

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
        u_next = self.law.update(self._u, e)
        max_abs = np.abs(e).max(axis=1)
        if self._log is not None:
            self._log.append(np.concatenate([max_abs, self._u.ravel(), y.ravel(), e.ravel()])[None], u_next)
        self._u = u_next
        self._max_abs_error.append(max_abs)
        return self.input

    def logged_trials(self) -> dict[str, np.ndarray]:
        """The log's record of every trial: ``u`` (T, r, n), ``y`` and ``e`` (T, m, n+1)
        and ``max_abs_error`` (T, m). Needs a log."""
        if self._log is None:
            raise _validate.ParameterError("log: this learner keeps no log; create it with log=DIR")
        (r, n), m = self._u.shape, self.reference.shape[0]
        rows = self._log.metrics
        t = rows.shape[0]
        u_end = m + r * n
        return {"max_abs_error": rows[:, :m].copy(), "u": rows[:, m:u_end].reshape(t, r, n),
                "y": rows[:, u_end:u_end + m * (n + 1)].reshape(t, m, n + 1),
                "e": rows[:, u_end + m * (n + 1):].reshape(t, m, n + 1)}
