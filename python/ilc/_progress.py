"""The progress bar of long runs (tqdm, an optional dependency: ``pip install
'ilc[progress]'``). A run draws it after each group of trials (see :mod:`ilc.log`)."""

from __future__ import annotations

import contextlib
import sys
from typing import Any, Callable, Iterator

from . import _validate


def _tqdm() -> Any:
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm


def available() -> bool:
    """Whether tqdm is installed."""
    return _tqdm() is not None


@contextlib.contextmanager
def progress_bar(shown: bool, total: int, unit: str, initial: int = 0) -> Iterator[Callable[[int], None]]:
    """A function ``update(completed)`` that moves a bar of ``total`` ``unit`` on
    stderr to ``completed``; with ``shown`` False it does nothing. A bar asked for
    without tqdm installed is a ``ParameterError`` naming ``progress``."""
    if not shown:
        yield _nothing
        return
    tqdm = _tqdm()
    if tqdm is None:
        raise _validate.ParameterError("progress: the progress bar needs tqdm (pip install 'ilc[progress]' or pip install tqdm)")
    bar = tqdm(total=total, initial=initial, unit=unit[:-1] if unit.endswith("s") else unit, file=sys.stderr,
               dynamic_ncols=True, leave=True)
    state = {"at": initial}

    def update(completed: int) -> None:
        if completed > state["at"]:
            bar.update(completed - state["at"])
            state["at"] = completed

    try:
        yield update
    finally:
        bar.close()


def _nothing(completed: int) -> None:
    pass
