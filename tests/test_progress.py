"""progress=True on LearningRun.run and BatchRun.run: a progress bar, and the run made of
groups of trials continued from one another, with the plain run's numbers bit for bit
(also when it diverges, and for the first exit from a region); the groups of a logged
run report errors counted from the run's first trial; a finished log is extended by
resuming it with more trials."""

import sys
import warnings

import numpy as np
import pytest

import ilc
from ilc import _progress
from ilc import log as ilc_log

SINGLE = ("max_abs_error", "sup_norm_error", "alpha_norm_error", "error_norm", "saturated", "next_input", "u", "x", "y", "e")
BATCH = ("batch_max_abs_error", "max_abs_error", "next_input", "saturated")


@pytest.fixture
def small_groups(monkeypatch):
    # Groups of 1, 4, 16, ... trials: every run below is several groups.
    monkeypatch.setattr(ilc_log, "_GROUP_SECONDS", 1e-9)


def same(a, b, names):
    for name in names:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert np.array_equal(x, y), name


def noisy():
    return ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=7)


LAWS = {
    "p": ilc.LearningLaw([[2.0, 2.0]]),
    "filtered_deviation": ilc.FilteredLaw(learning_gain=[[2.0, 2.0]], q_cutoff=2.0, filter_deviation=True),
    "gradient_own_beta": ilc.GradientLaw(),
    "norm_optimal": ilc.NormOptimalLaw(r_weight=1e-3),
}


@pytest.mark.parametrize("name", sorted(LAWS))
def test_a_progress_run_equals_the_plain_run(name, small_groups, capfd):
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    run = ilc.LearningRun(link, LAWS[name], reference, x0, trials=30, disturbance=noisy(), u0=np.full((1, 60), 0.1))
    plain = run.run()
    shown = run.run(progress=True)
    same(plain, shown, SINGLE)
    assert shown.experiments == plain.experiments and shown.left_region is None
    assert "30/30" in capfd.readouterr().err  # the bar, forced although stderr is no terminal


@pytest.mark.parametrize("name", sorted(LAWS))
def test_a_progress_batch_equals_the_plain_batch(name, small_groups, capfd):
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    batch = ilc.BatchRun(link, LAWS[name], reference, x0, realizations=5, trials=25, disturbance=noisy(), u0=np.full((1, 60), 0.1))
    same(batch.run(), batch.run(progress=True), BATCH)
    assert "25/25" in capfd.readouterr().err


def diverging():
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ilc.theory.ConditionWarning)  # rho = 16.6: it diverges, as it should
        return ilc.LearningRun(link, ilc.LearningLaw([[2.0, 60.0]]), reference, x0, trials=2000)


def test_a_diverging_progress_run_raises_the_plain_runs_error(small_groups):
    run = diverging()
    with pytest.raises(ilc.DivergenceError) as plain:
        run.run()
    with pytest.raises(ilc.DivergenceError) as shown:
        run.run(progress=True)
    assert plain.value.trial == 222  # (the numbers of this run; the groups end at trials 1, 5, 21, 85, 341)
    for attr in ("trial", "step", "completed"):
        assert getattr(shown.value, attr) == getattr(plain.value, attr), attr
    assert str(shown.value) == str(plain.value)
    same(plain.value.result, shown.value.result, SINGLE)


def test_a_diverging_logged_run_counts_its_trials_from_the_start(tmp_path, small_groups):
    # Before: the error and its result were those of the last group (trial 137 of 0..136).
    run = diverging()
    with pytest.raises(ilc.DivergenceError) as plain:
        run.run()
    with pytest.raises(ilc.DivergenceError) as logged:
        run.run(log=tmp_path / "log")
    assert (logged.value.trial, logged.value.completed) == (plain.value.trial, plain.value.completed) == (222, 222)
    assert str(logged.value) == str(plain.value)
    same(plain.value.result, logged.value.result, SINGLE)


def test_a_progress_run_records_the_region_exit_of_the_whole_run(small_groups):
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    box = (np.array([-1.0, -20.0]), np.array([10.0, 20.0]))
    run = ilc.LearningRun(link, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, trials=12, region=box, disturbance=noisy())
    caught = {}
    for key, kwargs in (("plain", {}), ("progress", {"progress": True})):
        with warnings.catch_warnings(record=True) as caught[key]:
            warnings.simplefilter("always")
            result = run.run(**kwargs)
        caught[key + "_result"] = result
    plain, shown = caught["plain_result"], caught["progress_result"]
    # trial 1 is in the second group (trials 1..4): counted from the run's start, not the group's
    assert plain.left_region.trial == 1
    assert shown.left_region == plain.left_region
    same(plain, shown, SINGLE)
    assert [w.category for w in caught["progress"]] == [ilc.theory.RegionWarning]
    assert str(caught["progress"][0].message) == str(caught["plain"][0].message)


def test_progress_without_tqdm_is_an_error_naming_it_and_runs_work_without_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "tqdm", None)  # import tqdm now raises ImportError
    assert not _progress.available()
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    run = ilc.LearningRun(link, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, trials=5)
    assert run.run().trials == 5
    with pytest.raises(ilc.ParameterError, match="^progress: .*tqdm"):
        run.run(progress=True)
    with pytest.raises(ilc.ArgumentTypeError, match="^progress: expected a bool"):
        run.run(progress="yes")


def test_a_finished_log_resumed_with_more_trials_is_extended(tmp_path, small_groups):
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    make = lambda t: ilc.LearningRun(link, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, trials=t, disturbance=noisy())  # noqa: E731
    make(20).run(log=tmp_path / "log")
    same(make(45).run(), make(45).run(log=tmp_path / "log", resume=True), SINGLE)
    with pytest.raises(ilc.LogError, match=r"^trials: .* holds 45 complete trials, more than trials = 30"):
        make(30).run(log=tmp_path / "log", resume=True)


def test_a_finished_batch_log_resumed_with_more_trials_is_extended(tmp_path, small_groups):
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    make = lambda t: ilc.BatchRun(link, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, realizations=4, trials=t, disturbance=noisy())  # noqa: E731
    make(10).run(log=tmp_path / "log")
    same(make(33).run(), make(33).run(log=tmp_path / "log", resume=True), BATCH)


def test_a_logged_run_of_a_filter_of_the_deviation_equals_the_plain_run(tmp_path, small_groups):
    # Before: each group rebuilt the law with its own u0 as the baseline of u - u0.
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    run = ilc.LearningRun(link, LAWS["filtered_deviation"], reference, x0, trials=30, disturbance=noisy(), u0=np.full((1, 60), 0.1))
    same(run.run(), run.run(log=tmp_path / "log"), SINGLE)


def test_the_overhead_script_runs_and_its_pairs_agree():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benches" / "progress.py"
    spec = importlib.util.spec_from_file_location("bench_progress", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.main(["--quick", "--reps", "1"])  # it asserts that every pair gives the same numbers
    assert len(out) == 3 and all(v["plain_s"] > 0 and v["progress_s"] > 0 for v in out.values())


def test_a_log_of_a_law_whose_groups_would_differ_is_refused_naming_the_parameter(tmp_path):
    # Before: logged, they silently gave other numbers than the plain run.
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    gradient = ilc.LearningRun(link, ilc.GradientLaw(), reference, x0, trials=10)
    with pytest.raises(ilc.ParameterError, match=r"^beta: without a given beta"):
        gradient.run(log=tmp_path / "a")
    batch = ilc.BatchRun(link, LAWS["filtered_deviation"], reference, x0, realizations=3, trials=10, u0=np.full((1, 60), 0.1))
    with pytest.raises(ilc.ParameterError, match=r"^filter_deviation: a batch builds its law"):
        batch.run(log=tmp_path / "b")
    with pytest.raises(ilc.ParameterError, match=r"^beta: "):
        ilc.BatchRun(link, ilc.GradientLaw(), reference, x0, realizations=3, trials=10).run(log=tmp_path / "c")
    # a given beta, and a single run's filter of u - u0, log as they run
    same(ilc.LearningRun(link, ilc.GradientLaw(beta=0.1), reference, x0, trials=10).run(),
         ilc.LearningRun(link, ilc.GradientLaw(beta=0.1), reference, x0, trials=10).run(log=tmp_path / "d"), SINGLE)
