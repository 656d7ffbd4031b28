"""The paper's alpha-norm (Section 2): for q(k) >= 0, k = 0..n,
``||q||_alpha = sup_k q(k) alpha^-k`` with alpha >= 1; for a vector signal,
q(k) = ||z(k)|| (Euclidean). It satisfies
``||q||_alpha <= ||q||_inf <= alpha^n ||q||_alpha``."""

from __future__ import annotations

from typing import Any

import numpy as np

from . import _core, _validate


def alpha_norm(signal: Any, alpha: float) -> float:
    """The alpha-norm of a signal: a 1-D sequence q(k), or a (dim, n+1) array z whose
    columns are the vectors z(k) (the package's convention: signals as rows, time as
    columns).

    >>> alpha_norm([0.0, 2.0, 4.0], alpha=2.0)
    1.0
    """
    a = _validate.array("signal", signal)
    alpha = _validate.real("alpha", alpha, minimum=1.0)
    if a.ndim == 1:
        return _core.alpha_norm(np.abs(a), alpha)
    if a.ndim != 2:
        raise _validate.DimensionError(f"signal: expected a 1-D or (dim, time) array, got shape {a.shape}")
    return _core.alpha_norm(np.ascontiguousarray(a.T), alpha)


def sup_norm(signal: Any) -> float:
    """``sup_k ||z(k)||``: the alpha-norm with alpha = 1."""
    return alpha_norm(signal, 1.0)
