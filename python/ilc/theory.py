"""The theory of the paper, computed: condition (4), the constants of the proof, the
robustness bounds (13)-(20), reachability of the reference (A1), gain design, and,
beyond the paper, the lifted view of law (3) along a trajectory.

All the numerics run in the Rust core; this module gathers them into results that say
what is exact and what is an estimate.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from . import _core, _validate
from ._core_types import InversionOutput
from .condition import ConditionReport, condition_rho
from .disturbance import Disturbance
from .errors import ParameterError
from .law import LearningLaw
from .norms import alpha_norm
from .plants import Plant, _units_of
from .learning_result import LearningResult
# The warnings, by their documented names (ilc.theory.ConditionWarning, ...).
from .warning_types import ConditionWarning, FilterWarning, ReachabilityWarning, RegionWarning, TransientWarning


# --------------------------------------------------------------------------- A1


@dataclass(frozen=True, eq=False)
class Inversion:
    """A trajectory computed from a reference: ``u`` (r, n), ``x`` (p, n+1), and the
    ``residual`` y_d - A(k) x(k) (m, n+1), with its largest norm ``max_residual`` at
    ``worst_step``. ``amplification``: the largest factor by which the inversion itself
    magnifies a deviation of the state between two steps (linearised inverse dynamics,
    estimated along one direction; inf where the inverse dynamics overflow, NaN where a
    Jacobian was NaN: unknown). Far above 1
    (:attr:`unstable`: unstable inverse or zero dynamics) the computed trajectory
    drifts from the exact one by round-off magnified this much, so a residual says
    nothing about reachability. ``reference_scale``: the largest |y_d| entry, which
    sets the round-off a residual is compared with."""

    u: np.ndarray = field(repr=False)
    x: np.ndarray = field(repr=False)
    residual: np.ndarray = field(repr=False)
    max_residual: float
    worst_step: int
    amplification: float = 1.0
    reference_scale: float = 1.0

    @property
    def unstable(self) -> bool:
        """The inversion magnifies deviations more than 1e6-fold (round-off of 1e-16
        then reaches 1e-10 of the state)."""
        return self.amplification > 1e6

    def reachable(self, tol: float = 1e-9) -> bool:
        """Whether the reference is produced by ``u`` from x_d(0) (A1), up to round-off:
        max_residual <= tol max(1, reference_scale), a tolerance relative to the
        reference's size (an open-loop unstable plant's reference of 1e9 carries
        round-off of 1e-7)."""
        return self.max_residual <= _validate.real("tol", tol, minimum=0.0) * max(1.0, self.reference_scale)

    @classmethod
    def _from(cls, d: InversionOutput, reference: np.ndarray) -> "Inversion":
        return cls(u=d["u"].T, x=d["x"].T, residual=d["residual"].T, max_residual=d["max_residual"], worst_step=d["worst_step"],
                   amplification=d["amplification"], reference_scale=float(np.abs(reference).max()))

    def summary(self, units: tuple[float, str] = (1.0, "")) -> str:
        """One line on reachability (A1) that keeps "reachable" for what it means; the
        residual times ``units``' factor and labelled with its units (a plant's
        ``norm_units()``)."""
        factor, unit = units
        head = f"inversion residual {factor * self.max_residual:.3g}{' ' + unit if unit else ''}"
        if self.reachable() and self.unstable:
            return head + (f" (reachable; but the inversion is unstable, it magnifies a deviation {self.amplification:.3g}-fold: "
                           "u_d, x_d and b_ud may be far from the exact ones)")
        if self.reachable():
            return head + " (reachable)"
        if self.unstable:
            return (head + f" at k = {self.worst_step}: undecided, the inversion is unstable (it magnifies a deviation "
                    f"{self.amplification:.3g}-fold: unstable inverse dynamics), so the residual may be its round-off")
        return head + f" at k = {self.worst_step}: NOT reachable"


def _plant_law(plant: Any, *law: Any) -> None:
    """Type checks of a plant and, when given, a law."""
    _validate.instance("plant", plant, Plant, "an ilc plant")
    for one in law:
        _validate.instance("law", one, LearningLaw, "an ilc.LearningLaw")


def _checked(plant: Plant, reference: Any, x0: Any) -> tuple[np.ndarray, np.ndarray]:
    _plant_law(plant)
    p, r, m = plant.dims
    ref = _validate.array("reference", reference, (m, None), "(m, n+1)")
    if ref.shape[1] < 2:
        raise _validate.DimensionError(f"reference: needs at least 2 time steps, got shape {ref.shape}")
    return ref, _validate.array("x0", x0, (p,), "(p,)")


def invert_reference(plant: Plant, reference: Any, x0: Any) -> Inversion:
    """u_d and x_d from y_d, by least-squares inversion of the plant step by step:
    u_d(k) = (A(k+1) B)^+ (y_d(k+1) - A(k+1) f(x_d(k), k)). A zero residual means the
    reference is reachable (A1); otherwise it cannot be tracked exactly. Raises
    ``ParameterError`` when A(k+1) B has no full column rank (A3); where it is zero
    because the plant's relative degree is above 1, the error says so and what to do."""
    ref, x0 = _checked(plant, reference, x0)
    try:
        return Inversion._from(_core.invert_reference(plant._native(), np.ascontiguousarray(ref.T), x0), ref)
    except ParameterError as err:
        if "no full column rank" not in str(err):
            raise
        raise ParameterError(_relative_degree_advice(plant, x0, ref.shape[1] - 1) or str(err)) from err


def _relative_degree_advice(plant: Plant, x0: np.ndarray, n: int) -> str | None:
    """Where A(k+1) B = 0 along the trial from x0 with u = 0 (relative degree d > 1): what
    that means and the two fixes, as a message; None when the relative degree is 1."""
    from .law import relative_degree_of

    r = plant.dims[1]
    try:
        d = relative_degree_of(plant, x0, np.zeros((r, n)))
    except ParameterError:
        return None
    if d == 1:
        return None
    return (f"plant: relative degree {d}: A(k+1) B(x, k) = 0, so u(k) first moves the output at k + {d}, not k + 1 "
            f"(the position of a mechanical system measured, not its rate). The paper's theory, condition (4) and "
            f"assumption A3 need relative degree 1. Measure a rate (an output row of A with A(k+1) B != 0), or "
            f"pair u(k) with e(k+{d}): ilc.LearningLaw(gain, relative_degree={d}) (found by itself when left None), "
            f"checked by ilc.checks.check_law")


def law_rest_point(plant: Plant, law: LearningLaw, reference: Any, x0: Any) -> Inversion:
    """Where law (3) comes to rest: the input with L(k) e(k+1) = 0 for every k. Its
    ``residual`` is the error floor to expect when the reference is not reachable (zero
    when it is). If the run converges, it converges to this point."""
    _plant_law(plant, law)
    ref, x0 = _checked(plant, reference, x0)
    n = ref.shape[1] - 1
    out = _core.invert_reference(plant._native(), np.ascontiguousarray(ref.T), x0, law.checked_gain(n))
    return Inversion._from(out, ref)


@dataclass(frozen=True, eq=False)
class ReachableReference:
    """A reference the plant can produce, from a desired profile of some of its outputs
    (:func:`reachable_reference`). ``reference`` (m, n+1): every output, A(k) x_d(k), for
    a run; ``x0`` (p,): its x_d(0); ``states`` (p, n+1) and ``inputs`` (r, n): x_d and
    u_d; ``residual`` (q, n+1): the desired selected outputs minus those produced (zero
    from k = d on where they can be followed; before that x_d(0) fixes them);
    ``relative_degree`` d of the selected outputs."""

    reference: np.ndarray = field(repr=False)
    x0: np.ndarray = field(repr=False)
    states: np.ndarray = field(repr=False)
    inputs: np.ndarray = field(repr=False)
    residual: np.ndarray = field(repr=False)
    max_residual: float
    relative_degree: int

    def reachable(self, tolerance: float = 1e-9) -> bool:
        """Whether the desired profile is followed exactly (max residual below
        ``tolerance`` times max(1, its largest value))."""
        scale = max(1.0, float(np.abs(self.reference).max()))
        return self.max_residual <= tolerance * scale


def reachable_reference(plant: Plant, desired: Any, x0: Any, outputs: Any = None) -> ReachableReference:
    """Beyond the paper: a reference ``plant`` can produce, from ``desired`` (q, n+1),
    the profile of the outputs ``outputs`` (q indices into y; None: all m), as
    ``SingleLink.reference()`` does for the paper's plant, so that a run's error can go to
    zero (A1). The desired position of a mechanical system is enough: with d the relative
    degree of the selected outputs (2 for a position driven by a force), u(k) makes them
    follow desired(k+d), Newton's method on the plant's d-step map, and the other outputs
    (the rate) are what the model gives. ``x0`` is adjusted to the desired start: the
    least change that makes A_sel(0) x0 = desired(:, 0). The residual says what cannot be
    followed (a profile that starts off x0's outputs before k = d, or more selected
    outputs than inputs: the least-squares closest)."""
    _plant_law(plant)
    p, r, m = plant.dims
    rows = list(range(m)) if outputs is None else [
        _validate.integer("outputs", j, minimum=0) for j in np.atleast_1d(np.asarray(outputs, dtype=object))]
    if any(j >= m for j in rows) or len(set(rows)) != len(rows) or not rows:
        raise ParameterError(f"outputs: expected distinct indices of the plant's {m} outputs, got {outputs!r}")
    want = _validate.array("desired", desired, (len(rows), None), "(q, n+1) for the q selected outputs")
    if want.shape[1] < 2:
        raise _validate.DimensionError(f"desired: needs at least 2 time steps, got shape {want.shape}")
    x = _validate.array("x0", x0, (p,), "(p,)")
    a0 = plant.output_matrix(0)[rows]
    x = x + np.linalg.pinv(a0) @ (want[:, 0] - a0 @ x)

    def build(x: np.ndarray) -> tuple:
        return _core.reachable_reference(plant._native(), np.ascontiguousarray(want.T), rows, np.ascontiguousarray(x))

    u, states, y, residual, worst, d = build(x)
    if d > 1:
        # no input moves the selected outputs before k = d: x_d(0) must give them
        x = _start_for(plant, rows, want[:, :d], x)
        u, states, y, residual, worst, d = build(x)
    return ReachableReference(reference=y.T, x0=x, states=states.T, inputs=u.T, residual=residual.T,
                              max_residual=float(worst), relative_degree=int(d))


def _start_for(plant: Plant, rows: list[int], first: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The least change of x0 whose unforced outputs ``rows`` at k = 0..d-1 are
    ``first`` (q, d): Gauss-Newton with a finite-difference Jacobian of that map (linear
    for a linear plant: one step), min-norm steps."""
    r = plant.dims[1]
    d = first.shape[1]
    target = first.T.ravel()

    def outputs(x: np.ndarray) -> np.ndarray:
        xs, _ = plant.rollout(x, np.zeros((r, d - 1)))
        return np.concatenate([plant.output_matrix(k)[rows] @ xs[:, k] for k in range(d)])

    for _ in range(20):
        miss = target - outputs(x)
        if np.abs(miss).max() <= 1e-14 * max(1.0, float(np.abs(target).max())):
            break
        steps = 1e-7 * np.maximum(1.0, np.abs(x))
        base = outputs(x)
        jac = np.column_stack([(outputs(x + h * e) - base) / h for h, e in zip(steps, np.eye(x.size))])
        x = x + np.linalg.pinv(jac) @ miss
    return x


# --------------------------------------------------------------------------- gain


def inverse_gain(plant: Plant, states: Any, gamma: float) -> LearningLaw:
    """The time-varying gain L(k) = gamma (A(k+1) B(x(k), k))^+ along states (p, n+1).
    Where B does not depend on x it gives rho = |1 - gamma| in condition (4) for all x;
    otherwise along the given states."""
    _plant_law(plant)
    p, _, _ = plant.dims
    x = _validate.array("states", states, (p, None), "(p, n+1)")
    n = x.shape[1] - 1
    if n < 1:
        raise _validate.DimensionError(f"states: needs at least 2 time steps, got shape {x.shape}")
    gamma = _validate.real("gamma", gamma)
    return LearningLaw(_core.inverse_gain(plant._native(), np.ascontiguousarray(x.T), n, gamma))


# --------------------------------------------------------------------------- (4) over a box


@dataclass(frozen=True, eq=False)
class RegionCondition:
    """Condition (4) sampled over a box of states and every k: the largest value found
    (an estimate: the sup over the box may be larger), at ``worst_step`` and
    ``worst_state``; ``min_singular_value`` of A(k+1) B(x, k) found (A3)."""

    rho: float
    worst_step: int
    worst_state: np.ndarray
    min_singular_value: float


def condition_over_region(plant: Plant, law: LearningLaw, horizon: int, lower: Any, upper: Any,
                          samples: int = 256, seed: int = 0) -> RegionCondition:
    """Condition (4) over the box lower <= x <= upper (its corners, then uniform samples)."""
    _plant_law(plant, law)
    p, r, m = plant.dims
    n = _validate.integer("horizon", horizon, minimum=1)
    lo = _validate.array("lower", lower, (p,), "(p,)")
    hi = _validate.array("upper", upper, (p,), "(p,)")
    out = _core.condition_over_region(plant._native(), law.checked_gain(n), n, lo, hi,
                                      _validate.integer("samples", samples, minimum=1), _validate.integer("seed", seed))
    return RegionCondition(**out)


# --------------------------------------------------------------------------- constants, bounds


@dataclass(frozen=True)
class ProofConstants:
    """The constants of the proof (docs/theory.md, "The constants of the proof").
    ``exact`` is True when every one is a closed form or exact computation valid for all
    x; False when some are estimates over a region of states. ``region``: that box
    (lower, upper), the one given or the default around x_d, also where only rho is
    estimated over it (B depends on x); None when nothing is (the guarantees then hold
    for every x). Pass it on to a run (``LearningRun(..., region=...)``) to learn
    whether the run's states stay where the guarantees were estimated."""

    rho: float
    b_L: float
    b_A: float
    b_B: float
    c_f: float
    c_B: float
    b_ud: float
    b_w: float
    b_v: float
    b_x0: float
    n: int
    exact: bool
    region: tuple[np.ndarray, np.ndarray] | None = field(default=None, compare=False, repr=False)

    def bounds(self, alpha: float | None = None) -> "Bounds":
        """The bounds at ``alpha``; by default at the alpha that minimises the sup-norm
        form of bound (20). Raises ``ParameterError`` when rho_hat(alpha) >= 1 or
        alpha <= max(1, h1)."""
        d = {f.name: (_validate.integer("n", self.n, minimum=1) if f.name == "n" else _validate.real(f.name, getattr(self, f.name)))
             for f in fields(self) if f.name not in ("exact", "region")}
        if alpha is not None:
            alpha = _validate.real("alpha", alpha)
        out = _core.theory_bounds(d, alpha)
        if "alpha" not in out:
            raise ParameterError(
                f"rho: condition (4) gives rho = {self.rho:.6g} >= 1, so no alpha makes rho_hat < 1: the theorem gives no bound"
            )
        return Bounds(**out)


@dataclass(frozen=True)
class Bounds:
    """h1, h2, b1 of (6); the admissible alphas (> ``alpha_floor`` = max(1, h1); rho_hat
    < 1 from ``alpha_min`` on; ``alpha_best`` minimises alpha^n times bound (20)); and at
    ``alpha``: s, rho_hat (14), eps (13), the limsup bounds (15), (18), (20) in the
    alpha-norm (``bound_*_alpha``) and in the sup-norm (``bound_*_sup``, times alpha^n)."""

    h1: float
    h2: float
    b1: float
    alpha_floor: float
    alpha_min: float | None
    alpha_best: float | None
    alpha: float
    s: float
    rho_hat: float
    eps: float
    bound_du_alpha: float
    bound_dx_alpha: float
    bound_dy_alpha: float
    bound_du_sup: float
    bound_dx_sup: float
    bound_dy_sup: float


def disturbance_bounds(disturbance: Disturbance) -> tuple[float, float, float]:
    """(b_w, b_v, b_x0): the radii of generated noise, or the largest norms of given
    arrays (per time step, over all trials)."""
    _validate.instance("disturbance", disturbance, Disturbance, "an ilc.Disturbance")
    for name, ndims in (("w", (2, 3)), ("v", (2, 3)), ("x0_error", (1, 2))):
        a = getattr(disturbance, name)
        if a is not None and (a.ndim not in ndims or a.size == 0):
            raise _validate.DimensionError(f"disturbance.{name}: expected a non-empty {' or '.join(f'{d}-D' for d in ndims)} array, got shape {a.shape}")

    def given(a: np.ndarray | None, bound: float, axis: int) -> float:
        return bound if a is None else float(np.linalg.norm(a, axis=axis).max())

    w_axis = 0 if disturbance.w is None or disturbance.w.ndim == 2 else 1
    v_axis = 0 if disturbance.v is None or disturbance.v.ndim == 2 else 1
    x_axis = 0 if disturbance.x0_error is None or disturbance.x0_error.ndim == 1 else 1
    return (given(disturbance.w, disturbance.b_w, w_axis), given(disturbance.v, disturbance.b_v, v_axis),
            given(disturbance.x0_error, disturbance.b_x0, x_axis))


def _check_given_disturbance(d: Any, p: int, r: int, m: int, n: int) -> None:
    """Given disturbance arrays must fit the plant and the horizon, as in a run."""
    _validate.instance("disturbance", d, Disturbance, "an ilc.Disturbance")
    for name, shape in (("w", (p, n)), ("v", (m, n + 1)), ("x0_error", (p,))):
        a = getattr(d, name)
        if a is not None and not (a.shape == shape or (a.ndim == len(shape) + 1 and a.shape[0] >= 1 and a.shape[1:] == shape)):
            raise _validate.DimensionError(f"disturbance.{name}: expected shape {shape} or (trials, {', '.join(map(str, shape))}), got {a.shape}")


def proof_constants(plant: Plant, law: LearningLaw, reference: Any, x0: Any,
                    disturbance: Disturbance | None = None, region: tuple[Any, Any] | None = None,
                    samples: int = 256, seed: int = 0) -> tuple[ProofConstants, Inversion, ConditionReport | RegionCondition]:
    """The constants of the proof for a plant, law and reference, with the inversion
    that gives u_d (hence b_ud) and the condition (4) evaluation that gives rho.

    For the built-in single-link and linear plants every constant is exact. For every
    other plant (expression, Python functions, python-control, the two-link arm) c_f,
    b_B and c_B are estimated over ``region`` = (lower, upper) corners of a box of states
    (default: the box around x_d, widened by 10% of its size plus 0.1 in every
    coordinate), and ``exact`` is False; rho too where B depends on x (where it does not,
    condition (4) is exact along any states).
    """
    _plant_law(plant, law)
    ref, x0 = _checked(plant, reference, x0)
    n = ref.shape[1] - 1
    gain = law.checked_gain(n)
    samples = _validate.integer("samples", samples, minimum=1)
    seed = _validate.integer("seed", seed)
    disturbance = Disturbance() if disturbance is None else disturbance
    _check_given_disturbance(disturbance, *plant.dims, n)
    p = plant.dims[0]
    if region is not None:
        region = _validate.region(region, p)
    inv = invert_reference(plant, ref, x0)
    native = plant._native()
    state_dependent = native.input_matrix_depends_on_state
    # Closed-form constants only for the built-in single link and linear plants; the
    # others are estimated over a box (the core ignores the box for the closed forms).
    if region is None:
        lo, hi = inv.x.min(axis=1), inv.x.max(axis=1)
        pad = 0.1 * (hi - lo) + 0.1
        region = _validate.region((lo - pad, hi + pad), p, "region (around x_d)")
    lo, hi = region
    pc = _core.plant_constants(native, gain, n, lo, hi, samples, seed)
    along = condition_rho(plant, law, inv.x)
    cond: ConditionReport | RegionCondition = along
    rho = along.rho
    if state_dependent:
        over = condition_over_region(plant, law, n, lo, hi, samples, seed)
        if over.rho > rho:
            cond, rho = over, over.rho
    b_w, b_v, b_x0 = disturbance_bounds(disturbance)
    b_ud = float(np.linalg.norm(inv.u, axis=0).max())
    constants = ProofConstants(
        rho=rho, b_L=pc["b_L"], b_A=pc["b_A"], b_B=pc["b_B"], c_f=pc["c_f"], c_B=pc["c_B"], b_ud=b_ud,
        b_w=b_w, b_v=b_v, b_x0=b_x0, n=n, exact=bool(pc["exact"] and along.exact),
        region=region if state_dependent or not pc["exact"] else None,
    )
    if rho >= 1.0:
        warnings.warn(f"condition (4) fails: rho = {rho:.6g} >= 1", ConditionWarning, stacklevel=2)
    if not (along.min_singular_value > 0.0):
        warnings.warn("assumption A3 fails: A(k+1) B(x, k) has no full rank", ConditionWarning, stacklevel=2)
    return constants, inv, cond


# --------------------------------------------------------------------------- measured


def measured_alpha_norms(result: Any, inversion: Inversion, alpha: float) -> dict[str, np.ndarray]:
    """Per trial, the alpha-norms of u_d - u_i (k = 0..n-1), x_d - x_i and y_d - y_i
    (k = 0..n): the quantities bounded by (15), (18) and (20) (keys ``du_alpha``,
    ``dx_alpha``, ``dy_alpha``), and the same in the sup-norm (``du_sup``, ...).
    Needs the history."""
    _validate.instance("result", result, LearningResult, "an ilc.LearningResult")
    _validate.instance("inversion", inversion, Inversion, "an Inversion")
    if result.u is None:
        raise ParameterError("keep_history: the measured alpha-norms need the run's history (keep_history=True)")
    alpha = _validate.real("alpha", alpha, minimum=1.0)
    if inversion.u.shape != result.u.shape[1:] or inversion.x.shape != result.x.shape[1:]:
        raise _validate.DimensionError(f"inversion: u {inversion.u.shape} and x {inversion.x.shape} do not match the run's "
                                       f"u {result.u.shape[1:]} and x {result.x.shape[1:]}")
    out = {}
    for name, a in (("alpha", alpha), ("sup", 1.0)):
        out["du_" + name] = np.array([alpha_norm(inversion.u - u, a) for u in result.u])
        out["dx_" + name] = np.array([alpha_norm(inversion.x - x, a) for x in result.x])
        out["dy_" + name] = np.array([alpha_norm(e, a) for e in result.e])
    return out


# --------------------------------------------------------------------------- lifted view


@dataclass(frozen=True, eq=False)
class LiftedReport:
    """Law (3) linearised along a trajectory, du_{i+1} = M du_i with M = I - L P.

    ``spectral_radius``: of M, i.e. the largest spectral radius of I - L(k) A(k+1) B
    (the asymptotic rate; the paper's condition (4) bounds the norm of these blocks).
    ``sigma_max``: ||M||_2; below 1 the input error falls monotonically trial by trial.
    ``power_norms``: lower bounds of ||M^j||_2 for j = 0..max_power, the worst growth
    of the input error over all initial errors (the learning transient); ``peak_norm``
    and ``peak_power`` their maximum. They cost time linear in max_power and in n: eight
    directions (M's top right singular vector and random ones) are followed through the
    powers, and at the peak a Lanczos estimate replaces the bound (``refined_powers``,
    the powers where it ran; exact once ``iterations`` >= n r, and every power's bound
    is exact when n r <= 8). ``predicted_input_error``: ||M^j du_0|| for a given initial
    input error du_0 (exact up to rounding for the linearisation)."""

    sigma_max: float
    spectral_radius: float
    power_norms: np.ndarray = field(repr=False)
    peak_norm: float
    peak_power: int
    refined_powers: tuple[int, ...] = ()
    predicted_input_error: np.ndarray | None = field(default=None, repr=False)

    @property
    def monotonic(self) -> bool:
        return self.sigma_max < 1.0


def lifted_analysis(plant: Plant, law: LearningLaw, states: Any, inputs: Any, max_power: int = 30,
                    iterations: int = 30, initial_input_error: Any = None, seed: int = 0) -> LiftedReport:
    """The lifted view of law (3) along states (p, n+1) and inputs (r, n), without forming
    P: products with P and P^T are forward and adjoint sweeps of the linearised plant, so
    memory and time per product grow linearly with the horizon."""
    _plant_law(plant, law)
    p, r, m = plant.dims
    u = _validate.array("inputs", inputs, (r, None), "(r, n)")
    n = u.shape[1]
    x = _validate.array("states", states, (p, n + 1), "(p, n+1)")
    du0 = None
    if initial_input_error is not None:
        du0 = np.ascontiguousarray(_validate.array("initial_input_error", initial_input_error, (r, n), "(r, n)").T)
    out = _core.lifted_analysis(
        plant._native(), np.ascontiguousarray(x.T), np.ascontiguousarray(u.T), law.checked_gain(n),
        _validate.integer("max_power", max_power, minimum=1), _validate.integer("iterations", iterations, minimum=1),
        _validate.integer("seed", seed), du0,
    )
    return LiftedReport(out["sigma_max"], out["spectral_radius"], out["power_norms"], out["peak_norm"], out["peak_power"],
                        tuple(out["refined_powers"]), out.get("predicted_input_error"))


@dataclass(frozen=True, eq=False)
class Transient:
    """The errors law (3) is predicted to give over a run's trials, before it runs: from
    this run's actual first error (the plant's first trial from x0 with u0, without
    disturbance), e_{j+1} = e_j - P z_j with z_j(k) = L(k) e_j(k+d) (d the relative
    degree) and P the lifted plant linearised along ``along``: "rest point", the
    trajectory law (3) comes to rest on (x_d for a reachable reference;
    ``theory.law_rest_point``), or "first trial" where that does not exist (d > 1, or
    L A B singular) or its inversion is unstable. Exact for a linear plant without
    disturbance, a linear prediction for a nonlinear one (on the paper's single link:
    1.57, 1.68, 1.36, 0.56 rad against 1.57, 1.58, 1.40, 0.51 measured for trials 0-3).
    One product with the lifted P per trial: time linear in the trials and in n.

    ``errors[j]``: the predicted max_k |e_j(k)| over outputs and k = 1..n (e(0) is left
    out: no input moves it), j = 0..trials-1, as a run counts trials. ``floor``: along
    the rest point, the error it keeps, max_k ||e(k)|| (reached at ``floor_step``): 0 for
    a reachable reference (up to the inversion's round-off), the error floor of an
    unreachable one; None along the first trial (not known).
    """

    errors: np.ndarray = field(repr=False)
    relative_degree: int
    along: str
    floor: float | None = None
    floor_step: int | None = None

    @property
    def first(self) -> float:
        return float(self.errors[0])

    @property
    def peak_trial(self) -> int:
        return int(np.argmax(self.errors))

    @property
    def peak(self) -> float:
        return float(self.errors[self.peak_trial])

    @property
    def growth(self) -> float:
        """peak / first: how many times the first trial's error the transient reaches
        (inf when the first error is 0 and a later one is not, 1 for no error at all)."""
        if self.first > 0.0:
            return self.peak / self.first
        return 1.0 if self.peak == 0.0 else math.inf

    def floor_message(self) -> str:
        """The warning a run issues when ``floor`` is not 0 (an unreachable reference)."""
        where = (" (at k = 0: y_d(0) - A(0) x0, which no input changes)" if self.floor_step == 0
                 else f" (at k = {self.floor_step})")
        return (f"the reference is not reachable by this plant: law (3) comes to rest with the error floor "
                f"max_k ||e(k)|| = {self.floor:.3g}{where}, whatever the trials; a reference the model can produce "
                f"is y(k) = A(k) x_d(k) of theory.invert_reference(plant, reference, x0)")

    def message(self, factor: float) -> str:
        """The warning a run issues when ``growth`` exceeds ``factor``."""
        degree = "" if self.relative_degree == 1 else (
            f"; relative degree {self.relative_degree}: A(k+1) B = 0, so the law pairs u(k) with "
            f"e(k+{self.relative_degree})")
        return (f"learning transient: law (3) is predicted to grow the error to {self.growth:.3g} times the first "
                f"trial's (max |e| {self.peak:.3g} in trial {self.peak_trial + 1}, counting from 1, from {self.first:.3g}), more than "
                f"transient_warning = {factor:g}; predicted by the lifted view along the {self.along}, without "
                f"disturbance{degree}. Condition (4) governs the limit, not the way there: try a smaller "
                f"gain, a filtered law (ilc.FilteredLaw), or a shorter horizon; transient_warning=None silences this")


def predicted_transient(plant: Plant, law: LearningLaw, reference: Any, x0: Any, u0: Any = None,
                        trials: int = 50) -> Transient:
    """The learning transient of ``law`` over ``trials`` trials towards ``reference``
    (m, n+1) from ``x0`` with first input ``u0`` ((r, n), zero by default): see
    :class:`Transient`. The relative degree is the law's, or found from the plant along
    the first trial when the law leaves it None (as a run finds it)."""
    from .law import relative_degree_of

    ref, x = _checked(plant, reference, x0)
    _plant_law(plant, law)
    p, r, m = plant.dims
    n = ref.shape[1] - 1
    u = np.zeros((r, n)) if u0 is None else _validate.array("u0", u0, (r, n), "(r, n)")
    trials = _validate.integer("trials", trials, minimum=1)
    d = law.relative_degree or relative_degree_of(plant, x, u)
    return _transient(plant, law.checked_gain(n), ref, x, u, d, trials)


def _transient(plant: Plant, gain: np.ndarray, ref: np.ndarray, x0: np.ndarray, u0: np.ndarray, d: int,
               trials: int) -> Transient:
    errors, rest = _core.predicted_transient(plant._native(), x0, np.ascontiguousarray(u0.T),
                                             np.ascontiguousarray(ref.T), np.ascontiguousarray(gain), d, trials)
    if rest is None:
        return Transient(errors=errors, relative_degree=d, along="first trial")
    # the inversion's round-off relative to the reference (as Inversion.reachable)
    floor = rest[0] if rest[0] > 1e-9 * max(1.0, float(np.abs(ref).max())) else 0.0
    return Transient(errors=errors, relative_degree=d, along="rest point", floor=floor, floor_step=rest[1])


# --------------------------------------------------------------------------- everything


@dataclass(frozen=True, eq=False)
class TheoryReport:
    """What :func:`analyze` finds before anything runs."""

    constants: ProofConstants
    condition: Any
    inversion: Inversion
    rest_point: Inversion | None
    bounds: Bounds | None
    lifted: LiftedReport | None
    #: Why ``rest_point`` is None: law_rest_point's message (L(k) A(k+1) B singular, so
    #: law (3) has no rest point); None when it was found.
    rest_point_failure: str | None = None
    #: The plant's ``norm_units()``: :meth:`lines` shows norms over the outputs (the
    #: residual, the floor, the bound on dy) times the factor, labelled with the units.
    output_units: tuple[float, str] = (1.0, "")
    #: The units of the inputs and of the states, for the labels of :meth:`lines`.
    input_units: str = ""
    state_units: str = ""

    @property
    def region(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The box of states the estimates hold over (``constants.region``), for a run's
        ``region``; None when every constant is exact for all x."""
        return self.constants.region

    def __repr__(self) -> str:
        c, b = self.constants, self.bounds
        parts = [f"rho={c.rho:.4g} ({'exact' if c.exact else 'estimated over a region'})", f"n={c.n}",
                 f"reference {'reachable' if self.inversion.reachable() else 'not reachable'}",
                 "no bounds (rho >= 1)" if b is None else f"alpha={b.alpha:.4g}, bound dy (20)={b.bound_dy_alpha:.3g}"]
        if self.lifted is not None:
            parts.append(f"lifted spectral radius={self.lifted.spectral_radius:.4g}")
        return f"TheoryReport({', '.join(parts)})"

    def _repr_html_(self) -> str:
        import html

        return "<pre style='white-space: pre'>" + html.escape("\n".join(self.lines())) + "</pre>"

    def lines(self, measured: dict[str, np.ndarray] | None = None) -> list[str]:
        """A human-readable summary; with ``measured`` (from :func:`measured_alpha_norms`)
        the bounds stand next to the measured values of the last trial."""
        c = self.constants
        factor, unit = self.output_units
        kind = "exact" if c.exact else "ESTIMATES over a region of states"
        out = [
            f"constants of the proof ({kind}; in the plant's own units): b_L = {c.b_L:.6g}, b_A = {c.b_A:.6g}, "
            f"b_B = {c.b_B:.6g}, c_f = {c.c_f:.6g}, c_B = {c.c_B:.6g}, b_ud = {c.b_ud:.6g}",
            f"  disturbance bounds: b_w = {c.b_w:.6g}, b_v = {c.b_v:.6g}, b_x0 = {c.b_x0:.6g}; horizon n = {c.n}",
            f"reference (A1): {self.inversion.summary(self.output_units)}",
        ]
        if c.region is not None:
            fmt = lambda a: np.array2string(a, precision=4, separator=", ")  # noqa: E731
            out.insert(2, f"  estimated over the box of states {fmt(c.region[0])} <= x <= {fmt(c.region[1])} "
                          "(a run given region= says if its states leave it)")
        if self.rest_point is not None and not self.inversion.reachable() and not self.inversion.unstable:
            out.append(f"  law (3) comes to rest with error floor max_k ||e(k)|| = {factor * self.rest_point.max_residual:.3g}"
                       f"{' ' + unit if unit else ''}")
        if self.rest_point_failure is not None:
            out.append(f"  law (3) has no rest point: {self.rest_point_failure}")
        b = self.bounds
        if b is None:
            out.append("bounds: none (rho >= 1: the theorem does not apply)")
        else:
            why = ("no disturbance, so every bound is 0; this alpha gives rho_hat = (1 + rho)/2" if b.eps == 0
                   else "minimises alpha^n x bound (20)")
            out += [
                f"h1 = {b.h1:.6g}, h2 = {b.h2:.6g}, b1 = {b.b1:.6g}; rho_hat < 1 for alpha > {b.alpha_min:.6g}",
                f"alpha = {b.alpha:.6g} ({why}): s = {b.s:.6g}, rho_hat (14) = {b.rho_hat:.6g}, eps (13) = {b.eps:.6g}",
                f"{'limsup bound':<18}{'alpha-norm':>13}{'sup-norm (x alpha^n)':>22}"
                + (f"{'measured, last trial':>22}{'measured sup':>14}" if measured else "") + "  units",
            ]
            try:
                scale = b.alpha ** c.n
            except OverflowError:  # a huge alpha (the bound in the sup-norm is then useless)
                scale = math.inf
            rows = (("du", 15, b.bound_du_alpha, 1.0, self.input_units), ("dx", 18, b.bound_dx_alpha, 1.0, self.state_units),
                    ("dy", 20, b.bound_dy_alpha, factor, unit))
            for name, eq, bound, f, units in rows:
                row = f"{'||' + name + '|| (' + str(eq) + ')':<18}{f * bound:>13.4g}{f * bound * scale:>22.4g}"
                if measured:
                    row += f"{f * measured[name + '_alpha'][-1]:>22.4g}{f * measured[name + '_sup'][-1]:>14.4g}"
                out.append(row + "  " + (units or "the plant's"))
            if b.eps > 0 and c.n * math.log10(b.alpha) > 3:
                out.append(f"  (the sup-norm bounds carry alpha^n = {scale:.3g}: they certify convergence but are very loose)")
        if self.lifted is not None:
            lf = self.lifted
            out.append(
                f"lifted view along x_d: spectral radius {lf.spectral_radius:.4g}, ||I - L P|| = {lf.sigma_max:.4g} "
                f"({'monotonic' if lf.monotonic else 'not monotonic'}), peak ||(I - L P)^j|| = {lf.peak_norm:.4g} at j = {lf.peak_power}"
            )
        return out


def analyze(plant: Plant, law: LearningLaw, reference: Any, x0: Any, disturbance: Disturbance | None = None,
            region: tuple[Any, Any] | None = None, alpha: float | None = None, lifted_power: int = 30) -> TheoryReport:
    """Condition (4), the constants, the bounds at ``alpha`` (default: the best alpha),
    reachability of the reference and the lifted view, all before running anything."""
    lifted_power = _validate.integer("lifted_power", lifted_power)
    constants, inv, cond = proof_constants(plant, law, reference, x0, disturbance, region)
    rest, rest_failure = None, None
    try:
        rest = law_rest_point(plant, law, reference, x0)
    except ParameterError as exc:  # L(k) A(k+1) B singular: reported, not raised (the other findings stand)
        rest_failure = str(exc)
    bounds = None
    if constants.rho < 1.0:
        bounds = constants.bounds(alpha)
    else:
        warnings.warn("the theorem gives no bound: rho >= 1", ConditionWarning, stacklevel=2)
    lifted = None
    if lifted_power > 0:
        lifted = lifted_analysis(plant, law, inv.x, inv.u, max_power=lifted_power)
    return TheoryReport(constants=constants, condition=cond, inversion=inv, rest_point=rest, rest_point_failure=rest_failure,
                        bounds=bounds, lifted=lifted,
                        output_units=plant.norm_units(), input_units=_units_of(plant.input_label(j) for j in range(plant.dims[1])),
                        state_units=_units_of(plant.state_label(j) for j in range(plant.dims[0])))
