"""Condition (4): ``||I - L(k) A(k+1) B(x, k)|| <= rho < 1`` (spectral norm), and the
rank part of assumption A3, evaluated by the Rust core."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _core, _validate
from .law import LearningLaw
from .plants import Plant


@dataclass(frozen=True)
class ConditionReport:
    """``rho``: the largest ||I - L(k) A(k+1) B(x(k), k)|| over k = 0..n-1 at the given
    states, reached at ``worst_step``. ``exact`` is True when B does not depend on x:
    then ``rho`` is the sup of condition (4) over all states; otherwise it is an estimate
    along the given states. ``min_singular_value``: the smallest singular value of
    A(k+1) B(x(k), k) over k (0 when A3's full rank fails). ``zero_step``: the first k
    where A(k+1) B(x(k), k) = 0 (then u(k) does not move y(k+1): the relative degree is
    above 1, and law (3) must pair u(k) with a later error), or None."""

    rho: float
    worst_step: int
    exact: bool
    min_singular_value: float
    zero_step: int | None = None

    @property
    def holds(self) -> bool:
        return self.rho < 1.0 and self.min_singular_value > 0.0

    def describe(self) -> str:
        kind = "exact: B does not depend on x" if self.exact else "estimate along the given states"
        return f"condition (4): rho = {self.rho:.6g} ({kind}); {verdict(self.rho)}"


def verdict(rho: float) -> str:
    """What condition (4)'s rho says, in words: it governs the limit, not the way there."""
    if rho < 1.0:
        return "rho < 1: converges in the limit (the transient on the way is not bounded by rho)"
    return "rho >= 1: condition (4) FAILS, convergence is not guaranteed"


def condition_rho(plant: Plant, law: LearningLaw, states: Any) -> ConditionReport:
    """Condition (4) along a state trajectory of shape (p, n+1): x(k) for k = 0..n-1 is
    used with A(k+1), for a horizon of n steps."""
    _validate.instance("plant", plant, Plant, "an ilc plant")
    _validate.instance("law", law, LearningLaw, "an ilc.LearningLaw")
    p, r, m = plant.dims
    x = _validate.array("states", states, (p, None), "(p, n+1)")
    n = x.shape[1] - 1
    if n < 1:
        raise _validate.DimensionError(f"states: needs at least 2 time steps, got shape {x.shape}")
    if law.shape != (r, m):
        raise _validate.DimensionError(f"learning_gain: expected (r, m) = {(r, m)} for this plant, got {law.shape}")
    out = _core.condition_rho(plant._native(), law.checked_gain(n), np.ascontiguousarray(x.T), n)
    return ConditionReport(**out)


def _at_start(plant: Plant, gain: np.ndarray | None, x0: np.ndarray, n: int) -> tuple[float | None, int | None]:
    """Condition (4) as a run or a batch checks it before its first trial, in one
    evaluation by the core over k = 0..n-1 at x0 (exact where B does not depend on x):
    (rho of ``gain``, or None without one; the first k where A(k+1) B(x0, k) = 0, or
    None: relative degree 1 there). Raises :class:`~ilc.IlcError` for a plant that the
    core refuses (the run itself then reports it, with its trials). Internal: the
    arguments are the run's, already checked."""
    _, r, m = plant.dims
    report = _core.condition_rho_at_start(plant._native(), np.zeros((r, m)) if gain is None else gain, x0, n)
    return (None if gain is None else report["rho"]), report["zero_step"]
