"""What the result classes share: their time axis, python-control's TimeResponseData,
saving (:func:`ilc.load_result`, in :mod:`ilc.loading`, reads it back), and their
short text and HTML summaries.

A saved result is one ``.npz`` file (``numpy.load`` reads it, no pickle): every array
of the result bit for bit, and a JSON description (``"config"``) of the result and of
the run that made it (plant, law, reference, x0, trials, alpha, disturbance, ...),
arrays referenced by name. Plants and laws are saved as their class and constructor
fields and rebuilt through their constructors (so they are checked again); a plant
of Python functions (``CallablePlant``, ``ControlPlant``) cannot be held by a file and
is given back to :func:`~ilc.load_result` as ``plant=``.
"""

from __future__ import annotations

import dataclasses
import html
import importlib
import json
from typing import Any

import numpy as np

from . import _validate
from .errors import ParameterError

#: The format tag of a saved result.
FORMAT = "ilc-result/1"


# --------------------------------------------------------------------------- time


def sample_time(plant: Any) -> float | None:
    """The plant's sampling interval in seconds (its ``dt``), or None when it has none
    (a CallablePlant, a LinearTimeVarying without ``dt``): time is then in samples."""
    if plant is None:
        return None
    dt = getattr(plant, "dt", None)
    return None if dt is None else float(dt)


def time_axis(plant: Any, n: int) -> np.ndarray:
    """t(k) = k dt for k = 0..n (k itself, dt = 1, when the plant has no dt)."""
    dt = sample_time(plant)
    k = np.arange(n + 1, dtype=float)
    return k if dt is None else k * dt


def time_label(plant: Any) -> str:
    return "time (samples)" if sample_time(plant) is None else "time (s)"


# --------------------------------------------------------------------------- python-control


def trial_index(name: str, trial: Any, trials: int) -> int:
    """A trial index in -T..T-1 (negative from the end), as a row of the result."""
    t = _validate.integer(name, trial, minimum=-_validate.MAX_INTEGER)
    if not -trials <= t < trials:
        raise ParameterError(f"{name}: trial {t} is outside 0..{trials - 1}")
    return t % trials


def timeresponse(time: np.ndarray, y: np.ndarray, u: np.ndarray, x: np.ndarray | None, output_labels: list[str],
                 input_labels: list[str], state_labels: list[str] | None, title: str) -> Any:
    """A ``control.TimeResponseData`` of one trial. The input gets python-control's
    n+1 columns by holding u(n-1) at k = n: u(n) never acts on the plant (eq. (1) runs
    k = 0..n-1 and y = A(k) x has no feedthrough), and a hold draws the zero-order
    hold the plant saw, with no step to a value that was never applied."""
    try:
        import control
    except ImportError:
        raise ImportError("to_timeresponse needs python-control: pip install 'ilc[control]'") from None
    inputs = np.concatenate([u, u[:, -1:]], axis=1)
    return control.TimeResponseData(
        np.array(time), np.array(y), states=None if x is None else np.array(x), inputs=inputs,
        output_labels=list(output_labels), input_labels=list(input_labels),
        state_labels=None if x is None else list(state_labels or []), title=title, issiso=False)


def from_timeresponse(name: str, response: Any, m: int, n: int) -> tuple[np.ndarray, np.ndarray, list[str], list[str]]:
    """The outputs (m, n+1) of a single-trace ``control.TimeResponseData``, its time
    points and its output and input labels."""
    if getattr(response, "ntraces", 0) not in (0, 1):
        raise _validate.DimensionError(f"{name}: a TimeResponseData of {response.ntraces} traces; record one trial at a time")
    time = _validate.array(f"{name}.time", response.time, None)
    if time.shape != (n + 1,):
        raise _validate.DimensionError(f"{name}: the TimeResponseData has {time.size} time points, the reference n+1 = {n + 1}")
    y = np.asarray(response.y)
    if y.ndim == 3:  # one trace
        y = y[:, 0, :]
    y = _validate.array(f"{name}.outputs", y, (m, n + 1), "(m, n+1), like the reference")
    return y, time, list(getattr(response, "output_labels", None) or []), list(getattr(response, "input_labels", None) or [])


# --------------------------------------------------------------------------- save and load


class _Unsaved(Exception):
    pass


def _encode(value: Any, arrays: dict[str, np.ndarray], where: str) -> Any:
    from .plants import Plant

    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, float)):
        return value if type(value) in (int, float) else (int(value) if isinstance(value, int) else float(value))
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        key = f"a{len(arrays)}"
        arrays[key] = value
        return {"array": key}
    if isinstance(value, tuple):
        return {"tuple": [_encode(v, arrays, f"{where}[{i}]") for i, v in enumerate(value)]}
    if isinstance(value, list):
        return [_encode(v, arrays, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict) and all(isinstance(k, str) for k in value):
        return {"dict": {k: _encode(v, arrays, f"{where}[{k!r}]") for k, v in value.items()}}
    if dataclasses.is_dataclass(value) and not isinstance(value, type) and type(value).__module__.startswith("ilc."):
        mark = len(arrays)
        try:
            fields = {f.name: _encode(getattr(value, f.name), arrays, f"{where}.{f.name}")
                      for f in dataclasses.fields(value) if f.init}
        except _Unsaved:
            if not isinstance(value, Plant):
                raise
            for key in [k for k in arrays if int(k[1:]) >= mark]:
                del arrays[key]
            return {"unsaved": repr(value), "plant": True}
        return {"class": f"{type(value).__module__}:{type(value).__qualname__}", "fields": fields}
    raise _Unsaved(f"{where} = {value!r}")


def _decode(tree: Any, arrays: Any, plant: Any, path: str, unsaved: Any = ()) -> Any:
    if isinstance(tree, list):
        return [_decode(v, arrays, plant, path, unsaved) for v in tree]
    if not isinstance(tree, dict):
        return tree
    if "array" in tree:
        return arrays[tree["array"]]
    if "tuple" in tree:
        return tuple(_decode(v, arrays, plant, path, unsaved) for v in tree["tuple"])
    if "dict" in tree:
        return {k: _decode(v, arrays, plant, path, unsaved) for k, v in tree["dict"].items()}
    if "unsaved" in tree:
        if plant is None or tree["unsaved"] not in unsaved:
            raise ParameterError(f"plant: the result saved in {path!r} ran {tree['unsaved']}, a plant of Python functions, "
                                 "which a file cannot hold; pass it: ilc.load_result(path, plant=...)")
        return plant
    module, _, name = tree["class"].partition(":")
    if not module.startswith("ilc."):
        raise ValueError(f"class {tree['class']!r} is not one of ilc's")
    cls: Any = importlib.import_module(module)  # then the class inside it
    for part in name.split("."):
        cls = getattr(cls, part)
    return cls(**{k: _decode(v, arrays, plant, path, unsaved) for k, v in tree["fields"].items()})


def _is_unsaved(tree: Any) -> bool:
    return isinstance(tree, dict) and "unsaved" in tree


def save(result: Any, path: Any) -> None:
    """See :meth:`ilc.LearningResult.save`."""
    _validate.path("path", path, "a file path")
    arrays: dict[str, np.ndarray] = {}
    data = {f.name: getattr(result, f.name) for f in dataclasses.fields(result)}
    run = data.pop("run", None)
    try:
        config = {"format": FORMAT, "kind": type(result).__name__, "result": _encode(data, arrays, "result"),
                  "run": _encode(run, arrays, "run")}
    except _Unsaved as exc:
        raise ParameterError(f"result: cannot be saved: {exc} cannot be held by a file") from None
    plants = [] if run is None else list(run.plants) if hasattr(run, "plants") else [run.plant]
    # The plants of Python functions, by repr: load_result(plant=...) stands for these only.
    config["unsaved_plants"] = sorted({repr(p) for p in plants + [data.get("plant")] if p is not None
                                       and _is_unsaved(_encode(p, {}, "plant"))})
    text = json.dumps(config, allow_nan=True)
    try:
        with open(path, "wb") as fh:  # np.savez(path) would append ".npz" to a name without it
            np.savez(fh, config=np.array(text), allow_pickle=False, **arrays)  # as load_result reads it
    except OSError as exc:
        raise ParameterError(f"path: cannot save the result to {str(path)!r}: {exc.strerror or exc}") from exc


# --------------------------------------------------------------------------- summaries


def _values(a: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.3g}" for v in np.asarray(a).ravel()) + "]"


def learning_summary(result: Any) -> list[tuple[str, str]]:
    plant = result.plant
    p, r, m = plant.dims
    dt = sample_time(plant)
    rows = [("plant", repr(plant)), ("trials", f"{result.trials} (experiments: {result.experiments})"),
            ("horizon", f"n = {result.horizon}" + (f", dt = {dt:g} s" if dt is not None else " (no dt: time in samples)")),
            ("signals", f"p = {p} states, r = {r} inputs, m = {m} outputs"),
            ("max|e| first trial", _values(result.max_abs_error[0])),
            ("max|e| last trial", _values(result.max_abs_error[-1])),
            ("outputs", ", ".join(plant.output_label(j) for j in range(m))),
            ("history", "kept (u, x, y, e)" if result.y is not None else "metrics only")]
    if result.saturated is not None and np.any(result.saturated):
        rows.append(("input limits", f"active in {int(np.count_nonzero(result.saturated))} trials"))
    if result.left_region is not None:
        rows.append(("left the region", result.left_region.message()))
    return rows


def batch_summary(result: Any) -> list[tuple[str, str]]:
    _, r, n = result.next_input.shape
    rows = [("realizations", f"{result.realizations} (from {result.first_realization})"), ("trials", str(result.trials)),
            ("horizon", f"n = {n}"),
            ("batch max|e| first trial", _values(result.batch_max_abs_error[0])),
            ("batch max|e| last trial", _values(result.batch_max_abs_error[-1])),
            ("per realization", "kept" if result.max_abs_error is not None else "batch maximum only"),
            ("vectorized", str(result.vectorized))]
    if result.run is not None:
        rows.insert(0, ("plant", repr(result.run.plants[0]) + (f" (and {len(result.run.plants) - 1} more)" if len(result.run.plants) > 1 else "")))
    return rows


def html_table(title: str, rows: list[tuple[str, str]]) -> str:
    body = "".join(f"<tr><th style='text-align:left'>{html.escape(k)}</th><td style='text-align:left'>{html.escape(v)}</td></tr>"
                   for k, v in rows)
    return f"<div><strong>{html.escape(title)}</strong><table>{body}</table></div>"
