"""The built-in plants of eqs. (1)-(2):
``x(k+1) = f(x(k), k) + B(x(k), k) u(k) + w(k)``, ``y(k) = A(k) x(k) + v(k)``.

Each plant is a frozen dataclass of its parameters (picklable, comparable, printable);
the Rust plant is built from them when a computation needs it. Signals follow
python-control: one row per signal, one column per time step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from . import _core, _validate


class Plant:
    """What every built-in plant offers. Subclasses define ``model`` and ``_native()``."""

    model: ClassVar[str]
    #: Labels of the outputs and inputs, for tables and plots.
    output_names: ClassVar[tuple[str, ...]] = ()
    input_names: ClassVar[tuple[str, ...]] = ()

    def output_label(self, j: int) -> str:
        return self.output_names[j] if j < len(self.output_names) else f"y{j + 1}"

    def input_label(self, j: int) -> str:
        return self.input_names[j] if j < len(self.input_names) else f"u{j + 1}"

    def _native(self) -> _core.Plant:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def dims(self) -> tuple[int, int, int]:
        """(p, r, m): the state, input and output dimensions."""
        return self._native().dims

    def input_matrix(self, k: int, x: Any) -> np.ndarray:
        """B(x, k), a p x r array."""
        native = self._native()
        p = native.dims[0]
        return native.input_matrix(_validate.integer("k", k), _validate.array("x", x, (p,), "(p,)"))

    def output_matrix(self, k: int) -> np.ndarray:
        """A(k), the output matrix of eq. (2) (m x p; many texts call it C(k))."""
        return self._native().output_matrix(_validate.integer("k", k))

    def rollout(self, x0: Any, u: Any, w: Any = None, v: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """One trial of eqs. (1)-(2). ``u`` is (r, n): u(0..n-1); u(n) is never used.
        ``w`` is (p, n) and ``v`` is (m, n+1), or None for zero. Returns (x, y) of shapes
        (p, n+1) and (m, n+1)."""
        native = self._native()
        p, r, m = native.dims
        u = _validate.array("u", u, (r, None), "(r, n)")
        n = u.shape[1]
        x0 = _validate.array("x0", x0, (p,), "(p,)")
        wt = None if w is None else np.ascontiguousarray(_validate.array("w", w, (p, n), "(p, n)").T)
        vt = None if v is None else np.ascontiguousarray(_validate.array("v", v, (m, n + 1), "(m, n+1)").T)
        x, y = _core.rollout(native, x0, np.ascontiguousarray(u.T), wt, vt)
        return x.T, y.T


@dataclass(frozen=True)
class SingleLink(Plant):
    """The paper's experiment: a DC motor driving a rigid link through a gear,
    eqs. (21)-(26), Euler-discretised with step ``dt`` (the paper's Delta).

    State x = (theta_m, omega_m) at the motor, input u = motor torque (N m), output
    y = (theta_l, omega_l) = x / n at the link. The defaults are the constants this
    project chose to reproduce the experiment (the paper does not give its own); see
    docs/experiment.md. SI units: kg m^2, N m s/rad, kg, m/s^2, m, s.
    """

    model: ClassVar[str] = "single_link"
    output_names: ClassVar[tuple[str, ...]] = ("link angle (rad)", "link rate (rad/s)")
    input_names: ClassVar[tuple[str, ...]] = ("motor torque (N m)",)

    n: float = 10.0
    """Gear ratio."""
    Jm: float = 0.012
    """Motor inertia."""
    Jl: float = 0.5
    """Link inertia."""
    Bm: float = 0.2
    """Motor damping (viscous friction and back-EMF)."""
    Bl: float = 2.0
    """Link damping."""
    M: float = 2.0
    """Lumped mass."""
    g: float = 9.81
    """Gravitational acceleration."""
    l: float = 0.25  # noqa: E741 - the paper's name
    """Distance of the centre of mass from the axis."""
    dt: float = 0.05
    """Sampling interval Delta."""

    def __post_init__(self) -> None:
        for f in fields(self):
            _validate.real(f.name, getattr(self, f.name))
        self._native()  # the core checks the ranges

    def _native(self) -> _core.Plant:
        return _core.Plant.single_link(self.n, self.Jm, self.Jl, self.Bm, self.Bl, self.M, self.g, self.l, self.dt)

    @property
    def inertia(self) -> float:
        """J = Jm + Jl / n^2, the inertia seen by the motor."""
        return self.Jm + self.Jl / self.n**2

    def reference(self, horizon: int = 60, final_angle: float = math.pi / 2) -> tuple[np.ndarray, np.ndarray]:
        """The reference of eq. (28) that this model can produce exactly (assumption A1).

        The link angle is (28), generalised to ``theta_f (3 s^2 - 2 s^3)``, s = k/n (with
        the defaults exactly (28)); the link rate is its forward difference, because the
        Euler model's angle obeys theta(k+1) = theta(k) + dt omega(k); the rate at k = n is
        0. Returns (y_d of shape (2, n+1), x_d(0) of shape (2,)).
        """
        y, x0 = _core.single_link_reference(
            self._native(), _validate.integer("horizon", horizon, minimum=1), _validate.real("final_angle", final_angle)
        )
        return y.T, x0


def _matrix_sequence(name: str, value: Any) -> np.ndarray:
    a = _validate.array(name, value)
    if a.ndim not in (2, 3):
        raise _validate.DimensionError(f"{name}: expected a matrix or a (steps, rows, cols) sequence, got shape {a.shape}")
    return a


@dataclass(frozen=True, eq=False)
class LinearTimeVarying(Plant):
    """``x(k+1) = A_k x(k) + B_k u(k)``, ``y(k) = C_k x(k)``.

    Each of A, B, C is one matrix (the same at every step) or a sequence of shape
    (steps, rows, cols): A_k and B_k for k = 0..n-1, C_k for k = 0..n. In the paper's
    notation f(x, k) = A_k x, B(x, k) = B_k and the output matrix A(k) is C_k.
    """

    model: ClassVar[str] = "linear_time_varying"

    A: np.ndarray = field(repr=False)
    B: np.ndarray = field(repr=False)
    C: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        for name in ("A", "B", "C"):
            object.__setattr__(self, name, _matrix_sequence(name, getattr(self, name)))
        self._native()

    def _native(self) -> _core.Plant:
        return _core.Plant.linear_time_varying(self.A, self.B, self.C)

    @property
    def max_horizon(self) -> int | None:
        """The longest horizon the sequences cover, or None when all are constant."""
        return self._native().max_horizon


@dataclass(frozen=True)
class TwoLinkArm(Plant):
    """A planar two-link arm in a vertical plane, Euler-discretised: x = (q1, q2, q1', q2'),
    u = joint torques, y = x. B(x) = (0, dt M(q)^-1) depends on the state, so condition
    (4) holds only over a region. See the Rust docs of ``TwoLinkArm`` for the equations."""

    model: ClassVar[str] = "two_link_arm"
    output_names: ClassVar[tuple[str, ...]] = ("q1 (rad)", "q2 (rad)", "q1' (rad/s)", "q2' (rad/s)")
    input_names: ClassVar[tuple[str, ...]] = ("tau1 (N m)", "tau2 (N m)")

    m1: float = 1.0
    m2: float = 0.8
    l1: float = 0.5
    lc1: float = 0.25
    lc2: float = 0.2
    inertia1: float = 1.0 / 12.0 * 1.0 * 0.25
    inertia2: float = 1.0 / 12.0 * 0.8 * 0.16
    damping1: float = 0.5
    damping2: float = 0.5
    g: float = 9.81
    dt: float = 0.01

    def __post_init__(self) -> None:
        for f in fields(self):
            _validate.real(f.name, getattr(self, f.name))
        self._native()

    def _native(self) -> _core.Plant:
        return _core.Plant.two_link_arm(
            self.m1, self.m2, self.l1, self.lc1, self.lc2, self.inertia1, self.inertia2,
            self.damping1, self.damping2, self.g, self.dt,
        )


PLANTS: dict[str, type[Plant]] = {cls.model: cls for cls in (SingleLink, LinearTimeVarying, TwoLinkArm)}
