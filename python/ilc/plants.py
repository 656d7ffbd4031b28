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
from .errors import DivergenceError


def _units_of(labels: Any) -> str:
    """The units of labels that end in one in parentheses ("link angle (deg)"), joined:
    "deg, deg/s"; "" when a label names none."""
    units = []
    for label in labels:
        head, _, unit = label.rpartition("(")
        if not head or not unit.endswith(")"):
            return ""
        units.append(unit[:-1].strip())
    return ", ".join(units)


class Plant:
    """What every built-in plant offers. Subclasses define ``model`` and ``_build()``."""

    model: ClassVar[str]
    #: Labels of the outputs, inputs and states, for tables, plots and python-control
    #: (``result.to_timeresponse``); a signal without one is y1, u1, x1, ...
    output_names: ClassVar[tuple[str, ...]] = ()
    input_names: ClassVar[tuple[str, ...]] = ()
    state_names: ClassVar[tuple[str, ...]] = ()
    #: How plots show the outputs: one (label with its unit, factor) per output, the
    #: plotted value being factor * y (the single link: degrees, as ``ilc reproduce``'s
    #: table). Empty: the output labels, in the plant's own units.
    output_display: ClassVar[tuple[tuple[str, float], ...]] = ()

    def output_label(self, j: int) -> str:
        j = _validate.integer("j", j)
        return self.output_names[j] if j < len(self.output_names) else f"y{j + 1}"

    def input_label(self, j: int) -> str:
        j = _validate.integer("j", j)
        return self.input_names[j] if j < len(self.input_names) else f"u{j + 1}"

    def state_label(self, j: int) -> str:
        j = _validate.integer("j", j)
        return self.state_names[j] if j < len(self.state_names) else f"x{j + 1}"

    def displayed_output(self, j: int) -> tuple[str, float]:
        """Output j as plots show it: (its label with the unit, the factor applied)."""
        j = _validate.integer("j", j)
        return self.output_display[j] if j < len(self.output_display) else (self.output_label(j), 1.0)

    def norm_units(self) -> tuple[float, str]:
        """How print-outs show a norm over all outputs (sup_k ||e(k)||, a bound, a floor):
        (factor, units). Where every output is displayed with the same factor (the single
        link's degrees) a Euclidean norm over them scales by it: that factor and the
        display units ("deg, deg/s"). Else 1 and the units the output names give ("" where
        a name gives none)."""
        m = self.dims[2]
        display = [self.displayed_output(j) for j in range(m)]
        if m and len({factor for _, factor in display}) == 1:
            return display[0][1], _units_of(label for label, _ in display)
        return 1.0, _units_of(self.output_label(j) for j in range(m))

    def _build(self) -> _core.Plant:  # pragma: no cover - abstract
        raise NotImplementedError

    def _native(self) -> _core.Plant:
        """The Rust plant, built once per (immutable) plant object."""
        cached = self.__dict__.get("_compiled")
        if cached is None:
            cached = self._build()
            object.__setattr__(self, "_compiled", cached)
        return cached

    def __getstate__(self) -> dict:
        # The Rust plant is rebuilt after unpickling.
        return {k: v for k, v in self.__dict__.items() if k not in ("_compiled", "_dims")}

    @property
    def dims(self) -> tuple[int, int, int]:
        """(p, r, m): the state, input and output dimensions."""
        dims = self.__dict__.get("_dims")  # read once: a run's checks ask for it often
        if dims is None:
            dims = self._native().dims
            object.__setattr__(self, "_dims", dims)
        return dims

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
        bad = ~(np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1))
        if bad.any():  # finite arguments whose trajectory overflows
            k = int(np.argmax(bad))
            raise DivergenceError(f"rollout diverged at step k = {k}: the state or output is not finite", step=k)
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
    state_names: ClassVar[tuple[str, ...]] = ("motor angle (rad)", "motor rate (rad/s)")
    output_display: ClassVar[tuple[tuple[str, float], ...]] = (("link angle (deg)", 180.0 / math.pi),
                                                                ("link rate (deg/s)", 180.0 / math.pi))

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

    def _build(self) -> _core.Plant:
        return _core.Plant.single_link(self.n, self.Jm, self.Jl, self.Bm, self.Bl, self.M, self.g, self.l, self.dt)

    @property
    def inertia(self) -> float:
        """J = Jm + Jl / n^2, the inertia seen by the motor."""
        return self.Jm + self.Jl / (self.n * self.n)  # n**2 raises OverflowError for n > 1.3e154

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
        if not (np.isfinite(y).all() and np.isfinite(x0).all()):
            raise _validate.ParameterError(f"final_angle: {final_angle!r} is too large: the reference is not finite in floating point")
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
    notation f(x, k) = A_k x, B(x, k) = B_k and the output matrix A(k) is C_k. ``dt``:
    the sampling interval in seconds, for the results' ``time`` and plots (None: time
    in samples). ``labels``: the signals' names, a mapping of any of "states",
    "inputs", "outputs" to one name per signal (None: x1, u1, y1, ...).
    :func:`from_control` takes both from the system.
    """

    model: ClassVar[str] = "linear_time_varying"

    A: np.ndarray = field(repr=False)
    B: np.ndarray = field(repr=False)
    C: np.ndarray = field(repr=False)
    dt: float | None = None
    labels: Any = field(default=None, repr=False)

    def __post_init__(self) -> None:
        for name in ("A", "B", "C"):
            object.__setattr__(self, name, _matrix_sequence(name, getattr(self, name)))
        if self.dt is not None:
            object.__setattr__(self, "dt", _validate.real("dt", self.dt, positive=True))
        dims = self._native().dims
        if self.labels is not None:
            if not isinstance(self.labels, dict) or not set(self.labels) <= {"states", "inputs", "outputs"}:
                raise _validate.ArgumentTypeError("labels: expected a mapping of 'states', 'inputs', 'outputs' to names")
            labels = {}
            for key, size in zip(("states", "inputs", "outputs"), dims):
                if key in self.labels:
                    labels[key] = _strings(f"labels[{key!r}]", self.labels[key], (size,))
            object.__setattr__(self, "labels", labels)

    @property
    def state_names(self) -> tuple[str, ...]:  # type: ignore[override]  # per instance; the base has class-wide labels
        return (self.labels or {}).get("states", ())

    @property
    def input_names(self) -> tuple[str, ...]:  # type: ignore[override]  # per instance; the base has class-wide labels
        return (self.labels or {}).get("inputs", ())

    @property
    def output_names(self) -> tuple[str, ...]:  # type: ignore[override]  # per instance; the base has class-wide labels
        return (self.labels or {}).get("outputs", ())

    def _build(self) -> _core.Plant:
        return _core.Plant.linear_time_varying(self.A, self.B, self.C)

    @property
    def max_horizon(self) -> int | None:
        """The longest horizon the sequences cover, or None when all are constant."""
        return self._native().max_horizon

    def input_matrix(self, k: int, x: Any) -> np.ndarray:
        """B_k (p x r); k must be covered by B (k < steps of a B sequence)."""
        return super().input_matrix(self._step("B", k), x)

    def output_matrix(self, k: int) -> np.ndarray:
        """C_k (m x p); k must be covered by C (k < steps of a C sequence)."""
        return super().output_matrix(self._step("C", k))

    def _step(self, name: str, k: Any) -> int:
        k = _validate.integer("k", k)
        seq = getattr(self, name)
        if seq.ndim == 3 and k >= seq.shape[0]:
            raise _validate.ParameterError(f"k: {name} is given for k = 0..{seq.shape[0] - 1}, got k = {k}")
        return k


@dataclass(frozen=True)
class TwoLinkArm(Plant):
    """A planar two-link arm in a vertical plane, Euler-discretised: x = (q1, q2, q1', q2'),
    u = joint torques, y = x. B(x) = (0, dt M(q)^-1) depends on the state, so condition
    (4) holds only over a region. See the Rust docs of ``TwoLinkArm`` for the equations."""

    model: ClassVar[str] = "two_link_arm"
    output_names: ClassVar[tuple[str, ...]] = ("q1 (rad)", "q2 (rad)", "q1' (rad/s)", "q2' (rad/s)")
    input_names: ClassVar[tuple[str, ...]] = ("tau1 (N m)", "tau2 (N m)")
    state_names: ClassVar[tuple[str, ...]] = output_names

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

    def _build(self) -> _core.Plant:
        return _core.Plant.two_link_arm(
            self.m1, self.m2, self.l1, self.lc1, self.lc2, self.inertia1, self.inertia2,
            self.damping1, self.damping2, self.g, self.dt,
        )


def _dimension(name: str, value: Any) -> int:
    return _validate.integer(name, value, minimum=1, maximum=10**6)


@dataclass(frozen=True, eq=False)
class CallablePlant(Plant):
    """A plant of Python functions, in the form of eqs. (1)-(2):
    ``x(k+1) = f(x, k) + B(x, k) u``, ``y(k) = A(k) x``.

    ``f(x, k)`` returns p values, ``B(x, k)`` a (p, r) array and ``A(k)`` an (m, p)
    array; ``x`` is a float64 array of shape (p,) and ``k`` the step (t = k dt). Every
    step calls into Python, so a step costs microseconds, not nanoseconds
    (docs/performance.md); an expression plant runs the same model at native speed. A
    function that raises stops the run with its own exception (with a note of the
    function and the step); one that returns something else than what is expected stops
    it with an :class:`~ilc.IlcError` naming the function, the step and what was
    expected: :class:`~ilc.DimensionError` for a wrong number of values,
    :class:`~ilc.ArgumentTypeError` for None, strings, complex numbers or other objects,
    :class:`~ilc.ParameterError` for NaN or inf. For batches, see
    :class:`VectorizedPlant`.
    """

    model: ClassVar[str] = "python"

    f: Any
    B: Any
    A: Any
    state_dim: int
    input_dim: int
    output_dim: int

    def __post_init__(self) -> None:
        self._native()  # checks the functions and dimensions now
        self._check_output_dim()

    def _check_output_dim(self) -> None:
        """A(0) called once: an (m', p) matrix with m' not the declared output_dim is
        named as such (the core, at the first step, could only say "expected m p
        values"). Anything else A returns is left to the core's checks in the run."""
        try:
            a = np.asarray(self.A(0))
        except Exception:  # noqa: BLE001 - the run reports the function's own exception
            return
        p, _, m = self._dims()
        if a.ndim == 2 and a.shape[1] == p and a.shape[0] != m:
            raise _validate.DimensionError(
                f"output_dim: declared {m}, but A(k) returns {a.shape[0]} rows (A(0) has shape {a.shape}); "
                f"output_dim must be the number of rows of A(k), the outputs y = A(k) x")

    def _build(self) -> _core.Plant:
        return _core.Plant.callable(*self._functions(), self._dims(), columns=self._columns)

    #: Whether f, B and A are a batch's (VectorizedPlant): a single run calls them with X (p, 1).
    _columns: ClassVar[bool] = False

    def _functions(self) -> tuple[Any, Any, Any]:
        for name in ("f", "B", "A"):
            if not callable(getattr(self, name)):
                raise _validate.ArgumentTypeError(f"{name}: expected a function, got {type(getattr(self, name)).__name__}")
        return self.f, self.B, self.A

    def _dims(self) -> tuple[int, int, int]:
        p, r, m = (_dimension(n, getattr(self, n)) for n in ("state_dim", "input_dim", "output_dim"))
        return p, r, m


@dataclass(frozen=True, eq=False)
class VectorizedPlant(CallablePlant):
    """A plant of vectorised Python functions, for batches of a model no expression can
    hold: ``f(X, k)`` returns a (p, B) array, ``B(X, k)`` a (p, r, B) array or one
    (p, r) matrix for all, and ``A(k)`` an (m, p) array, where X (p, B) holds the
    states of the B realizations as columns. A :class:`~ilc.BatchRun` calls each once
    per step for the whole batch, so a step costs one call however large B is
    (docs/performance.md has the figures); a single run calls them with B = 1 (X of
    shape (p, 1); f returns (p, 1), B (p, r, 1) or (p, r)). Any other shape is refused
    (no axis is ignored); errors are otherwise those of :class:`CallablePlant`. Ctrl-C
    stops a batch between steps.
    Realization b gets the numbers of its single run when f and B compute each column
    as they compute one.
    """

    model: ClassVar[str] = "python_vectorized"
    _columns: ClassVar[bool] = True


@dataclass(frozen=True, eq=False)
class ControlPlant(Plant):
    """A discrete-time ``control.NonlinearIOSystem`` (``control.nlsys(updfcn, outfcn,
    dt=...)``) as a plant: x(k+1) = updfcn(t, x, u, params), y = outfcn(t, x, u, params)
    with t = k dt (u = 0 in the output: eq. (2) has no feedthrough). Build it with
    :func:`from_control`. B(x, k), for the theory toolkit, is dF/du by central
    differences. Each step calls into Python, as for :class:`CallablePlant`."""

    model: ClassVar[str] = "python_control"

    system: Any = field(repr=False)
    params: Any = None

    def __post_init__(self) -> None:
        self._native()  # checks the system now

    def _build(self) -> _core.Plant:
        sys = self.system
        dt = getattr(sys, "dt", None)
        if dt is None or dt is False or dt == 0:
            raise _validate.ParameterError(f"system: expected a discrete-time system (dt > 0), got dt = {dt!r}")
        dt = 1.0 if dt is True else _validate.real("system.dt", dt, positive=True)
        params = _validate.mapping("system.params", getattr(sys, "params", None) or None) | _validate.mapping("params", self.params)
        update = sys.updfcn
        output = sys.outfcn if sys.outfcn is not None else (lambda t, x, u, params: x)
        dims = (_dimension("system.nstates", sys.nstates), _dimension("system.ninputs", sys.ninputs),
                _dimension("system.noutputs", sys.noutputs))
        return _core.Plant.control_update(update, output, params, dt, dims)

    @property
    def dt(self) -> float | None:
        """The system's sampling interval (None for python-control's unspecified dt=True)."""
        dt = getattr(self.system, "dt", None)
        return None if dt is True or dt is None else float(dt)

    @property
    def output_names(self) -> tuple[str, ...]:  # type: ignore[override]  # per instance; the base has class-wide labels
        return tuple(getattr(self.system, "output_labels", ()))

    @property
    def input_names(self) -> tuple[str, ...]:  # type: ignore[override]  # per instance; the base has class-wide labels
        return tuple(getattr(self.system, "input_labels", ()))

    @property
    def state_names(self) -> tuple[str, ...]:  # type: ignore[override]  # per instance; the base has class-wide labels
        return tuple(getattr(self.system, "state_labels", ()))


def from_control(system: Any, params: Any = None) -> Plant:
    """A python-control system as a plant: a discrete ``StateSpace`` (D = 0) becomes the
    native :class:`LinearTimeVarying` (A, B, C), which runs at native speed; a
    discrete ``NonlinearIOSystem`` becomes a :class:`ControlPlant`."""
    if hasattr(system, "A") and hasattr(system, "B") and hasattr(system, "C") and hasattr(system, "D"):
        dt = getattr(system, "dt", None)
        if dt is None or dt is False or dt == 0:
            raise _validate.ParameterError(f"system: expected a discrete-time StateSpace (dt > 0), got dt = {dt!r}")
        d = np.asarray(system.D, dtype=float)
        if d.size and np.any(d != 0):
            raise _validate.ParameterError("system: D must be 0 (eq. (2), y = A(k) x, has no feedthrough)")
        return LinearTimeVarying(A=np.asarray(system.A, float), B=np.asarray(system.B, float),
                                 C=np.asarray(system.C, float), dt=None if dt is True else dt,
                                 labels={"states": system.state_labels, "inputs": system.input_labels,
                                         "outputs": system.output_labels})
    if hasattr(system, "updfcn") and hasattr(system, "nstates"):
        return ControlPlant(system, params)
    raise _validate.ArgumentTypeError(f"system: expected a python-control StateSpace or NonlinearIOSystem, got "
                                      f"{type(system).__name__}")


class _Wrapper(Plant):
    """A plant around another, ``plant``: its sampling interval and output names."""

    plant: Plant

    @property
    def dt(self) -> Any:
        """The wrapped plant's sampling interval, if it has one."""
        return getattr(self.plant, "dt", None)

    @property
    def output_names(self) -> tuple[str, ...]:  # type: ignore[override]  # per instance; the base has class-wide labels
        return self.plant.output_names

    @property
    def state_names(self) -> tuple[str, ...]:  # type: ignore[override]  # per instance; the base has class-wide labels
        return self.plant.state_names

    @property
    def output_display(self) -> tuple[tuple[str, float], ...]:  # type: ignore[override]  # per instance; the base has class-wide labels
        return self.plant.output_display


@dataclass(frozen=True, eq=False)
class KnownInputs(_Wrapper):
    """``plant`` with some inputs known rather than learned: at step k its input is
    ``known[:, k]`` plus the learned input u(k) on the channels ``learned``. ``known`` is
    (r_plant, n), one column per step k = 0..n-1 (the horizon is at most n); the plant
    has ``len(learned)`` inputs. This is how learning runs around an existing feedback
    loop: see :func:`serial` and :func:`parallel`."""

    model: ClassVar[str] = "known_inputs"

    plant: Plant
    known: Any = field(repr=False)
    learned: Any = (0,)

    def __post_init__(self) -> None:
        _validate.instance("plant", self.plant, Plant, "an ilc plant")
        _, r, _ = self.plant.dims
        object.__setattr__(self, "known", _validate.array("known", self.known, (r, None), f"(r_plant, n) with r_plant = {r}"))
        if isinstance(self.learned, (str, bytes)) or not hasattr(self.learned, "__iter__"):
            raise _validate.ArgumentTypeError(f"learned: expected a sequence of input indices, got {type(self.learned).__name__}")
        object.__setattr__(self, "learned", tuple(_validate.integer("learned", i) for i in self.learned))
        self._native()

    def _build(self) -> _core.Plant:
        return _core.Plant.known_inputs(self.plant._native(), np.ascontiguousarray(self.known.T), list(self.learned))

    @property
    def input_names(self) -> tuple[str, ...]:  # type: ignore[override]  # per instance; the base has class-wide labels
        names = self.plant.input_names
        return tuple(names[i] if i < len(names) else f"u{i + 1}" for i in self.learned)


def input_limits(u_min: Any, u_max: Any, r: int) -> tuple[np.ndarray, np.ndarray]:
    """An actuator's limits as given (a number for every input or one per input; None or
    -inf/inf: no limit on that side) as two read-only arrays of r values; their order is
    checked by the core."""
    out = []
    for name, value, none in (("u_min", u_min, -np.inf), ("u_max", u_max, np.inf)):
        given = _validate.bound(name, value)
        a = np.array(none if given is None else given)
        if a.ndim == 0:
            a = np.full(r, float(a))
        if a.shape != (r,):
            raise _validate.DimensionError(f"{name}: expected a number or {r} values (one per input), got shape {a.shape}")
        a.setflags(write=False)
        out.append(a)
    return out[0], out[1]


@dataclass(frozen=True, eq=False)
class Saturated(_Wrapper):
    """``plant`` behind actuators that saturate: input j gives at least ``u_min[j]`` and at
    most ``u_max[j]`` (a number for every input, or one per input; ``-inf``/``inf`` is no
    limit on that side). The plant clips every input it is given (in :func:`rollout` too);
    a learning run also projects every input a law computes onto the limits before it is
    applied, so that no law asks for (and winds up) an input the actuator cannot give,
    and reports per trial how many samples sat at a limit
    (:attr:`LearningResult.saturated <ilc.LearningResult>`). :class:`~ilc.ConstrainedLaw`
    takes the limits as bounds of its QP, so its inputs respect them by construction.
    The analysis (condition (4), the constants) is that of ``plant``: within the limits
    the two are the same plant."""

    model: ClassVar[str] = "saturated"

    plant: Plant
    u_min: Any = -np.inf
    u_max: Any = np.inf

    def __post_init__(self) -> None:
        _validate.instance("plant", self.plant, Plant, "an ilc plant")
        lower, upper = input_limits(self.u_min, self.u_max, self.plant.dims[1])
        object.__setattr__(self, "u_min", lower)
        object.__setattr__(self, "u_max", upper)
        self._native()

    def _build(self) -> _core.Plant:
        return _core.Plant.saturated(self.plant._native(), list(self.u_min), list(self.u_max))

    @property
    def input_names(self) -> tuple[str, ...]:  # type: ignore[override]  # per instance; the base has class-wide labels
        return self.plant.input_names


def _loop_plant(name: str, system: Any) -> Plant:
    """An ilc plant from an ilc plant or a discrete python-control system."""
    return system if isinstance(system, Plant) else from_control(system)


def _linear_loop(name: str, system: Any) -> LinearTimeVarying:
    """A loop of serial ILC: a linear ilc plant from either kind of system."""
    g = _loop_plant(name, system)
    if not isinstance(g, LinearTimeVarying):
        raise _validate.ArgumentTypeError(f"{name}: expected a linear loop (a python-control StateSpace or ilc.LinearTimeVarying), "
                                          f"got {type(g).__name__}; for a nonlinear loop build one plant with both inputs and use ilc.KnownInputs")
    return g


def parallel(loop: Any, reference: Any) -> KnownInputs:
    """Learning added to the reference of an existing feedback loop ("parallel" ILC): the
    closed loop ``loop`` (an ilc plant, or a discrete python-control system such as
    ``control.c2d(control.feedback(P*C), dt)``) has the loop's reference as its inputs
    (m of them, one per output); its input at step k is y_d(k) + u(k), u learned.
    ``reference`` is y_d (m, n+1)."""
    plant = _loop_plant("loop", loop)
    ref = _validate.array("reference", reference, (plant.dims[2], None), "(m, n+1)")
    r = plant.dims[1]
    if r != ref.shape[0]:
        raise _validate.DimensionError(f"loop: expected as many inputs (the loop's reference) as outputs, got r = {r}, m = {ref.shape[0]}")
    return KnownInputs(plant, ref[:, :-1], tuple(range(r)))


def serial(reference_loop: Any, input_loop: Any, reference: Any) -> KnownInputs:
    """Learning added to the plant input inside an existing feedback loop ("serial" ILC):
    y = G_r y_d + G_u u, with ``reference_loop`` G_r from the loop's reference to the
    output (``control.c2d(control.feedback(P*C), dt)``) and ``input_loop`` G_u from the
    plant input (``control.c2d(control.feedback(P, C), dt)``), ilc plants or discrete
    python-control systems. The reference (m, n+1) enters G_r; u, learned, enters G_u.
    The two are simulated side by side (their states stacked), as
    IterativeLearningControl2.jl's ``lsim([Gr Gu], [r; a])``."""
    gr, gu = _linear_loop("reference_loop", reference_loop), _linear_loop("input_loop", input_loop)
    ref = _validate.array("reference", reference, (gr.dims[2], None), "(m, n+1)")
    if ref.shape[1] < 2:
        raise _validate.DimensionError(f"reference: needs at least 2 time steps (n >= 1), got shape {ref.shape}")
    if gu.dims[2] != gr.dims[2] or gr.dims[1] != ref.shape[0]:
        raise _validate.DimensionError(f"reference_loop, input_loop: expected m inputs of the reference loop and m outputs of both, got "
                                       f"{gr.dims} and {gu.dims} (p, r, m)")
    combined = _side_by_side(gr, gu)
    n = ref.shape[1] - 1
    known = np.vstack([ref[:, :-1], np.zeros((gu.dims[1], n))])
    return KnownInputs(combined, known, tuple(range(gr.dims[1], gr.dims[1] + gu.dims[1])))


def _side_by_side(a: "LinearTimeVarying", b: "LinearTimeVarying") -> "LinearTimeVarying":
    """x = (x_a, x_b), u = (u_a, u_b), y = y_a + y_b (constant matrices only)."""
    for g in (a, b):
        if g.A.ndim != 2 or g.B.ndim != 2 or g.C.ndim != 2:
            raise _validate.ParameterError("serial: the loops must be time-invariant (constant A, B, C)")
    pa, pb = a.A.shape[0], b.A.shape[0]
    A = np.block([[a.A, np.zeros((pa, pb))], [np.zeros((pb, pa)), b.A]])
    B = np.block([[a.B, np.zeros((pa, b.B.shape[1]))], [np.zeros((pb, a.B.shape[1])), b.B]])
    C = np.hstack([a.C, b.C])
    return LinearTimeVarying(A=A, B=B, C=C)


def _strings(name: str, value: Any, shape: tuple[int, ...]) -> tuple:
    """Nested tuples of strings of the given shape (a tuple of rows for 2-D)."""
    if isinstance(value, str) or not hasattr(value, "__iter__"):
        raise _validate.ArgumentTypeError(f"{name}: expected a sequence of expression strings, got {type(value).__name__}")
    items = tuple(value)
    if len(items) != shape[0]:
        raise _validate.DimensionError(f"{name}: expected {shape[0]} entries, got {len(items)}")
    if len(shape) == 1:
        for i, s in enumerate(items):
            if not isinstance(s, str):
                raise _validate.ArgumentTypeError(f"{name}[{i}]: expected an expression string, got {type(s).__name__}")
        return items
    return tuple(_strings(f"{name}[{i}]", row, shape[1:]) for i, row in enumerate(items))


@dataclass(frozen=True)
class ExpressionPlant(Plant):
    """A plant given as expressions, compiled once in Rust and evaluated at native speed:
    ``x(k+1) = f(x, k) + B(x, k) u``, ``y(k) = A(k) x`` (eqs. 1-2).

    ``states`` and ``inputs`` name x and u; ``f`` holds p expressions, ``B`` p rows of r,
    ``A`` m rows of p, over the states (not in A), the ``parameters`` (a name -> value
    mapping), ``k``, ``t = k dt``, ``dt`` (the plant's time step), ``pi`` and ``e`` (the
    constants; these five names are reserved, no state, input or parameter may take
    them), with Python's operators and
    precedence (``**`` is the power; ``-2**2 == -4``) and the functions sin, cos, tan,
    exp, log, sqrt, abs, tanh, atan2, min, max, pow. Jacobians are symbolic, so the
    theory toolkit gets exact derivatives. A malformed expression raises
    :class:`~ilc.ParameterError` naming the expression and the position, e.g.
    ``f[1]: unknown name 'omegax' at position 12``.
    """

    model: ClassVar[str] = "expression"

    states: tuple
    inputs: tuple
    f: tuple
    B: tuple
    A: tuple
    parameters: Any = field(default_factory=dict)
    dt: float = 1.0

    def __post_init__(self) -> None:
        for name in ("states", "inputs"):
            value = getattr(self, name)
            if isinstance(value, str) or not hasattr(value, "__iter__"):
                raise _validate.ArgumentTypeError(f"{name}: expected a sequence of names, got {type(value).__name__}")
            names = tuple(value)
            if not names or not all(isinstance(v, str) for v in names):
                raise _validate.ArgumentTypeError(f"{name}: expected a non-empty sequence of names (strings)")
            object.__setattr__(self, name, names)
        p, r = len(self.states), len(self.inputs)
        object.__setattr__(self, "f", _strings("f", self.f, (p,)))
        object.__setattr__(self, "B", _strings("B", self.B, (p, r)))
        a = tuple(self.A) if hasattr(self.A, "__iter__") and not isinstance(self.A, str) else self.A
        m = len(a) if isinstance(a, tuple) else 0
        object.__setattr__(self, "A", _strings("A", self.A, (max(m, 1), p)))
        if not isinstance(self.parameters, dict) or not all(isinstance(k, str) for k in self.parameters):
            raise _validate.ArgumentTypeError("parameters: expected a mapping of names to numbers")
        object.__setattr__(self, "parameters", {k: _validate.real(f"parameters[{k!r}]", v) for k, v in self.parameters.items()})
        object.__setattr__(self, "dt", _validate.real("dt", self.dt, positive=True))
        self._native()

    def __hash__(self) -> int:
        return hash((self.states, self.inputs, self.f, self.B, self.A, tuple(self.parameters.items()), self.dt))

    @property
    def state_names(self) -> tuple[str, ...]:  # type: ignore[override]  # per instance; the base has class-wide labels
        return self.states

    @property
    def input_names(self) -> tuple[str, ...]:  # type: ignore[override]  # per instance; the base has class-wide labels
        return self.inputs

    @property
    def output_names(self) -> tuple[str, ...]:  # type: ignore[override]  # per instance; the base has class-wide labels
        """Output j is named after the state its row of A picks (a single "1", the rest
        "0"), else y{j+1}."""
        names = []
        for j, row in enumerate(self.A):
            picked = [i for i, a in enumerate(row) if a.strip() not in ("0", "0.0")]
            one = len(picked) == 1 and row[picked[0]].strip() in ("1", "1.0")
            names.append(self.states[picked[0]] if one else f"y{j + 1}")
        return tuple(names)

    def _build(self) -> _core.Plant:
        return _core.Plant.expression(list(self.states), list(self.inputs), list(self.parameters.items()), self.dt,
                                      list(self.f), [list(r) for r in self.B], [list(r) for r in self.A])


#: The plants a TOML configuration can name in ``[plant] model``.
PLANTS: dict[str, type[Plant]] = {cls.model: cls for cls in (SingleLink, LinearTimeVarying, TwoLinkArm, ExpressionPlant)}


def single_link_as(link: Plant, definition: str) -> Plant:
    """The single link ``link`` defined another way:
    ``"builtin"`` (itself), ``"expression"`` (an :class:`ExpressionPlant` of eqs. 23-26
    over the constants the built-in step uses, so the same arithmetic bit for bit) or
    ``"python"`` (a :class:`CallablePlant` of f, B, A written with ``math.sin``) or
    ``"vectorized"`` (a :class:`VectorizedPlant` of the same with ``numpy.sin``, for
    batches). The Python forms' sin is the C library's, the others' the core's
    (within an ulp of it), so their numbers agree to rounding."""
    link = _validate.instance("link", link, SingleLink, "an ilc.SingleLink")
    if definition == "builtin":
        return link
    n = link.n
    inertia = link.Jm + link.Jl / (n * n)
    inv_n, dt, dt_over_j = 1.0 / n, link.dt, link.dt / inertia
    damping, gravity_torque = link.Bm + link.Bl / (n * n), link.M * link.g * link.l / n
    if definition == "expression":
        return ExpressionPlant(
            states=("theta_m", "omega_m"), inputs=("torque",),
            f=("theta_m + dt*omega_m", "omega_m + dt_over_j*(-damping*omega_m - gravity_torque*sin(theta_m*inv_n))"),
            B=(("0",), ("dt_over_j",)), A=(("inv_n", "0"), ("0", "inv_n")),
            parameters={"inv_n": inv_n, "dt_over_j": dt_over_j, "damping": damping, "gravity_torque": gravity_torque},
            dt=dt)
    if definition in ("python", "vectorized"):
        b, a = np.array([[0.0], [dt_over_j]]), np.eye(2) * inv_n
        # math.sin for one plant's scalars, numpy's for the batch's columns
        sin = math.sin if definition == "python" else np.sin

        def f(x: Any, k: int) -> np.ndarray:
            return np.array([x[0] + dt * x[1], x[1] + dt_over_j * (-damping * x[1] - gravity_torque * sin(x[0] * inv_n))])

        kind = CallablePlant if definition == "python" else VectorizedPlant
        return kind(f, lambda x, k: b, lambda k: a, 2, 1, 2)
    raise _validate.ParameterError(f"definition: expected 'builtin', 'expression', 'python' or 'vectorized', got {definition!r}")
