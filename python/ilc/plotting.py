"""Plots of a learning result. matplotlib is optional: ``pip install ilc[plot]``."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from . import _validate
from ._validate import MAX_INTEGER, integer
from .errors import ArgumentTypeError, ParameterError

if TYPE_CHECKING:  # matplotlib is optional: imported when a plot is drawn
    from matplotlib.figure import Figure


def _pyplot() -> Any:  # matplotlib.pyplot
    try:
        import matplotlib.pyplot as plt  # picks a non-GUI backend when there is no display
    except ImportError:
        raise ImportError("plotting needs matplotlib: pip install 'ilc[plot]'") from None
    return plt


def _figure_class() -> type[Figure]:
    """The class of the result figures, made once matplotlib is imported (it is optional)
    and kept as ``ilc.plotting.ResultFigure`` (so that figures pickle)."""
    made = globals().get("ResultFigure")
    if made is not None:
        return made
    from matplotlib.figure import Figure

    class ResultFigure(Figure):
        """A figure that Jupyter shows once: displayed (as a cell's last expression, or by
        the inline backend at the end of the cell), it renders itself and leaves pyplot,
        so the inline backend does not show it a second time."""

        def _ipython_display_(self) -> None:
            from IPython.core.pylabtools import print_figure
            from IPython.display import display

            display({"image/png": print_figure(self, "png", bbox_inches="tight")}, raw=True)
            plt = _pyplot()
            plt.close(self)

    ResultFigure.__qualname__ = "ResultFigure"
    globals()["ResultFigure"] = ResultFigure
    return ResultFigure


def _new_figure(size: tuple[float, float]) -> Figure:
    plt = _pyplot()
    return plt.figure(figsize=size, layout="constrained", FigureClass=_figure_class())


def _check_path(path: Any) -> None:
    if path is not None and not isinstance(path, bytes) and not hasattr(path, "write"):  # what savefig takes
        _validate.path("path", path, "a file path or a binary file object")


def _save(fig: Any, path: Any) -> None:
    if path is not None:
        try:
            fig.savefig(path, dpi=110)
        except OSError as exc:  # a directory that does not exist, no permission, a full disk
            _pyplot().close(fig)
            raise ParameterError(f"path: cannot save the figure to {str(path)!r}: {exc.strerror or exc}") from exc


#: Runs longer than this many trials get a log trial axis.
LOG_TRIALS = 100


def _trial_axis(ax: Any, trials: int) -> None:
    ax.set_xlabel("trial")
    if trials > LOG_TRIALS:
        ax.set_xscale("log")


def _positive(v: np.ndarray) -> np.ndarray:
    """Values for a log axis: an exact 0 (or a non-finite value) is left out, not drawn at 1e-300."""
    v = np.asarray(v, dtype=float)
    return np.where((v > 0) & np.isfinite(v), v, np.nan)


def plot_result(result: Any, trials: Any = None, path: Any = None) -> Figure:
    """See :meth:`ilc.LearningResult.plot`."""
    from .results import time_label

    _check_path(path)
    _pyplot()
    T = result.trials
    m = result.max_abs_error.shape[1]
    has_history = result.y is not None
    if trials is None:
        trials = sorted({0, T // 2, T - 1}) if T > 1 else [0]
    if isinstance(trials, (str, bytes)) or np.asarray(trials, dtype=object).ndim > 1:
        raise ArgumentTypeError(f"trials: expected a trial index or a list of them, got {type(trials).__name__}")
    trials = [integer("trials", t, minimum=-MAX_INTEGER) for t in np.atleast_1d(np.asarray(trials, dtype=object))]
    for t in trials:
        if not -T <= t < T:
            raise ParameterError(f"trials: trial {t} is outside 0..{T - 1}")
    plant = result.plant
    r = result.next_input.shape[0]
    shown = [plant.displayed_output(j) for j in range(m)]
    cols = max(m, r) if has_history else 1
    rows = 3 if has_history else 1
    fig = _new_figure((max(4.2 * cols, 6.0), 3.2 * rows))
    grid = fig.add_gridspec(rows, 1)

    ax = fig.add_subplot(grid[0, 0])
    index = np.arange(1, T + 1)
    for j, (label, factor) in enumerate(shown):
        ax.semilogy(index, _positive(factor * result.max_abs_error[:, j]), marker="." if T <= 200 else None, label=label)
    _trial_axis(ax, T)
    ax.set_ylabel("max_k |e_i(k)|")
    ax.set_title("Maximum tracking error per trial (cf. Fig. 2)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()

    if has_history:
        t = result.time
        xlabel = time_label(plant)
        outputs = grid[1, 0].subgridspec(1, m)  # each row filled by its own panels: none empty
        for j, (label, factor) in enumerate(shown):
            ax = fig.add_subplot(outputs[0, j])
            for i in trials:
                ax.plot(t, factor * result.y[i, j], label=f"trial {i % T + 1}")
            ax.plot(t, factor * result.reference[j], "k--", lw=1.6, label="reference", zorder=10)  # on top
            ax.set_xlabel(xlabel)
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize="small")
        inputs = grid[2, 0].subgridspec(1, r)
        for j in range(r):
            ax = fig.add_subplot(inputs[0, j])
            for i in trials:  # held over each step, to t(n): the zero-order hold the plant saw
                ax.step(t, np.append(result.u[i, j], result.u[i, j, -1]), where="post", label=f"trial {i % T + 1}")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(plant.input_label(j))
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize="small")
    _save(fig, path)
    return fig


def plot_batch(result: Any, quantiles: Any = (0.1, 0.5, 0.9), path: Any = None) -> Figure:
    """See :meth:`ilc.BatchResult.plot`."""
    _check_path(path)
    _pyplot()
    q = np.atleast_1d(_validate.array("quantiles", quantiles))
    if q.ndim != 1 or q.size < 1 or not ((q >= 0) & (q <= 1)).all():
        raise ParameterError(f"quantiles: expected quantiles in [0, 1] (a number or a 1-D sequence), got {q}")
    q = np.sort(q)
    T, m = result.batch_max_abs_error.shape
    plant = None if result.run is None else result.run.plants[0]
    shown = [plant.displayed_output(j) if plant is not None else (f"y{j + 1}", 1.0) for j in range(m)]
    fig = _new_figure((max(4.6 * m, 6.0), 3.6))
    grid = fig.add_gridspec(1, m)
    index = np.arange(1, T + 1)
    bands = None if result.max_abs_error is None else result.quantiles(q)
    for j, (label, factor) in enumerate(shown):
        ax = fig.add_subplot(grid[0, j])
        if bands is not None:
            if q.size > 1:
                ax.fill_between(index, _positive(factor * bands[0, :, j]), _positive(factor * bands[-1, :, j]), alpha=0.3,
                                label=f"{q[0]:g} .. {q[-1]:g} quantiles")
            mid = q.size // 2
            ax.plot(index, _positive(factor * bands[mid, :, j]), label=f"{q[mid]:g} quantile")
        ax.plot(index, _positive(factor * result.batch_max_abs_error[:, j]), "k--", lw=1.2, label="maximum")
        ax.set_yscale("log")
        _trial_axis(ax, T)
        ax.set_ylabel(f"max_k |e_i(k)|, {label}")
        ax.set_title(f"{result.realizations} realizations" + ("" if bands is not None else " (maximum only: per_realization=False)"))
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="small")
    _save(fig, path)
    return fig
