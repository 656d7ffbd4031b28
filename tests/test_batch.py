"""Batch runs: against single runs, the same numbers for any split and executor, a real
Dask cluster, the CLI, and Ctrl-C."""

import json
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

import ilc


@pytest.fixture
def paper(link):
    y_d, x0 = link.reference()
    return link, ilc.LearningLaw([[2.0, 2.0]]), y_d, x0


NOISE = ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=8)


def test_batch_realizations_are_single_runs(paper):
    link, law, y_d, x0 = paper
    res = ilc.BatchRun(link, law, y_d, x0, realizations=21, trials=30, disturbance=NOISE).run()
    assert res.vectorized and res.max_abs_error.shape == (21, 30, 2) and res.next_input.shape == (21, 1, 60)
    # realization 0 is the single run with the same seed, bit for bit (one sin for both)
    one = ilc.LearningRun(link, law, y_d, x0, trials=30, disturbance=NOISE, keep_history=False).run()
    np.testing.assert_array_equal(res.max_abs_error[0], one.max_abs_error)
    np.testing.assert_array_equal(res.next_input[0], one.next_input)
    # realizations differ (their own draws) and the batch maximum is their maximum
    assert not np.array_equal(res.max_abs_error[1], res.max_abs_error[2])
    np.testing.assert_array_equal(res.batch_max_abs_error, res.max_abs_error.max(axis=0))
    q = res.quantiles([0.5, 1.0])
    np.testing.assert_array_equal(q[1], res.batch_max_abs_error)


def test_batch_with_different_plants_and_the_generic_kernel(paper):
    link, law, y_d, x0 = paper
    plants = [ilc.SingleLink(Jm=0.012 * (1 + 0.05 * b)) for b in range(5)]
    res = ilc.BatchRun(plants, law, y_d, x0, trials=60).run()
    assert res.realizations == 5
    for b, p in enumerate(plants):
        one = ilc.LearningRun(p, law, y_d, x0, trials=60, keep_history=False).run()
        np.testing.assert_array_equal(res.max_abs_error[b], one.max_abs_error)
    lin = ilc.LinearTimeVarying([[1.0, 0.1], [0.0, 0.9]], [[0.0], [0.1]], [[1.0, 1.0]])
    ref = np.array([np.linspace(0, 1, 11)])
    gen = ilc.BatchRun(lin, ilc.LearningLaw([[5.0]]), ref, np.zeros(2), realizations=4, trials=40,
                       disturbance=ilc.Disturbance(b_w=1e-3, seed=2)).run()
    assert not gen.vectorized
    # the generic kernel is the single run itself: realization 0 is bit-identical
    one = ilc.LearningRun(lin, ilc.LearningLaw([[5.0]]), ref, np.zeros(2), trials=40,
                          disturbance=ilc.Disturbance(b_w=1e-3, seed=2), keep_history=False).run()
    np.testing.assert_array_equal(gen.max_abs_error[0], one.max_abs_error)


def test_same_numbers_for_any_split_and_executor(paper):
    link, law, y_d, x0 = paper
    run = ilc.BatchRun(link, law, y_d, x0, realizations=45, trials=20, disturbance=NOISE)
    whole = run.run()
    with ProcessPoolExecutor(2) as pool:
        split = run.run(executor=pool, chunk_size=7)
    np.testing.assert_array_equal(split.max_abs_error, whole.max_abs_error)
    np.testing.assert_array_equal(split.next_input, whole.next_input)
    np.testing.assert_array_equal(split.batch_max_abs_error, whole.batch_max_abs_error)
    # a chunk is the same realizations as in the whole batch
    part = run.chunk(10, 5).run()
    np.testing.assert_array_equal(part.max_abs_error, whole.max_abs_error[10:15])


def test_dask_local_cluster_gives_identical_results(paper):
    distributed = pytest.importorskip("distributed")
    link, law, y_d, x0 = paper
    run = ilc.BatchRun(link, law, y_d, x0, realizations=64, trials=25, disturbance=NOISE)
    local = run.run()
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            remote = run.run(executor=client.get_executor(), chunk_size=16)
    np.testing.assert_array_equal(remote.max_abs_error, local.max_abs_error)
    np.testing.assert_array_equal(remote.next_input, local.next_input)


def test_summary_mode_and_bad_batches(paper):
    link, law, y_d, x0 = paper
    lean = ilc.BatchRun(link, law, y_d, x0, realizations=40, trials=10, disturbance=NOISE, per_realization=False).run()
    full = ilc.BatchRun(link, law, y_d, x0, realizations=40, trials=10, disturbance=NOISE).run()
    assert lean.max_abs_error is None
    np.testing.assert_array_equal(lean.batch_max_abs_error, full.batch_max_abs_error)
    with pytest.raises(ilc.ParameterError, match="per_realization"):
        lean.quantiles([0.5])
    with pytest.raises(ilc.ParameterError, match="realizations"):
        ilc.BatchRun(link, law, y_d, x0, realizations=0)
    with pytest.raises(ilc.DimensionError, match="plant"):
        ilc.BatchRun([link, link], law, y_d, x0, realizations=3)
    with pytest.raises(ilc.ParameterError, match="disturbance.w"):
        ilc.BatchRun(link, law, y_d, x0, disturbance=ilc.Disturbance(w=np.zeros((2, 60))))
    with pytest.warns(ilc.theory.ConditionWarning):  # rho = 117 in condition (4)
        diverging = ilc.LearningRun(link, ilc.LearningLaw([[2.0, 400.0]]), y_d, x0, trials=400, keep_history=False)
    with pytest.raises(ilc.DivergenceError, match=r"realization 0: trial \d+ diverged at step k = \d+") as info:
        ilc.BatchRun(link, ilc.LearningLaw([[2.0, 400.0]]), y_d, x0, realizations=3, trials=400).run()
    err = info.value
    assert err.realization == 0 and err.trial == err.completed > 0
    with pytest.raises(ilc.DivergenceError) as single:
        diverging.run()
    assert (single.value.trial, single.value.step) == (err.trial, err.step)   # as the single run says


def test_cli_batch_json(tmp_path):
    out = tmp_path / "b.json"
    proc = subprocess.run([sys.executable, "-m", "ilc", "reproduce", "--batch", "200", "--trials", "30", "--json", str(out),
                           "--no-plot", "--quiet"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    d = json.loads(out.read_text())
    assert d["batch"] == 200 and np.array(d["max_abs_error"]).shape == (30, 2)
    link = ilc.SingleLink()
    y_d, x0 = link.reference()
    ref = ilc.BatchRun(link, ilc.LearningLaw([[2.0, 2.0]]), y_d, x0, realizations=200, trials=30,
                       disturbance=ilc.config.DEFAULT_DISTURBANCE).run()
    np.testing.assert_array_equal(np.array(d["max_abs_error"]), ref.batch_max_abs_error)


@pytest.mark.skipif(os.name != "posix", reason="SIGINT")
def test_ctrl_c_stops_a_long_batch_quickly():
    code = ("import ilc; l = ilc.SingleLink(); r, x0 = l.reference(); print('ready', flush=True); "
            "ilc.BatchRun(l, ilc.LearningLaw([[2.0, 2.0]]), r, x0, realizations=200000, trials=2000, per_realization=False).run()")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(0.5)  # well inside the run (it would take minutes)
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=10)
    elapsed = time.monotonic() - sent
    assert "KeyboardInterrupt" in err
    # The run would take minutes; the answer comes within a trial of a group (ms) plus the
    # interpreter's exit, which took over 1 s on a loaded 2-core machine: 3 s is the bound.
    assert elapsed < 3.0, elapsed


def _condition_warnings(record):
    return [str(w.message) for w in record if issubclass(w.category, ilc.theory.ConditionWarning)]


def _rho_by_hand(plant, gain):
    """|1 - L A(k+1) B|, the same at every k for the single link (B does not depend on x)."""
    x = np.zeros(2)
    return abs(1.0 - (gain @ plant.output_matrix(1) @ plant.input_matrix(0, x)).item())


def test_a_batch_warns_when_condition_4_fails_as_a_single_run_does(paper):
    """A batch of law (3) whose gain fails condition (4) gives the ConditionWarning a
    LearningRun of its plant gives, once: not again for its chunks or its groups of
    trials; a gain that satisfies it gives none."""
    import warnings

    link, law, y_d, x0 = paper
    bad = ilc.LearningLaw([[2.0, 400.0]])
    with warnings.catch_warnings(record=True) as single:
        warnings.simplefilter("always")
        ilc.LearningRun(link, bad, y_d, x0, trials=5, transient_warning=None)
    with warnings.catch_warnings(record=True) as batch:
        warnings.simplefilter("always")
        run = ilc.BatchRun(link, bad, y_d, x0, realizations=4, trials=5, transient_warning=None)
    rho = _rho_by_hand(link, bad.learning_gain)
    assert _condition_warnings(batch) == _condition_warnings(single) == [
        f"condition (4) fails for this plant and law: rho = {rho:.6g} >= 1; the learning may diverge"]
    with warnings.catch_warnings(record=True) as parts:
        warnings.simplefilter("always")
        run.chunk(1, 2)
        assert run.run(progress=True).batch_max_abs_error.shape == (5, 2)  # in groups of trials
    assert _condition_warnings(parts) == []
    with warnings.catch_warnings(record=True) as good:
        warnings.simplefilter("always")
        ilc.BatchRun(link, law, y_d, x0, realizations=4, trials=5)
    assert _condition_warnings(good) == []


def test_a_batch_of_plants_names_how_many_fail_condition_4_and_the_worst():
    """Plants that differ: the warning counts the distinct plants that fail condition (4)
    and names the realization of the worst (the first of equal ones), whose rho is its
    single run's."""
    import warnings

    heavy, light = ilc.SingleLink(Jl=0.5), ilc.SingleLink(Jl=0.05)
    y_d, x0 = heavy.reference()
    law = ilc.LearningLaw([[0.0, 6.0]])
    rho = {"heavy": _rho_by_hand(heavy, law.learning_gain), "light": _rho_by_hand(light, law.learning_gain)}
    assert rho["heavy"] < 1.0 <= rho["light"]  # the lighter link's A(k+1) B is larger
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        ilc.BatchRun([heavy, heavy, light, light], law, y_d, x0, trials=3, first_realization=10, transient_warning=None)
    assert _condition_warnings(record) == [
        f"1 of the 2 distinct plants of this batch; the worst, realization 12: condition (4) fails for this plant and law: "
        f"rho = {rho['light']:.6g} >= 1; the learning may diverge"]
    # Equal plants that are distinct objects tie on rho: the first of them is named.
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        ilc.BatchRun([ilc.SingleLink(Jl=0.05), ilc.SingleLink(Jl=0.05)], law, y_d, x0, trials=3, first_realization=10,
                     transient_warning=None)
    assert _condition_warnings(record) == [
        f"2 of the 2 distinct plants of this batch; the worst, realization 10: condition (4) fails for this plant and law: "
        f"rho = {rho['light']:.6g} >= 1; the learning may diverge"]


def test_a_batch_finds_its_relative_degree_once(paper, monkeypatch):
    """Its transient prediction, its condition check and its law read one relative
    degree, found when the batch is built: condition (4) at x0 is evaluated once for the
    degree and once for the check, and not again when it runs."""
    import ilc.batch

    link, law, y_d, x0 = paper
    calls = []
    evaluate = ilc.batch.condition_at_start

    def counted(*args):
        calls.append(args[1] is None)  # True: the probe for the relative degree
        return evaluate(*args)

    monkeypatch.setattr(ilc.batch, "condition_at_start", counted)
    run = ilc.BatchRun(link, law, y_d, x0, realizations=3, trials=4)
    assert calls == [True, False]
    res = run.run()
    assert calls == [True, False]
    np.testing.assert_array_equal(res.next_input[0], ilc.LearningRun(link, law, y_d, x0, trials=4).run().next_input)
