"""The constrained law (ilc.ConstrainedLaw): its QP, solved by Clarabel sparse in the
horizon, against a dense solve of the same QP by quadprog (an active-set method,
tests/numpy_laws.py) on small horizons, to the interior-point solver's tolerance; the
constraints in every trial; the limit it converges to; infeasibility named; and
IterativeLearningControl2.jl's ConstrainedILC test."""

import numpy as np
import pytest

import ilc
import numpy_laws as nl

from test_laws import A2, B2, C2, assert_close, link_lifted, link_rollout, reference

pytest.importorskip("quadprog")

#: Clarabel stops at gaps and residuals of 1e-8 (relative); the inputs it returns agree
#: with quadprog's exact solution to about that, times the conditioning of H.
TOL = 1e-6

N = 30


def ltv(n=N):
    """A time-varying MIMO plant (p = 4, r = 2, m = 2)."""
    k = np.arange(n)
    A = np.array([A2 * (1 + 0.05 * np.sin(0.3 * j)) for j in k])
    return ilc.LinearTimeVarying(A=A, B=B2, C=C2), A


def next_input_and_trial(plant, law, yd, x0, u0):
    """ilc's u_1 from trial 0 with input u0, and trial 0's y and e."""
    res = ilc.LearningRun(plant, law, yd, x0, u0=u0, trials=1).run()
    _, y = plant.rollout(x0, u0)
    return res.next_input, y, yd - y


def lifted_ltv(A, B, C):
    n = len(A)
    return nl.lifted_along(list(A), [B] * n, [C] * n)


# Each case: the law's keywords; every kind of constraint is active in one of them.
CASES = {
    "unconstrained": dict(),
    "input bounds": dict(u_min=-0.4, u_max=[0.5, 0.3]),
    "rate": dict(du_max=[0.05, 0.08]),
    "output bounds": dict(y_min=[-0.3, -0.2], y_max=0.35),
    "all, time-varying": dict(u_min=-0.6, u_max=0.6, du_max=0.1, y_max=np.vstack([0.3 + 0.01 * np.arange(N + 1)] * 2)),
}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("weights", ["scalars", "matrices, relaxed step"])
def test_the_qp_matches_a_dense_active_set_solve(case, weights):
    plant, A = ltv()
    yd, x0 = 0.8 * reference(2, N), np.zeros(4)
    u0 = 0.05 * np.ones((2, N))
    if weights == "scalars":
        kw, Q, R, S, step = dict(q_weight=1.0, r_weight=1e-2), np.eye(2), 1e-2 * np.eye(2), np.zeros((2, 2)), 1.0
    else:
        Q, R, S, step = np.array([[2.0, 0.3], [0.3, 1.0]]), np.diag([1e-2, 3e-2]), 1e-3 * np.eye(2), 0.6
        kw = dict(q_weight=Q, r_weight=R, s_weight=S, step=step)
    bounds = CASES[case]
    ours, y, e = next_input_and_trial(plant, ilc.ConstrainedLaw(**kw, **bounds), yd, x0, u0)
    numpy_bounds = {k: (np.asarray(v)[:, 1:] if k.startswith("y") and np.ndim(v) == 2 else np.reshape(v, (-1, 1)) if np.ndim(v) == 1 else v)
                    for k, v in bounds.items()}
    theirs = nl.constrained(u0, y, e, lifted_ltv(A, B2, C2), Q, R, S, step, **numpy_bounds)
    assert_close(ours, theirs, TOL, case)
    if case != "unconstrained":  # the bounds bind: without them the input differs
        free = nl.constrained(u0, y, e, lifted_ltv(A, B2, C2), Q, R, S, step)
        assert np.max(np.abs(free - theirs)) > 100 * TOL


def test_the_qp_on_the_nonlinear_single_link_matches_the_dense_solve_of_its_linearisation():
    plant = ilc.SingleLink()
    n = 20
    yd, x0 = plant.reference(n)
    u0 = np.zeros((1, n))
    law = ilc.ConstrainedLaw(q_weight=1.0, r_weight=1e-4, u_min=-4.0, u_max=4.0, du_max=1.0, y_max=[2.0, 0.5])
    ours, y, e = next_input_and_trial(plant, law, yd, x0, u0)
    _, y_np = link_rollout(x0, u0)
    theirs = nl.constrained(u0, y_np, yd - y_np, link_lifted(x0, u0), np.eye(2), 1e-4 * np.eye(1), np.zeros((1, 1)),
                            u_min=-4.0, u_max=4.0, du_max=1.0, y_max=np.array([[2.0], [0.5]]))
    assert_close(ours, theirs, TOL, "single link")
    free = nl.constrained(u0, y_np, yd - y_np, link_lifted(x0, u0), np.eye(2), 1e-4 * np.eye(1), np.zeros((1, 1)))
    assert np.max(free) > 5.0 and np.max(np.abs(free - theirs)) > 0.1  # the bounds bind


def test_every_trial_meets_the_bounds_and_the_error_converges_to_the_best_the_bounds_allow():
    """On a linear plant equal to its model: inputs within their bounds in every trial,
    the output bounds from trial 1 on (the prediction is exact), and the error's limit
    the constrained least-squares optimum min ||y_d - y(u)||² under the same bounds
    (computed directly by quadprog: the law's fixed point is its KKT point)."""
    plant, A = ltv()
    yd, x0 = reference(2, N), np.zeros(4)
    bounds = dict(u_min=-0.5, u_max=0.5, du_max=0.1, y_min=-0.45, y_max=0.45)
    law = ilc.ConstrainedLaw(q_weight=1.0, r_weight=1e-2, **bounds)
    res = ilc.LearningRun(plant, law, yd, x0, trials=60, keep_history=True).run()
    u, y = res.u, res.y
    assert u.min() >= -0.5 and u.max() <= 0.5
    assert np.max(np.abs(np.diff(u, axis=2))) <= 0.1 + TOL
    assert np.max(np.abs(y[1:, :, 1:])) <= 0.45 + TOL
    # The best the bounds allow: one QP from u = 0 with R = 0, S = 0 and a tiny
    # regularisation, over the true lifted map.
    T = lifted_ltv(A, B2, C2)
    y_free = ilc.LinearTimeVarying(A=A, B=B2, C=C2).rollout(x0, np.zeros((2, N)))[1]
    best_u = nl.constrained(np.zeros((2, N)), y_free, yd - y_free, T, np.eye(2), 1e-12 * np.eye(2), np.zeros((2, 2)),
                            **{k: v for k, v in bounds.items()})
    best = np.linalg.norm(yd - plant.rollout(x0, best_u)[1])
    final = np.linalg.norm(yd - y[-1])
    assert final == pytest.approx(best, rel=1e-5), (final, best)
    free = ilc.LearningRun(plant, ilc.NormOptimalLaw(q_weight=1.0, r_weight=1e-2), yd, x0, trials=60, keep_history=True).run()
    assert free.error_norm[-1] < 0.5 * best  # the bounds cost accuracy: they bind
    assert np.max(np.abs(free.u)) > 0.5 and np.max(np.abs(free.y[:, :, 1:])) > 0.45


def test_infeasible_constraints_name_the_trial_step_and_constraint():
    plant, _ = ltv()
    yd, x0 = reference(2, N), np.zeros(4)
    y_min = np.full((2, N + 1), -np.inf)
    y_min[1, 4] = 0.5  # y2(4) >= 0.5 cannot be reached from rest with |u| <= 0.2
    law = ilc.ConstrainedLaw(u_min=-0.2, u_max=0.2, y_min=y_min)
    with pytest.raises(ilc.InfeasibleError, match=r"y_min on y2 cannot be met at k = 4") as info:
        ilc.LearningRun(plant, law, yd, x0, trials=3).run()
    assert (info.value.trial, info.value.step) == (0, 4)


def test_bad_bounds_and_weights_are_refused_by_name():
    plant, _ = ltv()
    yd, x0 = reference(2, N), np.zeros(4)

    def run(**kw):
        ilc.LearningRun(plant, ilc.ConstrainedLaw(**kw), yd, x0, trials=1).run()

    with pytest.raises(ilc.DimensionError, match="u_max"):
        run(u_max=[1.0, 2.0, 3.0])
    with pytest.raises(ilc.DimensionError, match="du_max"):
        run(du_max=np.ones((2, N)))
    with pytest.raises(ilc.ParameterError, match="u_min"):
        run(u_min=1.0, u_max=0.5, )
    with pytest.raises(ilc.ParameterError, match="u0"):
        run(u_min=0.1)
    with pytest.raises(ilc.ParameterError, match="du_max"):
        run(du_max=-0.1)
    with pytest.raises(ilc.ParameterError, match="NaN"):
        ilc.ConstrainedLaw(y_max=[np.nan, 1.0])
    with pytest.raises(ilc.ParameterError, match="r_weight"):
        run(r_weight=0.0)
    with pytest.raises(ilc.ParameterError, match="step"):
        ilc.ConstrainedLaw(step=1.5)
    with pytest.raises(ilc.ArgumentTypeError, match="y_min"):
        ilc.ConstrainedLaw(y_min="low")


def test_sqp_iterations_meet_a_nonlinear_plants_output_bound_from_the_first_trial():
    """On the paper's single link (its own model), one QP per trial lets the angle overshoot
    the bound 1.6 rad in trial 1 (the linearisation about the hanging link); with SQP
    iterations the model's own prediction is bounded, so every trial meets it. The first
    update is checked against scipy's SLSQP on the same nonlinear problem,
    min ||y_d - y(u)||² + ||u - u_0||²_R  s.t. |u| <= 2.5, angle(k) <= 1.6."""
    from scipy.optimize import minimize

    link = ilc.SingleLink()
    yd, x0 = link.reference(60)
    bounds = dict(r_weight=1e-3, u_min=-2.5, u_max=2.5, y_max=[1.6, np.inf])
    one = ilc.LearningRun(link, ilc.ConstrainedLaw(**bounds), yd, x0, trials=4, keep_history=True).run()
    sqp = ilc.LearningRun(link, ilc.ConstrainedLaw(**bounds, iterations=10), yd, x0, trials=8, keep_history=True).run()
    assert one.y[1, 0, 1:].max() > 1.67
    assert sqp.y[1:, 0, 1:].max() <= 1.6 + 1e-9 and np.abs(sqp.u).max() <= 2.5
    assert sqp.error_norm[-1] < 1e-10

    def outputs(v):
        return link.rollout(x0, v[None, :])[1]

    def cost(v):
        e = (yd - outputs(v))[:, 1:]
        return float(np.sum(e**2) + 1e-3 * np.sum(v**2))  # u_0 = 0

    ref_sol = minimize(cost, np.zeros(60), method="SLSQP", bounds=[(-2.5, 2.5)] * 60,
                       constraints=[{"type": "ineq", "fun": lambda v: 1.6 - outputs(v)[0, 1:]}],
                       options={"maxiter": 500, "ftol": 1e-14})
    assert ref_sol.success
    assert abs(cost(sqp.u[1, 0]) - ref_sol.fun) < 1e-6 * ref_sol.fun
    assert np.max(np.abs(sqp.u[1, 0] - ref_sol.x)) < 1e-3


def test_sqp_iterations_change_nothing_on_a_linear_plant_and_need_the_full_step():
    plant = ilc.LinearTimeVarying(A=A2, B=B2, C=C2)
    ref = reference(2)
    kwargs = dict(r_weight=1e-3, u_min=-0.5, u_max=0.5, y_max=0.8)
    one = ilc.LearningRun(plant, ilc.ConstrainedLaw(**kwargs), ref, np.zeros(4), trials=5, keep_history=True).run()
    many = ilc.LearningRun(plant, ilc.ConstrainedLaw(**kwargs, iterations=5), ref, np.zeros(4), trials=5).run()
    assert np.abs(one.y[:, :, 1:]).max() > 0.5 and one.y[1:, :, 1:].max() <= 0.8 + 1e-8  # the bounds are active
    assert np.max(np.abs(one.next_input - many.next_input)) < 1e-7
    with pytest.raises(ilc.ParameterError, match="iterations"):
        ilc.LearningRun(plant, ilc.ConstrainedLaw(step=0.5, iterations=2), ref, np.zeros(4), trials=2).run()
    with pytest.raises(ilc.ParameterError, match="iterations"):
        ilc.ConstrainedLaw(iterations=0)
