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


# 8: bounds (u_min/u_max)


def test_bound_int_beyond_float():
    with pytest.raises(ilc.ParameterError, match="^u_max: must be finite"):
        ilc.Saturated(ilc.SingleLink(), u_max=10**400)
    with pytest.raises(ilc.ParameterError, match="^u_min: must be finite"):
        ilc.TrialByTrial(ilc.LearningLaw([[1.0, 1.0]]), [[0.0, 1.0], [0.0, 1.0]], u_min=-(10**400))


def test_bound_huge_broadcast_view():
    with pytest.raises(ilc.ParameterError, match="^u_max: too large"):
        ilc.ConstrainedLaw(u_max=np.broadcast_to(0.5, (3, 10**12)))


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
