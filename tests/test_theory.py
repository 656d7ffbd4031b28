"""The theory toolkit against hand computations, numpy and simulation."""

import dataclasses
import math
import warnings

import numpy as np
import pytest

import ilc
from ilc import theory
import numpy_reference as ref

REL = 1e-12


def numpy_bounds(c, alpha):
    """Eqs. (6), (13)-(20) from the constants, in numpy (docs/maths.md and docs/theory.md)."""
    h1 = c["c_f"] + c["b_ud"] * c["c_B"]
    h2 = c["b_L"] * c["b_A"] * h1
    b1 = c["b_L"] * (c["b_A"] * c["b_w"] + c["b_v"])
    s = (1 - (h1 / alpha) ** c["n"]) / (alpha - h1)
    rho_hat = c["rho"] + h2 * c["b_B"] * s
    eps = b1 + h2 * c["b_x0"] + h2 * c["b_w"] * s
    du = eps / (1 - rho_hat)
    dx = c["b_B"] * s * eps / (1 - rho_hat) + c["b_w"] * s + c["b_x0"]
    dy = c["b_A"] * dx + c["b_v"]
    return dict(h1=h1, h2=h2, b1=b1, s=s, rho_hat=rho_hat, eps=eps, du=du, dx=dx, dy=dy)


def link_jacobian(prm, x1):
    n, dt = prm["n"], prm["dt"]
    J = prm["Jm"] + prm["Jl"] / n**2
    Bt = prm["Bm"] + prm["Bl"] / n**2
    return np.array([[1.0, dt], [-dt / J * prm["M"] * prm["g"] * prm["l"] / n**2 * np.cos(x1 / n), 1 - dt * Bt / J]])


def link_inverse(prm, y_d):
    """u_d by inverting the Euler model by hand: x_d = n y_d, u from the rate equation."""
    n, dt = prm["n"], prm["dt"]
    J = prm["Jm"] + prm["Jl"] / n**2
    Bt = prm["Bm"] + prm["Bl"] / n**2
    x = n * y_d
    return J / dt * (x[1, 1:] - x[1, :-1]) + Bt * x[1, :-1] + prm["M"] * prm["g"] * prm["l"] / n * np.sin(x[0, :-1] / n)


def test_single_link_constants_are_the_closed_forms(link, link_params):
    y_d, x0 = link.reference()
    law = ilc.LearningLaw([[2.0, 2.0]])
    dist = ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3)
    c, inv, cond = theory.proof_constants(link, law, y_d, x0, dist)
    assert c.exact and cond.exact
    J = link.inertia
    assert c.b_L == pytest.approx(math.sqrt(8), rel=REL)
    assert c.b_A == pytest.approx(1 / link.n, rel=REL)
    assert c.b_B == pytest.approx(link.dt / J, rel=REL)
    assert c.c_B == 0.0
    # c_f = sup_x ||df/dx||: over cos(x1/n) in [-1, 1], on a fine grid that includes the ends
    grid = np.linspace(-np.pi, np.pi, 4001) * link.n
    c_f = max(np.linalg.norm(link_jacobian(link_params, x1), 2) for x1 in grid)
    assert c.c_f == pytest.approx(c_f, rel=REL)
    # and it is a Lipschitz constant: no pair of states does better
    rng = np.random.default_rng(0)
    f = lambda x: ref.single_link_step(link_params, x, np.zeros(1))  # noqa: E731
    for _ in range(2000):
        a, b = rng.normal(scale=20, size=(2, 2))
        assert np.linalg.norm(f(a) - f(b)) <= c.c_f * np.linalg.norm(a - b) * (1 + 1e-12)
    u_d = link_inverse(link_params, y_d)
    np.testing.assert_allclose(inv.u[0], u_d, rtol=1e-10, atol=1e-12)
    assert c.b_ud == pytest.approx(np.abs(u_d).max(), rel=1e-10)
    assert inv.reachable() and inv.max_residual < 1e-14
    assert (c.b_w, c.b_v, c.b_x0, c.n) == (1e-3, 1e-4, 1e-3, 60)
    assert c.rho == pytest.approx(7 / 17, rel=REL)


def test_bounds_follow_from_the_constants(link):
    y_d, x0 = link.reference()
    c, _, _ = theory.proof_constants(link, ilc.LearningLaw([[2.0, 2.0]]), y_d, x0, ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3))
    d = dataclasses.asdict(c)
    b = c.bounds()
    mine = numpy_bounds(d, b.alpha)
    for key, name in (("h1", "h1"), ("h2", "h2"), ("b1", "b1"), ("s", "s"), ("rho_hat", "rho_hat"), ("eps", "eps"),
                      ("du", "bound_du_alpha"), ("dx", "bound_dx_alpha"), ("dy", "bound_dy_alpha")):
        assert getattr(b, name) == pytest.approx(mine[key], rel=1e-11), name
    assert b.bound_dy_sup == pytest.approx(mine["dy"] * b.alpha**60, rel=1e-11)
    assert b.rho_hat < 1 and b.alpha > max(1, b.h1)
    # alpha_min: rho_hat reaches 1 there
    assert numpy_bounds(d, b.alpha_min * (1 + 1e-9))["rho_hat"] < 1 < numpy_bounds(d, b.alpha_min * (1 - 1e-9))["rho_hat"]
    # alpha_best minimises alpha^n * bound (20) locally
    cost = lambda a: a**60 * numpy_bounds(d, a)["dy"]  # noqa: E731
    assert cost(b.alpha) <= cost(b.alpha * 1.01) and cost(b.alpha) <= cost(b.alpha * 0.999)
    # at a chosen alpha
    b3 = c.bounds(3.0)
    assert b3.alpha == 3.0 and b3.rho_hat == pytest.approx(numpy_bounds(d, 3.0)["rho_hat"], rel=1e-12)
    with pytest.raises(ilc.ParameterError, match="alpha"):
        c.bounds(1.5)


def test_condition_failure_warns_and_gives_no_bound(link):
    y_d, x0 = link.reference()
    bad = ilc.LearningLaw([[2.0, 10.0]])  # |1 - 10 dt / (n J)| = 1.94
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = theory.analyze(link, bad, y_d, x0)
    messages = [str(w.message) for w in caught if issubclass(w.category, theory.ConditionWarning)]
    assert any("condition (4) fails" in msg for msg in messages) and any("no bound" in msg for msg in messages)
    assert report.bounds is None and report.constants.rho == pytest.approx(abs(1 - 10 * 0.05 / 0.17), rel=REL)
    with pytest.raises(ilc.ParameterError, match="rho"):
        report.constants.bounds()


def test_rank_failure_is_an_error():
    # y = position only of a double integrator: C B = 0, relative degree two (A3 fails)
    plant = ilc.LinearTimeVarying([[1.0, 0.1], [0.0, 1.0]], [[0.0], [0.1]], [[1.0, 0.0]])
    with pytest.raises(ilc.ParameterError, match="A3"):
        theory.invert_reference(plant, np.zeros((1, 11)), np.zeros(2))
    with pytest.raises(ilc.ParameterError, match="A3"):
        theory.inverse_gain(plant, np.zeros((2, 11)), 0.5)


def test_analyze_says_why_law_3_has_no_rest_point(link):
    """A gain with L A(k+1) B = 0 (L = [1, 0] reads only the angle, which u(k) does not
    move at k+1): law (3) has no rest point, and the report says so with
    law_rest_point's reason instead of leaving rest_point None silently; the paper's
    gain has one and no such line."""
    import warnings

    y, x0 = link.reference(horizon=60)
    blind = ilc.LearningLaw([[1.0, 0.0]])
    with pytest.raises(ilc.ParameterError) as raised:
        theory.law_rest_point(link, blind, y, x0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", theory.ConditionWarning)  # rho = 1: no bounds, warned
        report = theory.analyze(link, blind, y, x0, lifted_power=0)
    assert report.rest_point is None
    assert report.rest_point_failure == str(raised.value)
    assert "singular at k = 0" in report.rest_point_failure
    assert f"  law (3) has no rest point: {raised.value}" in report.lines()
    paper = theory.analyze(link, ilc.LearningLaw([[2.0, 2.0]]), y, x0, lifted_power=0)
    assert paper.rest_point is not None and paper.rest_point_failure is None
    assert not any("no rest point" in line for line in paper.lines())


def test_unreachable_reference_floor_is_the_rest_point(link):
    # the analytic rate of (28) is not reachable by the Euler model (docs/theory.md, Reachability)
    k = np.arange(61)
    t = k * link.dt
    y = np.vstack([np.pi * t**2 / 6 - np.pi * t**3 / 27, np.pi * t / 3 - np.pi * t**2 / 9])
    x0 = link.n * y[:, 0]
    inv = theory.invert_reference(link, y, x0)
    assert not inv.reachable() and inv.max_residual > 1e-4
    law = ilc.LearningLaw([[2.0, 2.0]])
    rest = theory.law_rest_point(link, law, y, x0)
    res = ilc.LearningRun(link, law, y, x0, trials=400).run()
    # learning converges to the rest point of law (3): its error is the floor
    np.testing.assert_allclose(res.e[-1], rest.residual, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(res.next_input, rest.u, rtol=1e-8, atol=1e-12)
    assert rest.max_residual > 1e-4  # no number of trials removes it
    # with a reachable reference the rest point is u_d itself
    y_r, x0_r = link.reference()
    np.testing.assert_allclose(theory.law_rest_point(link, law, y_r, x0_r).u, theory.invert_reference(link, y_r, x0_r).u, rtol=1e-12)


def test_inverse_gain_gives_rho_one_minus_gamma(link):
    y_d, x0 = link.reference()
    for gamma in (0.3, 1.0, 1.6):
        law = theory.inverse_gain(link, link.n * y_d, gamma)
        assert law.time_varying and law.learning_gain.shape == (60, 1, 2)
        assert ilc.condition_rho(link, law, link.n * y_d).rho == pytest.approx(abs(1 - gamma), abs=1e-12)
    rng = np.random.default_rng(4)
    A, B, C = rng.normal(size=(3, 3)), rng.normal(size=(3, 2)), rng.normal(size=(3, 3))
    lin = ilc.LinearTimeVarying(A, B, C)
    law = theory.inverse_gain(lin, np.zeros((3, 11)), 0.4)
    assert ilc.condition_rho(lin, law, np.zeros((3, 11))).rho == pytest.approx(0.6, abs=1e-12)


def test_two_link_constants_are_labelled_estimates():
    arm = ilc.TwoLinkArm(dt=0.02)
    n = 50
    t = np.arange(n) * arm.dt
    u_d = np.vstack([np.sin(2 * t), 0.4 * np.sin(3 * t)])
    x0 = np.array([-np.pi / 2, 0.0, 0.0, 0.0])
    _, y_d = arm.rollout(x0, u_d)
    law = theory.inverse_gain(arm, arm.rollout(x0, u_d)[0], 0.15)
    c, inv, cond = theory.proof_constants(arm, law, y_d, x0)
    assert not c.exact
    assert isinstance(cond, theory.RegionCondition) or not cond.exact
    np.testing.assert_allclose(inv.u, u_d, rtol=1e-9, atol=1e-12)
    # the estimate of c_f is at least the local stretch of f between nearby states in the box
    prm = dataclasses.asdict(arm)
    rng = np.random.default_rng(1)
    for _ in range(200):
        a = inv.x[:, rng.integers(n)]
        b = a + 1e-4 * rng.normal(size=4)
        fa, fb = (ref.two_link_step(prm, z, np.zeros(2)) for z in (a, b))
        assert np.linalg.norm(fa - fb) <= c.c_f * np.linalg.norm(a - b) * (1 + 1e-3)


# ---------------------------------------------------------------- bounds against simulation


def _random_ltv(rng):
    p = int(rng.integers(1, 5))
    r = int(rng.integers(1, p + 1))
    m = int(rng.integers(r, p + 1))
    n = int(rng.integers(5, 25))
    A = rng.normal(size=(n, p, p))
    A *= rng.uniform(0.2, 1.1) / np.linalg.norm(A, 2, axis=(1, 2))[:, None, None]
    B = rng.normal(size=(n, p, r))
    C = rng.normal(size=(n + 1, m, p))
    plant = ilc.LinearTimeVarying(A, B, C)
    x0 = rng.normal(size=p)
    u_d = rng.normal(size=(r, n))
    x_d, y_d = plant.rollout(x0, u_d)
    gamma = rng.uniform(0.5, 1.3)
    law = theory.inverse_gain(plant, x_d, gamma)
    return plant, law, y_d, x0


def _random_link(rng):
    plant = ilc.SingleLink(n=rng.uniform(3, 30), Jm=rng.uniform(1e-3, 0.05), Jl=rng.uniform(0.05, 2), Bm=rng.uniform(0.05, 1),
                           Bl=rng.uniform(0, 5), M=rng.uniform(0, 3), l=rng.uniform(0, 0.5), dt=rng.uniform(0.01, 0.05))
    n = int(rng.integers(10, 40))
    y_d, x0 = plant.reference(n, rng.uniform(0.2, 2.0))
    # the rate gain that gives rho = |1 - gamma|, and some angle gain
    gamma = rng.uniform(0.5, 1.3)
    l_rate = gamma * plant.n * plant.inertia / plant.dt
    law = ilc.LearningLaw([[rng.uniform(0, 0.2) * l_rate, l_rate]])
    return plant, law, y_d, x0


@pytest.mark.parametrize("make", [_random_ltv, _random_link], ids=["linear_time_varying", "single_link"])
def test_bounds_hold_in_simulation(make):
    """Every trial obeys the proof's inequalities (12), (17), (19); the limsup of the
    measured alpha-norms stays under (15), (18), (20); without disturbances all go to 0."""
    rng = np.random.default_rng(2024)
    cases = violations = 0
    while cases < 600:
        plant, law, y_d, x0 = make(rng)
        b_w, b_v, b_x0 = rng.uniform(0, 1e-2, size=3) * (rng.random(3) < 0.8)
        dist = ilc.Disturbance(b_w=b_w, b_v=b_v, b_x0=b_x0, seed=int(rng.integers(2**32)))
        c, inv, _ = theory.proof_constants(plant, law, y_d, x0, dist)
        if not c.rho < 1:
            continue
        try:
            b = c.bounds()
        except ilc.ParameterError:
            continue  # rho_hat >= 1 for every alpha: the theorem gives nothing to check
        cases += 1
        T = 150
        # (the bounds hold in every trial, whatever transient comes first: not predicted)
        res = ilc.LearningRun(plant, law, y_d, x0, trials=T, disturbance=dist, transient_warning=None).run()
        m = theory.measured_alpha_norms(res, inv, b.alpha)
        du, dx, dy = m["du_alpha"], m["dx_alpha"], m["dy_alpha"]
        tol = 1e-9 * (1 + du[0])
        # (12): ||du_{i+1}|| <= rho_hat ||du_i|| + eps, every trial
        violations += int(np.sum(du[1:] > b.rho_hat * du[:-1] + b.eps + tol))
        # (17) and (19) in every trial
        violations += int(np.sum(dx > b.s * c.b_B * du + c.b_w * b.s + c.b_x0 + tol))
        violations += int(np.sum(dy > c.b_A * dx + c.b_v + tol))
        # limsup: the last quarter, allowing the decayed transient rho_hat^i ||du_0||
        i0 = 3 * T // 4
        transient = b.rho_hat**i0 * du[0]
        violations += int(du[i0:].max() > b.bound_du_alpha + transient + tol)
        violations += int(dx[i0:].max() > b.bound_dx_alpha + b.s * c.b_B * transient + tol)
        violations += int(dy[i0:].max() > b.bound_dy_alpha + c.b_A * b.s * c.b_B * transient + tol)
    assert cases >= 600 and violations == 0


@pytest.mark.parametrize("make", [_random_ltv, _random_link], ids=["linear_time_varying", "single_link"])
def test_errors_vanish_without_disturbance(make):
    rng = np.random.default_rng(7)
    for _ in range(100):
        plant, law, y_d, x0 = make(rng)
        c, inv, _ = theory.proof_constants(plant, law, y_d, x0)
        b = c.bounds()
        assert b.eps == 0 and b.bound_du_alpha == b.bound_dx_alpha == b.bound_dy_alpha == 0
        # (the transient some of these random plants go through before the errors
        # vanish is not what this test checks: no prediction, no TransientWarning)
        res = ilc.LearningRun(plant, law, y_d, x0, trials=300, transient_warning=None).run()
        m = theory.measured_alpha_norms(res, inv, b.alpha)
        scale = 1 + max(np.abs(inv.u).max(), np.abs(inv.x).max())
        for key in ("du_alpha", "dx_alpha", "dy_alpha"):
            assert m[key][-1] <= 1e-9 * scale, key


# ---------------------------------------------------------------- lifted view


def dense_lifted(F, G, H, L):
    """P (n m x n r) from F_k, G_k, H_{k+1} (lists), and M = I - blockdiag(L) P."""
    n = len(F)
    p, r = G[0].shape
    m = H[0].shape[0]
    P = np.zeros((n * m, n * r))
    for j in range(n):
        # response to du(j): dx(j+1) = G_j, then propagated
        dx = G[j]
        for k in range(j, n):
            P[k * m:(k + 1) * m, j * r:(j + 1) * r] = H[k] @ dx
            if k + 1 < n:
                dx = F[k + 1] @ dx
    Lb = np.zeros((n * r, n * m))
    for k in range(n):
        Lb[k * r:(k + 1) * r, k * m:(k + 1) * m] = L[k]
    return P, np.eye(n * r) - Lb @ P


def _link_lifted(link, link_params, n=25):
    y_d, x0 = link.reference(n)
    inv = theory.invert_reference(link, y_d, x0)
    law = ilc.LearningLaw([[2.0, 2.0]])
    F = [link_jacobian(link_params, inv.x[0, k]) for k in range(n)]
    G = [np.array([[0.0], [link.dt / link.inertia]])] * n
    H = [np.eye(2) / link.n] * n
    return inv, law, dense_lifted(F, G, H, [law.learning_gain] * n)


def test_lifted_products_match_dense_matrix(link, link_params):
    from ilc import _core

    inv, law, (P, M) = _link_lifted(link, link_params)
    n = inv.u.shape[1]
    args = (link._native(), np.ascontiguousarray(inv.x.T), np.ascontiguousarray(inv.u.T), law.checked_gain(n))
    rng = np.random.default_rng(3)
    v, w = rng.normal(size=n), rng.normal(size=2 * n)
    np.testing.assert_allclose(_core.lifted_apply(*args, "P", v), P @ v, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(_core.lifted_apply(*args, "PT", w), P.T @ w, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(_core.lifted_apply(*args, "M", v), M @ v, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(_core.lifted_apply(*args, "MT", v), M.T @ v, rtol=1e-12, atol=1e-13)


def test_lifted_analysis_matches_dense_norms(link, link_params):
    inv, law, (P, M) = _link_lifted(link, link_params)
    rep = theory.lifted_analysis(link, law, inv.x, inv.u, max_power=12, iterations=400)
    dense = np.array([np.linalg.norm(np.linalg.matrix_power(M, j), 2) for j in range(13)])
    # lower bounds at every power, the Lanczos estimate (exact here) where they peak
    assert np.all(rep.power_norms <= dense * (1 + 1e-9))
    assert rep.peak_power == np.argmax(dense) == 0 and rep.peak_norm == 1.0   # monotone: no transient
    assert np.all(rep.power_norms >= 0.7 * dense)   # 0.74 at j = 12 (eight directions, no Lanczos past j = 1)
    assert rep.sigma_max == pytest.approx(dense[1], rel=1e-6)
    assert rep.spectral_radius == pytest.approx(np.abs(np.linalg.eigvals(M)).max(), rel=1e-9)
    assert rep.spectral_radius == pytest.approx(7 / 17, rel=1e-12)  # the diagonal blocks: condition (4)
    assert rep.peak_norm == pytest.approx(max(dense), rel=1e-6)


def _dense_m(plant, law, n):
    from ilc import _core

    p, r, _ = plant.dims
    args = (plant._native(), np.zeros((n + 1, p)), np.zeros((n, r)), law.checked_gain(n))
    return np.column_stack([_core.lifted_apply(*args, "M", e) for e in np.eye(n * r)])


def test_lifted_peak_is_the_dense_peak_on_random_plants():
    # The transient's peak max_j ||M^j||_2 against numpy's norms of the dense powers, on
    # plants whose transients peak from j = 1 to past 30 (up to 1e18): the bounds never
    # exceed the dense norms, and at the peak the Lanczos estimate reaches them.
    rng = np.random.default_rng(0)
    for _ in range(12):
        n, p, r = int(rng.integers(10, 50)), int(rng.integers(1, 5)), int(rng.integers(1, 3))
        A = np.eye(p) * rng.uniform(0.5, 1.05) + 0.3 * rng.normal(size=(p, p)) / np.sqrt(p)
        B, C = rng.normal(size=(p, r)), rng.normal(size=(r, p))
        plant, law = ilc.LinearTimeVarying(A, B, C), ilc.LearningLaw(rng.uniform(0.2, 1.5) * np.linalg.pinv(C @ B))
        M = _dense_m(plant, law, n)
        dense = np.array([np.linalg.norm(np.linalg.matrix_power(M, j), 2) for j in range(41)])
        rep = theory.lifted_analysis(plant, law, np.zeros((p, n + 1)), np.zeros((r, n)), max_power=40)
        assert np.all(rep.power_norms <= dense * (1 + 1e-9))
        assert rep.peak_norm == pytest.approx(dense.max(), rel=1e-6) and rep.peak_power == np.argmax(dense)


def test_lifted_bounds_after_a_huge_peak_stay_below_the_dense_norms():
    # Past a peak of 1e17, a block re-orthonormalised at every power (QR) reported
    # ||M^60|| = 3e19 where the dense power (checked in 60-digit arithmetic when this
    # test was written) has norm below 6e6; the directions followed one by one agree.
    rng = np.random.default_rng(0)
    for _ in range(11):   # the 11th plant of the sequence above, peaking at j = 26
        n, p, r = int(rng.integers(10, 60)), int(rng.integers(1, 5)), int(rng.integers(1, 3))
        A = np.eye(p) * rng.uniform(0.5, 1.05) + 0.3 * rng.normal(size=(p, p)) / np.sqrt(p)
        B, C = rng.normal(size=(p, r)), rng.normal(size=(r, p))
        g = rng.uniform(0.2, 1.5)
    plant, law = ilc.LinearTimeVarying(A, B, C), ilc.LearningLaw(g * np.linalg.pinv(C @ B))
    M = _dense_m(plant, law, n)
    dense = np.array([np.linalg.norm(np.linalg.matrix_power(M, j), 2) for j in range(61)])
    rep = theory.lifted_analysis(plant, law, np.zeros((p, n + 1)), np.zeros((r, n)), max_power=60)
    assert dense.max() > 1e16 and dense[60] < 1e-9 * dense.max()
    assert np.all(rep.power_norms <= dense * (1 + 1e-9))
    assert rep.peak_power == np.argmax(dense) == 26


def test_lifted_prediction_is_exact_for_a_linear_plant():
    rng = np.random.default_rng(5)
    n, p, r, m = 30, 3, 1, 2
    A = 0.9 * np.eye(p) + 0.1 * rng.normal(size=(p, p))
    B, C = rng.normal(size=(p, r)), rng.normal(size=(m, p))
    plant = ilc.LinearTimeVarying(A, B, C)
    x0 = np.zeros(p)
    u_d = rng.normal(size=(r, n))
    x_d, y_d = plant.rollout(x0, u_d)
    law = ilc.LearningLaw(0.5 * np.linalg.pinv(C @ B))
    rep = theory.lifted_analysis(plant, law, x_d, u_d, max_power=20, initial_input_error=u_d)
    res = ilc.LearningRun(plant, law, y_d, x0, trials=21).run()
    actual = np.linalg.norm((u_d - res.u).reshape(21, -1), axis=1)
    np.testing.assert_allclose(rep.predicted_input_error, actual, rtol=1e-9, atol=1e-12)
    F, G, H = [A] * n, [B] * n, [C] * n
    _, M = dense_lifted(F, G, H, [law.learning_gain] * n)
    assert rep.spectral_radius == pytest.approx(np.abs(np.linalg.eigvals(M)).max(), rel=1e-9)


def test_lifted_runs_at_a_long_horizon(link):
    y_d, x0 = link.reference(horizon=10_000)
    inv = theory.invert_reference(link, y_d, x0)
    law = ilc.LearningLaw([[0.5, 0.5]])
    rep = theory.lifted_analysis(link, law, inv.x, inv.u, max_power=3, iterations=5)
    assert rep.power_norms.shape == (4,) and np.isfinite(rep.peak_norm)
    assert rep.spectral_radius == pytest.approx(abs(1 - 0.5 * link.dt / (link.n * link.inertia)), rel=1e-12)
