"""Disturbances of a learning run (assumptions A4, A5)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from . import _validate


@dataclass(frozen=True, eq=False)
class Disturbance:
    """State disturbance w (A4), output disturbance v (A4) and initial-state error
    x_i(0) - x_d(0) (A5).

    Each is either drawn fresh every trial, uniformly from the Euclidean ball of radius
    ``b_w``, ``b_v`` or ``b_x0`` (the paper's norm; 0 means none), or given as an array:
    ``w`` of shape (p, n) used in every trial or (trials, p, n) one per trial; ``v`` of
    shape (m, n+1) or (trials, m, n+1); ``x0_error`` of shape (p,) or (trials, p).
    A given array replaces the draw of its signal, so its bound must be left at 0.
    Draws are reproducible from ``seed``: trial i's draw depends only on (seed, i).
    """

    b_w: float = 0.0
    b_v: float = 0.0
    b_x0: float = 0.0
    seed: int = 0
    w: Any = None
    v: Any = None
    x0_error: Any = None

    def __post_init__(self) -> None:
        for name in ("b_w", "b_v", "b_x0"):
            object.__setattr__(self, name, _validate.real(name, getattr(self, name), minimum=0.0))
        object.__setattr__(self, "seed", _validate.integer("seed", self.seed))
        for arr, bound in (("w", "b_w"), ("v", "b_v"), ("x0_error", "b_x0")):
            value = getattr(self, arr)
            if value is not None:
                if getattr(self, bound) != 0.0:
                    raise _validate.ParameterError(f"{arr}: given values and {bound} > 0 exclude each other")
                object.__setattr__(self, arr, _validate.array(arr, value))

    @classmethod
    def none(cls) -> "Disturbance":
        return cls()

    def _trials(self, start: int, count: int) -> "Disturbance":
        """The disturbance of trials start .. start+count-1 (given per-trial arrays sliced),
        for a run in groups of trials."""
        changes = {}
        for name, per_trial_ndim in (("w", 3), ("v", 3), ("x0_error", 2)):
            value = getattr(self, name)
            if value is not None and value.ndim == per_trial_ndim:
                changes[name] = value[start:start + count]
        return replace(self, **changes) if changes else self

    def _core_args(self, p: int, m: int, n: int, trials: int) -> dict[str, Any]:
        """The disturbance arguments of ``_core.learn``, time-major and shape-checked."""
        if self.w is None and self.v is None and self.x0_error is None:  # bounds only: nothing to check
            return {"seed": self.seed, "w": self.b_w or None, "v": self.b_v or None, "x0_error": self.b_x0 or None}
        out: dict[str, Any] = {"seed": self.seed}
        specs = (("w", "b_w", p, n), ("v", "b_v", m, n + 1))
        for name, bound, dim, steps in specs:
            value = getattr(self, name)
            if value is None:
                out[name] = getattr(self, bound) or None
            elif value.ndim == 2:
                out[name] = np.ascontiguousarray(_validate.array(name, value, (dim, steps)).T)
            else:
                a = _validate.array(name, value, (trials, dim, steps), "(trials, dim, time)")
                out[name] = np.ascontiguousarray(a.transpose(0, 2, 1))
        if self.x0_error is None:
            out["x0_error"] = self.b_x0 or None
        elif self.x0_error.ndim == 1:
            out["x0_error"] = _validate.array("x0_error", self.x0_error, (p,), "(p,)")
        else:
            out["x0_error"] = _validate.array("x0_error", self.x0_error, (trials, p), "(trials, p)")
        return out


#: No disturbance: the default of runs (immutable, so one instance serves all).
NO_DISTURBANCE = Disturbance()
