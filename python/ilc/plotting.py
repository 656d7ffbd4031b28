"""Plots of a learning result. matplotlib is optional: ``pip install ilc[plot]``."""

from __future__ import annotations

from typing import Any

import numpy as np

from . import _validate
from ._validate import MAX_INTEGER, integer
from .errors import ArgumentTypeError, ParameterError


def _pyplot():
    try:
        import matplotlib.pyplot as plt  # picks a non-GUI backend when there is no display
    except ImportError:
        raise ImportError("plotting needs matplotlib: pip install 'ilc[plot]'") from None
    return plt


def plot_result(result: Any, trials: Any = None, path: Any = None):
    """See :meth:`ilc.LearningResult.plot`."""
    if path is not None and not isinstance(path, bytes) and not hasattr(path, "write"):  # what savefig takes
        _validate.path("path", path, "a file path or a binary file object")
    plt = _pyplot()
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
    r = result.next_input.shape[0]
    cols = max(m, r, 1)
    rows = 3 if has_history else 1
    fig = plt.figure(figsize=(4.2 * cols, 3.2 * rows), layout="constrained")
    grid = fig.add_gridspec(rows, cols)

    ax = fig.add_subplot(grid[0, :])
    index = np.arange(1, T + 1)
    for j in range(m):
        ax.semilogy(index, np.maximum(result.max_abs_error[:, j], 1e-300), marker=".", label=result.plant.output_label(j))
    ax.set_xlabel("trial")
    ax.set_ylabel("max_k |e_i(k)|")
    ax.set_title("Maximum tracking error per trial (cf. Fig. 2)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()

    if has_history:
        k = np.arange(result.horizon + 1)
        for j in range(m):
            ax = fig.add_subplot(grid[1, j])
            ax.plot(k, result.reference[j], "k--", lw=2, label="reference")
            for t in trials:
                ax.plot(k, result.y[t, j], label=f"trial {t % T + 1}")
            ax.set_xlabel("k")
            ax.set_title(result.plant.output_label(j))
            ax.legend(fontsize="small")
        for j in range(r):
            ax = fig.add_subplot(grid[2, j])
            for t in trials:
                ax.step(k[:-1], result.u[t, j], where="post", label=f"trial {t % T + 1}")
            ax.set_xlabel("k")
            ax.set_title(result.plant.input_label(j))
            ax.legend(fontsize="small")
    if path is not None:
        try:
            fig.savefig(path, dpi=110)
        except OSError as exc:  # a directory that does not exist, no permission, a full disk
            plt.close(fig)
            raise ParameterError(f"path: cannot save the figure to {str(path)!r}: {exc.strerror or exc}") from exc
    return fig
