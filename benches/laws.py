"""What each learning law costs per trial, and how that grows with the horizon.

On the paper's single link (p = 2, r = 1, m = 2), one run of T = 4 trials (metrics only)
for n = 10^2 .. 10^5, each law timed as the median of ``--repeats`` repeats; reported as
microseconds per trial and nanoseconds per time step, and as a ratio to law (3) at the
same n (law (3) on the single link runs its fused kernel). The model-based laws
linearise their model (the plant) along every trial and solve a Riccati recursion: their
cost per step should stay flat in n (linear in n per trial).

The laws: law (3) with L = 0 and a moving input (the same arithmetic at every n, as in
growth.py: the paper's gain has a learning transient at long horizons that would time
the slow path of sin); PD with zero gains likewise; the filtered law with a second-order
Q; the inverse (gamma = 0.5), gradient (beta = 0.1), norm-optimal (R = 1e-3) and
Norrlöf (rho = lam = 1e-3) laws from u_0 = 0; the constrained law (R = 1e-3) from
u_0 = 0 with a torque bound of 4 and a rate bound of 1 per step (its QP by Clarabel).

A second table times the constrained law with every kind of constraint active (input,
rate and output bounds) on a linear plant equal to its model (p = 2, r = 1, m = 1), where
the QP's difficulty does not change with n: its cost per step should stay flat too. Run:
``python benches/laws.py [--quick] [--json PATH]``; docs/performance.md holds the tables.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
import warnings

import numpy as np

import ilc

warnings.filterwarnings("ignore", category=ilc.theory.ConditionWarning)

TRIALS = 4


def median_seconds(fn, repeats: int, min_repeat: float = 0.05) -> float:
    t0 = time.perf_counter()
    fn()
    calls = max(1, int(min_repeat / max(time.perf_counter() - t0, 1e-9)))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - t0) / calls)
    return statistics.median(times)


def laws() -> dict[str, tuple[ilc.Law, bool]]:
    """name -> (law, whether it runs from the moving input)."""
    return {
        "p (law 3)": (ilc.LearningLaw([[0.0, 0.0]]), True),
        "pd": (ilc.PDLaw([[0.0, 0.0]], [[0.0, 0.0]]), True),
        "filtered": (ilc.FilteredLaw(learning_gain=[[0.0, 0.0]], q_b=[0.0675, 0.135, 0.0675], q_a=[1.0, -1.143, 0.4128]), True),
        "inverse": (ilc.InverseModelLaw(gamma=0.5), False),
        "gradient": (ilc.GradientLaw(beta=0.1), False),
        "norm_optimal": (ilc.NormOptimalLaw(q_weight=1.0, r_weight=1e-3), False),
        "optimization": (ilc.OptimizationLaw(rho=1e-3, lam=1e-3), False),
        "constrained": (ilc.ConstrainedLaw(q_weight=1.0, r_weight=1e-3, u_min=-4.0, u_max=4.0, du_max=1.0), False),
    }


def rows(horizons, repeats: int) -> list[dict]:
    plant = ilc.SingleLink()
    out = []
    for n in horizons:
        ref, x0 = plant.reference(horizon=n)
        moving = 0.3 * np.sin(0.01 * np.arange(n))[None, :]
        base = None
        for name, (law, move) in laws().items():
            run = ilc.LearningRun(plant, law, ref, x0, trials=TRIALS, u0=moving if move else None, keep_history=False)
            s = median_seconds(run.run, repeats) / TRIALS
            base = s if base is None else base
            out.append({"law": name, "horizon": n, "us_per_trial": s * 1e6, "ns_per_step": s / n * 1e9, "vs_p": s / base})
    return out


def constrained_rows(horizons, repeats: int) -> list[dict]:
    """The constrained law with input, rate and output bounds all active, on a damped
    oscillator equal to its model; the reference is a sine of period 200 steps."""
    plant = ilc.LinearTimeVarying(A=[[1.0, 0.1], [-0.2, 0.95]], B=[[0.0], [0.1]], C=[[1.0, 0.5]])
    law = ilc.ConstrainedLaw(q_weight=1.0, r_weight=1e-2, u_min=-0.5, u_max=0.5, du_max=0.05, y_min=-0.7, y_max=0.7)
    out = []
    for n in horizons:
        ref = 0.8 * np.sin(2 * np.pi * np.arange(n + 1) / 200)[None, :]
        run = ilc.LearningRun(plant, law, ref, np.zeros(2), trials=TRIALS, keep_history=False)
        s = median_seconds(run.run, repeats) / TRIALS
        out.append({"law": "constrained (all bounds)", "horizon": n, "us_per_trial": s * 1e6, "ns_per_step": s / n * 1e9})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, for the test")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", help="write the figures to this file")
    a = ap.parse_args(argv)
    horizons, repeats = ([100, 1000], 3) if a.quick else ([100, 1000, 10_000, 100_000], a.repeats)
    result = {"rows": rows(horizons, repeats), "constrained": constrained_rows(horizons, repeats),
              "machine": {"cpu": platform.processor() or platform.machine(), "cpus": len(os.sched_getaffinity(0)),
                          "date": time.strftime("%Y-%m-%d")}}
    print(f"single link, {TRIALS} trials, median of {repeats}: cost per trial (and per step, and against law (3))")
    for r in result["rows"]:
        print(f"  {r['law']:>14}  n = {r['horizon']:>7,}  {r['us_per_trial']:12.1f} us/trial  {r['ns_per_step']:9.1f} ns/step"
              f"  {r['vs_p']:8.1f}x law (3)")
    print(f"linear oscillator, {TRIALS} trials, median of {repeats}: the constrained law with every bound active")
    for r in result["constrained"]:
        print(f"  n = {r['horizon']:>7,}  {r['us_per_trial']:12.1f} us/trial  {r['ns_per_step']:9.1f} ns/step")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
