"""A learning run: T trials of the plant (1)-(2) under law (3), in one call into Rust."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, fields, replace
from typing import Any, Callable, Literal

import numpy as np

from . import _core, _validate
from ._core_types import LearnOutput
from .condition import _at_start as condition_at_start
from .errors import IlcError
from .disturbance import NO_DISTURBANCE, Disturbance
from .law import Law, LearningLaw, condition_gain_of, markov_rho, relative_degree_of
from .learning_result import LearningResult, RegionExit  # (and importable from here, as they were)
from .plants import Plant


def _logged_rows(res: LearningResult, history: bool = True) -> np.ndarray:
    """A logged run's records of the trials of ``res``: max |e| per output, the three
    norms and the saturated samples, and (``history``) u, x, y and e."""
    rows = [res.max_abs_error, res.sup_norm_error[:, None], res.alpha_norm_error[:, None], res.error_norm[:, None],
            res.saturated[:, None]]
    if history and res.u is not None:
        rows += [a.reshape(res.trials, -1) for a in (res.u, res.x, res.y, res.e) if a is not None]
    return np.concatenate(rows, axis=1)


def _logged_result(run: LearningRun, rows: np.ndarray, next_input: np.ndarray, dims: tuple[int, int, int, int],
                   exits: list, histories: list | None = None) -> LearningResult:
    """The result of a logged run's first ``rows.shape[0]`` trials (its records): the
    history from the rows, or from ``histories`` (the groups' (u, x, y, e), in order)
    when given."""
    p, r, m, n = dims
    t = rows.shape[0]
    hist = {}
    if run.keep_history and histories is not None:
        for i, (name, shape) in enumerate((("u", (r, n)), ("x", (p, n + 1)), ("y", (m, n + 1)), ("e", (m, n + 1)))):
            # (joined in the core's time-major layout, a plain copy, and viewed as the run's)
            parts = [np.swapaxes(h[i], 1, 2) for h in histories] or [np.zeros((0, shape[1], shape[0]))]
            hist[name] = np.swapaxes(parts[0] if len(parts) == 1 else np.concatenate(parts), 1, 2)[:t]
    elif run.keep_history:
        at = m + 4
        for name, shape in (("u", (r, n)), ("x", (p, n + 1)), ("y", (m, n + 1)), ("e", (m, n + 1))):
            size = shape[0] * shape[1]
            hist[name] = rows[:, at:at + size].reshape(t, *shape).copy()
            at += size
    return LearningResult(plant=run.plant, reference=run.reference, alpha=run.alpha,
                          max_abs_error=rows[:, :m].copy(), sup_norm_error=rows[:, m].copy(),
                          alpha_norm_error=rows[:, m + 1].copy(), error_norm=rows[:, m + 2].copy(),
                          saturated=rows[:, m + 3].astype(np.int64), experiments=t * run.law.experiments_per_trial, next_input=next_input,
                          left_region=next((e for e in exits if e.trial < t), None), **hist)


@dataclass(frozen=True, eq=False, init=False)
class LearningRun:
    """T trials of ``plant`` under ``law`` (any :class:`~ilc.Law`) towards ``reference``
    (m, n+1).

    Trial i starts from ``x0`` (= x_d(0), shape (p,)) plus its initial-state error, runs
    input u_i with its disturbances, and the law gives u_{i+1}. ``u0`` is (r, n), zero
    by default. ``alpha`` (>= 1) is the alpha of the per-trial alpha-norm metric.
    ``keep_history=False`` keeps only the per-trial metrics. ``first_trial`` is the
    index, in a longer experiment, of this run's first trial: trial i draws the
    disturbances of trial ``first_trial + i``, so a run continued from trial c with
    ``u0`` = u_c (the ``next_input`` after c trials) and ``first_trial=c`` gives what the
    uninterrupted run gave, bit for bit. ``region`` = (lower, upper), two (p,) corners:
    the box of states over which the guarantees were estimated (``analyze(...).region``
    or ``proof_constants(...)[0].region``); the run records the first trial, step and
    state coordinate at which x_i(k) leaves it as the result's ``left_region`` and
    warns (:class:`~ilc.theory.RegionWarning`). None (default): no check; the numbers
    are the same either way. ``transient_warning`` (law (3) only): before the run, the
    learning transient is predicted from the lifted view over its first trials (at most
    1000; :func:`~ilc.theory.predicted_transient`) and a
    :class:`~ilc.theory.TransientWarning` names it when the predicted largest error
    exceeds this factor (10 by default) times the first trial's, and a
    :class:`~ilc.theory.ReachabilityWarning` gives the error floor of a reference the
    plant cannot follow (law (3)'s rest point keeps an error); None: neither.
    """

    plant: Plant
    law: Law
    reference: Any = field(repr=False)
    x0: Any = field(repr=False)
    trials: int = 50
    u0: Any = field(default=None, repr=False)
    disturbance: Disturbance = field(default=NO_DISTURBANCE)
    keep_history: bool = True
    alpha: float = 1.0
    first_trial: int = 0
    region: Any = field(default=None, repr=False)
    transient_warning: float | None = 10.0

    def __init__(self, plant: Plant, law: Law, reference: Any, x0: Any, trials: int = 50, u0: Any = None,
                 disturbance: Disturbance = NO_DISTURBANCE, keep_history: bool = True, alpha: float = 1.0,
                 first_trial: int = 0, region: Any = None, transient_warning: float | None = 10.0) -> None:
        # The fields' own (a test checks that they agree), set in one update rather than
        # the generated __init__'s object.__setattr__ per field of a frozen dataclass.
        self.__dict__.update(plant=plant, law=law, reference=reference, x0=x0, trials=trials, u0=u0,
                             disturbance=disturbance, keep_history=keep_history, alpha=alpha, first_trial=first_trial,
                             region=region, transient_warning=transient_warning)
        if not isinstance(plant, Plant):
            raise _validate.ArgumentTypeError(f"plant: expected an ilc plant, got {type(plant).__name__}")
        if not isinstance(law, Law):
            raise _validate.ArgumentTypeError(f"law: expected an ilc law (ilc.LearningLaw, ilc.FilteredLaw, ...), got {type(law).__name__}")
        if not isinstance(disturbance, Disturbance):
            raise _validate.ArgumentTypeError(f"disturbance: expected an ilc.Disturbance, got {type(disturbance).__name__}")
        # The core's law and the run's specification (ilc._core.RunSpec), converted once
        # here (the law kept for the groups of trials of a logged run, _part): run() only
        # passes them. Neither is a field: neither pickled nor part of the run's description.
        self._native_law: Any
        self._native_spec: Any
        if not self._checked_p_type():
            self._checked()

    def _checked(self) -> None:
        """Every argument checked and converted in Python, each error naming its argument."""
        p, r, m = self.plant.dims
        ref = _validate.array("reference", self.reference, (m, None), "(m, n+1)")
        n = ref.shape[1] - 1
        if n < 1:
            raise _validate.DimensionError(f"reference: needs at least 2 time steps (n >= 1), got shape {ref.shape}")
        x0 = _validate.array("x0", self.x0, (p,), "(p,)")
        u0 = np.zeros((r, n)) if self.u0 is None else _validate.array("u0", self.u0, (r, n), "(r, n)")
        self.law._check(self.plant, n)
        trials = _validate.integer("trials", self.trials, minimum=1)
        alpha = _validate.real("alpha", self.alpha, minimum=1.0)
        if not isinstance(self.keep_history, bool):
            raise _validate.ArgumentTypeError(f"keep_history: expected a bool, got {type(self.keep_history).__name__}")
        factor = None if self.transient_warning is None else _validate.real("transient_warning", self.transient_warning, minimum=1.0)
        native_law = _checked_law(self.plant, self.law, x0, u0, (ref, trials, factor))
        first_trial = _validate.integer("first_trial", self.first_trial)
        region = None if self.region is None else _validate.region(self.region, p)
        # The checked values go into the instance's __dict__ in one update rather than a
        # frozen dataclass's object.__setattr__ per field.
        self.__dict__.update(reference=ref, x0=x0, u0=u0, trials=trials, alpha=alpha, transient_warning=factor,
                             first_trial=first_trial, region=region, _native_law=native_law)
        self.__dict__["_native_spec"] = self._spec(u0, trials, self.disturbance, first_trial)

    def _checked_p_type(self) -> bool:
        """Law (3)'s common case (relative degree 1, no disturbance, no region, arrays that
        are already finite float64 arrays of the right shapes) checked and converted in one
        call into the core, where a short run's checks one by one would cost more than its
        trials: the same checks, spec and warnings as :meth:`_checked`, which takes every
        other case (and says what is wrong). False: not that case."""
        law = self.law
        if not (type(law) is LearningLaw and law.relative_degree in (None, 1) and self.disturbance is NO_DISTURBANCE
                and self.region is None):
            return False
        # (None when an array or a scalar is not what the checks would take unchanged)
        built = _core.RunSpec.for_p_type(self.plant._native(), law.learning_gain, self.reference, self.x0, self.u0,
                                         self.trials, self.keep_history, self.alpha, self.first_trial)
        if built is None:
            return False
        spec, native_law, u0, rho = built
        factor = None if self.transient_warning is None else _validate.real("transient_warning", self.transient_warning, minimum=1.0)
        if not rho < 1.0:
            from .theory import ConditionWarning

            warnings.warn(_condition_failure(rho), ConditionWarning, stacklevel=3)
        if factor is not None and self.trials > 1:
            _warn_transient(self.plant, law.learning_gain, self.reference, self.x0, u0, 1, self.trials, factor, stacklevel=4)
        self.__dict__.update(u0=u0, transient_warning=factor, _native_law=native_law, _native_spec=spec)
        return True

    def _spec(self, u0: np.ndarray, trials: int, disturbance: Disturbance, first_trial: int) -> Any:
        """The core's specification of ``trials`` trials of this run from ``u0`` with
        ``disturbance`` as trials ``first_trial``.. of the experiment."""
        p, _, m = self.plant.dims
        noise = disturbance._core_args(p, m, self.horizon, trials)
        # time-major views of y_d and u_0: the core copies them in that order
        return _core.RunSpec(self._native_law, self.reference.T, self.x0, u0.T, trials, self.keep_history, self.alpha,
                             noise["w"], noise["v"], noise["x0_error"], noise["seed"], first_trial, self.region)

    def __reduce__(self) -> tuple[type[LearningRun], tuple[Any, ...]]:
        # Rebuilt from the fields (and checked again); the native arguments are not pickled.
        return (type(self), tuple(getattr(self, f.name) for f in fields(self)))

    @property
    def horizon(self) -> int:
        return self.reference.shape[1] - 1

    def run(self, log: Any = None, resume: bool = False, progress: bool = False) -> LearningResult:
        """Runs the trials in one call into Rust.

        A run that stops early (:class:`~ilc.DivergenceError`, or ``KeyboardInterrupt``
        on Ctrl-C) carries the trials it completed as the exception's ``result``
        attribute, a :class:`LearningResult` (its ``next_input`` is the input of the
        first trial not completed). With ``log`` (a directory), every completed trial
        is recorded there as it finishes and ``resume=True`` continues a logged run
        from its last complete trial (see :mod:`ilc.log`); resumed with more
        ``trials`` than the log holds, it extends the logged run. The result is the
        same. ``progress=True`` draws a progress bar on stderr (needs tqdm: ``pip
        install 'ilc[progress]'``), the run then made of groups of trials of about
        half a second each, continued from one another: the same numbers.
        """
        if resume and log is None:
            raise _validate.ParameterError("resume: needs log, the directory of the run to continue")
        if not isinstance(progress, bool):
            raise _validate.ArgumentTypeError(f"progress: expected a bool, got {type(progress).__name__}")
        if log is not None or progress:
            from ._progress import progress_bar

            why = _not_in_groups(self.law)
            if why and log is not None:
                raise _validate.ParameterError(why)
            with progress_bar(progress, self.trials, "trials") as update:
                if why:  # its groups would not continue one another exactly: one group
                    result = self._run_native(warn=True)
                    update(result.trials)
                    return result
                result = self._run_logged(log, resume, update)
            object.__setattr__(result, "run", self)  # the whole run's, not a group's
            return result
        return self._run_native(warn=True)

    def _part(self, first: int, count: int, u0: np.ndarray, disturbance: Disturbance) -> "LearningRun":
        """Trials ``first`` .. ``first + count - 1`` of this run as a run of their own,
        from ``u0`` (the input after ``first`` trials) with ``disturbance`` (that of
        those trials): with this run's law as it was checked and built (so that its
        relative degree, its baseline and its warnings are this run's)."""
        part = object.__new__(type(self))
        part.__dict__.update(self.__dict__)
        part.__dict__.update(u0=u0, trials=count, disturbance=disturbance, first_trial=self.first_trial + first,
                             _native_spec=self._spec(u0, count, disturbance, self.first_trial + first))
        return part

    def _run_native(self, warn: bool) -> LearningResult:
        try:
            out = _core.learn(self.plant._native(), self._native_spec)
        except (IlcError, KeyboardInterrupt) as exc:
            partial = getattr(exc, "partial", None)
            if partial is not None:
                setattr(exc, "result", self._result(partial, warn))  # (any exception type: an attribute of this one)
            raise
        return self._result(out, warn)

    def _logged_part(self, offset: int, exits: list) -> LearningResult:
        """``run()`` of the trials of a logged run from trial ``offset`` on (this run is
        that part): the first :class:`RegionExit` of the whole run is appended to
        ``exits`` with its trial counted from the whole run's first, and warned once."""
        def keep(part: Any) -> None:
            if part is not None and part.left_region is not None and not exits:
                exits.append(replace(part.left_region, trial=part.left_region.trial + offset))
                from .theory import RegionWarning

                warnings.warn(exits[0].message(), RegionWarning, stacklevel=6)

        try:
            result = self._run_native(warn=False)
        except (IlcError, KeyboardInterrupt) as exc:
            keep(getattr(exc, "result", None))
            raise
        keep(result)
        return result

    def _run_logged(self, directory: Any, resume: Any, progress: Callable[[int], None]) -> LearningResult:
        """``run()`` in groups of trials, every completed trial recorded in the log in
        ``directory`` (None: in memory, so that Ctrl-C keeps the trials completed),
        ``progress(completed)`` called after each group (see :mod:`ilc.log`)."""
        from .log import open_log, run_in_groups

        p, r, m = self.plant.dims
        n = self.horizon
        hist = (n * r + (n + 1) * (p + 2 * m)) if self.keep_history else 0
        # Before the log is written: the rows of every trial, joined once when read, and
        # the result's copies of them.
        rows = self.trials * (m + 4 + hist)
        _validate.check_memory("trials", f"the run's per-trial records (T x {m + 4 + hist} = {self.trials} x {m + 4 + hist})",
                               rows, 3 * rows, "run fewer trials" + (", or with keep_history=False" if hist else "")
                               + " (a run continues from next_input with first_trial)")
        # In memory, the groups' histories are kept as they come (joined once at the end),
        # not copied into the rows and out again.
        histories: list | None = [] if directory is None else None
        width = m + 4 + (hist if histories is None else 0)
        log = open_log(directory, self, width, resume, r * n)
        exits: list = []  # where the state first left self.region (see _logged_part)

        def rows_of(res: LearningResult) -> np.ndarray:
            if histories is None:
                return _logged_rows(res)
            if res.u is not None:
                histories.append((res.u, res.x, res.y, res.e))
            return _logged_rows(res, history=False)

        def group(first: int, count: int, inputs: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
            u0 = self.u0 if inputs is None else inputs.reshape(r, n)
            part = self._part(first, count, u0, self.disturbance._trials(first, count))
            try:
                res = part._logged_part(first, exits)
            except (IlcError, KeyboardInterrupt) as exc:
                done = getattr(exc, "result", None)
                if done is not None and done.trials > 0:
                    log.append(rows_of(done), done.next_input)
                raise
            return rows_of(res), res.next_input

        def assemble(trials: int, next_input: np.ndarray) -> LearningResult:
            return _logged_result(self, log.metrics[:trials], next_input.reshape(r, n), (p, r, m, n), exits, histories)

        return run_in_groups(log, self.trials, group, assemble, progress)

    def _result(self, out: LearnOutput, warn: bool = True) -> LearningResult:
        # Filled directly: the frozen dataclass's __init__ (one object.__setattr__ per
        # field) costs more than a short run's arithmetic, and these values need no check.
        result = object.__new__(LearningResult)
        fields = result.__dict__
        fields["plant"], fields["reference"], fields["alpha"] = self.plant, self.reference, self.alpha
        fields["run"] = self
        for name in ("max_abs_error", "sup_norm_error", "alpha_norm_error", "error_norm", "experiments", "saturated"):
            fields[name] = out[name]
        fields["next_input"] = out["next_input"].T
        history: tuple[Literal["u", "x", "y", "e"], ...] = ("u", "x", "y", "e")  # (the keys, for the checker)
        for name in history:
            value = out.get(name)
            fields[name] = None if value is None else value.transpose(0, 2, 1)
        left = out.get("left_region")
        fields["left_region"] = None if left is None else RegionExit(*left)
        if left is not None and warn:
            from .theory import RegionWarning

            warnings.warn(fields["left_region"].message(), RegionWarning, stacklevel=4)
        return result


# The trials over which a run predicts its transient: one linearised sweep each, so the
# prediction costs at most this many sweeps however long the run.
TRANSIENT_TRIALS = 1000


def _not_in_groups(law: Law, batch: bool = False) -> str | None:
    """Why a run of ``law`` in groups of trials, each continued from the last
    (u0 = next_input, first_trial), would not give the one run's numbers, or None when
    it does: a gradient law without a given beta takes its step from the first trial
    of each call into Rust; a batch builds its law for each group, so a filter of
    u - u0 would take each group's u0 as its baseline (a single run keeps its own)."""
    from .law import FilteredLaw, GradientLaw

    if isinstance(law, GradientLaw) and law.beta is None:
        return ("beta: without a given beta the gradient law takes its step from the first trial of each call into Rust, "
                "so a run in groups of trials (a log, resumed or not) would not give the run's numbers; give beta "
                "(ilc.design.gradient_step finds one)")
    if batch and isinstance(law, FilteredLaw) and law.filter_deviation:
        return ("filter_deviation: a batch builds its law for each group of trials, so a filter of u - u0 would take each "
                "group's u0 as its baseline and a batch in groups of trials (a log) would not give the batch's numbers")
    return None


def _condition_failure(rho: float, d: int = 1) -> str:
    """The ConditionWarning of a run (or a batch) whose law fails condition (4), or its
    analogue for relative degree d, with ``rho``."""
    what = "condition (4)" if d == 1 else f"condition (4) for relative degree {d} (||I - L(k) A(k+{d}) F..F B||)"
    return f"{what} fails for this plant and law: rho = {rho:.6g} >= 1; the learning may diverge"


def _checked_law(plant: Plant, law: Law, x0: np.ndarray, u0: np.ndarray,
                 transient: tuple[np.ndarray, int, float | None]) -> Any:
    """The Rust law of a run, after a warning (ilc.theory.ConditionWarning) when law (3)
    or the PD law fails condition (4), or its analogue ||I - L(k) A(k+d) F..F B|| for
    relative degree d: exactly when B does not depend on x (the single link), else
    along x0 (d = 1) or the first trial's states (d > 1), where a failure
    means the sup fails too. The relative degree the law needs is found here too: d = 1
    when every A(k+1) B is nonzero (read off the same evaluation), else from the
    plant's Markov parameters along the first trial. ``transient`` = (reference, trials,
    factor): law (3)'s predicted transient is warned (ilc.theory.TransientWarning) when it
    exceeds factor times the first error (factor None: not predicted)."""
    n = u0.shape[1]
    gain = condition_gain_of(law, n)
    given = getattr(law, "relative_degree", None)
    if not (gain is not None or law._degree_needed()):
        return law._native_for(plant, n, u0, given or 1)
    rho = None
    degree_note = ""
    # Condition (4) as the core computes it (exact where B does not depend on x, as for
    # the single link; else along x0, where a failure means the sup fails too).
    try:
        rho_at_x0, zero_step = condition_at_start(plant, gain, x0, n)
    except IlcError:
        return law._native_for(plant, n, u0, given or 1)  # the run itself reports what is wrong
    d = 1 if zero_step is None else relative_degree_of(plant, x0, u0)
    if (given or d) == 1:
        rho = rho_at_x0
    if given == 1 and d > 1:
        degree_note = (f"; A(k+1) B = 0 at k = {zero_step}: the plant's relative degree is {d} (u(k) first "
                       f"moves the output at k + {d}): measure a rate, or pair u(k) with e(k+{d}) "
                       f"(relative_degree={d}, or None to find it)")
    d = given or d
    if gain is not None and rho is None:
        try:
            rho = markov_rho(plant, gain, x0, u0, d)
        except IlcError:
            pass  # the run itself reports what is wrong
    if rho is not None and not rho < 1.0:
        from .theory import ConditionWarning

        warnings.warn(_condition_failure(rho, d) + degree_note, ConditionWarning, stacklevel=4)
    reference, trials, factor = transient
    if factor is not None and isinstance(law, LearningLaw) and trials > 1:
        _warn_transient(plant, law.learning_gain, reference, x0, u0, d, trials, factor, stacklevel=5)
    return law._native_for(plant, n, u0, d)


def _warn_transient(plant: Plant, gain: np.ndarray, reference: np.ndarray, x0: np.ndarray, u0: np.ndarray, d: int,
                    trials: int, factor: float, stacklevel: int) -> None:
    """Law (3)'s transient predicted over a run's first trials (at most TRANSIENT_TRIALS),
    warned (ilc.theory.TransientWarning) when its largest error exceeds ``factor`` times
    the first, and its error floor (ilc.theory.ReachabilityWarning) when the reference is
    out of reach; nothing when the prediction itself fails (the run reports why). Called
    by a run's construction: ``stacklevel`` points the warnings at the caller of
    ``LearningRun(...)``."""
    from .theory import TransientWarning, _transient

    try:
        predicted = _transient(plant, gain, reference, x0, u0, d, min(trials, TRANSIENT_TRIALS))
    except Exception:  # noqa: BLE001 - a plant's own error too: the run reports it, with its trials
        return
    if predicted.growth > factor:
        warnings.warn(predicted.message(factor), TransientWarning, stacklevel=stacklevel)
    if predicted.floor:
        from .theory import ReachabilityWarning

        warnings.warn(predicted.floor_message(), ReachabilityWarning, stacklevel=stacklevel)
