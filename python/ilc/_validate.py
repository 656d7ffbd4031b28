"""Conversion and checks at the boundary: every array is checked here, with the
argument's name, before it reaches the Rust core."""

from __future__ import annotations

import functools
import math
import numbers
import os
import re
from collections.abc import Mapping
from typing import Any, TypeVar

import numpy as np

from . import _core
from .errors import ArgumentTypeError, DimensionError, ParameterError


def array(name: str, value: Any, shape: tuple[int | None, ...] | None = None, labels: str = "") -> np.ndarray:
    """``value`` as a finite float64 array; with ``shape``, of that shape (None: any size)."""
    if type(value) is np.ndarray and value.dtype == _FLOAT64 and ((flags := value.flags).c_contiguous or flags.f_contiguous):
        # Already what the core takes, in C or Fortran order (the common case, and in a
        # short run the checks' conversions cost as much as the arithmetic): only its
        # shape and values to check. Other strides (a broadcast view of 10**12 values,
        # say) are converted below, which refuses what does not fit in memory.
        a = value
        if shape is not None:
            check_shape(name, a, shape, labels)
        if _core.all_finite(a):  # (inline: a small array's check costs about a function call)
            return a
        raise _not_finite(name, a)
    if isinstance(value, (str, bytes)) or value is None:
        raise ArgumentTypeError(f"{name}: expected an array of numbers, got {type(value).__name__}")
    try:
        a = np.asarray(value)
    except Exception as exc:  # ragged lists and the like
        raise ArgumentTypeError(f"{name}: cannot be read as an array ({exc})") from None
    if a.dtype.kind not in "biuf":
        raise ArgumentTypeError(f"{name}: expected real numbers, got dtype {a.dtype}")
    if shape is not None:  # before the conversion: a wrong shape is refused without copying
        check_shape(name, a, shape, labels)
    if a.dtype != _FLOAT64 or not a.flags.c_contiguous:
        a = floats(name, a)
    if _core.all_finite(a):
        return a
    raise _not_finite(name, a)


def floats(name: str, value: Any, dtype: Any = np.float64) -> np.ndarray:
    """``value`` converted to a new C-contiguous array of ``dtype`` (float64, or object to
    keep Python numbers as they are), with the conversion's failures as ilc errors naming
    ``name``: what is not numbers, an integer beyond the float range and what does not fit
    in memory (a broadcast view of 10**12 elements, say). Values are not checked."""
    try:
        return np.array(value, dtype=dtype, order="C")
    except MemoryError:
        shape = getattr(value, "shape", None)
        raise ParameterError(f"{name}: too large: {f'shape {shape}' if shape is not None else 'it'} does not fit in memory as {np.dtype(dtype)}") from None
    except OverflowError:  # an int beyond the float range (10**400)
        raise ParameterError(f"{name}: must be finite, got an integer beyond the float range") from None
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(f"{name}: cannot be read as an array of numbers ({exc})") from None


_FLOAT64 = np.dtype(np.float64)
_T = TypeVar("_T")


def check_shape(name: str, a: np.ndarray, shape: tuple[int | None, ...], labels: str = "") -> None:
    """That ``a`` has ``shape`` (None: any size)."""
    got = a.shape
    ok = got == shape
    if not ok and len(got) == len(shape):
        ok = True
        for want, size in zip(shape, got):
            if want is not None and want != size:
                ok = False
    if not ok:
        expected = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        hint = ""
        if looks_transposed(got, shape, labels):
            hint = (f": it looks transposed; signals are rows and time steps columns, as in python-control "
                    f"(pass {name}.T)")
        raise DimensionError(f"{name}: expected shape {expected}{' ' + labels if labels else ''}, got {a.shape}{hint}")


def looks_transposed(got: tuple[int, ...], shape: tuple[int | None, ...], labels: str) -> bool:
    """Whether a signal array (rows: signals, columns: time, as ``labels`` such as
    "(m, n+1)" say) of the wrong shape has the right shape transposed."""
    if len(got) != 2 or len(shape) != 2 or shape[0] is None or not re.search(r"\bn\b", labels):
        return False
    rows, cols = shape
    return got[1] == rows and got[0] != rows and (cols is None or got[0] == cols)


def _not_finite(name: str, a: np.ndarray) -> ParameterError:
    """The error of an array ``a`` with a value that is not finite: the first such."""
    idx = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
    return ParameterError(f"{name}: must be finite, found {a[idx]} at index {idx}")


def largest_norm(what: str, matrices: Any, index: str = "k") -> float:
    """max_k ||M(k)||_2 over a sequence of matrices; a matrix that is not finite is a
    ``ParameterError`` naming ``what`` and its position (a maximum would drop a NaN)."""
    # One stacked SVD call: numpy's norm of a stack runs the same LAPACK routine on each
    # matrix as its norm of one (the same numbers, a test checks it), without a Python
    # call per matrix (a design check takes one per trial and step).
    stack = np.array(list(matrices), dtype=float)
    if stack.size == 0:
        return 0.0
    finite = np.isfinite(stack).reshape(len(stack), -1).all(axis=1)
    if not finite.all():
        raise ParameterError(f"{what}: not finite at {index} = {int(np.argmin(finite))}")
    return float(np.linalg.norm(stack, 2, axis=(1, 2)).max())


def real(name: str, value: Any, *, minimum: float | None = None, positive: bool = False) -> float:
    """A finite real number, optionally >= minimum or > 0."""
    if type(value) is float and math.isfinite(value) and (minimum is None or value >= minimum) and (value > 0 or not positive):
        return value  # the common case, without the abstract-class checks below
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ArgumentTypeError(f"{name}: expected a real number, got {type(value).__name__} {value!r}")
    try:
        v = float(value)
    except OverflowError:  # an int beyond the float range
        raise ParameterError(f"{name}: must be finite, got an integer of {int(math.floor(value)).bit_length()} bits") from None
    if not math.isfinite(v):
        raise ParameterError(f"{name}: must be finite, got {v}")
    if positive and not v > 0:
        raise ParameterError(f"{name}: must be > 0, got {v}")
    if minimum is not None and v < minimum:
        raise ParameterError(f"{name}: must be >= {minimum}, got {v}")
    return v


#: The largest integer the core takes (its counts, indices and seeds are 64-bit unsigned).
MAX_INTEGER = 2**64 - 1


def integer(name: str, value: Any, *, minimum: int = 0, maximum: int = MAX_INTEGER) -> int:
    """An integer in minimum..maximum (bool is refused)."""
    if type(value) is int and minimum <= value <= maximum:
        return value  # the common case, without the abstract-class check below
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ArgumentTypeError(f"{name}: expected an integer, got {type(value).__name__} {value!r}")
    v = int(value)
    if v < minimum:
        raise ParameterError(f"{name}: must be >= {minimum}, got {v if v.bit_length() <= 64 else '-2**%d or less' % (v.bit_length() - 1)}")
    if v > maximum:
        raise ParameterError(f"{name}: must be <= {maximum}, got {v if v.bit_length() <= 64 else '2**%d or more' % (v.bit_length() - 1)}")
    return v


def mapping(name: str, value: Any) -> dict:
    """A mapping (None: empty) as a new dict."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ArgumentTypeError(f"{name}: expected a mapping (a dict of names to values), got {type(value).__name__}")
    return dict(value)


def path(name: str, value: Any, what: str = "a file path") -> Any:
    """A file system path: a str or an os.PathLike (bytes and other types are refused)."""
    if not isinstance(value, (str, os.PathLike)):
        raise ArgumentTypeError(f"{name}: expected {what}, got {type(value).__name__}")
    return value


def instance(name: str, value: Any, cls: type[_T], what: str) -> _T:
    """``value`` when it is a ``cls``; ``what`` names the expected type in the message."""
    if not isinstance(value, cls):
        raise ArgumentTypeError(f"{name}: expected {what}, got {type(value).__name__}")
    return value


def bound(name: str, value: Any) -> np.ndarray | None:
    """A bound as given: a number, one per channel (dim,) or one per channel and step
    (dim, steps); +-inf is no bound, NaN is refused."""
    if value is None:
        return None
    if isinstance(value, (str, bytes, bool)):
        raise ArgumentTypeError(f"{name}: expected a number or an array of numbers, got {type(value).__name__}")
    a = floats(name, value)
    if a.ndim > 2:
        raise DimensionError(f"{name}: expected a number, (channels,) or (channels, steps), got shape {a.shape}")
    if np.isnan(a).any():
        raise ParameterError(f"{name}: must not be NaN (use -inf or inf for no bound)")
    a.setflags(write=False)
    return a


def region(value: Any, p: int, name: str = "region") -> tuple[np.ndarray, np.ndarray]:
    """A box of states (lower, upper): two finite (p,) corners with lower <= upper."""
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise ArgumentTypeError(f"{name}: expected a pair (lower, upper) of corners, got {type(value).__name__}")
    lo = array(f"{name} lower corner", value[0], (p,), "(p,)")
    hi = array(f"{name} upper corner", value[1], (p,), "(p,)")
    bad = np.flatnonzero(lo > hi)
    if bad.size:
        j = int(bad[0])
        raise ParameterError(f"{name}: lower corner exceeds upper corner in coordinate {j} ({lo[j]} > {hi[j]})")
    return lo, hi


@functools.lru_cache(maxsize=1)
def _memory_limit() -> int | None:
    """The bytes this machine could give one process at most: its RAM and swap, or the
    memory limit of its cgroup when smaller (None where they cannot be read)."""
    try:
        limit = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("SwapTotal:"):
                    limit += int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        with open("/sys/fs/cgroup/memory.max", encoding="ascii") as f:
            text = f.read().strip()
        if text.isdigit():
            limit = min(limit, int(text))
    except OSError:
        pass
    return limit


def _bytes(size: int) -> str:
    for unit, scale in (("EB", 10**18), ("PB", 10**15), ("TB", 10**12), ("GB", 10**9), ("MB", 10**6), ("kB", 10**3)):
        if size >= scale:
            return f"{size / scale:.3g} {unit}"
    return f"{size} bytes"


def size_text(numbers: int) -> str:
    """``numbers`` float64 values and their bytes, for messages: "2e+10 numbers (160 GB)"."""
    count = f"{float(numbers):.2g}" if numbers >= 10**6 else str(numbers)
    return f"{count} numbers ({_bytes(8 * numbers)})"


#: Sizes (in float64) that check_memory does not probe: 512 kB (as the core's check_memory).
_SMALL = 1 << 16


def check_memory(what: str, holds: str, numbers: int, peak: int | None = None, advice: str = "") -> None:
    """Refuses, before any work, a run that would hold ``numbers`` float64 values in
    ``holds`` (and ``peak`` at its peak, when more) when that is more than can be
    allocated: ``ParameterError`` naming ``what`` (the arguments that size it) with
    the size. The limit is the machine's RAM and swap (or its cgroup's limit) and a
    probe (one allocation of that size, given back untouched), so that what fits is
    not refused."""
    peak = max(numbers, peak or 0)
    if peak <= _SMALL:
        return  # the common case: not worth a probe
    limit = _memory_limit()
    fits = limit is None or 8 * peak <= limit
    if fits and peak > 0:
        try:
            np.empty(peak, dtype=np.float64)  # not written: only asks for the address space
        except (MemoryError, ValueError, OverflowError):
            fits = False
    if fits:
        return
    more = f", {size_text(peak)} at its peak" if peak > numbers else ""
    machine = f" ({_bytes(limit)})" if limit is not None else ""
    raise ParameterError(f"{what}: too large: {holds} would hold {size_text(numbers)}{more}, more than this machine "
                         f"can allocate{machine}" + (f"; {advice}" if advice else ""))
