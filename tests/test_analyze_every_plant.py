"""theory.analyze and `ilc analyze` on every kind of plant (the paper's single link defined
each way, a linear expression plant, the two-link arm): they work where B does not depend
on x, with condition (4) exact there, and say so correctly where it does."""

import subprocess
import sys
import warnings

import numpy as np
import pytest

import ilc
from ilc.plants import single_link_as

control = pytest.importorskip("control")

LINK = ilc.SingleLink()
REF, X0 = LINK.reference(60)
LAW = ilc.LearningLaw([[2.0, 2.0]])


def forms():
    yield "builtin", LINK
    for how in ("expression", "python", "vectorized"):
        yield how, single_link_as(LINK, how)
    py = single_link_as(LINK, "python")
    f, B, _ = py.f, py.B, py.A

    def update(t, x, u, params):
        return f(x, 0) + B(x, 0)[:, 0] * u[0]

    yield "python-control", ilc.from_control(control.nlsys(update, lambda t, x, u, params: x / LINK.n, dt=LINK.dt,
                                                           states=2, inputs=1, outputs=2))
    yield "known inputs", ilc.KnownInputs(LINK, np.zeros((1, 60)), (0,))


@pytest.mark.parametrize("name, plant", list(forms()), ids=[n for n, _ in forms()])
def test_analyze_works_on_every_form_of_the_single_link(name, plant):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        report = ilc.theory.analyze(plant, LAW, REF, X0, lifted_power=5)
        exact = ilc.theory.analyze(LINK, LAW, REF, X0, lifted_power=5)
    # B does not depend on x: rho = |1 - 2 dt/(n J)| for every form, exact where the plant
    # knows its B is constant (built in, expressions); a Python B(x, k) might depend on x,
    # so there it is an estimate over a box (central differences for python-control).
    knows_b = name in ("builtin", "expression", "known inputs")
    assert bool(getattr(report.condition, "exact", False)) == knows_b, name
    assert abs(report.constants.rho - 7 / 17) < (1e-12 if knows_b else 1e-6), name
    # The constants: closed forms for the built-in plant, estimates (never above the
    # closed-form sup, to the differences' error) for the others.
    assert report.constants.exact == (name in ("builtin",)), name
    assert report.constants.c_f <= exact.constants.c_f + 1e-6 and report.constants.c_B < 1e-6, name
    assert abs(report.constants.b_B - exact.constants.b_B) < 1e-9 * exact.constants.b_B, name
    assert report.bounds is not None


def test_a_linear_expression_plant_and_the_two_link_arm():
    lin = ilc.ExpressionPlant(states=["a", "b"], inputs=["u"], f=["0.9*a + 0.1*b", "0.8*b"], B=[["0"], ["0.1"]],
                              A=[["1", "1"]])
    ref = np.sin(0.1 * np.arange(41))[None, :]
    ltv = ilc.LinearTimeVarying(A=[[0.9, 0.1], [0.0, 0.8]], B=[[0.0], [0.1]], C=[[1.0, 1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from_expr = ilc.theory.analyze(lin, ilc.LearningLaw([[5.0]]), ref, np.zeros(2), lifted_power=5)
        from_ltv = ilc.theory.analyze(ltv, ilc.LearningLaw([[5.0]]), ref, np.zeros(2), lifted_power=5)
    assert from_ltv.constants.exact and not from_expr.constants.exact
    assert abs(from_expr.constants.rho - from_ltv.constants.rho) < 1e-12 and from_expr.condition.exact
    assert abs(from_expr.constants.c_f - from_ltv.constants.c_f) < 1e-6  # a linear f: its Jacobian everywhere
    arm = ilc.TwoLinkArm()
    _, target = arm.rollout(np.zeros(4), np.vstack([np.full(30, 8.0), np.full(30, 1.0)]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        report = ilc.theory.analyze(arm, ilc.LearningLaw(np.eye(2, 4) * 0 + np.hstack([np.zeros((2, 2)), 0.05 * np.eye(2)])),
                                    target, np.zeros(4), lifted_power=5)
    assert not report.constants.exact and not getattr(report.condition, "exact", False)
    assert any("ESTIMATES" in line for line in report.lines())


def test_ilc_analyze_on_an_expression_plant_with_a_constant_b(tmp_path):
    cfg = tmp_path / "pendulum.toml"
    ref = np.round(0.3 * np.sin(np.linspace(0, 1, 41)), 6)
    ref[0] = 0.0
    cfg.write_text(
        '[plant]\nmodel = "expression"\nstates = ["q", "w"]\ninputs = ["u"]\n'
        'f = ["q + dt*w", "w - dt*(9.81*sin(q) + 0.5*w)"]\nB = [["0"], ["dt"]]\nA = [["1", "0"]]\ndt = 0.02\n'
        f'[reference]\nvalues = [{list(ref)}]\nx0 = [0.0, 0.0]\n[law]\nlearning_gain = [[0.0]]\n'
        '[disturbance]\nb_w = 0.0\nb_v = 0.0\nb_x0 = 0.0\n')
    # A position-only output has A(k+1) B = 0: no gain meets (4); the point here is that the
    # analysis runs and says why, not that it fails on B.
    done = subprocess.run([sys.executable, "-m", "ilc", "analyze", str(cfg)], capture_output=True, text=True, timeout=120)
    out = done.stdout + done.stderr
    assert "B depends on x" not in out, out
    assert "not available" not in out, out
