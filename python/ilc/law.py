"""The learning laws: how the input of the next trial is computed from the last one.

Signals follow python-control (rows are signals, columns time): u_i is (r, n) for
k = 0..n-1, y_i and e_i = y_d - y_i are (m, n+1) for k = 0..n. A law pairs u(k) with
e(k+d), d the relative degree (d = 1 in the paper: u(k) first moves y(k+1)).

* :class:`LearningLaw`: the paper's P-type law (3), ``u_{i+1}(k) = u_i(k) + L(k) e_i(k+1)``.
* :class:`PDLaw`: PD- and D-type, ``+ Γp e_i(k+d) + Γd (e_i(k+d) - e_i(k+d-1))``.
* :class:`FilteredLaw`: ``u_{i+1} = Q[u_i + L e_i]`` with a zero-phase low-pass Q.
* :class:`InverseModelLaw`, :class:`GradientLaw`, :class:`NormOptimalLaw`,
  :class:`OptimizationLaw`: model-based, on the lifted map T of a model linearised along
  the current trial (default model: the plant itself).
* :class:`ModelFreeLaw`: the gradient law measured by two extra experiments per trial.
* :class:`ConstrainedLaw`: a QP per trial under bounds on u, its rate and the predicted y.

docs/laws.md gives each law's equation, what it needs, its convergence condition and how
``ilc`` checks it, and when to choose it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from . import _core, _validate
from .errors import DivergenceError, IlcError


class Law:
    """What every learning law offers. Laws are immutable; the Rust law of a run is
    built for its plant and horizon by :meth:`_native_for`."""

    #: The law's name, as in a configuration's ``[law] type``.
    kind: ClassVar[str]
    #: Experiments per trial (the model-free law runs two extra ones).
    experiments_per_trial: ClassVar[int] = 1
    #: Whether the law needs a model of the plant (its own, or the plant's).
    model_based: ClassVar[bool] = False

    def _check(self, plant: Any, n: int) -> None:
        """Shape checks against a plant of dimensions ``plant.dims``, in the user's terms."""

    def _native_for(self, plant: Any, n: int, u0: np.ndarray, d: int) -> _core.Law:  # pragma: no cover - abstract
        """The Rust law for a run of ``plant`` (None on a real machine) over n steps from
        u0 (r, n), with d the plant's relative degree (see :meth:`_degree_needed`)."""
        raise NotImplementedError

    def _degree_needed(self) -> bool:
        """Whether the law needs the plant's relative degree found for it (a causal law
        without a given one)."""
        return False

    def parameters(self) -> dict[str, Any]:
        """The law's type and parameters, for records (arrays as nested lists)."""
        out: dict[str, Any] = {"type": self.kind}
        for f in fields(self):  # type: ignore[arg-type]  # every law is a dataclass, this base is not
            value = getattr(self, f.name)
            if f.name in ("model",) and value is not None:
                value = getattr(value, "model", type(value).__name__)
            elif isinstance(value, np.ndarray):
                value = value.tolist()
            out[f.name] = value
        return out

    def __getstate__(self) -> dict:
        # Rust laws are rebuilt after unpickling.
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_native")}


def _gain(name: str, value: Any, ndims: tuple[int, ...] = (2, 3)) -> np.ndarray:
    """A read-only copy of a gain of the given dimensions."""
    a = _validate.array(name, value)
    if a.ndim not in ndims or 0 in a.shape:
        want = " or ".join({2: "(r, m)", 3: "(n, r, m)"}[d] for d in ndims)
        raise _validate.DimensionError(f"{name}: expected an {want} array, got shape {a.shape}")
    if a is value:  # the caller's own array: keep a copy
        a = a.copy()
    # Read-only, so that it stays as checked: runs then only check its shape.
    a.flags.writeable = False
    return a


def _check_gain(name: str, gain: np.ndarray, r: int, m: int, n: int) -> None:
    if gain.shape[-2:] != (r, m):
        raise _validate.DimensionError(f"{name}: expected (r, m) = {(r, m)} for this plant, got {gain.shape[-2:]}")
    if gain.ndim == 3:
        _validate.check_shape(name, gain, (n, r, m), "(n, r, m) for a time-varying gain")


def _degree(value: Any) -> int | None:
    return None if value is None else _validate.integer("relative_degree", value, minimum=1)


def condition_gain_of(law: Any, n: int) -> np.ndarray | None:
    """The gain condition (4) reads for ``law`` over a horizon of n: law (3)'s L, the PD
    law's Γp + Γd; None for the other laws."""
    if isinstance(law, LearningLaw):
        return law.learning_gain
    if isinstance(law, PDLaw):
        return law.condition_gain(n)
    return None


def markov_rho(plant: Any, gain: np.ndarray, x0: np.ndarray, u: np.ndarray, d: int) -> float:
    """max_k ||I - L(k) A(k+d) F..F B(x(k), k)||, condition (4)'s analogue for relative
    degree d, along the trial of input u (r, n) from x0."""
    n = u.shape[1]
    x, _ = plant.rollout(x0, u)
    markov = _core.markov(plant._native(), np.ascontiguousarray(x.T), np.ascontiguousarray(u.T), d)
    gains = np.broadcast_to(gain, (n,) + gain.shape[-2:])[: markov.shape[0]]
    return _validate.largest_norm("I - L(k) A(k+d) F..F B", (np.eye(gain.shape[-2]) - g @ mk for g, mk in zip(gains, markov)))


def relative_degree_of(plant: Any, x0: np.ndarray, u0: np.ndarray) -> int:
    """The relative degree d of ``plant`` along its trial with input u0 (r, n) from x0:
    the smallest d with A(k+d) F_{k+d-1}..F_{k+1} B(x(k), k) != 0 for every k. Raises
    ParameterError when no input moves an output within the horizon."""
    from .plants import SingleLink

    if isinstance(plant, SingleLink):
        return 1  # A(k+1) B = (0, dt/(n J)) for every x
    try:
        d = _core.relative_degree(plant._native(), x0, np.ascontiguousarray(u0.T))
    except IlcError:
        return 1  # the first trial itself is not finite: the run says where it diverges
    if d is None:
        raise _validate.ParameterError("plant: no input moves an output within the horizon (no relative degree d <= n)")
    return d


@dataclass(frozen=True, eq=False, init=False)
class LearningLaw(Law):
    """Law (3), the P-type law of the paper: ``u_{i+1}(k) = u_i(k) + L(k) e_i(k+d)``, with
    ``learning_gain`` an (r, m) array L, the same at every k, or an (n, r, m) array of
    L(k), k = 0..n-1. Columns follow the order of the outputs y. ``relative_degree`` d
    (None: found from the plant along the first trial; 1 for the paper's plant)."""

    kind: ClassVar[str] = "p"

    learning_gain: Any
    relative_degree: int | None = None

    def __init__(self, learning_gain: Any, relative_degree: int | None = None) -> None:
        # The fields' own (a test checks that they agree), checked and set in one update
        # rather than the generated __init__'s object.__setattr__ per field of a frozen
        # dataclass and then its __post_init__.
        self.__dict__.update(learning_gain=_gain("learning_gain", learning_gain), relative_degree=_degree(relative_degree))

    def _native(self, d: int = 1) -> _core.Law:
        """The Rust law for relative degree d, built once per (immutable) law object."""
        cache = self.__dict__.setdefault("_native_cache", {})
        if d not in cache:
            cache[d] = _core.Law.p_type(self.learning_gain, d)
        return cache[d]

    def _check(self, plant: Any, n: int) -> None:
        _, r, m = plant.dims
        _check_gain("learning_gain", self.learning_gain, r, m, n)

    def _native_for(self, plant: Any, n: int, u0: np.ndarray, d: int = 1) -> _core.Law:
        return self._native(self.relative_degree or d)

    def _degree_needed(self) -> bool:
        return self.relative_degree is None

    @property
    def time_varying(self) -> bool:
        return self.learning_gain.ndim == 3

    @property
    def shape(self) -> tuple[int, int]:
        """(r, m)."""
        r, m = self.learning_gain.shape[-2:]
        return r, m

    def gain_at(self, k: int) -> np.ndarray:
        """L(k)."""
        k = _validate.integer("k", k)
        if self.time_varying and k >= self.learning_gain.shape[0]:
            raise _validate.ParameterError(f"k: the gain is given for k = 0..{self.learning_gain.shape[0] - 1}, got k = {k}")
        return self.learning_gain[k] if self.time_varying else self.learning_gain

    def checked_gain(self, n: int) -> np.ndarray:
        """The gain, checked for a horizon of n steps."""
        r, m = self.shape
        n = _validate.integer("n", n, minimum=1)
        g = self.learning_gain  # finite since __post_init__, and read-only
        if g.ndim == 3:
            _validate.check_shape("learning_gain", g, (n, r, m), "(n, r, m) for a time-varying L(k)")
        return g

    def update(self, u: Any, e: Any) -> np.ndarray:
        """u_{i+1} from u_i of shape (r, n) and e_i of shape (m, n+1) (relative degree 1)."""
        r, m = self.shape
        u = _validate.array("u", u, (r, None), "(r, n)")
        n = u.shape[1]
        e = _validate.array("e", e, (m, n + 1), "(m, n+1)")
        out = _core.update(self.checked_gain(n), np.ascontiguousarray(u.T), np.ascontiguousarray(e.T))
        if not np.isfinite(out).all():  # finite u, L and e whose u + L e overflows
            k = int(np.argwhere(~np.isfinite(out))[0][0])
            raise DivergenceError(f"update: the next input is not finite at k = {k} (u + L(k) e(k+1) overflows)", step=k)
        return out.T


@dataclass(frozen=True, eq=False)
class PDLaw(Law):
    """The PD-type law (Arimoto; Saab): ``u_{i+1}(k) = u_i(k) + Γp(k) e_i(k+d) +
    Γd(k) (e_i(k+d) - e_i(k+d-1))``, k = 0..n-d. ``gain_p`` and ``gain_d`` are (r, m) or
    (n, r, m); with ``gain_p`` zero it is the D-type law. Condition (4)'s analogue uses
    Γp + Γd (the difference term adds nothing at u(k)'s own step)."""

    kind: ClassVar[str] = "pd"

    gain_p: Any
    gain_d: Any
    relative_degree: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "gain_p", _gain("gain_p", self.gain_p))
        object.__setattr__(self, "gain_d", _gain("gain_d", self.gain_d))
        object.__setattr__(self, "relative_degree", _degree(self.relative_degree))

    def _check(self, plant: Any, n: int) -> None:
        _, r, m = plant.dims
        _check_gain("gain_p", self.gain_p, r, m, n)
        _check_gain("gain_d", self.gain_d, r, m, n)

    def _native_for(self, plant: Any, n: int, u0: np.ndarray, d: int = 1) -> _core.Law:
        return _core.Law.pd(self.gain_p, self.gain_d, self.relative_degree or d)

    def _degree_needed(self) -> bool:
        return self.relative_degree is None

    def condition_gain(self, n: int) -> np.ndarray:
        """Γp + Γd, the gain of condition (4)'s analogue, (n, r, m) or (r, m)."""
        n = _validate.integer("n", n, minimum=1)
        p, d = self.gain_p, self.gain_d
        if p.shape[-2:] != d.shape[-2:]:
            raise _validate.DimensionError(f"gain_p, gain_d: expected the same (r, m), got {p.shape[-2:]} and {d.shape[-2:]}")
        for name, g in (("gain_p", p), ("gain_d", d)):
            if g.ndim == 3:  # a time-varying gain: one per step of the horizon
                _validate.check_shape(name, g, (n,) + g.shape[1:], f"(n, r, m) for a time-varying gain, n = {n}")
        if p.ndim != d.ndim:
            p, d = np.broadcast_to(p, (n,) + p.shape[-2:]), np.broadcast_to(d, (n,) + d.shape[-2:])
        return np.ascontiguousarray(p + d)


def _model_native(model: Any, model_x0: Any) -> tuple[Any, Any]:
    """The Rust plant of a law's model, and its initial state (None: the run's x_d(0))."""
    if model is None:
        if model_x0 is not None:
            raise _validate.ParameterError("model_x0: is for a given model; without one the model is the plant itself")
        return None, None
    from .plants import Plant

    _validate.instance("model", model, Plant, "an ilc plant")
    x0 = None if model_x0 is None else _validate.array("model_x0", model_x0, (model.dims[0],), "(p of the model,)")
    return model._native(), x0


def _check_model(model: Any, plant: Any) -> None:
    if model is None:
        return
    (_, r, m), (_, mr, mm) = plant.dims, model.dims
    if (mr, mm) != (r, m):
        raise _validate.DimensionError(f"model: expected r = {r} inputs and m = {m} outputs, as the plant, got r = {mr}, m = {mm}")


def _weight(name: str, value: Any) -> Any:
    """A weight: a number >= 0 (times the identity) or a square matrix."""
    if isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool):
        return _validate.real(name, value, minimum=0.0)
    a = _validate.array(name, value)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise _validate.DimensionError(f"{name}: expected a number or a square matrix, got shape {a.shape}")
    return a


def _check_weight(name: str, value: Any, dim: int, what: str) -> None:
    if isinstance(value, np.ndarray) and value.shape != (dim, dim):
        raise _validate.DimensionError(f"{name}: expected ({dim}, {dim}) ({what}), got {value.shape}")


@dataclass(frozen=True, eq=False)
class FilteredLaw(Law):
    """The filtered law ``u_{i+1} = Q[u_i + L e_i]``.

    L, the learning filter, is one of: ``learning_gain`` Γ (r, m) with a ``lead`` of γ
    samples, (L e)(k) = Γ e(k + γ); the same after a causal filter of each output with
    coefficients ``l_b``, ``l_a`` (as scipy.signal.lfilter takes them); or
    ``inverse_gamma`` times the inverse of ``model`` (default: the plant), L e = γ T^+ e
    (the lifted inverse along the trial, no transfer-function inversion). ``lead``
    defaults to the plant's relative degree. Errors past the trial count as 0.

    Q is a low-pass applied forwards and backwards over the trial (zero phase): given by
    ``q_b``, ``q_a``, or a Butterworth filter of order ``q_order`` with cutoff
    ``q_cutoff`` (Hz) at the sampling interval ``dt`` (default: the plant's ``dt``); or
    none. ``edge`` = "zero" filters from rest without padding, backward pass first (as
    IterativeLearningControl2.jl's HeuristicILC); "pad" as scipy.signal.filtfilt.
    ``filter_deviation`` filters u - u_0 instead of u (u_0 the run's first input).
    """

    kind: ClassVar[str] = "filtered"

    learning_gain: Any = None
    lead: int | None = None
    l_b: Any = None
    l_a: Any = None
    inverse_gamma: float | None = None
    model: Any = None
    model_x0: Any = None
    q_b: Any = None
    q_a: Any = None
    q_cutoff: float | None = None
    q_order: int = 1
    dt: float | None = None
    edge: str = "zero"
    filter_deviation: bool = False

    def __post_init__(self) -> None:
        if (self.learning_gain is None) == (self.inverse_gamma is None):
            raise _validate.ParameterError("learning_gain, inverse_gamma: give one (a gain with a lead, or the inverse of a model)")
        if self.learning_gain is not None:
            object.__setattr__(self, "learning_gain", _gain("learning_gain", self.learning_gain, (2,)))
            if self.model is not None:
                raise _validate.ParameterError("model: is for inverse_gamma (the inverse of a model)")
        else:
            object.__setattr__(self, "inverse_gamma", _validate.real("inverse_gamma", self.inverse_gamma))
            if self.l_b is not None or self.l_a is not None:
                raise _validate.ParameterError("l_b, l_a: a learning filter goes with learning_gain, not with inverse_gamma")
        _model_native(self.model, self.model_x0)
        if self.lead is not None:
            object.__setattr__(self, "lead", _validate.integer("lead", self.lead, minimum=1))
        for b, a in (("l_b", "l_a"), ("q_b", "q_a")):
            if (getattr(self, b) is None) != (getattr(self, a) is None):
                raise _validate.ParameterError(f"{b}, {a}: give both coefficient arrays, or neither")
            if getattr(self, b) is not None:
                for name in (b, a):
                    c = _validate.array(name, getattr(self, name))
                    if c.ndim != 1 or c.size == 0:
                        raise _validate.DimensionError(f"{name}: expected a 1-D array of coefficients, got shape {c.shape}")
                    object.__setattr__(self, name, c)
        if self.q_cutoff is not None:
            if self.q_b is not None:
                raise _validate.ParameterError("q_cutoff, q_b: give the Q filter by its coefficients or by a cutoff, not both")
            object.__setattr__(self, "q_cutoff", _validate.real("q_cutoff", self.q_cutoff, positive=True))
        object.__setattr__(self, "q_order", _validate.integer("q_order", self.q_order, minimum=1, maximum=20))
        if self.dt is not None:
            object.__setattr__(self, "dt", _validate.real("dt", self.dt, positive=True))
        if self.edge not in ("zero", "pad"):
            raise _validate.ParameterError(f"edge: expected 'zero' or 'pad', got {self.edge!r}")
        _validate.instance("filter_deviation", self.filter_deviation, bool, "true or false")

    def _check(self, plant: Any, n: int) -> None:
        _, r, m = plant.dims
        if self.learning_gain is not None:
            _check_gain("learning_gain", self.learning_gain, r, m, n)
        _check_model(self.model, plant)

    def _degree_needed(self) -> bool:
        return self.learning_gain is not None and self.lead is None

    def q_filter(self, plant: Any = None) -> tuple[np.ndarray, np.ndarray] | None:
        """Q's coefficients (b, a), or None for no Q. A cutoff needs ``dt`` or a plant
        with one."""
        if self.q_b is not None:
            return self.q_b, self.q_a
        if self.q_cutoff is None:
            return None
        dt = self.dt if self.dt is not None else getattr(plant, "dt", None)
        if dt is None:
            raise _validate.ParameterError("dt: q_cutoff needs the sampling interval (this plant has no dt; give dt)")
        return _core.butterworth(self.q_order, self.q_cutoff, float(dt))

    def _native_for(self, plant: Any, n: int, u0: np.ndarray, d: int = 1) -> _core.Law:
        q = self.q_filter(plant)
        q_b, q_a = (None, None) if q is None else q
        baseline = np.ascontiguousarray(u0.T) if self.filter_deviation else None
        model, model_x0 = _model_native(self.model, self.model_x0)
        if self.learning_gain is not None:
            return _core.Law.filtered(learning_gain=self.learning_gain, lead=self.lead or d, l_b=self.l_b, l_a=self.l_a, q_b=q_b, q_a=q_a,
                                      edge=self.edge, baseline=baseline)
        return _core.Law.filtered(inverse_gamma=self.inverse_gamma, model=model, model_x0=model_x0, q_b=q_b, q_a=q_a,
                                  edge=self.edge, baseline=baseline)


class _ModelLaw(Law):
    """A model-based law: ``model`` (an ilc plant with the plant's inputs and outputs;
    None: the plant itself) started from ``model_x0`` (None: the run's x_d(0))."""

    model_based: ClassVar[bool] = True

    def _check(self, plant: Any, n: int) -> None:
        _check_model(getattr(self, "model"), plant)


@dataclass(frozen=True, eq=False)
class InverseModelLaw(_ModelLaw):
    """The inverse-model law ``u_{i+1} = u_i + γ T^+ e_i``: T the lifted map of the model
    linearised along the trial, inverted by a sweep through the model (exactly for r = m,
    least squares for r < m). With γ = 1 and an exact linear model the error vanishes in
    one trial."""

    kind: ClassVar[str] = "inverse"

    gamma: float = 1.0
    model: Any = None
    model_x0: Any = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "gamma", _validate.real("gamma", self.gamma))
        _model_native(self.model, self.model_x0)

    def _native_for(self, plant: Any, n: int, u0: np.ndarray, d: int = 1) -> _core.Law:
        return _core.Law.inverse(self.gamma, *_model_native(self.model, self.model_x0))


@dataclass(frozen=True, eq=False)
class GradientLaw(_ModelLaw):
    """The gradient (adjoint) law ``u_{i+1} = u_i + β T^T Q e_i``, T^T Q e by a sweep
    backwards through the model along the trial. ``beta`` None takes 1/||Q^(1/2) T||²
    (power iteration along the first trial); monotone for 0 < β < 2/||Q^(1/2) T||² on a
    linear plant equal to its model. ``q_weight``: a number or an (m, m) matrix."""

    kind: ClassVar[str] = "gradient"

    beta: float | None = None
    q_weight: Any = 1.0
    model: Any = None
    model_x0: Any = None

    def __post_init__(self) -> None:
        if self.beta is not None:
            object.__setattr__(self, "beta", _validate.real("beta", self.beta, positive=True))
        object.__setattr__(self, "q_weight", _weight("q_weight", self.q_weight))
        _model_native(self.model, self.model_x0)

    def _check(self, plant: Any, n: int) -> None:
        super()._check(plant, n)
        _check_weight("q_weight", self.q_weight, plant.dims[2], "m x m")

    def _native_for(self, plant: Any, n: int, u0: np.ndarray, d: int = 1) -> _core.Law:
        return _core.Law.gradient(self.beta, self.q_weight, *_model_native(self.model, self.model_x0))


@dataclass(frozen=True, eq=False)
class NormOptimalLaw(_ModelLaw):
    """The norm-optimal law (Amann, Owens and Rogers): ``u_{i+1} = argmin ||e_{i+1}||²_Q +
    ||u_{i+1} - u_i||²_R`` with e_{i+1} predicted by the model linearised along trial i,
    solved by a Riccati recursion (linear in n). ``q_weight`` (m, m) and ``r_weight``
    (r, r): numbers (times the identity) or matrices. Monotone in ||e|| on a linear plant
    equal to its model."""

    kind: ClassVar[str] = "norm_optimal"

    q_weight: Any = 1.0
    r_weight: Any = 1.0
    model: Any = None
    model_x0: Any = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "q_weight", _weight("q_weight", self.q_weight))
        object.__setattr__(self, "r_weight", _weight("r_weight", self.r_weight))
        _model_native(self.model, self.model_x0)

    def _check(self, plant: Any, n: int) -> None:
        super()._check(plant, n)
        _, r, m = plant.dims
        _check_weight("q_weight", self.q_weight, m, "m x m")
        _check_weight("r_weight", self.r_weight, r, "r x r")

    def _native_for(self, plant: Any, n: int, u0: np.ndarray, d: int = 1) -> _core.Law:
        return _core.Law.norm_optimal(self.q_weight, self.r_weight, *_model_native(self.model, self.model_x0))


@dataclass(frozen=True, eq=False)
class OptimizationLaw(_ModelLaw):
    """Norrlöf's optimization-based law (IterativeLearningControl2.jl's OptimizationILC):
    ``u_{i+1} = Q_o (u_i + L_o e_i)``, Q_o = ((ρ+λ)I + T^T T)^-1 (λI + T^T T),
    L_o = (λI + T^T T)^-1 T^T, the minimiser of ||e - T du||² + λ||du||² + ρ||u_i + du||².
    ρ penalises the input, λ the step. Solved by the Riccati recursion (no n x n
    matrix, so every horizon fits)."""

    kind: ClassVar[str] = "optimization"

    rho: float = 1e-3
    lam: float = 1e-3
    model: Any = None
    model_x0: Any = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "rho", _validate.real("rho", self.rho, minimum=0.0))
        object.__setattr__(self, "lam", _validate.real("lam", self.lam, minimum=0.0))
        _model_native(self.model, self.model_x0)

    def _native_for(self, plant: Any, n: int, u0: np.ndarray, d: int = 1) -> _core.Law:
        return _core.Law.optimization(self.rho, self.lam, *_model_native(self.model, self.model_x0))


def _check_bound(name: str, a: np.ndarray | None, dim: int, steps: int, what: str) -> None:
    if a is not None and a.ndim >= 1 and a.shape not in ((dim,), (dim, steps)):
        raise _validate.DimensionError(f"{name}: expected a number, ({dim},) or ({dim}, {steps}) ({what}), got {a.shape}")


def _flat_bound(a: np.ndarray | None, skip_first_step: bool = False) -> np.ndarray | None:
    """A bound as the core takes it: 1 value, one per channel, or time-major."""
    if a is None:
        return None
    if a.ndim == 2:
        return np.ascontiguousarray((a[:, 1:] if skip_first_step else a).T).ravel()
    return np.atleast_1d(a).astype(np.float64)


@dataclass(frozen=True, eq=False)
class ConstrainedLaw(_ModelLaw):
    """The constrained law: each trial, a QP for the next input,
    ``u_{i+1} = u_i + du``, ``du = argmin du^T H du + 2 step g^T du`` with
    ``H = T^T Q T + R + S`` and ``g = -T^T Q e_i + S u_i``, subject to
    ``u_min <= u <= u_max``, ``|u(k+1) - u(k)| <= du_max`` and
    ``y_min <= y_i + T du <= y_max`` (the outputs the model predicts, k = 1..n).

    With ``step = 1`` the next input minimises ``||e_{i+1}||²_Q + ||u_{i+1} - u_i||²_R +
    ||u_{i+1}||²_S`` under the constraints (without them: :class:`NormOptimalLaw` for
    S = 0, :class:`OptimizationLaw` for Q = I, R = lam, S = rho). ``step < 1`` is the
    relaxed step of Liao-McPherson et al. (2022), which IterativeLearningControl2.jl's
    ``ConstrainedILC`` implements with ``α = 2 step`` and its ``R`` as ``s_weight``.
    R + S must be positive definite.

    Each bound is optional: a number, one value per channel, or one per channel and step,
    shaped as the signal (u_min, u_max: (r, n); du_max: (r, n-1), as ``np.diff(u)``;
    y_min, y_max: (m, n+1), as y, whose column 0 is not used: no input moves y(0));
    ``-inf``/``inf`` is no bound. The first trial's input must meet the input bounds.
    The QP is solved by Clarabel, sparse in the horizon (time linear in n). Constraints
    that cannot be met raise :class:`~ilc.errors.InfeasibleError` naming the trial, the
    step and the constraint; a solver failure raises :class:`~ilc.errors.SolverError`.

    ``iterations`` > 1 (with ``step = 1``) solves up to that many QPs per trial, each about
    the candidate input of the one before (sequential quadratic programming): the outputs
    of the next trial are predicted as ``y_i + y_model(u) - y_model(u_i)`` with the model
    itself, not its linearisation about trial i, so that on a nonlinear model the output
    bounds hold for the model's prediction (on a plant equal to its model: from the first
    trial)."""

    kind: ClassVar[str] = "constrained"

    q_weight: Any = 1.0
    r_weight: Any = 1.0
    s_weight: Any = 0.0
    step: float = 1.0
    u_min: Any = None
    u_max: Any = None
    du_max: Any = None
    y_min: Any = None
    y_max: Any = None
    model: Any = None
    model_x0: Any = None
    iterations: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "iterations", _validate.integer("iterations", self.iterations, minimum=1, maximum=100))
        for name in ("q_weight", "r_weight", "s_weight"):
            object.__setattr__(self, name, _weight(name, getattr(self, name)))
        step = _validate.real("step", self.step, positive=True)
        if step > 1.0:
            raise _validate.ParameterError(f"step: must be in (0, 1], got {step}")
        object.__setattr__(self, "step", step)
        for name in ("u_min", "u_max", "du_max", "y_min", "y_max"):
            object.__setattr__(self, name, _validate.bound(name, getattr(self, name)))
        _model_native(self.model, self.model_x0)

    def _check(self, plant: Any, n: int) -> None:
        super()._check(plant, n)
        _, r, m = plant.dims
        _check_weight("q_weight", self.q_weight, m, "m x m")
        _check_weight("r_weight", self.r_weight, r, "r x r")
        _check_weight("s_weight", self.s_weight, r, "r x r")
        _check_bound("u_min", self.u_min, r, n, "r inputs, n steps")
        _check_bound("u_max", self.u_max, r, n, "r inputs, n steps")
        _check_bound("du_max", self.du_max, r, n - 1, "r inputs, n - 1 changes")
        _check_bound("y_min", self.y_min, m, n + 1, "m outputs, k = 0..n")
        _check_bound("y_max", self.y_max, m, n + 1, "m outputs, k = 0..n")

    def _native_for(self, plant: Any, n: int, u0: np.ndarray, d: int = 1) -> _core.Law:
        bounds = {name: _flat_bound(getattr(self, name), name.startswith("y")) for name in ("u_min", "u_max", "du_max", "y_min", "y_max")}
        model, model_x0 = _model_native(self.model, self.model_x0)
        return _core.Law.constrained(self.q_weight, self.r_weight, self.s_weight, self.step, **bounds, model=model, model_x0=model_x0,
                                     iterations=self.iterations)


@dataclass(frozen=True, eq=False)
class ModelFreeLaw(Law):
    """The model-free gradient law (Huo et al.; IterativeLearningControl2.jl's
    ModelFreeILC): per trial two extra experiments, the constant mean input û and
    û + α rev(e_i); then ``u_{i+1} = u_i + (β/α) rev(y_2 - y_1)``. For an LTI plant this
    is the gradient law ``β T^T e_i`` with the plant's own T: no model needed. Needs
    r = m."""

    kind: ClassVar[str] = "model_free"
    experiments_per_trial: ClassVar[int] = 3

    beta: float = 1.0
    alpha: float = 1.0

    def __post_init__(self) -> None:
        for name in ("alpha", "beta"):
            v = _validate.real(name, getattr(self, name))
            if v == 0:
                raise _validate.ParameterError(f"{name}: must be nonzero")
            object.__setattr__(self, name, v)

    def _check(self, plant: Any, n: int) -> None:
        _, r, m = plant.dims
        if r != m:
            raise _validate.DimensionError(f"plant: the model-free law needs as many inputs as outputs (r = {r}, m = {m})")

    def _native_for(self, plant: Any, n: int, u0: np.ndarray, d: int = 1) -> _core.Law:
        return _core.Law.model_free(self.alpha, self.beta)


def filter_coefficients(system: Any) -> tuple[np.ndarray, np.ndarray]:
    """The (b, a) coefficients in powers of z^-1 (as scipy.signal.lfilter and
    :class:`FilteredLaw` take them) of a discrete SISO python-control transfer function
    (or anything with ``num`` and ``den`` in descending powers of z): the numerator is
    padded with leading zeros to the denominator's length, so that a strictly proper
    filter keeps its delay."""
    try:
        num = np.atleast_1d(np.squeeze(_validate.floats("system numerator", system.num, object)).tolist())
        den = np.atleast_1d(np.squeeze(_validate.floats("system denominator", system.den, object)).tolist())
        b, a = _validate.floats("system numerator", num).ravel(), _validate.floats("system denominator", den).ravel()
    except _validate.ParameterError:  # too large, or an integer beyond the float range
        raise
    except (AttributeError, TypeError, ValueError) as exc:
        raise _validate.ArgumentTypeError(f"system: expected a SISO transfer function with num and den, got {type(system).__name__} ({exc})") from None
    if getattr(system, "dt", 1) in (None, 0, False):
        raise _validate.ParameterError("system: expected a discrete-time transfer function (dt > 0)")
    b, a = np.trim_zeros(b, "f"), np.trim_zeros(a, "f")
    if a.size == 0 or b.size > a.size:
        raise _validate.ParameterError(f"system: expected a proper transfer function, got numerator degree {b.size - 1} over {a.size - 1}")
    b = np.concatenate([np.zeros(a.size - b.size), b])
    return _validate.array("system numerator", b), _validate.array("system denominator", a)


#: The laws a configuration's ``[law] type`` names.
LAWS: dict[str, type[Law]] = {cls.kind: cls for cls in (LearningLaw, PDLaw, FilteredLaw, InverseModelLaw, GradientLaw,
                                                          NormOptimalLaw, OptimizationLaw, ModelFreeLaw, ConstrainedLaw)}
