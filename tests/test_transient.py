"""The learning transient predicted before a run (theory.predicted_transient, the
TransientWarning of LearningRun): exact for linear plants, close for the paper's single
link, and warned where issue 14's pendulums diverged silently."""

import warnings

import numpy as np
import pytest

import ilc
from ilc import theory

PENDULUM = dict(states=["theta", "omega"], inputs=["tau"], f=["theta + dt*omega", "omega - dt*(g*sin(theta) + c*omega)"],
                B=[["0"], ["dt"]], parameters={"g": 9.81, "c": 0.5}, dt=0.02)
T = np.arange(101) * 0.02
POSITION = np.array([0.5 * np.sin(np.pi * T / 2) ** 2])


def measured(result):
    """max over outputs and k = 1..n of |e_i(k)|, per trial."""
    return np.abs(result.e[:, :, 1:]).max(axis=(1, 2))


def caught(make):
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        out = make()
    return out, [w for w in seen if issubclass(w.category, theory.TransientWarning)]


def linear_plant(seed):
    rng = np.random.default_rng(seed)
    p, r, m = 3, 1, 1
    A = 0.9 * np.eye(p) + 0.15 * rng.normal(size=(p, p))
    B, C = rng.normal(size=(p, r)), rng.normal(size=(m, p))
    return ilc.LinearTimeVarying(A, B, C), ilc.LearningLaw(0.9 * np.linalg.pinv(C @ B)), rng


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_prediction_is_the_run_of_a_linear_plant(seed):
    plant, law, rng = linear_plant(seed)
    n = 40
    reference = np.cumsum(rng.normal(size=(1, n + 1)), axis=1)
    reference[:, 0] = 0.0
    x0 = np.zeros(3)
    predicted = theory.predicted_transient(plant, law, reference, x0, trials=25)
    res = ilc.LearningRun(plant, law, reference, x0, trials=25, transient_warning=None).run()
    assert predicted.along == "rest point" and predicted.relative_degree == 1
    np.testing.assert_allclose(predicted.errors, measured(res), rtol=1e-9, atol=1e-12 * measured(res)[0])


def test_the_prediction_of_a_relative_degree_two_plant_is_its_run():
    # position measured on a double integrator: A(k+1) B = 0, the law pairs u(k) with e(k+2)
    plant = ilc.LinearTimeVarying([[1.0, 0.1], [0.0, 1.0]], [[0.0], [0.1]], [[1.0, 0.0]])
    n = 30
    reference = np.sin(np.linspace(0, np.pi, n + 1))[None] ** 2
    law = ilc.LearningLaw([[50.0]])
    predicted = theory.predicted_transient(plant, law, reference, [0.0, 0.0], trials=12)
    res = ilc.LearningRun(plant, law, reference, [0.0, 0.0], trials=12, transient_warning=None).run()
    assert predicted.relative_degree == 2 and predicted.along == "first trial"
    np.testing.assert_allclose(predicted.errors, measured(res), rtol=1e-9, atol=1e-12)


def test_the_paper_plant_is_predicted_closely_and_not_warned():
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    law = ilc.LearningLaw([[2.0, 2.0]])
    predicted = theory.predicted_transient(link, law, reference, x0, trials=8)
    res, seen = caught(lambda: ilc.LearningRun(link, law, reference, x0, trials=8).run())
    assert not seen and predicted.along == "rest point"
    # nonlinear (sin of the angle): a linear prediction, the figures docs/theory.md quotes
    np.testing.assert_allclose(predicted.errors[:4], [1.5698, 1.6800, 1.3559, 0.5550], rtol=2e-4)
    np.testing.assert_allclose(measured(res)[:4], [1.5698, 1.5773, 1.4012, 0.5145], rtol=2e-4)
    assert predicted.growth == pytest.approx(1.6800 / 1.5698, rel=1e-3)


def test_a_position_measured_pendulum_is_warned_before_it_diverges():
    # issue 14: rho < 1 for relative degree 2, and the error grew to 339 rad by trial 19
    plant = ilc.ExpressionPlant(A=[["1", "0"]], **PENDULUM)
    law = ilc.LearningLaw([[25.0]])
    run, seen = caught(lambda: ilc.LearningRun(plant, law, POSITION, [0.0, 0.0], trials=20))
    assert len(seen) == 1
    text = str(seen[0].message)
    assert "relative degree 2: A(k+1) B = 0, so the law pairs u(k) with e(k+2)" in text
    assert "transient_warning = 10" in text and "smaller gain" in text and "converge" not in text.split("Condition")[0]
    res = run.run()
    predicted = theory.predicted_transient(plant, law, POSITION, [0.0, 0.0], trials=20)
    assert measured(res).max() > 100 and predicted.peak > 100   # both: a blow-up
    assert predicted.peak_trial == int(np.argmax(measured(res))) == 19


def test_a_rate_measured_pendulum_with_rho_04_is_warned():
    # rho = 0.4 ("holds") and the error reached 1e13 by trial 19
    plant = ilc.ExpressionPlant(A=[["0", "1"]], **PENDULUM)
    rate = np.array([np.gradient(POSITION[0], 0.02)])
    _, seen = caught(lambda: ilc.LearningRun(plant, ilc.LearningLaw([[30.0]]), rate, [0.0, 0.0], trials=20))
    assert len(seen) == 1 and "predicted by the lifted view along the rest point" in str(seen[0].message)


def test_the_factor_is_configurable_and_can_be_switched_off():
    plant = ilc.ExpressionPlant(A=[["1", "0"]], **PENDULUM)
    law = ilc.LearningLaw([[25.0]])
    growth = theory.predicted_transient(plant, law, POSITION, [0.0, 0.0], trials=20).growth
    for factor, warned in ((None, False), (growth * 1.01, False), (growth * 0.99, True)):
        _, seen = caught(lambda: ilc.LearningRun(plant, law, POSITION, [0.0, 0.0], trials=20, transient_warning=factor))
        assert bool(seen) == warned, factor


@pytest.mark.parametrize("bad, kind", [(0.5, ilc.ParameterError), ("10", ilc.ArgumentTypeError), (float("nan"), ilc.ParameterError)])
def test_a_bad_factor_is_named(bad, kind):
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    with pytest.raises(kind, match="transient_warning"):
        ilc.LearningRun(link, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, transient_warning=bad)


def test_other_laws_are_not_predicted():
    # the prediction is law (3)'s; a PD law's run is built without it (and without error)
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    _, seen = caught(lambda: ilc.LearningRun(link, ilc.PDLaw([[2.0, 2.0]], [[0.1, 0.1]]), reference, x0, trials=3).run())
    assert not seen


def test_the_growth_of_a_zero_first_error():
    t = theory.Transient(errors=np.array([0.0, 0.0]), relative_degree=1, along="rest point")
    assert t.growth == 1.0
    t = theory.Transient(errors=np.array([0.0, 1e-3]), relative_degree=1, along="rest point")
    assert t.growth == np.inf


def test_an_unreachable_reference_is_warned_with_its_floor():
    # two outputs, one input: the reference asks y1 = y2 where the plant gives y2 = 2 y1
    plant = ilc.LinearTimeVarying([[0.5]], [[1.0]], [[1.0], [2.0]])
    n = 20
    reference = np.vstack([np.ones(n + 1), np.ones(n + 1)])
    reference[:, 0] = 0.0
    law = ilc.LearningLaw([[0.2, 0.4]])
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        run = ilc.LearningRun(plant, law, reference, [0.0], trials=200, transient_warning=10.0)
    floors = [w for w in seen if issubclass(w.category, theory.ReachabilityWarning)]
    rest = theory.law_rest_point(plant, law, reference, [0.0])
    assert len(floors) == 1 and f"{rest.max_residual:.3g}" in str(floors[0].message)
    res = run.run()
    # the run settles on that floor: max_k ||e(k)|| of its last trial
    assert np.linalg.norm(res.e[-1], axis=0).max() == pytest.approx(rest.max_residual, rel=1e-9)
    assert rest.max_residual > 0.1


def test_a_reachable_reference_is_not_warned():
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    with warnings.catch_warnings():
        warnings.simplefilter("error", theory.ReachabilityWarning)
        ilc.LearningRun(link, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, trials=3)


def test_the_analysis_of_a_position_output_names_the_relative_degree():
    plant = ilc.ExpressionPlant(A=[["1", "0"]], **PENDULUM)
    with pytest.raises(ilc.ParameterError, match=r"relative degree 2: A\(k\+1\) B\(x, k\) = 0.*Measure a rate.*relative_degree=2"):
        theory.analyze(plant, ilc.LearningLaw([[25.0]]), POSITION, [0.0, 0.0])


def test_a_forced_relative_degree_one_on_a_position_output_says_why_condition_4_fails():
    plant = ilc.ExpressionPlant(A=[["1", "0"]], **PENDULUM)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        ilc.LearningRun(plant, ilc.LearningLaw([[25.0]], relative_degree=1), POSITION, [0.0, 0.0], trials=3,
                        transient_warning=None)
    text = [str(w.message) for w in seen if issubclass(w.category, theory.ConditionWarning)]
    assert len(text) == 1 and "rho = 1 >= 1" in text[0] and "relative degree is 2" in text[0] and "measure a rate" in text[0]


def test_condition_4_is_worded_as_a_limit():
    link = ilc.SingleLink()
    reference, _ = link.reference()
    text = ilc.condition_rho(link, ilc.LearningLaw([[2.0, 2.0]]), link.n * reference).describe()
    assert "rho < 1: converges in the limit" in text and "holds" not in text
    text = ilc.condition_rho(link, ilc.LearningLaw([[40.0, 40.0]]), link.n * reference).describe()
    assert "FAILS" in text


# ------------------------------------------------------------------ batches


def test_a_batch_is_warned_once_naming_how_many_plants_grow_and_the_worst():
    # pendulums of different damping, position measured: each blows up (as the single run
    # above); one warning for the batch, its worst realization the one with the largest
    # predicted growth, and its message that realization's own prediction
    plants = [ilc.ExpressionPlant(A=[["1", "0"]], **{**PENDULUM, "parameters": {"g": 9.81, "c": c}}) for c in (0.5, 0.1, 2.0)]
    law = ilc.LearningLaw([[25.0]])
    _, seen = caught(lambda: ilc.BatchRun(plants, law, POSITION, [0.0, 0.0], trials=20))
    assert len(seen) == 1
    growth = [theory.predicted_transient(p, law, POSITION, [0.0, 0.0], trials=20) for p in plants]
    worst = int(np.argmax([g.growth for g in growth]))
    text = str(seen[0].message)
    assert text.startswith(f"3 of the 3 distinct plants or first inputs of this batch; the worst, realization {worst}: ")
    assert text.endswith(growth[worst].message(10.0))


def test_a_batch_of_one_plant_is_predicted_once_and_its_chunks_not_again():
    plant = ilc.ExpressionPlant(A=[["1", "0"]], **PENDULUM)
    law = ilc.LearningLaw([[25.0]])
    batch, seen = caught(lambda: ilc.BatchRun(plant, law, POSITION, [0.0, 0.0], realizations=64, trials=20))
    single = theory.predicted_transient(plant, law, POSITION, [0.0, 0.0], trials=20)
    assert [str(w.message) for w in seen] == [single.message(10.0)]  # the single run's words: one plant
    _, again = caught(lambda: batch.chunk(8, 8))
    assert not again and batch.chunk(8, 8).transient_warning is None


def test_a_batch_that_learns_well_is_not_warned_and_the_switch_is_off():
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    _, seen = caught(lambda: ilc.BatchRun(link, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, realizations=16, trials=8))
    assert not seen
    plant = ilc.ExpressionPlant(A=[["1", "0"]], **PENDULUM)
    _, seen = caught(lambda: ilc.BatchRun(plant, ilc.LearningLaw([[25.0]]), POSITION, [0.0, 0.0], realizations=4, trials=20,
                                          transient_warning=None))
    assert not seen
    with pytest.raises(ilc.ParameterError, match="transient_warning"):
        ilc.BatchRun(plant, ilc.LearningLaw([[25.0]]), POSITION, [0.0, 0.0], realizations=4, transient_warning=0.5)


def test_a_batch_with_an_unreachable_reference_is_warned_with_the_largest_floor():
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    plants = [ilc.SingleLink(n=n) for n in (10.0, 10.5, 12.0)]  # x0 = 10 y_d(0): reachable for n = 10 only
    law = ilc.LearningLaw([[2.0, 2.0]])
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        ilc.BatchRun(plants, law, reference, x0, trials=8)
    floors = [w for w in seen if issubclass(w.category, theory.ReachabilityWarning)]
    expected = [theory.predicted_transient(p, law, reference, x0, trials=8).floor for p in plants]
    assert expected[0] == 0.0 and min(expected[1:]) > 0
    assert len(floors) == 1 and str(floors[0].message).startswith("2 of the 3 distinct plants or first inputs of this batch; "
                                                                  f"the worst, realization {int(np.argmax(expected))}: ")
    assert f"max_k ||e(k)|| = {max(expected):.3g}" in str(floors[0].message)
