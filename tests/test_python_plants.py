"""Plants of Python functions (ilc.CallablePlant) and python-control systems
(ilc.from_control): they learn what the built-in plant learns, a rollout agrees with
control.input_output_response, and a failing function stops the run with its error."""

from __future__ import annotations

import math
import os
import subprocess
import time

import numpy as np
import pytest

import ilc

control = pytest.importorskip("control")

LINK = ilc.SingleLink()
N, J = LINK.n, LINK.Jm + LINK.Jl / LINK.n**2
INV_N, DT, DTJ = 1.0 / N, LINK.dt, LINK.dt / J
DAMP, GT = LINK.Bm + LINK.Bl / N**2, LINK.M * LINK.g * LINK.l / N


def f(x, k):  # eq. (23), in the order of the built-in plant's arithmetic
    return np.array([x[0] + DT * x[1], x[1] + DTJ * (-DAMP * x[1] - GT * math.sin(x[0] * INV_N))])


def B(x, k):  # eq. (24)
    return np.array([[0.0], [DTJ]])


def A(k):  # eq. (26)
    return np.eye(2) * INV_N


def update(t, x, u, params):
    return f(x, 0) + B(x, 0)[:, 0] * u[0]


def output(t, x, u, params):
    return x * INV_N


REF, X0 = LINK.reference(horizon=60)
LAW = ilc.LearningLaw([[2.0, 2.0]])
NOISE = ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=2)


def learned(plant, trials=25, disturbance=NOISE):
    return ilc.LearningRun(plant, LAW, REF, X0, trials=trials, disturbance=disturbance).run()


def close(a, b, rtol=1e-12):
    # relative to the size of the signal (errors are differences of near-equal numbers)
    return np.max(np.abs(a - b)) <= rtol * max(np.max(np.abs(a)), 1.0)


@pytest.mark.parametrize("make", [lambda: ilc.CallablePlant(f, B, A, 2, 1, 2),
                                  lambda: ilc.from_control(control.nlsys(update, output, dt=DT, states=2, inputs=1,
                                                                         outputs=2))])
def test_a_python_plant_learns_what_the_builtin_plant_learns(make):
    plant = make()
    ours, builtin = learned(plant), learned(LINK)
    for name in ("x", "y", "u", "e"):
        assert close(getattr(ours, name), getattr(builtin, name)), name
    assert close(ours.max_abs_error, builtin.max_abs_error)


def test_an_nlsys_rollout_agrees_with_input_output_response():
    sys = control.nlsys(update, output, dt=DT, states=2, inputs=1, outputs=2)
    plant = ilc.from_control(sys)
    u = 0.3 * np.sin(0.2 * np.arange(60))[None, :]
    x0 = np.array([0.2, -0.1])
    x, y = plant.rollout(x0, u)
    resp = control.input_output_response(sys, np.arange(61) * DT, np.concatenate([u, [[0.0]]], axis=1), X0=x0)
    assert close(x, resp.states) and close(y, resp.outputs)


def test_a_discrete_state_space_becomes_the_native_linear_plant():
    a = np.array([[1.0, 0.1], [-0.2, 0.9]])
    b = np.array([[0.0], [0.1]])
    c = np.array([[1.0, 0.0]])
    sys = control.ss(a, b, c, 0, dt=0.1)
    plant = ilc.from_control(sys)
    assert isinstance(plant, ilc.LinearTimeVarying)
    u = np.cos(0.3 * np.arange(40))[None, :]
    x0 = np.array([0.5, 0.0])
    x, y = plant.rollout(x0, u)
    resp = control.input_output_response(sys, np.arange(41) * 0.1, np.concatenate([u, [[0.0]]], axis=1), X0=x0)
    assert close(x, resp.states) and close(y, resp.outputs)
    with pytest.raises(ilc.ParameterError, match="D must be 0"):
        ilc.from_control(control.ss(a, b, c, 1.0, dt=0.1))
    with pytest.raises(ilc.ParameterError, match="discrete-time"):
        ilc.from_control(control.ss(a, b, c, 0))


def test_a_function_that_raises_stops_the_run_with_its_own_error():
    def broken(x, k):
        if k == 7:
            raise RuntimeError("sensor model failed")
        return f(x, k)

    with pytest.raises(RuntimeError, match="sensor model failed") as info:
        learned(ilc.CallablePlant(broken, B, A, 2, 1, 2), disturbance=ilc.Disturbance())
    assert any("f(x, k) at step k = 7" in note for note in info.value.__notes__)


@pytest.mark.parametrize("failure", ["raise", "shape"])
def test_a_failing_B_stops_the_run_instead_of_a_silently_wrong_step(failure):
    calls = {7: 0}

    def bad_B(x, k):
        if k == 7:
            calls[7] += 1
        if k == 7 and calls[7] > 1:  # the first, from the condition check before the run, is fine
            if failure == "raise":
                raise RuntimeError("actuator model failed")
            return np.zeros((3, 3))
        return B(x, k)

    plant = ilc.CallablePlant(f, bad_B, A, 2, 1, 2)
    run = ilc.LearningRun(plant, LAW, REF, X0, trials=3, disturbance=ilc.Disturbance())
    with pytest.raises(RuntimeError if failure == "raise" else ilc.DimensionError, match="actuator|B\\(x, k\\) at step k = 7"):
        run.run()


@pytest.mark.parametrize("bad, error, message", [
    (lambda x, k: np.zeros(3), ilc.DimensionError, r"f\(x, k\) at step k = 0: expected 2 values, got shape \(3,\)"),
    (lambda x, k: np.array([np.nan, 0.0]), ilc.ParameterError, r"expected finite values, got nan at index \(0,\)"),
    (lambda x, k: "two", ilc.ArgumentTypeError, r"expected real numbers \(2 values\), got str"),
])
def test_a_function_that_returns_a_bad_value_is_named(bad, error, message):
    with pytest.raises(error, match=message):
        learned(ilc.CallablePlant(bad, B, A, 2, 1, 2), disturbance=ilc.Disturbance())


def test_bad_definitions_are_refused_before_any_run():
    with pytest.raises(ilc.ArgumentTypeError, match="f: expected a function"):
        ilc.CallablePlant(3.0, B, A, 2, 1, 2)
    with pytest.raises(ilc.ParameterError, match="state_dim"):
        ilc.CallablePlant(f, B, A, 0, 1, 2)
    with pytest.raises(ilc.ArgumentTypeError):
        ilc.from_control("not a system")
    plant = ilc.CallablePlant(f, B, A, 2, 1, 2)
    with pytest.raises(ilc.ParameterError, match="batches need a built-in or expression plant"):
        ilc.BatchRun(plant, LAW, REF, X0, realizations=4, trials=2).run()


def interrupted_python_plant_run():
    """A long Python-plant run that gets SIGINT after 0.3 s from another process (as a
    terminal's Ctrl-C): its KeyboardInterrupt and the seconds it took, or None if the
    run finished."""
    plant = ilc.CallablePlant(f, B, A, 2, 1, 2)
    killer = subprocess.Popen(["sh", "-c", f"sleep 0.3; kill -INT {os.getpid()}"])
    start = time.perf_counter()
    try:
        learned(plant, trials=30_000, disturbance=ilc.Disturbance())
        return None
    except KeyboardInterrupt as exc:
        return exc, time.perf_counter() - start
    finally:
        killer.wait()


def test_ctrl_c_stops_a_python_plant_run_and_keeps_its_trials():
    # The signal's KeyboardInterrupt is raised in whichever callback runs (f, B or A);
    # one raised in B used to be lost, the step keeping f's value, and the run finished.
    for _ in range(5):
        outcome = interrupted_python_plant_run()
        assert outcome is not None, "SIGINT did not stop the run"
    exc, took = outcome
    assert took < 0.3 + 0.5
    done = exc.result
    assert 0 < done.trials < 30_000
    assert close(done.max_abs_error, learned(LINK, trials=done.trials, disturbance=ilc.Disturbance()).max_abs_error)


# Vectorised Python plants (ilc.VectorizedPlant): one call per step for the whole batch.

def f_columns(X, k):  # eq. (23) for every column of X (p, B), as f for one
    return np.array([X[0] + DT * X[1], X[1] + DTJ * (-DAMP * X[1] - GT * np.sin(X[0] * INV_N))])


def B_columns(X, k):  # eq. (24), one (p, r) matrix per column
    return np.repeat(B(None, k)[:, :, None], X.shape[1], axis=2)


VECTORIZED = ilc.VectorizedPlant(f_columns, B_columns, A, 2, 1, 2)


@pytest.mark.parametrize("b_form", ["per column", "shared"])
def test_a_vectorized_batch_is_its_single_runs_and_the_native_batch(b_form):
    plant = VECTORIZED if b_form == "per column" else ilc.VectorizedPlant(f_columns, B, A, 2, 1, 2)
    res = ilc.BatchRun(plant, LAW, REF, X0, realizations=9, trials=20, disturbance=NOISE).run()
    native = ilc.BatchRun(LINK, LAW, REF, X0, realizations=9, trials=20, disturbance=NOISE).run()
    assert res.max_abs_error.shape == (9, 20, 2) and not res.vectorized
    # np.sin against the core's sin (both within an ulp): equal to rounding
    assert close(res.max_abs_error, native.max_abs_error) and close(res.next_input, native.next_input)
    np.testing.assert_array_equal(res.batch_max_abs_error, res.max_abs_error.max(axis=0))
    # realization 0 is the single run with the same seed, bit for bit (the same arithmetic)
    one = ilc.LearningRun(plant, LAW, REF, X0, trials=20, disturbance=NOISE, keep_history=False).run()
    np.testing.assert_array_equal(res.max_abs_error[0], one.max_abs_error)
    np.testing.assert_array_equal(res.next_input[0], one.next_input)
    # realizations differ (their own draws); chunks give the same numbers
    assert not np.array_equal(res.max_abs_error[1], res.max_abs_error[2])
    run = ilc.BatchRun(plant, LAW, REF, X0, realizations=9, trials=20, disturbance=NOISE)
    tail = run.chunk(4, 5).run()
    np.testing.assert_array_equal(tail.max_abs_error, res.max_abs_error[4:])


def test_a_vectorized_plant_calls_f_once_per_step_for_the_whole_batch():
    shapes = []

    def counting_f(X, k):
        shapes.append(X.shape)
        return f_columns(X, k)

    plant = ilc.VectorizedPlant(counting_f, B, A, 2, 1, 2)
    ilc.BatchRun(plant, LAW, REF, X0, realizations=50, trials=3).run()
    assert shapes == [(2, 50)] * (3 * 60)


@pytest.mark.parametrize("bad, error, message", [
    (lambda X, k: f_columns(X, k)[:, :1], ilc.DimensionError, r"plant f\(x, k\) at step k = 0: expected shape \(2, 7\), got shape \(2, 1\)"),
    (lambda X, k: f_columns(X, k) * (np.nan if k == 3 else 1.0), ilc.ParameterError, r"plant f\(x, k\) at step k = 3: expected finite values, got nan"),
    (lambda X, k: "x", ilc.ArgumentTypeError, r"plant f\(x, k\) at step k = 0: expected real numbers \(shape \(2, 7\)\), got str"),
    (lambda X, k: None, ilc.ArgumentTypeError, r"plant f\(x, k\) at step k = 0: expected real numbers \(shape \(2, 7\)\), got None"),
    (lambda X, k: f_columns(X, k)[None], ilc.DimensionError, r"plant f\(x, k\) at step k = 0: expected shape \(2, 7\), got shape \(1, 2, 7\)"),
    (lambda X, k: f_columns(X, k) + (np.inf if k == 1 else 0.0), ilc.ParameterError, r"plant f\(x, k\) at step k = 1: expected finite values, got inf"),
    (lambda X, k: [[1.0] * 7, [2.0] * 7], None, None),  # a list of the right shape is read
])
def test_a_vectorized_function_that_returns_a_bad_value_is_named(bad, error, message):
    run = ilc.BatchRun(ilc.VectorizedPlant(bad, B, A, 2, 1, 2), LAW, REF, X0, realizations=7, trials=2)
    if message is None:
        assert run.run().max_abs_error.shape == (7, 2, 2)
        return
    with pytest.raises(error, match=message):
        run.run()


@pytest.mark.parametrize("bad_b, message", [
    (lambda X, k: np.zeros((2, 1, 3)), r"plant B\(x, k\) at step k = 0: expected shape \(2, 1, 7\) or \(2, 1\), got shape \(2, 1, 3\)"),
    (lambda X, k: np.zeros((2, 2)), r"expected shape \(2, 1, 7\) or \(2, 1\), got shape \(2, 2\)"),
])
def test_a_vectorized_B_of_the_wrong_shape_is_named(bad_b, message):
    with pytest.raises(ilc.DimensionError, match=message):
        ilc.BatchRun(ilc.VectorizedPlant(f_columns, bad_b, A, 2, 1, 2), LAW, REF, X0, realizations=7, trials=2).run()
    with pytest.raises(ilc.DimensionError, match=r"plant A\(k\) at step k = 0: expected shape \(2, 2\)"):
        ilc.BatchRun(ilc.VectorizedPlant(f_columns, B, lambda k: np.eye(3), 2, 1, 2), LAW, REF, X0, realizations=7, trials=2).run()


def test_a_vectorized_function_that_raises_stops_the_batch_with_its_own_error():
    def failing_B(X, k):
        if k == 4:
            raise ZeroDivisionError("on purpose")
        return B(None, k)

    with pytest.raises(ZeroDivisionError, match="on purpose") as info:
        ilc.BatchRun(ilc.VectorizedPlant(f_columns, failing_B, A, 2, 1, 2), LAW, REF, X0, realizations=3, trials=2).run()
    assert "raised by the plant's B(x, k) at step k = 4" in info.value.__notes__[0]
    with pytest.raises(ilc.ArgumentTypeError, match="a VectorizedPlant steps the whole batch"):
        ilc.BatchRun([VECTORIZED, VECTORIZED], LAW, REF, X0)
    with pytest.raises(ilc.ArgumentTypeError, match="f: expected a function"):
        ilc.VectorizedPlant(1.0, B, A, 2, 1, 2)


def test_ctrl_c_stops_a_vectorized_batch():
    import signal

    def interrupting_f(X, k):
        if k == 10:
            signal.raise_signal(signal.SIGINT)
        return f_columns(X, k)

    plant = ilc.VectorizedPlant(interrupting_f, B, A, 2, 1, 2)
    start = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        ilc.BatchRun(plant, LAW, REF, X0, realizations=100, trials=1000).run()
    assert time.perf_counter() - start < 0.5


def _f(x, k):
    return np.array([0.9 * x[0] + 0.1 * np.sin(x[1]), 0.8 * x[1]])


def _b(x, k):
    return np.array([[0.0], [0.5]])


def _a(k):
    return np.array([[1.0, 1.0]])


def _f_columns(x, k):
    return np.vstack([0.9 * x[0] + 0.1 * np.sin(x[1]), 0.8 * x[1]])


def _update(t, x, u, params):
    return np.array([0.9 * x[0] + 0.1 * np.sin(x[1]), 0.8 * x[1] + 0.5 * u[0]])


def _output(t, x, u, params):
    return np.array([x[0] + x[1]])


@pytest.mark.parametrize("kind", ["callable", "vectorized", "control"])
def test_plants_of_python_functions_pickle_and_run_the_same(kind):
    # Adversarial run: pickle.dumps of any plant of Python functions raised "cannot
    # pickle 'ilc._core.Plant' object" (the Rust plant was kept in the object's state);
    # it is now rebuilt after unpickling, as for the built-in plants.
    import pickle

    if kind == "control":
        control = pytest.importorskip("control")
        plant = ilc.from_control(control.nlsys(_update, _output, dt=0.1, states=2, inputs=1, outputs=1))
    else:
        plant = (ilc.CallablePlant(_f, _b, _a, 2, 1, 1) if kind == "callable"
                 else ilc.VectorizedPlant(_f_columns, _b, _a, 2, 1, 1))
    run = ilc.LearningRun(plant, ilc.LearningLaw([[1.0]]), np.linspace(0.0, 1.0, 11)[None, :], np.zeros(2), trials=3)
    copy = pickle.loads(pickle.dumps(run))
    assert type(copy.plant) is type(plant) and copy.plant.dims == plant.dims
    np.testing.assert_array_equal(copy.run().sup_norm_error, run.run().sup_norm_error)
