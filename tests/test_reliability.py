"""Regression tests of the reliability issue's defect classes: each used to reach a user
as a crash, a hang or an exception of the wrong kind.

1. What a Python plant's function returns is checked by the library: a value that
   fails the check is an IlcError naming the function, the step and what was expected
   (it used to be a bare ValueError, TypeError or IndexError).
2. Complex values are refused (they used to run with the imaginary part dropped).
3. A VectorizedPlant's single run refuses shapes whose extra axes would be ignored (B
   of shape (p, r, 5) used to run on column 0).
4. A damaged run.json is a LogError naming the file and the field.
5. A fork-start process pool after a batch in the same process used to hang for good.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import ilc
from ilc import theory

control = pytest.importorskip("control")

pytestmark = pytest.mark.filterwarnings("ignore::ilc.theory.ConditionWarning")

LINK = ilc.SingleLink()
INV_N, DT = 1.0 / LINK.n, LINK.dt
DTJ = DT / LINK.inertia
DAMP, GT = LINK.Bm + LINK.Bl / LINK.n**2, LINK.M * LINK.g * LINK.l / LINK.n
REF, X0 = LINK.reference(horizon=6)
N = REF.shape[1] - 1
LAW = ilc.LearningLaw([[2.0, 2.0]])
STEP = 3  # a later step: the checks hold at every step, not only the first


def f(x, k):  # the single link's eq. (23); x is (2,) or, vectorised, (2, B)
    return np.array([x[0] + DT * x[1], x[1] + DTJ * (-DAMP * x[1] - GT * np.sin(x[0] * INV_N))])


def B(x, k):
    return np.array([[0.0], [DTJ]])


def A(k):
    return np.eye(2) * INV_N


def update(t, x, u, params):
    return f(x, 0) + B(x, 0)[:, 0] * u[0]


def output(t, x, u, params):
    return x * INV_N


# What a bad function returns instead of the good value g, and the error that names it.
BAD = {
    "None": (lambda g: None, ilc.ArgumentTypeError, "got None"),
    "str": (lambda g: "1.0", ilc.ArgumentTypeError, "got str"),
    "generator": (lambda g: (v for v in np.ravel(g)), ilc.ArgumentTypeError, "got generator"),
    "object": (lambda g: object(), ilc.ArgumentTypeError, "got object"),
    "list of str": (lambda g: [str(v) for v in np.ravel(g)], ilc.ArgumentTypeError, "got list of dtype <U"),
    "complex": (lambda g: np.asarray(g) + 1e-3j, ilc.ArgumentTypeError, "complex values"),
    "complex, zero imaginary part": (lambda g: np.asarray(g, dtype=complex), ilc.ArgumentTypeError, "complex values"),
    "complex list": (lambda g: [complex(v) for v in np.ravel(g)], ilc.ArgumentTypeError, "complex values"),
    "one value too many": (lambda g: np.append(np.ravel(g), 0.0), ilc.DimensionError, "got shape"),
    "nan": (lambda g: np.asarray(g) * np.nan, ilc.ParameterError, "expected finite values, got nan at index"),
    "inf": (lambda g: np.asarray(g) - np.inf, ilc.ParameterError, "expected finite values, got -inf at index"),
}


def bad_at(good, bad, step, k_of):
    """``good``, except at step ``step`` (k_of(args) is the step of a call)."""
    def function(*args):
        value = good(*args)
        return bad(value) if k_of(args) == step else value
    return function


def k_of_xk(args):
    return args[1]


def k_of_a(args):
    return args[0]


def k_of_control(args):
    return int(round(args[0] / DT))


def callable_plant(which, bad, step):
    fns = {"f": f, "B": B, "A": A}
    fns[which] = bad_at(fns[which], bad, step, k_of_a if which == "A" else k_of_xk)
    return ilc.CallablePlant(fns["f"], fns["B"], fns["A"], 2, 1, 2)


def vectorized_plant(which, bad, step):
    fns = {"f": f, "B": B, "A": A}
    fns[which] = bad_at(fns[which], bad, step, k_of_a if which == "A" else k_of_xk)
    return ilc.VectorizedPlant(fns["f"], fns["B"], fns["A"], 2, 1, 2)


def control_plant(which, bad, step):
    fns = {"update": update, "output": output}
    fns[which] = bad_at(fns[which], bad, step, k_of_control)
    return ilc.from_control(control.nlsys(fns["update"], fns["output"], dt=DT, states=2, inputs=1, outputs=2))


NAMES = {"f": "f(x, k)", "B": "B(x, k)", "A": "A(k)", "update": "update(t, x, u, params)",
         "output": "output(t, x, u, params)"}
PLANTS = [(callable_plant, w) for w in ("f", "B", "A")] + [(vectorized_plant, w) for w in ("f", "B", "A")] + \
         [(control_plant, w) for w in ("update", "output")]
ENTRIES = {
    "LearningRun.run": lambda plant: ilc.LearningRun(plant, LAW, REF, X0, trials=2).run(),
    "Plant.rollout": lambda plant: plant.rollout(X0, np.zeros((1, N))),
    "theory.analyze": lambda plant: theory.analyze(plant, LAW, REF, X0, lifted_power=2),
    "theory.invert_reference": lambda plant: theory.invert_reference(plant, REF, X0),
}


@pytest.mark.parametrize("step", [0, STEP])
@pytest.mark.parametrize("kind", list(BAD))
@pytest.mark.parametrize("entry", list(ENTRIES))
@pytest.mark.parametrize("make, which", PLANTS, ids=[f"{m.__name__}-{w}" for m, w in PLANTS])
def test_a_bad_return_value_is_an_ilc_error_naming_the_function_and_the_step(make, which, entry, kind, step):
    bad, error, needle = BAD[kind]
    plant = make(which, bad, step)
    with pytest.raises(error) as info:
        ENTRIES[entry](plant)
    message = str(info.value)
    assert message.startswith(f"plant {NAMES[which]} at step k = {step}: "), message
    assert needle in message, message
    assert "expected" in message, message  # what was expected


@pytest.mark.parametrize("kind", list(BAD))
@pytest.mark.parametrize("which", ["f", "B", "A"])
def test_a_bad_return_value_of_a_vectorized_batch_is_an_ilc_error(which, kind):
    bad, error, needle = BAD[kind]
    run = ilc.BatchRun(vectorized_plant(which, bad, STEP), LAW, REF, X0, realizations=5, trials=2)
    with pytest.raises(error) as info:
        run.run()
    message = str(info.value)
    assert message.startswith(f"plant {NAMES[which]} at step k = {STEP}: ") and needle in message, message


@pytest.mark.parametrize("make, which", PLANTS, ids=[f"{m.__name__}-{w}" for m, w in PLANTS])
def test_the_functions_own_exception_passes_through_with_its_note(make, which):
    def raising(value):
        raise LookupError("the user's own")

    with pytest.raises(LookupError, match="the user's own") as info:
        ilc.LearningRun(make(which, raising, STEP), LAW, REF, X0, trials=2).run()
    assert f"raised by the plant's {NAMES[which]} at step k = {STEP}" in info.value.__notes__


def test_input_and_output_matrices_report_a_bad_value_at_once():
    # They used to return NaN and keep the error, which a later call then raised.
    plant = callable_plant("B", lambda g: None, 0)
    with pytest.raises(ilc.ArgumentTypeError, match=r"plant B\(x, k\) at step k = 0: .*got None"):
        plant.input_matrix(0, X0)
    np.testing.assert_array_equal(plant.input_matrix(1, X0), B(X0, 1))
    plant = callable_plant("A", lambda g: g + 0j, 2)
    with pytest.raises(ilc.ArgumentTypeError, match=r"plant A\(k\) at step k = 2: .*complex values"):
        plant.output_matrix(2)
    np.testing.assert_array_equal(plant.output_matrix(1), A(1))


# ----------------------------------------------------------------- 3. vectorised shapes

@pytest.mark.parametrize("which, value, expected", [
    ("B", lambda g: np.repeat(np.asarray(g)[:, :, None], 5, axis=2), "expected shape (2, 1, 1) or (2, 1), got shape (2, 1, 5)"),
    ("B", lambda g: np.asarray(g)[None], "expected shape (2, 1, 1) or (2, 1), got shape (1, 2, 1)"),
    ("B", lambda g: np.ravel(g), "expected shape (2, 1, 1) or (2, 1), got shape (2,)"),
    ("f", lambda g: np.repeat(g, 5, axis=1), "expected shape (2, 1), got shape (2, 5)"),
    ("f", lambda g: np.ravel(g), "expected shape (2, 1), got shape (2,)"),
    ("f", lambda g: np.asarray(g)[:, :, None], "expected shape (2, 1), got shape (2, 1, 1)"),
    ("A", lambda g: np.asarray(g)[:, :, None], "expected shape (2, 2), got shape (2, 2, 1)"),
    ("A", lambda g: np.ravel(g), "expected shape (2, 2), got shape (4,)"),
])
def test_a_vectorized_single_run_refuses_axes_it_would_ignore(which, value, expected):
    plant = vectorized_plant(which, value, STEP)
    for entry in ("LearningRun.run", "Plant.rollout", "theory.invert_reference"):
        with pytest.raises(ilc.DimensionError) as info:
            ENTRIES[entry](plant)
        assert str(info.value) == f"plant {NAMES[which]} at step k = {STEP}: {expected}"


@pytest.mark.parametrize("b", [lambda X, k: B(X, k), lambda X, k: B(X, k)[:, :, None], lambda X, k: B(X, k).tolist()])
def test_a_vectorized_single_run_takes_every_documented_shape(b):
    ours = ilc.LearningRun(ilc.VectorizedPlant(f, b, A, 2, 1, 2), LAW, REF, X0, trials=4).run()
    one = ilc.LearningRun(ilc.CallablePlant(f, B, A, 2, 1, 2), LAW, REF, X0, trials=4).run()
    np.testing.assert_array_equal(ours.max_abs_error, one.max_abs_error)
    np.testing.assert_array_equal(ours.next_input, one.next_input)


# ----------------------------------------------------------------- 4. damaged run.json

SHORT = LINK.reference(horizon=3)


def _logged(kind, directory):
    """A log of a run of ``kind`` in ``directory``, and how to open it again."""
    ref, x0 = SHORT
    if kind == "LearningRun":
        run = ilc.LearningRun(LINK, LAW, ref, x0, trials=2)
        reopen = lambda: run.run(log=directory, resume=True)  # noqa: E731
    elif kind == "BatchRun":  # a sequence of plants: a list field
        run = ilc.BatchRun([LINK, ilc.SingleLink(Jm=0.013)], LAW, ref, x0, trials=2)
        reopen = lambda: run.run(log=directory, resume=True)  # noqa: E731
    else:
        ilc.TrialByTrial(LAW, ref, log=directory).record(LINK.rollout(x0, np.zeros((1, 3)))[1])
        reopen = lambda: ilc.TrialByTrial(LAW, ref, log=directory)  # noqa: E731
    if kind != "TrialByTrial":
        run.run(log=directory)
    return reopen


JSON_VALUES = [None, True, 3, 2.5, "x", ["x"], {"a": "x"}]


def _kinds_that_differ(value):
    """Values of another JSON type than ``value`` (an object and a list, both
    descriptions of something, stand for each other; an integer for a float)."""
    def kind(v):
        return "container" if isinstance(v, (dict, list)) else "number" if type(v) in (int, float) and type(value) is float else type(v)
    return [v for v in JSON_VALUES if kind(v) != kind(value)]


def _damaged_fields(meta):
    """(field name, path into meta, replacement) for every field and nested field."""
    for key, value in meta.items():
        for bad in _kinds_that_differ(value):
            yield key, (key,), bad
        if isinstance(value, (dict, list)):
            for sub, item in (value.items() if isinstance(value, dict) else enumerate(value)):
                name = f"{key}.{sub}" if isinstance(value, dict) else f"{key}[{sub}]"
                for bad in _kinds_that_differ(item):
                    yield name, (key, sub), bad


@pytest.mark.parametrize("kind", ["LearningRun", "BatchRun", "TrialByTrial"])
def test_a_run_json_with_a_field_of_the_wrong_type_is_a_log_error_naming_it(tmp_path, kind):
    directory = tmp_path / "log"
    reopen = _logged(kind, directory)
    path = directory / "run.json"
    good = path.read_text()
    meta = json.loads(good)
    cases = list(_damaged_fields(meta))
    assert len(cases) > 50  # every field, nested ones too
    for name, where, bad in cases:
        damaged = json.loads(good)
        target = damaged
        for step in where[:-1]:
            target = target[step]
        target[where[-1]] = bad
        path.write_text(json.dumps(damaged))
        with pytest.raises(ilc.LogError) as info:
            reopen()
        assert str(info.value).startswith(f"{path}: field '{name}': expected "), (name, bad, str(info.value))
    for top in (list(meta), 1.5, None, "run", 3):
        path.write_text(json.dumps(top))
        with pytest.raises(ilc.LogError, match=f"^{path}: expected an object of the run's fields, got "):
            reopen()
    path.write_text(good[:-5])
    with pytest.raises(ilc.LogError, match=f"^{path}: not a run description"):
        reopen()
    path.write_text(good)
    reopen()  # the undamaged log still opens


# ----------------------------------------------------------------- 5. fork-start process pools

FORKED_BATCH = textwrap.dedent("""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    import numpy as np
    import ilc

    link = ilc.SingleLink()
    reference, x0 = link.reference(6)
    batch = ilc.BatchRun(link, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, realizations=64, trials=3,
                         disturbance=ilc.Disturbance(b_w=1e-3, seed=1))
    here = batch.run()  # starts this process's thread pool; a forked worker inherits it without threads
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("fork")) as pool:
        split = batch.run(executor=pool, chunk_size=32)  # a chunk of more than one lane group: a parallel split
        again = batch.run(executor=pool, chunk_size=32)  # a worker's second chunk: its own pool again
    assert np.array_equal(split.max_abs_error, here.max_abs_error)
    assert np.array_equal(again.next_input, here.next_input)
    print("SAME")
""")


@pytest.mark.skipif(sys.platform == "win32", reason="no fork on Windows")
def test_a_fork_start_process_pool_after_a_batch_does_not_hang():
    # In a subprocess of its own session, so that a hang fails the test (and is killed
    # with the pool's workers) instead of hanging the suite.
    proc = subprocess.Popen([sys.executable, "-c", FORKED_BATCH], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail("BatchRun.run(executor=ProcessPoolExecutor(fork)) hung after a batch in the same process")
    assert proc.returncode == 0 and out.strip() == "SAME", err[-2000:]
