"""``ilc compare``: every learning law on two benchmarks, law beside law.

* The paper's experiment: the single link of Section 3 (ilc.SingleLink, reference (28)),
  each law with the parameters of :data:`ilc.experiment.PAPER_LAWS`, without and with
  the reproduction's bounded disturbances. (The model-free law needs as many inputs as
  outputs; the single link has one input and two outputs.)
* A flexible two-mass motion system inside a PID loop, the benchmark of
  IterativeLearningControl2.jl's documentation and test suite: motor and load inertias
  Jm = Jl = 1 kg m² joined by a shaft of stiffness k = 100 N m/rad, viscous damping
  c0 = c1 = c2 = 1 N m s/rad (motor, shaft, load), the motor position measured; a PID
  controller 10 (1 + 1/s)(1 + s) with the derivative filtered by 1/(0.02 s + 1); the
  closed loop discretised by zero-order hold at Ts = 0.02 s (python-control's
  ``feedback`` and ``c2d``); the reference ``funnysin`` over t = 0..3π (472 samples);
  learning added at the plant input (:func:`ilc.serial`). Three cases: the model-based
  laws' model equals the plant; the plant's load is 50% heavier (Jl = 1.5) than the
  model's; and that model error with output noise (|v| <= 1e-3).

Each case is run for ``trials`` trials; ``batch`` B > 1 runs B realizations of each noisy
case (their own disturbance draws) and reports the largest error over the batch.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .batch import BatchRun
from .disturbance import Disturbance
from .errors import IlcError, ParameterError
from .experiment import PAPER_LAWS, paper_experiment
from .law import (FilteredLaw, GradientLaw, InverseModelLaw, Law, LearningLaw, ModelFreeLaw, NormOptimalLaw,
                  OptimizationLaw, PDLaw, filter_coefficients)
from .plants import serial
from .run import LearningRun

if TYPE_CHECKING:  # matplotlib is optional
    from matplotlib.figure import Figure

#: The two-mass benchmark's numbers (see the module's docs).
TWO_MASS = dict(Jm=1.0, Jl=1.0, k=100.0, c0=1.0, c1=1.0, c2=1.0, Ts=0.02, heavier_load=1.5, output_noise=1e-3)


@dataclass(frozen=True, eq=False)
class Case:
    """One benchmark case: its name, and per law the error norm ||e_i|| (over k and the
    outputs) of each trial, the largest max_k |e_i(k)| (over the outputs; over the batch
    for a batch) of each trial, or the error that stopped it."""

    benchmark: str
    name: str
    error_norm: dict[str, np.ndarray] = field(default_factory=dict)
    max_abs_error: dict[str, np.ndarray] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)


def two_mass_loop(load: float = 1.0) -> tuple[Any, Any]:
    """The two-mass system in its PID loop, discretised: (G_r, G_u), python-control
    discrete state-space systems from the reference and from the plant input to the
    motor position, with load inertia ``load``."""
    try:
        import control
    except ImportError:
        raise ParameterError("the two-mass benchmark needs python-control: pip install 'ilc[control]'") from None
    c = TWO_MASS
    Jm, k, c0, c1, c2 = c["Jm"], c["k"], c["c0"], c["c1"], c["c2"]
    A = np.array([[0, 1, 0, 0], [-k / Jm, -(c1 + c0) / Jm, k / Jm, c1 / Jm], [0, 0, 0, 1],
                  [k / load, c1 / load, -k / load, -(c1 + c2) / load]])
    G = control.ss(A, [[0], [1 / Jm], [0], [0]], [[1, 0, 0, 0]], 0)
    s = control.tf("s")
    C = 10 * (1 + 1 / s) * (1 + s) / (0.02 * s + 1)
    return control.c2d(control.feedback(G * C), c["Ts"]), control.c2d(control.feedback(G, C), c["Ts"])


def two_mass_reference() -> np.ndarray:
    """funnysin(t) = sign(sin t) ((|sin t| + 0.01)^0.2 - 0.01^0.2) over t = 0..3π, (1, 472)."""
    t = np.arange(0.0, 3 * np.pi + 1e-12, TWO_MASS["Ts"])
    x = np.sin(t)
    return (np.sign(x) * ((np.abs(x) + 0.01) ** 0.2 - 0.01 ** 0.2))[None, :]


def two_mass_laws(model: Any) -> dict[str, Law]:
    """The laws on the two-mass loop, their model ``model`` (an ilc plant):
    P and PD with small gains (the first Markov parameter of the loop is 1.9e-4, so the
    paper's choice L = 1/(C B) makes the learning transient explode); the filtered law as
    IterativeLearningControl2.jl's HeuristicILC, half the inverse of the model with a
    zero-phase Q = c2d(1/(0.1 s + 1)); the inverse-model law with gamma = 0.5; the
    gradient and model-free laws with that package's step beta = 500; the norm-optimal law
    with Q = 1, R = 1e-4; Norrlöf's law with that package's rho = 1e-5, lambda = 1e-4."""
    import control

    q_b, q_a = filter_coefficients(control.c2d(control.tf([1.0], [0.1, 1.0]), TWO_MASS["Ts"]))
    return {
        "p": LearningLaw([[2.0]]),
        "pd": PDLaw([[2.0]], [[2.0]]),
        "filtered": FilteredLaw(inverse_gamma=0.5, model=model, q_b=q_b, q_a=q_a),
        "inverse": InverseModelLaw(gamma=0.5, model=model),
        "gradient": GradientLaw(beta=500.0, model=model),
        "norm_optimal": NormOptimalLaw(q_weight=1.0, r_weight=1e-4, model=model),
        "optimization": OptimizationLaw(rho=1e-5, lam=1e-4, model=model),
        "model_free": ModelFreeLaw(alpha=1.0, beta=500.0),
    }


def _run(case: Case, name: str, plant: Any, law: Law, reference: np.ndarray, x0: np.ndarray, trials: int,
         disturbance: Disturbance, batch: int) -> None:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a failing condition (4) shows in the numbers
            if batch > 1 and (disturbance.b_w or disturbance.b_v or disturbance.b_x0):
                batch_result = BatchRun(plant, law, reference, x0, realizations=batch, trials=trials, disturbance=disturbance,
                                        per_realization=False).run()
                case.max_abs_error[name] = batch_result.batch_max_abs_error.max(axis=1)
                return
            res = LearningRun(plant, law, reference, x0, trials=trials, disturbance=disturbance, keep_history=False).run()
    except IlcError as exc:
        case.failed[name] = str(exc)
        return
    case.error_norm[name] = res.error_norm
    case.max_abs_error[name] = res.max_abs_error.max(axis=1)


def compare(trials: int = 10, batch: int = 1, seed: int = 0, benchmarks: tuple[str, ...] = ("paper", "two_mass")) -> list[Case]:
    """Every law on the benchmarks' cases (see the module's docs)."""
    cases = []
    if "paper" in benchmarks:
        for noisy in (False, True):
            config = paper_experiment(trials=trials, disturbance=noisy, seed=seed)
            reference, x0 = config.reference_and_x0()
            case = Case("paper", "with disturbances" if noisy else "no disturbance")
            for name, law in PAPER_LAWS.items():
                _run(case, name, config.plant, law, reference, x0, trials, config.disturbance, batch)
            cases.append(case)
    if "two_mass" in benchmarks:
        r = two_mass_reference()
        gr, gu = two_mass_loop(TWO_MASS["Jl"])
        model = serial(gr, gu, r)
        heavy = serial(*two_mass_loop(TWO_MASS["heavier_load"]), r)
        x0 = np.zeros(model.dims[0])
        noise = Disturbance(b_v=TWO_MASS["output_noise"], seed=seed)
        for case_name, plant, d in (("model = plant", model, Disturbance()), ("load 50% heavier than the model", heavy, Disturbance()),
                                    ("heavier load and output noise |v| <= 1e-3", heavy, noise)):
            case = Case("two-mass PID loop", case_name)
            for name, law in two_mass_laws(model).items():
                _run(case, name, plant, law, r, x0, trials, d, batch)
            cases.append(case)
    return cases


def table(case: Case, columns: tuple[int, ...]) -> list[str]:
    """The case as text: per law the error norm (or, for a batch, the largest max |e|)
    at the chosen trials (1-based)."""
    use_norm = bool(case.error_norm)
    values = case.error_norm if use_norm else case.max_abs_error
    what = "||e_i|| (all k, all outputs)" if use_norm else "max over the batch of max_k |e_i(k)|"
    lines = [f"{case.benchmark}, {case.name}: {what} at trial i"]
    lines.append(f"{'law':>14}" + "".join(f"{'i = ' + str(c):>12}" for c in columns))
    for name in list(values) + list(case.failed):
        if name in case.failed:
            lines.append(f"{name:>14}  stopped: {case.failed[name]}")
            continue
        v = values[name]
        lines.append(f"{name:>14}" + "".join(f"{v[c - 1]:12.4g}" if c <= len(v) else f"{'':12}" for c in columns))
    return lines


def plot(cases: list[Case], path: Any = None) -> Figure:
    """The error per trial of every law, one panel per case (matplotlib)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(cases), figsize=(4.2 * len(cases), 3.8), layout="constrained", squeeze=False)
    for ax, case in zip(axes[0], cases):
        values = case.error_norm or case.max_abs_error
        for name, v in values.items():
            ax.semilogy(np.arange(1, len(v) + 1), np.maximum(v, 1e-300), marker=".", label=name)
        ax.set_title(f"{case.benchmark}\n{case.name}", fontsize=9)
        ax.set_xlabel("trial")
        ax.set_ylabel("||e_i||" if case.error_norm else "max over batch of max |e|")
        ax.grid(True, which="both", alpha=0.3)
    benchmarks_seen: set[str] = set()
    for ax, case in zip(axes[0], cases):
        if case.benchmark not in benchmarks_seen:  # one legend per benchmark: its laws
            benchmarks_seen.add(case.benchmark)
            ax.legend(fontsize=8)
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig
