"""Conversion and checks at the boundary: every array is checked here, with the
argument's name, before it reaches the Rust core."""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np

from .errors import ArgumentTypeError, DimensionError, ParameterError


def array(name: str, value: Any, shape: tuple[int | None, ...] | None = None, labels: str = "") -> np.ndarray:
    """``value`` as a finite float64 array; with ``shape``, of that shape (None: any size)."""
    if isinstance(value, (str, bytes)) or value is None:
        raise ArgumentTypeError(f"{name}: expected an array of numbers, got {type(value).__name__}")
    try:
        a = np.asarray(value)
    except Exception as exc:  # ragged lists and the like
        raise ArgumentTypeError(f"{name}: cannot be read as an array ({exc})") from None
    if a.dtype.kind not in "biuf":
        raise ArgumentTypeError(f"{name}: expected real numbers, got dtype {a.dtype}")
    a = np.ascontiguousarray(a, dtype=np.float64)
    if shape is not None:
        ok = a.ndim == len(shape) and all(s is None or s == g for s, g in zip(shape, a.shape))
        if not ok:
            want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
            raise DimensionError(f"{name}: expected shape {want}{' ' + labels if labels else ''}, got {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ParameterError(f"{name}: must be finite, found {a[idx]} at index {idx}")
    return a


def real(name: str, value: Any, *, minimum: float | None = None, positive: bool = False) -> float:
    """A finite real number, optionally >= minimum or > 0."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ArgumentTypeError(f"{name}: expected a real number, got {type(value).__name__} {value!r}")
    v = float(value)
    if not np.isfinite(v):
        raise ParameterError(f"{name}: must be finite, got {v}")
    if positive and not v > 0:
        raise ParameterError(f"{name}: must be > 0, got {v}")
    if minimum is not None and v < minimum:
        raise ParameterError(f"{name}: must be >= {minimum}, got {v}")
    return v


def integer(name: str, value: Any, *, minimum: int = 0) -> int:
    """An integer >= minimum (bool is refused)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ArgumentTypeError(f"{name}: expected an integer, got {type(value).__name__} {value!r}")
    v = int(value)
    if v < minimum:
        raise ParameterError(f"{name}: must be >= {minimum}, got {v}")
    return v


def gain(value: Any, r: int, m: int, n: int) -> np.ndarray:
    """A learning gain L (r x m), or L(k) for k = 0..n-1 as an (n, r, m) array."""
    a = array("learning_gain", value)
    if a.ndim == 2:
        return array("learning_gain", a, (r, m), "(r, m)")
    return array("learning_gain", a, (n, r, m), "(n, r, m) for a time-varying L(k)")
