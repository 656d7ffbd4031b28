"""Times ilc against hand-written baselines on the paper's single-link plant.

What is timed: a whole learning run of law (3) on the DC motor + gear + link of
eqs. (21)-(26) (the Euler step of ``rust/src/plants/single_link.rs``, with the constants
of an ``ilc.SingleLink()``), towards the reachable reference of eq. (28) from x_d(0),
with u_0 = 0, the paper's gains L = [2, 2], no disturbance. One call runs all trials:
per trial the rollout of n steps, the error e = y_d - y, its max over k per output (the
per-trial metric) and the update u_{i+1}(k) = u_i(k) + L e_i(k+1).

Implementations, each computing the same numbers:

- one plant (B = 1): ``numpy loop`` (Python loops over trials and k, scalar arithmetic),
  ``numpy vector form`` (the same loops on small numpy arrays, x = f(x) + B u, y = A x,
  u + L @ e, as the equations read), ``numba njit``,
  ``python-control`` (only if ``control`` is importable), ``ilc single run``
  (``LearningRun(..., keep_history=False).run()``, construction and checks included, with
  the transient prediction a run of law (3) makes when built), ``ilc single run, no
  prediction`` (the same with ``transient_warning=None``: the work numba's loop does),
  ``ilc single run, history`` (the same with the defaults, which keep every trial's u,
  x, y and e), ``ilc run() only`` (the ``LearningRun`` built once, only ``run()``
  timed), and
  the same plant defined as expressions (``ilc expression plant``) and as Python
  functions (``ilc python plant``, ``ilc.plants.single_link_as``);
- B plants: ``numpy vectorised`` (loops over trials and k, vector operations over the
  plants), ``numba prange`` (``@njit(parallel=True)``, ``prange`` over the plants) and
  ``ilc batch`` (``BatchRun(..., realizations=B).run()``), ``ilc expression batch`` and
  ``ilc vectorized python`` (``ilc.VectorizedPlant``: numpy functions of the whole
  batch, called once per step).

Each is called once to warm up (numba compiles on a tiny problem before that, so JIT
time is excluded), then timed ``--repeats`` times with ``time.perf_counter``; a repeat
calls it often enough to last a few tens of milliseconds. The figure is the median
repeat, as ns per plant-step = seconds per call / (B x trials x n); the ratio divides it
by ilc's figure for the same group (``ilc single run`` for one plant, ``ilc batch`` for
B plants), so ``3.1x`` means 3.1 times slower than ilc. The slow Python loops run fewer
trials when ``trials x n`` is large (the cost per plant-step does not depend on the
trial count); the table says so.

The final max |e| of every trial and the next input u_T of every implementation are
compared with ilc's single run (within 1e-9); the script exits with status 1 if any
disagree.

Run: ``python benches/compare.py`` (B = 10000, 50 trials, n = 60, 7 repeats);
``--quick`` for small sizes in a few seconds; ``--batch``, ``--trials``, ``--horizon``,
``--repeats`` to change them; ``--json PATH`` to write every figure and the machine.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import statistics
import sys
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

import ilc

try:
    import numba
except ImportError:
    numba = None

try:
    import control
except ImportError:
    control = None

TOLERANCE = 1e-9
GAIN = (2.0, 2.0)  # the paper's l2 = l1 = 2, in the order of y = (angle, rate)
# Plant-steps per call of the pure-Python loops (numpy loop 3000 = the defaults in full;
# python-control is some 10x slower per step).
LOOP_BUDGET = {"numpy loop": 3000, "numpy vector form": 3000, "ilc python plant": 3000, "python-control": 600}


@dataclass(frozen=True)
class Link:
    """The step's constants, derived exactly as the Rust core derives them."""

    inv_n: float
    dt: float
    dt_over_j: float
    damping: float
    gravity_torque: float

    @staticmethod
    def of(plant: ilc.SingleLink) -> "Link":
        n = plant.n
        return Link(
            inv_n=1.0 / n,
            dt=plant.dt,
            dt_over_j=plant.dt / (plant.Jm + plant.Jl / (n * n)),
            damping=plant.Bm + plant.Bl / (n * n),
            gravity_torque=plant.M * plant.g * plant.l / n,
        )


@dataclass(frozen=True)
class Problem:
    plant: ilc.SingleLink
    link: Link
    y_d: np.ndarray  # (2, n+1)
    x0: np.ndarray  # (2,)

    @property
    def n(self) -> int:
        return self.y_d.shape[1] - 1


# Every implementation returns (max_err (B, T, 2), next_input (B, n)).


def numpy_loop(pb: Problem, trials: int) -> tuple[np.ndarray, np.ndarray]:
    """One plant, written as an engineer would: a Python loop over k for the rollout,
    numpy for the error and the update."""
    c, y_d, n = pb.link, pb.y_d, pb.n
    inv_n, dt, dtj, damp, gt = c.inv_n, c.dt, c.dt_over_j, c.damping, c.gravity_torque
    l0, l1 = GAIN
    u = np.zeros(n)
    max_err = np.empty((trials, 2))
    x = np.empty((2, n + 1))
    for i in range(trials):
        x[:, 0] = pb.x0
        for k in range(n):
            x1, x2 = x[0, k], x[1, k]
            x[0, k + 1] = x1 + dt * x2
            x[1, k + 1] = x2 + dtj * (-damp * x2 - gt * math.sin(x1 * inv_n)) + dtj * u[k]
        e = y_d - x * inv_n
        max_err[i] = np.abs(e).max(axis=1)
        u = u + l0 * e[0, 1:] + l1 * e[1, 1:]
    return max_err[None], u[None]


def numpy_vector_form(pb: Problem, trials: int) -> tuple[np.ndarray, np.ndarray]:
    """One plant in the vector form of eqs. (1)-(3) as a control engineer first writes
    it: x(k+1) = f(x) + B u with numpy arrays, y = A x, law (3) with L @ e."""
    c, y_d, n = pb.link, pb.y_d, pb.n
    inv_n, dt, dtj, damp, gt = c.inv_n, c.dt, c.dt_over_j, c.damping, c.gravity_torque
    b = np.array([0.0, dtj])
    a = np.eye(2) * inv_n
    gain = np.array([GAIN])
    u = np.zeros((1, n))
    max_err = np.empty((trials, 2))
    for i in range(trials):
        x = np.array(pb.x0, dtype=float)
        e = np.empty((2, n + 1))
        e[:, 0] = y_d[:, 0] - a @ x
        for k in range(n):
            f = np.array([x[0] + dt * x[1], x[1] + dtj * (-damp * x[1] - gt * np.sin(x[0] * inv_n))])
            x = f + b * u[0, k]
            e[:, k + 1] = y_d[:, k + 1] - a @ x
        max_err[i] = np.abs(e).max(axis=1)
        u = u + gain @ e[:, 1:]
    return max_err[None], u


def numpy_vectorised(pb: Problem, trials: int, big_b: int) -> tuple[np.ndarray, np.ndarray]:
    """B plants as vectors; u is time-major so that u[k] is contiguous over plants."""
    c, y_d, n = pb.link, pb.y_d, pb.n
    inv_n, dt, dtj, damp, gt = c.inv_n, c.dt, c.dt_over_j, c.damping, c.gravity_torque
    l0, l1 = GAIN
    u = np.zeros((n, big_b))
    max_err = np.empty((trials, 2, big_b))
    for i in range(trials):
        x1 = np.full(big_b, pb.x0[0])
        x2 = np.full(big_b, pb.x0[1])
        m1 = np.abs(y_d[0, 0] - x1 * inv_n)
        m2 = np.abs(y_d[1, 0] - x2 * inv_n)
        for k in range(n):
            s = np.sin(x1 * inv_n)
            x1, x2 = x1 + dt * x2, x2 + dtj * (-damp * x2 - gt * s) + dtj * u[k]
            e1 = y_d[0, k + 1] - x1 * inv_n
            e2 = y_d[1, k + 1] - x2 * inv_n
            np.maximum(m1, np.abs(e1), out=m1)
            np.maximum(m2, np.abs(e2), out=m2)
            # u_i(k) has been used for x(k+1): update it in place
            u[k] = u[k] + l0 * e1 + l1 * e2
        max_err[i, 0] = m1
        max_err[i, 1] = m2
    return max_err.transpose(2, 0, 1), u.T


def _learn_one(inv_n, dt, dtj, damp, gt, y_d, x0_1, x0_2, l0, l1, trials, u, max_err):
    """One plant, scalar code for numba: u (n,) is updated in place, max_err (T, 2)."""
    n = u.shape[0]
    for i in range(trials):
        x1 = x0_1
        x2 = x0_2
        m1 = abs(y_d[0, 0] - x1 * inv_n)
        m2 = abs(y_d[1, 0] - x2 * inv_n)
        for k in range(n):
            s = math.sin(x1 * inv_n)
            x1, x2 = x1 + dt * x2, x2 + dtj * (-damp * x2 - gt * s) + dtj * u[k]
            e1 = y_d[0, k + 1] - x1 * inv_n
            e2 = y_d[1, k + 1] - x2 * inv_n
            m1 = max(m1, abs(e1))
            m2 = max(m2, abs(e2))
            u[k] = u[k] + l0 * e1 + l1 * e2
        max_err[i, 0] = m1
        max_err[i, 1] = m2


if numba is not None:
    _learn_one_jit = numba.njit(_learn_one)

    @numba.njit(parallel=True)
    def _learn_many_jit(inv_n, dt, dtj, damp, gt, y_d, x0_1, x0_2, l0, l1, trials, u, max_err):
        for b in numba.prange(u.shape[0]):
            _learn_one_jit(inv_n, dt, dtj, damp, gt, y_d, x0_1, x0_2, l0, l1, trials, u[b], max_err[b])


def _scalars(pb: Problem) -> tuple:
    c = pb.link
    return (c.inv_n, c.dt, c.dt_over_j, c.damping, c.gravity_torque, pb.y_d, float(pb.x0[0]), float(pb.x0[1]), *GAIN)


def numba_njit(pb: Problem, trials: int) -> tuple[np.ndarray, np.ndarray]:
    u = np.zeros(pb.n)
    max_err = np.empty((trials, 2))
    _learn_one_jit(*_scalars(pb), trials, u, max_err)
    return max_err[None], u[None]


def numba_prange(pb: Problem, trials: int, big_b: int) -> tuple[np.ndarray, np.ndarray]:
    u = np.zeros((big_b, pb.n))
    max_err = np.empty((big_b, trials, 2))
    _learn_many_jit(*_scalars(pb), trials, u, max_err)
    return max_err, u


def python_control(pb: Problem, trials: int) -> tuple[np.ndarray, np.ndarray]:
    """One plant as a discrete-time ``control.NonlinearIOSystem``, one
    ``input_output_response`` per trial, the law in numpy."""
    c, y_d, n = pb.link, pb.y_d, pb.n
    l0, l1 = GAIN

    def update(t, x, u, params):
        return np.array([x[0] + c.dt * x[1],
                         x[1] + c.dt_over_j * (-c.damping * x[1] - c.gravity_torque * math.sin(x[0] * c.inv_n)) + c.dt_over_j * u[0]])

    def output(t, x, u, params):
        return np.array([x[0] * c.inv_n, x[1] * c.inv_n])

    system = control.NonlinearIOSystem(update, output, inputs=1, outputs=2, states=2, dt=c.dt)
    times = np.arange(n + 1) * c.dt
    u = np.zeros(n)
    max_err = np.empty((trials, 2))
    for i in range(trials):
        # python-control wants an input at every time point; u(n) is never used
        resp = control.input_output_response(system, times, np.append(u, 0.0)[None, :], pb.x0)
        y = np.asarray(resp.outputs if hasattr(resp, "outputs") else resp[1]).reshape(2, n + 1)
        e = y_d - y
        max_err[i] = np.abs(e).max(axis=1)
        u = u + l0 * e[0, 1:] + l1 * e[1, 1:]
    return max_err[None], u[None]


def ilc_single(pb: Problem, trials: int) -> tuple[np.ndarray, np.ndarray]:
    # built inside the timed call, as a user writes it: the checks are part of the cost
    res = ilc.LearningRun(pb.plant, ilc.LearningLaw([list(GAIN)]), pb.y_d, pb.x0, trials=trials,
                          keep_history=False).run()
    return res.max_abs_error[None], res.next_input.reshape(1, -1)


def unpredicted_run(pb: Problem, trials: int) -> ilc.LearningRun:
    """The law and the run built (and checked) without the transient prediction: the
    work numba's loop does."""
    return ilc.LearningRun(pb.plant, ilc.LearningLaw([list(GAIN)]), pb.y_d, pb.x0, trials=trials,
                           keep_history=False, transient_warning=None)


def ilc_single_unpredicted(pb: Problem, trials: int) -> tuple[np.ndarray, np.ndarray]:
    # built in the call
    res = unpredicted_run(pb, trials).run()
    return res.max_abs_error[None], res.next_input.reshape(1, -1)


def ilc_single_history(pb: Problem, trials: int) -> tuple[np.ndarray, np.ndarray]:
    # the defaults: the whole history (u, x, y, e of every trial) is kept
    res = ilc.LearningRun(pb.plant, ilc.LearningLaw([list(GAIN)]), pb.y_d, pb.x0, trials=trials).run()
    return res.max_abs_error[None], res.next_input.reshape(1, -1)


def ilc_single_built(pb: Problem, trials: int) -> Callable[[], tuple[np.ndarray, np.ndarray]]:
    # the LearningRun built (and checked) once, as for repeated runs: only run() is timed
    run = ilc.LearningRun(pb.plant, ilc.LearningLaw([list(GAIN)]), pb.y_d, pb.x0, trials=trials, keep_history=False)

    def call() -> tuple[np.ndarray, np.ndarray]:
        res = run.run()
        return res.max_abs_error[None], res.next_input.reshape(1, -1)

    return call


def ilc_defined(pb: Problem, trials: int, definition: str) -> Callable[[], tuple[np.ndarray, np.ndarray]]:
    """The single link defined as expressions or Python functions
    (``ilc.plants.single_link_as``), the LearningRun built once."""
    plant = ilc.plants.single_link_as(pb.plant, definition)
    run = ilc.LearningRun(plant, ilc.LearningLaw([list(GAIN)]), pb.y_d, pb.x0, trials=trials, keep_history=False)

    def call() -> tuple[np.ndarray, np.ndarray]:
        res = run.run()
        return res.max_abs_error[None], res.next_input.reshape(1, -1)

    return call


def ilc_batch_expression(pb: Problem, trials: int, big_b: int) -> tuple[np.ndarray, np.ndarray]:
    plant = ilc.plants.single_link_as(pb.plant, "expression")
    res = ilc.BatchRun(plant, ilc.LearningLaw([list(GAIN)]), pb.y_d, pb.x0, realizations=big_b, trials=trials).run()
    return res.max_abs_error, res.next_input[:, 0, :]


def ilc_batch_vectorized(pb: Problem, trials: int, big_b: int) -> tuple[np.ndarray, np.ndarray]:
    plant = ilc.plants.single_link_as(pb.plant, "vectorized")
    res = ilc.BatchRun(plant, ilc.LearningLaw([list(GAIN)]), pb.y_d, pb.x0, realizations=big_b, trials=trials).run()
    return res.max_abs_error, res.next_input[:, 0, :]


def ilc_batch(pb: Problem, trials: int, big_b: int) -> tuple[np.ndarray, np.ndarray]:
    res = ilc.BatchRun(pb.plant, ilc.LearningLaw([list(GAIN)]), pb.y_d, pb.x0, realizations=big_b,
                       trials=trials).run()
    if not res.vectorized:  # the lane kernel should apply to this plant and gain
        print("note: ilc batch did not use its vectorised single-link kernel", file=sys.stderr)
    return res.max_abs_error, res.next_input[:, 0, :]


@dataclass
class Entry:
    implementation: str
    group: str  # "single" or "batch": the ilc figure its ratio uses
    realizations: int
    trials: int
    run: Callable[[], tuple[np.ndarray, np.ndarray]]
    note: str = ""


def time_calls(fn: Callable[[], object], repeats: int, min_repeat: float) -> tuple[list[float], int, object]:
    """Seconds per call of each repeat, calls per repeat, and the warm-up's result."""
    t0 = time.perf_counter()
    result = fn()
    once = time.perf_counter() - t0
    # short calls are repeated within a repeat so that timer resolution and call
    # jitter do not dominate
    number = max(1, math.ceil(min_repeat / max(once, 1e-9)))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - t0) / number)
    return times, number, result


def compare(name: str, got: tuple[np.ndarray, np.ndarray], ref: tuple[np.ndarray, np.ndarray]) -> dict:
    """Max deviation of every realization's per-trial max |e| and u_T from the reference
    (one plant: ref arrays (1, T, 2) and (1, n))."""
    err, u = got
    ok_shape = err.shape[1:] == ref[0].shape[1:] and u.shape[1:] == ref[1].shape[1:] and err.shape[0] == u.shape[0]
    d_err = float(np.max(np.abs(err - ref[0]))) if ok_shape else math.inf
    d_u = float(np.max(np.abs(u - ref[1]))) if ok_shape else math.inf
    # a NaN deviation fails too
    passed = bool(ok_shape and d_err <= TOLERANCE and d_u <= TOLERANCE)
    return {"implementation": name, "trials": int(err.shape[1]), "max_abs_error_deviation": d_err,
            "next_input_deviation": d_u, "passed": passed}


def machine_info() -> dict:
    cpu = None
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), None)
    except OSError:
        pass
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_model": cpu or platform.processor() or None,
        "cpu_count": os.cpu_count(),
        "cpus_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__ if numba is not None else None,
        "numba_threads": numba.config.NUMBA_NUM_THREADS if numba is not None else None,
        "control": control.__version__ if control is not None else None,
        "ilc": ilc.__version__,
        "rayon_num_threads": os.environ.get("RAYON_NUM_THREADS"),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="small sizes and 3 repeats: a few seconds")
    p.add_argument("--batch", type=int, help="B, plants of the batch implementations (default 10000; quick 40)")
    p.add_argument("--trials", type=int, help="trials per run (default 50; quick 10)")
    p.add_argument("--horizon", type=int, help="n, steps per trial (default 60; quick 20)")
    p.add_argument("--repeats", type=int, help="timed repeats, the median is reported (default 7; quick 3)")
    p.add_argument("--json", metavar="PATH", help="write every figure and the machine to PATH")
    a = p.parse_args(argv)
    # 40 plants: not a multiple of ilc's 16 lanes, so the padded lane group is checked too
    defaults = dict(batch=40, trials=10, horizon=20, repeats=3) if a.quick else dict(batch=10000, trials=50, horizon=60, repeats=7)
    for key, value in defaults.items():
        if getattr(a, key) is None:
            setattr(a, key, value)
        if getattr(a, key) < 1:
            p.error(f"--{key} must be >= 1")
    a.min_repeat = 0.005 if a.quick else 0.05
    return a


def main(argv: list[str] | None = None) -> int:
    a = parse(argv)
    plant = ilc.SingleLink()
    y_d, x0 = plant.reference(horizon=a.horizon)
    pb = Problem(plant, Link.of(plant), np.ascontiguousarray(y_d), np.asarray(x0, dtype=float))
    big_b, trials, n = a.batch, a.trials, a.horizon

    def loop_trials(name: str) -> int:
        return max(1, min(trials, LOOP_BUDGET[name] // n))

    skipped: list[dict] = []
    entries: list[Entry] = []
    t_loop = loop_trials("numpy loop")
    entries.append(Entry("numpy loop", "single", 1, t_loop, lambda: numpy_loop(pb, t_loop),
                         f"{t_loop} of {trials} trials, scaled per plant-step" if t_loop < trials else ""))
    t_vec = loop_trials("numpy vector form")
    entries.append(Entry("numpy vector form", "single", 1, t_vec, lambda: numpy_vector_form(pb, t_vec),
                         f"{t_vec} of {trials} trials, scaled per plant-step" if t_vec < trials else ""))
    if numba is not None:
        # compile on a tiny problem of the same types: JIT time stays out of the timing
        t0 = time.perf_counter()
        small = Problem(plant, pb.link, np.ascontiguousarray(plant.reference(horizon=2)[0]), pb.x0)
        numba_njit(small, 1)
        numba_prange(small, 1, 2)
        print(f"numba {numba.__version__}: compiled in {time.perf_counter() - t0:.1f} s (not timed), "
              f"{numba.config.NUMBA_NUM_THREADS} threads")
        entries.append(Entry("numba njit", "single", 1, trials, lambda: numba_njit(pb, trials)))
    else:
        skipped.append({"implementation": "numba njit, numba prange", "reason": "numba is not importable"})
    if control is not None:
        t_ctl = loop_trials("python-control")
        entries.append(Entry("python-control", "single", 1, t_ctl, lambda: python_control(pb, t_ctl),
                             f"{t_ctl} of {trials} trials, scaled per plant-step" if t_ctl < trials else ""))
    else:
        skipped.append({"implementation": "python-control", "reason": "control is not importable"})
    entries.append(Entry("ilc single run", "single", 1, trials, lambda: ilc_single(pb, trials)))
    entries.append(Entry("ilc single run, no prediction", "single", 1, trials, lambda: ilc_single_unpredicted(pb, trials),
                         "built in the call, transient_warning=None"))
    entries.append(Entry("ilc single run, history", "single", 1, trials, lambda: ilc_single_history(pb, trials),
                         "the defaults: u, x, y, e of every trial kept"))
    entries.append(Entry("ilc run() only", "single", 1, trials, ilc_single_built(pb, trials), "LearningRun built once"))
    entries.append(Entry("ilc expression plant", "single", 1, trials, ilc_defined(pb, trials, "expression"),
                         "run() only; the plant as expressions"))
    t_py = loop_trials("ilc python plant")
    entries.append(Entry("ilc python plant", "single", 1, t_py, ilc_defined(pb, t_py, "python"),
                         "run() only; f, B, A as Python functions"
                         + (f"; {t_py} of {trials} trials, scaled per plant-step" if t_py < trials else "")))
    entries.append(Entry("numpy vectorised", "batch", big_b, trials, lambda: numpy_vectorised(pb, trials, big_b)))
    if numba is not None:
        entries.append(Entry("numba prange", "batch", big_b, trials, lambda: numba_prange(pb, trials, big_b)))
    entries.append(Entry("ilc batch", "batch", big_b, trials, lambda: ilc_batch(pb, trials, big_b)))
    entries.append(Entry("ilc expression batch", "batch", big_b, trials, lambda: ilc_batch_expression(pb, trials, big_b)))
    entries.append(Entry("ilc vectorized python", "batch", big_b, trials, lambda: ilc_batch_vectorized(pb, trials, big_b),
                         "f, B, A as numpy functions of the whole batch, one call per step"))

    info = machine_info()
    print(f"single link, horizon n = {n}, {trials} trials, B = {big_b}, median of {a.repeats} repeats; "
          f"{info['cpu_model']}, {info['cpu_count']} CPUs, load {info['load_average']}")

    results, checks = [], []
    references: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for entry in entries:
        try:
            times, number, got = time_calls(entry.run, a.repeats, a.min_repeat)
        except Exception as exc:  # only optional baselines may fail without failing the run
            if entry.implementation != "python-control":
                raise
            skipped.append({"implementation": entry.implementation, "reason": f"failed: {exc!r}"})
            continue
        median = statistics.median(times)
        steps = entry.realizations * entry.trials * n
        results.append({
            "implementation": entry.implementation, "group": entry.group, "B": entry.realizations,
            "trials": entry.trials, "horizon": n, "calls_per_repeat": number, "median_seconds": median,
            "ns_per_plant_step": median / steps * 1e9, "repeat_seconds": times, "note": entry.note,
        })
        if entry.trials not in references:  # ilc's single run is the reference, untimed
            references[entry.trials] = ilc_single(pb, entry.trials)
        checks.append(compare(entry.implementation, got, references[entry.trials]))

    base = {r["group"]: r["ns_per_plant_step"] for r in results if r["implementation"] in ("ilc single run", "ilc batch")}
    base_name = {"single": "ilc single run", "batch": "ilc batch"}
    for r in results:
        r["ratio_vs_ilc"] = r["ns_per_plant_step"] / base[r["group"]]

    print()
    # spread: (slowest - fastest repeat) / median, to judge the noise of a shared machine
    print(f"{'implementation':<23} {'B':>6} {'trials':>6} {'us/call':>11} {'ns/plant-step':>14} {'spread':>7} "
          f"{'vs ilc, same B':>15}  note")
    for r in results:
        t = r["repeat_seconds"]
        spread = (max(t) - min(t)) / r["median_seconds"]
        print(f"{r['implementation']:<23} {r['B']:>6} {r['trials']:>6} {r['median_seconds'] * 1e6:>11.1f} "
              f"{r['ns_per_plant_step']:>14.1f} {spread:>7.0%} {r['ratio_vs_ilc']:>14.2f}x  {r['note']}")
    print()
    for r in results:
        if r["implementation"] not in base_name.values():
            print(f"{r['implementation']} / {base_name[r['group']]} = {r['ratio_vs_ilc']:.3g}x")
    if "single" in base and "batch" in base:
        print(f"ilc single run / ilc batch (per plant-step, B = {big_b}) = {base['single'] / base['batch']:.3g}x")
    for s in skipped:
        print(f"skipped {s['implementation']}: {s['reason']}")

    passed = all(c["passed"] for c in checks)
    print(f"\nagreement with ilc single run (per-trial max |e| and u_T, tolerance {TOLERANCE:g}):")
    for c in checks:
        print(f"  {c['implementation']:<23} max |e| dev {c['max_abs_error_deviation']:.2e}, "
              f"u_T dev {c['next_input_deviation']:.2e}  {'ok' if c['passed'] else 'DISAGREES'}")
    print("agreement: " + ("passed" if passed else "FAILED"))

    if a.json:
        report = {
            "machine": info,
            "settings": {"batch": big_b, "trials": trials, "horizon": n, "repeats": a.repeats, "quick": a.quick,
                         "gain": list(GAIN), "plant": {k: getattr(plant, k) for k in ("n", "Jm", "Jl", "Bm", "Bl", "M", "g", "l", "dt")}},
            "results": results,
            "skipped": skipped,
            "agreement": {"passed": passed, "tolerance": TOLERANCE, "reference": "ilc single run", "checks": checks},
        }
        with open(a.json, "w") as f:
            json.dump(report, f, indent=2)
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
