"""ilc.design: each design against an independent computation, and its prediction against
the measured run (exact on linear plants, where the lifted view is the run)."""

import json

import control
import numpy as np
import pytest

import ilc
from ilc import design
from ilc.cli import main

LINK = ilc.SingleLink()
YD, XD0 = LINK.reference(60)


def oscillator(dt=0.05):
    """A lightly damped oscillator with position and rate measured (relative degree 1)."""
    return ilc.LinearTimeVarying(A=[[1.0, dt], [-4.0 * dt, 1 - 0.2 * dt]], B=[[0.0], [dt]], C=[[1.0, 0.0], [0.0, 1.0]])


def reachable(plant, u):
    return plant.rollout(np.zeros(plant.dims[0]), u)[1]


def test_the_minimax_gain_of_scalar_blocks_is_the_closed_form():
    """For m = r = 1, min_L max_j |1 - L b_j| over b_j > 0 is attained at L = 2 / (b_min + b_max)
    with value (b_max - b_min) / (b_max + b_min)."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        b = rng.uniform(0.1, 3.0, size=7)
        L, value, _ = design._minimax_gain([np.array([[v]]) for v in b])
        assert abs(L[0, 0] - 2 / (b.min() + b.max())) < 1e-9
        assert abs(value - (b.max() - b.min()) / (b.max() + b.min())) < 1e-9


def test_on_the_single_link_the_gain_is_the_least_norm_inverse():
    d = design.p_gain(LINK, YD, XD0)
    inverse = ilc.theory.inverse_gain(LINK, np.tile(XD0[:, None], (1, 61)), 1.0).learning_gain[0]
    assert d.exact and d.rho < 1e-12 and d.law.learning_gain.shape == (1, 2)
    assert np.max(np.abs(d.law.learning_gain - inverse)) < 1e-9
    check = d.check()
    assert check.measured_rho < 1e-12 and check.diverged is None
    # The lifted view along the first trial predicts the nonlinear run's convergence:
    # 1e-6 of the first input error in 20 trials predicted, 19 measured.
    assert abs(check.predicted_trials_to - check.measured_trials_to) <= 2
    assert any("rho of (4)" in line for line in check.lines())


def test_on_a_linear_plant_the_predicted_input_error_is_the_measured_one():
    plant = oscillator()
    u = (np.sin(0.05 * np.arange(200)) * (1 - np.cos(0.05 * np.arange(200))))[None, :]
    ref = reachable(plant, u)
    fast = design.p_gain(plant, ref, np.zeros(2), max_power=40)
    fast_check = fast.check()
    # rho = 0, and yet a transient of 1e30 (the lifted map is nilpotent, not small).
    assert fast.rho < 1e-12 and fast.peak > 1e20
    measured = fast_check.measured_input_error
    assert np.max(np.abs(fast.predicted - measured) / np.maximum(measured, 1.0)) < 1e-8
    safe = design.p_gain(plant, ref, np.zeros(2), max_transient=2.0, max_power=100)
    check = safe.check()
    assert safe.peak <= 2.0 and 0 < safe.scale < 0.1
    assert abs(safe.rho - (1 - safe.scale)) < 1e-12  # rho of s times a deadbeat gain
    assert check.measured_input_error.max() <= 2.0
    assert np.max(np.abs(safe.predicted - check.measured_input_error)) < 1e-9
    ind = ilc.theory.condition_over_region(plant, safe.law, 200, -np.ones(2), np.ones(2))
    assert abs(ind.rho - safe.rho) < 1e-12


def test_on_the_two_link_arm_the_design_beats_the_inverse_and_the_transient_bound_keeps_it_safe():
    arm = ilc.TwoLinkArm()
    n = 60
    u = np.vstack([np.interp(np.arange(n), [0, n], [8.0, 6.0]), np.full(n, 1.0)])
    ref = reachable(arm, u)
    lo, hi = ref.min(axis=1) - 0.2, ref.max(axis=1) + 0.2
    fast = design.p_gain(arm, ref, np.zeros(4), lower=lo, upper=hi, samples=64)
    inverse = ilc.theory.inverse_gain(arm, np.tile(((lo + hi) / 2)[:, None], (1, n + 1)), 1.0)
    baseline = ilc.theory.condition_over_region(arm, inverse, n, lo, hi, samples=64)
    assert not fast.exact and fast.rho < baseline.rho
    assert fast.check(trials=10).diverged is not None  # the transient the lifted view predicted (1e14)
    safe = design.p_gain(arm, ref, np.zeros(4), lower=lo, upper=hi, samples=64, max_transient=10.0)
    check = safe.check(trials=60)
    assert check.diverged is None and safe.peak <= 10.0 and check.measured_input_error.max() <= 10.0


def test_the_design_needs_relative_degree_1_and_a_box_where_b_depends_on_x():
    di = ilc.LinearTimeVarying(A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], C=[[1.0, 0.0]])
    with pytest.raises(ilc.ParameterError, match="relative degree"):
        design.p_gain(di, np.zeros((1, 11)), np.zeros(2))
    with pytest.raises(ilc.ParameterError, match="lower, upper"):
        design.p_gain(ilc.TwoLinkArm(), np.zeros((4, 11)), np.zeros(4))
    with pytest.raises(ilc.ParameterError, match="max_transient"):
        design.p_gain(LINK, YD, XD0, max_transient=0.5)


def lag_plant(dt=0.01):
    return ilc.from_control(control.c2d(control.ss(control.tf([1.0], [0.02, 0.3, 1.0])), dt))


def test_the_q_cutoff_meets_the_criterion_and_makes_a_diverging_law_converge():
    plant, dt = lag_plant(), 0.01
    t = np.arange(301) * dt
    ref = (np.sin(2 * np.pi * t / t[-1]) ** 2)[None, :]
    d = design.q_cutoff(plant, [[1.0]], ref, np.zeros(2), lead=2, margin=0.05, dt=dt)
    assert abs(d.criterion - 0.95) < 1e-6 and 0 < d.cutoff < 50
    # The bisection's criterion (the plant's side computed once) is the checks module's
    # for the designed law, to the bit.
    assert d.criterion == ilc.checks._criterion(plant, d.law, ref, np.zeros(2), np.zeros((1, 300)))[1]
    # The same criterion from the checks module, at the cutoff and above it.
    above = ilc.checks.check_law(plant, ilc.FilteredLaw(learning_gain=[[1.0]], lead=2, q_order=2, q_cutoff=1.5 * d.cutoff, dt=dt),
                                 ref, np.zeros(2), max_dim=0)
    assert above.value > 0.95
    check = d.check(200)
    assert check.measured_contraction <= d.criterion
    free = ilc.LearningRun(plant, ilc.FilteredLaw(learning_gain=[[1.0]], lead=2), ref, np.zeros(2), trials=200).run()
    assert free.error_norm[-1] > 100 * free.error_norm[0]  # without Q the same gain diverges
    assert check.error_norm[-1] < check.error_norm[0]
    # Both sides of the criterion: the plant side below the filter side times (1 - margin).
    assert np.all(d.plant_side <= d.filter_side * 0.95 * (1 + 1e-9))
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    fig = d.plot()
    assert len(fig.axes[0].lines) == 4


def mass_spring_damper(m=0.5, k=20.0, c=0.4, dt=0.01):
    """Position of a mass on a spring: DC gain 1/k."""
    return ilc.from_control(control.c2d(control.ss([[0, 1], [-k / m, -c / m]], [[0], [1 / m]], [[1, 0]], [[0]]), dt))


def test_the_q_design_refuses_a_gain_no_q_can_help():
    # Every Butterworth Q passes w = 0, so the criterion is never below |1 - L G(1)|:
    # here |1 - 40 / 20| = 1 > 0.95. The bisection used to chase a cutoff of 7e-7 Hz,
    # whose Q lost its DC gain to round-off and stopped all learning.
    t = np.arange(201) * 0.01
    ref = (0.01 * np.sin(np.pi * t / 2) ** 2)[None, :]
    with pytest.raises(ilc.ParameterError, match=r"learning_gain: \|\|I - L G\(1\)\|\| = 1 at w = 0"):
        design.q_cutoff(mass_spring_damper(), [[40.0]], ref, np.zeros(2), lead=1)
    d = design.q_cutoff(mass_spring_damper(), [[4.0]], ref, np.zeros(2), lead=1)  # |1 - 4 / 20| = 0.8 at w = 0
    assert abs(d.criterion - 0.95) < 1e-6 and d.plant_side[0] == pytest.approx(0.8, abs=1e-12)


def test_a_butterworth_whose_coefficients_lose_its_dc_gain_is_refused():
    from scipy.signal import butter

    # scipy's (b, a) of the same design is off at w = 0 as well: it is the form, not the code.
    b, a = butter(8, 0.5, fs=100.0)
    assert abs(b.sum() / a.sum() - 1) > 1e-3
    with pytest.raises(ilc.ParameterError, match="q_cutoff: 0.5 Hz is too low for a Butterworth of order 8"):
        ilc.FilteredLaw(learning_gain=[[1.0]], q_order=8, q_cutoff=0.5, dt=0.01).q_filter()
    b, a = ilc.FilteredLaw(learning_gain=[[1.0]], q_order=4, q_cutoff=0.5, dt=0.01).q_filter()
    assert abs(b.sum() / a.sum() - 1) < 1e-6  # order 4 at 1% of Nyquist still passes it


def test_the_q_design_gives_the_error_energy_above_its_cutoff():
    plant, dt, n = lag_plant(), 0.01, 300
    k = np.arange(n + 1)
    # Two DFT bins of e_0(1..n) (x0 = 0, so y_0 = 0 and e_0 = y_d): 1 Hz and 5 Hz around
    # the cutoff of 1.85 Hz. Their shares of the energy are a^2 / (a_1^2 + a_2^2).
    def ref(a_low, a_high):
        return (a_low * np.sin(2 * np.pi * 3 * k / n) + a_high * np.sin(2 * np.pi * 15 * k / n))[None, :]

    d = design.q_cutoff(plant, [[1.0]], ref(1.0, 0.5), np.zeros(2), lead=2, dt=dt)
    assert 1.0 < d.cutoff < 5.0
    assert abs(d.error_above_cutoff - 0.25 / 1.25) < 1e-12
    assert "20% of the first trial's error energy lies above the cutoff" in d.lines()[0]
    with pytest.warns(ilc.theory.FilterWarning, match="80% of the first trial's error energy lies above the cutoff"):
        high = design.q_cutoff(plant, [[1.0]], ref(0.5, 1.0), np.zeros(2), lead=2, dt=dt)
    assert high.cutoff == d.cutoff and abs(high.error_above_cutoff - 0.8) < 1e-12
    # an error whose squares overflow has the same share (scaled first)
    huge = design.q_cutoff(plant, [[1.0]], 1e200 * ref(1.0, 0.5), np.zeros(2), lead=2, dt=dt)
    assert abs(huge.error_above_cutoff - 0.2) < 1e-12


def test_a_q_check_whose_input_never_moved_measures_no_contraction():
    # A zero reference from rest: e_0 = 0, so the input stays at 0 and has no ratios.
    d = design.q_cutoff(lag_plant(), [[1.0]], np.zeros((1, 51)), np.zeros(2), lead=2, dt=0.01)
    assert d.error_above_cutoff == 0.0
    check = d.check(10)
    assert check.measured_contraction is None and np.all(check.error_norm == 0)
    assert "not measured: the input did not move" in check.lines()[0]


def test_the_q_design_needs_an_lti_plant_and_a_sampling_interval():
    with pytest.raises(ilc.ParameterError, match="LTI"):
        design.q_cutoff(LINK, [[2.0, 2.0]], YD, XD0, dt=0.05)
    lag = lag_plant()
    no_dt = ilc.LinearTimeVarying(A=lag.A, B=lag.B, C=lag.C)  # from_control keeps the system's dt; this plant has none
    with pytest.raises(ilc.ParameterError, match="dt"):
        design.q_cutoff(no_dt, [[1.0]], np.zeros((1, 11)), np.zeros(2))
    with pytest.raises(ilc.ParameterError, match="margin"):
        design.q_cutoff(lag_plant(), [[1.0]], np.zeros((1, 11)), np.zeros(2), dt=0.01, margin=1.0)
    with pytest.raises(ilc.DimensionError, match="learning_gain"):
        design.q_cutoff(lag_plant(), [[1.0, 2.0]], np.zeros((1, 11)), np.zeros(2), dt=0.01)


def test_ilc_design_prints_the_design_next_to_its_run(tmp_path, capfd):
    cfg = tmp_path / "link.toml"
    cfg.write_text("[reference]\nhorizon = 60\n[run]\ntrials = 30\n")
    assert main(["design", str(cfg), "--json", str(tmp_path / "d.json")]) == 0
    out = capfd.readouterr().out
    assert "rho = 0 (exact" in out and "trials to 1e-6" in out
    report = json.loads((tmp_path / "d.json").read_text())
    assert report["design"] == "p_gain" and abs(report["learning_gain"][0][1] - 3.4) < 1e-9


def test_ilc_design_finds_the_q_cutoff_of_a_filtered_law(tmp_path, capfd):
    lag = lag_plant()
    t = np.arange(301) * 0.01
    ref = (np.sin(2 * np.pi * t / t[-1]) ** 2)[None, :]
    cfg = tmp_path / "lag.toml"
    # repr of a float is the shortest decimal that reads back as the same double
    cfg.write_text(f'[plant]\nmodel = "linear_time_varying"\nA = {lag.A.tolist()}\nB = {lag.B.tolist()}\nC = {lag.C.tolist()}\n'
                   f'dt = 0.01\n[reference]\nvalues = {ref.tolist()}\nx0 = [0.0, 0.0]\n'
                   '[law]\ntype = "filtered"\nlearning_gain = [[1.0]]\nlead = 2\nq_order = 2\n[run]\ntrials = 60\n')
    assert main(["design", str(cfg), "--no-plot", "--json", str(tmp_path / "d.json")]) == 0
    out = capfd.readouterr().out
    assert "Q filter: Butterworth order 2, cutoff 1.8453 Hz" in out and "contraction per trial" in out
    report = json.loads((tmp_path / "d.json").read_text())
    same = design.q_cutoff(lag, [[1.0]], ref, np.zeros(2), lead=2)
    assert report["design"] == "q_cutoff" and report["cutoff_hz"] == same.cutoff and report["criterion"] == same.criterion
    assert report["error_above_cutoff"] == same.error_above_cutoff < 0.01
    assert report["measured_contraction"] <= report["criterion"] and len(report["error_norm"]) == 60


def ramp_oscillator():
    dt = 0.05
    osc = ilc.LinearTimeVarying(A=[[1.0, dt], [-4.0 * dt, 1 - 0.2 * dt]], B=[[0.0], [dt]], C=[[1.0, 0.0]])
    ref = np.sin(0.025 * np.pi * np.arange(201))[None, :]
    return osc, ref


def test_the_gradient_step_and_the_norm_optimal_weight_give_the_predicted_rates_on_a_linear_plant():
    osc, ref = ramp_oscillator()
    default = design.gradient_step(osc, ref, np.zeros(2))
    T = design._lifted_map(osc, np.zeros(2), np.zeros((1, 200)))
    assert abs(default.law.beta * np.linalg.norm(T, 2) ** 2 - 1) < 1e-9   # beta = 1/||T||^2
    for chosen in (default, design.gradient_step(osc, ref, np.zeros(2), rate=0.99),
                   design.norm_optimal_weights(osc, ref, np.zeros(2), rate=0.3)):
        check = chosen.check()
        assert np.max(np.abs(check.predicted - check.measured)) < 1e-9
    slow = design.gradient_step(osc, ref, np.zeros(2), rate=0.99)
    fast = design.norm_optimal_weights(osc, ref, np.zeros(2), rate=0.3)
    assert abs(slow.rate - 0.99) < 1e-9 and abs(fast.rate - 0.3) < 1e-9 and slow.law.beta < default.law.beta
    # The norm-optimal law's own check agrees with the design: the lifted map is monotone.
    assert ilc.checks.check_law(osc, fast.law, ref, np.zeros(2), max_dim=0).holds


def test_rates_outside_what_the_law_reaches_are_refused_with_the_floor():
    osc, ref = ramp_oscillator()
    with pytest.raises(ilc.ParameterError, match=r"rate: must be in \[0\.77"):
        design.gradient_step(osc, ref, np.zeros(2), rate=0.5)
    with pytest.raises(ilc.ParameterError, match="rate: must be in"):
        design.norm_optimal_weights(osc, ref, np.zeros(2), rate=1.0)
    with pytest.raises(ilc.ParameterError, match="no error to learn"):
        design.norm_optimal_weights(osc, np.zeros((1, 201)), np.zeros(2), rate=0.5)


def test_ilc_design_chooses_the_norm_optimal_weight_from_a_rate(tmp_path, capfd):
    cfg = tmp_path / "no.toml"
    cfg.write_text('[reference]\nhorizon = 60\n[law]\ntype = "norm_optimal"\n[run]\ntrials = 6\n')
    assert main(["design", str(cfg), "--rate", "0.3", "--json", str(tmp_path / "d.json")]) == 0
    assert "norm-optimal law: Q = 1, R = " in capfd.readouterr().out
    report = json.loads((tmp_path / "d.json").read_text())
    assert abs(report["rate"] - 0.3) < 1e-9 and report["design"] == "norm_optimal" and len(report["measured"]) == 6


def test_the_pd_design_keeps_condition_4_and_predicts_its_own_transient():
    """Condition (4) depends on Γp + Γd only, so the PD design has law (3)'s rho; its
    transient is measured from the PD law itself, and on a linear plant is the run's."""
    plant = oscillator()
    u = (np.sin(0.05 * np.arange(60)) * (1 - np.cos(0.05 * np.arange(60))))[None, :]
    ref = reachable(plant, u)
    p_only = design.p_gain(plant, ref, np.zeros(2), max_transient=3.0, max_power=40)
    pd = design.p_gain(plant, ref, np.zeros(2), max_transient=3.0, max_power=40, derivative_share=0.3)
    assert isinstance(pd.law, ilc.PDLaw)
    assert np.max(np.abs(pd.law.gain_p + pd.law.gain_d - pd.scale / p_only.scale * p_only.law.learning_gain)) < 1e-12
    assert abs(pd.rho - (1 - pd.scale)) < 1e-12 and pd.peak <= 3.0
    check = pd.check()
    assert np.max(np.abs(pd.predicted - check.measured_input_error)) < 1e-9
    assert abs(check.measured_rho - pd.rho) < 1e-12
    # On the single link the derivative share speeds convergence: 6 trials to 1e-6, not 20.
    fast = design.p_gain(LINK, YD, XD0, derivative_share=0.3).check()
    assert fast.measured_trials_to < design.p_gain(LINK, YD, XD0).check().measured_trials_to


def test_the_side_by_side_table_of_the_docs_runs(capfd):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "designs.py"
    spec = importlib.util.spec_from_file_location("designs", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main()
    table = capfd.readouterr().out.splitlines()
    assert len(table) == 7 and table[2].startswith("| single link (paper) | rho-optimal | 0 | 0 | 1 | 1 |")
    assert "diverged in trial 2" in table[3]


def test_the_largest_norm_of_a_stack_is_that_of_each_matrix_in_turn():
    """_validate.largest_norm (condition (4) along a design check's trials, and its analogue
    for relative degree d) takes one stacked SVD call: the same number as numpy's 2-norm of
    each matrix in turn, bit for bit, and the first non-finite matrix named by its index."""
    from ilc import _validate

    rng = np.random.default_rng(11)
    for _ in range(500):
        rows, cols, count = rng.integers(1, 6), rng.integers(1, 6), rng.integers(1, 30)
        stack = rng.normal(size=(count, rows, cols)) * 10.0 ** rng.integers(-150, 150)
        by_matrix = max(float(np.linalg.norm(m, 2)) for m in stack)
        assert _validate.largest_norm("M", iter(stack)) == by_matrix
    assert _validate.largest_norm("M", iter([])) == 0.0
    stack = np.ones((4, 2, 2))
    stack[2, 1, 0] = np.nan
    stack[3, 0, 0] = np.inf
    with pytest.raises(ilc.ParameterError, match=r"^M: not finite at state = 2$"):
        _validate.largest_norm("M", iter(stack), "state")
