"""Property tests over the public Python API: whatever goes in, what comes out is a
normal result or an ``ilc.IlcError`` (never a Rust panic, a bare numpy/Python error or a
crash).

Arguments are drawn near the valid ones (right shapes, small finite values, tiny
horizons and few trials, so that the Rust paths run) and far from them: wrong shapes
and ndim, 0-size arrays, float32/int/bool/complex/object/string dtypes, NaN/inf and
overflowing values, negative or zero sizes, integers beyond 64 bits, wrong types (None,
str, dict, ragged lists of lists). "Huge" sizes are kept cheap: they are either beyond
2**64 (refused before any work), broadcast views with a wrong shape (refused before
the copy) or views of 10**12+ elements (malloc fails at once). Counts that would be
valid but large (horizons, trials, realizations, samples, powers in 10**5..2**64) are
not drawn: the core allocates or loops for them (see the notes at the end).

Every example is deterministic (``derandomize=True``) and cheap; the whole file draws
more than 10,000 examples.
"""

from __future__ import annotations

import decimal
import fractions
import json
import math
import reprlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import ilc
from ilc import theory
from ilc.config import load_config


pytestmark = [
    pytest.mark.filterwarnings("ignore::ilc.theory.ConditionWarning"),  # rho >= 1 is a result, not an error
    # (so are a growing transient and an unreachable reference of drawn plants and gains)
    pytest.mark.filterwarnings("ignore::ilc.theory.TransientWarning"),
    pytest.mark.filterwarnings("ignore::ilc.theory.ReachabilityWarning"),
    pytest.mark.filterwarnings("ignore:No artists with labels:UserWarning"),  # plot(trials=[])
    pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning"),  # norms of given 1e300 disturbances
]


def fuzz(examples: int):
    return settings(max_examples=examples, deadline=None, derandomize=True, database=None,
                    suppress_health_check=list(HealthCheck))


# --------------------------------------------------------------------------- the check

_repr = reprlib.Repr()
_repr.maxstring = _repr.maxother = 80
_repr.maxlist = _repr.maxtuple = _repr.maxdict = 6
_repr.maxlevel = 3


def _short(v) -> str:
    if isinstance(v, np.ndarray):
        return f"array(shape={v.shape}, dtype={v.dtype}, {np.array2string(np.asarray(v.flat[:6]), threshold=6)})"
    if isinstance(v, int) and not isinstance(v, bool) and v.bit_length() > 64:
        return f"<int of {v.bit_length()} bits>"
    return _repr.repr(v)


def check(fn, *args, **kwargs):
    """``fn(*args, **kwargs)``: its result, or the ``ilc.IlcError`` it raised. Any other
    exception (a ``pyo3_runtime.PanicException`` derives from BaseException) fails the
    test with the call that raised it."""
    name = getattr(fn, "__qualname__", repr(fn))
    try:
        out = fn(*args, **kwargs)
        _event(f"{name}: result")
        return out
    except BaseException as exc:  # noqa: B036 - a Rust panic is a BaseException
        if isinstance(exc, ilc.IlcError):
            _event(f"{name}: {type(exc).__name__}")
            assert isinstance(exc, (ValueError, TypeError)), f"{type(exc).__name__} should also be a ValueError/TypeError"
            assert str(exc), f"{type(exc).__name__} without a message"
            return exc
        if isinstance(exc, KeyboardInterrupt):
            raise
        call = ", ".join([_short(a) for a in args] + [f"{k}={_short(v)}" for k, v in kwargs.items()])
        raise AssertionError(
            f"{name}({call}) raised {type(exc).__module__}.{type(exc).__qualname__}: {exc}, not an ilc.IlcError"
        ) from exc


def _event(what: str) -> None:
    """Counts outcomes for ``pytest --hypothesis-show-statistics`` (a no-op outside a test)."""
    try:
        event(what)
    except Exception:
        pass


def failed(out) -> bool:
    return isinstance(out, ilc.IlcError)


def accepted(out, args) -> bool:
    """Whether ``out`` is a result; with valid arguments (``args.valid``, see
    :func:`perturbed`) it must be one: a test of the refusals alone would pass if every
    call were refused."""
    if getattr(args, "valid", False):
        _event("valid arguments")
        assert not failed(out), f"valid arguments refused: {type(out).__name__}: {out}"
    return not failed(out)


def finite(*arrays) -> bool:
    return all(np.isfinite(a).all() for a in arrays)


# --------------------------------------------------------------------------- strategies

NAN, INF = float("nan"), float("inf")
HUGE_INTS = [2**64, 2**64 + 1, 10**30, 10**400, -(2**64), -(10**400)]

JUNK = st.sampled_from([
    None, "", "abc", "1.0", b"\x00", [], (), {}, {"a": 1}, {1, 2}, object(), 1j, complex(NAN, 1), True, False,
    np.bool_(True), np.float32(1.5), np.int8(-3), np.uint64(7), np.complex64(1), np.datetime64("2020-01-01"),
    fractions.Fraction(1, 3), decimal.Decimal("2.5"), NAN, INF, -INF, 0, -1, 10**400, -(10**400), 1e308, -0.0,
    [[1.0, 2.0], [3.0]], [[1.0], "a"], [None, 1.0], [[[]]], ["1", "2"], [1j, 2.0], [{}],
    np.array(3.0), np.array([]), np.array([[np.nan]]), np.array(["x"]), np.array([None]), np.zeros((0, 0, 0)),
    np.broadcast_to(np.float64(0.0), (3, 10**12)), np.broadcast_to(np.float64(0.0), (10**6, 10**6)),
    np.zeros(2, dtype=[("a", "f8")]), range(3), iter([1.0]), slice(1), Ellipsis,
])

SPECIAL_FLOATS = st.sampled_from([0.0, -0.0, 1.0, -1.0, 1e-300, -1e-300, 5e-324, 1e155, 1e300, -1e300, 1.7e308,
                                  NAN, INF, -INF])
VALUES = st.one_of(st.floats(-3.0, 3.0, allow_nan=False, width=64), SPECIAL_FLOATS)
ANY_FLOAT = st.one_of(st.floats(allow_nan=True, allow_infinity=True), SPECIAL_FLOATS)

DTYPES = [np.float32, np.float16, np.longdouble, np.int64, np.int8, np.uint8, np.uint64, np.bool_,
          np.complex128, object, "U3", "S2", "datetime64[s]", "timedelta64[s]"]


@st.composite
def any_array(draw, max_dims: int = 4):
    """An array of random shape (0-size included) and dtype."""
    shape = draw(hnp.array_shapes(min_dims=0, max_dims=max_dims, min_side=0, max_side=4))
    kind = draw(st.integers(0, len(DTYPES)))
    data = draw(hnp.arrays(np.float64, shape, elements=VALUES))
    if kind == len(DTYPES):
        return data
    dtype = DTYPES[kind]
    with np.errstate(all="ignore"):
        if dtype is object:
            out = np.empty(shape, dtype=object)
            flat = out.reshape(-1)
            for i in range(flat.size):
                flat[i] = draw(st.sampled_from([1.0, 2, None, "a", [1.0], NAN, 10**400]))
            return out
        if dtype in ("U3", "S2"):
            return np.full(shape, "1", dtype=dtype)
        if dtype in ("datetime64[s]", "timedelta64[s]"):
            return np.zeros(shape, dtype=dtype)
        return np.nan_to_num(data, nan=0.0, posinf=1e3, neginf=-1e3).astype(dtype) if np.dtype(dtype).kind in "biu" \
            else data.astype(dtype)


def wrong_shape(draw, shape):
    """A shape one step away from ``shape``: one side off by one, a side 0, one axis
    more or less, or transposed."""
    shape = list(shape)
    how = draw(st.integers(0, 4))
    if how == 0 and shape:
        i = draw(st.integers(0, len(shape) - 1))
        shape[i] = max(0, shape[i] + draw(st.sampled_from([-1, 1])))
    elif how == 1 and shape:
        shape[draw(st.integers(0, len(shape) - 1))] = 0
    elif how == 2:
        shape.insert(draw(st.integers(0, len(shape))), draw(st.integers(0, 2)))
    elif how == 3 and shape:
        shape.pop(draw(st.integers(0, len(shape) - 1)))
    else:
        shape = shape[::-1]
    return tuple(shape)


@st.composite
def array_like(draw, shape, values=VALUES):
    """Mostly an array of exactly ``shape``, sometimes anything else an array argument
    might be given. Shrinks towards the valid float64 array."""
    shape = tuple(shape)
    how = draw(st.integers(0, 11))
    if how <= 4:
        return draw(hnp.arrays(np.float64, shape, elements=st.floats(-2.0, 2.0, width=64)))
    if how == 5:
        return draw(hnp.arrays(np.float64, shape, elements=values))
    if how == 6:  # the right shape, another dtype, or as nested lists
        a = draw(hnp.arrays(np.float64, shape, elements=st.floats(-2.0, 2.0, width=64)))
        return _convert(a, draw(st.sampled_from(["list", np.float32, np.int64, np.bool_, np.complex128, object, "U4"])))
    if how == 7:
        return draw(hnp.arrays(np.float64, wrong_shape(draw, shape), elements=values))
    if how == 8:
        return draw(any_array())
    if how == 9:  # huge but free: a zero-stride view, with a wrong shape, or too large to allocate
        big = list(shape) or [1]
        big[draw(st.integers(0, len(big) - 1))] = draw(st.sampled_from([10**12, 10**13]))
        return np.broadcast_to(np.float64(0.0), tuple(big))
    if how == 10:  # a ragged list of lists
        return [list(range(i + 1)) for i in range(draw(st.integers(2, 3)))]
    return draw(JUNK)


def _convert(a, to):
    if to == "list":
        return a.tolist()
    with np.errstate(all="ignore"):
        return a.astype(to)


def reals(lo: float = 0.01, hi: float = 5.0, default: float | None = None):
    """A real parameter: mostly in lo..hi (or its default), sometimes anything."""
    valid = st.floats(lo, hi) if default is None else st.one_of(st.just(default), st.floats(lo, hi))
    return st.one_of(valid, valid, ANY_FLOAT, st.sampled_from(HUGE_INTS + [-1, 0, 1]), JUNK)


def counts(lo: int = -2, hi: int = 4):
    """A count (horizon, trials, ...): small, or beyond 64 bits, or not an integer."""
    return st.one_of(st.integers(lo, hi), st.integers(lo, hi), st.sampled_from(HUGE_INTS + [np.int64(2), np.uint8(1)]),
                     st.floats(0, 3), JUNK)


def seeds():
    return st.one_of(st.integers(0, 2**64 - 1), st.integers(-3, 3), st.sampled_from(HUGE_INTS + [np.uint64(2**64 - 1)]), JUNK)


def flags():
    return st.one_of(st.booleans(), st.booleans(), st.sampled_from([0, 1, None, "yes", np.bool_(True), 1.0]))


@st.composite
def link(draw):
    """A valid single-link plant with perturbed constants."""
    scale = draw(st.sampled_from([1.0, 1.0, 0.5, 2.0, 20.0]))
    return ilc.SingleLink(n=10.0 * scale, Jm=0.012 * scale, dt=draw(st.sampled_from([0.05, 0.01, 0.2])))


@st.composite
def ltv(draw, p=None, r=None, m=None, steps=None, runnable=False):
    """A valid linear plant with small dimensions, constant or as sequences;
    ``runnable``: one a run takes (B and C of positive entries, so C(k+1) B(k) moves
    every output: relative degree 1)."""
    p = p or draw(st.integers(1, 3))
    r = r or draw(st.integers(1, 2))
    m = m or draw(st.integers(1, 2))
    def seq(shape, extra, positive=False):
        s = steps if steps is not None else draw(st.sampled_from([None, 3, 5, 8]))
        full = shape if s is None else (s + extra, *shape)
        return draw(hnp.arrays(np.float64, full, elements=st.floats(0.5, 1.5) if positive else st.floats(-1.5, 1.5, width=64)))
    return ilc.LinearTimeVarying(seq((p, p), 0), seq((p, r), 0, runnable), seq((m, p), 1, runnable))


PLANTS = st.one_of(link(), ltv(), st.just(ilc.TwoLinkArm()), st.just(ilc.SingleLink()))
#: Plants a run takes (PLANTS also draws linear ones that no input moves).
RUNNABLE = st.one_of(link(), ltv(runnable=True), st.just(ilc.TwoLinkArm()), st.just(ilc.SingleLink()))


@st.composite
def setup(draw, plants=PLANTS, max_n: int = 4):
    """A valid plant, law, horizon, reference and x0: the base that other draws perturb."""
    plant = draw(plants)
    p, r, m = plant.dims
    limit = plant.max_horizon if isinstance(plant, ilc.LinearTimeVarying) and plant.max_horizon else max_n
    n = draw(st.integers(1, max(1, min(max_n, limit))))
    if draw(st.booleans()):
        gain = draw(hnp.arrays(np.float64, (r, m), elements=st.floats(-2.0, 2.0, width=64)))
    else:
        gain = draw(hnp.arrays(np.float64, (n, r, m), elements=st.floats(-2.0, 2.0, width=64)))
    law = ilc.LearningLaw(gain)
    reference = draw(hnp.arrays(np.float64, (m, n + 1), elements=st.floats(-1.0, 1.0, width=64)))
    x0 = draw(hnp.arrays(np.float64, (p,), elements=st.floats(-1.0, 1.0, width=64)))
    return plant, law, n, reference, x0


class Drawn(dict):
    """Arguments drawn by :func:`perturbed`. ``valid``: none was replaced by a draw
    from the bad ones, so the call must be accepted (:func:`accepted`)."""

    valid = False


@st.composite
def perturbed(draw, valid: dict, bad: dict):
    """The ``valid`` arguments with none, one, or several of them replaced by a draw
    from ``bad``: a third of the examples run the valid call (the deep paths), the
    others probe one argument at a time or several at once."""
    out = Drawn(valid)
    mode = draw(st.integers(0, 2))
    names = sorted(bad)
    if mode == 1:
        chosen = [draw(st.sampled_from(names))]
    elif mode == 2:
        chosen = [name for name in names if draw(st.booleans())]
    else:
        chosen = []
    for name in chosen:
        out[name] = draw(bad[name])
    out.valid = not chosen
    return out


@st.composite
def valid_disturbances(draw, p, m, n):
    """A disturbance a run of these sizes takes: none, bounds, or given arrays of the
    right shapes (per trial too, for up to 4 trials)."""
    how = draw(st.integers(0, 2))
    if how == 0:
        return ilc.Disturbance()
    if how == 1:
        return ilc.Disturbance(b_w=draw(st.sampled_from([0.0, 1e-3, 1.0])), b_v=draw(st.sampled_from([0.0, 1e-4])),
                               b_x0=draw(st.sampled_from([0.0, 1e-3])), seed=draw(st.integers(0, 2**64 - 1)))
    small = st.floats(-1e-3, 1e-3)
    w = draw(st.one_of(st.none(), hnp.arrays(np.float64, (p, n), elements=small)))
    v = draw(st.one_of(st.none(), hnp.arrays(np.float64, (m, n + 1), elements=small)))
    return ilc.Disturbance(w=w, v=v, x0_error=draw(st.one_of(st.none(), hnp.arrays(np.float64, (p,), elements=small))))


@st.composite
def disturbances(draw, p, m, n):
    how = draw(st.integers(0, 3))
    if how == 0:
        return ilc.Disturbance()
    if how == 1:
        return ilc.Disturbance(b_w=draw(st.sampled_from([0.0, 1e-3, 1.0])), b_v=draw(st.sampled_from([0.0, 1e-4])),
                               b_x0=draw(st.sampled_from([0.0, 1e-3])), seed=draw(st.integers(0, 2**64 - 1)))
    if how == 2:
        out = check(ilc.Disturbance, w=draw(st.one_of(st.none(), array_like((p, n)), array_like((2, p, n)))),
                    v=draw(st.one_of(st.none(), array_like((m, n + 1)))),
                    x0_error=draw(st.one_of(st.none(), array_like((p,)), array_like((3, p)))))
        return ilc.Disturbance() if failed(out) else out
    return draw(JUNK)


# --------------------------------------------------------------------------- plants

LINK_FIELDS = {"n": (1.0, 50.0), "Jm": (0.001, 1.0), "Jl": (0.0, 2.0), "Bm": (0.0, 2.0), "Bl": (0.0, 5.0),
               "M": (0.0, 5.0), "g": (0.0, 20.0), "l": (0.0, 1.0), "dt": (0.001, 0.2)}
ARM_FIELDS = ("m1", "m2", "l1", "lc1", "lc2", "inertia1", "inertia2", "damping1", "damping2", "g", "dt")


@fuzz(700)
@given(kwargs=st.fixed_dictionaries({k: st.floats(lo, hi) for k, (lo, hi) in LINK_FIELDS.items()}).flatmap(
           lambda valid: perturbed(valid, {k: reals(lo, hi) for k, (lo, hi) in LINK_FIELDS.items()})),
       horizon=st.one_of(st.integers(1, 6), counts(-1, 6)), final_angle=reals(-4.0, 4.0, default=math.pi / 2))
def test_single_link(kwargs, horizon, final_angle):
    plant = check(ilc.SingleLink, **kwargs)
    if not accepted(plant, kwargs):
        return
    assert plant.dims == (2, 1, 2) and plant.inertia > 0
    if kwargs.valid:
        y, x0 = check(plant.reference, 3, 1.0)
        assert y.shape == (2, 4) and finite(y, x0)
    out = check(plant.reference, horizon, final_angle)
    if not failed(out):
        y, x0 = out
        assert y.shape == (2, horizon + 1) and x0.shape == (2,)
        assert np.isfinite(y).all() and np.isfinite(x0).all()
    check(plant.reference, horizon=horizon)
    check(plant.reference, final_angle=final_angle)


@fuzz(400)
@given(kwargs=st.fixed_dictionaries({name: st.floats(0.001, 2.0) for name in ARM_FIELDS}).flatmap(
           lambda valid: perturbed(valid, {name: reals(0.001, 2.0) for name in ARM_FIELDS})), k=counts(), x=array_like((4,)))
def test_two_link_arm(kwargs, k, x):
    plant = check(ilc.TwoLinkArm, **kwargs)
    if not accepted(plant, kwargs):
        return
    assert plant.dims == (4, 2, 4)
    if kwargs.valid:
        b = check(plant.input_matrix, 0, np.zeros(4))
        assert not failed(b) and b.shape == (4, 2) and finite(b)
    b = check(plant.input_matrix, k, x)
    assert failed(b) or (b.shape == (4, 2))
    a = check(plant.output_matrix, k)
    assert failed(a) or a.shape == (4, 4)


@st.composite
def ltv_args(draw):
    p, r, m = draw(st.integers(1, 3)), draw(st.integers(1, 2)), draw(st.integers(1, 2))
    def one(shape, extra):
        steps = draw(st.sampled_from([None, None, 0, 1, 3]))
        return draw(array_like(shape if steps is None else (steps + extra, *shape)))
    return one((p, p), 0), one((p, r), 0), one((m, p), 1)


@fuzz(900)
@given(abc=ltv_args(), k=st.one_of(st.integers(0, 6), counts(), st.integers(0, 2**64 + 2)), x=st.integers(0, 3),
       j=counts())
def test_linear_time_varying(abc, k, x, j):
    plant = check(ilc.LinearTimeVarying, *abc)
    if failed(plant):
        return
    p, r, m = plant.dims
    assert plant.max_horizon is None or plant.max_horizon >= 0
    b = check(plant.input_matrix, k, np.zeros(p) if x else np.zeros(p + 1))
    assert failed(b) or b.shape == (p, r)
    a = check(plant.output_matrix, k)
    assert failed(a) or a.shape == (m, p)
    check(plant.output_label, j)
    check(plant.input_label, j)


@fuzz(750)
@given(base=setup(max_n=5), data=st.data())
def test_rollout(base, data):
    plant, _, n, _, x0 = base
    p, r, m = plant.dims
    args = data.draw(perturbed(
        dict(x0=x0, u=data.draw(hnp.arrays(np.float64, (r, n), elements=st.floats(-2, 2))), w=None, v=None),
        dict(x0=array_like((p,)), u=array_like((r, n)), w=array_like((p, n)), v=array_like((m, n + 1)))))
    out = check(plant.rollout, **args)
    if accepted(out, args):
        x, y = out
        steps = np.shape(args["u"])[1]  # u gives the horizon
        assert x.shape == (p, steps + 1) and y.shape == (m, steps + 1)
        assert np.isfinite(x).all() and np.isfinite(y).all()


# --------------------------------------------------------------------------- law (3)


@fuzz(800)
@given(r=st.integers(1, 2), m=st.integers(1, 3), n=st.integers(0, 4), tv=st.booleans(), data=st.data())
def test_learning_law(r, m, n, tv, data):
    valid = Drawn()
    valid.valid = n >= 1 and data.draw(st.booleans())  # a gain, u and e of the right shapes, finite
    shape = (n, r, m) if tv else (r, m)
    gain = data.draw(hnp.arrays(np.float64, shape, elements=st.floats(-2, 2)) if valid.valid else array_like(shape))
    law = check(ilc.LearningLaw, gain)
    if not accepted(law, valid):
        return
    rr, mm = law.shape
    check(law.gain_at, data.draw(counts(-1, 5)))
    check(law.checked_gain, data.draw(counts(-1, 5)))
    if valid.valid:
        u = data.draw(hnp.arrays(np.float64, (rr, n), elements=st.floats(-2, 2)))
        e = data.draw(hnp.arrays(np.float64, (mm, n + 1), elements=st.floats(-2, 2)))
    else:
        u = data.draw(array_like((rr, n)))
        e = data.draw(array_like((mm, n + 1)))
    out = check(law.update, u, e)
    if accepted(out, valid):
        assert out.shape == np.shape(u) and np.isfinite(out).all()


@fuzz(700)
@given(base=setup(), data=st.data())
def test_trial_by_trial(base, data):
    plant, law, n, reference, _ = base
    p, r, m = plant.dims
    args = data.draw(perturbed(
        dict(law=law, reference=reference, u0=None),
        dict(law=st.one_of(JUNK, st.just(ilc.LearningLaw(np.ones((r, m + 1))))), reference=array_like((m, n + 1)),
             u0=array_like((r, n)))))
    learner = check(ilc.TrialByTrial, **args)
    if not accepted(learner, args):
        return
    shape = learner.reference.shape
    for i in range(data.draw(st.integers(0, 3))):
        before = learner.input
        measured = Drawn()
        measured.valid = data.draw(st.booleans())
        y = data.draw(hnp.arrays(np.float64, shape, elements=st.floats(-2, 2)) if measured.valid else array_like(shape))
        out = check(learner.record, y)
        accepted(out, measured)
        if failed(out):  # a refused measurement changes nothing
            assert learner.trial == i and np.array_equal(learner.input, before)
            break
        assert learner.trial == i + 1 and np.isfinite(out).all()
    assert learner.max_abs_error.shape == (learner.trial, shape[0])


# --------------------------------------------------------------------------- disturbances


@fuzz(600)
@given(args=perturbed(
    dict(b_w=0.0, b_v=0.0, b_x0=0.0, seed=0, w=None, v=None, x0_error=None),
    dict(b_w=reals(0.0, 1.0), b_v=reals(0.0, 1.0), b_x0=reals(0.0, 1.0), seed=seeds(),
         w=st.one_of(array_like((2, 3)), array_like((2, 2, 3))), v=array_like((2, 4)),
         x0_error=st.one_of(array_like((2,)), array_like((2, 2)))),
), trials=st.integers(1, 3))
def test_disturbance(args, trials):
    d = check(ilc.Disturbance, **args)
    if not accepted(d, args):
        return
    check(theory.disturbance_bounds, d)
    link_ = ilc.SingleLink()
    reference, x0 = link_.reference(3)
    run = check(ilc.LearningRun, link_, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, trials=trials, disturbance=d)
    if accepted(run, args):
        res = check(run.run)
        if accepted(res, args):
            assert finite(res.max_abs_error, res.next_input)


# --------------------------------------------------------------------------- runs


@fuzz(800)
@given(base=setup(plants=RUNNABLE), data=st.data())
def test_learning_run(base, data):
    plant, law, n, reference, x0 = base
    p, r, m = plant.dims
    draw = data.draw
    args = draw(perturbed(
        dict(plant=plant, law=law, reference=reference, x0=x0, trials=draw(st.integers(1, 4)), u0=None,
             disturbance=draw(valid_disturbances(p, m, n)),
             keep_history=draw(st.booleans()), alpha=draw(st.sampled_from([1.0, 1.5]))),
        dict(plant=st.one_of(JUNK, PLANTS), law=st.one_of(JUNK, st.just(ilc.LearningLaw(np.ones((r, m + 1))))),
             reference=array_like((m, n + 1)), x0=array_like((p,)), trials=counts(-1, 4), u0=array_like((r, n)),
             disturbance=disturbances(p, m, n), keep_history=flags(), alpha=reals(1.0, 3.0))))
    run = check(ilc.LearningRun, **args)
    if not accepted(run, args):
        return
    res = check(run.run)
    if not accepted(res, args):
        return
    T, nn = run.trials, run.horizon
    assert res.max_abs_error.shape == (T, m) and res.next_input.shape == (r, nn) and res.horizon == nn
    assert np.isfinite(res.max_abs_error).all() and np.isfinite(res.next_input).all()
    check(res.error_alpha_norm, draw(reals(1.0, 3.0)))


@fuzz(550)
@given(base=setup(plants=st.one_of(link(), ltv(runnable=True)), max_n=3), data=st.data())
def test_batch_run(base, data):
    plant, law, n, reference, x0 = base
    p, r, m = plant.dims
    draw = data.draw
    b = draw(st.integers(1, 4))
    args = draw(perturbed(
        dict(plant=draw(st.sampled_from([plant, [plant] * b])), law=law, reference=reference, x0=x0, realizations=b,
             trials=draw(st.integers(1, 3)), u0=None,
             disturbance=draw(st.sampled_from([ilc.Disturbance(), ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=3)])),
             per_realization=draw(st.booleans()), first_realization=draw(st.sampled_from([0, 5, 2**64 - 8])),
             first_trial=draw(st.sampled_from([0, 3]))),
        dict(plant=st.one_of(JUNK, st.just([]), st.just([plant, "x"]), st.just([plant] * (b + 1)), PLANTS),
             law=JUNK, reference=array_like((m, n + 1)), x0=array_like((p,)), realizations=counts(-1, 4),
             trials=counts(-1, 3), u0=st.one_of(array_like((r, n)), array_like((b, r, n))).filter(_not_ragged),
             disturbance=disturbances(p, m, n), per_realization=flags(), first_realization=seeds(),
             first_trial=seeds())))
    run = check(ilc.BatchRun, **args)
    if not accepted(run, args):
        return
    res = check(run.run)
    if not accepted(res, args):
        return
    assert res.batch_max_abs_error.shape == (run.trials, m) and res.realizations == run.realizations
    assert np.isfinite(res.batch_max_abs_error).all()
    if res.max_abs_error is not None:
        q = check(res.quantiles, draw(st.one_of(st.floats(0, 1), st.lists(st.floats(0, 1), min_size=1, max_size=3))))
        assert failed(q) or q.shape[1:] == (run.trials, m)
    start = draw(st.integers(0, run.realizations - 1))  # (chunks outside the batch: see test_known_batch_bugs)
    part = check(run.chunk, start, draw(st.integers(1, run.realizations - start)))
    if not failed(part):
        check(part.run)


def _not_ragged(value) -> bool:
    """(BatchRun reads np.ndim(u0) before validating it: see test_known_batch_bugs.)"""
    try:
        np.ndim(value)
        return True
    except Exception:
        return False


# --------------------------------------------------------------------------- norms, condition (4)


@fuzz(900)
@given(signal=st.one_of(array_like((3,)), array_like((2, 4)), any_array()), alpha=reals(1.0, 3.0))
def test_norms(signal, alpha):
    a = check(ilc.alpha_norm, signal, alpha)
    assert failed(a) or (isinstance(a, float) and a >= 0 and not math.isnan(a))
    s = check(ilc.sup_norm, signal)
    assert failed(s) or (isinstance(s, float) and s >= 0 and not math.isnan(s))


@fuzz(650)
@given(base=setup(), data=st.data())
def test_condition_rho(base, data):
    plant, law, n, reference, x0 = base
    p, r, m = plant.dims
    states = data.draw(hnp.arrays(np.float64, (p, n + 1), elements=st.floats(-2, 2)))
    args = data.draw(perturbed(dict(plant=plant, law=law, states=states),
                               dict(plant=JUNK, law=st.one_of(JUNK, st.just(ilc.LearningLaw(np.ones((r, m + 1))))),
                                    states=array_like((p, n + 1)))))
    rep = check(ilc.condition_rho, **args)
    if accepted(rep, args):
        assert rep.rho >= 0 and rep.min_singular_value >= 0 and 0 <= rep.worst_step < np.shape(args["states"])[1]
        assert isinstance(rep.describe(), str) and isinstance(rep.holds, bool)


# --------------------------------------------------------------------------- theory


@fuzz(700)
@given(base=setup(), data=st.data())
def test_theory_inversion_and_gain(base, data):
    plant, law, n, reference, x0 = base
    p, r, m = plant.dims
    draw = data.draw
    states = draw(hnp.arrays(np.float64, (p, n + 1), elements=st.floats(-1, 1)))
    args = draw(perturbed(
        dict(plant=plant, law=law, reference=reference, x0=x0, states=states, gamma=draw(st.floats(0.1, 1.5)),
             horizon=n, lower=-np.ones(p), upper=np.ones(p), samples=draw(st.integers(1, 8)), seed=0, tol=1e-9),
        dict(plant=JUNK, law=JUNK, reference=array_like((m, n + 1)), x0=array_like((p,)), states=array_like((p, n + 1)),
             gamma=reals(0.1, 1.5), horizon=counts(-1, 4), lower=array_like((p,)), upper=array_like((p,)),
             samples=counts(-1, 8), seed=seeds(), tol=reals(0.0, 1.0))))
    inv = check(theory.invert_reference, args["plant"], args["reference"], args["x0"])
    if not failed(inv):
        steps = np.shape(args["reference"])[1] - 1
        assert inv.u.shape == (r, steps) and inv.x.shape == (p, steps + 1)
        check(inv.reachable, args["tol"])
    check(theory.law_rest_point, args["plant"], args["law"], args["reference"], args["x0"])
    g = check(theory.inverse_gain, args["plant"], args["states"], args["gamma"])
    if not failed(g):
        assert g.learning_gain.shape == (np.shape(args["states"])[1] - 1, r, m)
    rc = check(theory.condition_over_region, args["plant"], args["law"], args["horizon"], args["lower"], args["upper"],
               samples=args["samples"], seed=args["seed"])
    assert failed(rc) or rc.worst_state.shape == (p,)


@fuzz(600)
@given(base=setup(), data=st.data())
def test_theory_constants_and_lifted(base, data):
    plant, law, n, reference, x0 = base
    p, r, m = plant.dims
    draw = data.draw
    states = draw(hnp.arrays(np.float64, (p, n + 1), elements=st.floats(-1, 1)))
    inputs = draw(hnp.arrays(np.float64, (r, n), elements=st.floats(-1, 1)))
    args = draw(perturbed(
        dict(plant=plant, law=law, disturbance=None, region=None, samples=16, seed=0, alpha=None, states=states,
             inputs=inputs, max_power=draw(st.integers(1, 6)), iterations=draw(st.integers(1, 6)),
             initial_input_error=None),
        dict(plant=JUNK, law=JUNK, disturbance=disturbances(p, m, n),
             region=st.one_of(st.tuples(array_like((p,)), array_like((p,))), JUNK), samples=counts(-1, 8), seed=seeds(),
             alpha=reals(1.0, 5.0), states=array_like((p, n + 1)), inputs=array_like((r, n)),
             max_power=counts(-1, 6), iterations=counts(-1, 6), initial_input_error=array_like((r, n)))))
    out = check(theory.proof_constants, args["plant"], args["law"], reference, x0, args["disturbance"], args["region"],
                samples=args["samples"], seed=args["seed"])
    if not failed(out):
        constants, inv, _ = out
        check(constants.bounds, args["alpha"])
    check(theory.lifted_analysis, args["plant"], args["law"], args["states"], args["inputs"],
          max_power=args["max_power"], iterations=args["iterations"],
          initial_input_error=args["initial_input_error"], seed=args["seed"])


@fuzz(500)
@given(base=setup(max_n=3), data=st.data())
def test_theory_analyze_and_measured(base, data):
    plant, law, n, reference, x0 = base
    p, r, m = plant.dims
    draw = data.draw
    args = draw(perturbed(
        dict(reference=reference, disturbance=None, alpha=None, lifted_power=draw(st.integers(0, 4))),
        dict(reference=array_like((m, n + 1)), disturbance=disturbances(p, m, n), alpha=reals(1.0, 5.0),
             lifted_power=counts(-1, 4))))
    report = check(theory.analyze, plant, law, args["reference"], x0, args["disturbance"], alpha=args["alpha"],
                   lifted_power=args["lifted_power"])
    if failed(report):
        return
    assert all(isinstance(line, str) for line in report.lines())
    run = check(ilc.LearningRun, plant, law, reference, x0, trials=2, keep_history=draw(st.booleans()))
    res = run if failed(run) else check(run.run)
    if failed(res):
        return
    assert all(isinstance(line, str) for line in report.lines())
    other = check(theory.invert_reference, plant, reference[:, :2], x0)  # another horizon
    more = draw(perturbed(dict(result=res, inversion=report.inversion, alpha=1.0),
                          dict(result=JUNK, inversion=st.one_of(JUNK, st.just(other)), alpha=reals(1.0, 3.0))))
    measured = check(theory.measured_alpha_norms, **more)
    if not failed(measured) and report.bounds is not None:
        assert all(isinstance(line, str) for line in report.lines(measured))


@fuzz(500)
@given(values=st.lists(st.one_of(st.floats(0.0, 2.0), reals(0.0, 2.0)), min_size=10, max_size=10),
       n=st.one_of(st.integers(1, 60), counts(-1, 60)), exact=flags(), alpha=st.one_of(st.none(), reals(1.0, 5.0)))
def test_proof_constants_bounds(values, n, exact, alpha):
    c = theory.ProofConstants(*values, n=n, exact=exact)
    b = check(c.bounds, alpha)
    assert failed(b) or b.rho_hat < 1


# --------------------------------------------------------------------------- configuration

#: For each table, its keys with valid TOML values for the default single link.
KEYS = {
    "reference": {"horizon": ["3", "60", "2"], "final_angle_deg": ["45.0", "90"],
                  "values": ["[[0.0, 0.1, 0.2], [0.0, 0.0, 0.0]]"], "x0": ["[0.0, 0.0]"]},
    "law": {"learning_gain": ["[[2.0, 2.0]]", "[[[2.0, 2.0]], [[1.0, 1.0]]]"]},
    "disturbance": {"b_w": ["1e-3", "0.0"], "b_v": ["1e-4"], "b_x0": ["1e-3"], "seed": ["7", "18446744073709551615"],
                    "w": ["[[0.0, 0.0], [0.0, 0.001]]"], "v": ["[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]"],
                    "x0_error": ["[0.0, 0.001]"]},
    "run": {"trials": ["3", "1"], "alpha": ["1.0", "1.5"], "keep_history": ["true", "false"]},
    "theory": {"alpha": ["2.5"], "region_lower": ["[-1.0, -1.0]"], "region_upper": ["[1.0, 1.0]"],
               "lifted_power": ["3", "0"]},
}
#: The [plant] keys of each model, with valid values.
PLANT_KEYS = {
    "single_link": {"n": ["10.0", "20"], "Jm": ["0.015"], "dt": ["0.05", "0.01"], "g": ["9.81"]},
    "two_link_arm": {"m1": ["1.0"], "g": ["9.81"], "dt": ["0.01"]},
    "linear_time_varying": {"A": ["[[1.0, 0.1], [0.0, 0.9]]", "[[[1.0]], [[0.5]]]"], "B": ["[[0.0], [0.1]]"],
                            "C": ["[[1.0, 0.0], [0.0, 1.0]]", "[[1.0, 1.0]]"]},
}
#: Values of any key: wrong types, out of range, non-finite, ragged, nested.
TOML_VALUES = st.one_of(
    st.integers(-2, 4).map(str),
    st.sampled_from(["0.05", "2.0", "-1.5", "0", "1e400", "nan", "inf", "-inf", "true", "false", '"abc"', '""',
                     '"single_link"', '"two_link_arm"', "1979-05-27", "1979-05-27T07:32:00Z", "12:30:00",
                     "18446744073709551616", "-18446744073709551616", "[]", "[1, 2]", "[[2.0, 2.0]]",
                     '["a"]', "[[1.0], [2.0, 3.0]]", "[[[2.0, 2.0]]]", "{a = 1}", "[0.0, nan]", "[[0.0, 0.0, 0.0]]",
                     '[[1.0, "x"]]', "[[0.0, 0.1, 0.2], [0.0, 0.0, 0.0]]", "[{a = 1}]"]),
)


@st.composite
def toml_text(draw):
    """A TOML experiment: mostly valid keys with valid values, some values of the wrong
    kind, sometimes an unknown key or table, a table given as a value, or no TOML."""
    if draw(st.integers(0, 9)) == 7:  # not TOML at all (7: rare events away from the shrink target 0)
        return draw(st.one_of(st.text(max_size=40), st.sampled_from([
            "x = [1,", "[plant", "a = " + "[" * 2000, "a = " + "{b = " * 600 + "1" + "}" * 600, "= 1",
            "[run]\n[run]", "\x00", "a = {b = 1", "[[plant]]\nn = 1.0\n", "[run.trials]\n"])))

    def value(valid):
        return draw(st.sampled_from(valid)) if draw(st.integers(0, 3)) else draw(TOML_VALUES)

    lines = []
    for table in draw(st.lists(st.sampled_from(["plant", *KEYS]), max_size=4, unique=True)):
        if draw(st.integers(0, 19)) == 7:  # a table given as a value
            lines.append(f"{table} = {draw(TOML_VALUES)}")
            continue
        lines.append(f"[{table}]")
        if table == "plant":
            model = draw(st.sampled_from(sorted(PLANT_KEYS)))
            keys = PLANT_KEYS[model]
            lines.append(f"model = {value([repr(model).replace(chr(39), chr(34))])}")
            chosen = sorted(keys) if model == "linear_time_varying" and draw(st.integers(0, 3)) else \
                draw(st.lists(st.sampled_from(sorted(keys)), max_size=3, unique=True))
        else:
            keys = KEYS[table]
            chosen = draw(st.lists(st.sampled_from(sorted(keys)), max_size=4, unique=True))
        for key in chosen:
            lines.append(f"{key} = {value(keys[key])}")
        if draw(st.integers(0, 14)) == 7:
            lines.append(f"bogus = {draw(TOML_VALUES)}")
    if draw(st.integers(0, 19)) == 7:
        lines.append(f"[bogus]\nx = {draw(TOML_VALUES)}")
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def toml_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("toml")


@fuzz(1000)
@given(text=toml_text(), encoding=st.sampled_from(["utf-8", "utf-8", "utf-8", "utf-8", "utf-16", "latin-1"]))
def test_load_config(toml_dir, text, encoding):
    path = toml_dir / "experiment.toml"
    path.write_bytes(text.encode(encoding, errors="replace"))
    config = check(load_config, path)
    if failed(config):
        assert isinstance(config, ilc.ConfigError)
        return
    out = check(config.reference_and_x0)
    run = check(config.learning_run)
    if failed(out) or failed(run):
        return
    if run.trials * run.horizon <= 5000:
        check(run.run)


@fuzz(600)
@given(data=st.one_of(st.dictionaries(st.sampled_from(["plant", *KEYS, "bogus", 1]), st.one_of(
    st.dictionaries(st.sampled_from(["model", "n", "horizon", "trials", "learning_gain", "b_w", "bogus", 3]),
                    st.one_of(JUNK, st.integers(-2, 3), st.just("single_link"))),
    JUNK), max_size=3), JUNK),
    path=st.one_of(JUNK, st.sampled_from(["", ".", "/nonexistent/x.toml", "a\x00b.toml", "/"])),
    exp=perturbed(dict(trials=2, disturbance=True, seed=0, keep_history=True),
                  dict(trials=counts(-1, 3), disturbance=flags(), seed=seeds(), keep_history=flags())))
def test_config_objects(data, path, exp):
    config = check(ilc.config_from_dict, data)
    if not failed(config):
        check(config.reference_and_x0)
    check(load_config, path)
    experiment = check(ilc.paper_experiment, **exp)
    if not failed(experiment):
        run = check(experiment.learning_run)
        if not failed(run):
            check(run.run)


@st.composite
def built(draw, cls, **strategies):
    """``cls(**drawn)``, or, when the class refuses the arguments, its IlcError (which
    is then junk for the next constructor)."""
    return check(cls, **{name: draw(s) for name, s in strategies.items()})


@fuzz(500)
@given(args=perturbed(
    dict(plant=ilc.SingleLink(), reference=ilc.ReferenceConfig(horizon=3), law=ilc.LearningLaw([[2.0, 2.0]]),
         run=ilc.RunConfig(trials=2), theory=ilc.TheoryConfig(lifted_power=2)),
    dict(plant=st.one_of(PLANTS, JUNK), law=JUNK,
         reference=built(ilc.ReferenceConfig, horizon=counts(-1, 4), final_angle_deg=reals(0.0, 90.0, default=90.0),
                             values=st.one_of(st.none(), array_like((2, 4))), x0=st.one_of(st.none(), array_like((2,)))),
         run=built(ilc.RunConfig, trials=counts(-1, 3), alpha=reals(1.0, 2.0, default=1.0), keep_history=flags()),
         theory=built(ilc.TheoryConfig, alpha=st.one_of(st.none(), reals(1.0, 5.0)),
                          region_lower=st.one_of(st.none(), array_like((2,))),
                          region_upper=st.one_of(st.none(), array_like((2,))), lifted_power=counts(-1, 3)))))
def test_experiment_config(args):
    config = check(ilc.ExperimentConfig, **args)
    if failed(config):
        return
    check(config.reference_and_x0)
    lr = check(config.learning_run)
    if not failed(lr):
        check(lr.run)
    out = check(config.reference_and_x0)
    if not failed(out):
        region = check(lambda: config.theory.region)
        if not failed(region):
            check(theory.analyze, config.plant, config.law, *out, region=region, alpha=config.theory.alpha,
                  lifted_power=config.theory.lifted_power)


# --------------------------------------------------------------------------- plots


@fuzz(40)
@given(trials=st.one_of(JUNK, st.integers(-4, 4), st.lists(st.integers(-4, 4), max_size=2), st.sampled_from(HUGE_INTS),
                        st.lists(st.one_of(st.integers(-1, 1), st.floats(0, 1), st.text(max_size=1)), max_size=2)))
def test_plot_trials(trials):
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plant = ilc.SingleLink()
    reference, x0 = plant.reference(2)
    res = ilc.LearningRun(plant, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, trials=2).run()
    fig = check(res.plot, trials=trials)
    if not failed(fig):
        plt.close(fig)


# --------------------------------------------------------------------------- the executor path


@fuzz(60)
@given(chunk_size=st.one_of(st.none(), st.integers(-1, 4), st.sampled_from([*HUGE_INTS, 1.5, "2", None, np.int64(2)])),
       b=st.integers(1, 5))
def test_batch_executor_chunk_size(chunk_size, b):
    plant = ilc.SingleLink()
    reference, x0 = plant.reference(3)
    run = ilc.BatchRun(plant, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, realizations=b, trials=2,
                       disturbance=ilc.Disturbance(b_w=1e-3, seed=5))
    with ThreadPoolExecutor(2) as pool:
        out = check(run.run, executor=pool, chunk_size=chunk_size)
    if not failed(out):
        np.testing.assert_array_equal(out.max_abs_error, run.run().max_abs_error)


# --------------------------------------------------------------------------- what a Python plant's functions return
# A value that fails the library's check (a wrong type, complex numbers, None, the wrong
# shape, NaN/inf), at any step, is the IlcError of its kind naming the function and the
# step: these used to be bare ValueError/TypeError/IndexError, or complex values ran
# with the imaginary part dropped.

try:
    import control
except ImportError:  # pragma: no cover - control is a test dependency
    control = None

_LINK = ilc.SingleLink()
_REF, _X0 = _LINK.reference(4)
_LAW = ilc.LearningLaw([[2.0, 2.0]])
_DT, _INV_N, _DTJ = _LINK.dt, 1.0 / _LINK.n, _LINK.dt / _LINK.inertia


def _f(x, k):  # the single link, for x (2,) or the columns of X (2, B)
    return np.array([x[0] + _DT * x[1], x[1] + _DTJ * (-0.22 * x[1] - 0.49 * np.sin(x[0] * _INV_N))])


def _B(x, k):
    return np.array([[0.0], [_DTJ]])


def _A(k):
    return np.eye(2) * _INV_N


_FUNCTIONS = {  # plant kind -> the functions, their names in messages, and how a call gives its step
    "callable": {"f": (_f, "f(x, k)", 1), "B": (_B, "B(x, k)", 1), "A": (_A, "A(k)", 0)},
    "vectorized": {"f": (_f, "f(x, k)", 1), "B": (_B, "B(x, k)", 1), "A": (_A, "A(k)", 0)},
    "control": {"update": (lambda t, x, u, params: _f(x, 0) + _B(x, 0)[:, 0] * u[0], "update(t, x, u, params)", "t"),
                "output": (lambda t, x, u, params: x * _INV_N, "output(t, x, u, params)", "t")},
}


def _step_of(args, where):
    return int(round(args[0] / _DT)) if where == "t" else args[where]


def _plant_with(kind, fns):
    if kind == "callable":
        return ilc.CallablePlant(fns["f"], fns["B"], fns["A"], 2, 1, 2)
    if kind == "vectorized":
        return ilc.VectorizedPlant(fns["f"], fns["B"], fns["A"], 2, 1, 2)
    return ilc.from_control(control.nlsys(fns["update"], fns["output"], dt=_DT, states=2, inputs=1, outputs=2))


def _accepted(kind, which, shape, good_shape):
    """Whether a CallablePlant's/ControlPlant's (any shape of as many values) or a
    VectorizedPlant's (the documented shapes) function may return ``shape``."""
    if kind != "vectorized":
        return math.prod(shape) == math.prod(good_shape)
    if which == "B":
        return shape in (good_shape, good_shape[:2])
    return shape == good_shape


@st.composite
def bad_return(draw, kind, which, good):
    """(a function of the good value giving the bad one, the error class, a phrase of its message)."""
    choice = draw(st.sampled_from(["junk", "generator", "strings", "complex", "non-finite", "shape"]))
    if choice == "junk":
        value = draw(st.sampled_from([None, "", "abc", "1.0", b"\x00", {}, {"a": 1}, {1, 2}, object(), Ellipsis,
                                      slice(1), np.datetime64("2020-01-01"), [None, 1.0], [{}], 10**400]))
        return (lambda g: value), ilc.ArgumentTypeError, "expected real numbers"
    if choice == "generator":
        return (lambda g: (v for v in np.ravel(g))), ilc.ArgumentTypeError, "got generator"
    if choice == "strings":
        return (lambda g: np.ravel(g).astype(str).reshape(np.shape(g))), ilc.ArgumentTypeError, "of dtype <U"
    if choice == "complex":
        imag = draw(st.sampled_from([0.0, 1e-300, 1.0, -2.5]))
        as_list = draw(st.booleans())
        dtype = draw(st.sampled_from([np.complex128, np.complex64]))

        def complex_value(g):
            c = (np.asarray(g) + 1j * imag).astype(dtype)
            return c.tolist() if as_list else c
        return complex_value, ilc.ArgumentTypeError, "complex values"
    if choice == "non-finite":
        bad, index = draw(st.sampled_from([math.nan, math.inf, -math.inf])), draw(st.integers(0, 10**6))

        def non_finite(g):
            g = np.array(g, dtype=float)
            g.flat[index % g.size] = bad
            return g
        return non_finite, ilc.ParameterError, "expected finite values, got " + repr(bad).lower().replace("'", "")
    shape = draw(st.lists(st.integers(0, 3), max_size=4).map(tuple).filter(lambda s: not _accepted(kind, which, s, good)))
    return (lambda g: np.zeros(shape)), ilc.DimensionError, f"got shape ({', '.join(map(str, shape))}{',' if len(shape) == 1 else ''})"


_ENTRIES = {
    "LearningRun.run": lambda plant: ilc.LearningRun(plant, _LAW, _REF, _X0, trials=2).run(),
    "Plant.rollout": lambda plant: plant.rollout(_X0, np.zeros((1, 4))),
    "theory.invert_reference": lambda plant: theory.invert_reference(plant, _REF, _X0),
    "theory.analyze": lambda plant: theory.analyze(plant, _LAW, _REF, _X0, lifted_power=1),
    "BatchRun.run": lambda plant: ilc.BatchRun(plant, _LAW, _REF, _X0, realizations=3, trials=2).run(),
}


@fuzz(400)
@given(kind=st.sampled_from(["callable", "vectorized", "control"] if control else ["callable", "vectorized"]),
       data=st.data())
def test_a_plant_function_returning_a_bad_value(kind, data):
    which = data.draw(st.sampled_from(sorted(_FUNCTIONS[kind])), label="which")
    entry = data.draw(st.sampled_from([e for e in _ENTRIES if e != "BatchRun.run" or kind == "vectorized"]), label="entry")
    realizations = 3 if entry == "BatchRun.run" else 1
    step = data.draw(st.integers(0, 3), label="step")  # every entry calls every function at k = 0..3
    good_fn, name, where = _FUNCTIONS[kind][which]
    x = np.zeros((2, realizations)) if kind == "vectorized" else np.zeros(2)
    good = np.shape(good_fn(0.0, x, np.zeros(1), {}) if where == "t" else good_fn(x, 0) if where == 1 else good_fn(0))
    if kind == "vectorized" and which == "B":
        good = good + (realizations,)
    bad, error, phrase = data.draw(bad_return(kind, which, good), label="bad")

    def function(*args):
        value = good_fn(*args)
        return bad(value) if _step_of(args, where) == step else value

    plant = _plant_with(kind, {w: (function if w == which else f) for w, (f, _, _) in _FUNCTIONS[kind].items()})
    out = check(_ENTRIES[entry], plant)
    assert isinstance(out, error), f"{entry}: expected {error.__name__}, got {out!r}"
    message = str(out)
    assert message.startswith(f"plant {name} at step k = {step}: expected "), message
    assert phrase in message, (phrase, message)


# --------------------------------------------------------------------------- damaged trial logs
# Every field of run.json (nested ones too) of another JSON type is a LogError naming the
# file and the field: these used to be AttributeError/TypeError, or "another run".

JSON_SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20), st.floats(allow_nan=False),
                         st.text(max_size=5))
JSON_VALUES = st.one_of(JSON_SCALARS, st.lists(JSON_SCALARS, max_size=3), st.dictionaries(st.text(max_size=3), JSON_SCALARS, max_size=3))


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A log of each kind, and how to open it again."""
    out = {}
    ref, x0 = _LINK.reference(3)
    for kind in ("LearningRun", "BatchRun", "TrialByTrial"):
        directory = tmp_path_factory.mktemp(kind)
        if kind == "LearningRun":
            run = ilc.LearningRun(_LINK, _LAW, ref, x0, trials=2)
        elif kind == "BatchRun":
            run = ilc.BatchRun([_LINK, ilc.SingleLink(Jm=0.013)], _LAW, ref, x0, trials=2)
        if kind == "TrialByTrial":
            ilc.TrialByTrial(_LAW, ref, log=directory).record(_LINK.rollout(x0, np.zeros((1, 3)))[1])
            out[kind] = (directory, lambda d=directory: ilc.TrialByTrial(_LAW, ref, log=d))
        else:
            run.run(log=directory)
            out[kind] = (directory, lambda r=run, d=directory: r.run(log=d, resume=True))
    return {kind: (d, reopen, (d / "run.json").read_text()) for kind, (d, reopen) in out.items()}


def _json_kind(v, number_too=False):
    if isinstance(v, (dict, list)):
        return "container"
    if number_too and type(v) in (int, float):
        return "number"
    return type(v)


@fuzz(300)
@given(kind=st.sampled_from(["LearningRun", "BatchRun", "TrialByTrial"]), data=st.data())
def test_damaged_log_metadata(logs, kind, data):
    directory, reopen, good = logs[kind]
    meta = json.loads(good)
    fields = [((key,), key) for key in meta]
    fields += [((key, sub), f"{key}.{sub}" if isinstance(v, dict) else f"{key}[{sub}]")
               for key, v in meta.items() if isinstance(v, (dict, list))
               for sub in (v if isinstance(v, dict) else range(len(v)))]
    where, name = data.draw(st.sampled_from(fields), label="field")
    target = meta
    for step in where[:-1]:
        target = target[step]
    original = target[where[-1]]
    nested = len(where) > 1
    # Another JSON type: an object and a list stand for each other (a plant or a sequence
    # of plants), an integer for a float; a nested value must be a string.
    bad = data.draw(JSON_VALUES.filter(lambda v: not isinstance(v, str) if nested else
                                       _json_kind(v, type(original) is float) != _json_kind(original, type(original) is float)),
                    label="bad")
    target[where[-1]] = bad
    path = directory / "run.json"
    path.write_text(json.dumps(meta))
    try:
        out = check(reopen)
    finally:
        path.write_text(good)
    assert isinstance(out, ilc.LogError), f"{name} = {bad!r}: {out!r}"
    assert str(out).startswith(f"{path}: field '{name}': expected "), str(out)
    assert "expected" in str(out) and "got" in str(out), str(out)


# --------------------------------------------------------------------------- regressions found by the fuzzing
# (each a bug fixed in python/ilc: the exact input, and the error it now gives)


@pytest.mark.parametrize("call, exc", [
    (lambda: ilc.SingleLink().reference(2**64), ilc.ParameterError),                         # was OverflowError
    (lambda: ilc.SingleLink().input_matrix(2**64, [0.0, 0.0]), ilc.ParameterError),           # was OverflowError
    (lambda: ilc.SingleLink(n=10**400), ilc.ParameterError),                                  # was OverflowError
    (lambda: ilc.Disturbance(b_w=10**400), ilc.ParameterError),                               # was OverflowError
    (lambda: ilc.LearningRun(ilc.SingleLink(), ilc.LearningLaw([[2.0, 2.0]]), *ilc.SingleLink().reference(3),
                             trials=2**64), ilc.ParameterError),                              # was OverflowError
    (lambda: ilc.BatchRun(ilc.SingleLink(), ilc.LearningLaw([[2.0, 2.0]]), *ilc.SingleLink().reference(3),
                          realizations=2, first_realization=2**64), ilc.ParameterError),      # was OverflowError
    (lambda: ilc.LinearTimeVarying(np.ones((3, 2, 2)), np.ones((3, 2, 1)), np.ones((4, 1, 2))).input_matrix(10, [0, 0]),
     ilc.ParameterError),                                                                     # was a Rust panic
    (lambda: ilc.LinearTimeVarying(np.ones((3, 2, 2)), np.ones((3, 2, 1)), np.ones((4, 1, 2))).output_matrix(4),
     ilc.ParameterError),                                                                     # was a Rust panic
    (lambda: ilc.LearningLaw(np.ones((3, 1, 2))).gain_at(3), ilc.ParameterError),             # was IndexError
    (lambda: ilc.LearningLaw(np.ones((3, 1, 2))).gain_at(-1), ilc.ParameterError),            # was L(2), silently
    (lambda: ilc.SingleLink().output_label("0"), ilc.ArgumentTypeError),                      # was TypeError
    (lambda: ilc.condition_rho(ilc.SingleLink(), [[2.0, 2.0]], np.zeros((2, 4))), ilc.ArgumentTypeError),  # AttributeError
    (lambda: ilc.condition_rho("link", ilc.LearningLaw([[2.0, 2.0]]), np.zeros((2, 4))), ilc.ArgumentTypeError),
    (lambda: ilc.LearningLaw(np.broadcast_to(0.0, (10**6, 10**6))), ilc.ParameterError),      # was MemoryError
    (lambda: ilc.LearningLaw([[1e308, 1e308]]).update(np.full((1, 3), 1e308), np.full((2, 4), 1e308)),
     ilc.DivergenceError),                                                                    # was a silent inf
    (lambda: ilc.SingleLink().rollout([1e308, 1e308], np.full((1, 3), 1e308)), ilc.DivergenceError),  # silent inf/nan
    (lambda: ilc.SingleLink().reference(3, 1e308), ilc.ParameterError),                       # was a silent inf
    (lambda: ilc.LearningLaw([[2.0, 2.0]]).checked_gain(np.zeros(0)), ilc.ArgumentTypeError),  # was ValueError
])

def test_regressions_plants_law_norms(call, exc):
    with pytest.raises(exc):
        call()


def test_regression_inertia_of_a_huge_gear_ratio():
    link = ilc.SingleLink(n=1.3407807929942597e154, Jm=1.0)  # n**2 raised OverflowError
    assert link.inertia == 1.0


def _link_case():
    plant = ilc.SingleLink()
    reference, x0 = plant.reference(4)
    return plant, ilc.LearningLaw([[2.0, 2.0]]), reference, x0


@pytest.mark.parametrize("call, exc", [
    (lambda p, l, y, x: theory.condition_over_region(p, l, 4, [0, 0], [1, 1], seed=2**64), ilc.ParameterError),
    (lambda p, l, y, x: theory.lifted_analysis(p, l, p.n * y, np.zeros((1, 4)), max_power=2**64), ilc.ParameterError),
    (lambda p, l, y, x: theory.disturbance_bounds(ilc.Disturbance(w=np.zeros(3))), ilc.DimensionError),  # AxisError
    (lambda p, l, y, x: theory.disturbance_bounds(ilc.Disturbance(w=np.zeros((2, 0)))), ilc.DimensionError),  # ValueError
    (lambda p, l, y, x: theory.disturbance_bounds("none"), ilc.ArgumentTypeError),            # was AttributeError
    (lambda p, l, y, x: theory.proof_constants(p, l, y, x, ilc.Disturbance(w=np.zeros((7, 0)))), ilc.DimensionError),
    (lambda p, l, y, x: theory.proof_constants(p, l, y, x, ilc.Disturbance(w=np.ones((3, 2)))), ilc.DimensionError),  # silently used
    (lambda p, l, y, x: theory.proof_constants(p, l, y, x, samples=-1), ilc.ParameterError),  # was OverflowError
    (lambda p, l, y, x: theory.proof_constants(p, l, y, x, region=5), ilc.ArgumentTypeError),  # was TypeError
    (lambda p, l, y, x: theory.analyze(p, l, y, x, lifted_power="x"), ilc.ArgumentTypeError),  # was TypeError
    (lambda p, l, y, x: theory.ProofConstants(*([0.5] * 10), n=5.5, exact=True).bounds(), ilc.ArgumentTypeError),
    (lambda p, l, y, x: theory.ProofConstants(*([0.5] * 10), n=-1, exact=True).bounds(), ilc.ParameterError),
    (lambda p, l, y, x: theory.ProofConstants(*(["a"] * 10), n=5, exact=True).bounds(), ilc.ArgumentTypeError),
    (lambda p, l, y, x: theory.ProofConstants(np.broadcast_to(0.0, (3, 10**12)), *([0.5] * 9), n=5, exact=True).bounds(),
     ilc.ArgumentTypeError),                                        # was MemoryError: asdict() deep-copied the fields
    (lambda p, l, y, x: theory.inverse_gain(p, p.n * y, 10**400), ilc.ParameterError),
    (lambda p, l, y, x: theory.invert_reference(p, y, x).reachable("tight"), ilc.ArgumentTypeError),
    (lambda p, l, y, x: theory.measured_alpha_norms(None, theory.invert_reference(p, y, x), 1.0), ilc.ArgumentTypeError),
    (lambda p, l, y, x: theory.measured_alpha_norms(ilc.LearningRun(p, l, y, x, trials=2).run(),
                                                    theory.invert_reference(p, y[:, :3], x), 1.0), ilc.DimensionError),
])
def test_regressions_theory(call, exc):
    with pytest.raises(exc):
        call(*_link_case())


@pytest.mark.parametrize("text, needle", [
    ('plant = "abc"\n', "plant"),                                    # was ValueError from dict("abc")
    ("[reference]\nfinal_angle_deg = \"x\"\n", "final_angle_deg"),   # was TypeError at run time
    ("[reference]\nvalues = [[1.0], [2.0, 3.0]]\nx0 = [0.0, 0.0]\n", "reference.values"),  # was ValueError
    ("a = " + "[" * 2000 + "\n", "nested"),                          # was RecursionError
])
def test_regressions_config(tmp_path, text, needle):
    path = tmp_path / "x.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ilc.IlcError, match=needle):
        load_config(path).learning_run()


def test_regressions_config_files_and_dicts(tmp_path):
    (tmp_path / "utf16.toml").write_bytes("[run]\ntrials = 2\n".encode("utf-16"))
    with pytest.raises(ilc.ConfigError, match="cannot read"):  # was UnicodeDecodeError
        load_config(tmp_path / "utf16.toml")
    with pytest.raises(ilc.ConfigError, match="cannot read"):  # was ValueError: embedded null byte
        load_config("a\x00b.toml")
    with pytest.raises(ilc.ArgumentTypeError, match="path"):  # was TypeError from Path(None)
        load_config(None)
    with pytest.raises(ilc.ConfigError):  # was TypeError from set(None)
        ilc.config_from_dict(None)
    with pytest.raises(ilc.ConfigError, match="1"):  # was TypeError from ", ".join([1])
        ilc.config_from_dict({1: {}})
    with pytest.raises(ilc.ConfigError, match="table"):  # was SingleLink(n="Jm") from dict([{"n": 1, "Jm": 2}])
        ilc.config_from_dict({"plant": [{"n": 1, "Jm": 2}]})
    with pytest.raises(ilc.ArgumentTypeError, match="reference"):  # was AttributeError at use
        ilc.ExperimentConfig(reference="x")
    # the tables' values are checked when the configuration is made, so that ilc analyze
    # refuses a [run] it does not use (it accepted trials = "many")
    with pytest.raises(ilc.ArgumentTypeError, match="trials"):
        ilc.RunConfig(trials="many")
    with pytest.raises(ilc.ParameterError, match="horizon"):
        ilc.ReferenceConfig(horizon=0)
    with pytest.raises(ilc.ArgumentTypeError, match="lifted_power"):
        ilc.TheoryConfig(lifted_power="x")
    with pytest.raises(ilc.ConfigError, match=r"\[run\] keep_history"):
        ilc.config_from_dict({"run": {"keep_history": 1}})


def test_regressions_plot():
    pytest.importorskip("matplotlib")
    plant = ilc.SingleLink()
    reference, x0 = plant.reference(2)
    res = ilc.LearningRun(plant, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, trials=2).run()
    with pytest.raises(ilc.ArgumentTypeError):  # was ValueError from int("a")
        res.plot(trials="a")
    with pytest.raises(ilc.ArgumentTypeError):  # was 1.5 silently read as trial 1
        res.plot(trials=[1.5])


# --------------------------------------------------------------------------- batch arguments
# BatchResult.quantiles(q), BatchRun.chunk(start, count), run(executor=, chunk_size=) and a
# ragged u0 used to raise plain Python errors (or, for chunk_size=0, use the default).


def _batch():
    plant = ilc.SingleLink()
    reference, x0 = plant.reference(3)
    return ilc.BatchRun(plant, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, realizations=2, trials=2)


@pytest.mark.parametrize("call", [
    lambda b: b.run().quantiles(2.0),        # ValueError: Quantiles must be in the range [0, 1]
    lambda b: b.run().quantiles("a"),        # ValueError: could not convert string to float
    lambda b: b.chunk("a", 1),               # TypeError: int + str
    lambda b: b.run(executor="pool"),        # AttributeError: 'str' object has no attribute 'submit'
    lambda b: b.run(executor=ThreadPoolExecutor(1), chunk_size=np.zeros(2)),  # ValueError: truth value of an array
    lambda b: _refused(b.run(executor=ThreadPoolExecutor(1), chunk_size=0)),   # 0 silently means the default
    lambda b: ilc.BatchRun([b.plant] * 2, b.law, b.reference, b.x0, realizations=2).chunk(0, 0),  # IndexError
    lambda b: ilc.BatchRun([b.plant] * 2, b.law, b.reference, b.x0, realizations=2).chunk(5, 1),  # IndexError
    lambda b: ilc.BatchRun(b.plant, b.law, b.reference, b.x0, u0=[[0.0], [0.0, 1.0]]),  # ValueError from np.ndim
])
def test_bad_batch_arguments_are_ilc_errors(call):
    with pytest.raises(ilc.IlcError):
        call(_batch())


def _refused(result):
    raise AssertionError(f"accepted, gave {type(result).__name__}")


# --------------------------------------------------------------------------- huge counts in the Rust core
# Valid-looking but huge counts used to panic (a capacity overflow) or abort the process
# (an allocation that failed); the core now asks for the memory first and refuses with
# an IlcError. Each runs in a subprocess with its address space capped at 2 GB, so an
# abort or a real allocation cannot hurt the test run.

_CORE_CASES = {
    "reference(2**62)": "link.reference(2**62)",                                   # PanicException
    "reference(2**64 - 1)": "link.reference(2**64 - 1)",                           # PanicException
    "reference(2**40)": "link.reference(2**40)",                                   # abort: allocation failed
    "LearningRun(trials=2**62)": "ilc.LearningRun(link, law, y, x0, trials=2**62, keep_history=False).run()",
    "LearningRun(trials=2**40)": "ilc.LearningRun(link, law, y, x0, trials=2**40, keep_history=False).run()",  # abort
    "BatchRun(realizations=2**62)": "ilc.BatchRun(link, law, y, x0, realizations=2**62, trials=2).run()",  # abort
    "BatchRun(trials=2**62)": "ilc.BatchRun(link, law, y, x0, realizations=2, trials=2**62).run()",
    "condition_over_region(samples=2**62)": "theory.condition_over_region(link, law, 4, [0, 0], [1, 1], samples=2**62)",
    "LearningRun(trials=10**8) with history": "ilc.LearningRun(link, law, y, x0, trials=10**8).run()",
    "BatchRun(per_realization, trials=2**40)": "ilc.BatchRun(link, law, y, x0, realizations=16, trials=2**40).run()",
}


def _in_small_subprocess(code: str) -> str:
    import resource
    import subprocess
    import sys

    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))

    script = (
        "import ilc\nfrom ilc import theory\n"
        "link = ilc.SingleLink(); law = ilc.LearningLaw([[2.0, 2.0]]); y, x0 = link.reference(4)\n"
        f"try:\n    {code}\n    print('RESULT')\n"
        "except ilc.IlcError as exc:\n    print('ILC_ERROR', exc)\n"
        "except BaseException as exc:\n    print('OTHER', type(exc).__module__, type(exc).__name__, exc)\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                          preexec_fn=cap, env={**__import__("os").environ, "RUST_BACKTRACE": "0"})
    return f"exit {proc.returncode}: {proc.stdout.strip()} {proc.stderr.strip()[-300:]}"


@pytest.mark.parametrize("code", list(_CORE_CASES.values()), ids=list(_CORE_CASES))
def test_huge_counts_are_refused_with_an_ilc_error(code):
    outcome = _in_small_subprocess(code)
    assert outcome.startswith("exit 0: ILC_ERROR") and "too large" in outcome, outcome
