"""The dicts the Rust core (``ilc._core``) returns, as TypedDicts: the keys and value
types ``_core.pyi`` promises. A real module (not only the stub) so that the tests can
check every key against what the core gives (tests/test_core_types.py).

Arrays are time-major, as everywhere at this boundary: a signal (time, dim), a history
(trial, time, dim). A ``NotRequired`` key is there only in the case its comment names.
"""

from typing import NotRequired, TypedDict

import numpy as np
import numpy.typing as npt

_F = npt.NDArray[np.float64]
_I = npt.NDArray[np.int64]


class LearnOutput(TypedDict):
    """``learn``: a learning run's T trials (and a stopped run's ``partial``)."""

    max_abs_error: _F  # (T, m)
    sup_norm_error: _F  # (T,)
    alpha_norm_error: _F  # (T,)
    error_norm: _F  # (T,)
    experiments: int
    next_input: _F  # (n, r)
    saturated: _I  # (T,)
    # with keep_history:
    u: NotRequired[_F]  # (T, n, r)
    x: NotRequired[_F]  # (T, n+1, p)
    y: NotRequired[_F]  # (T, n+1, m)
    e: NotRequired[_F]  # (T, n+1, m)
    # with a region the state left: (trial, step, state, value, lower, upper)
    left_region: NotRequired[tuple[int, int, int, float, float, float]]


class BatchOutput(TypedDict):
    """``learn_batch`` and ``learn_batch_vectorized``: B realizations of T trials."""

    batch_max_abs_error: _F  # (T, m)
    max_abs_error: _F | None  # (B, T, m) with per_realization, else None
    next_input: _F  # (B, n, r)
    vectorized: bool
    saturated: _I  # (T,)


class ConditionOutput(TypedDict):
    """``condition_rho``: condition (4) along states."""

    rho: float
    worst_step: int
    exact: bool
    min_singular_value: float
    zero_step: int | None


class RegionConditionOutput(TypedDict):
    """``condition_over_region``: condition (4) sampled over a box of states."""

    rho: float
    worst_step: int
    worst_state: _F  # (p,)
    min_singular_value: float


class PlantConstantsOutput(TypedDict):
    """``plant_constants``: the plant's constants of the proof and b_L of the gain."""

    b_L: float
    b_A: float
    b_B: float
    c_f: float
    c_B: float
    exact: bool


class InversionOutput(TypedDict):
    """``invert_reference``: u_d, x_d from y_d (or law (3)'s rest point)."""

    u: _F  # (n, r)
    x: _F  # (n+1, p)
    residual: _F  # (n+1, m)
    max_residual: float
    amplification: float
    worst_step: int


class TheoryBoundsOutput(TypedDict):
    """``theory_bounds``: h1, h2, b1, the admissible alphas, and the bounds at alpha."""

    h1: float
    h2: float
    b1: float
    alpha_floor: float
    alpha_min: float | None
    alpha_best: float | None
    # when there is an alpha (given, or alpha_best):
    alpha: NotRequired[float]
    s: NotRequired[float]
    rho_hat: NotRequired[float]
    eps: NotRequired[float]
    bound_du_alpha: NotRequired[float]
    bound_dx_alpha: NotRequired[float]
    bound_dy_alpha: NotRequired[float]
    bound_du_sup: NotRequired[float]
    bound_dx_sup: NotRequired[float]
    bound_dy_sup: NotRequired[float]


class LiftedAnalysisOutput(TypedDict):
    """``lifted_analysis``: the lifted view of law (3) along a trajectory."""

    sigma_max: float
    spectral_radius: float
    power_norms: _F  # (max_power + 1,)
    peak_norm: float
    peak_power: int
    refined_powers: list[int]
    # with initial_error:
    predicted_input_error: NotRequired[_F]  # (max_power + 1,)
