"""The test suite of IterativeLearningControl2.jl (its test/runtests.jl) re-run with ilc:
the flexible two-mass system in a PID loop, built with python-control (feedback, c2d)
as the Julia suite builds it with ControlSystemsBase, and the values the suite asserts
for the laws both libraries have, within the suite's tolerance (atol 1e-2). Conventions
are in docs/laws.md ("IterativeLearningControl2.jl's test suite").

The model-based and model-free laws give the suite's numbers to round-off (1e-12 here);
the two HeuristicILC cases (ilc.FilteredLaw) differ by 5e-3 and 6e-3, within the
tolerance, because ilc's input has n = N - 1 samples (u(n) moves no output) and the
inverse-model lead sees no error past the trial, where the Julia package filters an
N-th input sample and repeats the last unshifted one.

tests/julia_reference.py is a numpy replica of the Julia package's conventions; the
last test checks that it reproduces the asserted values too (to 1e-9), which pins those
conventions down independently of ilc.
"""

import numpy as np
import pytest

control = pytest.importorskip("control")

import ilc
import julia_reference as jr

TS = 0.02
T_END = 3 * np.pi


def double_mass(Jm=1.0, Jl=1.0, k=100.0, c0=1.0, c1=1.0, c2=1.0, outputs=(0,)):
    """The suite's double_mass_model: motor and load inertias with a flexible shaft;
    outputs picked from (motor position, motor velocity, load position, load velocity)."""
    A = np.array([[0, 1, 0, 0], [-k / Jm, -(c1 + c0) / Jm, k / Jm, c1 / Jm], [0, 0, 0, 1],
                  [k / Jl, c1 / Jl, -k / Jl, -(c1 + c2) / Jl]])
    B = np.array([[0], [1 / Jm], [0], [0]])
    return control.ss(A, B, np.eye(4)[list(outputs)], 0)


def controller():
    """pid(10, 1, 1, form=:series) * tf(1, [0.02, 1]) = 10 (s+1)^2 / s / (0.02 s + 1)."""
    s = control.tf("s")
    return 10 * (1 + 1 / s) * (s + 1) / (0.02 * s + 1)


def low_pass(tau):
    """c2d(tf(1, [tau, 1]), Ts) as lfilter coefficients."""
    return ilc.filter_coefficients(control.c2d(control.tf([1.0], [tau, 1.0]), TS))


def funnysin(t):
    x = np.sin(t)
    return np.sign(x) * ((np.abs(x) + 0.01) ** 0.2 - 0.01 ** 0.2)


@pytest.fixture(scope="module")
def siso():
    C = controller()
    G, Gact = double_mass(Jl=1.0), double_mass(Jl=1.5)  # the actual load is 50% heavier
    loops = {name: control.c2d(sys, TS) for name, sys in (
        ("Gr", control.feedback(G * C)), ("Gu", control.feedback(G, C)),
        ("Gract", control.feedback(Gact * C)), ("Guact", control.feedback(Gact, C)))}
    t = np.arange(0.0, T_END + 1e-12, TS)
    return loops, funnysin(t)[None, :]


def final_norms(plant, law, r, trials):
    result = ilc.LearningRun(plant, law, r, np.zeros(plant.dims[0]), trials=trials).run()
    return result.error_norm


def check(norms, asserted, atol):
    assert np.all(np.diff(norms) < 0), norms  # the suite's all(diff(norm.(sol.E)) .< 0)
    assert abs(norms[-1] - asserted) <= atol, (norms[-1], asserted)


def test_heuristic_ilc_on_the_reference(siso):
    """HeuristicILC(Q1, 0.5 inv(Gr), :ref): learning added to the loop's reference."""
    g, r = siso
    q_b, q_a = low_pass(0.05)
    law = ilc.FilteredLaw(inverse_gamma=0.5, model=ilc.parallel(g["Gr"], r), q_b=q_b, q_a=q_a)
    check(final_norms(ilc.parallel(g["Gract"], r), law, r, 5), 0.6358364794186305, 1e-2)


def test_heuristic_ilc_on_the_input(siso):
    """HeuristicILC(Q3, 0.5 inv(Gu), :input): learning added to the plant input."""
    g, r = siso
    q_b, q_a = low_pass(0.1)
    law = ilc.FilteredLaw(inverse_gamma=0.5, model=ilc.serial(g["Gr"], g["Gu"], r), q_b=q_b, q_a=q_a)
    check(final_norms(ilc.serial(g["Gract"], g["Guact"], r), law, r, 5), 1.416392979780404, 1e-2)


def test_optimization_ilc(siso):
    g, r = siso
    law = ilc.OptimizationLaw(rho=1e-5, lam=1e-4, model=ilc.serial(g["Gr"], g["Gu"], r))
    norms = final_norms(ilc.serial(g["Gract"], g["Guact"], r), law, r, 5)
    check(norms, 0.5615131021547797, 1e-2)
    assert abs(norms[-1] - 0.5615131021547797) < 1e-12


def test_model_free_ilc(siso):
    g, r = siso
    norms = final_norms(ilc.serial(g["Gract"], g["Guact"], r), ilc.ModelFreeLaw(alpha=1.0, beta=500.0), r, 10)
    check(norms, 0.9347317369952786, 1e-2)
    assert abs(norms[-1] - 0.9347317369952786) < 1e-12


def test_gradient_ilc(siso):
    g, r = siso
    law = ilc.GradientLaw(beta=500.0, model=ilc.serial(g["Gr"], g["Gu"], r))
    norms = final_norms(ilc.serial(g["Gract"], g["Guact"], r), law, r, 10)
    check(norms, 0.8851911872861579, 1e-2)
    assert abs(norms[-1] - 0.8851911872861579) < 1e-12


@pytest.fixture(scope="module")
def mimo():
    """The 'LTVSystem and MIMO' block: motor position and velocity as outputs, the
    controller [pid*filter 0] on the position only, r = [funnysin; centraldiff/Ts]."""
    c1 = control.ss(controller())
    C = control.ss(c1.A, np.hstack([c1.B, np.zeros_like(c1.B)]), c1.C, np.hstack([c1.D, [[0.0]]]))
    P = double_mass(Jl=1.0, outputs=(0, 1))
    Gr = control.c2d(control.feedback(P * C, np.eye(2)), TS)
    Gu = control.c2d(control.feedback(P, C), TS)
    t = np.arange(0.0, T_END + 1e-12, TS)
    r1 = funnysin(t)
    d = np.diff(r1) / 2
    central = np.concatenate([[d[0]], d]) + np.concatenate([d, [d[-1]]])
    return Gr, Gu, np.vstack([r1, central / TS])


def test_mimo_optimization_ilc(mimo):
    Gr, Gu, r = mimo
    norms = final_norms(ilc.serial(Gr, Gu, r), ilc.OptimizationLaw(rho=1e-5, lam=1e-4), r, 5)
    check(norms, 4.906366002179874, 1e-2)
    assert abs(norms[-1] - 4.906366002179874) < 1e-12


def test_mimo_model_free_and_gradient_on_the_reference_loop(mimo):
    Gr, _, r = mimo
    norms = final_norms(ilc.serial(Gr, Gr, r), ilc.ModelFreeLaw(alpha=1.0, beta=1.0), r, 10)
    check(norms, 7.7459826918966925, 1e-2)
    assert abs(norms[-1] - 7.7459826918966925) < 1e-11
    norms = final_norms(ilc.serial(Gr, Gr, r), ilc.GradientLaw(beta=1e-2), r, 10)
    check(norms, 6.181388606199837, 1e-2)
    assert abs(norms[-1] - 6.181388606199837) < 1e-11


def test_constrained_ilc(siso):
    """ConstrainedILC(; Q = 1000, R = 0.001, U: |a| <= 25, Y: |y| <= 1.1, α = 1) on a
    square-wave reference, model = plant: ilc.ConstrainedLaw with s_weight = R (Julia's R
    penalises the input itself) and step = α / 2. The suite asserts 4.4544077312015835
    (atol 1e-1, from Ipopt); the exact QP (the numpy replica, quadprog) gives
    4.454407764; ilc (Clarabel) agrees with it to 2.4e-10 in the last trial (1.1e-8 in
    the second)."""
    g, r = siso
    r = np.sign(r)
    law = ilc.ConstrainedLaw(q_weight=1000.0, r_weight=0.0, s_weight=1e-3, step=0.5, u_min=-25.0, u_max=25.0, y_min=-1.1, y_max=1.1)
    plant = ilc.serial(g["Gr"], g["Gu"], r)
    result = ilc.LearningRun(plant, law, r, np.zeros(plant.dims[0]), trials=5, keep_history=True).run()
    check(result.error_norm, 4.4544077312015835, 1e-1)
    assert abs(result.error_norm[-1] - 4.4544077312015835) < 1e-6
    b = jr.siso_benchmark()
    exact = jr.constrained_ilc(b.model, b.model, np.sign(b.r), 1000 * np.eye(1), 1e-3 * np.eye(1), (-25.0, 25.0), (-1.1, 1.1), 1.0)[0]
    assert np.max(np.abs(np.array(result.error_norm) - exact)) < 1e-7
    assert np.max(np.abs(result.u)) <= 25.0
    assert np.max(np.abs(result.y[1:, :, 1:])) <= 1.1 + 1e-8  # from the second trial on, as the suite's docs say


#: The values runtests.jl asserts (norm(sol.E[end])).
ASSERTED = {
    "heuristic_ref": 0.6358364794186305, "optimization": 0.5615131021547797, "heuristic_input": 1.416392979780404,
    "model_free": 0.9347317369952786, "gradient": 0.8851911872861579, "mimo_optimization": 4.906366002179874,
    "mimo_model_free": 7.7459826918966925, "mimo_gradient": 6.181388606199837, "constrained": 4.4544077312015835,
}


def test_the_numpy_replica_of_the_julia_conventions_reproduces_the_suite():
    results = jr.run_suite()
    assert set(results) == set(ASSERTED)
    for name, norms in results.items():
        assert np.all(np.diff(norms) < 0), name
        # The suite's constrained value came from Ipopt (interior point, tolerance 1e-8);
        # the replica's QP is solved exactly by quadprog.
        tol = 1e-7 if name == "constrained" else 1e-9
        assert abs(norms[-1] - ASSERTED[name]) < tol, (name, norms[-1], ASSERTED[name])
