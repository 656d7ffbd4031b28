"""The dicts the Rust core returns have exactly the keys of their TypedDicts in
ilc._core_types (which _core.pyi promises), so the types cannot drift from the core:
each core function that returns a dict is called here, in each case that changes its
keys (a NotRequired key present or not)."""

import warnings

import numpy as np
import pytest

import ilc
from ilc import _core
from ilc import _core_types as types
from ilc.plants import single_link_as

LINK = ilc.SingleLink()
N = 20
GAIN = np.array([[0.0, 5.0]])  # (r, m) = (1, 2), condition (4) holds for the single link


def _keys(out, typed_dict, present=frozenset()):
    """``out``'s keys are the TypedDict's required ones and, of its NotRequired ones,
    exactly ``present``."""
    assert isinstance(out, dict)
    assert present <= typed_dict.__optional_keys__, "the test names an optional key the TypedDict lacks"
    assert set(out) == typed_dict.__required_keys__ | present, (
        f"{typed_dict.__name__}: the core gave {sorted(out)}, the TypedDict promises "
        f"{sorted(typed_dict.__required_keys__)} + {sorted(present)}")


def _reference():
    y, x0 = _core.single_link_reference(LINK._native(), N, 1.0)
    return y, x0  # (n+1, m), (p,)


def _run(**kw):
    y, x0 = _reference()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a region the run leaves warns
        return ilc.LearningRun(LINK, ilc.LearningLaw(GAIN), y.T, x0, trials=3, **kw)


def test_learn_metrics_only():
    _keys(_core.learn(LINK._native(), _run(keep_history=False)._native_spec), types.LearnOutput)


def test_learn_with_history_and_a_region_left():
    run = _run(keep_history=True, region=(np.array([-1e-3, -1e-3]), np.array([1e-3, 1e-3])))
    out = _core.learn(LINK._native(), run._native_spec)
    _keys(out, types.LearnOutput, frozenset({"u", "x", "y", "e", "left_region"}))
    assert len(out["left_region"]) == 6


@pytest.mark.parametrize("per_realization", [True, False])
@pytest.mark.parametrize("vectorized", [False, True])
def test_learn_batch(monkeypatch, per_realization, vectorized):
    name = "learn_batch_vectorized" if vectorized else "learn_batch"
    seen = []
    real = getattr(_core, name)
    monkeypatch.setattr(_core, name, lambda *a: seen.append(real(*a)) or seen[-1])
    y, x0 = _reference()
    plant = single_link_as(LINK, "vectorized") if vectorized else LINK
    ilc.BatchRun(plant, ilc.LearningLaw(GAIN), y.T, x0, realizations=2, trials=3, per_realization=per_realization).run()
    assert len(seen) == 1, f"BatchRun.run did not call _core.{name} once"
    _keys(seen[0], types.BatchOutput)
    assert (seen[0]["max_abs_error"] is None) == (not per_realization)


def test_condition_rho():
    _, x0 = _reference()
    _keys(_core.condition_rho(LINK._native(), GAIN, np.repeat(x0[None, :], N + 1, axis=0), N), types.ConditionOutput)


def test_condition_rho_at_start():
    _, x0 = _reference()
    out = _core.condition_rho_at_start(LINK._native(), GAIN, x0, N)
    _keys(out, types.ConditionOutput)
    assert out == _core.condition_rho(LINK._native(), GAIN, np.repeat(x0[None, :], N + 1, axis=0), N)


def test_condition_over_region():
    out = _core.condition_over_region(LINK._native(), GAIN, N, np.array([-1.0, -1.0]), np.array([1.0, 1.0]), 16, 0)
    _keys(out, types.RegionConditionOutput)


def test_plant_constants():
    _keys(_core.plant_constants(LINK._native(), GAIN, N), types.PlantConstantsOutput)


@pytest.mark.parametrize("gain", [None, GAIN])
def test_invert_reference(gain):
    y, x0 = _reference()
    _keys(_core.invert_reference(LINK._native(), y, x0, gain), types.InversionOutput)


def _constants(rho):
    return {"rho": rho, "b_L": 5.0, "b_A": 1.0, "b_B": 0.1, "c_f": 0.5, "c_B": 0.0, "b_ud": 1.0, "b_w": 0.0,
            "b_v": 0.0, "b_x0": 0.0, "n": N}


def test_theory_bounds_with_an_alpha():
    out = _core.theory_bounds(_constants(0.5))
    _keys(out, types.TheoryBoundsOutput, types.TheoryBoundsOutput.__optional_keys__)


def test_theory_bounds_without_an_alpha():
    # rho >= 1: no alpha makes rho_hat < 1, so there are no bounds
    _keys(_core.theory_bounds(_constants(1.5)), types.TheoryBoundsOutput)


@pytest.mark.parametrize("initial_error", [False, True])
def test_lifted_analysis(initial_error):
    y, x0 = _reference()
    inv = _core.invert_reference(LINK._native(), y, x0)
    du0 = np.ones((N, 1)) if initial_error else None
    out = _core.lifted_analysis(LINK._native(), inv["x"], inv["u"], GAIN, 5, 10, 0, du0)
    _keys(out, types.LiftedAnalysisOutput, frozenset({"predicted_input_error"}) if initial_error else frozenset())
