"""Trial-by-trial learning for a real machine: no plant model in the loop, any law.

    learner = TrialByTrial(law, reference, log="runs/arm")   # log: optional
    u = learner.input            # run this experiment on the machine ...
    u = learner.record(y)        # ... pass the measured outputs, get the next input

Most laws take one experiment per trial. A law that asks for more (the model-free law
runs two extra experiments per trial) gives their inputs in turn: ``learner.experiment``
says which one ``learner.input`` is (0 for the trial itself). Model-based laws need
their model (``law.model``) and the state it starts from (``x0``).

With a log directory, every completed trial (its input, measured outputs and error) is
on disk before ``record`` returns the next trial's input, and a new ``TrialByTrial`` on
the same directory (the next session, after a crash) continues from the last recorded
trial; a trial whose extra experiments were not all recorded is run again from its
start.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from . import _core, _validate
from .law import Law
from .plants import input_limits


class TrialByTrial:
    """Holds the learning state between trials on hardware.

    ``reference`` is y_d (m, n+1); ``u0`` the first input (r, n), zero by default;
    ``x0`` the state a model-based law starts its model from (default: zeros of the
    model's state dimension, or the law's ``model_x0``). After each experiment,
    :meth:`record` takes the measured outputs y (m, n+1) and returns the next input. The
    per-trial max |e| per output is kept in ``max_abs_error``. With ``log`` (a
    directory), each trial is recorded there and the learner resumes from it (see the
    module's docstring and :mod:`ilc.log`). The P-type and PD laws pair u(k) with
    e(k+d) for their given relative degree d (default 1: there is no model to find it
    from).

    ``u_min``, ``u_max`` are the actuator's limits (a number, or one per input; as
    :class:`~ilc.Saturated`): every input this learner hands out is projected onto them,
    a :class:`~ilc.ConstrainedLaw` takes them as bounds of its QP, and :attr:`saturated`
    counts per trial the samples at a limit.

    :meth:`record` also takes the measurement as a python-control ``TimeResponseData``
    (``control.input_output_response(...)`` of the machine or its simulation): its
    outputs, with n+1 time points; its time points and signal names are kept for
    :meth:`to_timeresponse`.
    """

    def __init__(self, law: Law, reference: Any, u0: Any = None, log: Any = None, x0: Any = None,
                 u_min: Any = None, u_max: Any = None):
        if not isinstance(law, Law):
            raise _validate.ArgumentTypeError(f"law: expected an ilc law (ilc.LearningLaw, ilc.FilteredLaw, ...), got {type(law).__name__}")
        self.law = law
        model = getattr(law, "model", None)
        self.reference = _validate.array("reference", reference, None)
        if self.reference.ndim != 2:
            raise _validate.DimensionError(f"reference: expected shape (m, n+1), got {self.reference.shape}")
        m, n = self.reference.shape[0], self.reference.shape[1] - 1
        m_law = _law_outputs(law, model)
        if m_law is not None and m != m_law:
            _validate.check_shape("reference", self.reference, (m_law, None), "(m, n+1)")
        if n < 1:
            raise _validate.DimensionError(f"reference: needs at least 2 time steps, got shape {self.reference.shape}")
        r = _law_inputs(law, model)
        if r is None:
            if u0 is None:
                raise _validate.ParameterError("u0: this law does not fix the number of inputs r; give u0 (r, n)")
            r = _validate.array("u0", u0, (None, n), "(r, n)").shape[0]
        self._u = np.zeros((r, n)) if u0 is None else _validate.array("u0", u0, (r, n), "(r, n)")
        limits = None if u_min is None and u_max is None else input_limits(u_min, u_max, r)
        p = model.dims[0] if model is not None else 0
        if x0 is None:
            model_x0 = getattr(law, "model_x0", None)  # (only the laws with a model have one)
            state = np.zeros(p) if model_x0 is None else np.asarray(model_x0, dtype=np.float64)
        else:
            state = _validate.array("x0", x0, (p,) if model is not None else None)
        law._check(_Dims((max(p, state.size), r, m)), n)
        # The core's run projects every input it hands out onto the limits (and gives them
        # to the constrained law as bounds), as a learning run does for a Saturated plant.
        self._run = _core.LawRun(law._native_for(None, n, self._u, getattr(law, "relative_degree", None) or 1),
                                 np.ascontiguousarray(self.reference.T), np.ascontiguousarray(self._u.T), state,
                                 None if limits is None else (list(limits[0]), list(limits[1])))
        self._u = self._run.project(np.ascontiguousarray(self._u.T)).T
        self._trial_u = self._u.copy()
        self._experiment = 0
        self._trial_record: np.ndarray | None = None
        self._max_abs_error: list[np.ndarray] = []
        self._inputs: list[np.ndarray] = []  # each recorded trial's input, without a log
        self._outputs: list[np.ndarray] = []  # and its measured outputs
        self._time: np.ndarray | None = None  # the time points and labels of a recorded TimeResponseData
        self._labels: tuple[list[str], list[str]] = ([], [])
        self._log = None
        if log is not None:
            _validate.path("log", log, "a directory path")
            from .log import TrialLog, describe_value, digest

            description = {"kind": "TrialByTrial", "law": describe_value(law), "reference": digest(self.reference),
                           "u0": digest(self._u), "x0": digest(state)}
            if limits is not None:
                description["input_limits"] = digest(np.concatenate(limits))
            # A record: max |e| per output, then the trial's u (r, n), y and e (m, n+1).
            self._log = TrialLog(log, description, m + r * n + 2 * m * (n + 1), resume=True, inputs=r * n)
            if self._log.inputs is not None:  # (a checkpoint: some trials complete)
                self._u = self._log.inputs.reshape(r, n).copy()
                self._trial_u = self._u.copy()
                self._max_abs_error = list(self._log.metrics[:, :m])

    @property
    def trial(self) -> int:
        """The index i of the trial in progress (or to run next)."""
        return len(self._max_abs_error)

    @property
    def experiment(self) -> int:
        """Which experiment of the trial :attr:`input` is for: 0 the trial itself, j >= 1
        the law's j-th extra experiment."""
        return self._experiment

    @property
    def input(self) -> np.ndarray:
        """The input to apply in the next experiment (a copy), shape (r, n)."""
        return self._u.copy()

    @property
    def saturated(self) -> np.ndarray:
        """(trials recorded,): the samples of each trial's input at an actuator limit
        (within 1e-9 (1 + |limit|), as :attr:`LearningResult.saturated <ilc.LearningResult>`);
        zeros without limits."""
        inputs = self.logged_trials()["u"] if self._log is not None else self._inputs
        return np.array([self._run.at_limits(np.ascontiguousarray(u.T)) for u in inputs], dtype=np.int64)

    @property
    def max_abs_error(self) -> np.ndarray:
        """(trials recorded, m): max over k of |e_i(k)| per output."""
        m = self.reference.shape[0]
        return np.array(self._max_abs_error).reshape(-1, m)

    def record(self, y: Any) -> np.ndarray:
        """Takes the measured outputs of the experiment just run, (m, n+1) or a
        ``control.TimeResponseData``, and returns the next input."""
        if hasattr(y, "time") and hasattr(y, "ntraces") and hasattr(y, "outputs"):  # python-control's TimeResponseData
            from .results import from_timeresponse

            m, n1 = self.reference.shape
            y, self._time, out_labels, in_labels = from_timeresponse("y", y, m, n1 - 1)
            self._labels = (out_labels, in_labels)
        y = _validate.array("y", y, self.reference.shape, "(m, n+1), like the reference")
        e = self.reference - y
        next_u, kind = self._run.next(self.trial, self._experiment, np.ascontiguousarray(self._u.T), np.ascontiguousarray(y.T),
                                      np.ascontiguousarray(e.T))
        next_u = next_u.T
        if not np.isfinite(next_u).all():
            from .errors import DivergenceError

            k = int(np.argwhere(~np.isfinite(next_u))[0][1])
            raise DivergenceError(f"record: the next input is not finite at k = {k}", trial=self.trial, step=k,
                                  completed=self.trial)
        if self._experiment == 0:
            self._trial_record = np.concatenate([np.abs(e).max(axis=1), self._u.ravel(), y.ravel(), e.ravel()])
        if kind == "experiment":
            self._experiment += 1
        else:
            assert self._trial_record is not None
            if self._log is not None:
                self._log.append(self._trial_record[None], next_u)
            self._max_abs_error.append(self._trial_record[: self.reference.shape[0]])
            self._inputs.append(self._trial_u.copy())
            self._outputs.append(self._trial_record[self.reference.shape[0] + self._u.size:][: self.reference.size]
                                 .reshape(self.reference.shape))
            self._experiment = 0
            self._trial_u = next_u
        self._u = next_u
        return self.input

    def to_timeresponse(self, trial: Any = -1) -> Any:
        """A recorded trial (from 0, -1 the last of this session) as a python-control
        ``TimeResponseData``: its measured outputs and the input applied, with n+1
        columns (u(n) holds u(n-1), as :meth:`LearningResult.to_timeresponse
        <ilc.LearningResult.to_timeresponse>`), no states. Time and signal names are
        those of the last recorded ``TimeResponseData``, else k (samples) and y1, u1, ..."""
        from .results import timeresponse, trial_index

        inputs: Sequence[np.ndarray] | np.ndarray
        outputs: Sequence[np.ndarray] | np.ndarray
        if self._log is not None:
            logged = self.logged_trials()
            inputs, outputs = logged["u"], logged["y"]
        else:
            inputs, outputs = self._inputs, self._outputs
        if not len(inputs):
            raise _validate.ParameterError("trial: no trial has been recorded yet")
        i = trial_index("trial", trial, len(inputs))
        (m, n1), r = self.reference.shape, self._u.shape[0]
        time = self._time if self._time is not None else np.arange(n1, dtype=float)
        out_labels, in_labels = self._labels
        return timeresponse(time, outputs[i], inputs[i], None, out_labels if len(out_labels) == m else [f"y{j + 1}" for j in range(m)],
                            in_labels if len(in_labels) == r else [f"u{j + 1}" for j in range(r)], None, f"trial {i + 1}")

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


class _Dims:
    """A stand-in for a plant in the laws' shape checks: its dimensions only."""

    def __init__(self, dims: tuple[int, int, int]):
        self.dims = dims


def _law_outputs(law: Law, model: Any) -> int | None:
    """The number of outputs m the law fixes (from its gain or its model), or None."""
    for name in ("learning_gain", "gain_p"):
        gain = getattr(law, name, None)
        if isinstance(gain, np.ndarray):
            return gain.shape[-1]
    return None if model is None else model.dims[2]


def _law_inputs(law: Law, model: Any) -> int | None:
    """The number of inputs r the law fixes (from its gain or its model), or None."""
    for name in ("learning_gain", "gain_p"):
        gain = getattr(law, name, None)
        if isinstance(gain, np.ndarray):
            return gain.shape[-2]
    return None if model is None else model.dims[1]
