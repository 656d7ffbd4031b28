"""A run's construction checked in one call into the core (``LearningRun._checked_p_type``,
``ilc._core.RunSpec.for_p_type``) against the checks one by one in Python.

Law (3)'s common case (float64 arrays of the right shapes, relative degree 1, no
disturbance, no region) is checked and converted in one call; every other case goes
through the checks in Python. The two must agree on everything a user sees: the error
(class and message) of a bad argument, the warnings, the run's fields and its numbers,
bit for bit. Giving the arrays as lists of numbers sends the same values through the
checks in Python (only an ``np.ndarray`` is taken by the one call), so each example
below is built both ways and compared.
"""

from __future__ import annotations

import dataclasses
import inspect
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import ilc
from ilc import _core

LINK = ilc.SingleLink()
PLANTS = {
    "single link": LINK,  # B free of x: condition (4) exact
    "arm": ilc.TwoLinkArm(),  # B(x): along x0
    # relative degree 1 (C B != 0)
    "linear": ilc.LinearTimeVarying(np.array([[0.9, 0.1], [0.0, 0.8]]), np.array([[0.0], [1.0]]), np.array([[1.0, 1.0]])),
    # relative degree 2 (C B = 0): the checks in Python find d
    "degree 2": ilc.LinearTimeVarying(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]]), np.array([[1.0, 0.0]])),
    # Python functions: never the one call
    "python": ilc.CallablePlant(lambda x, k: 0.5 * x, lambda x, k: np.array([[1.0]]), lambda k: np.array([[1.0]]), 1, 1, 1),
}


def _outcome(build):
    """(the run, its warnings) or (None, the error's class and message)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            run = build()
        except ilc.IlcError as exc:
            return None, (type(exc).__name__, str(exc))
    return run, [(w.category.__name__, str(w.message), w.filename) for w in caught]


def _one_call(plant, law, reference, x0, **kwargs) -> bool:
    """Whether ``LearningRun(plant, law, reference, x0, **kwargs)`` is checked in the one
    call (its fields as given, before any check)."""
    run = object.__new__(ilc.LearningRun)
    for f in dataclasses.fields(ilc.LearningRun):
        if f.default is not dataclasses.MISSING:
            run.__dict__[f.name] = f.default
    run.__dict__.update(plant=plant, law=law, reference=reference, x0=x0, **kwargs)
    return ilc.LearningRun._checked_p_type(run)


def _listed(value):
    return value.tolist() if isinstance(value, np.ndarray) else value


def _assert_same_run(a: ilc.LearningRun, b: ilc.LearningRun) -> None:
    for name in ("reference", "x0", "u0"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype == np.float64 and x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name)
    for name in ("trials", "alpha", "keep_history", "first_trial", "transient_warning", "region"):
        assert getattr(a, name) == getattr(b, name), name
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ra, rb = _run(a), _run(b)
    assert type(ra) is type(rb)
    if isinstance(ra, tuple):  # the same error, with the same trials completed
        assert ra[0] == rb[0]
        ra, rb = ra[1], rb[1]
        if ra is None:
            assert rb is None
            return
    for name in ("max_abs_error", "sup_norm_error", "alpha_norm_error", "error_norm", "next_input", "saturated", "u", "x", "y", "e"):
        x, y = getattr(ra, name), getattr(rb, name)
        if x is None:
            assert y is None, name
        else:
            np.testing.assert_array_equal(x, y, err_msg=name)  # bit for bit (NaN where NaN)


def _run(run: ilc.LearningRun):
    try:
        return run.run()
    except ilc.IlcError as exc:
        return (type(exc).__name__, str(exc)), getattr(exc, "result", None)


def _both(plant, gain, reference, x0, u0=None, **kwargs):
    fast = _outcome(lambda: ilc.LearningRun(plant, ilc.LearningLaw(gain), reference, x0, u0=u0, **kwargs))
    by_one = _outcome(lambda: ilc.LearningRun(plant, ilc.LearningLaw(gain), _listed(reference), _listed(x0), u0=_listed(u0), **kwargs))
    return fast, by_one


def _assert_same(fast, by_one) -> None:
    (run_a, said_a), (run_b, said_b) = fast, by_one
    assert said_a == said_b  # the same error, or the same warnings from the same line
    if run_a is not None:
        _assert_same_run(run_a, run_b)


def test_the_papers_run_is_checked_in_one_call():
    y_d, x0 = LINK.reference(horizon=60)
    run = ilc.LearningRun(LINK, ilc.LearningLaw([[2.0, 2.0]]), np.ascontiguousarray(y_d), np.asarray(x0, float),
                          keep_history=False)
    assert _one_call(LINK, run.law, run.reference, run.x0, keep_history=False)
    built = _core.RunSpec.for_p_type(LINK._native(), run.law.learning_gain, run.reference, run.x0, None, 50, False, 1.0, 0)
    assert built is not None
    spec, law, u0, rho = built
    assert isinstance(spec, _core.RunSpec) and isinstance(law, _core.Law)
    assert u0.shape == (1, 60) and u0.dtype == np.float64 and not u0.any() and u0.flags.c_contiguous
    # condition (4) at x0 as the core's own check gives it (0.411765 for the paper's gain, eq. (4))
    assert rho == _core.condition_rho_at_start(LINK._native(), run.law.learning_gain, run.x0, 60)["rho"]
    assert abs(rho - 0.411765) < 1e-6
    _assert_same(*_both(LINK, [[2.0, 2.0]], np.ascontiguousarray(y_d), np.asarray(x0, float), keep_history=False))


class _Signal(np.ndarray):
    """A subclass of ndarray (the checks in Python give back a plain array)."""


@pytest.mark.parametrize("what", ["list reference", "int reference", "strided reference", "subclass reference",
                                  "subclass x0", "disturbance", "region",
                                  "degree 2", "python plant", "alpha int", "trials numpy", "gain (n, r, m) wrong n"])
def test_the_one_call_refuses_what_it_does_not_take(what):
    """Each case the one call does not take goes to the checks in Python (and gives the
    same run as the lists do)."""
    plant, gain = LINK, [[2.0, 2.0]]
    y_d, x0 = LINK.reference(horizon=20)
    y_d, x0 = np.ascontiguousarray(y_d), np.asarray(x0, float)
    kwargs: dict = {"trials": 4}
    if what == "list reference":
        y_d = y_d.tolist()
    elif what == "int reference":
        y_d = np.round(y_d).astype(np.int64)
    elif what == "strided reference":
        y_d = np.repeat(y_d, 2, axis=1)[:, ::2]
    elif what == "subclass reference":
        y_d = y_d.view(_Signal)
    elif what == "subclass x0":
        x0 = x0.view(_Signal)
    elif what == "disturbance":
        kwargs["disturbance"] = ilc.Disturbance(b_w=1e-3, seed=3)
    elif what == "region":
        kwargs["region"] = (np.array([-10.0, -10.0]), np.array([10.0, 10.0]))
    elif what == "degree 2":
        plant, gain = PLANTS["degree 2"], [[1.0]]
        y_d, x0 = np.linspace(0, 1, 21)[None], np.zeros(2)
    elif what == "python plant":
        plant, gain = PLANTS["python"], [[0.5]]
        y_d, x0 = np.linspace(0, 1, 21)[None], np.zeros(1)
    elif what == "alpha int":
        kwargs["alpha"] = 1
    elif what == "trials numpy":
        kwargs["trials"] = np.int64(4)
    elif what == "gain (n, r, m) wrong n":
        gain = np.ones((7, 1, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert not _one_call(plant, ilc.LearningLaw(gain), y_d, x0, **kwargs)
    if what in ("disturbance", "region"):
        return  # (the lists give the same run; not needed here)
    _assert_same(*_both(plant, gain, y_d, x0, **kwargs))


def _array(shape, kind, seed):
    a = np.random.default_rng(seed).uniform(-1.0, 1.0, shape)
    if kind == "f":
        return np.asfortranarray(a)
    if kind in ("nan", "inf") and a.size:
        a.flat[seed % a.size] = np.nan if kind == "nan" else np.inf
    if kind == "int":
        return np.round(3 * a).astype(np.int64)
    return a


# One argument at a time is drawn wrong (or none): its valid values, then the wrong ones.
_SCALARS = {
    "trials": ([1, 2, 5], [0, -1, True, 2.0]),
    "alpha": ([1.0, 1.3, 1e308], [0.5, float("nan"), float("inf"), 1]),
    "keep_history": ([True, False], [1, None]),
    "first_trial": ([0, 3], [-1, 1.0]),
    "transient_warning": ([10.0, None, 1.5], [0.5, float("nan")]),
}


@st.composite
def _case(draw):
    """A run's arguments: valid, or with one of them wrong (shape, order, dtype, value)."""
    plant = PLANTS[draw(st.sampled_from(sorted(PLANTS)))]
    p, r, m = plant.dims
    n = draw(st.integers(1, 9))
    wrong = draw(st.sampled_from([None, None, None, "gain", "reference", "x0", "u0", *_SCALARS]))

    def signal(name, shape):
        kinds = ["c", "f"] if wrong != name else ["nan", "inf", "int", "transposed", "short", "3-D"]
        kind = draw(st.sampled_from(kinds))
        if kind == "transposed":
            shape = shape[::-1]
        elif kind == "short":
            shape = shape[:-1] + (max(shape[-1] - 1, 0),)
        elif kind == "3-D":
            shape = shape + (1,)
        return _array(shape, kind, draw(st.integers(0, 2**16)))

    scale = draw(st.sampled_from([0.0, 0.3, 1.0, 2.0, 40.0]))
    gain_shape = draw(st.sampled_from([(r, m), (n, r, m)] if wrong != "gain" else [(n + 1, r, m), (m + 1, r), (r, m, 1, 1)]))
    gain = scale * np.ones(gain_shape)
    if gain.ndim == 3:
        gain = gain * (1.0 + 0.1 * np.arange(gain.shape[0]))[:, None, None]
    reference = signal("reference", (m, n + 1))
    x0 = signal("x0", (p,)) if draw(st.booleans()) or wrong == "x0" else np.zeros(p)
    u0 = signal("u0", (r, n)) if draw(st.booleans()) or wrong == "u0" else None
    kwargs = {name: draw(st.sampled_from(values[1] if wrong == name else values[0])) for name, values in _SCALARS.items()}
    return plant, gain, reference, x0, u0, kwargs


@settings(max_examples=600, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck))
@given(_case())
def test_one_call_and_checks_one_by_one_agree(case):
    plant, gain, reference, x0, u0, kwargs = case
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            event("one call" if _one_call(plant, ilc.LearningLaw(gain), reference, x0, u0=u0, **kwargs) else "checks in Python")
        except ilc.IlcError:
            event("refused after the one call" if isinstance(kwargs["transient_warning"], float) else "refused by the law")
    _assert_same(*_both(plant, gain, reference, x0, u0, **kwargs))


@pytest.mark.parametrize("given", [np.asarray, lambda a: np.asarray(a).tolist()], ids=["one call", "checks in Python"])
def test_its_warnings_point_at_the_caller(given):
    y_d, x0 = LINK.reference(horizon=30)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ilc.LearningRun(LINK, ilc.LearningLaw([[12.0, 12.0]]), given(y_d), given(x0), trials=3)
    assert [w.category for w in caught] == [ilc.theory.ConditionWarning, ilc.theory.TransientWarning]
    assert all(w.filename == __file__ for w in caught), [w.filename for w in caught]


@pytest.mark.parametrize("cls", [ilc.LearningRun, ilc.LearningLaw])
def test_the_constructor_takes_the_fields(cls):
    """The own __init__ of LearningRun and LearningLaw (one update of the fields) takes
    the dataclass's fields, in their order, with their defaults."""
    params = list(inspect.signature(cls).parameters.values())
    fields = dataclasses.fields(cls)
    assert [p.name for p in params] == [f.name for f in fields]
    for p, f in zip(params, fields):
        assert p.default == (inspect.Parameter.empty if f.default is dataclasses.MISSING else f.default), f.name
        assert p.kind is inspect.Parameter.POSITIONAL_OR_KEYWORD
    law = ilc.LearningLaw([[2.0, 2.0]])
    assert dataclasses.replace(law, relative_degree=1).relative_degree == 1
    run = ilc.LearningRun(LINK, law, *LINK.reference(horizon=5))
    again = dataclasses.replace(run, trials=7)
    assert again.trials == 7 and again.law is run.law and repr(again) == repr(run).replace("trials=50", "trials=7")
