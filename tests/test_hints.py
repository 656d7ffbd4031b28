"""Likely mistakes get errors that say what the mistake looks like."""

import numpy as np
import pytest

import ilc

LINK = ilc.SingleLink()
REFERENCE, X0 = LINK.reference(horizon=30)
LAW = ilc.LearningLaw([[2.0, 2.0]])
TRANSPOSED = r"got \(31, 2\): it looks transposed; signals are rows and time steps columns, as in python-control"


@pytest.mark.parametrize("make", [
    lambda: ilc.LearningRun(LINK, LAW, REFERENCE.T, X0),
    lambda: ilc.BatchRun(LINK, LAW, REFERENCE.T, X0, realizations=2),
    lambda: ilc.TrialByTrial(LAW, REFERENCE.T),
], ids=["LearningRun", "BatchRun", "TrialByTrial"])
def test_a_transposed_reference_is_named_as_such(make):
    with pytest.raises(ilc.DimensionError, match=r"^reference: expected shape \(2, any\) \(m, n\+1\), " + TRANSPOSED
                       + r" \(pass reference\.T\)$"):
        make()


def test_transposed_signals_elsewhere_and_no_hint_when_it_is_not():
    with pytest.raises(ilc.DimensionError, match=r"^y: expected shape \(2, 31\) .*" + TRANSPOSED):
        ilc.TrialByTrial(LAW, REFERENCE).record(REFERENCE.T)
    with pytest.raises(ilc.DimensionError, match=r"^u0: .*got \(30, 1\): it looks transposed"):
        ilc.LearningRun(LINK, LAW, REFERENCE, X0, u0=np.zeros((30, 1)))
    with pytest.raises(ilc.DimensionError, match=r"^u: .*got \(30, 1\): it looks transposed"):
        LINK.rollout(X0, np.zeros((30, 1)))
    with pytest.raises(ilc.DimensionError) as err:  # three outputs for a plant of two: not a transpose
        ilc.LearningRun(LINK, LAW, np.zeros((3, 31)), X0)
    assert str(err.value) == "reference: expected shape (2, any) (m, n+1), got (3, 31)"


def test_callable_plant_with_an_output_size_its_A_disagrees_with():
    def f(x, k):
        return x

    def b(x, k):
        return np.array([[0.0], [1.0]])

    with pytest.raises(ilc.DimensionError, match=r"^output_dim: declared 1, but A\(k\) returns 2 rows \(A\(0\) has shape \(2, 2\)\); "
                       r"output_dim must be the number of rows of A\(k\)"):
        ilc.CallablePlant(f, b, lambda k: np.eye(2), 2, 1, 1)
    with pytest.raises(ilc.DimensionError, match=r"^output_dim: declared 3, but A\(k\) returns 1 rows"):
        ilc.VectorizedPlant(f, b, lambda k: np.array([[1.0, 0.0]]), 2, 1, 3)
    ok = ilc.CallablePlant(f, b, lambda k: np.array([[1.0, 0.0]]), 2, 1, 1)  # agrees: built as before
    x, y = ok.rollout([1.0, 0.0], np.ones((1, 3)))
    np.testing.assert_array_equal(y, x[:1])
