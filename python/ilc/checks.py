"""The convergence check of each learning law, as ``ilc analyze`` prints it.

Every law gets two kinds of check:

* its own criterion: condition (4) for law (3) and its analogue for the PD law (with
  Γp + Γd, and A(k+d) F..F B for relative degree d); for the filtered law on an LTI plant
  Norrlöf's frequency criterion sup_w |Q(e^jw)|² ||I - L(e^jw) G(e^jw)|| < 1; for the
  gradient and model-free laws the step-size bound β ||Q^(1/2) T||² < 2 (monotone
  decrease of ||e|| on a linear plant); for the norm-optimal law the monotonicity it
  guarantees on a linear plant equal to its model; for the inverse-model law |1 - γ|.
* the lifted iteration map u_{i+1} = M u_i + c of the law on the plant, linearised
  along the first trial: M measured from the law itself (one trial per input
  coordinate, central differences, so any law, a user's own included; the inputs that
  move no output within the trial, which every law leaves alone, left out), with its
  spectral radius (< 1: the iteration converges), its norm (< 1: monotonically) and the
  peak of ||M^j|| (the learning transient: condition (4) can hold while the error first
  grows by that factor). Measured for horizons with n r <= ``max_dim`` (default 400).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import _core, _validate
from .law import FilteredLaw, GradientLaw, InverseModelLaw, Law, LearningLaw, ModelFreeLaw, NormOptimalLaw, OptimizationLaw, PDLaw
from .plants import KnownInputs, LinearTimeVarying, Plant


@dataclass(frozen=True, eq=False)
class LawCheck:
    """What :func:`check_law` found. ``criterion``: the law's own condition, with its
    ``value`` and whether it ``holds`` (None: not applicable to this plant, with the reason
    in ``note``). ``spectral_radius``, ``norm`` and ``peak_norm`` (at ``peak_power``) of the
    lifted iteration map M along the first trial (None when the horizon is too long)."""

    law: str
    criterion: str
    value: float | None
    holds: bool | None
    note: str = ""
    spectral_radius: float | None = None
    norm: float | None = None
    peak_norm: float | None = None
    peak_power: int | None = None
    iteration_map: np.ndarray | None = field(default=None, repr=False)

    def lines(self) -> list[str]:
        out = []
        # condition (4) governs the limit, not the way there (the lifted map below does)
        limit = ": converges in the limit" if self.criterion.startswith("condition (4)") else ""
        verdict = f"holds{limit}" if self.holds else "FAILS"
        if self.holds is None:
            out.append(f"{self.criterion}: not checked ({self.note})")
        elif self.value is None:
            out.append(f"{self.criterion}: {verdict}" + (f" ({self.note})" if self.note else ""))
        else:
            out.append(f"{self.criterion} = {self.value:.6g}: {verdict}" + (f" ({self.note})" if self.note else ""))
        # (the lifted map's numbers are found together: all or none)
        if self.spectral_radius is not None and self.norm is not None and self.peak_norm is not None:
            out.append(f"lifted iteration map M along the first trial: spectral radius {self.spectral_radius:.6g} "
                       f"({'converges' if self.spectral_radius < 1 else 'does NOT converge'}), ||M|| = {self.norm:.6g} "
                       f"({'monotone' if self.norm < 1 else 'not monotone'}), peak ||M^j|| = {self.peak_norm:.4g} at j = {self.peak_power}")
            if self.peak_norm > 10:
                out.append(f"  warning: the learning transient may grow the input error by up to {self.peak_norm:.3g}x before it falls")
        return out

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in ("law", "criterion", "value", "holds", "note", "spectral_radius", "norm",
                                               "peak_norm", "peak_power")}


def _lti(plant: Plant) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(A, B, C) of an LTI plant from its learned inputs, or None."""
    if isinstance(plant, KnownInputs):
        inner = _lti(plant.plant)
        return None if inner is None else (inner[0], inner[1][:, list(plant.learned)], inner[2])
    if isinstance(plant, LinearTimeVarying) and plant.A.ndim == 2 and plant.B.ndim == 2 and plant.C.ndim == 2:
        return plant.A, plant.B, plant.C
    return None


def _response(abc: tuple[np.ndarray, np.ndarray, np.ndarray], w: np.ndarray) -> np.ndarray:
    """G(e^jw) = C (e^jw I - A)^-1 B for each w: (len(w), m, r); infinite at a pole on
    the unit circle."""
    A, B, C = abc
    eye = np.eye(A.shape[0])
    out = np.full((len(w), C.shape[0], B.shape[1]), np.inf, dtype=complex)
    for i, wi in enumerate(w):
        try:
            out[i] = C @ np.linalg.solve(np.exp(1j * wi) * eye - A, B)
        except np.linalg.LinAlgError:
            pass  # a pole on the unit circle at wi
    return out


def _plant_side(G: np.ndarray, L: np.ndarray) -> np.ndarray:
    """||I - L(e^jw) G(e^jw)|| for each frequency of G and L (len(w), ., .): the plant's
    side of Norrlöf's criterion; infinite where G is (a pole on the unit circle)."""
    eye = np.eye(L.shape[1])
    return np.array([np.linalg.norm(eye - L[i] @ G[i], 2) if np.all(np.isfinite(G[i])) else np.inf for i in range(len(G))])


def _filter_response(b: np.ndarray, a: np.ndarray, w: np.ndarray) -> np.ndarray:
    z = np.exp(-1j * w)
    return np.polyval(np.asarray(b)[::-1], z) / np.polyval(np.asarray(a)[::-1], z)


def iteration_map(plant: Plant, law: Law, reference: Any, x0: Any, u0: Any = None) -> np.ndarray:
    """M = d u_{i+1} / d u_i of ``law`` on ``plant`` at u0 (default 0), (n r, n r) on the
    inputs stacked time-major, measured by central differences of one-trial runs without
    disturbance (exact up to round-off when plant and law are linear)."""
    from .run import LearningRun

    _, r, m = plant.dims
    ref = _validate.array("reference", reference, (m, None), "(m, n+1)")
    n = ref.shape[1] - 1
    if n < 1:
        raise _validate.DimensionError(f"reference: needs at least 2 time steps (n >= 1), got shape {ref.shape}")
    _validate.check_memory("reference", f"the iteration map (n r x n r = {n * r} x {n * r})", (n * r) ** 2,
                           advice="use a shorter reference, or ilc.theory.lifted_analysis (it never forms the map)")
    u0 = np.zeros((r, n)) if u0 is None else _validate.array("u0", u0, (r, n), "(r, n)")
    flat = u0.T.reshape(-1).copy()
    scale = max(1.0, float(np.max(np.abs(flat))))
    h = 1e-4 * scale

    def step(v: np.ndarray) -> np.ndarray:
        run = LearningRun(plant, law, ref, x0, trials=1, u0=v.reshape(n, r).T, keep_history=False)
        return run.run().next_input.T.reshape(-1)

    import warnings

    M = np.empty((n * r, n * r))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the condition warning, once per column
        for j in range(n * r):
            up, down = flat.copy(), flat.copy()
            up[j] += h
            down[j] -= h
            M[:, j] = (step(up) - step(down)) / (2 * h)
    return M


def _live_inputs(plant: Plant, x0: np.ndarray, u: np.ndarray) -> list[int]:
    """The input coordinates (stacked time-major) that move some output within the trial,
    by central differences of rollouts."""
    r, n = u.shape
    flat = u.T.reshape(-1)
    h = 1e-4 * max(1.0, float(np.max(np.abs(flat))))
    responses = []
    for j in range(n * r):
        up, down = flat.copy(), flat.copy()
        up[j] += h
        down[j] -= h
        yu = plant.rollout(x0, up.reshape(n, r).T)[1]
        yd = plant.rollout(x0, down.reshape(n, r).T)[1]
        responses.append(float(np.max(np.abs(yu - yd))) / (2 * h))
    scale = max(responses) if responses else 0.0
    return [j for j, v in enumerate(responses) if v > 1e-9 * scale]


def check_law(plant: Plant, law: Law, reference: Any, x0: Any, u0: Any = None, max_dim: int = 400,
              max_power: int = 50) -> LawCheck:
    """The law's convergence check on ``plant`` towards ``reference`` from ``x0`` (see the
    module's docs)."""
    _validate.instance("plant", plant, Plant, "an ilc plant")
    _validate.instance("law", law, Law, "an ilc law")
    max_dim = _validate.integer("max_dim", max_dim)
    max_power = _validate.integer("max_power", max_power)
    p, r, m = plant.dims
    ref = _validate.array("reference", reference, (m, None), "(m, n+1)")
    n = ref.shape[1] - 1
    x0 = _validate.array("x0", x0, (p,), "(p,)")
    u = np.zeros((r, n)) if u0 is None else _validate.array("u0", u0, (r, n), "(r, n)")
    law._check(plant, n)
    criterion, value, holds, note = _criterion(plant, law, ref, x0, u)
    fields: dict[str, Any] = {}
    if n * r <= max_dim:
        M = iteration_map(plant, law, ref, x0, u)
        # Inputs that move no output within the trial (the last d-1 for relative degree
        # d) are left as they are by every law: an eigenvalue 1 of M that is no failure
        # to converge. The map is taken on the others.
        live = _live_inputs(plant, x0, u)
        if not live:
            note = (note + "; " if note else "") + "no input moves an output within the trial: there is no lifted map to measure"
        else:
            fields = _map_fields(M, live, max_power)
            left_out = fields.pop("note")
            if left_out:
                note = (note + "; " if note else "") + left_out
    return LawCheck(law.kind, criterion, value, holds, note, **fields)


def _map_fields(M: np.ndarray, live: list[int], max_power: int) -> dict[str, Any]:
    """The LawCheck fields of the lifted map M on its ``live`` inputs (and a note on those left out)."""
    note = ""
    if len(live) < M.shape[0]:
        dead = M.shape[0] - len(live)
        M = M[np.ix_(live, live)]
        note = f"the lifted map leaves out the {dead} input{'s' if dead > 1 else ''} that move{'' if dead > 1 else 's'} no output within the trial"
    powers, peak, peak_j = np.eye(M.shape[0]), 1.0, 0
    for j in range(1, max_power + 1):
        with np.errstate(over="ignore", invalid="ignore"):
            powers = M @ powers
        if not np.isfinite(powers).all():  # ||M^j|| beyond the float range: the peak is inf
            peak, peak_j = np.inf, j
            break
        norm_j = float(np.linalg.norm(powers, 2))
        if norm_j > peak:
            peak, peak_j = norm_j, j
    return dict(spectral_radius=float(np.max(np.abs(np.linalg.eigvals(M)))), norm=float(np.linalg.norm(M, 2)),
                peak_norm=peak, peak_power=peak_j, iteration_map=M, note=note)


def _criterion(plant: Plant, law: Law, ref: np.ndarray, x0: np.ndarray, u: np.ndarray) -> tuple[str, float | None, bool | None, str]:
    n = ref.shape[1] - 1
    if isinstance(law, (LearningLaw, PDLaw)):
        from .law import condition_gain_of, markov_rho, relative_degree_of

        gain = condition_gain_of(law, n)
        assert gain is not None  # law (3) or the PD law
        d = law.relative_degree or relative_degree_of(plant, x0, u)
        rho = markov_rho(plant, gain, x0, u, d)
        name = "condition (4): max_k ||I - L(k) A(k+1) B||" if d == 1 else f"condition (4) for d = {d}: max_k ||I - L(k) A(k+{d}) F..F B||"
        if isinstance(law, PDLaw):
            name += " with L = Γp + Γd"
        # exact where the Markov parameters do not depend on the trajectory: B independent
        # of x and, for d > 1, a linear plant (F constant)
        exact = not plant._native().input_matrix_depends_on_state and (d == 1 or _lti(plant) is not None)
        reason = ("exact: B does not depend on x" if d == 1 else "exact: a linear plant") if exact else "along the first trial"
        return name, rho, rho < 1, reason
    if isinstance(law, FilteredLaw):
        abc = _lti(plant)
        if abc is None:
            return "sup_w |Q|^2 ||I - L G||", None, None, "the frequency criterion needs an LTI plant; see the lifted map below"
        w = np.linspace(0.0, np.pi, 2049)
        G = _response(abc, w)
        q = law.q_filter(plant)
        Q2 = np.ones_like(w) if q is None else np.abs(_filter_response(q[0], q[1], w)) ** 2
        if law.learning_gain is not None:
            F = np.ones_like(w, dtype=complex) if law.l_b is None else _filter_response(law.l_b, law.l_a, w)
            lead = law.lead or 1
            L = law.learning_gain[None] * (F * np.exp(1j * w * lead))[:, None, None]
        else:
            model = law.model if law.model is not None else plant
            mabc = _lti(model)
            if mabc is None:
                return "sup_w |Q|^2 ||I - L G||", None, None, "the model is not LTI"
            L = law.inverse_gamma * np.linalg.pinv(_response(mabc, w))
        poles = [i for i in range(len(w)) if not np.all(np.isfinite(G[i]))]
        finite = [i for i in range(len(w)) if i not in poles]
        side = _plant_side(G, L)
        worst = max(float(Q2[i] * side[i]) for i in finite) if finite else np.inf
        note = "LTI plant, 2049 frequencies"
        if poles:
            worst = np.inf
            note += f"; the plant has a pole on the unit circle at w = {w[poles[0]]:.4g} rad/sample, where the criterion fails (an infinite horizon's)"
        return "Norrlöf's criterion sup_w |Q(e^jw)|^2 ||I - L(e^jw) G(e^jw)||", worst, worst < 1, note
    if isinstance(law, (GradientLaw, ModelFreeLaw)):
        model = law.model if isinstance(law, GradientLaw) else None  # the model-free law has neither
        native = model._native() if model is not None else plant._native()
        x, _ = plant.rollout(x0, u)
        weight = law.q_weight if isinstance(law, GradientLaw) else 1.0
        qm = weight * np.eye(plant.dims[2]) if not isinstance(weight, np.ndarray) else weight
        norm2 = _gain_squared(native, x, u, qm)
        beta = law.beta if law.beta is not None else 1.0 / norm2
        value = beta * norm2
        note = "the plant's own T (no model)" if isinstance(law, ModelFreeLaw) else "with the model's T; monotone on a linear plant equal to it"
        return "step size beta ||Q^(1/2) T||^2 (< 2)", value, value < 2, note
    if isinstance(law, NormOptimalLaw):
        return "monotone decrease of ||e||", None, True, "guaranteed for Q, R > 0 on a linear plant equal to the model; the lifted map says it for this plant"
    if isinstance(law, OptimizationLaw):
        return "convergence", None, True, "on a linear plant equal to the model, to an error floor set by rho; the lifted map says it for this plant"
    if isinstance(law, InverseModelLaw):
        g = abs(1 - law.gamma)
        return "|1 - gamma| (error factor per trial with an exact model)", g, g < 1, "with an exact model; see the lifted map for this plant"
    return "law's own criterion", None, None, "none known for this law"


def _gain_squared(native: Any, x: np.ndarray, u: np.ndarray, q: np.ndarray) -> float:
    """||Q^(1/2) T||² along the trial (x, u), by power iteration on T^T Q T."""
    n, r = u.shape[1], u.shape[0]
    states, inputs = np.ascontiguousarray(x.T), np.ascontiguousarray(u.T)
    m = native.dims[2]
    gain = np.zeros((r, m))
    v = np.ones(n * r)
    est = 0.0
    for _ in range(100):
        v /= np.linalg.norm(v)
        tv = _core.lifted_apply(native, states, inputs, gain, "P", v)
        qtv = (tv.reshape(n, m) @ q.T).reshape(-1)
        est = float(tv @ qtv)
        v = _core.lifted_apply(native, states, inputs, gain, "PT", qtv)
    return est
