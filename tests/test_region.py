"""Issue 16, class 8: guarantees outside their region. For a plant whose constants and
condition (4) are estimated over a box of states (the two-link arm), a run given that
box says where its state first leaves it (the result's ``left_region`` and a
``RegionWarning``); it used to leave the box, diverge or stall with no word."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import warnings

import numpy as np
import pytest

import ilc
from ilc import theory

ARM = ilc.TwoLinkArm(dt=0.02)
N = 50
X0 = np.array([-np.pi / 2, 0.0, 0.0, 0.0])  # hanging
_T = np.arange(N) * ARM.dt
X_D, Y_D = ARM.rollout(X0, np.vstack([np.sin(2 * _T), 0.4 * np.sin(3 * _T)]))  # a reachable swing (A1)
# L = gamma (A(1) B(x0))^+, constant: rho < 1 over the default box for these gammas.
_PINV = np.linalg.pinv(ARM.output_matrix(1) @ ARM.input_matrix(0, X0))
STAYS = ilc.LearningLaw(0.1 * _PINV)   # rho = 0.91; its states stay in the box
LEAVES = ilc.LearningLaw(0.3 * _PINV)  # rho = 0.73; trial 1 leaves the box
DIVERGES = ilc.LearningLaw(0.5 * _PINV)  # rho = 0.55; leaves the box in trial 1, diverges in trial 6


def analysis(law):
    with warnings.catch_warnings():
        warnings.simplefilter("error", theory.ConditionWarning)  # condition (4) holds: no warning
        return theory.analyze(ARM, law, Y_D, X0, lifted_power=0)


def run(law, trials=12, **kwargs):
    return ilc.LearningRun(ARM, law, Y_D, X0, trials=trials, **kwargs)


def first_exit(x, lower, upper):
    """(trial, step, state) of the first x_i(k) outside the box, from the history (T, p, n+1)."""
    outside = (x < lower[None, :, None]) | (x > upper[None, :, None])
    if not outside.any():
        return None
    i, k, j = np.argwhere(outside.transpose(0, 2, 1))[0]  # ordered by trial, step, state
    return int(i), int(k), int(j)


def test_the_analysis_says_which_box_its_estimates_hold_over():
    report = analysis(LEAVES)
    assert report.constants.rho < 1 and not report.constants.exact
    lower, upper = report.region
    x_d = report.inversion.x  # X_D up to round-off
    lo, hi = x_d.min(axis=1), x_d.max(axis=1)
    pad = 0.1 * (hi - lo) + 0.1  # the documented default: the box around x_d, widened
    np.testing.assert_array_equal(lower, lo - pad)
    np.testing.assert_array_equal(upper, hi + pad)
    assert report.region is report.constants.region
    assert any("estimated over the box of states" in line for line in report.lines())
    given = (lower - 1.0, upper + 1.0)
    np.testing.assert_array_equal(theory.analyze(ARM, LEAVES, Y_D, X0, region=given, lifted_power=0).region[0], given[0])


def test_exact_constants_have_no_region():
    link = ilc.SingleLink()
    ref, x0 = link.reference(horizon=20)
    assert theory.analyze(link, ilc.LearningLaw([[2.0, 2.0]]), ref, x0, lifted_power=0).region is None
    ltv = ilc.LinearTimeVarying(A=[[0.9, 0.1], [0.0, 0.8]], B=[[0.0], [0.1]], C=[[1.0, 1.0]])
    assert theory.proof_constants(ltv, ilc.LearningLaw([[5.0]]), np.ones((1, 11)), np.zeros(2))[0].region is None
    # Estimated constants (an expression plant, B constant so rho is exact): a region.
    lin = ilc.ExpressionPlant(states=["a", "b"], inputs=["u"], f=["0.9*a + 0.1*b", "0.8*b"], B=[["0"], ["0.1"]], A=[["1", "1"]])
    assert theory.proof_constants(lin, ilc.LearningLaw([[5.0]]), np.ones((1, 11)), np.zeros(2))[0].region is not None


def test_a_run_that_leaves_the_box_of_its_theory_says_where_once():
    region = analysis(LEAVES).region
    with pytest.warns(theory.RegionWarning) as caught:
        res = run(LEAVES, region=region).run()
    assert len([w for w in caught if w.category is theory.RegionWarning]) == 1
    got = res.left_region
    assert (got.trial, got.step, got.state) == first_exit(res.x, *region) == (1, 21, 2)
    assert got.value == res.x[1, 2, 21] and (got.lower, got.upper) == (region[0][2], region[1][2])
    assert not got.lower <= got.value <= got.upper
    message = str(next(w for w in caught if w.category is theory.RegionWarning).message)
    for part in ("trial 1", "step k = 21", "x[2] = ", f"{got.upper:.6g}", "estimated over that box only",
                 "neither the convergence nor the bounds are guaranteed"):
        assert part in message, part
    assert issubclass(theory.RegionWarning, theory.ConditionWarning)
    # The same record without the history (the engine checks each step).
    with pytest.warns(theory.RegionWarning):
        assert run(LEAVES, region=region, keep_history=False).run().left_region == got


def test_the_issue_case_a_run_with_rho_below_one_diverges_after_leaving_its_box():
    # rho = 0.55 < 1 over the box, yet the run diverges: the warning comes first, and
    # the trials completed carry the record.
    region = analysis(DIVERGES).region
    with pytest.warns(theory.RegionWarning, match=r"trial 1, step k = 17"):
        with pytest.raises(ilc.DivergenceError) as err:
            run(DIVERGES, trials=40, region=region).run()
    assert err.value.trial == 6
    left = err.value.result.left_region
    assert (left.trial, left.step, left.state) == first_exit(err.value.result.x, *region) == (1, 17, 2)


def test_a_run_that_stays_inside_has_no_record_no_warning_and_the_same_numbers():
    region = analysis(STAYS).region
    with warnings.catch_warnings():
        warnings.simplefilter("error", theory.ConditionWarning)
        watched = run(STAYS, trials=30, region=region).run()
    plain = run(STAYS, trials=30).run()
    assert watched.left_region is None and plain.left_region is None
    assert first_exit(watched.x, *region) is None
    for f in dataclasses.fields(plain):
        a, b = getattr(plain, f.name), getattr(watched, f.name)
        if isinstance(a, np.ndarray):
            assert a.tobytes() == b.tobytes(), f.name  # bit for bit
    # A run that leaves: the same numbers as without the region too.
    with pytest.warns(theory.RegionWarning):
        left = run(LEAVES, region=analysis(LEAVES).region).run()
    assert left.x.tobytes() == run(LEAVES).run().x.tobytes()


def test_the_single_link_with_a_region_gives_the_fused_kernels_numbers():
    link = ilc.SingleLink()
    ref, x0 = link.reference(horizon=60)
    law, d = ilc.LearningLaw([[2.0, 2.0]]), ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=2)
    plain = ilc.LearningRun(link, law, ref, x0, trials=10, disturbance=d).run()
    box = (np.array([-1.0, -1.0]), np.array([1.0, 1.0]))
    with pytest.warns(theory.RegionWarning):
        watched = ilc.LearningRun(link, law, ref, x0, trials=10, disturbance=d, region=box).run()
    assert (watched.left_region.trial, watched.left_region.step, watched.left_region.state) == first_exit(watched.x, *box)
    assert watched.x.tobytes() == plain.x.tobytes() and watched.next_input.tobytes() == plain.next_input.tobytes()


@pytest.mark.parametrize("region, error, match", [
    ((np.zeros(3), np.ones(4)), ilc.DimensionError, r"region lower corner: expected shape \(4,\)"),
    ((np.zeros(4), np.array([1.0, 1.0, -1.0, 1.0])), ilc.ParameterError,
     r"region: lower corner exceeds upper corner in coordinate 2"),
    ((np.full(4, np.nan), np.ones(4)), ilc.ParameterError, r"region lower corner: must be finite"),
    ((np.zeros(4), np.ones(4), np.ones(4)), ilc.ArgumentTypeError, r"region: expected a pair \(lower, upper\)"),
    (np.zeros(4), ilc.ArgumentTypeError, r"region: expected a pair"),
])
def test_a_bad_region_is_refused_by_name(region, error, match):
    with pytest.raises(error, match=match):
        run(STAYS, region=region)
    with pytest.raises(error, match=match):
        theory.proof_constants(ARM, STAYS, Y_D, X0, region=region)


def test_a_logged_run_counts_the_trial_from_its_start_and_warns_once(tmp_path):
    region = analysis(LEAVES).region
    expected = run(LEAVES, trials=20, region=region, keep_history=False)
    with pytest.warns(theory.RegionWarning):
        direct = expected.run()
    with pytest.warns(theory.RegionWarning) as caught:
        logged = expected.run(log=tmp_path / "log")  # in groups of 1, 4, ... trials
    assert len([w for w in caught if w.category is theory.RegionWarning]) == 1
    assert logged.left_region == direct.left_region
    # The log of a run with a region is that of the run without (the region changes no number).
    run(LEAVES, trials=20, keep_history=False).run(log=tmp_path / "log", resume=True)


def two_link_toml(path, gain):
    path.write_text(
        '[plant]\nmodel = "two_link_arm"\ndt = 0.02\n'
        f"[reference]\nvalues = {json.dumps(Y_D.tolist())}\nx0 = {json.dumps(X0.tolist())}\n"
        f"[law]\nlearning_gain = {json.dumps(gain.learning_gain.tolist())}\n"
        "[disturbance]\nb_w = 0.0\nb_v = 0.0\nb_x0 = 0.0\n[run]\ntrials = 12\n")
    return path


def test_ilc_run_watches_the_box_ilc_analyze_prints(tmp_path):
    cfg = two_link_toml(tmp_path / "arm.toml", LEAVES)
    done = subprocess.run([sys.executable, "-m", "ilc", "analyze", str(cfg)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "estimated over the box of states [-1.6897, " in done.stdout
    out = tmp_path / "run.json"
    done = subprocess.run([sys.executable, "-m", "ilc", "run", str(cfg), "--no-plot", "--quiet", "--json", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "warning: trial 1, step k = 21: the state left the region of the guarantees, x[2] = " in done.stdout
    report = json.loads(out.read_text())
    assert report["left_region"]["trial"] == 1 and report["left_region"]["state"] == 2
    assert report["theory"]["region"][1] == pytest.approx(analysis(LEAVES).region[1].tolist())
