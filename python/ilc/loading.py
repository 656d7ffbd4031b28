"""Loading a saved result (:func:`load_result`, ``ilc.load_result``): above both result
classes, which :mod:`ilc.results` (what they share, saving included) cannot import
without a circle. The file's format is :mod:`ilc.results`'s."""

from __future__ import annotations

import json
import warnings
import zipfile
from typing import Any

import numpy as np

from . import _validate
from .batch import BatchResult
from .errors import ParameterError
from .learning_result import LearningResult
from .plants import Plant
from .results import FORMAT, _decode


def load_result(path: Any, plant: Any = None) -> Any:
    """A result saved by ``result.save(path)``, equal to it: the same plant and run
    (rebuilt from their description) and every array bit for bit. ``plant``: the plant,
    when it is one of Python functions (a file cannot hold them); otherwise not needed.
    A missing, damaged or foreign file is a :class:`~ilc.ParameterError` naming
    ``path``."""
    _validate.path("path", path, "a file path")
    if plant is not None:
        _validate.instance("plant", plant, Plant, "an ilc plant")
    where = str(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        config = json.loads(str(arrays.pop("config")[()]))
        if config.get("format") != FORMAT:
            raise ValueError(f"format {config.get('format')!r}, expected {FORMAT!r}")
    except FileNotFoundError:
        raise ParameterError(f"path: no such file: {where!r}") from None
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise ParameterError(f"path: {where!r} is not a saved ilc result (damaged or another file): {exc}") from None
    try:
        with warnings.catch_warnings():  # the warnings of the original run were given when it ran
            warnings.simplefilter("ignore")
            unsaved = config.get("unsaved_plants", [])
            if len(unsaved) > 1:
                raise ParameterError(f"plant: the result saved in {where!r} ran {len(unsaved)} plants of Python functions "
                                     f"({', '.join(unsaved)}), which a file cannot hold; it cannot be loaded")
            fields = _decode(config["result"], arrays, plant, where, unsaved)
            run = _decode(config["run"], arrays, plant, where, unsaved)
        cls = {"LearningResult": LearningResult, "BatchResult": BatchResult}[config["kind"]]
        result = cls(**fields)
    except ParameterError as exc:
        if str(exc).startswith("plant:"):
            raise
        raise ParameterError(f"path: {where!r} holds a result that cannot be rebuilt: {exc}") from None
    except (KeyError, TypeError, ValueError, AttributeError, ImportError) as exc:
        raise ParameterError(f"path: {where!r} is not a saved ilc result (damaged or another file): {exc!r}") from None
    object.__setattr__(result, "run", run)
    return result
