"""Batch learning: B independent realizations (each its own disturbance draw, plants
that may differ) in one call into Rust, on all cores, with the GIL released and Ctrl-C
honoured. For more than one machine, ``run(executor=...)`` sends chunks of
realizations to any ``concurrent.futures.Executor`` (a process pool of any start
method, Dask's ``Client.get_executor()``, ...): realization b always draws the same
disturbances, however the batch is split, so the numbers do not depend on the split.
"""

from __future__ import annotations

import contextvars
import functools
import warnings
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

from . import _core, _validate
from .condition import _at_start as condition_at_start
from .disturbance import NO_DISTURBANCE, Disturbance
from .errors import IlcError
from .law import Law, LearningLaw, condition_gain_of, relative_degree_of
from .plants import Plant, VectorizedPlant

if TYPE_CHECKING:  # matplotlib is optional
    from matplotlib.figure import Figure


@dataclass(frozen=True, eq=False)
class BatchResult:
    """``batch_max_abs_error`` (T, m): for each trial, the largest max_k |e(k)| per output
    over the batch. ``max_abs_error`` (B, T, m): per realization, when kept.
    ``next_input`` (B, r, n): each realization's u_T. ``vectorized``: whether the
    single-link lane kernel ran. ``saturated`` (T,): for :class:`~ilc.Saturated` plants,
    the samples at an input limit in each trial, summed over the batch (zeros without
    limits). ``run``: the :class:`BatchRun` that made it, when known (its plant gives
    ``time``, in seconds from the plant's ``dt``, else in samples, and the plots' names)."""

    batch_max_abs_error: np.ndarray
    max_abs_error: np.ndarray | None = field(repr=False)
    next_input: np.ndarray = field(repr=False)
    vectorized: bool
    first_realization: int = 0
    saturated: np.ndarray = field(default=None, repr=False)  # type: ignore[arg-type]  # the core always gives it
    run: Any = field(default=None, repr=False, compare=False)

    @property
    def horizon(self) -> int:
        """n: time runs k = 0..n."""
        return self.next_input.shape[2]

    @property
    def time(self) -> np.ndarray:
        """(n+1,): t(k) = k dt, seconds (samples when the plant has no dt or the run is
        not known)."""
        from .results import time_axis

        return time_axis(None if self.run is None else self.run.plants[0], self.horizon)

    def save(self, path: Any) -> None:
        """As :meth:`ilc.LearningResult.save`; :func:`ilc.load_result` reads it."""
        from .results import save

        save(self, path)

    def plot(self, quantiles: Any = (0.1, 0.5, 0.9), path: Any = None) -> Figure:
        """Max error per trial over the batch, per output: the band between the first and
        last of ``quantiles`` over the realizations, the middle one as a line, and the
        batch maximum (the band needs the per-realization metrics); a log trial axis
        beyond 100 trials. Returns the figure (``path``: as :meth:`LearningResult.plot`)."""
        from .plotting import plot_batch

        return plot_batch(self, quantiles=quantiles, path=path)

    def __repr__(self) -> str:
        last = ", ".join(f"{v:.3g}" for v in self.batch_max_abs_error[-1])
        return (f"BatchResult(realizations={self.realizations}, trials={self.trials}, n={self.horizon}, "
                f"batch_max_abs_error[-1]=[{last}], per_realization={self.max_abs_error is not None})")

    def _repr_html_(self) -> str:
        from .results import batch_summary, html_table

        return html_table("ilc.BatchResult", batch_summary(self))

    @property
    def realizations(self) -> int:
        return self.next_input.shape[0]

    @property
    def trials(self) -> int:
        return self.batch_max_abs_error.shape[0]

    def quantiles(self, q: Any) -> np.ndarray:
        """Quantiles over the batch of max_k |e(k)|: shape (len(q), T, m). Needs the
        per-realization metrics."""
        if self.max_abs_error is None:
            raise _validate.ParameterError("per_realization: the batch kept only its maximum; run it with per_realization=True")
        q = np.atleast_1d(_validate.array("q", q))
        if q.ndim != 1 or not ((q >= 0) & (q <= 1)).all():
            raise _validate.ParameterError(f"q: expected quantiles in [0, 1] (a number or a 1-D sequence), got {q}")
        return np.quantile(self.max_abs_error, q, axis=0)

    @staticmethod
    def concatenate(parts: Sequence["BatchResult"]) -> "BatchResult":
        """The result of consecutive chunks of one batch, in order."""
        if isinstance(parts, (str, bytes)) or not hasattr(parts, "__iter__"):
            raise _validate.ArgumentTypeError(f"parts: expected a sequence of ilc.BatchResult, got {type(parts).__name__}")
        parts = list(parts)
        if not parts:
            raise _validate.ParameterError("parts: expected at least one ilc.BatchResult, got none")
        for i, part in enumerate(parts):
            _validate.instance(f"parts[{i}]", part, BatchResult, "an ilc.BatchResult")
        parts = sorted(parts, key=lambda p: p.first_realization)
        per = None if any(p.max_abs_error is None for p in parts) else np.concatenate([p.max_abs_error for p in parts])
        return _joined_run(parts, BatchResult(
            batch_max_abs_error=np.max([p.batch_max_abs_error for p in parts], axis=0),
            max_abs_error=per,
            next_input=np.concatenate([p.next_input for p in parts]),
            vectorized=all(p.vectorized for p in parts),
            first_realization=parts[0].first_realization,
            saturated=np.sum([p.saturated for p in parts], axis=0),
        ))


def _joined_run(parts: list[BatchResult], joined: BatchResult) -> BatchResult:
    """``joined`` with the run of its consecutive chunks' runs, when they are known."""
    runs = [p.run for p in parts]
    if any(r is None for r in runs):
        return joined
    one = all(len(r.plants) == 1 for r in runs) and all(r.plants[0] is runs[0].plants[0] for r in runs)
    plant = runs[0].plant if one else tuple(q for r in runs for q in (r.plants * r.realizations if len(r.plants) == 1 else r.plants))
    u0 = runs[0].u0 if all(r.u0.ndim == 2 for r in runs) else np.concatenate(
        [np.broadcast_to(r.u0, (r.realizations,) + r.u0.shape[-2:]) for r in runs])
    object.__setattr__(joined, "run", runs[0]._derived(plant=plant, realizations=sum(r.realizations for r in runs), u0=u0))
    return joined


# Set while a batch builds a part of itself (BatchRun._derived): the part's checks are the
# batch's, made once when it was built.
_DERIVED = contextvars.ContextVar("_DERIVED", default=False)


@dataclass(frozen=True, eq=False)
class BatchRun:
    """``realizations`` independent learning runs of ``law`` (any :class:`~ilc.Law`)
    towards one ``reference`` (m, n+1) from ``x0`` (p,), in parallel.

    ``plant`` is one plant for all realizations or a sequence of plants, one per
    realization (parameters may differ; dimensions must agree). Each realization draws
    its own disturbances from ``disturbance``'s bounds and seed (given arrays are for
    single runs). ``per_realization=False`` keeps only the batch maximum per trial, so
    memory does not grow with B x T. ``first_realization`` numbers the realizations of
    a chunk within a larger batch. ``run`` refuses, before any work and with a
    ``ParameterError`` giving the size, a batch whose results (and the rows of its
    trials, when it runs in groups) cannot fit in memory: B x T x m per-realization
    metrics of 10^5 x 10^5 trials, 2**63 trials even without them.
    ``u0`` is (r, n) for all realizations or (B, r, n),
    one each; with ``first_trial`` = c and ``u0`` the ``next_input`` after c trials, a
    batch continues where it stopped (as :class:`~ilc.LearningRun` documents).
    ``transient_warning`` (law (3) only), as :class:`~ilc.LearningRun`'s: when built, the
    learning transient of each distinct plant (and first input) of the batch is
    predicted without disturbance (:func:`~ilc.theory.predicted_transient`, about as
    costly as running it once), and one ``theory.TransientWarning`` names how many of
    them grow the error past ``transient_warning`` times the first trial's, and the
    worst; one ``theory.ReachabilityWarning`` the largest floor of an unreachable
    reference. None: nothing predicted (a :class:`~ilc.VectorizedPlant` is not).
    Whatever ``transient_warning``, law (3) or the PD law failing condition (4) for some
    distinct plant gives one ``theory.ConditionWarning`` (relative degree 1).
    """

    plant: Any
    law: Law
    reference: Any = field(repr=False)
    x0: Any = field(repr=False)
    realizations: int = None  # type: ignore[assignment]  # None: one per plant, an int after __post_init__
    trials: int = 50
    u0: Any = field(default=None, repr=False)
    disturbance: Disturbance = field(default=NO_DISTURBANCE)
    per_realization: bool = True
    first_realization: int = 0
    first_trial: int = 0
    transient_warning: float | None = 10.0

    def __post_init__(self) -> None:
        plants = list(self.plant) if isinstance(self.plant, (list, tuple)) else [self.plant]
        if not plants or not all(isinstance(p, Plant) for p in plants):
            raise _validate.ArgumentTypeError("plant: expected an ilc plant or a non-empty sequence of ilc plants")
        if len(plants) > 1 and any(isinstance(p, VectorizedPlant) for p in plants):
            raise _validate.ArgumentTypeError("plant: a VectorizedPlant steps the whole batch; give one, not a sequence")
        object.__setattr__(self, "plant", plants[0] if len(plants) == 1 and not isinstance(self.plant, (list, tuple)) else tuple(plants))
        b = self.realizations
        if b is None:
            b = len(plants)
        b = _validate.integer("realizations", b, minimum=1)
        if len(plants) not in (1, b):
            raise _validate.DimensionError(f"plant: expected 1 plant or {b} (one per realization), got {len(plants)}")
        object.__setattr__(self, "realizations", b)
        if not isinstance(self.law, Law):
            raise _validate.ArgumentTypeError(f"law: expected an ilc law (ilc.LearningLaw, ilc.FilteredLaw, ...), got {type(self.law).__name__}")
        if not isinstance(self.disturbance, Disturbance):
            raise _validate.ArgumentTypeError(f"disturbance: expected an ilc.Disturbance, got {type(self.disturbance).__name__}")
        d = self.disturbance
        for name in ("w", "v", "x0_error"):
            if getattr(d, name) is not None:
                raise _validate.ParameterError(f"disturbance.{name}: a batch draws its disturbances from bounds; given arrays are for single runs")
        p, r, m = plants[0].dims
        ref = _validate.array("reference", self.reference, (m, None), "(m, n+1)")
        n = ref.shape[1] - 1
        if n < 1:
            raise _validate.DimensionError(f"reference: needs at least 2 time steps (n >= 1), got shape {ref.shape}")
        object.__setattr__(self, "reference", ref)
        object.__setattr__(self, "x0", _validate.array("x0", self.x0, (p,), "(p,)"))
        if self.u0 is None:
            u0 = np.zeros((r, n))
        elif np.ndim(_validate.array("u0", self.u0)) == 3:
            u0 = _validate.array("u0", self.u0, (b, r, n), "(B, r, n), one input per realization")
        else:
            u0 = _validate.array("u0", self.u0, (r, n), "(r, n), or (B, r, n) one per realization")
        object.__setattr__(self, "u0", u0)
        self.law._check(plants[0], n)
        object.__setattr__(self, "trials", _validate.integer("trials", self.trials, minimum=1))
        object.__setattr__(self, "first_realization", _validate.integer("first_realization", self.first_realization))
        object.__setattr__(self, "first_trial", _validate.integer("first_trial", self.first_trial))
        if not isinstance(self.per_realization, bool):
            raise _validate.ArgumentTypeError("per_realization: expected a bool")
        if self.transient_warning is not None:
            object.__setattr__(self, "transient_warning", _validate.real("transient_warning", self.transient_warning, minimum=1.0))
            self._warn_transient(self.transient_warning)
        if not _DERIVED.get():
            self._warn_condition()

    def _derived(self, **changes: Any) -> "BatchRun":
        """This batch with ``changes``: a chunk, a group of trials, chunks joined. Its
        warnings are this batch's, not predicted or checked again."""
        token = _DERIVED.set(True)
        try:
            return replace(self, transient_warning=None, **changes)
        finally:
            _DERIVED.reset(token)

    def _warn_condition(self) -> None:
        """One ``theory.ConditionWarning`` when law (3) or the PD law fails condition (4)
        for some distinct plant of the batch, as a :class:`~ilc.LearningRun` of it would
        (exact where B does not depend on x, else at x0), naming how many fail and the
        worst. Batches of relative degree above 1 are not checked here."""
        from .run import _condition_failure
        from .warning_types import ConditionWarning

        n = self.reference.shape[1] - 1
        gain = condition_gain_of(self.law, n)
        if gain is None or isinstance(self.plants[0], VectorizedPlant) or self._relative_degree != 1:
            return
        first: dict[int, tuple[int, Plant]] = {}  # each distinct plant and its first realization
        for b, plant in enumerate(self.plants):
            first.setdefault(id(plant), (b, plant))
        failing = []
        for b, plant in first.values():
            try:
                rho, zero_step = condition_at_start(plant, gain, self.x0, n)
            except IlcError:
                continue  # the batch itself reports what is wrong with the plant
            if zero_step is None and rho is not None and not rho < 1.0:
                failing.append((rho, b))
        if failing:
            rho, b = max(failing, key=lambda f: f[0])  # (the first of equal rhos, as _warn_transient)
            which = "" if len(first) == 1 else (f"{len(failing)} of the {len(first)} distinct plants of this batch; "
                                                f"the worst, realization {self.first_realization + b}: ")
            warnings.warn(which + _condition_failure(rho), ConditionWarning, stacklevel=4)

    def _warn_transient(self, factor: float) -> None:
        """The warnings of ``transient_warning`` = ``factor`` (see the class)."""
        from .law import LearningLaw
        from .run import TRANSIENT_TRIALS
        from .theory import _transient
        from .warning_types import ReachabilityWarning, TransientWarning

        if not isinstance(self.law, LearningLaw) or self.trials < 2 or isinstance(self.plants[0], VectorizedPlant):
            return
        n, d = self.reference.shape[1] - 1, self._relative_degree
        gain = self.law.checked_gain(n)
        # One prediction per distinct (plant, first input): realization b has plant b (or
        # the one plant) and u0[b] (or the one u0).
        cases: dict[tuple[int, int], tuple[int, Plant]] = {}
        for b in range(self.realizations if len(self.plants) > 1 or self.u0.ndim == 3 else 1):
            plant = self.plants[b if len(self.plants) > 1 else 0]
            cases.setdefault((id(plant), b if self.u0.ndim == 3 else 0), (b, plant))
        grown, floors = [], []
        for (_, j), (b, plant) in cases.items():
            try:
                predicted = _transient(plant, gain, self.reference, self.x0, self.u0[j] if self.u0.ndim == 3 else self.u0, d,
                                       min(self.trials, TRANSIENT_TRIALS))
            except Exception:  # noqa: BLE001 - a plant's own error too: the batch reports it when it runs
                continue
            if predicted.growth > factor:
                grown.append((predicted.growth, b, predicted))
            if predicted.floor:
                floors.append((predicted.floor, b, predicted))

        def which(count: int, b: int) -> str:
            return "" if len(cases) == 1 else (f"{count} of the {len(cases)} distinct plants or first inputs of this batch; "
                                               f"the worst, realization {self.first_realization + b}: ")
        if grown:
            _, b, worst = max(grown, key=lambda g: g[0])
            warnings.warn(which(len(grown), b) + worst.message(factor), TransientWarning, stacklevel=4)
        if floors:
            _, b, highest = max(floors, key=lambda f: f[0])
            warnings.warn(which(len(floors), b) + highest.floor_message(), ReachabilityWarning, stacklevel=4)

    @property
    def plants(self) -> tuple[Plant, ...]:
        return self.plant if isinstance(self.plant, tuple) else (self.plant,)

    def chunk(self, start: int, count: int) -> "BatchRun":
        """Realizations start .. start+count-1 of this batch, as a batch of their own."""
        start = _validate.integer("start", start)
        count = _validate.integer("count", count, minimum=1)
        if start + count > self.realizations:
            raise _validate.ParameterError(f"start, count: realizations {start}..{start + count - 1} are not all in a batch "
                                           f"of {self.realizations}")
        plants = self.plants
        part = plants if len(plants) == 1 else plants[start:start + count]
        u0 = self.u0[start:start + count] if self.u0.ndim == 3 else self.u0
        return self._derived(plant=part if len(part) > 1 else part[0], realizations=count, u0=u0,
                             first_realization=self.first_realization + start)

    def run(self, executor: Executor | None = None, chunk_size: int | None = None, log: Any = None,
            resume: bool = False, progress: bool = False) -> BatchResult:
        """Runs the batch here, on all cores; or, with ``executor``, as chunks of
        ``chunk_size`` realizations (default: the batch split in 8) submitted to it. The
        results are the same. With ``log`` (a directory), the batch runs a few trials
        at a time and records each completed trial there; ``resume=True`` continues a
        logged batch from its last complete trial (see :mod:`ilc.log`). A long batch
        (over 2e8 plant-steps) runs a few trials at a time even without a log, so that
        the ``KeyboardInterrupt`` of a Ctrl-C carries the completed trials as its
        ``result`` (a :class:`BatchResult`). ``progress=True`` draws a progress bar of
        the trials on stderr (needs tqdm), the batch then run in such groups too: the
        same numbers."""
        if resume and log is None:
            raise _validate.ParameterError("resume: needs log, the directory of the run to continue")
        if not isinstance(progress, bool):
            raise _validate.ArgumentTypeError(f"progress: expected a bool, got {type(progress).__name__}")
        from .run import _not_in_groups

        why = _not_in_groups(self.law, batch=True)
        if why and log is not None:
            raise _validate.ParameterError(why)
        grouped = log is not None or progress or (self._long() and not why)
        self._check_memory(grouped, executor is not None)
        if grouped:
            # In groups of trials, each recorded (on disk, or in memory for a long batch
            # so that Ctrl-C keeps the completed trials as the exception's `result`).
            from ._progress import progress_bar

            with progress_bar(progress, self.trials, "trials") as update:
                if why:  # its groups would not continue one another exactly: one group
                    result = self._run_once(executor, chunk_size)
                    update(result.trials)
                else:
                    result = self._run_logged(log, resume, executor, chunk_size, update)
        else:
            result = self._run_once(executor, chunk_size)
        object.__setattr__(result, "run", self)  # the whole batch's, not a chunk's
        return result

    def _run_once(self, executor: Executor | None, chunk_size: int | None) -> BatchResult:
        """All trials in one call (on the executor, as chunks of realizations)."""
        if executor is None:
            return self._run_here()
        if not isinstance(executor, Executor) and not callable(getattr(executor, "submit", None)):
            raise _validate.ArgumentTypeError(f"executor: expected a concurrent.futures.Executor, got {type(executor).__name__}")
        size = max(1, -(-self.realizations // 8)) if chunk_size is None else chunk_size
        size = _validate.integer("chunk_size", size, minimum=1)
        futures = [executor.submit(_run_chunk, self.chunk(s, min(size, self.realizations - s)))
                   for s in range(0, self.realizations, size)]
        return BatchResult.concatenate([f.result() for f in futures])

    def _run_logged(self, directory: Any, resume: Any, executor: Executor | None, chunk_size: int | None,
                    progress: Callable[[int], None]) -> BatchResult:
        """``run()`` in groups of trials, every completed trial recorded in the log in
        ``directory`` (None: in memory, so that Ctrl-C keeps the trials completed),
        ``progress(completed)`` called after each group (see :mod:`ilc.log`)."""
        from .log import open_log, run_in_groups

        b = self.realizations
        _, r, m = self.plants[0].dims
        n = self.reference.shape[1] - 1
        width = m + 1 + (b * m if self.per_realization else 0)  # max |e| per output, samples at a limit, per realization
        log = open_log(directory, self, width, resume, b * r * n)

        def group(first: int, count: int, inputs: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
            u0 = self.u0 if inputs is None else inputs.reshape(b, r, n)
            res = self._derived(u0=u0, trials=count, first_trial=self.first_trial + first)._run_once(executor, chunk_size)
            rows = np.column_stack([res.batch_max_abs_error, res.saturated])
            if res.max_abs_error is not None:  # per_realization
                rows = np.concatenate([rows, res.max_abs_error.transpose(1, 0, 2).reshape(count, b * m)], axis=1)
            return rows, res.next_input

        def assemble(trials: int, next_input: np.ndarray) -> BatchResult:
            rows = log.metrics[:trials]
            per = rows[:, m + 1:].reshape(trials, b, m).transpose(1, 0, 2) if self.per_realization else None
            return BatchResult(batch_max_abs_error=rows[:, :m].copy(), max_abs_error=per, saturated=rows[:, m].astype(np.int64),
                               next_input=next_input.reshape(b, r, n), vectorized=self._vectorized(),
                               first_realization=self.first_realization)

        return run_in_groups(log, self.trials, group, assemble, progress)

    def _vectorized(self) -> bool:
        # As the core decides: law (3) of relative degree 1 and every plant a single link
        # (the gain is then 1 x 2).
        return (isinstance(self.law, LearningLaw) and self.law.relative_degree in (None, 1)
                and all(p.model == "single_link" for p in self.plants))

    def _check_memory(self, grouped: bool, chunked: bool) -> None:
        """Refuses a batch whose results (and, in groups of trials, the rows of its
        trials; on an executor, the chunks' results) cannot fit in memory, before any
        work: ``ParameterError`` naming the arguments and giving the size."""
        b, t = self.realizations, self.trials
        _, r, m = self.plants[0].dims
        n = self.reference.shape[1] - 1
        per = b * t * m if self.per_realization else 0
        result = per + t * (m + 1) + b * r * n
        if grouped:  # the trials' rows (joined once when read) and the result made from them
            peak = 2 * t * (m + 1 + (b * m if self.per_realization else 0)) + result
        elif chunked:  # the chunks' results and their concatenation
            peak = 2 * result
        else:  # the core's buffers, handed over as the result, and its groups' maxima in flight
            peak = result + t * m * _GROUPS_PER_WAVE
        if self.per_realization and per >= b * r * n:
            _validate.check_memory("realizations, trials", f"the batch's per-realization metrics (B x T x m = {b} x {t} x {m})",
                                   per, peak, "run with per_realization=False, or fewer realizations or trials")
        elif b * r * n > t * (m + 1):
            _validate.check_memory("realizations", f"the realizations' next inputs (B x r x n = {b} x {r} x {n})", b * r * n,
                                   peak, "run fewer realizations at a time (first_realization numbers a chunk)")
        else:
            _validate.check_memory("trials", f"the batch's per-trial maxima (T x (m + 1) = {t} x {m + 1})", t * (m + 1), peak,
                                   "run fewer trials (a batch continues from next_input with first_trial)")

    def _long(self) -> bool:
        # More plant-steps than about half a second of the fastest kernel: a single call
        # would lose all its trials on Ctrl-C.
        return self.realizations * self.trials * (self.reference.shape[1] - 1) > _GROUPED_STEPS

    def _run_here(self) -> BatchResult:
        d = self.disturbance
        spec = _core.BatchSpec(
            self._native_law(), self.realizations, self.first_realization,
            np.ascontiguousarray(self.reference.T), self.x0, np.ascontiguousarray(np.swapaxes(self.u0, -1, -2)),
            self.trials, self.per_realization,
            d.b_w, d.b_v, d.b_x0, d.seed, self.first_trial,
        )
        plant = self.plants[0]
        if isinstance(plant, VectorizedPlant):
            out = _core.learn_batch_vectorized(plant.f, plant.B, plant.A, plant.dims, spec)
        else:
            out = _core.learn_batch([p._native() for p in self.plants], spec)
        return BatchResult(
            batch_max_abs_error=out["batch_max_abs_error"],
            max_abs_error=out["max_abs_error"],
            next_input=out["next_input"].transpose(0, 2, 1),
            vectorized=out["vectorized"],
            first_realization=self.first_realization,
            saturated=out["saturated"],
            run=self,
        )


    @functools.cached_property
    def _relative_degree(self) -> int:
        """The law's relative degree, or where it needs one found, the first plant's:
        found once per batch (its warnings and its law read it), from one evaluation
        of condition (4) at x0 unless some A(k+1) B(x0, k) is 0."""
        plant, u0 = self.plants[0], (self.u0[0] if self.u0.ndim == 3 else self.u0)
        d = getattr(self.law, "relative_degree", None) or 1
        if self.law._degree_needed():
            try:
                if condition_at_start(plant, None, self.x0, u0.shape[1])[1] is not None:
                    d = relative_degree_of(plant, self.x0, u0)
            except Exception:  # noqa: BLE001 - a probe: the batch itself reports what is wrong with the plant
                pass
        return d

    def _native_law(self) -> Any:
        """The Rust law of the batch (its relative degree found from the first plant)."""
        u0 = self.u0[0] if self.u0.ndim == 3 else self.u0
        return self.law._native_for(self.plants[0], self.reference.shape[1] - 1, u0, self._relative_degree)


#: Batches of more plant-steps than this run in groups of trials (see BatchRun.run).
_GROUPED_STEPS = 2 * 10**8
#: The core's groups of realizations whose T x m maxima are in flight at once (GROUPS_PER_WAVE + 1 in rust/src/batch.rs).
_GROUPS_PER_WAVE = 257


def _run_chunk(run: BatchRun) -> BatchResult:
    """Module-level so that executors can pickle it."""
    return run._run_here()
