"""The short call side by side: numba ``@njit`` (when installed) against ilc's ``run()``
of a run built once and against a ``LearningLaw`` and ``LearningRun`` built in the call
and run.

The work is ``benches/compare.py``'s: the paper's 50 trials of law (3) on the single
link (n = 60, B = 1, ``keep_history=False``), without the transient prediction
(``transient_warning=None``: what numba's loop does). The three are timed in turn
within each of ``--rounds`` rounds, so that a machine whose speed drifts (these are
shared) moves all three alike; each figure is the median over the rounds, in ns per
plant-step, and "construction" is (built and run - run()) x trials x n. Every
implementation's per-trial max |e| and final input are checked against the built-and-run
one first (within compare.py's 1e-9); the script exits with status 1 if any differs.

    python benches/short_call.py            # 9 rounds
    python benches/short_call.py --quick    # 3 short rounds (the test's)

``--build-only N`` builds the law and the run N times (one more before, outside the
count) and exits, for an instruction count of the construction alone, deterministic
where times are not (docs/performance.md):

    valgrind --tool=callgrind --callgrind-out-file=/dev/null python benches/short_call.py --build-only 2000
    (minus the same with --build-only 0, divided by 2000)
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import compare as C  # noqa: E402  (the benchmark's kernels and its check)

import ilc  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=9, help="rounds of the three, the median is reported (default 9)")
    p.add_argument("--calls", type=int, default=200, help="calls of each per round (default 200)")
    p.add_argument("--quick", action="store_true", help="3 rounds of 5 calls")
    p.add_argument("--build-only", type=int, default=None, metavar="N",
                   help="build the law and the run N times and exit (for an instruction count)")
    a = p.parse_args(argv)
    rounds, calls = (3, 5) if a.quick else (a.rounds, a.calls)
    if rounds < 1 or calls < 1:
        p.error("--rounds and --calls must be >= 1")
    if a.build_only is not None and a.build_only < 0:
        p.error("--build-only must be >= 0")
    plant = ilc.SingleLink()
    y_d, x0 = plant.reference(horizon=60)
    pb = C.Problem(plant, C.Link.of(plant), np.ascontiguousarray(y_d), np.asarray(x0, dtype=float))
    trials = 50
    if a.build_only is not None:
        for _ in range(a.build_only + 1):  # (the first outside the count: its imports and caches)
            run = C.unpredicted_run(pb, trials)
        print(f"built {a.build_only + 1} runs of horizon {run.horizon}")
        return 0
    kinds = {}
    if C.numba is not None:  # without numba (pip install numba), ilc's two alone
        C.numba_njit(pb, 2)  # compiles outside the timing
        kinds["numba @njit"] = lambda: C.numba_njit(pb, trials)
    kinds["ilc run() (built once)"] = C.ilc_single_built(pb, trials)
    kinds["ilc built and run"] = lambda: C.ilc_single_unpredicted(pb, trials)
    reference = kinds["ilc built and run"]()
    failed = [c for c in (C.compare(name, fn(), reference) for name, fn in kinds.items()) if not c["passed"]]
    for c in failed:
        print(f"{c['implementation']} differs: max |e| by {c['max_abs_error_deviation']:.3g}, "
              f"u_T by {c['next_input_deviation']:.3g}", file=sys.stderr)
    times: dict[str, list[float]] = {name: [] for name in kinds}
    for _ in range(rounds):
        for name, fn in kinds.items():
            t0 = time.perf_counter()
            for _ in range(calls):
                fn()
            times[name].append((time.perf_counter() - t0) / calls / (trials * pb.n) * 1e9)
    median = {name: statistics.median(v) for name, v in times.items()}
    machine = C.machine_info()
    load = machine["load_average"]
    print(f"{machine['cpu_model'] or 'unknown CPU'}, load {f'{load[0]:.2f}' if load else 'unknown'}; {rounds} rounds of {calls} calls; "
          "ns per plant-step (median)")
    numba = median.get("numba @njit")
    for name, value in median.items():
        print(f"  {name:24s} {value:8.2f}" + (f"  {value / numba:5.2f}x numba" if numba else ""))
    construction = (median["ilc built and run"] - median["ilc run() (built once)"]) * trials * pb.n / 1e3
    print(f"  construction (law and run, checked): {construction:.1f} us per call")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
