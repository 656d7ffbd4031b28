"""Regression tests for the defects the adversarial run (fuzz/adversarial.py, issue 16)
found on the Python side: each call below once let a bare Python or numpy exception
reach the user; the rule is an ``ilc.IlcError`` subclass whose message names the
argument (``ArgumentTypeError`` for a wrong type, ``ParameterError``/``DimensionError``
for a wrong value or shape). Numbers refer to the defects of issue 16; a replay index
is ``python fuzz/adversarial.py --seed 0 --replay INDEX``."""

from __future__ import annotations

import io
import sys
from pathlib import Path

import numpy as np
import pytest

import ilc
from ilc import checks, design

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "fuzz"))

import adversarial  # noqa: E402


def replay(index: int) -> dict:
    (rec,) = adversarial.run_range(0, index, index + 1)
    return rec


def lti(a=0.5, b=1.0, c=1.0) -> ilc.LinearTimeVarying:
    return ilc.LinearTimeVarying(A=[[a]], B=[[b]], C=[[c]])


# 6: from_control(nlsys, params=<not a mapping>)


@pytest.mark.parametrize("params", ["junk", [1], 3])
def test_from_control_params_not_a_mapping(params):
    control = pytest.importorskip("control")
    sys_ = control.nlsys(lambda t, x, u, p: 0.5 * x + u, lambda t, x, u, p: x, inputs=1, outputs=1, states=1, dt=0.1)
    with pytest.raises(ilc.ArgumentTypeError, match="^params: expected a mapping"):
        ilc.from_control(sys_, params=params)
    assert isinstance(ilc.from_control(sys_, params={"a": 1.0}), ilc.ControlPlant)  # a mapping still works


# 7: PDLaw.condition_gain(n)


def test_condition_gain_of_gains_of_other_lengths():
    law = ilc.PDLaw(np.ones((3, 1, 2)), [[1.0, 1.0]])
    with pytest.raises(ilc.DimensionError, match=r"^gain_p: .*n = 2.*got \(3, 1, 2\)"):
        law.condition_gain(2)
    assert law.condition_gain(3).shape == (3, 1, 2)
    with pytest.raises(ilc.DimensionError, match="^gain_d: "):
        ilc.PDLaw([[1.0, 1.0]], np.ones((4, 1, 2))).condition_gain(3)
    with pytest.raises(ilc.DimensionError, match="^gain_p, gain_d: expected the same"):
        ilc.PDLaw([[1.0, 1.0]], [[1.0], [1.0]]).condition_gain(2)


@pytest.mark.parametrize("n, error", [(1j, ilc.ArgumentTypeError), (2.0, ilc.ArgumentTypeError), ("2", ilc.ArgumentTypeError),
                                      (-1, ilc.ParameterError), (0, ilc.ParameterError)])
def test_condition_gain_n_is_an_integer(n, error):
    with pytest.raises(error, match="^n: "):
        ilc.PDLaw([[1.0, 1.0]], [[0.5, 0.5]]).condition_gain(n)


# 8: bounds (u_min/u_max)


def test_bound_int_beyond_float():
    with pytest.raises(ilc.ParameterError, match="^u_max: must be finite"):
        ilc.Saturated(ilc.SingleLink(), u_max=10**400)
    with pytest.raises(ilc.ParameterError, match="^u_min: must be finite"):
        ilc.TrialByTrial(ilc.LearningLaw([[1.0, 1.0]]), [[0.0, 1.0], [0.0, 1.0]], u_min=-(10**400))


def test_bound_huge_broadcast_view():
    with pytest.raises(ilc.ParameterError, match="^u_max: too large"):
        ilc.ConstrainedLaw(u_max=np.broadcast_to(0.5, (3, 10**12)))


# 9: TrialByTrial(log=<not a path>)


@pytest.mark.parametrize("log", [3, object(), 1.5])
def test_trial_by_trial_log_not_a_path(log):
    with pytest.raises(ilc.ArgumentTypeError, match="^log: expected a directory path"):
        ilc.TrialByTrial(ilc.LearningLaw([[1.0]]), [[0.0, 1.0]], log=log)


# 10: BatchResult.concatenate


def test_concatenate_nothing_or_not_results():
    with pytest.raises(ilc.ParameterError, match="^parts: expected at least one"):
        ilc.BatchResult.concatenate([])
    with pytest.raises(ilc.ArgumentTypeError, match="^parts: expected a sequence"):
        ilc.BatchResult.concatenate("ab")
    with pytest.raises(ilc.ArgumentTypeError, match=r"^parts\[0\]: expected an ilc.BatchResult"):
        ilc.BatchResult.concatenate([None])


# 12: TrialByTrial(u0=<wrong ndim>) for a law that does not fix r


@pytest.mark.parametrize("u0", [0.5, np.float64(0.5)])
def test_trial_by_trial_u0_of_wrong_ndim(u0):
    with pytest.raises(ilc.DimensionError, match="^u0: expected shape"):
        ilc.TrialByTrial(ilc.InverseModelLaw(), [[0.0, 1.0, 0.5]], u0=u0)


# 13: design.gradient_step


def test_gradient_step_of_a_plant_whose_input_does_nothing():
    with pytest.raises(ilc.ParameterError, match="^plant: its input has no effect on the output"):
        design.gradient_step(ilc.LinearTimeVarying(A=[[0.185]], B=[[0.0]], C=[[1.3]]), [[0.8483, 0.6159]], [-0.0542])


def test_gradient_step_of_a_gain_beyond_the_float_range():
    # replay 14678: ||T|| = 1.3e308, whose square overflows
    with pytest.raises(ilc.ParameterError, match=r"^plant: the squared norm .*\|\|T\|\|\^2"):
        design.gradient_step(ilc.LinearTimeVarying(A=[[0.0571]], B=[[-1e308]], C=[[1.3]]), [[0.0, 0.0, 0.0]], [-0.2197], trials=3)
    assert replay(14678)["outcome"] == "IlcError:ParameterError"


# 14: checks.check_law


@pytest.mark.parametrize("kw", [{"max_power": None}, {"max_power": 2.0}, {"max_power": "2"}, {"max_dim": None}, {"max_dim": -1}])
def test_check_law_counts(kw):
    link = ilc.SingleLink()
    ref, x0 = link.reference(horizon=3)
    (name,) = kw
    with pytest.raises((ilc.ArgumentTypeError, ilc.ParameterError), match=f"^{name}: "):
        checks.check_law(link, ilc.LearningLaw([[1.0, 1.0]]), ref, x0, **kw)


@pytest.mark.parametrize("index", [24014, 48682, 64425, 75189])
def test_check_law_count_replays(index):
    assert replay(index)["outcome"] == "IlcError:ArgumentTypeError"


def test_check_law_powers_beyond_the_float_range():
    # M with entries ~1e148 (a 1e150 reference on a nonlinear plant): M^3 overflows,
    # and the peak of ||M^j|| is inf (documented), not an SVD failure.
    rec = replay(5198)
    assert rec["outcome"] == "ok", rec
    M = np.array([[1e148, 0.0], [0.0, 0.5]])
    fields = checks._map_fields(M, [0, 1], 4)
    assert fields["peak_norm"] == np.inf and fields["peak_power"] == 3 and fields["norm"] == 1e148


def test_check_law_when_no_input_moves_an_output():
    # replay 11889: a tiny reference and a huge A; here a plant with B = 0
    chk = checks.check_law(lti(b=0.0), ilc.NormOptimalLaw(), [[0.0, 1.0]], [0.0])
    assert chk.spectral_radius is None and chk.iteration_map is None
    assert "no input moves an output" in chk.note and "no input moves an output" in chk.lines()[0]
    assert replay(11889)["outcome"] == "ok"


# 15: serial with a reference of fewer than 2 steps


@pytest.mark.parametrize("shape", [(1, 0), (1, 1)])
def test_serial_short_reference(shape):
    with pytest.raises(ilc.DimensionError, match="^reference: needs at least 2 time steps"):
        ilc.serial(lti(), lti(), np.zeros(shape))
    assert isinstance(ilc.serial(lti(), lti(), np.zeros((1, 2))), ilc.KnownInputs)


# 16: filter_coefficients


class _TF:
    def __init__(self, num, den, dt=True):
        self.num, self.den, self.dt = num, den, dt


def test_filter_coefficients_int_beyond_float():
    with pytest.raises(ilc.ParameterError, match="^system numerator: must be finite"):
        ilc.filter_coefficients(_TF(-(2**1328), range(3)))  # replay 11035
    with pytest.raises(ilc.ParameterError, match="^system denominator: must be finite"):
        ilc.filter_coefficients(_TF([1.0], [1.0, 10**400]))


def test_filter_coefficients_huge_object_array():
    with pytest.raises(ilc.ParameterError, match="^system denominator: too large"):
        ilc.filter_coefficients(_TF(range(3), np.broadcast_to(0.0, (3, 10**12)), "x"))  # replay 24253
    b, a = ilc.filter_coefficients(_TF([1.0], [1.0, -0.5]))
    assert b.tolist() == [0.0, 1.0] and a.tolist() == [1.0, -0.5]


# 17: LearningResult.plot(path=...)


@pytest.fixture(scope="module")
def result():
    pytest.importorskip("matplotlib")
    link = ilc.SingleLink()
    ref, x0 = link.reference(horizon=4)
    return ilc.LearningRun(link, ilc.LearningLaw([[2.0, 2.0]]), ref, x0, trials=3).run()


def test_plot_path_not_a_path(result):
    import matplotlib.pyplot as plt

    with pytest.raises(ilc.ArgumentTypeError, match="^path: expected a file path"):
        result.plot(path=3)
    plt.close("all")


def test_plot_path_that_cannot_be_written(result):
    import matplotlib.pyplot as plt

    with pytest.raises(ilc.ParameterError, match="^path: cannot save the figure") as info:
        result.plot(path="/proc/nope/f.png")
    assert isinstance(info.value.__cause__, OSError)
    buf = io.BytesIO()  # a binary file object is still what savefig takes
    result.plot(path=buf)
    assert buf.getvalue()[:4] == b"\x89PNG"
    plt.close("all")


# 18: a VectorizedPlant whose functions do not fit its declared dimensions


def test_callback_error_from_misdeclared_dimensions_is_the_users():
    # The plant declares p = 2 for functions written for p = 1: B's own broadcast error
    # is the user's and reaches the caller unchanged (replay 43398 is such a case).
    err = ValueError("operands could not be broadcast")

    def B(X, k):
        raise err

    plant = ilc.VectorizedPlant(lambda X, k: 0.5 * X, B, lambda k: np.ones((1, 2)), 2, 1, 1)
    with pytest.raises(ValueError) as info:
        plant.rollout([0.0, 0.0], [[1.0, 1.0]])
    assert info.value is err
    assert replay(43398)["outcome"] == "user-passthrough"


# ----------------------------------------------------------------- the final run (seed 1)


def test_a_max_power_that_cannot_fit_is_refused_not_an_abort():
    # Seed 1, replays 45066 and 92229: max_power = 2**62 grew the list of norms until
    # the allocation failed and Rust aborted the process.
    from ilc import theory

    plant, law = lti(), ilc.LearningLaw([[0.5]])
    x, u = np.zeros((1, 4)), np.zeros((1, 3))
    for kw in ({}, {"initial_input_error": np.ones((1, 3))}):
        with pytest.raises(ilc.ParameterError, match="max_power: too large"):
            theory.lifted_analysis(plant, law, x, u, max_power=2**62, **kw)


def test_iteration_map_of_a_reference_without_steps_is_a_dimension_error():
    # Seed 1, replay 6856: a reference of one column gave numpy's "negative dimensions".
    with pytest.raises(ilc.DimensionError, match="reference: needs at least 2 time steps"):
        checks.iteration_map(lti(), ilc.LearningLaw([[0.5]]), np.zeros((1, 1)), [0.0])


def test_p_gain_on_a_plant_whose_input_matrix_is_not_finite_names_it():
    # Seed 1, replay 43517: numpy's "SVD did not converge" on an A(k+1) B that
    # overflows (finite A and B of 1e200).
    with pytest.raises(ilc.ParameterError, match=r"A\(k\+1\) B\(x, k\) is not finite at k = 0"):
        design.p_gain(lti(b=1e200, c=1e200), np.zeros((1, 4)), [0.0])
