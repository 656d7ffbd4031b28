"""Input saturation as a plant property (ilc.Saturated): the plant clips its inputs, every
law's inputs are projected onto the limits, the results count the samples at a limit, and
the constrained law takes the limits as QP bounds. Checked against pure-numpy loops (the
paper's single link from its equations, tests/numpy_reference.py) and scipy's bounded
minimiser of the true nonlinear error."""

import dataclasses

import numpy as np
import pytest
from scipy.optimize import minimize

import ilc
import numpy_reference as ref

LINK = ilc.SingleLink()
PRM = dataclasses.asdict(LINK)
YD, XD0 = LINK.reference(60)
LIMIT = 1.5  # N m: law (3) asks 3.80 in trial 1, the unconstrained optimum 2.07
L = np.array([[2.0, 2.0]])


def step(k, x, u):
    return ref.single_link_step(PRM, x, u)


def output(k, x):
    return ref.single_link_output(PRM, x)


def at_limit(u, lo, hi):
    return int(np.sum((u <= lo + 1e-9 * (1 + abs(lo))) | (u >= hi - 1e-9 * (1 + abs(hi)))))


def test_the_plant_steps_at_the_clipped_input():
    sat = ilc.Saturated(LINK, u_min=-1.0, u_max=LIMIT)
    u = np.linspace(-3.0, 3.0, 60)[None, :]
    x, y = sat.rollout(XD0, u)
    xr, yr = ref.rollout(step, output, XD0, np.clip(u, -1.0, LIMIT))
    assert np.max(np.abs(x - xr)) < 1e-12 and np.max(np.abs(y - yr)) < 1e-12


def test_law_3_on_a_saturated_plant_is_the_projected_update():
    """u_{i+1} = clip(u_i + L e_i(k+1)): the numpy loop from the equations, to 1e-12."""
    sat = ilc.Saturated(LINK, u_min=-LIMIT, u_max=LIMIT)
    u0 = np.full((1, 60), 2.0)  # beyond the limit: the run clips it before trial 0
    result = ilc.LearningRun(sat, ilc.LearningLaw(L), YD, XD0, u0=u0, trials=12, keep_history=True).run()
    u = np.clip(u0, -LIMIT, LIMIT)
    for i in range(12):
        x, y = ref.rollout(step, output, XD0, u)
        assert np.max(np.abs(result.u[i] - u)) < 1e-12
        assert np.max(np.abs(result.y[i] - y)) < 1e-12
        assert result.saturated[i] == at_limit(u, -LIMIT, LIMIT)
        u = np.clip(ref.update(L, u, YD - y), -LIMIT, LIMIT)
    assert np.max(np.abs(result.next_input - u)) < 1e-12
    assert result.saturated[0] == 60 and result.saturated[1:].min() > 0
    # Without limits nothing is counted.
    free = ilc.LearningRun(LINK, ilc.LearningLaw(L), YD, XD0, trials=3).run()
    assert free.saturated.tolist() == [0, 0, 0]


def test_every_law_keeps_its_inputs_within_the_limits():
    sat = ilc.Saturated(LINK, u_min=-LIMIT, u_max=LIMIT)
    laws = [ilc.LearningLaw(L), ilc.PDLaw(gain_p=[[2.0, 2.0]], gain_d=[[0.5, 0.5]]), ilc.GradientLaw(), ilc.InverseModelLaw(),
            ilc.NormOptimalLaw(r_weight=1e-3), ilc.OptimizationLaw(), ilc.ConstrainedLaw(r_weight=1e-3)]
    for law in laws:
        result = ilc.LearningRun(sat, law, YD, XD0, trials=6, keep_history=True).run()
        assert np.abs(result.u).max() <= LIMIT and np.abs(result.next_input).max() <= LIMIT, law.kind
        assert result.saturated.max() > 0, law.kind


def test_the_model_free_laws_experiments_stay_within_the_limits():
    lin = ilc.LinearTimeVarying(A=[[0.9, 0.1], [0.0, 0.8]], B=[[0.0], [0.1]], C=[[1.0, 1.0]])
    sat = ilc.Saturated(lin, u_min=-0.5, u_max=0.5)
    reference = np.sin(0.1 * np.arange(41))[None, :]
    law = ilc.ModelFreeLaw(alpha=1.0, beta=10.0)
    seen = []
    result = ilc.LearningRun(sat, law, reference, np.zeros(2), trials=4, keep_history=True).run()
    assert result.experiments == 12 and np.abs(result.u).max() <= 0.5
    # The experiments the plant saw: a rollout of each trial's input reproduces y.
    for i in range(4):
        seen.append(sat.rollout(np.zeros(2), result.u[i])[1])
    assert np.max(np.abs(np.array(seen) - result.y)) < 1e-12


def test_the_constrained_law_takes_the_plants_limits_as_bounds():
    sat = ilc.Saturated(LINK, u_min=-LIMIT, u_max=LIMIT)
    on_plant = ilc.LearningRun(sat, ilc.ConstrainedLaw(r_weight=1e-3), YD, XD0, trials=10, keep_history=True).run()
    own = ilc.LearningRun(LINK, ilc.ConstrainedLaw(r_weight=1e-3, u_min=-LIMIT, u_max=LIMIT), YD, XD0, trials=10,
                          keep_history=True).run()
    assert np.array_equal(on_plant.u, own.u) and np.array_equal(on_plant.error_norm, own.error_norm)
    # The tighter of the law's bound and the plant's limit holds.
    tighter = ilc.LearningRun(sat, ilc.ConstrainedLaw(r_weight=1e-3, u_max=1.0), YD, XD0, trials=4, keep_history=True).run()
    assert tighter.u.max() <= 1.0 and tighter.u.min() >= -LIMIT


def test_under_a_torque_limit_the_constrained_law_reaches_the_best_error_the_limit_allows():
    """The issue's comparison on the paper's single link, |u| <= 1.5 N m (law (3) asks
    3.80, the unconstrained optimum 2.07): every trial within the limit, and the
    constrained law's error floor is the minimum of ||e||² over |u| <= 1.5 on the true
    nonlinear plant, found independently by scipy's L-BFGS-B; law (3) clipped and the
    norm-optimal law projected stall above it."""
    sat = ilc.Saturated(LINK, u_min=-LIMIT, u_max=LIMIT)
    free = ilc.LearningRun(LINK, ilc.NormOptimalLaw(r_weight=1e-3), YD, XD0, trials=10, keep_history=True).run()
    p_free = ilc.LearningRun(LINK, ilc.LearningLaw(L), YD, XD0, trials=2, keep_history=True).run()
    constrained = ilc.LearningRun(sat, ilc.ConstrainedLaw(r_weight=1e-3), YD, XD0, trials=10, keep_history=True).run()
    clipped = ilc.LearningRun(sat, ilc.LearningLaw(L), YD, XD0, trials=200).run()
    projected = ilc.LearningRun(sat, ilc.NormOptimalLaw(r_weight=1e-3), YD, XD0, trials=10).run()
    assert np.abs(p_free.u[1]).max() > 3.8 and np.abs(free.u[-1]).max() > 2.07 and free.error_norm[-1] < 1e-12
    assert np.abs(constrained.u).max() <= LIMIT

    def cost(v):
        e = YD - ref.rollout(step, output, XD0, v[None, :])[1]
        return float(np.sum(e**2))

    best = minimize(cost, np.zeros(60), method="L-BFGS-B", bounds=[(-LIMIT, LIMIT)] * 60,
                    options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 5000})
    floor = constrained.error_norm[-1]
    assert abs(floor - np.sqrt(best.fun)) < 1e-6 * floor, (floor, np.sqrt(best.fun))
    assert abs(cost(constrained.next_input[0]) - floor**2) < 1e-9  # the last input is the optimum too
    assert clipped.error_norm[-1] > 1.1 * floor and projected.error_norm[-1] > 1.05 * floor


def test_a_logged_run_resumes_with_its_saturation_counts(tmp_path):
    sat = ilc.Saturated(LINK, u_min=-LIMIT, u_max=LIMIT)
    run = ilc.LearningRun(sat, ilc.LearningLaw(L), YD, XD0, trials=8)
    whole = run.run()
    logged = run.run(log=tmp_path)
    resumed = run.run(log=tmp_path, resume=True)  # read back from the log's records
    assert np.array_equal(logged.saturated, whole.saturated) and np.array_equal(resumed.saturated, whole.saturated)
    assert whole.saturated.max() > 0


def test_a_batch_of_saturated_plants_projects_every_realization():
    sat = ilc.Saturated(LINK, u_min=-LIMIT, u_max=LIMIT)
    batch = ilc.BatchRun(sat, ilc.LearningLaw(L), YD, XD0, realizations=3, trials=5,
                         disturbance=ilc.Disturbance()).run()
    assert np.abs(batch.next_input).max() <= LIMIT
    single = ilc.LearningRun(sat, ilc.LearningLaw(L), YD, XD0, trials=5, disturbance=ilc.Disturbance()).run()
    assert np.array_equal(batch.next_input[0], single.next_input)


@pytest.mark.parametrize("kwargs, match", [
    ({"u_min": 1.0, "u_max": 0.0}, "u_min"),
    ({"u_min": float("nan")}, "u_min"),
    ({"u_max": -np.inf}, "u_max"),
    ({"u_min": [0.0, 1.0]}, "u_min"),
    ({"u_max": "1"}, "u_max"),
])
def test_bad_limits_are_named(kwargs, match):
    with pytest.raises(ilc.IlcError, match=match):
        ilc.Saturated(LINK, **kwargs)


def test_the_limits_come_from_the_plant_table():
    config = ilc.config.config_from_dict({"plant": {"model": "single_link", "u_min": -LIMIT, "u_max": LIMIT},
                                          "law": {"type": "constrained", "r_weight": 1e-3}, "run": {"trials": 4}})
    assert isinstance(config.plant, ilc.Saturated) and config.plant.u_max.tolist() == [LIMIT]
    run = config.learning_run()
    result = dataclasses.replace(run, disturbance=ilc.Disturbance()).run()
    assert np.abs(result.next_input).max() <= LIMIT
    with pytest.raises(ilc.ConfigError, match=r"\[model\] u_max"):
        ilc.config.config_from_dict({"law": {"type": "norm_optimal"}, "model": {"u_max": 1.0}})
    with pytest.raises(ilc.ConfigError, match=r"\[plant\] u_min"):
        ilc.config.config_from_dict({"plant": {"u_min": 2.0, "u_max": 1.0}})


def test_trial_by_trial_hands_out_inputs_within_the_actuators_limits(tmp_path):
    """The same numbers as a LearningRun on the Saturated plant, one trial at a time."""
    sat = ilc.Saturated(LINK, u_min=-LIMIT, u_max=LIMIT)
    for law, log in ((ilc.LearningLaw(L), None), (ilc.LearningLaw(L), tmp_path / "p"),
                     (ilc.ConstrainedLaw(r_weight=1e-3, model=LINK), tmp_path / "c")):
        whole = ilc.LearningRun(sat, law, YD, XD0, trials=5, keep_history=True).run()
        learner = ilc.TrialByTrial(law, YD, x0=XD0 if law.kind == "constrained" else None,
                                   u_min=-LIMIT, u_max=LIMIT, log=log)
        for i in range(5):
            assert np.max(np.abs(learner.input - whole.u[i])) < 1e-12
            _, y = LINK.rollout(XD0, learner.input)
            learner.record(y)
        assert np.max(np.abs(learner.input - whole.next_input)) < 1e-12
        assert learner.saturated.tolist() == whole.saturated.tolist() and whole.saturated.max() > 0
    with pytest.raises(ilc.ParameterError, match="u_min"):
        ilc.TrialByTrial(ilc.LearningLaw(L), YD, u_min=2.0, u_max=1.0)


def test_a_batch_counts_the_samples_at_a_limit_over_its_realizations(tmp_path):
    sat = ilc.Saturated(LINK, u_min=-LIMIT, u_max=LIMIT)
    d = ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=3)
    batch = ilc.BatchRun(sat, ilc.LearningLaw(L), YD, XD0, realizations=4, trials=5, disturbance=d, per_realization=True)
    result = batch.run()
    assert result.saturated.shape == (5,) and result.saturated[0] == 0 and result.saturated[1:].min() > 0
    # Without disturbance every realization is the single run: four times its counts.
    quiet = dataclasses.replace(batch, disturbance=ilc.Disturbance()).run()
    single = ilc.LearningRun(sat, ilc.LearningLaw(L), YD, XD0, trials=5, disturbance=ilc.Disturbance()).run()
    assert np.array_equal(quiet.saturated, 4 * single.saturated)
    logged = batch.run(log=tmp_path)
    resumed = batch.run(log=tmp_path, resume=True)
    assert np.array_equal(logged.saturated, result.saturated) and np.array_equal(resumed.saturated, result.saturated)
    assert np.array_equal(resumed.max_abs_error, result.max_abs_error)
    chunks = ilc.BatchResult.concatenate([dataclasses.replace(batch, realizations=2).run(),
                                          dataclasses.replace(batch, realizations=2, first_realization=2).run()])
    assert np.array_equal(chunks.saturated, result.saturated)
    free = ilc.BatchRun(LINK, ilc.LearningLaw(L), YD, XD0, realizations=3, trials=2).run()
    assert free.saturated.tolist() == [0, 0]


def test_ilc_run_reports_when_the_limits_were_active(tmp_path):
    import subprocess
    import sys

    cfg = tmp_path / "sat.toml"
    cfg.write_text('[plant]\nu_min = -1.5\nu_max = 1.5\n[law]\ntype = "constrained"\nr_weight = 1e-3\n'
                   '[run]\ntrials = 6\n[disturbance]\nb_w = 0.0\nb_v = 0.0\nb_x0 = 0.0\n')
    done = subprocess.run([sys.executable, "-m", "ilc", "run", str(cfg), "--no-plot", "--quiet", "--json", str(tmp_path / "out.json")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    out = done.stdout
    expected = ilc.load_config(cfg).learning_run().run().saturated  # the same run from Python
    assert expected[0] == 0 and expected[1:].min() > 0
    assert (f"input limits [-1.5] .. [1.5]: active in 5 of 6 trials (at most {expected.max()} of 60 input samples "
            f"at a limit; in the last trial {expected[-1]})") in out
    report = __import__("json").loads((tmp_path / "out.json").read_text())
    assert report["saturated"] == expected.tolist() and report["plant"]["model"] == "saturated"


def test_a_logged_trial_by_trial_run_refuses_to_resume_with_other_limits(tmp_path):
    first = ilc.TrialByTrial(ilc.LearningLaw(L), YD, u_min=-LIMIT, u_max=LIMIT, log=tmp_path)
    first.record(LINK.rollout(XD0, first.input)[1])
    with pytest.raises(ilc.LogError, match="input_limits"):
        ilc.TrialByTrial(ilc.LearningLaw(L), YD, u_min=-1.0, u_max=1.0, log=tmp_path)
    again = ilc.TrialByTrial(ilc.LearningLaw(L), YD, u_min=-LIMIT, u_max=LIMIT, log=tmp_path)
    assert again.trial == 1 and again.saturated.tolist() == first.saturated.tolist()
