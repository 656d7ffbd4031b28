"""What a learning run produced: :class:`LearningResult` (and :class:`RegionExit`, where
a run's state left its region). Below :mod:`ilc.run`, so that the theory (which reads
a result's history) does not import the runs, which use the theory before they run."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _validate
from .norms import alpha_norm
from .plants import Plant

if TYPE_CHECKING:  # matplotlib is optional
    from matplotlib.figure import Figure


@dataclass(frozen=True)
class RegionExit:
    """Where a run's state first left the region its guarantees were estimated over:
    in trial ``trial`` (of the run, from 0, as the result's rows), at time step
    ``step``, state coordinate ``state`` had ``value``, not within ``lower`` ..
    ``upper`` (a non-finite value counts as outside)."""

    trial: int
    step: int
    state: int
    value: float
    lower: float
    upper: float

    def message(self) -> str:
        """The warning a run issues (:class:`~ilc.theory.RegionWarning`)."""
        return (f"trial {self.trial}, step k = {self.step}: the state left the region of the guarantees, "
                f"x[{self.state}] = {self.value:.6g} is outside {self.lower:.6g} .. {self.upper:.6g}; the constants of "
                "the proof and condition (4) were estimated over that box only, so from there on neither the "
                "convergence nor the bounds are guaranteed")


@dataclass(frozen=True, eq=False)
class LearningResult:
    """What a learning run produced. Trial i = 0..T-1 applied input ``u[i]``.

    Shapes (signals as rows, time as columns): ``max_abs_error`` (T, m),
    ``sup_norm_error``, ``alpha_norm_error`` and ``error_norm`` (T,) (the last the
    Euclidean norm of e_i over k = 0..n and every output), ``next_input`` (r, n), the
    input the law computes after the last trial. ``experiments``: how many experiments
    the trials took (more than T for a law with extra experiments). ``saturated`` (T,):
    for a :class:`~ilc.Saturated` plant, how many samples of u_i sat at an input limit
    (within 1e-9 (1 + |limit|)): the limits were active in trial i where it is not 0;
    zeros for a plant without limits. The norms are computed with scaling where an
    error is near the ends of the floating-point range, so they are exact to rounding
    for any finite error whose norm is below 1.8e308, and inf above it (the true value
    is beyond f64). ``left_region``: for a run given a ``region``,
    where its state first left it (a :class:`RegionExit`), else None. With the history
    kept: ``u`` (T, r, n), ``x`` (T, p, n+1), ``y`` and ``e`` (T, m, n+1); otherwise
    these are None. ``run``: the :class:`LearningRun` that made it (its law, x0,
    disturbance, ...), when known. ``time`` (n+1,): t(k) = k dt in seconds, from the
    plant's ``dt``; a plant without one (a CallablePlant, a LinearTimeVarying without
    ``dt``) counts time in samples (k, as dt = 1), and plots say so.
    """

    plant: Plant
    reference: np.ndarray = field(repr=False)
    alpha: float
    max_abs_error: np.ndarray
    sup_norm_error: np.ndarray
    alpha_norm_error: np.ndarray
    next_input: np.ndarray
    error_norm: np.ndarray = field(default=None, repr=False)  # type: ignore[arg-type]  # the core always gives it
    experiments: int = 0
    saturated: np.ndarray = field(default=None, repr=False)  # type: ignore[arg-type]  # the core always gives it
    u: np.ndarray | None = field(default=None, repr=False)
    x: np.ndarray | None = field(default=None, repr=False)
    y: np.ndarray | None = field(default=None, repr=False)
    e: np.ndarray | None = field(default=None, repr=False)
    left_region: RegionExit | None = None
    run: Any = field(default=None, repr=False, compare=False)

    @property
    def trials(self) -> int:
        return self.max_abs_error.shape[0]

    @property
    def time(self) -> np.ndarray:
        """(n+1,): t(k) = k dt, seconds (samples when the plant has no dt)."""
        from .results import time_axis

        return time_axis(self.plant, self.horizon)

    def to_timeresponse(self, trial: Any = -1) -> Any:
        """Trial ``trial`` (a row of the result, -1 the last) as a python-control
        ``TimeResponseData``: ``time`` (n+1,), the outputs y (m, n+1), the states x
        (p, n+1) and the input with python-control's n+1 columns, u(n) holding u(n-1)
        (u(n) never acts on the plant; a hold draws the zero-order hold it saw), labelled
        with the plant's signal names. Needs the history."""
        from .results import timeresponse, trial_index

        u, x, y = self.u, self.x, self.y  # (kept together, or none of them)
        if u is None or x is None or y is None:
            raise _validate.ParameterError("keep_history: the run kept only metrics; run it with keep_history=True")
        i = trial_index("trial", trial, self.trials)
        p, r, m = self.plant.dims
        pl = self.plant
        return timeresponse(self.time, y[i], u[i], x[i], [pl.output_label(j) for j in range(m)],
                            [pl.input_label(j) for j in range(r)], [pl.state_label(j) for j in range(p)], f"trial {i + 1}")

    def save(self, path: Any) -> None:
        """Writes the result to ``path`` (one ``.npz`` file, no pickle; see
        :func:`ilc.load_result`, which gives it back equal, arrays bit for bit). A file
        that cannot be written is a :class:`~ilc.ParameterError` naming ``path``."""
        from .results import save

        save(self, path)

    def __repr__(self) -> str:
        last = ", ".join(f"{v:.3g}" for v in self.max_abs_error[-1])
        return (f"LearningResult({self.plant!r}, trials={self.trials}, n={self.horizon}, "
                f"max_abs_error[-1]=[{last}], history={'kept' if self.y is not None else 'none'})")

    def _repr_html_(self) -> str:
        from .results import html_table, learning_summary

        return html_table("ilc.LearningResult", learning_summary(self))

    @property
    def horizon(self) -> int:
        """n: time runs k = 0..n."""
        return self.reference.shape[1] - 1

    def error_alpha_norm(self, alpha: float) -> np.ndarray:
        """The alpha-norm of each trial's error e_i for any alpha (needs the history)."""
        if self.e is None:
            raise _validate.ParameterError("keep_history: the run kept only metrics; run it with keep_history=True")
        return np.array([alpha_norm(ei, alpha) for ei in self.e])

    def plot(self, trials: Any = None, path: Any = None) -> Figure:
        """Fig. 2-style max error per trial (log scale; a log trial axis too beyond 100
        trials), the outputs against the reference (drawn on top) for the chosen trials
        (default: first, a middle one, last) and the inputs, over time in seconds (samples
        for a plant without dt), each signal with the plant's name and unit (the single
        link in degrees). In Jupyter it shows once, whether returned or assigned.
        Needs matplotlib (``pip install ilc[plot]``). Returns the figure; with ``path``
        (a file path or a binary file object) also saves it, and a file that cannot be
        written is a :class:`~ilc.ParameterError` naming ``path``."""
        from .plotting import plot_result

        return plot_result(self, trials=trials, path=path)
