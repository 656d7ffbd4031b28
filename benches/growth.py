"""How the cost grows: with the horizon, the state dimension, the batch size, and the
memory of a metrics-only batch with the number of trials.

- horizon n = 10^2 .. 10^6: one run of two trials (metrics only) of the single link and
  of a linear plant (p = 4), ns per plant-step, with L = 0 and a moving input (see
  ``moving_input`` for why);
- state dimension p = 2 .. 64: a linear time-varying plant (random stable A_k, B_k, C_k
  with r = m = 2), ns per plant-step and per p^2 (a step is dominated by A_k x);
- batch size B = 16 .. 16,000: single-link batches, ns per plant-step;
- peak memory of a batch of B = 100,000 realizations for T = 10 .. 1,000 trials, with
  only the batch maximum per trial kept (``per_realization=False``) and, for contrast,
  every realization's metrics; each in a fresh process (peak resident set minus that
  after the imports and the set-up).

Each time is the median of ``--repeats`` repeats (time.perf_counter), a repeat calling
the run often enough to last 50 ms. Run:
``python benches/growth.py [--quick] [--json PATH]``; docs/performance.md holds the
table and the machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

import warnings

import numpy as np

import ilc

# L = 0 (see moving_input) fails condition (4) on purpose: no warning for it.
warnings.filterwarnings("ignore", category=ilc.theory.ConditionWarning)

GAIN = [[2.0, 2.0]]


def median_seconds(fn, repeats: int, min_repeat: float = 0.05) -> float:
    """Median over repeats of the time per call; a repeat calls ``fn`` often enough to
    last ``min_repeat`` seconds, so that short calls are not timer noise."""
    t0 = time.perf_counter()
    fn()  # warm up, and a first estimate
    calls = max(1, int(min_repeat / max(time.perf_counter() - t0, 1e-9)))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - t0) / calls)
    return statistics.median(times)


def moving_input(r: int, n: int) -> np.ndarray:
    """An input that keeps the plant moving. The cost of a step depends on the numbers:
    a plant left at rest decays through subnormal floats, ~10x slower on x86, and the
    paper's gain has a large learning transient at long horizons (docs/theory.md), whose
    states of 1e10 would time the slow path of sin. With L = 0 and this input every
    trial runs the same arithmetic (law (3) included) on moderate numbers."""
    return 0.3 * np.sin(0.01 * np.arange(n))[None, :].repeat(r, axis=0)


def horizon_rows(horizons, repeats: int) -> list[dict]:
    plant = ilc.SingleLink()
    rows = []
    trials = 2
    for n in horizons:
        ref, x0 = plant.reference(horizon=n)
        run = ilc.LearningRun(plant, ilc.LearningLaw([[0.0, 0.0]]), ref, x0, trials=trials, u0=moving_input(1, n),
                              keep_history=False)
        s = median_seconds(run.run, repeats)
        rows.append({"horizon": n, "trials": trials, "seconds": s, "ns_per_plant_step": s / (trials * n) * 1e9})
    return rows


def horizon_rows_linear(horizons, repeats: int) -> list[dict]:
    # A linear plant's step costs the same whatever the numbers (no sin).
    plant = ltv_plant(4, np.random.default_rng(1))
    rows = []
    trials = 2
    for n in horizons:
        reference = 0.1 * np.sin(np.linspace(0, 3, n + 1))[None, :].repeat(2, axis=0)
        run = ilc.LearningRun(plant, ilc.LearningLaw(np.zeros((2, 2))), reference, np.zeros(4), trials=trials,
                              u0=moving_input(2, n), keep_history=False)
        s = median_seconds(run.run, repeats)
        rows.append({"horizon": n, "trials": trials, "seconds": s, "ns_per_plant_step": s / (trials * n) * 1e9})
    return rows


def ltv_plant(p: int, rng: np.random.Generator) -> ilc.LinearTimeVarying:
    # A_k = 0.9 Q_k-ish: a random matrix scaled to spectral norm 0.9, so the state stays bounded.
    a = rng.standard_normal((p, p))
    a *= 0.9 / np.linalg.norm(a, 2)
    b = rng.standard_normal((p, 2))
    c = np.linalg.pinv(b)  # C B = I: condition (4) holds with L = 0.5 I
    return ilc.LinearTimeVarying(A=a, B=b, C=c)


def state_rows(dims, n: int, trials: int, repeats: int) -> list[dict]:
    rng = np.random.default_rng(0)
    rows = []
    for p in dims:
        plant = ltv_plant(p, rng)
        reference = 0.1 * np.sin(np.linspace(0, 3, n + 1))[None, :].repeat(2, axis=0)
        run = ilc.LearningRun(plant, ilc.LearningLaw(0.5 * np.eye(2)), reference, np.zeros(p), trials=trials,
                              keep_history=False)
        s = median_seconds(run.run, repeats)
        ns = s / (trials * n) * 1e9
        rows.append({"state_dim": p, "horizon": n, "trials": trials, "seconds": s, "ns_per_plant_step": ns,
                     "ns_per_p2": ns / p**2})
    return rows


def batch_rows(sizes, trials: int, repeats: int) -> list[dict]:
    plant = ilc.SingleLink()
    ref, x0 = plant.reference(horizon=60)
    rows = []
    for b in sizes:
        run = ilc.BatchRun(plant, ilc.LearningLaw(GAIN), ref, x0, realizations=b, trials=trials, per_realization=False)
        s = median_seconds(run.run, repeats)
        rows.append({"batch": b, "trials": trials, "seconds": s, "ns_per_plant_step": s / (b * trials * 60) * 1e9})
    return rows


# VmHWM, not ru_maxrss: a child's ru_maxrss starts from its parent's peak at the fork.
MEMORY_CHILD = """
import sys, ilc

def peak_kib():
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM:"))

b, t, per = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1"
plant = ilc.SingleLink(); ref, x0 = plant.reference(horizon=60)
run = ilc.BatchRun(plant, ilc.LearningLaw([[2.0, 2.0]]), ref, x0, realizations=b, trials=t, per_realization=per,
                   disturbance=ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3))
before = peak_kib()
res = run.run()
after = peak_kib()
print(before, after, res.batch_max_abs_error.shape[0])
"""


def memory_rows(runs, b: int) -> list[dict]:
    """Peak memory of batches of B realizations for (trials, per_realization) pairs. B
    is large so that the batch's own memory (u_T of every realization, B x n values)
    stands above the interpreter's."""
    rows = []
    for t, per in runs:
        out = subprocess.run([sys.executable, "-c", MEMORY_CHILD, str(b), str(t), "1" if per else "0"],
                             capture_output=True, text=True, check=True).stdout.split()
        before, after, got = (int(v) for v in out)
        assert got == t
        rows.append({"batch": b, "trials": t, "per_realization": per, "peak_rss_kib": after,
                     "growth_kib": after - before})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, for the test")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", help="write the figures to this file")
    a = ap.parse_args(argv)
    if a.quick:
        horizons, dims, sizes, repeats = [100, 1000], [2, 8], [16, 160], 3
        memory_b, memory_runs = 2000, [(10, False), (100, False), (10, True), (100, True)]
    else:
        horizons, dims, sizes, repeats = [100, 1000, 10_000, 100_000, 1_000_000], [2, 4, 8, 16, 32, 64], \
            [16, 160, 1600, 16_000], a.repeats
        memory_b, memory_runs = 100_000, [(10, False), (100, False), (1000, False), (10, True), (100, True)]
    result = {
        "horizon": horizon_rows(horizons, repeats),
        "horizon_linear": horizon_rows_linear(horizons, repeats),
        "state_dim": state_rows(dims, 200, 20, repeats),
        "batch": batch_rows(sizes, 50, repeats),
        "memory": memory_rows(memory_runs, memory_b),
        "machine": {"cpus": len(__import__("os").sched_getaffinity(0)), "date": time.strftime("%Y-%m-%d")},
    }
    print("single link, one run: cost per plant-step against the horizon")
    for r in result["horizon"]:
        print(f"  n = {r['horizon']:>9,}  T = {r['trials']:>6}  {r['ns_per_plant_step']:6.1f} ns")
    print("linear plant (p = 4, r = m = 2), one run: cost per plant-step against the horizon")
    for r in result["horizon_linear"]:
        print(f"  n = {r['horizon']:>9,}  T = {r['trials']:>6}  {r['ns_per_plant_step']:6.1f} ns")
    print("linear time-varying plant, one run (n = 200, T = 20): against the state dimension p")
    for r in result["state_dim"]:
        print(f"  p = {r['state_dim']:>3}  {r['ns_per_plant_step']:9.1f} ns  ({r['ns_per_p2']:.2f} ns per p^2)")
    print("single link, batch (T = 50, n = 60): against the batch size")
    for r in result["batch"]:
        print(f"  B = {r['batch']:>6,}  {r['ns_per_plant_step']:6.2f} ns")
    print(f"single-link batch (B = {memory_b:,}, n = 60): peak memory against the number of trials")
    for r in result["memory"]:
        mode = "per realization" if r["per_realization"] else "metrics only   "
        print(f"  {mode}  T = {r['trials']:>5,}  peak {r['peak_rss_kib']:>9,} KiB, {r['growth_kib']:>9,} KiB over the set-up")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
