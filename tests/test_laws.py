"""Every learning law against an independent numpy implementation of its formula with
lifted matrices (tests/numpy_laws.py): on linear plants to 1e-10 relative, and on the
paper's nonlinear single link, linearised along each trial, to 1e-9."""

import math

import numpy as np
import pytest
from scipy.signal import butter

import ilc
import numpy_laws as nl
import numpy_reference as ref

# A damped oscillator with an extra state: p = 3, r = 1, m = 1, relative degree 1.
A1 = np.array([[1.0, 0.1, 0.0], [-0.2, 0.95, 0.1], [0.0, 0.0, 0.9]])
B1 = np.array([[0.0], [0.1], [0.05]])
C1 = np.array([[1.0, 0.5, 0.0]])
# A MIMO plant: p = 4, r = 2, m = 2.
A2 = np.array([[0.9, 0.1, 0.0, 0.0], [-0.1, 0.9, 0.05, 0.0], [0.0, 0.0, 0.8, 0.2], [0.0, 0.1, -0.2, 0.85]])
B2 = np.array([[0.1, 0.0], [0.05, 0.02], [0.0, 0.1], [0.02, 0.05]])
C2 = np.array([[1.0, 0.0, 0.5, 0.0], [0.0, 1.0, 0.0, 0.3]])
N = 40
TRIALS = 5


def lti(A, B, C):
    return ilc.LinearTimeVarying(A=A, B=B, C=C)


def reference(m, n=N):
    k = np.arange(n + 1)
    return np.array([np.sin(0.15 * k * (j + 1)) * (1 - np.exp(-0.1 * k)) for j in range(m)])


def assert_close(ours, theirs, tol, what):
    scale = max(1.0, float(np.max(np.abs(theirs))))
    dev = float(np.max(np.abs(ours - theirs))) / scale
    assert dev <= tol, f"{what}: relative deviation {dev:.3e} > {tol:.0e}"


def compare_lti(law, step, plant_matrices, trials=TRIALS, tol=1e-10):
    """ilc's run of `law` on the LTI plant against numpy's `step(i, u, e, T)`."""
    A, B, C = plant_matrices
    p, r, m = A.shape[0], B.shape[1], C.shape[0]
    yd, x0 = reference(m), np.zeros(p)
    T = nl.lifted_lti(A, B, C, N)
    result = ilc.LearningRun(lti(A, B, C), law, yd, x0, trials=trials).run()
    us, es = nl.run(lambda i, u, e: step(i, u, e, T), lambda u: nl.simulate_lti(A, B, C, x0, u), np.zeros((r, N)), yd, trials)
    assert_close(result.u, us[:-1], tol, f"{law.kind}: inputs")
    assert_close(result.next_input, us[-1], tol, f"{law.kind}: next input")
    assert_close(result.e, es, tol, f"{law.kind}: errors")
    # the run's metrics from its own errors
    np.testing.assert_allclose(result.error_norm, np.linalg.norm(es.reshape(trials, -1), axis=1), rtol=1e-12)
    return result


SISO, MIMO = (A1, B1, C1), (A2, B2, C2)


@pytest.mark.parametrize("plant", [SISO, MIMO], ids=["siso", "mimo"])
def test_p_type_and_pd(plant):
    r, m = plant[1].shape[1], plant[2].shape[0]
    L = 0.5 * np.linalg.pinv(plant[2] @ plant[1])
    compare_lti(ilc.LearningLaw(L), lambda i, u, e, T: nl.p_type(u, e, L), plant)
    Ld = 0.2 * L
    compare_lti(ilc.PDLaw(L, Ld), lambda i, u, e, T: nl.pd(u, e, L, Ld), plant)
    # a time-varying gain
    Lk = np.array([L * (1 + 0.01 * k) for k in range(N)])
    compare_lti(ilc.LearningLaw(Lk), lambda i, u, e, T: nl.p_type(u, e, Lk), plant)


def test_relative_degree_two_is_found_and_used():
    # position output of a double integrator: C B = 0, C A B != 0
    A, B, C = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]]), np.array([[1.0, 0.0]])
    L = np.array([[0.5 / (C @ A @ B).item()]])
    result = compare_lti(ilc.LearningLaw(L), lambda i, u, e, T: nl.p_type(u, e, L, d=2), (A, B, C))
    # the last input moves nothing within the trial: it stays at u_0
    assert np.all(result.u[:, 0, -1] == 0.0)
    compare_lti(ilc.PDLaw(L, 0.3 * L), lambda i, u, e, T: nl.pd(u, e, L, 0.3 * L, d=2), (A, B, C))
    # the model-based laws need no d: T has it (a zero first row, a zero last column)
    compare_lti(ilc.InverseModelLaw(gamma=0.9), lambda i, u, e, T: nl.inverse(u, e, T, 0.9), (A, B, C))
    res = compare_lti(ilc.NormOptimalLaw(q_weight=1.0, r_weight=1e-6), lambda i, u, e, T: nl.norm_optimal(u, e, T, np.eye(1), 1e-6 * np.eye(1)), (A, B, C))
    assert np.all(np.diff(res.error_norm) < 0)
    # the same law pairing e(k+1) (a given relative degree 1) learns nothing: rho = 1
    with pytest.warns(ilc.theory.ConditionWarning, match="condition"):
        ilc.LearningRun(lti(A, B, C), ilc.LearningLaw(L, relative_degree=1), reference(1), np.zeros(2), trials=2)


@pytest.mark.parametrize("edge", ["zero", "pad"])
def test_filtered(edge):
    A, B, C = SISO
    G = np.array([[4.0]])
    q = butter(2, 0.2)
    law = ilc.FilteredLaw(learning_gain=G, lead=1, q_b=q[0], q_a=q[1], edge=edge)
    compare_lti(law, lambda i, u, e, T: nl.filtered(u, nl.lead(e, G, 1, N), q, edge), SISO)
    # a lead of 2 samples and a learning filter of each output
    lb, la = [0.5, 0.5], [1.0, -0.2]
    law = ilc.FilteredLaw(learning_gain=G, lead=2, l_b=lb, l_a=la, q_b=q[0], q_a=q[1], edge=edge)
    compare_lti(law, lambda i, u, e, T: nl.filtered(u, nl.lead(lfilter_rows(lb, la, e), G, 2, N), q, edge), SISO)
    # the deviation from u_0 filtered, from a nonzero u_0
    u0 = 0.3 * np.ones((1, N))
    law = ilc.FilteredLaw(learning_gain=G, q_b=q[0], q_a=q[1], edge=edge, filter_deviation=True)
    res = ilc.LearningRun(lti(A, B, C), law, reference(1), np.zeros(3), trials=3, u0=u0).run()
    us, _ = nl.run(lambda i, u, e: nl.filtered(u, nl.lead(e, G, 1, N), q, edge, baseline=u0),
                   lambda u: nl.simulate_lti(A, B, C, np.zeros(3), u), u0, reference(1), 3)
    assert_close(res.next_input, us[-1], 1e-10, "filter_deviation")


def lfilter_rows(b, a, e):
    from scipy.signal import lfilter

    return lfilter(b, a, e, axis=-1)


def test_filtered_with_the_inverse_of_a_model_and_a_butterworth_q():
    b, a = ilc.FilteredLaw(inverse_gamma=0.5, q_cutoff=2.0, q_order=3, dt=0.05).q_filter()
    sb, sa = butter(3, 2.0, fs=20.0)
    np.testing.assert_allclose(b, sb, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(a, sa, rtol=1e-12, atol=1e-15)
    for plant in (SISO, MIMO):
        law = ilc.FilteredLaw(inverse_gamma=0.5, q_cutoff=2.0, q_order=3, dt=0.05)
        compare_lti(law, lambda i, u, e, T: nl.filtered(u, 0.5 * (nl.inverse(u, e, T, 1.0) - u), (sb, sa), "zero"), plant)


@pytest.mark.parametrize("plant", [SISO, MIMO], ids=["siso", "mimo"])
def test_model_based_laws(plant):
    m = plant[2].shape[0]
    compare_lti(ilc.InverseModelLaw(gamma=0.7), lambda i, u, e, T: nl.inverse(u, e, T, 0.7), plant)
    Q = np.diag([1.0, 2.0][:m])
    compare_lti(ilc.GradientLaw(beta=2.0, q_weight=Q), lambda i, u, e, T: nl.gradient(u, e, T, 2.0, Q), plant)
    R = 0.01 * np.eye(plant[1].shape[1])
    compare_lti(ilc.NormOptimalLaw(q_weight=Q, r_weight=R), lambda i, u, e, T: nl.norm_optimal(u, e, T, Q, R), plant)
    compare_lti(ilc.NormOptimalLaw(q_weight=1.0, r_weight=0.1), lambda i, u, e, T: nl.norm_optimal(u, e, T, np.eye(m), 0.1 * np.eye(plant[1].shape[1])), plant)
    compare_lti(ilc.OptimizationLaw(rho=1e-3, lam=1e-2), lambda i, u, e, T: nl.optimization(u, e, T, 1e-3, 1e-2), plant)


def test_gradient_step_size_rule():
    A, B, C = SISO
    T = nl.lifted_lti(A, B, C, N)
    sigma = np.linalg.norm(T, 2)
    res = ilc.LearningRun(lti(A, B, C), ilc.GradientLaw(), reference(1), np.zeros(3), trials=2).run()
    # beta = 1/||T||^2, with ||T|| by power iteration (a lower estimate): recover it
    e0 = res.e[0]
    step = (res.u[1] - res.u[0]).ravel()
    beta = step @ (T.T @ e0[0, 1:]) / np.linalg.norm(T.T @ e0[0, 1:]) ** 2
    assert abs(beta * sigma**2 - 1.0) < 1e-6, beta * sigma**2


def test_norm_optimal_converges_monotonically():
    res = ilc.LearningRun(lti(*MIMO), ilc.NormOptimalLaw(q_weight=1.0, r_weight=1e-3), reference(2), np.zeros(4), trials=8).run()
    assert np.all(np.diff(res.error_norm) < 0)


def test_model_error_and_a_model_of_another_state_dimension():
    # the law's model is off by 20% in B; the plant learns with it
    A, B, C = SISO
    model = lti(A, 1.2 * B, C)
    Tm = nl.lifted_lti(A, 1.2 * B, C, N)
    law = ilc.NormOptimalLaw(q_weight=1.0, r_weight=1e-2, model=model)
    res = ilc.LearningRun(lti(A, B, C), law, reference(1), np.zeros(3), trials=4).run()
    us, _ = nl.run(lambda i, u, e: nl.norm_optimal(u, e, Tm, np.eye(1), 1e-2 * np.eye(1)),
                   lambda u: nl.simulate_lti(A, B, C, np.zeros(3), u), np.zeros((1, N)), reference(1), 4)
    assert_close(res.next_input, us[-1], 1e-10, "model error")
    # a model with 2 states needs its own x0
    small = lti(np.array([[0.9, 0.1], [0.0, 0.8]]), np.array([[0.0], [0.1]]), np.array([[1.0, 0.5]]))
    with pytest.raises(ilc.ParameterError, match="model x0"):
        ilc.LearningRun(lti(*SISO), ilc.InverseModelLaw(model=small), reference(1), np.zeros(3), trials=1).run()
    ilc.LearningRun(lti(*SISO), ilc.InverseModelLaw(model=small, model_x0=[0.0, 0.0]), reference(1), np.zeros(3), trials=2).run()
    with pytest.raises(ilc.DimensionError, match="model"):
        ilc.LearningRun(lti(*MIMO), ilc.InverseModelLaw(model=small, model_x0=[0.0, 0.0]), reference(2), np.zeros(4), trials=1)


def test_model_free_is_the_gradient_law_of_the_plant():
    A, B, C = SISO
    law = ilc.ModelFreeLaw(alpha=0.5, beta=2.0)
    res = compare_lti(law, lambda i, u, e, T: nl.gradient(u, e, T, 2.0, np.eye(1)), SISO)
    assert res.experiments == 3 * TRIALS
    with pytest.raises(ilc.DimensionError, match="as many inputs as outputs"):
        ilc.LearningRun(ilc.SingleLink(), law, *ilc.SingleLink().reference(20), trials=1)


# ------------------------------------------------------------------ the single link

PRM = dict(n=10.0, Jm=0.012, Jl=0.5, Bm=0.2, Bl=2.0, M=2.0, g=9.81, l=0.25, dt=0.05)


def link_rollout(x0, u):
    xs = [np.array(x0, float)]
    for k in range(u.shape[1]):
        xs.append(ref.single_link_step(PRM, xs[-1], u[:, k]))
    x = np.array(xs).T
    return x, x / PRM["n"]


def link_lifted(x0, u):
    """T of the single link linearised along its trial with input u: closed-form
    Jacobians of eqs. (23)-(24)."""
    n, dt = PRM["n"], PRM["dt"]
    J = PRM["Jm"] + PRM["Jl"] / n**2
    Bt = PRM["Bm"] + PRM["Bl"] / n**2
    c = dt / J * PRM["M"] * PRM["g"] * PRM["l"] / n
    x, _ = link_rollout(x0, u)
    F = [np.array([[1.0, dt], [-c / n * math.cos(x[0, k] / n), 1.0 - dt / J * Bt]]) for k in range(u.shape[1])]
    G = [np.array([[0.0], [dt / J]])] * u.shape[1]
    H = [np.eye(2) / n] * u.shape[1]
    return nl.lifted_along(F, G, H)


@pytest.mark.parametrize("name", ["inverse", "gradient", "norm_optimal", "optimization", "filtered", "pd"])
def test_laws_on_the_single_link(name):
    plant = ilc.SingleLink()
    yd, x0 = plant.reference(30)
    I2 = np.eye(2)
    cases = {
        "inverse": (ilc.InverseModelLaw(gamma=0.8), lambda u, e, T: nl.inverse(u, e, T, 0.8)),
        "gradient": (ilc.GradientLaw(beta=0.3), lambda u, e, T: nl.gradient(u, e, T, 0.3, I2)),
        "norm_optimal": (ilc.NormOptimalLaw(q_weight=1.0, r_weight=1e-4), lambda u, e, T: nl.norm_optimal(u, e, T, I2, 1e-4 * np.eye(1))),
        "optimization": (ilc.OptimizationLaw(rho=1e-5, lam=1e-4), lambda u, e, T: nl.optimization(u, e, T, 1e-5, 1e-4)),
        "filtered": (ilc.FilteredLaw(inverse_gamma=0.5, q_b=[0.2], q_a=[1.0, -0.8]),
                     lambda u, e, T: nl.filtered(u, 0.5 * (nl.inverse(u, e, T, 1.0) - u), ([0.2], [1.0, -0.8]), "zero")),
        "pd": (ilc.PDLaw([[2.0, 2.0]], [[0.5, 0.5]]), lambda u, e, T: nl.pd(u, e, np.array([[2.0, 2.0]]), np.array([[0.5, 0.5]]))),
    }
    law, step = cases[name]
    res = ilc.LearningRun(plant, law, yd, x0, trials=4).run()
    us, _ = nl.run(lambda i, u, e: step(u, e, link_lifted(x0, u)), lambda u: link_rollout(x0, u)[1], np.zeros((1, 30)), yd, 4)
    # numpy's sin is the C library's, ilc's within an ulp of it: agreement to rounding
    assert_close(res.next_input, us[-1], 1e-9, name)
    assert res.error_norm[-1] < res.error_norm[0]


def test_trial_by_trial_runs_any_law_as_the_learning_run_does():
    A, B, C = SISO
    plant, yd = lti(A, B, C), reference(1)
    for law in (ilc.FilteredLaw(learning_gain=[[4.0]], q_b=[0.3], q_a=[1.0, -0.7]), ilc.ModelFreeLaw(alpha=1.0, beta=1.5),
                ilc.NormOptimalLaw(q_weight=1.0, r_weight=1e-2, model=plant)):
        run = ilc.LearningRun(plant, law, yd, np.zeros(3), trials=4).run()
        learner = ilc.TrialByTrial(law, yd, u0=np.zeros((1, N)), x0=np.zeros(3))
        experiments = 0
        while learner.trial < 4:
            _, y = plant.rollout(np.zeros(3), learner.input)
            learner.record(y)
            experiments += 1
        assert experiments == run.experiments
        np.testing.assert_array_equal(learner.input, run.next_input)
        np.testing.assert_array_equal(learner.max_abs_error, run.max_abs_error)


def test_bad_law_arguments_are_named():
    with pytest.raises(ilc.ParameterError, match="learning_gain, inverse_gamma"):
        ilc.FilteredLaw()
    with pytest.raises(ilc.ParameterError, match="q_b, q_a"):
        ilc.FilteredLaw(learning_gain=[[1.0]], q_b=[1.0])
    with pytest.raises(ilc.ParameterError, match="edge"):
        ilc.FilteredLaw(learning_gain=[[1.0]], edge="mirror")
    with pytest.raises(ilc.ParameterError, match="q_cutoff"):
        ilc.LearningRun(lti(*SISO), ilc.FilteredLaw(learning_gain=[[1.0]], q_cutoff=30.0, dt=0.05), reference(1), np.zeros(3))
    with pytest.raises(ilc.ParameterError, match="dt"):
        ilc.LearningRun(lti(*SISO), ilc.FilteredLaw(learning_gain=[[1.0]], q_cutoff=3.0), reference(1), np.zeros(3))
    with pytest.raises(ilc.DimensionError, match="q_weight"):
        ilc.LearningRun(lti(*SISO), ilc.GradientLaw(q_weight=np.eye(2)), reference(1), np.zeros(3))
    with pytest.raises(ilc.ParameterError, match="r_weight"):
        ilc.LearningRun(lti(*SISO), ilc.NormOptimalLaw(r_weight=-np.eye(1)), reference(1), np.zeros(3)).run()
    with pytest.raises(ilc.ParameterError, match="beta"):
        ilc.GradientLaw(beta=0.0)
    with pytest.raises(ilc.DimensionError, match="gain_d"):
        ilc.LearningRun(lti(*SISO), ilc.PDLaw([[1.0]], [[1.0, 2.0]]), reference(1), np.zeros(3))
    with pytest.raises(ilc.ParameterError, match="model"):
        ilc.TrialByTrial(ilc.InverseModelLaw(), reference(1), u0=np.zeros((1, N)))


ALL_LAWS = {
    "p": ilc.LearningLaw([[0.5]]),
    "pd": ilc.PDLaw([[0.4]], [[0.1]]),
    "filtered": ilc.FilteredLaw(learning_gain=[[2.0]], q_b=[0.3], q_a=[1.0, -0.7]),
    "inverse": ilc.InverseModelLaw(gamma=0.5),
    "gradient": ilc.GradientLaw(beta=2.0),
    "norm_optimal": ilc.NormOptimalLaw(q_weight=1.0, r_weight=1e-2),
    "optimization": ilc.OptimizationLaw(rho=1e-3, lam=1e-2),
    "model_free": ilc.ModelFreeLaw(alpha=1.0, beta=2.0),
}


@pytest.mark.parametrize("name", list(ALL_LAWS))
def test_every_law_runs_in_batches_as_in_single_runs(name):
    law = ALL_LAWS[name]
    A, B, C = SISO
    plants = [lti(A * (1 - 0.01 * b), B, C) for b in range(5)]
    d = ilc.Disturbance(b_w=1e-4, b_v=1e-4, b_x0=1e-4, seed=3)
    batch = ilc.BatchRun(plants, law, reference(1), np.zeros(3), trials=4, disturbance=d).run()
    for b, plant in enumerate(plants):
        one = ilc.BatchRun(plant, law, reference(1), np.zeros(3), realizations=1, first_realization=b, trials=4, disturbance=d).run()
        np.testing.assert_array_equal(batch.max_abs_error[b], one.max_abs_error[0], err_msg=name)
        np.testing.assert_array_equal(batch.next_input[b], one.next_input[0], err_msg=name)
    # realization 0 of a batch is the single run with the batch's seed
    single = ilc.LearningRun(plants[0], law, reference(1), np.zeros(3), trials=4, disturbance=d).run()
    np.testing.assert_array_equal(batch.max_abs_error[0], single.max_abs_error)


def test_a_batch_stepped_elsewhere_runs_laws_that_need_the_whole_trial():
    A, B, C = SISO
    plant = lti(A, B, C)

    def f(X, k):
        return A @ X

    vectorized = ilc.VectorizedPlant(f, lambda X, k: B, lambda k: C, 3, 1, 1)
    for law in (ilc.FilteredLaw(learning_gain=[[2.0]], q_b=[0.3], q_a=[1.0, -0.7]), ilc.NormOptimalLaw(q_weight=1.0, r_weight=1e-2, model=plant)):
        stepped = ilc.BatchRun(vectorized, law, reference(1), np.zeros(3), realizations=3, trials=3).run()
        single = ilc.LearningRun(plant, law, reference(1), np.zeros(3), trials=3).run()
        np.testing.assert_allclose(stepped.next_input[2], single.next_input, rtol=1e-12, atol=1e-15)
    with pytest.raises(ilc.ParameterError, match="model"):
        ilc.BatchRun(vectorized, ilc.GradientLaw(beta=1.0), reference(1), np.zeros(3), realizations=2, trials=2).run()
    with pytest.raises(ilc.ParameterError, match="extra experiments"):
        ilc.BatchRun(vectorized, ilc.ModelFreeLaw(), reference(1), np.zeros(3), realizations=2, trials=2).run()


def test_logged_runs_of_a_law_with_extra_experiments_resume(tmp_path):
    A, B, C = SISO
    plant, law = lti(A, B, C), ilc.ModelFreeLaw(alpha=1.0, beta=2.0)
    d = ilc.Disturbance(b_v=1e-4, seed=5)
    whole = ilc.LearningRun(plant, law, reference(1), np.zeros(3), trials=6, disturbance=d).run()
    logged = ilc.LearningRun(plant, law, reference(1), np.zeros(3), trials=6, disturbance=d).run(log=tmp_path / "run")
    np.testing.assert_array_equal(logged.next_input, whole.next_input)
    # read back from the log (every trial complete there)
    resumed = ilc.LearningRun(plant, law, reference(1), np.zeros(3), trials=6, disturbance=d).run(log=tmp_path / "run", resume=True)
    np.testing.assert_array_equal(resumed.next_input, whole.next_input)
    np.testing.assert_array_equal(resumed.error_norm, whole.error_norm)
    assert resumed.experiments == whole.experiments == 18
    # on hardware: a trial is on disk once its extra experiments are in
    learner = ilc.TrialByTrial(law, reference(1), u0=np.zeros((1, N)), log=tmp_path / "machine")
    for _ in range(5):  # trial 0 and its two extra experiments, then trial 1 and its first
        learner.record(plant.rollout(np.zeros(3), learner.input)[1])
    assert (learner.trial, learner.experiment) == (1, 2)  # the second extra experiment is next
    again = ilc.TrialByTrial(law, reference(1), u0=np.zeros((1, N)), log=tmp_path / "machine")
    assert (again.trial, again.experiment) == (1, 0)  # trial 1 is run again from its start
    np.testing.assert_array_equal(again.input, learner._trial_u)
