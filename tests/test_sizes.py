"""Sizes that cannot fit (issue 16, class 5): what a run will hold is known before it
starts, so what cannot fit is refused up front, a ParameterError naming the arguments
and giving the size, in well under a second and before anything is written; what fits
runs. These used to run for ever (a batch of 2**63 trials, a logged run of 10**13),
end in numpy's MemoryError after hours (a 10^5 x 10^5 batch) or abort the process
(SIGABRT from Rust: a callable plant whose B(x, k) is 10^6 x 10^6)."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import textwrap
import time
from concurrent.futures import Executor

import numpy as np
import pytest

import ilc

pytestmark = pytest.mark.filterwarnings("ignore::ilc.theory.ConditionWarning")

RUN = ilc.paper_experiment().learning_run()
PLANT, LAW, REF, X0 = RUN.plant, RUN.law, RUN.reference, RUN.x0


def batch(**kw):
    return ilc.BatchRun(PLANT, LAW, REF, X0, **kw)


def refused(call, *fragments):
    """``call()`` raises ParameterError, quickly, with every fragment in its message."""
    start = time.perf_counter()
    with pytest.raises(ilc.ParameterError) as info:
        call()
    elapsed = time.perf_counter() - start
    assert elapsed < 0.5, elapsed
    message = str(info.value)
    assert "too large" in message, message
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_a_batch_whose_per_realization_metrics_cannot_fit_is_refused_with_the_size():
    message = refused(batch(realizations=100_000, trials=100_000).run, "realizations, trials:", "2e+10 numbers (160 GB)",
                      "per_realization=False")
    assert message.startswith("realizations, trials: too large: the batch's per-realization metrics (B x T x m = 100000 x 100000 x 2)")


@pytest.mark.parametrize("per_realization", [True, False])
def test_trials_that_cannot_end_are_refused(per_realization):
    run = batch(realizations=2, trials=2**63, per_realization=per_realization)
    refused(run.run, "trials", "EB)")


def test_a_large_batch_without_per_realization_metrics_is_accepted():
    # 10^5 x 10^5 holds only T x (m + 1) maxima and B x r x n inputs (4e6 numbers): it
    # is long, not too large. Its memory check passes (on every path) and it starts.
    run = batch(realizations=100_000, trials=100_000, per_realization=False)
    for grouped, chunked in ((True, False), (False, True), (False, False)):
        run._check_memory(grouped, chunked)


@pytest.mark.skipif(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") < 8 * 10**9, reason="needs 8 GB of memory")
def test_a_batch_that_fits_is_not_refused():
    # 10^5 x 10^3 per realization: 2e8 numbers (1.6 GB), 4.8 GB at its peak in groups.
    batch(realizations=100_000, trials=1_000)._check_memory(True, False)


def test_a_moderate_batch_without_per_realization_metrics_runs_and_is_correct():
    full = batch(realizations=20, trials=30, disturbance=RUN.disturbance).run()
    light = batch(realizations=20, trials=30, disturbance=RUN.disturbance, per_realization=False).run()
    assert light.max_abs_error is None
    np.testing.assert_array_equal(light.batch_max_abs_error, full.batch_max_abs_error)
    np.testing.assert_array_equal(light.batch_max_abs_error, full.max_abs_error.max(axis=0))
    np.testing.assert_array_equal(light.next_input, full.next_input)


class _Recording(Executor):
    def __init__(self):
        self.submitted = 0

    def submit(self, fn, /, *args, **kwargs):  # pragma: no cover - must not be reached
        self.submitted += 1
        raise AssertionError("a chunk was submitted")


def test_a_batch_on_an_executor_is_refused_before_any_chunk_is_sent():
    pool = _Recording()
    refused(lambda: batch(realizations=100_000, trials=100_000).run(executor=pool), "160 GB")
    refused(lambda: batch(realizations=2, trials=2**63, per_realization=False).run(executor=pool), "trials:")
    assert pool.submitted == 0


def test_a_vectorized_plant_batch_is_refused():
    import numpy as np  # noqa: F811 - the functions' own

    link = ilc.SingleLink()
    vec = ilc.VectorizedPlant(lambda X, k: X, lambda X, k: np.array([[0.0], [link.dt]]), lambda k: np.eye(2), 2, 1, 2)
    refused(ilc.BatchRun(vec, LAW, REF, X0, realizations=100_000, trials=100_000).run, "realizations, trials:", "160 GB")


def test_a_logged_batch_is_refused_before_the_log_is_written(tmp_path):
    log = tmp_path / "log"
    refused(lambda: batch(realizations=2, trials=10**13).run(log=log), "realizations, trials:", "320 TB")
    refused(lambda: batch(realizations=2, trials=10**13, per_realization=False).run(log=log), "trials:", "240 TB")
    assert not log.exists()


def test_resuming_a_log_with_a_size_that_cannot_fit_leaves_the_log_alone(tmp_path):
    log = tmp_path / "log"
    batch(realizations=2, trials=3).run(log=log)
    before = {p.name: p.read_bytes() for p in log.iterdir()}
    refused(lambda: batch(realizations=2, trials=2**63).run(log=log, resume=True), "trials")
    assert {p.name: p.read_bytes() for p in log.iterdir()} == before


def test_a_logged_single_run_is_refused_before_the_log_is_written(tmp_path):
    log = tmp_path / "log"
    refused(lambda: dataclasses.replace(RUN, trials=10**13).run(log=log), "trials:", "per-trial records", "keep_history=False")
    refused(lambda: dataclasses.replace(RUN, trials=10**16, keep_history=False).run(log=log), "trials:", "(T x 6 = ")
    assert not log.exists()


def test_a_single_run_of_huge_trials_is_refused_with_the_size():
    refused(dataclasses.replace(RUN, trials=10**13).run, "trials:", "numbers (34.4 PB)")
    refused(dataclasses.replace(RUN, trials=2**63, keep_history=False).run, "trials:", "more than 2^64 numbers")


def test_the_iteration_map_of_a_long_horizon_is_refused():
    link = ilc.SingleLink()
    ref, x0 = link.reference(horizon=100_000)
    refused(lambda: ilc.checks.iteration_map(link, LAW, ref, x0), "reference:", "(80 GB)")


def test_the_cli_refuses_huge_trials_with_the_size(tmp_path, capsys):
    # In-process: the command's error path (exit 2 and the message) without a new interpreter.
    from ilc.cli import main

    cases = [
        (["reproduce", "--trials", "10000000000000", "--batch", "2", "--log", str(tmp_path / "a"), "--no-plot", "--quiet"], "240 TB"),
        (["reproduce", "--trials", "10000000000000", "--no-plot", "--quiet"], "PB)"),
        (["reproduce", "--trials", "10000000000000", "--log", str(tmp_path / "b"), "--no-plot", "--quiet"], "PB)"),
    ]
    config = tmp_path / "huge.toml"
    config.write_text(textwrap.dedent("""
        [plant]
        model = "single_link"
        [run]
        trials = 10000000000000
    """))
    cases.append((["run", str(config), "--no-plot", "--quiet", "--log", str(tmp_path / "c")], "PB)"))
    for argv, size in cases:
        start = time.perf_counter()
        with pytest.raises(SystemExit) as info:
            code = main(argv)
            raise SystemExit(code)
        assert info.value.code == 2, argv
        assert time.perf_counter() - start < 1.0, argv
        err = capsys.readouterr().err
        assert "trials: too large" in err and size in err, (argv, err)
    for name in "abc":
        assert not (tmp_path / name).exists() or not any((tmp_path / name).iterdir())


def test_a_callable_plant_whose_input_matrix_cannot_fit_is_refused_not_aborted():
    # A subprocess: before the fix the process died (SIGABRT, "memory allocation of
    # 8000000000000 bytes failed").
    code = textwrap.dedent("""
        import numpy as np, ilc
        N = 10**6
        plant = ilc.CallablePlant(lambda x, k: x, lambda x, k: None, lambda k: None, N, N, 1)
        for call in (lambda: plant._native().input_matrix(0, np.zeros(N)),
                     lambda: ilc.LearningRun(plant, ilc.LearningLaw(np.zeros((N, 1)), relative_degree=1), np.zeros((1, 3)),
                                             np.zeros(N), trials=1).run()):
            try:
                call()
            except ilc.ParameterError as exc:
                assert str(exc).startswith("plant: too large") and "(8.00 TB)" in str(exc), exc
            else:
                raise AssertionError("not refused")
        print("ok")
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", (proc.returncode, proc.stderr[-2000:])
