"""theory.reachable_reference: a reference the model can produce from a desired profile
of some outputs (issue 14: reachable references for any plant, not only SingleLink)."""

import warnings

import numpy as np
import pytest

import ilc
from ilc import theory

PENDULUM = dict(states=["theta", "omega"], inputs=["tau"], f=["theta + dt*omega", "omega - dt*(g*sin(theta) + c*omega)"],
                B=[["0"], ["dt"]], parameters={"g": 9.81, "c": 0.5}, dt=0.02)
T = np.arange(101) * 0.02
SWING = np.array([0.5 * np.sin(np.pi * T / 2) ** 2])


def test_the_paper_reference_is_rebuilt_from_its_angle_alone():
    # SingleLink.reference() builds (28) and its rate by hand; from the angle row alone
    # (relative degree 2) the general construction gives the same, and the same x_d(0)
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    built = theory.reachable_reference(link, reference[:1], [0.3, -1.0], outputs=[0])
    assert built.relative_degree == 2 and built.reachable()
    np.testing.assert_allclose(built.x0, x0, rtol=0, atol=1e-15)
    # every value but the last rate, which the paper's reference sets to 0 by convention
    np.testing.assert_allclose(built.reference[:, :-1], reference[:, :-1], rtol=0, atol=1e-13)
    np.testing.assert_allclose(built.reference[0], reference[0], rtol=0, atol=1e-13)


def test_a_position_profile_of_a_pendulum_is_produced_by_its_inputs():
    plant = ilc.ExpressionPlant(A=[["1", "0"], ["0", "1"]], **PENDULUM)   # angle and rate measured
    built = theory.reachable_reference(plant, SWING, [0.0, 0.0], outputs=[0])
    assert built.relative_degree == 2 and built.max_residual < 1e-13
    x, y = plant.rollout(built.x0, built.inputs)       # independent: the plant's own trial
    np.testing.assert_allclose(y, built.reference, rtol=0, atol=1e-12)
    np.testing.assert_allclose(y[0], SWING[0], rtol=0, atol=1e-12)
    # the learning run towards it has no error floor
    with warnings.catch_warnings():
        warnings.simplefilter("error", theory.ReachabilityWarning)
        # (a 200x transient on the way, predicted and warned; not this test's subject)
        res = ilc.LearningRun(plant, ilc.LearningLaw([[0.0, 10.0]]), built.reference, built.x0, trials=300,
                              transient_warning=None).run()
    assert res.max_abs_error[-1].max() < 1e-9


def test_the_natural_rate_of_issue_14_leaves_a_floor_the_reachable_one_does_not():
    # issue 14: the analytic rate of the swing is not the Euler model's, a silent floor
    plant = ilc.ExpressionPlant(A=[["1", "0"], ["0", "1"]], **PENDULUM)
    natural = np.vstack([SWING, np.pi / 2 * 0.5 * np.sin(np.pi * T)])     # d/dt of the swing
    floor = theory.law_rest_point(plant, ilc.LearningLaw([[0.0, 10.0]]), natural, [0.0, 0.0]).max_residual
    built = theory.reachable_reference(plant, SWING, [0.0, 0.0], outputs=[0])
    assert floor > 1e-3 and built.reachable()


def test_more_outputs_than_inputs_give_the_least_squares_closest():
    plant = ilc.LinearTimeVarying([[0.5]], [[1.0]], [[1.0], [2.0]])
    n = 10
    desired = np.ones((2, n + 1))            # y2 = 2 y1 is all the plant can do
    built = theory.reachable_reference(plant, desired, [0.0])
    assert not built.reachable() and built.relative_degree == 1
    # each step's least squares: y1 = (1 + 2) / 5 = 0.6 minimises (1 - y)^2 + (1 - 2 y)^2
    np.testing.assert_allclose(built.reference[:, 1:], np.array([[0.6], [1.2]]) * np.ones(n), rtol=1e-13)


@pytest.mark.parametrize("outputs, match", [([2], "outputs"), ([0, 0], "outputs"), ([], "outputs")])
def test_bad_outputs_are_named(outputs, match):
    plant = ilc.ExpressionPlant(A=[["1", "0"], ["0", "1"]], **PENDULUM)
    with pytest.raises(ilc.IlcError, match=match):
        theory.reachable_reference(plant, SWING if len(outputs) != 2 else np.vstack([SWING, SWING]), [0.0, 0.0], outputs=outputs)


def test_a_desired_profile_of_the_wrong_shape_is_named():
    plant = ilc.ExpressionPlant(A=[["1", "0"], ["0", "1"]], **PENDULUM)
    with pytest.raises(ilc.DimensionError, match="desired"):
        theory.reachable_reference(plant, SWING, [0.0, 0.0])    # 1 row for 2 outputs
