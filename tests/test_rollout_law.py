"""The rollout and law (3) against the independent numpy implementation and hand
computations."""

import dataclasses

import numpy as np
import pytest

import ilc
import numpy_reference as ref

RTOL = 1e-12


def test_single_link_rollout_matches_numpy_loop(link, link_fns):
    rng = np.random.default_rng(1)
    n = 60
    u = rng.normal(size=(1, n))
    w = 1e-2 * rng.normal(size=(2, n))
    v = 1e-2 * rng.normal(size=(2, n + 1))
    x0 = np.array([0.1, -0.2])
    x, y = link.rollout(x0, u, w, v)
    xr, yr = ref.rollout(*link_fns, x0, u, w, v)
    assert x.shape == (2, n + 1) and y.shape == (2, n + 1)
    np.testing.assert_allclose(x, xr, rtol=RTOL, atol=1e-14)
    np.testing.assert_allclose(y, yr, rtol=RTOL, atol=1e-14)


def test_single_link_first_step_by_hand():
    # x(1) = (x1 + dt x2, x2 + dt/J (-Bt x2 - Mgl/n sin(x1/n)) + dt/J u), eqs. (23)-(24)
    p = ilc.SingleLink(n=2.0, Jm=0.5, Jl=2.0, Bm=1.0, Bl=4.0, M=1.0, g=10.0, l=0.5, dt=0.1)
    # J = 0.5 + 2/4 = 1, Bt = 1 + 4/4 = 2, Mgl/n = 2.5
    x, y = p.rollout([0.0, 1.0], [[3.0]])
    assert x[0, 1] == pytest.approx(0.1, rel=1e-15)
    assert x[1, 1] == pytest.approx(1.0 + 0.1 * (-2.0 * 1.0 - 0.0) + 0.1 * 3.0, rel=1e-15)
    np.testing.assert_allclose(y, x / 2.0, rtol=1e-15)


def test_linear_time_varying_rollout_matches_numpy_loop():
    rng = np.random.default_rng(2)
    n, p, r, m = 25, 3, 2, 2
    A = 0.3 * rng.normal(size=(n, p, p)) + np.eye(p)
    B = rng.normal(size=(n, p, r))
    C = rng.normal(size=(n + 1, m, p))
    plant = ilc.LinearTimeVarying(A, B, C)
    assert plant.dims == (p, r, m) and plant.max_horizon == n
    u = rng.normal(size=(r, n))
    w = rng.normal(size=(p, n))
    x0 = rng.normal(size=p)
    x, y = plant.rollout(x0, u, w)
    xr, yr = ref.rollout(lambda k, x, u: A[k] @ x + B[k] @ u, lambda k, x: C[k] @ x, x0, u, w)
    np.testing.assert_allclose(x, xr, rtol=RTOL, atol=1e-12)
    np.testing.assert_allclose(y, yr, rtol=RTOL, atol=1e-12)
    with pytest.raises(ilc.ParameterError, match="horizon"):
        plant.rollout(x0, rng.normal(size=(r, n + 1)))


def test_two_link_arm_rollout_matches_numpy_loop():
    arm = ilc.TwoLinkArm()
    prm = dataclasses.asdict(arm)
    rng = np.random.default_rng(3)
    n = 100
    u = rng.normal(size=(2, n))
    x0 = np.array([0.3, -0.4, 0.1, 0.2])
    x, y = arm.rollout(x0, u)
    xr, _ = ref.rollout(lambda k, x, u: ref.two_link_step(prm, x, u), lambda k, x: x, x0, u)
    np.testing.assert_allclose(x, xr, rtol=1e-11, atol=1e-12)
    np.testing.assert_array_equal(y, x)
    # B(x) = (0, dt M(q)^-1)
    Bx = arm.input_matrix(0, x0)
    assert Bx.shape == (4, 2) and np.all(Bx[:2] == 0)
    Bnum = np.stack([ref.two_link_step(prm, x0, e) - ref.two_link_step(prm, x0, np.zeros(2)) for e in np.eye(2)], axis=1)
    np.testing.assert_allclose(Bx, Bnum, rtol=1e-10, atol=1e-12)


def test_law_by_hand():
    law = ilc.LearningLaw([[2.0, 3.0]])
    u = np.array([[1.0, 2.0, 3.0]])
    e = np.array([[10.0, 1.0, 2.0, 3.0], [20.0, 4.0, 5.0, 6.0]])
    # u(k) + 2 e1(k+1) + 3 e2(k+1); e(0) = (10, 20) is never used
    np.testing.assert_array_equal(law.update(u, e), [[1 + 2 + 12, 2 + 4 + 15, 3 + 6 + 18]])


def test_time_varying_law_by_hand():
    L = np.array([[[1.0, 0.0]], [[0.0, 1.0]], [[2.0, -1.0]]])
    law = ilc.LearningLaw(L)
    assert law.time_varying
    u = np.zeros((1, 3))
    e = np.array([[9.0, 1.0, 2.0, 3.0], [9.0, 4.0, 5.0, 6.0]])
    np.testing.assert_array_equal(law.update(u, e), [[1.0, 5.0, 0.0]])
    np.testing.assert_array_equal(law.update(u, e), ref.update(L, u, e))


def test_alpha_norm_by_hand():
    # sup_k q(k) alpha^-k: (0, 2/2, 4/4) -> 1
    assert ilc.alpha_norm([0.0, 2.0, 4.0], 2.0) == 1.0
    z = np.array([[3.0, 0.0, 0.0], [4.0, 0.0, 8.0]])  # ||z(k)|| = 5, 0, 8
    assert ilc.alpha_norm(z, 2.0) == 5.0
    assert ilc.sup_norm(z) == 8.0
    # ||q||_alpha <= ||q||_inf <= alpha^n ||q||_alpha
    q = np.abs(np.random.default_rng(0).normal(size=61))
    a = ilc.alpha_norm(q, 1.05)
    assert a <= q.max() <= 1.05**60 * a
    with pytest.raises(ilc.ParameterError, match="alpha"):
        ilc.alpha_norm(q, 0.5)


def test_condition_single_link_closed_form(link):
    law = ilc.LearningLaw([[2.0, 2.0]])
    y, x0 = link.reference()
    report = ilc.condition_rho(link, law, link.n * y)
    closed = abs(1 - 2.0 * link.dt / (link.n * link.inertia))
    assert report.exact
    assert report.rho == pytest.approx(closed, rel=1e-14)
    assert report.rho == pytest.approx(7 / 17, rel=1e-14)
    # A(k+1) B = (0, dt/(n J)): its only singular value
    assert report.min_singular_value == pytest.approx(link.dt / (link.n * link.inertia), rel=1e-14)
    # the position gain does not enter condition (4) (docs/maths.md, condition (4) for the single link)
    assert ilc.condition_rho(link, ilc.LearningLaw([[50.0, 2.0]]), link.n * y).rho == pytest.approx(closed, rel=1e-14)
    assert ilc.condition_rho(link, ilc.LearningLaw([[2.0, 10.0]]), link.n * y).rho > 1


def test_the_core_reads_arrays_of_every_memory_order_alike():
    # The core copies its arrays in C order; a Fortran-ordered matrix (the `.T` views the
    # Python side passes as time-major) is copied as a transpose, other strides
    # element by element: the same values in each case, bit for bit.
    from ilc import _core

    arm = ilc.TwoLinkArm()
    u = np.random.default_rng(5).normal(size=(40, 2))  # time-major (n, r)
    x0 = np.array([0.1, -0.2, 0.0, 0.3])
    want = _core.rollout(arm._native(), x0, np.ascontiguousarray(u))
    for same in (np.asfortranarray(u), u.T.copy().T, np.ascontiguousarray(u[::-1])[::-1], np.repeat(u, 2, axis=0)[::2]):
        assert not same.flags.c_contiguous
        got = _core.rollout(arm._native(), x0, same)
        assert all(np.array_equal(a, b) for a, b in zip(got, want))
    # and the run's y_d, passed as reference.T, against a C-ordered copy of it
    link = ilc.SingleLink()
    y_d, xd0 = link.reference(horizon=30)
    runs = [ilc.LearningRun(link, ilc.LearningLaw([[2.0, 2.0]]), r, xd0, trials=3, transient_warning=None).run()
            for r in (y_d, np.asfortranarray(y_d))]
    assert np.array_equal(runs[0].e, runs[1].e) and np.array_equal(runs[0].next_input, runs[1].next_input)
