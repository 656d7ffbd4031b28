"""Expression plants from Python: the single link written as expressions learns exactly
what the built-in plant learns (single runs and batches), precedence is Python's, a bad
expression is named with its position, random strings never crash, and the three
definitions of `ilc reproduce --plant` agree."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import ilc
from ilc.plants import single_link_as

LINK = ilc.SingleLink()
REF, X0 = LINK.reference(horizon=60)
LAW = ilc.LearningLaw([[2.0, 2.0]])
NOISE = ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=9)


def constant_plant(expression: str) -> ilc.ExpressionPlant:
    """x(k+1) = expression (a constant), y = x: one step shows its value."""
    return ilc.ExpressionPlant(states=["x"], inputs=["u"], f=[expression], B=[["0"]], A=[["1"]], dt=1.0)


def value(expression: str) -> float:
    x, _ = constant_plant(expression).rollout([0.0], [[0.0]])
    return x[0, 1]


@pytest.mark.parametrize("expression, expected", [
    ("-2**2", -4.0), ("2**3**2", 512.0), ("2**-1", 0.5), ("(-2)**2", 4.0), ("-2**-2", -0.25),
    ("2*3**2", 18.0), ("8/2/2", 2.0), ("2-3-4", -5.0), ("--3", 3.0), ("1e-3*1e3", 1.0),
    ("atan2(1, 1)*4", np.pi), ("min(3, -2) + max(1, 4)", 2.0), ("pow(2, 10)", 1024.0), ("abs(-pi)", np.pi),
])
def test_precedence_and_functions_are_pythons(expression, expected):
    assert value(expression) == pytest.approx(expected, rel=1e-15)
    assert value(expression) == eval(expression, {"atan2": np.arctan2, "pow": pow, "pi": np.pi, "abs": abs,
                                                   "min": min, "max": max})


def test_the_single_link_as_expressions_learns_exactly_what_the_builtin_learns():
    plant = single_link_as(LINK, "expression")
    a = ilc.LearningRun(LINK, LAW, REF, X0, trials=40, disturbance=NOISE).run()
    b = ilc.LearningRun(plant, LAW, REF, X0, trials=40, disturbance=NOISE).run()
    for name in ("x", "y", "u", "e", "max_abs_error", "alpha_norm_error"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    # In a batch the expression plant runs the general kernel, with the standard sin:
    # the single runs' numbers exactly; the single link's lane kernel agrees to 1e-12.
    bb = ilc.BatchRun(plant, LAW, REF, X0, realizations=20, trials=15, disturbance=NOISE).run()
    ba = ilc.BatchRun(LINK, LAW, REF, X0, realizations=20, trials=15, disturbance=NOISE).run()
    assert np.max(np.abs(bb.max_abs_error - ba.max_abs_error)) <= 1e-12 * np.max(np.abs(REF))
    first = ilc.LearningRun(plant, LAW, REF, X0, trials=15, disturbance=NOISE, keep_history=False).run()
    assert np.array_equal(bb.max_abs_error[0], first.max_abs_error)


def test_theory_sees_exact_jacobians_and_a_state_free_B():
    plant = single_link_as(LINK, "expression")
    report = ilc.condition_rho(plant, LAW, LINK.n * REF)
    assert report.exact and report.rho == pytest.approx(7 / 17, rel=1e-12)


@pytest.mark.parametrize("f0, message", [
    ("theta_m + dt*omegax", r"f\[0\]: unknown name 'omegax' at position 13"),
    ("theta_m +", r"f\[0\].*position 9"),
    ("sin(theta_m, 2)", r"f\[0\].*sin"),
    ("theta_m ^ 2", r"f\[0\].*position 8"),
    ("", r"f\[0\]"),
])
def test_a_bad_expression_is_named_with_its_position(f0, message):
    with pytest.raises(ilc.ParameterError, match=message):
        ilc.ExpressionPlant(states=["theta_m", "omega_m"], inputs=["u"], f=[f0, "omega_m"], B=[["0"], ["dt"]],
                            A=[["1", "0"]], dt=0.1)


def test_bad_shapes_and_types_are_refused():
    with pytest.raises(ilc.DimensionError, match="f: expected 2 entries"):
        ilc.ExpressionPlant(states=["a", "b"], inputs=["u"], f=["a"], B=[["0"], ["1"]], A=[["1", "0"]])
    with pytest.raises(ilc.ArgumentTypeError, match=r"B\[1\]\[0\]"):
        ilc.ExpressionPlant(states=["a", "b"], inputs=["u"], f=["a", "b"], B=[["0"], [1.0]], A=[["1", "0"]])
    with pytest.raises(ilc.ParameterError, match="dt"):
        ilc.ExpressionPlant(states=["a"], inputs=["u"], f=["a"], B=[["1"]], A=[["1"]], dt=0.0)
    with pytest.raises(ilc.ParameterError, match="parameters"):
        ilc.ExpressionPlant(states=["a"], inputs=["u"], f=["a*c"], B=[["1"]], A=[["1"]], parameters={"c": np.nan})


ALPHABET = st.sampled_from(list("xyu0123456789.+-*/(), e") + ["**", "sin", "atan2", "min", "pi", "k", "t", "dt", "^"])


@settings(max_examples=1500, deadline=None, derandomize=True)
@given(st.lists(ALPHABET, max_size=14).map("".join) | st.text(max_size=20))
def test_random_expressions_give_a_plant_or_a_clear_error(text):
    try:
        plant = ilc.ExpressionPlant(states=["x", "y"], inputs=["u"], f=[text, "y"], B=[["1"], ["0"]],
                                    A=[["1", "0"]], dt=0.1)
    except ilc.IlcError as exc:
        assert "f[0]" in str(exc) or "expression" in str(exc)
        return
    try:
        plant.rollout([0.1, 0.2], [[0.3, 0.1]])
    except ilc.DivergenceError:
        pass  # e.g. log(-1): not finite, reported as such


def test_an_expression_plant_from_a_toml_config(tmp_path):
    toml = tmp_path / "pendulum.toml"
    toml.write_text("""
[plant]
model = "expression"
states = ["theta", "omega"]
inputs = ["tau"]
f = ["theta + dt*omega", "omega - dt*(g_over_l*sin(theta) + c*omega)"]
B = [["0"], ["dt"]]
A = [["0", "1"]]
dt = 0.02
parameters = { g_over_l = 9.81, c = 0.5 }

[reference]
values = [[0.0, 0.1, 0.2, 0.1, 0.0]]
x0 = [0.0, 0.0]
horizon = 4

[law]
learning_gain = [[25.0]]

[disturbance]
b_w = 0.0
b_v = 0.0
b_x0 = 0.0

[run]
trials = 80
""")
    config = ilc.load_config(toml)
    assert isinstance(config.plant, ilc.ExpressionPlant) and config.plant.parameters == {"g_over_l": 9.81, "c": 0.5}
    # y = omega, A B = dt: L = 0.5 / dt gives rho = 0.5 in condition (4), and any rate
    # profile is reachable.
    result = config.learning_run().run()
    assert result.max_abs_error[-1].max() < 1e-12


def test_reproduce_with_the_three_definitions_gives_the_same_numbers(tmp_path):
    out = {}
    for definition in ("builtin", "expression", "python"):
        path = tmp_path / f"{definition}.json"
        res = subprocess.run([sys.executable, "-m", "ilc", "reproduce", "--trials", "20", "--plant", definition,
                              "--no-plot", "--quiet", "--json", str(path)], capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        assert definition == "builtin" or f"plant defined as {definition}" in res.stdout
        out[definition] = json.loads(path.read_text())
    assert out["expression"]["max_abs_error"] == out["builtin"]["max_abs_error"]
    # math.sin against the core's sin (within an ulp): equal to rounding
    builtin = np.array(out["builtin"]["max_abs_error"])
    assert np.abs(np.array(out["python"]["max_abs_error"]) - builtin).max() <= 1e-12 * builtin.max()
    assert out["expression"]["plant"]["definition"] == "expression"
    assert out["expression"]["theory"]["rho"] == out["builtin"]["theory"]["rho"]


def test_a_batch_of_expression_plants_with_their_own_parameters_equals_their_single_runs():
    # 20 plants (a lane group of 16 and part of another), each its own damping; without
    # disturbances every realization is the single run of its plant, bit for bit.
    base = single_link_as(LINK, "expression")
    plants = [ilc.ExpressionPlant(base.states, base.inputs, base.f, base.B, base.A,
                                  base.parameters | {"damping": base.parameters["damping"] * (1 + 0.05 * i)}, base.dt)
              for i in range(20)]
    batch = ilc.BatchRun(plants, LAW, REF, X0, trials=12).run()
    for i in (0, 7, 15, 16, 19):
        single = ilc.LearningRun(plants[i], LAW, REF, X0, trials=12, keep_history=False).run()
        assert np.array_equal(batch.max_abs_error[i], single.max_abs_error), i
        assert np.array_equal(batch.next_input[i], single.next_input), i


def test_a_noisy_expression_batch_equals_the_builtin_batch():
    # The same disturbance streams (w, v and the initial-state error) drive both, and
    # the expression plant's fused trials add them as the built-in lane kernel does:
    # the same numbers, bit for bit (40 plants: two lane groups and a padded third).
    noise = ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=3)
    runs = [ilc.BatchRun(plant, LAW, REF, X0, realizations=40, trials=10, disturbance=noise).run()
            for plant in (LINK, single_link_as(LINK, "expression"))]
    assert runs[0].vectorized and not runs[1].vectorized
    assert np.array_equal(runs[0].max_abs_error, runs[1].max_abs_error)
    assert np.array_equal(runs[0].next_input, runs[1].next_input)
    assert runs[0].max_abs_error[:, 0].std() > 0  # the realizations differ: noise was drawn


def test_reproduce_a_batch_of_the_python_definition_vectorises_it(tmp_path):
    # --plant python with --batch runs the functions once per step for the whole batch
    out = {}
    for definition in ("builtin", "python"):
        path = tmp_path / f"{definition}.json"
        res = subprocess.run([sys.executable, "-m", "ilc", "reproduce", "--trials", "15", "--batch", "40", "--plant",
                              definition, "--no-plot", "--quiet", "--json", str(path)], capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        out[definition] = json.loads(path.read_text())
    builtin = np.array(out["builtin"]["max_abs_error"])
    assert builtin.shape == (15, 2)
    assert np.abs(np.array(out["python"]["max_abs_error"]) - builtin).max() <= 1e-12 * builtin.max()
    assert out["python"]["plant"]["definition"] == "python"
