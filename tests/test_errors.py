"""Bad input gets an ilc error that names the argument; never a panic or a silent NaN."""

import numpy as np
import pytest

import ilc


@pytest.fixture
def run_args(link):
    y_d, x0 = link.reference()
    return dict(plant=link, law=ilc.LearningLaw([[2.0, 2.0]]), reference=y_d, x0=x0)


@pytest.mark.parametrize(
    "change, exc, needle",
    [
        (dict(reference=np.zeros((3, 61))), ilc.DimensionError, "reference"),
        (dict(reference=np.zeros((2, 1))), ilc.DimensionError, "reference"),
        (dict(reference="abc"), ilc.ArgumentTypeError, "reference"),
        (dict(x0=np.zeros(3)), ilc.DimensionError, "x0"),
        (dict(x0=[np.nan, 0.0]), ilc.ParameterError, "x0"),
        (dict(u0=np.zeros((1, 59))), ilc.DimensionError, "u0"),
        (dict(u0=np.full((1, 60), np.inf)), ilc.ParameterError, "u0"),
        (dict(trials=0), ilc.ParameterError, "trials"),
        (dict(trials=2.5), ilc.ArgumentTypeError, "trials"),
        (dict(trials=True), ilc.ArgumentTypeError, "trials"),
        (dict(alpha=0.9), ilc.ParameterError, "alpha"),
        (dict(alpha=np.nan), ilc.ParameterError, "alpha"),
        (dict(law=ilc.LearningLaw([[2.0, 2.0, 2.0]])), ilc.DimensionError, "learning_gain"),
        (dict(law=ilc.LearningLaw(np.ones((59, 1, 2)))), ilc.DimensionError, "learning_gain"),
        (dict(law=[[2.0, 2.0]]), ilc.ArgumentTypeError, "law"),
        (dict(plant="single_link"), ilc.ArgumentTypeError, "plant"),
        (dict(disturbance=ilc.Disturbance(w=np.zeros((2, 59)))), ilc.DimensionError, "w"),
        (dict(disturbance=ilc.Disturbance(v=np.zeros((5, 2, 61)))), ilc.DimensionError, "v"),
        (dict(disturbance=ilc.Disturbance(x0_error=np.zeros(5))), ilc.DimensionError, "x0_error"),
    ],
)
def test_learning_run_rejects(run_args, change, exc, needle):
    with pytest.raises(exc, match=needle) as info:
        ilc.LearningRun(**{**run_args, "trials": 4, **change}).run()
    assert isinstance(info.value, ilc.IlcError)
    assert isinstance(info.value, (ValueError, TypeError))


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        (dict(n=0.0), "n"),
        (dict(dt=-0.05), "dt"),
        (dict(dt=float("nan")), "dt"),
        (dict(Jm=-1.0), "Jm"),
        (dict(Jm=0.0, Jl=0.0), "Jm \\+ Jl/n\\^2"),
        (dict(M="heavy"), "M"),
    ],
)
def test_single_link_rejects(kwargs, needle):
    with pytest.raises(ilc.IlcError, match=needle):
        ilc.SingleLink(**kwargs)


def test_disturbance_rejects():
    with pytest.raises(ilc.ParameterError, match="b_w"):
        ilc.Disturbance(b_w=-1.0)
    with pytest.raises(ilc.ParameterError, match="seed"):
        ilc.Disturbance(seed=2**64)
    with pytest.raises(ilc.ParameterError, match="b_v"):
        ilc.Disturbance(b_v=1.0, v=np.zeros((2, 61)))


def test_linear_plant_rejects():
    with pytest.raises(ilc.DimensionError, match="A"):
        ilc.LinearTimeVarying(np.ones((2, 3)), np.ones((2, 1)), np.ones((1, 2)))
    with pytest.raises(ilc.DimensionError, match="B"):
        ilc.LinearTimeVarying(np.eye(2), np.ones((3, 1)), np.ones((1, 2)))
    with pytest.raises(ilc.DimensionError, match="C"):
        ilc.LinearTimeVarying(np.eye(2), np.ones((2, 1)), np.ones((1, 3)))
    with pytest.raises(ilc.DimensionError, match="A"):
        ilc.LinearTimeVarying(np.ones(2), np.ones((2, 1)), np.ones((1, 2)))
    with pytest.raises(ilc.ParameterError, match="B"):
        ilc.LinearTimeVarying(np.eye(2), np.array([[np.nan], [0.0]]), np.ones((1, 2)))


def test_rollout_and_law_reject(link):
    with pytest.raises(ilc.DimensionError, match="u"):
        link.rollout([0.0, 0.0], np.zeros((2, 10)))
    with pytest.raises(ilc.DimensionError, match="w"):
        link.rollout([0.0, 0.0], np.zeros((1, 10)), w=np.zeros((2, 11)))
    with pytest.raises(ilc.ParameterError, match="horizon"):
        link.rollout([0.0, 0.0], np.zeros((1, 0)))
    law = ilc.LearningLaw([[2.0, 2.0]])
    with pytest.raises(ilc.DimensionError, match="e"):
        law.update(np.zeros((1, 10)), np.zeros((2, 10)))
    with pytest.raises(ilc.DimensionError, match="learning_gain"):
        ilc.LearningLaw(np.ones(3))
    with pytest.raises(ilc.ParameterError, match="horizon"):
        link.reference(horizon=0)


def test_hardware_api_rejects():
    law = ilc.LearningLaw([[2.0, 2.0]])
    learner = ilc.TrialByTrial(law, np.zeros((2, 11)))
    with pytest.raises(ilc.DimensionError, match="y"):
        learner.record(np.zeros((2, 10)))
    with pytest.raises(ilc.ParameterError, match="y"):
        learner.record(np.full((2, 11), np.nan))
    assert learner.trial == 0  # a refused measurement changes nothing


def test_error_hierarchy():
    for cls in (ilc.DimensionError, ilc.ParameterError, ilc.ConfigError, ilc.DivergenceError):
        assert issubclass(cls, ilc.IlcError) and issubclass(cls, ValueError)
    assert issubclass(ilc.ArgumentTypeError, TypeError) and issubclass(ilc.ArgumentTypeError, ilc.IlcError)


def test_a_law_that_fails_condition_4_is_warned_before_the_run_and_its_divergence_is_an_error(link):
    reference, x0 = link.reference()
    with pytest.warns(ilc.theory.ConditionWarning, match=r"rho = 116\.6"):
        run = ilc.LearningRun(link, ilc.LearningLaw([[2.0, 400.0]]), reference, x0, trials=200)
    with pytest.raises(ilc.DivergenceError) as info:
        run.run()
    err = info.value
    assert err.trial == err.completed > 0 and 0 <= err.step <= 60
    assert err.result.trials == err.completed      # the completed trials come with it
    # The same through the general loop (a plant without a fused kernel), and at states
    # x0 for a plant whose B depends on the state.
    lin = ilc.LinearTimeVarying(A=[[1.0, 0.1], [0.0, 0.9]], B=[[0.0], [0.1]], C=[[0.0, 1.0]])
    with pytest.warns(ilc.theory.ConditionWarning):
        ilc.LearningRun(lin, ilc.LearningLaw([[30.0]]), np.zeros((1, 11)), [0.0, 0.0], trials=3)


def test_an_exploding_plant_is_a_divergence_error_naming_trial_and_step():
    # x(k+1) = 10 x(k): finite arguments, a state that overflows after ~300 steps
    boom = ilc.LinearTimeVarying(A=[[10.0]], B=[[1.0]], C=[[1.0]])
    with pytest.raises(ilc.DivergenceError, match=r"trial 0 diverged at step k = \d+: the state is not finite") as info:
        ilc.LearningRun(boom, ilc.LearningLaw([[0.5]]), np.zeros((1, 400)), [1.0], trials=2).run()
    assert info.value.trial == 0 and info.value.completed == 0 and info.value.step > 300


def test_a_nan_in_the_reference_is_refused_before_any_trial(link):
    reference, x0 = link.reference()
    reference[0, 5] = np.nan
    with pytest.raises(ilc.ParameterError, match=r"reference: must be finite, found nan at index \(0, 5\)"):
        ilc.LearningRun(link, ilc.LearningLaw([[2.0, 2.0]]), reference, x0)
