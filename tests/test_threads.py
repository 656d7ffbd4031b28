"""Objects shared between Python threads: the results are bit-identical to the
single-threaded ones and no call fails; and one seed gives bit-identical batch results
however the batch is split (``BatchRun.chunk``, ``run(executor=..., chunk_size=...)``).

The core releases the GIL, so these calls really overlap: short ones run on the calling
thread, long ones (above the core's inline threshold, ~1e7 operations) on a worker
thread; both kinds are exercised here.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import ilc
from ilc import theory

THREADS = 8
REPEATS = 6


def in_threads(fn, threads: int = THREADS, repeats: int = REPEATS) -> list:
    """``fn(i)`` for i = 0..threads*repeats-1, from ``threads`` threads released together."""
    barrier = threading.Barrier(threads)

    def worker(t):
        barrier.wait()
        return [fn(t * repeats + j) for j in range(repeats)]

    with ThreadPoolExecutor(threads) as pool:
        futures = [pool.submit(worker, t) for t in range(threads)]
        return [r for f in futures for r in f.result()]


def same(a, b) -> bool:
    """Bit-identical arrays (NaN == NaN), or both None."""
    if a is None or b is None:
        return a is None and b is None
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def assert_same_result(res, ref):
    for name in ("max_abs_error", "sup_norm_error", "alpha_norm_error", "next_input", "u", "x", "y", "e"):
        assert same(getattr(res, name), getattr(ref, name)), name


def assert_same_batch(res, ref):
    for name in ("batch_max_abs_error", "max_abs_error", "next_input"):
        assert same(getattr(res, name), getattr(ref, name)), name
    assert res.vectorized == ref.vectorized


def _link_setup(horizon=60):
    plant = ilc.SingleLink()
    reference, x0 = plant.reference(horizon)
    return plant, ilc.LearningLaw([[2.0, 2.0]]), reference, x0


def _ltv_setup():
    rng = np.random.default_rng(3)
    n = 20
    A = np.eye(3) + 0.05 * rng.standard_normal((n, 3, 3))
    B = rng.standard_normal((n, 3, 1))
    C = np.tile([[1.0, 0.5, 0.0]], (n + 1, 1, 1))
    plant = ilc.LinearTimeVarying(A, B, C)
    law = theory.inverse_gain(plant, np.zeros((3, n + 1)), 0.7)
    reference = np.sin(np.linspace(0, 3, n + 1))[None, :]
    return plant, law, reference, np.zeros(3)


def _arm_setup():
    plant = ilc.TwoLinkArm()
    n = 30
    k = np.linspace(0, 1, n + 1)
    reference = np.vstack([0.2 * k, -0.1 * k, np.zeros(n + 1), np.zeros(n + 1)])
    # L = (A B)^+ at the start state, scaled: condition (4) holds near it.
    law = theory.inverse_gain(plant, np.zeros((4, n + 1)), 0.5)
    return plant, law, reference, np.zeros(4)


SETUPS = {"single_link": _link_setup, "linear_time_varying": _ltv_setup, "two_link_arm": _arm_setup}


# --------------------------------------------------------------------------- single runs


@pytest.mark.parametrize("name", SETUPS)
@pytest.mark.parametrize("noise", [False, True], ids=["noise_free", "disturbed"])
def test_one_learning_run_shared_by_threads(name, noise):
    plant, law, reference, x0 = SETUPS[name]()
    d = ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=11) if noise else ilc.Disturbance()
    run = ilc.LearningRun(plant, law, reference, x0, trials=15, disturbance=d)
    ref = run.run()
    for res in in_threads(lambda i: run.run()):
        assert_same_result(res, ref)


def test_long_runs_on_worker_threads_shared_by_threads():
    """Above the inline threshold each call runs on a worker thread of its own, with the
    calling thread polling for Ctrl-C: 8 such calls at once."""
    plant, law, reference, x0 = _link_setup()
    run = ilc.LearningRun(plant, law, reference, x0, trials=8000, keep_history=False,
                          disturbance=ilc.Disturbance(b_w=1e-3, b_v=1e-4, seed=2))
    ref = run.run()
    for res in in_threads(lambda i: run.run(), repeats=1):
        assert_same_result(res, ref)


def test_threads_building_runs_from_one_plant_and_law():
    """Each thread builds its own LearningRun from the shared plant, law and arrays, with
    its own seed; each result equals the one computed alone."""
    plant, law, reference, x0 = _link_setup()

    def make(i):
        return ilc.LearningRun(plant, law, reference, x0, trials=10,
                               disturbance=ilc.Disturbance(b_w=1e-3, b_x0=1e-3, seed=i % 5))

    refs = [make(i).run() for i in range(5)]
    results = in_threads(lambda i: (i % 5, make(i).run()))
    for seed, res in results:
        assert_same_result(res, refs[seed])


@pytest.mark.parametrize("name", SETUPS)
def test_rollouts_of_one_plant_from_threads(name):
    plant, _, reference, x0 = SETUPS[name]()
    p, r, m = plant.dims
    n = reference.shape[1] - 1
    rng = np.random.default_rng(0)
    inputs = [0.1 * rng.standard_normal((r, n)) for _ in range(THREADS * REPEATS)]
    refs = [plant.rollout(x0, u) for u in inputs]
    for i, (x, y) in enumerate(in_threads(lambda i: plant.rollout(x0, inputs[i]))):
        assert same(x, refs[i][0]) and same(y, refs[i][1])


def test_one_law_updates_from_threads():
    plant, law, reference, x0 = _link_setup()
    rng = np.random.default_rng(1)
    cases = [(rng.standard_normal((1, 60)), rng.standard_normal((2, 61))) for _ in range(THREADS * REPEATS)]
    refs = [law.update(u, e) for u, e in cases]
    for i, out in enumerate(in_threads(lambda i: law.update(*cases[i]))):
        assert same(out, refs[i])


def test_trial_by_trial_learners_sharing_a_law():
    """TrialByTrial holds state, so each thread has its own learner; they share the law,
    the plant and the reference."""
    plant, law, reference, x0 = _link_setup(30)

    def learn(_):
        learner = ilc.TrialByTrial(law, reference)
        u = learner.input
        for _ in range(12):
            _, y = plant.rollout(x0, u)
            u = learner.record(y)
        return learner.max_abs_error, u

    ref = learn(0)
    for err, u in in_threads(learn):
        assert same(err, ref[0]) and same(u, ref[1])


def test_theory_of_one_experiment_from_threads():
    plant, law, reference, x0 = _link_setup(20)
    dist = ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3)
    ref = theory.analyze(plant, law, reference, x0, dist, lifted_power=10)
    states = plant.n * reference
    cond = ilc.condition_rho(plant, law, states)

    def work(_):
        return theory.analyze(plant, law, reference, x0, dist, lifted_power=10), ilc.condition_rho(plant, law, states)

    for report, c in in_threads(work):
        assert report.constants == ref.constants and report.bounds == ref.bounds and c == cond
        assert same(report.inversion.u, ref.inversion.u) and same(report.lifted.power_norms, ref.lifted.power_norms)


# --------------------------------------------------------------------------- batches


def _batch(realizations=24, trials=12, per_realization=True, plants=None):
    plant, law, reference, x0 = _link_setup(40)
    return ilc.BatchRun(plants or plant, law, reference, x0, realizations=realizations, trials=trials,
                        disturbance=ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=42),
                        per_realization=per_realization)


def test_one_batch_run_shared_by_threads():
    """Each run() uses all cores (rayon); 8 of them at once share the pool."""
    run = _batch()
    ref = run.run()
    for res in in_threads(lambda i: run.run(), repeats=2):
        assert_same_batch(res, ref)


def test_large_batches_on_worker_threads_shared_by_threads():
    run = _batch(realizations=64, trials=200, per_realization=False)  # 64 x 200 x 40 steps: above the threshold
    ref = run.run()
    for res in in_threads(lambda i: run.run(), threads=4, repeats=1):
        assert_same_batch(res, ref)


def test_single_runs_and_batches_at_once():
    """Different kinds of work on one plant and law, all at the same time."""
    plant, law, reference, x0 = _link_setup(40)
    single = ilc.LearningRun(plant, law, reference, x0, trials=10, disturbance=ilc.Disturbance(b_w=1e-3, seed=4))
    batch = _batch()
    u = np.ones((1, 40))
    refs = {0: single.run(), 1: batch.run(), 2: plant.rollout(x0, u), 3: ilc.condition_rho(plant, law, plant.n * reference)}
    jobs = {0: single.run, 1: batch.run, 2: lambda: plant.rollout(x0, u),
            3: lambda: ilc.condition_rho(plant, law, plant.n * reference)}
    for i, out in enumerate(in_threads(lambda i: jobs[i % 4](), repeats=4)):
        kind = i % 4
        if kind == 0:
            assert_same_result(out, refs[0])
        elif kind == 1:
            assert_same_batch(out, refs[1])
        elif kind == 2:
            assert same(out[0], refs[2][0]) and same(out[1], refs[2][1])
        else:
            assert out == refs[3]


SPLITS = [[24], [12, 12], [1, 23], [23, 1], [5, 7, 11, 1], [1] * 24, [3] * 8, [10, 0, 14]]


@pytest.mark.parametrize("per_realization", [True, False])
@pytest.mark.parametrize("split", SPLITS, ids=lambda s: "+".join(map(str, s)))
def test_same_seed_same_numbers_for_any_split(split, per_realization):
    run = _batch(per_realization=per_realization)
    ref = run.run()
    parts, start = [], 0
    for count in split:
        if count:
            parts.append(run.chunk(start, count).run())
        start += count
    assert start == run.realizations
    whole = ilc.BatchResult.concatenate(parts)
    assert_same_batch(whole, ref)
    assert whole.realizations == ref.realizations and whole.first_realization == 0


@pytest.mark.parametrize("chunk_size", [None, 1, 2, 5, 7, 23, 24, 100])
@pytest.mark.parametrize("workers", [1, 3, 8])
def test_same_seed_same_numbers_for_any_executor_split(chunk_size, workers):
    run = _batch()
    ref = run.run()
    with ThreadPoolExecutor(workers) as pool:
        res = run.run(executor=pool, chunk_size=chunk_size)
    assert_same_batch(res, ref)


def test_chunks_run_concurrently_in_any_order_agree():
    """The chunks of one batch run from 8 threads at once, submitted in reverse order."""
    run = _batch()
    ref = run.run()
    starts = list(range(0, run.realizations, 3))[::-1]
    with ThreadPoolExecutor(THREADS) as pool:
        parts = list(pool.map(lambda s: run.chunk(s, 3).run(), starts))
    assert_same_batch(ilc.BatchResult.concatenate(parts), ref)


def test_a_chunk_is_the_same_realizations_as_in_the_whole_batch():
    run = _batch()
    ref = run.run()
    for start, count in [(0, 1), (7, 5), (23, 1)]:
        part = run.chunk(start, count).run()
        assert same(part.max_abs_error, ref.max_abs_error[start:start + count])
        assert same(part.next_input, ref.next_input[start:start + count])
        assert part.first_realization == start


def test_per_realization_plants_split_the_same_way():
    """One plant per realization (parameters differ): chunks take their own plants."""
    plants = [ilc.SingleLink(Jl=0.5 + 0.01 * b) for b in range(12)]
    run = _batch(realizations=12, plants=plants)
    ref = run.run()
    with ThreadPoolExecutor(4) as pool:
        for chunk_size in (1, 5, 12):
            assert_same_batch(run.run(executor=pool, chunk_size=chunk_size), ref)
    parts = [run.chunk(s, c).run() for s, c in [(0, 4), (4, 1), (5, 7)]]
    assert_same_batch(ilc.BatchResult.concatenate(parts), ref)


def test_executor_split_from_several_threads_at_once():
    """Several threads each split the same batch over one shared executor."""
    run = _batch()
    ref = run.run()
    with ThreadPoolExecutor(4) as pool:
        results = in_threads(lambda i: run.run(executor=pool, chunk_size=1 + i % 6), threads=4, repeats=2)
    for res in results:
        assert_same_batch(res, ref)
