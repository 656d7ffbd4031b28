"""Trial logs (ilc.log): a logged run equals the unlogged one, a resumed run equals the
uninterrupted one bit for bit, damaged logs are detected and named, and Ctrl-C or
SIGKILL lose no completed trial (in the API and the CLI)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import warnings

import numpy as np
import pytest

import ilc
from ilc import log as ilc_log

NOISE = ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=4)


def single(trials=40, keep_history=True, disturbance=NOISE, **kw):
    plant = ilc.SingleLink()
    ref, x0 = plant.reference(horizon=60)
    return ilc.LearningRun(plant, ilc.LearningLaw([[2.0, 2.0]]), ref, x0, trials=trials, disturbance=disturbance,
                           keep_history=keep_history, alpha=1.1, **kw)


def batch(trials=30, realizations=37, per_realization=True):
    plant = ilc.SingleLink()
    ref, x0 = plant.reference(horizon=60)
    return ilc.BatchRun(plant, ilc.LearningLaw([[2.0, 2.0]]), ref, x0, realizations=realizations, trials=trials,
                        disturbance=NOISE, per_realization=per_realization)


def same_single(a, b):
    for name in ("max_abs_error", "sup_norm_error", "alpha_norm_error", "error_norm", "experiments", "next_input", "u", "x", "y", "e"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None and y is None) or np.array_equal(x, y), name


def same_batch(a, b):
    assert np.array_equal(a.batch_max_abs_error, b.batch_max_abs_error)
    assert (a.max_abs_error is None and b.max_abs_error is None) or np.array_equal(a.max_abs_error, b.max_abs_error)
    assert np.array_equal(a.next_input, b.next_input)


@pytest.fixture
def small_groups(monkeypatch):
    # Groups of one or a few trials, so that every test crosses many checkpoints.
    monkeypatch.setattr(ilc_log, "_GROUP_SECONDS", 1e-4)


@pytest.mark.parametrize("keep_history", [False, True])
def test_a_logged_single_run_equals_the_unlogged_one(tmp_path, small_groups, keep_history):
    run = single(keep_history=keep_history)
    same_single(run.run(), run.run(log=tmp_path / "log"))
    # Resuming a complete log runs nothing and gives the same result.
    same_single(run.run(), run.run(log=tmp_path / "log", resume=True))


@pytest.mark.parametrize("per_realization", [False, True])
def test_a_logged_batch_equals_the_unlogged_one(tmp_path, small_groups, per_realization):
    run = batch(per_realization=per_realization)
    same_batch(run.run(), run.run(log=tmp_path / "log"))


def test_given_per_trial_disturbances_are_sliced_per_group(tmp_path, small_groups):
    rng = np.random.default_rng(0)
    d = ilc.Disturbance(w=1e-4 * rng.standard_normal((25, 2, 60)), x0_error=1e-4 * rng.standard_normal((25, 2)))
    run = single(trials=25, disturbance=d)
    same_single(run.run(), run.run(log=tmp_path))


def interrupt_after(monkeypatch, appends):
    """Makes the log's append raise KeyboardInterrupt after `appends` appends."""
    real = ilc_log.TrialLog.append
    calls = {"n": 0}

    def append(self, rows, inputs):
        real(self, rows, inputs)
        calls["n"] += 1
        if calls["n"] == appends:
            raise KeyboardInterrupt

    monkeypatch.setattr(ilc_log.TrialLog, "append", append)
    return lambda: monkeypatch.setattr(ilc_log.TrialLog, "append", real)


@pytest.mark.parametrize("make", [single, batch])
def test_a_run_stopped_part_way_resumes_to_the_uninterrupted_result(tmp_path, monkeypatch, small_groups, make):
    run = make()
    whole = run.run()
    restore = interrupt_after(monkeypatch, 3)
    with pytest.raises(KeyboardInterrupt) as info:
        run.run(log=tmp_path)
    done = info.value.log_completed
    assert 0 < done < run.trials
    restore()
    resumed = run.run(log=tmp_path, resume=True)
    (same_single if make is single else same_batch)(whole, resumed)


def test_a_log_of_another_run_or_an_existing_log_is_refused(tmp_path):
    single(trials=5).run(log=tmp_path)
    with pytest.raises(ilc.LogError, match="already holds"):
        single(trials=5).run(log=tmp_path)
    with pytest.raises(ilc.LogError, match="different run: keep_history"):
        single(trials=6, keep_history=False).run(log=tmp_path, resume=True)
    # (more trials than the log holds extend it: tests/test_progress.py)
    with pytest.raises(ilc.ArgumentTypeError, match="resume"):
        single(trials=5).run(log=tmp_path, resume="yes")


def record_size(run):
    p, r, m = run.plant.dims
    n = run.horizon
    width = m + 4 + ((n * r + (n + 1) * (p + 2 * m)) if run.keep_history else 0)
    return ilc_log._RECORD.size + 8 * width + ilc_log._CRC.size


def test_a_damaged_record_before_the_checkpoint_is_named(tmp_path):
    run = single(trials=8, keep_history=False)
    run.run(log=tmp_path)
    data = bytearray((tmp_path / "trials.log").read_bytes())
    size = record_size(run)
    data[3 * size + 30] ^= 0xFF  # a byte of trial 3's payload
    (tmp_path / "trials.log").write_bytes(bytes(data))
    with pytest.raises(ilc.LogError, match=r"record of trial 3 .*byte %d.* corrupted \(crc mismatch\)" % (3 * size)):
        run.run(log=tmp_path, resume=True)
    (tmp_path / "trials.log").write_bytes(bytes(data[: 5 * size + 7]))
    with pytest.raises(ilc.LogError, match="record of trial 3"):
        run.run(log=tmp_path, resume=True)


def test_a_truncated_record_after_the_checkpoint_is_dropped_and_named(tmp_path):
    run = single(trials=8, keep_history=False)
    whole = run.run()
    log = ilc.TrialLog(tmp_path, ilc_log._describe(run), 6, resume=False)
    rows = np.column_stack([whole.max_abs_error, whole.sup_norm_error, whole.alpha_norm_error, whole.error_norm,
                            whole.saturated])
    # Three trials complete (records and checkpoint), then half a record of the fourth,
    # as a kill during the write leaves it.
    part = single(trials=3, keep_history=False).run()
    log.append(rows[:3], part.next_input)
    with open(tmp_path / "trials.log", "ab") as f:
        f.write(b"ILCR" + b"\x20\x00")
    with pytest.warns(ilc_log.LogNote, match="truncated"):
        resumed = run.run(log=tmp_path, resume=True)
    same_single(whole, resumed)


def test_a_damaged_checkpoint_is_named(tmp_path):
    run = single(trials=4, keep_history=False)
    run.run(log=tmp_path)
    data = bytearray((tmp_path / "checkpoint.bin").read_bytes())
    data[-9] ^= 1
    (tmp_path / "checkpoint.bin").write_bytes(bytes(data))
    with pytest.raises(ilc.LogError, match="checkpoint.bin is corrupted"):
        run.run(log=tmp_path, resume=True)


def test_ctrl_c_in_a_long_single_run_keeps_the_completed_trials():
    # About 2 s of trials (a zero gain keeps the numbers tame at a long horizon): long
    # enough to run on a worker thread and to be interrupted at 0.3 s.
    plant = ilc.SingleLink()
    ref, x0 = plant.reference(horizon=600)

    def run_of(trials):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ilc.theory.ConditionWarning)  # L = 0: rho = 1, no learning
            return ilc.LearningRun(plant, ilc.LearningLaw([[0.0, 0.0]]), ref, x0, trials=trials, keep_history=False)

    run = run_of(300_000)
    timer = threading.Timer(0.3, lambda: signal.raise_signal(signal.SIGINT))
    timer.start()
    start = time.perf_counter()
    try:
        with pytest.raises(KeyboardInterrupt) as info:
            run.run()
    finally:
        timer.cancel()
    assert time.perf_counter() - start < 0.3 + 0.5
    done = info.value.result
    assert 0 < done.trials < run.trials
    same_single(run_of(done.trials).run(), done)


def test_trial_by_trial_keeps_its_state_in_the_log(tmp_path):
    plant = ilc.SingleLink()
    ref, x0 = plant.reference(horizon=60)
    law = ilc.LearningLaw([[2.0, 2.0]])

    def machine(u):  # the "hardware": the model, as a stand-in
        _, y = plant.rollout(x0, u)
        return y

    plain = ilc.TrialByTrial(law, ref)
    for _ in range(6):
        plain.record(machine(plain.input))
    first = ilc.TrialByTrial(law, ref, log=tmp_path)
    for _ in range(4):
        first.record(machine(first.input))
    del first  # the session ends
    second = ilc.TrialByTrial(law, ref, log=tmp_path)
    assert second.trial == 4
    for _ in range(2):
        second.record(machine(second.input))
    assert np.array_equal(second.input, plain.input)
    assert np.array_equal(second.max_abs_error, plain.max_abs_error)
    logged = second.logged_trials()
    assert logged["u"].shape == (6, 1, 60) and logged["y"].shape == (6, 2, 61)
    assert np.array_equal(logged["e"][5], ref - machine(logged["u"][5]))


def cli(*args):
    return [sys.executable, "-m", "ilc", *args]


def test_cli_sigkill_part_way_then_resume_gives_the_uninterrupted_json(tmp_path):
    args = ["reproduce", "--trials", "2000", "--batch", "1000", "--no-plot", "--quiet"]
    subprocess.run(cli(*args, "--json", str(tmp_path / "whole.json")), check=True, capture_output=True)
    log = tmp_path / "log"
    proc = subprocess.Popen(cli(*args, "--log", str(log), "--json", str(tmp_path / "killed.json")),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    # Kill it once it has checkpointed some trials but not all.
    deadline = time.time() + 60
    killed_at = None
    while time.time() < deadline and proc.poll() is None:
        if (log / "checkpoint.bin").exists():
            data = (log / "checkpoint.bin").read_bytes()
            done = int.from_bytes(data[4:12], "little") if len(data) >= 12 else 0
            if 0 < done:
                proc.send_signal(signal.SIGKILL)
                killed_at = done
                break
        time.sleep(0.002)
    proc.wait()
    assert killed_at is not None and killed_at < 2000, "the run ended before it could be killed"
    assert not (tmp_path / "killed.json").exists()
    res = subprocess.run(cli(*args, "--log", str(log), "--resume", "--json", str(tmp_path / "resumed.json")),
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    whole = json.loads((tmp_path / "whole.json").read_text())
    resumed = json.loads((tmp_path / "resumed.json").read_text())
    assert resumed == whole
    # One record per trial, in order, none missing or duplicated.
    size = ilc_log._RECORD.size + 8 * 3 + ilc_log._CRC.size  # a batch's record: max |e| per output, samples at a limit
    data = (log / "trials.log").read_bytes()
    assert len(data) == 2000 * size
    assert [int.from_bytes(data[i * size + 8:i * size + 16], "little") for i in range(2000)] == list(range(2000))


def test_cli_sigint_exits_within_a_second_with_the_trials_in_the_log(tmp_path):
    log = tmp_path / "log"
    proc = subprocess.Popen(cli("reproduce", "--trials", "100000", "--batch", "2000", "--no-plot", "--quiet",
                                "--log", str(log)), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and not (log / "checkpoint.bin").exists():
        time.sleep(0.01)
    time.sleep(0.3)
    sent = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=10)
    took = time.perf_counter() - sent
    assert proc.returncode == 130, err
    assert took < 1.0, took
    assert "interrupted" in err and "--resume" in err and err.count("\n") == 1, err
    done = int(err.split(";")[1].split()[0])
    size = ilc_log._RECORD.size + 8 * 3 + ilc_log._CRC.size  # a batch's record: max |e| per output, samples at a limit
    assert done > 0 and (log / "trials.log").stat().st_size == done * size


@pytest.mark.parametrize("batch", [False, True])
def test_cli_sigint_without_a_log_writes_the_completed_trials(tmp_path, batch):
    # A long single run (stopped inside the core) and a long batch (run in groups of
    # trials in memory): the JSON holds the completed trials, marked interrupted.
    out = tmp_path / "out.json"
    if batch:
        args = ["reproduce", "--trials", "100000", "--batch", "4000", "--no-disturbance"]
    else:
        # L = 0 keeps the numbers tame at a long horizon; ~20 s of trials, no history.
        (tmp_path / "long.toml").write_text("[reference]\nhorizon = 600\n[law]\nlearning_gain = [[0.0, 0.0]]\n"
                                            "[disturbance]\nb_w = 0.0\nb_v = 0.0\nb_x0 = 0.0\n"
                                            "[run]\ntrials = 3000000\nkeep_history = false\n")
        args = ["run", str(tmp_path / "long.toml")]
    proc = subprocess.Popen(cli(*args, "--no-plot", "--quiet", "--json", str(out)), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    time.sleep(4.0)  # past the start-up (imports, the theory) even on a loaded machine; the runs last > 20 s
    sent = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    took = time.perf_counter() - sent
    assert proc.returncode == 130, err
    last = err.strip().splitlines()[-1]   # after the warning that L = 0 fails condition (4)
    assert last.startswith("ilc: interrupted; ") and "trials complete, written to" in last, err
    report = json.loads(out.read_text())
    assert report["interrupted"] is True
    done = report["trials"]
    assert 0 < done == len(report["max_abs_error"]) < (100000 if batch else 3000000)
    # The run stops within a trial (or a group of trials); then the JSON of every
    # completed trial (~10^5-10^6 of them here) is written, which takes seconds.
    assert took < 15.0, took


def test_a_ctrl_c_during_a_write_is_raised_after_the_records_and_their_checkpoint(tmp_path):
    """The records of a group and their checkpoint are written together: a SIGINT that
    arrives between them (here: sent from inside the records' write) is raised after."""
    import os

    log = ilc.TrialLog(tmp_path, {"kind": "test"}, 2, resume=False)
    real_fsync = os.fsync

    def fsync_then_sigint(fd):
        real_fsync(fd)
        os.kill(os.getpid(), signal.SIGINT)

    os.fsync = fsync_then_sigint
    try:
        with pytest.raises(KeyboardInterrupt):
            log.append(np.ones((3, 2)), np.zeros(4))
    finally:
        os.fsync = real_fsync
    assert log.completed == 3
    again = ilc.TrialLog(tmp_path, {"kind": "test"}, 2, resume=True)
    assert again.completed == 3 and not again.notes


@pytest.mark.parametrize("kind", ["single", "batch", "trial_by_trial"])
def test_a_checkpoint_of_another_run_is_named_not_reshaped(tmp_path, kind):
    # Adversarial run: a checkpoint copied from another run (valid crc, another size)
    # raised numpy's "cannot reshape array of size 3 into shape (3,1,3)" on resume.
    import shutil

    link = ilc.SingleLink()
    law = ilc.LearningLaw([[2.0, 2.0]])

    def make(horizon, directory):
        ref, x0 = link.reference(horizon=horizon)
        if kind == "single":
            ilc.LearningRun(link, law, ref, x0, trials=2).run(log=directory)
        elif kind == "batch":
            ilc.BatchRun(link, law, ref, x0, realizations=3, trials=2).run(log=directory)
        else:
            learner = ilc.TrialByTrial(law, ref, log=directory)
            learner.record(link.rollout(x0, learner.input)[1])
        return ref, x0

    ref, x0 = make(10, tmp_path / "this")
    make(12, tmp_path / "other")
    shutil.copy(tmp_path / "other" / "checkpoint.bin", tmp_path / "this" / "checkpoint.bin")
    with pytest.raises(ilc.LogError, match="checkpoint.bin holds an input of .* values, this run's has .*another run's"):
        if kind == "single":
            ilc.LearningRun(link, law, ref, x0, trials=2).run(log=tmp_path / "this", resume=True)
        elif kind == "batch":
            ilc.BatchRun(link, law, ref, x0, realizations=3, trials=2).run(log=tmp_path / "this", resume=True)
        else:
            ilc.TrialByTrial(law, ref, log=tmp_path / "this")


def test_a_logged_run_whose_first_trial_diverges_raises_the_divergence(tmp_path):
    # no trial reaches the log, so there is no checkpoint to rebuild a result from (the
    # grouped runs of issue 14 then raised AttributeError; adversarial cases 511, 1654)
    plant = ilc.LinearTimeVarying([[1e200]], [[1.0]], [[1.0]])
    run = ilc.LearningRun(plant, ilc.LearningLaw([[0.5]]), np.ones((1, 5)), [1.0], trials=3, transient_warning=None)
    with pytest.raises(ilc.DivergenceError) as caught:
        run.run(log=tmp_path / "log")
    assert caught.value.trial == 0 and caught.value.result.trials == 0
