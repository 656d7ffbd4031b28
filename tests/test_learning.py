"""Learning runs: against the numpy loop, convergence, disturbances, seeds, L(k), MIMO."""

import dataclasses
import math

import numpy as np
import pytest

import ilc
import numpy_reference as ref

DEG = math.pi / 180


def paper_run(link, trials=50, disturbance=None, keep_history=True, law=None):
    y_d, x0 = link.reference()
    return ilc.LearningRun(
        plant=link,
        law=law or ilc.LearningLaw([[2.0, 2.0]]),
        reference=y_d,
        x0=x0,
        trials=trials,
        disturbance=disturbance or ilc.Disturbance(),
        keep_history=keep_history,
    )


def test_reference_is_eq_28_and_reachable(link):
    y_d, x0 = link.reference()
    k = np.arange(61)
    dt = 0.05
    eq28 = math.pi * dt**2 / 6 * k**2 - math.pi * dt**3 / 27 * k**3
    np.testing.assert_allclose(y_d[0], eq28, rtol=1e-13, atol=1e-15)
    assert y_d[0, -1] == pytest.approx(math.pi / 2, rel=1e-15)
    np.testing.assert_allclose(y_d, ref.reachable_link_reference(dt, 60, math.pi / 2), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(x0, link.n * y_d[:, 0], rtol=1e-15)


def test_learning_run_matches_numpy_loop(link, link_fns):
    run = paper_run(link, trials=40)
    res = run.run()
    out = ref.learn(*link_fns, run.reference, run.x0, np.array([[2.0, 2.0]]), 40)
    for key in ("u", "x", "y", "e"):
        got = getattr(res, key)
        scale = np.abs(out[key]).max()
        np.testing.assert_allclose(got, out[key], rtol=1e-12, atol=1e-12 * scale, err_msg=key)
    np.testing.assert_allclose(res.next_input, out["next_input"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res.max_abs_error, out["max_abs_error"], rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(res.sup_norm_error, out["sup_norm_error"], rtol=1e-9, atol=1e-13)


def test_noise_free_convergence(link):
    res = paper_run(link, trials=300, keep_history=False).run()
    # the error goes to zero: round-off level in the end
    assert res.max_abs_error[-1, 0] < 1e-6 * DEG
    assert res.max_abs_error[-1].max() < 1e-12
    # no large learning transient: the worst trial is within 1% of the first
    assert res.max_abs_error[:, 0].max() <= 1.01 * res.max_abs_error[0, 0]
    # and it falls within a few tens of trials (Fig. 2)
    assert res.max_abs_error[25, 0] < 1e-5 * DEG


def test_bounded_error_under_disturbance(link):
    dist = ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=7)
    res = paper_run(link, trials=200, disturbance=dist, keep_history=False).run()
    late = res.max_abs_error[20:]
    # bounded: nowhere near the 90 degrees of the first trial, and not growing
    assert late[:, 0].max() < 0.5 * DEG
    assert late[100:, 0].max() < 2 * late[:100, 0].max()
    # but not zero: the disturbance leaves a floor
    assert late[:, 0].min() > 1e-6


def test_same_seed_same_result_and_trials_independent(link):
    dist = ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=11)
    a = paper_run(link, trials=10, disturbance=dist).run()
    b = paper_run(link, trials=10, disturbance=dist).run()
    for key in ("u", "x", "y", "e", "max_abs_error"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
    c = paper_run(link, trials=10, disturbance=dataclasses.replace(dist, seed=12)).run()
    assert not np.array_equal(a.y, c.y)
    # trial i's draw depends only on (seed, i)
    short = paper_run(link, trials=4, disturbance=dist).run()
    np.testing.assert_array_equal(short.y, a.y[:4])


def test_generated_disturbances_respect_their_bounds(link):
    # Recover w, v, x0 error from the history: w(k) = x(k+1) - step(x(k), u(k)).
    dist = ilc.Disturbance(b_w=1e-2, b_v=1e-3, b_x0=1e-2, seed=3)
    run = paper_run(link, trials=20, disturbance=dist)
    res = run.run()
    prm = dataclasses.asdict(link)
    for i in range(res.trials):
        x, y, u = res.x[i], res.y[i], res.u[i]
        assert np.linalg.norm(x[:, 0] - run.x0) <= 1e-2 * (1 + 1e-12)
        w = np.stack([x[:, k + 1] - ref.single_link_step(prm, x[:, k], u[:, k]) for k in range(60)], axis=1)
        v = y - x / link.n
        assert np.linalg.norm(w, axis=0).max() <= 1e-2 * (1 + 1e-9)
        assert np.linalg.norm(v, axis=0).max() <= 1e-3 * (1 + 1e-9)
        assert np.linalg.norm(w, axis=0).max() > 5e-3  # the draws fill the ball


def test_given_disturbances_match_numpy_loop(link, link_fns):
    rng = np.random.default_rng(5)
    T = 6
    w = 1e-3 * rng.normal(size=(T, 2, 60))
    v = 1e-4 * rng.normal(size=(T, 2, 61))
    e0 = 1e-3 * rng.normal(size=(T, 2))
    run = paper_run(link, trials=T, disturbance=ilc.Disturbance(w=w, v=v, x0_error=e0))
    res = run.run()
    out = ref.learn(*link_fns, run.reference, run.x0, np.array([[2.0, 2.0]]), T, w=w, v=v, x0_error=e0)
    np.testing.assert_allclose(res.y, out["y"], rtol=1e-12, atol=1e-13)
    # a single w in the range of B, used in every trial, is a repeating disturbance that
    # the input can cancel: ILC learns it away. (A w on the angle state cannot be
    # cancelled by the torque and leaves a floor.)
    matched = np.vstack([np.zeros(60), w[0, 1]])
    rep = paper_run(link, trials=300, disturbance=ilc.Disturbance(w=matched), keep_history=False).run()
    assert rep.max_abs_error[0, 0] > 1.0
    assert rep.max_abs_error[-1].max() < 1e-10


def test_metrics_only_equals_full_history(link):
    dist = ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=1)
    full = paper_run(link, trials=15, disturbance=dist).run()
    lean = paper_run(link, trials=15, disturbance=dist, keep_history=False).run()
    assert lean.u is None and lean.e is None
    np.testing.assert_array_equal(full.max_abs_error, lean.max_abs_error)
    np.testing.assert_array_equal(full.next_input, lean.next_input)
    np.testing.assert_allclose(full.error_alpha_norm(1.0), full.sup_norm_error, rtol=1e-15)
    np.testing.assert_allclose(full.error_alpha_norm(1.0), full.alpha_norm_error, rtol=1e-15)


def test_time_varying_gain(link, link_fns):
    k = np.arange(60)
    L = (np.array([2.0, 2.0]) * (1 + 0.4 * np.sin(k / 7))[:, None])[:, None, :]  # (n, 1, 2)
    law = ilc.LearningLaw(L)
    run = paper_run(link, trials=200, law=law)
    res = run.run()
    assert res.max_abs_error[-1].max() < 1e-12
    out = ref.learn(*link_fns, run.reference, run.x0, L, 30)
    np.testing.assert_allclose(res.u[:30], out["u"], rtol=1e-12, atol=1e-12 * np.abs(out["u"]).max())


def test_mimo_two_link_arm_converges():
    arm = ilc.TwoLinkArm(dt=0.02)
    n = 100
    t = np.arange(n) * arm.dt
    # a swing about the hanging position; the output of a known input is a reachable
    # reference (A1), and u_d is the input learning must find
    u_d = np.vstack([1.0 * np.sin(2 * t), 0.4 * np.sin(3 * t)])
    x0 = np.array([-np.pi / 2, 0.0, 0.0, 0.0])
    x_d, y_d = arm.rollout(x0, u_d)
    # L(k) = gamma (A(k+1) B(x_d(k), k))^+ gives rho = 1 - gamma along x_d. A small gamma
    # keeps the learning transient small (with gamma >= 0.3 it grows until the arm's
    # Euler model blows up: condition (4) bounds the asymptotics, not the transient).
    gamma = 0.15
    L = np.stack([gamma * np.linalg.pinv(arm.output_matrix(k + 1) @ arm.input_matrix(k, x_d[:, k])) for k in range(n)])
    law = ilc.LearningLaw(L)
    report = ilc.condition_rho(arm, law, x_d)
    assert not report.exact and report.rho == pytest.approx(1 - gamma, abs=1e-9)
    res = ilc.LearningRun(arm, law, y_d, x0, trials=400, keep_history=False).run()
    worst = res.max_abs_error.max(axis=1)
    assert worst[0] > 0.1
    assert worst.max() < 5 * worst[0]
    assert worst[-1] < 1e-10
    np.testing.assert_allclose(res.next_input, u_d, rtol=0, atol=1e-9)


def test_hardware_api_equals_learning_run(link):
    run = paper_run(link, trials=12)
    res = run.run()
    learner = ilc.TrialByTrial(run.law, run.reference)
    for i in range(12):
        np.testing.assert_array_equal(learner.input, res.u[i])
        _, y = link.rollout(run.x0, learner.input)  # "the machine"
        learner.record(y)
    assert learner.trial == 12
    np.testing.assert_array_equal(learner.input, res.next_input)
    np.testing.assert_array_equal(learner.max_abs_error, res.max_abs_error)


def test_divergence_is_an_error_not_nan(link):
    # an exploding linear plant: x(k+1) = 1e3 x(k)
    plant = ilc.LinearTimeVarying(np.array([[1e3]]), np.array([[1.0]]), np.array([[1.0]]))
    run = ilc.LearningRun(plant, ilc.LearningLaw([[1.0]]), np.ones((1, 200)), np.array([1.0]), trials=3)
    with pytest.raises(ilc.DivergenceError) as info:
        run.run()
    assert info.value.trial == 0 and info.value.completed == 0 and info.value.step > 0
