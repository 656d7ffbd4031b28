"""The laws as configured (TOML [law] type and [model]), on the command line, in the
convergence checks, and around a feedback loop (known inputs, serial and parallel)."""

import json
import subprocess
import sys

import numpy as np
import pytest

import ilc
import numpy_laws as nl
from ilc.checks import check_law, iteration_map

A = np.array([[1.0, 0.1], [0.0, 0.9]])
B = np.array([[0.0], [0.1]])
C = np.array([[1.0, 1.0]])
REF = [np.sin(0.1 * k).item() for k in range(41)]

TOML = """
[plant]
model = "linear_time_varying"
A = [[1.0, 0.1], [0.0, 0.9]]
B = [[0.0], [0.1]]
C = [[1.0, 1.0]]
[reference]
values = [{ref}]
x0 = [0.0, 0.0]
[disturbance]
b_w = 0.0
b_v = 0.0
b_x0 = 0.0
[run]
trials = 6
"""


def config(law: str, extra: str = "") -> ilc.ExperimentConfig:
    import tomllib

    text = TOML.format(ref=REF) + "[law]\n" + law + "\n" + extra
    return ilc.config_from_dict(tomllib.loads(text))


def test_every_law_type_is_configurable_and_runs():
    cases = {
        'learning_gain = [[5.0]]': ilc.LearningLaw([[5.0]]),
        'type = "pd"\ngain_p = [[4.0]]\ngain_d = [[1.0]]': ilc.PDLaw([[4.0]], [[1.0]]),
        'type = "filtered"\nlearning_gain = [[5.0]]\nq_cutoff = 1.0\nq_order = 2\ndt = 0.1\nedge = "pad"':
            ilc.FilteredLaw(learning_gain=[[5.0]], q_cutoff=1.0, q_order=2, dt=0.1, edge="pad"),
        'type = "inverse"\ngamma = 0.5': ilc.InverseModelLaw(gamma=0.5),
        'type = "gradient"\nbeta = 10.0': ilc.GradientLaw(beta=10.0),
        'type = "norm_optimal"\nq_weight = 1.0\nr_weight = 0.01': ilc.NormOptimalLaw(q_weight=1.0, r_weight=0.01),
        'type = "optimization"\nrho = 1e-4\nlam = 1e-3': ilc.OptimizationLaw(rho=1e-4, lam=1e-3),
        'type = "model_free"\nalpha = 1.0\nbeta = 10.0': ilc.ModelFreeLaw(alpha=1.0, beta=10.0),
    }
    plant = ilc.LinearTimeVarying(A=A, B=B, C=C)
    for text, law in cases.items():
        cfg = config(text)
        assert type(cfg.law) is type(law), text
        result = cfg.learning_run().run()
        direct = ilc.LearningRun(plant, law, np.array([REF]), np.zeros(2), trials=6).run()
        np.testing.assert_array_equal(result.u, direct.u, err_msg=text)
        assert result.trials == 6 and result.experiments == 6 * law.experiments_per_trial


def test_a_model_table_is_the_law_s_model():
    cfg = config('type = "norm_optimal"\nq_weight = 1.0\nr_weight = 0.01',
                 '[model]\nmodel = "linear_time_varying"\nA = [[1.0, 0.1], [0.0, 0.9]]\nB = [[0.0], [0.12]]\nC = [[1.0, 1.0]]')
    assert isinstance(cfg.law.model, ilc.LinearTimeVarying)
    np.testing.assert_array_equal(cfg.law.model.B, [[0.0], [0.12]])
    run = cfg.learning_run().run()
    # against numpy with the model's T and the plant's response
    T = nl.lifted_lti(A, np.array([[0.0], [0.12]]), C, 40)
    us, _ = nl.run(lambda i, u, e: nl.norm_optimal(u, e, T, np.eye(1), 0.01 * np.eye(1)),
                   lambda u: nl.simulate_lti(A, B, C, np.zeros(2), u), np.zeros((1, 40)), np.array([REF]), 6)
    np.testing.assert_allclose(run.next_input, us[-1], rtol=0, atol=1e-10 * np.abs(us[-1]).max())


def test_bad_law_tables_are_refused():
    with pytest.raises(ilc.ConfigError, match="unknown law 'q_type'"):
        config('type = "q_type"')
    with pytest.raises(ilc.ConfigError, match="unknown key"):
        config('type = "gradient"\nlearning_gain = [[1.0]]')
    with pytest.raises(ilc.ConfigError, match=r"\[model\]: the 'p' law uses no model"):
        config('learning_gain = [[5.0]]', '[model]\nmodel = "single_link"')
    with pytest.raises(ilc.ConfigError, match=r"\[law\] model"):
        config('type = "inverse"\nmodel = "single_link"')


def test_the_cli_runs_and_analyzes_any_law(tmp_path):
    out = tmp_path / "run.json"
    cmd = [sys.executable, "-m", "ilc", "reproduce", "--law", "norm_optimal", "--trials", "5", "--no-plot", "--quiet",
           "--no-disturbance", "--json", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "convergence check of the norm_optimal law" in done.stdout
    report = json.loads(out.read_text())
    assert report["law"]["type"] == "norm_optimal" and report["law"]["r_weight"] == 1e-3
    assert len(report["error_norm"]) == 5 and report["error_norm"][-1] < report["error_norm"][0]
    assert report["law_check"]["spectral_radius"] < 1
    toml = tmp_path / "filtered.toml"
    toml.write_text(TOML.format(ref=REF) + '[law]\ntype = "filtered"\nlearning_gain = [[5.0]]\nq_cutoff = 1.0\ndt = 0.1\n')
    done = subprocess.run([sys.executable, "-m", "ilc", "analyze", str(toml)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "Norrlöf's criterion" in done.stdout and "lifted iteration map" in done.stdout


def test_the_lifted_iteration_map_is_the_law_s_formula():
    plant = ilc.LinearTimeVarying(A=A, B=B, C=C)
    ref = np.array([REF])
    T = nl.lifted_lti(A, B, C, 40)
    M = iteration_map(plant, ilc.GradientLaw(beta=10.0), ref, np.zeros(2))
    np.testing.assert_allclose(M, np.eye(40) - 10.0 * T.T @ T, atol=1e-9)
    M = iteration_map(plant, ilc.NormOptimalLaw(q_weight=1.0, r_weight=0.01), ref, np.zeros(2))
    np.testing.assert_allclose(M, np.eye(40) - np.linalg.solve(0.01 * np.eye(40) + T.T @ T, T.T @ T), atol=1e-9)
    check = check_law(plant, ilc.GradientLaw(beta=10.0), ref, np.zeros(2))
    sigma2 = np.linalg.norm(T, 2) ** 2
    assert abs(check.value - 10.0 * sigma2) < 1e-6 * sigma2
    assert check.holds == (10.0 * sigma2 < 2)
    assert abs(check.spectral_radius - np.max(np.abs(np.linalg.eigvals(np.eye(40) - 10.0 * T.T @ T)))) < 1e-8


def test_the_frequency_criterion_of_the_filtered_law():
    # Q = 1, a unit lead, L = gamma: |1 - gamma e^jw G(e^jw)| at every w
    stable = np.array([[0.9, 0.1], [0.0, 0.8]])
    plant = ilc.LinearTimeVarying(A=stable, B=B, C=C)
    check = check_law(plant, ilc.FilteredLaw(learning_gain=[[2.0]]), np.array([REF]), np.zeros(2))
    w = np.linspace(0, np.pi, 2049)
    G = np.array([(C @ np.linalg.solve(np.exp(1j * x) * np.eye(2) - stable, B)).item() for x in w])
    assert abs(check.value - np.max(np.abs(1 - 2.0 * np.exp(1j * w) * G))) < 1e-12
    # with Q, the criterion weighs by |Q|^2
    q = ([0.2], [1.0, -0.8])
    check = check_law(plant, ilc.FilteredLaw(learning_gain=[[2.0]], q_b=q[0], q_a=q[1]), np.array([REF]), np.zeros(2))
    Q2 = np.abs(0.2 / (1 - 0.8 * np.exp(-1j * w))) ** 2
    assert abs(check.value - np.max(Q2 * np.abs(1 - 2.0 * np.exp(1j * w) * G))) < 1e-12
    # an integrator (a pole at z = 1): the infinite-horizon criterion fails at w = 0
    check = check_law(ilc.LinearTimeVarying(A=A, B=B, C=C), ilc.FilteredLaw(learning_gain=[[2.0]]), np.array([REF]), np.zeros(2))
    assert check.value == np.inf and not check.holds and "pole on the unit circle" in check.note


def test_serial_and_parallel_loops_simulate_as_numpy_does():
    control = pytest.importorskip("control")
    P = control.ss([[0.0, 1.0], [-2.0, -0.5]], [[0.0], [1.0]], [[1.0, 0.0]], 0)
    Cc = control.tf([2.0, 1.0], [0.05, 1.0])
    Gr = control.c2d(control.feedback(P * Cc), 0.05)
    Gu = control.c2d(control.feedback(P, Cc), 0.05)
    n = 30
    ref = np.sin(0.2 * np.arange(n + 1))[None]
    a = 0.1 * np.cos(0.3 * np.arange(n))[None]

    def sim(G, u):
        return nl.simulate_lti(np.asarray(G.A), np.asarray(G.B), np.asarray(G.C), np.zeros(G.nstates), u)

    _, y_par = ilc.parallel(Gr, ref).rollout(np.zeros(Gr.nstates), a)
    np.testing.assert_allclose(y_par, sim(Gr, ref[:, :-1] + a), atol=1e-13)
    serial = ilc.serial(Gr, Gu, ref)
    _, y_ser = serial.rollout(np.zeros(Gr.nstates + Gu.nstates), a)
    np.testing.assert_allclose(y_ser, sim(Gr, ref[:, :-1]) + sim(Gu, a), atol=1e-13)
    # both learn: the closed loop's error falls well below the feedback alone's
    for plant in (ilc.parallel(Gr, ref), serial):
        res = ilc.LearningRun(plant, ilc.NormOptimalLaw(q_weight=1.0, r_weight=1e-6), ref, np.zeros(plant.dims[0]), trials=10).run()
        assert res.error_norm[-1] < 2e-2 * res.error_norm[0] and np.all(np.diff(res.error_norm) < 0)


def test_known_inputs_are_checked():
    plant = ilc.LinearTimeVarying(A=A, B=np.array([[0.0, 1.0], [0.1, 0.0]]), C=C)
    with pytest.raises(ilc.ParameterError, match="learned"):
        ilc.KnownInputs(plant, np.zeros((2, 10)), (2,))
    with pytest.raises(ilc.ParameterError, match="named twice"):
        ilc.KnownInputs(plant, np.zeros((2, 10)), (0, 0))
    with pytest.raises(ilc.DimensionError, match="known"):
        ilc.KnownInputs(plant, np.zeros((3, 10)), (0,))
    known = ilc.KnownInputs(plant, np.ones((2, 10)), (1,))
    assert known.dims == (2, 1, 1)
    # the horizon is the known inputs'
    with pytest.raises(ilc.ParameterError, match="horizon"):
        known.rollout(np.zeros(2), np.zeros((1, 11)))
    np.testing.assert_array_equal(known.input_matrix(0, [0.0, 0.0]), [[1.0], [0.0]])


def test_analyze_prints_condition_4_for_the_relative_degree_of_the_plant(tmp_path):
    # a double integrator's position: relative degree 2, where the paper's theorem (A3) fails
    toml = tmp_path / "position.toml"
    toml.write_text("""
[plant]
model = "linear_time_varying"
A = [[1.0, 0.1], [0.0, 1.0]]
B = [[0.0], [0.1]]
C = [[1.0, 0.0]]
[reference]
values = [[0.0, 0.0, 0.01, 0.03, 0.06, 0.1, 0.15, 0.21, 0.28, 0.36, 0.45]]
x0 = [0.0, 0.0]
[law]
learning_gain = [[50.0]]
""")
    done = subprocess.run([sys.executable, "-m", "ilc", "analyze", str(toml)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "condition (4) for d = 2" in done.stdout and "= 0.5: holds" in done.stdout


def test_the_lifted_map_leaves_out_the_inputs_that_move_no_output():
    # relative degree 2: u(n-1) moves nothing within the trial and every law leaves it;
    # that eigenvalue 1 of M is no failure to converge
    di = ilc.LinearTimeVarying(A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], C=[[1.0, 0.0]])
    ref = (0.01 * np.arange(21) ** 2 / 20)[None, :]
    check = check_law(di, ilc.NormOptimalLaw(q_weight=1.0, r_weight=1e-8), ref, np.zeros(2))
    assert "leaves out the 1 input" in check.note
    assert check.iteration_map.shape == (19, 19) and check.spectral_radius < 1
    full = iteration_map(di, ilc.NormOptimalLaw(q_weight=1.0, r_weight=1e-8), ref, np.zeros(2))
    assert abs(full[-1, -1] - 1.0) < 1e-9 and np.allclose(full[-1, :-1], 0.0, atol=1e-9)
