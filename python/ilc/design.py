"""Help choosing gains and filters, each design checked by running it.

- :func:`p_gain`: for law (3), the gains L(k) that minimise the worst rho of condition (4),
  max over x of ||I - L(k) A(k+1) B(x, k)||, over a box of states (or exactly, where B does
  not depend on x), with the rho achieved and where; optionally scaled down until the
  learning transient predicted from the lifted view stays below a given factor.
- :func:`q_cutoff`: for an LTI plant and a gain with its lead, the highest cutoff of a
  Butterworth Q filter for which Norrlöf's criterion sup_w |Q(e^jw)|^2 ||I - L G(e^jw)||
  stays below 1 - margin, with the plot of both sides over frequency.
- :func:`gradient_step` and :func:`norm_optimal_weights`: the gradient law's step and the
  norm-optimal law's R (for Q = 1) from a target rate ||e_1|| / ||e_0|| of this run's first
  error, by the lifted map T of the plant along the first trial.

Each result's ``check(...)`` runs the design and returns the prediction next to the
measured run (docs/design.md). ``p_gain`` needs scipy (``pip install ilc[design]``).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _validate
from .checks import _criterion, _filter_response, _lti, _plant_side, _response
from .errors import DivergenceError
from .law import FilteredLaw, GradientLaw, LearningLaw, NormOptimalLaw, PDLaw
from .plants import Plant
from .theory import FilterWarning, invert_reference, lifted_analysis

if TYPE_CHECKING:  # matplotlib is optional
    from matplotlib.figure import Figure


def _checked(plant: Any, reference: Any, x0: Any) -> tuple[int, int, int, np.ndarray, int, np.ndarray]:
    """(p, r, m, y_d, n, x0) of a design's arguments, each checked."""
    if not isinstance(plant, Plant):
        raise _validate.ArgumentTypeError(f"plant: expected an ilc plant, got {type(plant).__name__}")
    p, r, m = plant.dims
    ref = _validate.array("reference", reference, (m, None), "(m, n+1)")
    n = ref.shape[1] - 1
    if n < 1:
        raise _validate.DimensionError("reference: needs at least 2 samples (k = 0..n, n >= 1)")
    return p, r, m, ref, n, _validate.array("x0", x0, (p,), "(p,)")


# --------------------------------------------------------------------------- law (3)


def _minimax_gain(blocks: list[np.ndarray]) -> tuple[np.ndarray, float, int]:
    """The L (r x m) minimising max_j ||I - L M_j||_2 over the blocks M_j (m x r), the
    value, and the j where it is attained. r = 1 is a linear program (|1 - L M_j| is
    affine in L on each side), solved exactly; r > 1 the convex problem by SLSQP on its
    epigraph, from the least-squares inverse of the mean block."""
    try:
        from scipy.optimize import linprog, minimize
    except ImportError:
        raise _validate.ParameterError("ilc.design.p_gain needs scipy (pip install ilc[design])") from None

    m, r = blocks[0].shape
    M = np.array(blocks)
    if r == 1:
        # min t  s.t.  1 - L.M_j <= t,  L.M_j - 1 <= t   (variables L (m), t)
        rows = M[:, :, 0]
        a_ub = np.block([[-rows, -np.ones((len(rows), 1))], [rows, -np.ones((len(rows), 1))]])
        b_ub = np.concatenate([-np.ones(len(rows)), np.ones(len(rows))])
        c = np.zeros(m + 1)
        c[-1] = 1.0
        sol = linprog(c, A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * m + [(0, None)], method="highs")
        if sol.status != 0:
            raise _validate.ParameterError(f"the minimax gain's linear program failed: {sol.message}")
        # Among the gains that attain the minimax value (a face of the LP, when m > 1), the
        # least-norm one: the smallest gain in every direction the blocks do not constrain.
        t = sol.x[-1] + 1e-12 * max(1.0, sol.x[-1])
        least = minimize(lambda v: float(v @ v), sol.x[:m], jac=lambda v: 2 * v, method="SLSQP",
                         constraints=[{"type": "ineq", "fun": lambda v: t - np.abs(1.0 - rows @ v)}],
                         options={"maxiter": 200, "ftol": 1e-15})
        v = least.x if np.abs(1.0 - rows @ least.x).max() <= t else sol.x[:m]
        L = v.reshape(1, m)
    else:
        eye = np.eye(r)

        def norms(v: np.ndarray) -> np.ndarray:
            L = v[:-1].reshape(r, m)
            return np.array([np.linalg.norm(eye - L @ Mj, 2) for Mj in M])

        start = np.linalg.pinv(M.mean(axis=0)).reshape(-1)
        v0 = np.concatenate([start, [norms(np.concatenate([start, [0.0]])).max()]])
        sol = minimize(lambda v: v[-1], v0, method="SLSQP", constraints=[{"type": "ineq", "fun": lambda v: v[-1] - norms(v)}],
                       options={"maxiter": 500, "ftol": 1e-12})
        L = sol.x[:-1].reshape(r, m)
        if norms(sol.x).max() > norms(v0).max():  # never return worse than the start
            L = start.reshape(r, m)
    values = np.array([np.linalg.norm(np.eye(r) - L @ Mj, 2) for Mj in M])
    worst = int(np.argmax(values))
    return L, float(values[worst]), worst


def _states(plant: Plant, x0: np.ndarray, lower: Any, upper: Any, samples: int, seed: int) -> np.ndarray:
    """The states condition (4) is minimised over: x0 alone where B does not depend on x,
    else the box's corners (up to p = 10) and uniform samples."""
    p = plant.dims[0]
    if not plant._native().input_matrix_depends_on_state:
        return x0[None, :]
    if lower is None or upper is None:
        raise _validate.ParameterError("lower, upper: this plant's B depends on x; give the box of states over which "
                                       "condition (4) is to hold")
    lo = _validate.array("lower", lower, (p,), "(p,)")
    hi = _validate.array("upper", upper, (p,), "(p,)")
    if np.any(lo > hi):
        raise _validate.ParameterError("lower, upper: lower must be <= upper in every state")
    corners = np.array([[hi[i] if (c >> i) & 1 else lo[i] for i in range(p)] for c in range(2**p)]) if p <= 10 else np.empty((0, p))
    rng = np.random.default_rng(seed)
    return np.vstack([corners, lo + (hi - lo) * rng.random((samples, p))])


@dataclass(frozen=True, eq=False)
class GainDesign:
    """A designed law (3) (or PD law, L = Γp + Γd): ``law``; ``rho`` = max over k and the
    design's states of ||I - L(k) A(k+1) B(x, k)|| (exact where ``exact``: B does not depend on x), attained
    at ``worst_step``, ``worst_state``; ``scale`` the factor applied to the rho-optimal gain
    to meet ``max_transient``. The lifted view along the first trial (u_0 = 0): ``peak``,
    the worst growth max_j ||M^j|| of the input error over any first input error, and,
    where the reference is reachable, ``predicted`` (j = 0..max_power), ||M^j du_0|| /
    ||du_0|| for this run's own first input error du_0 = u_d - u_0."""

    law: Any  # LearningLaw, or PDLaw with derivative_share
    rho: float
    worst_step: int
    worst_state: np.ndarray = field(repr=False)
    exact: bool
    scale: float
    peak: float
    predicted: np.ndarray | None = field(repr=False)
    spectral_radius: float
    plant: Plant = field(repr=False)
    reference: np.ndarray = field(repr=False)
    x0: np.ndarray = field(repr=False)

    def lines(self) -> list[str]:
        how = "exact: B does not depend on x" if self.exact else "over the design's sampled box of states"
        name = "PD law gains (condition (4) with L = Γp + Γd)" if isinstance(self.law, PDLaw) else "law (3) gain"
        out = [f"{name}: rho = {self.rho:.6g} ({how}), worst at k = {self.worst_step}"]
        if self.scale != 1.0:
            out.append(f"  scaled by {self.scale:.4g} from the rho-optimal gain, to keep the learning transient down")
        out.append(f"  lifted view along the first trial: asymptotic rate (spectral radius) {self.spectral_radius:.4g}, "
                   f"worst transient max_j ||M^j|| = {self.peak:.4g}")
        if self.predicted is not None:
            out.append(f"  this run's input error: predicted peak {self.predicted.max():.4g} x its first value")
        return out

    def check(self, trials: int | None = None) -> "DesignCheck":
        """Runs the design (no disturbance, u_0 = 0; by default as many trials as the
        prediction has powers) and measures what it predicted."""
        from .run import LearningRun

        if trials is None:
            trials = len(self.predicted) if self.predicted is not None else 30
        trials = _validate.integer("trials", trials, minimum=2)
        diverged = None
        try:
            result = LearningRun(self.plant, self.law, self.reference, self.x0, trials=trials, keep_history=True).run()
        except DivergenceError as exc:  # the transient the prediction warned of: keep what ran
            partial = getattr(exc, "result", None)
            if partial is None or partial.trials == 0:
                raise
            result, diverged, trials = partial, partial.trials, partial.trials
        inversion = invert_reference(self.plant, self.reference, self.x0)
        assert result.x is not None  # keep_history=True
        measured_rho = _rho_along(self.plant, self.law, result.x)
        du = np.linalg.norm((result.u - inversion.u[None]).reshape(trials, -1), axis=1)
        ratio = du / du[0] if du[0] > 0 else np.zeros_like(du)
        predicted = self.predicted
        return DesignCheck(
            predicted_rho=self.rho, measured_rho=measured_rho,
            predicted_input_error=predicted, measured_input_error=ratio,
            predicted_trials_to=_trials_to(predicted), measured_trials_to=_trials_to(ratio),
            error_norm=result.error_norm, diverged=diverged,
        )


def _rho_along(plant: Plant, law: Any, states: np.ndarray) -> float:
    """max over the trials' states (T, p, n+1) and k of ||I - L(k) A(k+1) B(x_i(k), k)||."""
    _, r, _ = plant.dims
    n = states.shape[2] - 1
    gain = law.condition_gain(n) if isinstance(law, PDLaw) else law.checked_gain(n)
    worst = 0.0
    for k in range(n):
        C = plant.output_matrix(k + 1)
        Lk = gain[k] if gain.ndim == 3 else gain
        blocks = (np.eye(r) - Lk @ C @ plant.input_matrix(k, x) for x in states[:, :, k])
        worst = max(worst, _validate.largest_norm(f"I - L(k) A(k+1) B(x, k) at k = {k}", blocks, "state"))
    return worst


def _late_rate(curve: np.ndarray | None, last: int = 10) -> float | None:
    """(curve[-1] / curve[-1-last])^(1/last) over the curve's finite, nonzero values above
    round-off (1e-13 of the first), or None where fewer than last + 1 remain."""
    if curve is None:
        return None
    keep = curve[np.isfinite(curve) & (curve > 1e-13 * curve[0])]
    if len(keep) < last + 1:
        return None
    return float((keep[-1] / keep[-1 - last]) ** (1.0 / last))


def _trials_to(curve: np.ndarray | None, level: float = 1e-6) -> int | None:
    """The first trial j with curve[j] <= level, or None."""
    if curve is None:
        return None
    hits = np.flatnonzero(curve <= level)
    return int(hits[0]) if hits.size else None


@dataclass(frozen=True, eq=False)
class DesignCheck:
    """A design's prediction next to its measured run: condition (4)'s rho (predicted over
    the design's states; measured along the run's states); the input error ||u_j - u_d||
    relative to its first value, predicted from the lifted view and measured (its peak is
    the learning transient); the trials each takes to fall below 1e-6; and the run's
    ``error_norm``."""

    predicted_rho: float
    measured_rho: float
    predicted_input_error: np.ndarray | None = field(repr=False)
    measured_input_error: np.ndarray = field(repr=False)
    predicted_trials_to: int | None
    measured_trials_to: int | None
    error_norm: np.ndarray = field(repr=False)
    diverged: int | None = None

    @property
    def predicted_rate(self) -> float | None:
        """The predicted input error's mean contraction per trial over its last 10 trials."""
        return _late_rate(self.predicted_input_error)

    @property
    def measured_rate(self) -> float | None:
        """The measured input error's mean contraction per trial over its last 10 trials."""
        return _late_rate(self.measured_input_error)

    def lines(self) -> list[str]:
        def peak(curve: np.ndarray | None) -> str:
            return "-" if curve is None else f"{curve.max():.4g}"

        def rate(v: float | None) -> str:
            return "-" if v is None else f"{v:.4g}"

        def count(t: int | None, curve: np.ndarray | None) -> str:
            return "-" if curve is None else (f"> {len(curve) - 1}" if t is None else str(t))

        return [
            f"{'':22}{'predicted':>14}{'measured':>14}",
            f"{'rho of (4)':22}{self.predicted_rho:>14.6g}{self.measured_rho:>14.6g}",
            f"{'transient (peak)':22}{peak(self.predicted_input_error):>14}{peak(self.measured_input_error):>14}",
            f"{'rate (last 10 trials)':22}{rate(self.predicted_rate):>14}{rate(self.measured_rate):>14}",
            f"{'trials to 1e-6':22}{count(self.predicted_trials_to, self.predicted_input_error):>14}"
            f"{count(self.measured_trials_to, self.measured_input_error):>14}",
        ] + ([f"the run diverged in trial {self.diverged} (the measured columns are over the trials before it)"]
             if self.diverged is not None else [])


def _law_of(gain: np.ndarray, derivative_share: float | None) -> Any:
    """Law (3) with ``gain``, or the PD law whose Γp + Γd is ``gain`` (Γd its share)."""
    if derivative_share is None:
        return LearningLaw(gain)
    return PDLaw(gain_p=(1.0 - derivative_share) * gain, gain_d=derivative_share * gain)


def p_gain(plant: Plant, reference: Any, x0: Any, *, lower: Any = None, upper: Any = None, samples: int = 256,
           seed: int = 0, max_transient: float | None = None, max_power: int = 100,
           derivative_share: float | None = None) -> GainDesign:
    """Law (3)'s gains L(k) (one per step) minimising max over x of ||I - L(k) A(k+1)
    B(x, k)|| (condition (4)): exactly where B does not depend on x, else over the box
    ``lower <= x <= upper`` (its corners and ``samples`` uniform states). With
    ``max_transient`` (> 1), the gain is scaled down (bisection on a factor in (0, 1]) until
    the worst learning transient max_j ||M^j|| of the lifted view along the first trial is
    at most that factor of the first input error; rho then rises, so the result reports
    both. With ``derivative_share`` s the law is the PD law with Γp = (1 - s) L and
    Γd = s L: condition (4)'s analogue depends on Γp + Γd = L only, the transient on the
    split (measured from the PD law itself; n r <= 400). Needs relative degree 1 (every
    A(k+1) B nonzero)."""
    p, r, m, ref, n, x0 = _checked(plant, reference, x0)
    samples = _validate.integer("samples", samples, minimum=1)
    max_power = _validate.integer("max_power", max_power, minimum=1)
    if max_transient is not None:
        max_transient = _validate.real("max_transient", max_transient)
        if not max_transient >= 1.0:
            raise _validate.ParameterError(f"max_transient: must be >= 1 (a factor of the first input error), got {max_transient}")
    if derivative_share is not None:
        derivative_share = _validate.real("derivative_share", derivative_share)
        if n * r > DENSE_LIFTED:
            raise _validate.ParameterError(f"derivative_share: the PD law's transient is measured densely, n r <= {DENSE_LIFTED}; "
                                           f"this run has {n * r}")
    states = _states(plant, x0, lower, upper, samples, _validate.integer("seed", seed))
    blocks_of: list[list[np.ndarray]] = []
    for k in range(n):
        C = plant.output_matrix(k + 1)
        blocks = [C @ plant.input_matrix(k, x) for x in states]
        for x, b in zip(states, blocks):
            if not np.isfinite(b).all():
                raise _validate.ParameterError(f"plant: A(k+1) B(x, k) is not finite at k = {k}, at x = {x}")
            if np.linalg.svd(b, compute_uv=False).min() <= 1e-12 * max(1.0, np.abs(b).max()):
                raise _validate.ParameterError(
                    f"plant: A(k+1) B(x, k) is singular at k = {k} (relative degree > 1, or an input that moves no output "
                    "in one step); this design needs relative degree 1")
        blocks_of.append(blocks)
    gains: list[np.ndarray] = []
    for k, blocks in enumerate(blocks_of):
        same = k > 0 and all(np.array_equal(a, b) for a, b in zip(blocks, blocks_of[k - 1]))
        gains.append(gains[-1] if same else _minimax_gain(blocks)[0])  # the previous step's problem again
    # One gain for every step where the steps' blocks are the same (an LTI plant, or B
    # independent of x and k): law (3)'s constant form, which runs in the fused kernels.
    optimal = np.array(gains)
    if all(np.array_equal(g, optimal[0]) for g in optimal):
        optimal = optimal[0]

    def rho_of(scale: float) -> tuple[float, int, int]:
        best = (-1.0, 0, 0)
        for k, blocks in enumerate(blocks_of):
            for j, b in enumerate(blocks):
                v = float(np.linalg.norm(np.eye(r) - scale * (optimal[k] if optimal.ndim == 3 else optimal) @ b, 2))
                if v > best[0]:
                    best = (v, k, j)
        return best

    u0 = np.zeros((r, n))
    inversion = invert_reference(plant, ref, x0)
    du0 = inversion.u - u0 if inversion.reachable() else None
    if du0 is not None and not np.any(du0):
        du0 = None  # nothing to learn: no transient of this run to predict
    transient = _transient(plant, lambda gain: _law_of(gain, derivative_share), optimal, ref, x0, u0, du0, max_power)
    scale, (peak, radius, predicted) = 1.0, transient(1.0)
    if max_transient is not None and peak > max_transient:
        # Bisection on log(scale) over [1e-6, 1]: the transient falls with the gain.
        lo, hi = math.log(1e-6), 0.0
        if transient(math.exp(lo), max_transient)[0] > max_transient:
            raise _validate.ParameterError(f"max_transient: even 1e-6 times the rho-optimal gain has a transient above {max_transient}")
        for _ in range(20):
            mid = 0.5 * (lo + hi)
            if transient(math.exp(mid), max_transient)[0] <= max_transient:
                lo = mid
            else:
                hi = mid
        scale = math.exp(lo)
        peak, radius, predicted = transient(scale)
    rho, k, j = rho_of(scale)
    return GainDesign(law=_law_of(scale * optimal, derivative_share), rho=rho, worst_step=k, worst_state=states[j].copy(),
                      exact=len(states) == 1, scale=scale, peak=peak, predicted=predicted, spectral_radius=radius,
                      plant=plant, reference=ref, x0=x0)


#: Horizons n r up to this use the dense lifted map (exact norms), longer ones Lanczos.
DENSE_LIFTED = 400


def _transient(plant: Plant, law_of: Any, gain: np.ndarray, ref: np.ndarray, x0: np.ndarray, u0: np.ndarray,
               du0: np.ndarray | None, max_power: int) -> Any:
    """A function of the gain's scale s (and a level above which it may stop early, with
    the peak found so far): (max_j ||M_s^j||, the spectral radius of M_s, and
    ||M_s^j du0|| / ||du0|| for j = 0..max_power or None) for the law ``law_of(s L)``
    linearised along the first trial. The law is linear in L, so M_s = I - s (I - M_1):
    for n r <= DENSE_LIFTED, M_1 is measured once (ilc.checks.iteration_map, exact on a
    linear plant) and the norms are exact; beyond, each s is a Lanczos estimate
    (ilc.theory.lifted_analysis, from below)."""
    from .checks import iteration_map

    r, n = u0.shape
    flat_du0 = None if du0 is None else du0.T.reshape(-1)
    if n * r <= DENSE_LIFTED:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            step = np.eye(n * r) - iteration_map(plant, law_of(gain), ref, x0, u0)

        def dense(scale: float, stop_above: float = math.inf) -> tuple[float, float, np.ndarray | None]:
            M = np.eye(n * r) - scale * step
            power, peak = np.eye(n * r), 1.0
            curve = None if flat_du0 is None else [1.0]
            v = flat_du0
            first = 1.0 if flat_du0 is None else float(np.linalg.norm(flat_du0))
            for _ in range(max_power):
                power = M @ power
                # ||.||_2 <= ||.||_F: the SVD only where the cheap bound could raise the peak
                if np.linalg.norm(power) > peak:
                    peak = max(peak, float(np.linalg.norm(power, 2)))
                    if peak > stop_above:  # enough for a bisection's verdict
                        return peak, math.nan, None
                if v is not None and curve is not None:
                    v = M @ v
                    curve.append(float(np.linalg.norm(v)) / first)
            radius = float(np.abs(np.linalg.eigvals(M)).max())
            return peak, radius, None if curve is None else np.array(curve)

        return dense
    x_first, _ = plant.rollout(x0, u0)

    def lanczos(scale: float, stop_above: float = math.inf) -> tuple[float, float, np.ndarray | None]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            report = lifted_analysis(plant, LearningLaw(scale * gain), x_first, u0, max_power=max_power,
                                     iterations=min(n * r, 60), initial_input_error=du0)
        curve = None
        if du0 is not None and report.predicted_input_error is not None:
            curve = report.predicted_input_error / float(np.linalg.norm(du0))
        return float(report.peak_norm), float(report.spectral_radius), curve

    return lanczos


# --------------------------------------------------------------------------- Q filter


@dataclass(frozen=True, eq=False)
class FilterDesign:
    """A Q-filter cutoff for an LTI plant: ``law`` (the gain and lead with a Butterworth Q
    of ``q_order`` at ``cutoff`` Hz), ``criterion`` = sup_w |Q(e^jw)|^2 ||I - L(e^jw) G(e^jw)||
    (below 1 - margin), ``frequency`` (rad/sample) with ``plant_side`` ||I - L G|| and
    ``filter_side`` 1/|Q|^2: the criterion holds where the first is below the second.
    ``error_above_cutoff`` is the share of the first trial's error energy (u_0 = 0, the
    DFT of e_0(1..n)) above the cutoff, which Q keeps the law from learning."""

    law: FilteredLaw
    cutoff: float
    criterion: float
    margin: float
    error_above_cutoff: float
    frequency: np.ndarray = field(repr=False)
    plant_side: np.ndarray = field(repr=False)
    filter_side: np.ndarray = field(repr=False)
    plant: Plant = field(repr=False)
    reference: np.ndarray = field(repr=False)
    x0: np.ndarray = field(repr=False)

    def lines(self) -> list[str]:
        return [f"Q filter: Butterworth order {self.law.q_order}, cutoff {self.cutoff:.6g} Hz; "
                f"sup_w |Q|^2 ||I - L G|| = {self.criterion:.6g} (<= 1 - margin = {1 - self.margin:.6g}); "
                f"{round(100 * self.error_above_cutoff, 3):.3g}% of the first trial's error energy lies above the cutoff"]

    def plot(self, path: Any = None) -> Figure:
        """||I - L G|| and 1/|Q|^2 over frequency (log-log): the criterion holds where
        the first is below the second. Needs matplotlib. Returns the figure."""
        from .plotting import _pyplot

        plt = _pyplot()
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        nyquist = 0.5 / float(self.law.dt if self.law.dt is not None else self.plant.dt)  # type: ignore[attr-defined]  # a plant with a dt when the law has none (q_cutoff checked it)
        hz = self.frequency / math.pi * nyquist
        # log-log, without w = 0
        ax.loglog(hz[1:], self.plant_side[1:], label="||I - L G(e^jw)||")
        ax.loglog(hz[1:], self.filter_side[1:], label="1 / |Q(e^jw)|^2")
        ax.loglog(hz[1:], self.filter_side[1:] * (1 - self.margin), ":", label=f"(1 - margin) / |Q|^2, margin {self.margin:g}")
        ax.axvline(self.cutoff, color="gray", lw=0.8)
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylim(min(self.plant_side.min(), 0.5) / 2, max(self.plant_side.max(), 2.0) * 4)
        ax.legend()
        ax.set_title(f"Q cutoff {self.cutoff:.4g} Hz: the plant side stays below the filter side")
        fig.tight_layout()
        if path is not None:
            fig.savefig(path)
        return fig

    def check(self, trials: int = 100) -> "FilterCheck":
        """Runs the design (no disturbance, u_0 = 0) and measures the per-trial contraction of
        the law's update, max_i ||u_{i+2} - u_{i+1}|| / ||u_{i+1} - u_i|| over the trials (u_T the
        last trial's next input), next to the criterion that bounds it for long horizons: the
        updates follow u_{i+2} - u_{i+1} = M (u_{i+1} - u_i), M the law's map of one trial, so
        no estimate of the limit enters (a limit taken from the last trial would bias the
        last ratios of a short run). An input that never moves has nothing to measure: None."""
        from .run import LearningRun

        trials = _validate.integer("trials", trials, minimum=3)
        result = LearningRun(self.plant, self.law, self.reference, self.x0, trials=trials, keep_history=True).run()
        inputs = np.concatenate([result.u, result.next_input[None]]).reshape(trials + 1, -1)
        d = np.linalg.norm(np.diff(inputs, axis=0), axis=1)
        keep = d[:-1] > 1e-8 * d[0]  # (below that, round-off would make up the ratio)
        ratios = d[1:][keep] / d[:-1][keep]
        return FilterCheck(criterion=self.criterion, measured_contraction=float(ratios.max()) if ratios.size else None,
                           error_norm=result.error_norm)


@dataclass(frozen=True, eq=False)
class FilterCheck:
    """The Q design's criterion (predicted worst contraction per trial, for long horizons)
    next to the measured worst contraction of the law's update from one trial to the next
    (None when the input did not move)."""

    criterion: float
    measured_contraction: float | None
    error_norm: np.ndarray = field(repr=False)

    def lines(self) -> list[str]:
        if self.measured_contraction is None:
            return [f"contraction per trial: predicted {self.criterion:.4g}, not measured: the input did not move "
                    "(no error to learn, or a Q that passes none of it)"]
        return [f"{'':26}{'predicted':>12}{'measured':>12}",
                f"{'contraction per trial':26}{self.criterion:>12.4g}{self.measured_contraction:>12.4g}"]


def q_cutoff(plant: Plant, learning_gain: Any, reference: Any, x0: Any, *, lead: int | None = None, margin: float = 0.05,
             q_order: int = 2, dt: float | None = None) -> FilterDesign:
    """The highest cutoff (Hz) of a zero-phase Butterworth Q of ``q_order`` for which the
    filtered law Q[u + L e(k + lead)] meets Norrlöf's criterion
    sup_w |Q(e^jw)|^2 ||I - L e^(jw lead) G(e^jw)|| <= 1 - margin on the LTI ``plant``
    (bisection over (0, 0.99 Nyquist); the criterion grows with the cutoff). Where it holds
    up to 0.99 Nyquist, that is the cutoff, and Q could be left out.

    Refused when no Q can meet it: every Butterworth Q passes w = 0, so the criterion is
    never below ||I - L G(1)||. Warns (``FilterWarning``) when more than half the first
    trial's error energy lies above the cutoff: the law then learns less than half of it."""
    if not isinstance(plant, Plant):
        raise _validate.ArgumentTypeError(f"plant: expected an ilc plant, got {type(plant).__name__}")
    abc = _lti(plant)
    if abc is None:
        raise _validate.ParameterError("plant: the frequency criterion needs an LTI plant (ilc.LinearTimeVarying with constant "
                                       "A, B, C, or known inputs around one); for others use p_gain's lifted view")
    margin = _validate.real("margin", margin, minimum=0.0)
    if margin >= 1.0:
        raise _validate.ParameterError(f"margin: must be in [0, 1), got {margin}")
    step = dt if dt is not None else getattr(plant, "dt", None)
    if step is None:
        raise _validate.ParameterError("dt: the cutoff is in Hz; give the sampling interval (this plant has no dt)")
    step = _validate.real("dt", step, positive=True)
    m = plant.dims[2]
    ref = _validate.array("reference", reference, (m, None), "(m, n+1)")
    x0 = _validate.array("x0", x0, (plant.dims[0],), "(p,)")
    nyquist = 0.5 / step
    base = FilteredLaw(learning_gain=learning_gain, lead=lead, q_order=q_order, dt=step)
    base._check(plant, ref.shape[1] - 1)  # the gain's shape against the plant's (r, m)
    # The plant's side of the criterion, ||I - L e^(jw lead) G(e^jw)|| per frequency, does
    # not depend on the cutoff: computed once, not in each of the bisection's 31
    # evaluations. Each is then checks._criterion's value for that cutoff's law: the same
    # operations on the same 2049 frequencies (a test compares them).
    w = np.linspace(0.0, math.pi, 2049)
    G = _response(abc, w)
    L = base.learning_gain[None] * np.exp(1j * w * (base.lead or 1))[:, None, None]
    pole_free = bool(np.isfinite(G).all())
    plant_side = _plant_side(G, L)
    target = 1.0 - margin
    if pole_free and plant_side[0] > target:
        raise _validate.ParameterError(f"learning_gain: ||I - L G(1)|| = {plant_side[0]:.6g} at w = 0, above 1 - margin = {target:.6g}, "
                                       "and every Q passes w = 0: lower the gain or change the lead")

    def filter_side(law: FilteredLaw) -> np.ndarray:
        """|Q(e^jw)|^2 of ``law``'s Q (a cutoff is set: never the default)."""
        q_b, q_a = law.q_filter(plant) or (np.ones(1), np.ones(1))
        return np.abs(_filter_response(q_b, q_a, w)) ** 2

    def value(cutoff: float) -> float:
        if not pole_free:  # a pole on the unit circle: the criterion fails there (checks._criterion)
            return math.inf
        try:
            side = filter_side(replace(base, q_cutoff=cutoff))
        except _validate.ParameterError as exc:
            if not str(exc).startswith("q_cutoff:"):
                raise
            return math.inf  # a cutoff too low for Q's coefficients (ilc._core.butterworth): no Q
        return max((side * plant_side).tolist())

    top = 0.99 * nyquist  # a Butterworth design closer to Nyquist is ill-conditioned
    if value(top) <= target:
        cutoff = top
    else:
        lo, hi = 0.0, top
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if value(mid) <= target:
                lo = mid
            else:
                hi = mid
        if lo == 0.0:
            raise _validate.ParameterError(f"margin: no cutoff meets the criterion with margin {margin} "
                                           f"(||I - L G|| exceeds {target:.6g} just above w = 0, where a Butterworth Q "
                                           "cannot be built: lower the gain or change the lead)")
        cutoff = lo
    law = replace(base, q_cutoff=cutoff)
    with np.errstate(divide="ignore"):
        inverse_filter_side = 1.0 / filter_side(law)
    above = _error_above(plant, ref, x0, cutoff, step)
    if above > 0.5:
        warnings.warn(f"q_cutoff: {100 * above:.3g}% of the first trial's error energy lies above the cutoff "
                      f"{cutoff:.6g} Hz, where Q keeps the law from learning it", FilterWarning, stacklevel=2)
    return FilterDesign(law=law, cutoff=cutoff, criterion=value(cutoff), margin=margin, error_above_cutoff=above, frequency=w,
                        plant_side=plant_side, filter_side=inverse_filter_side, plant=plant, reference=ref, x0=x0)


def _error_above(plant: Plant, ref: np.ndarray, x0: np.ndarray, cutoff: float, dt: float) -> float:
    """The share of the energy of e_0(1..n) = y_d - y_0 (u_0 = 0) at DFT frequencies above
    ``cutoff`` Hz (0 for an error that is zero)."""
    n = ref.shape[1] - 1
    e0 = ref[:, 1:] - plant.rollout(x0, np.zeros((plant.dims[1], n)))[1][:, 1:]
    scale = float(np.abs(e0).max(initial=0.0))
    # scaled, so that the squares of a large error do not overflow (the share is the same)
    power = np.abs(np.fft.rfft(e0 / scale if scale > 0 else e0, axis=1)) ** 2
    power[:, 1:(n + 1) // 2] *= 2  # the one-sided spectrum: the bins other than 0 and n/2 count twice
    total = float(power.sum())
    return float(power[:, np.fft.rfftfreq(n, dt) > cutoff].sum()) / total if total > 0 else 0.0


# --------------------------------------------------------------------------- gradient, norm-optimal

#: The largest n r for which the rate designs form the lifted map T densely.
DENSE_T = 1200


def _lifted_map(plant: Plant, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """T = d y(1..n) / d u(0..n-1) along the trial of input u, (n m, n r), both stacked
    time-major, by central differences of rollouts (exact up to round-off on a linear
    plant)."""
    r, n = u.shape
    m = plant.dims[2]
    flat = u.T.reshape(-1)
    h = 1e-4 * max(1.0, float(np.abs(flat).max(initial=0.0)))
    T = np.empty((n * m, n * r))
    for j in range(n * r):
        up, down = flat.copy(), flat.copy()
        up[j] += h
        down[j] -= h
        y_up = plant.rollout(x0, up.reshape(n, r).T)[1][:, 1:]
        y_down = plant.rollout(x0, down.reshape(n, r).T)[1][:, 1:]
        T[:, j] = ((y_up - y_down) / (2 * h)).T.reshape(-1)
    return T


@dataclass(frozen=True, eq=False)
class RateDesign:
    """A model-based law chosen for a convergence rate: ``law``; ``rate`` the predicted
    ||e_1|| / ||e_0|| of this run's first trial (e over k = 1..n, the part the inputs move);
    ``predicted`` ||e_j|| / ||e_0|| for j = 0..trials-1, from the lifted map T of the plant
    along the first trial (exact on a linear plant that is its own model); ``floor`` the
    least rate any step of this law reaches."""

    law: Any
    rate: float
    floor: float
    predicted: np.ndarray = field(repr=False)
    plant: Plant = field(repr=False)
    reference: np.ndarray = field(repr=False)
    x0: np.ndarray = field(repr=False)

    def lines(self) -> list[str]:
        what = (f"gradient law: beta = {self.law.beta:.6g}" if isinstance(self.law, GradientLaw)
                else f"norm-optimal law: Q = 1, R = {self.law.r_weight:.6g}")
        return [f"{what}; predicted ||e_1|| / ||e_0|| = {self.rate:.6g} (the least this law reaches: {self.floor:.6g})"]

    def check(self) -> "RateCheck":
        """Runs the law (no disturbance, u_0 = 0) for as many trials as ``predicted``."""
        from .run import LearningRun

        trials = len(self.predicted)
        result = LearningRun(self.plant, self.law, self.reference, self.x0, trials=trials, keep_history=True).run()
        assert result.e is not None  # keep_history=True
        e = np.linalg.norm(result.e[:, :, 1:].reshape(trials, -1), axis=1)
        measured = e / e[0] if e[0] > 0 else np.zeros_like(e)
        return RateCheck(predicted=self.predicted, measured=measured)


@dataclass(frozen=True, eq=False)
class RateCheck:
    """||e_j|| / ||e_0|| (k = 1..n) predicted and measured, j = 0..trials-1."""

    predicted: np.ndarray = field(repr=False)
    measured: np.ndarray = field(repr=False)

    def lines(self) -> list[str]:
        out = [f"{'trial':>6}{'predicted':>14}{'measured':>14}"]
        for j in sorted({1, 2, 5, 10, len(self.predicted) - 1} & set(range(len(self.predicted)))):
            out.append(f"{j:>6}{self.predicted[j]:>14.6g}{self.measured[j]:>14.6g}")
        return out


def _rate_setup(plant: Plant, reference: Any, x0: Any, trials: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    p, r, m, ref, n, x0 = _checked(plant, reference, x0)
    if n * max(r, m) > DENSE_T:
        raise _validate.ParameterError(f"reference: the rate designs form T densely, n max(r, m) <= {DENSE_T}; "
                                       f"this horizon gives {n * max(r, m)}")
    trials = _validate.integer("trials", trials, minimum=2)
    u0 = np.zeros((r, n))
    T = _lifted_map(plant, x0, u0)
    if not np.isfinite(T).all():
        raise _validate.ParameterError("plant: its lifted map T along the first trial is not finite (the outputs' response to the inputs overflows)")
    if not T.any():
        raise _validate.ParameterError("plant: its input has no effect on the output within the horizon (the lifted map T along "
                                       "the first trial is zero): no law can learn")
    e0 = (ref - plant.rollout(x0, u0)[1])[:, 1:].T.reshape(-1)
    if not np.any(e0):
        raise _validate.ParameterError("reference: the first trial has no error to learn (y_d = y_0 over k = 1..n)")
    return ref, x0, T, e0, trials


def _norm_squared(T: np.ndarray) -> float:
    """||T||², refused (ParameterError naming the plant) where it or its inverse leaves the float range."""
    norm = float(np.linalg.norm(T, 2))
    try:
        squared = norm**2
    except OverflowError:
        squared = math.inf
    if not 0.0 < squared < math.inf or not 1.0 / squared < math.inf:
        raise _validate.ParameterError(f"plant: the squared norm of its lifted map T along the first trial, ||T||^2 = ({norm:.6g})^2, "
                                       f"is outside the float range (the plant's gain is too {'large' if norm > 1 else 'small'})")
    return squared


def _curve(E: np.ndarray, e0: np.ndarray, trials: int) -> np.ndarray:
    """||E^j e0|| / ||e0|| for j = 0..trials-1."""
    out, e = [1.0], e0
    for _ in range(trials - 1):
        e = E @ e
        out.append(float(np.linalg.norm(e) / np.linalg.norm(e0)))
    return np.array(out)


def _bisect_log(f: Any, lo: float, hi: float, target: float, increasing: bool) -> float:
    """x in [lo, hi] (log-bisection) with f(x) = target for monotone f."""
    a, b = math.log(lo), math.log(hi)
    for _ in range(80):
        mid = 0.5 * (a + b)
        above = f(math.exp(mid)) > target
        if above == increasing:
            b = mid
        else:
            a = mid
    return math.exp(0.5 * (a + b))


def gradient_step(plant: Plant, reference: Any, x0: Any, rate: float | None = None, trials: int = 20) -> RateDesign:
    """The gradient law's step beta: without ``rate`` 1/||T||², the largest step that is
    monotone in every direction (the law's own default); with ``rate``, the beta in
    (0, 1/||T||²] whose predicted first-trial rate ||e_1|| / ||e_0|| = ||(I - beta T T^T) e_0|| /
    ||e_0|| is ``rate`` (it falls with beta; a rate below what 1/||T||² gives is refused, naming
    that floor). T is the plant's lifted map along the first trial (u_0 = 0)."""
    ref, x0, T, e0, trials = _rate_setup(plant, reference, x0, trials)
    top = 1.0 / _norm_squared(T)
    eye = np.eye(T.shape[0])

    def first(beta: float) -> float:
        return float(np.linalg.norm(e0 - beta * (T @ (T.T @ e0))) / np.linalg.norm(e0))

    floor = first(top)
    beta = top
    if rate is not None:
        rate = _validate.real("rate", rate)
        if not floor <= rate < 1.0:
            raise _validate.ParameterError(f"rate: must be in [{floor:.6g}, 1) for this plant and reference "
                                           f"(the gradient law's step 1/||T||^2 gives {floor:.6g}), got {rate}")
        beta = _bisect_log(first, top * 1e-12, top, rate, increasing=False)
    law = GradientLaw(beta=beta)
    return RateDesign(law=law, rate=first(beta), floor=floor, predicted=_curve(eye - beta * T @ T.T, e0, trials),
                      plant=plant, reference=ref, x0=x0)


def norm_optimal_weights(plant: Plant, reference: Any, x0: Any, rate: float, trials: int = 20) -> RateDesign:
    """The norm-optimal law's R (Q = 1) whose predicted first-trial rate ||e_1|| / ||e_0|| =
    ||(I - T (R + T^T T)^-1 T^T) e_0|| / ||e_0|| is ``rate``: it rises with R from the floor
    ||(I - T T^+) e_0|| / ||e_0|| (R -> 0, the inverse) to 1 (R -> inf). T is the plant's lifted
    map along the first trial (u_0 = 0); on a linear plant that is its own model each trial
    then contracts the error as predicted."""
    ref, x0, T, e0, trials = _rate_setup(plant, reference, x0, trials)
    rate = _validate.real("rate", rate)
    gram = T.T @ T
    eye_u, eye_y = np.eye(T.shape[1]), np.eye(T.shape[0])
    scale = _norm_squared(T)

    def step(r_weight: float) -> np.ndarray:
        return eye_y - T @ np.linalg.solve(r_weight * eye_u + gram, T.T)

    def first(r_weight: float) -> float:
        return float(np.linalg.norm(step(r_weight) @ e0) / np.linalg.norm(e0))

    floor = first(1e-12 * scale)
    if not floor < rate < 1.0:
        raise _validate.ParameterError(f"rate: must be in ({floor:.6g}, 1) for this plant and reference "
                                       f"(R -> 0, the inverse, gives {floor:.6g}), got {rate}")
    r_weight = _bisect_log(first, 1e-12 * scale, 1e12 * scale, rate, increasing=True)
    law = NormOptimalLaw(q_weight=1.0, r_weight=r_weight)
    return RateDesign(law=law, rate=first(r_weight), floor=floor, predicted=_curve(step(r_weight), e0, trials),
                      plant=plant, reference=ref, x0=x0)
