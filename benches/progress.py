"""What a progress bar costs: run() against run(progress=True), interleaved, median of
several runs, for a single run without and with its history and for a batch; the bar
goes to /dev/null. Each pair is checked to give the same numbers.

    python benches/progress.py [--reps 11] [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

import ilc


def cases(quick: bool) -> dict[str, object]:
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    law = ilc.LearningLaw([[2.0, 2.0]])
    noisy = ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=1)
    scale = 100 if quick else 1
    return {
        f"single, T = {200_000 // scale}, metrics only": ilc.LearningRun(link, law, reference, x0, trials=200_000 // scale,
                                                                         disturbance=noisy, keep_history=False),
        f"single, T = {20_000 // scale}, with history": ilc.LearningRun(link, law, reference, x0, trials=20_000 // scale,
                                                                        disturbance=noisy),
        f"batch, B = {2000 // scale}, T = 300": ilc.BatchRun(link, law, reference, x0, realizations=2000 // scale, trials=300,
                                                              disturbance=noisy, per_realization=False),
    }


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=11)
    parser.add_argument("--quick", action="store_true", help="small runs (for the tests)")
    args = parser.parse_args(argv)
    out = {}
    real = sys.stderr
    with open(os.devnull, "w") as devnull:
        for name, run in cases(args.quick).items():
            times: dict[bool, list[float]] = {False: [], True: []}
            results = {}
            for _ in range(args.reps):
                for progress in (False, True):
                    sys.stderr = devnull
                    try:
                        start = time.perf_counter()
                        results[progress] = run.run(progress=progress)
                        times[progress].append(time.perf_counter() - start)
                    finally:
                        sys.stderr = real
            a, b = results[False], results[True]
            fields = ("max_abs_error", "next_input") + (("u", "x", "y", "e") if getattr(a, "u", None) is not None else ())
            assert all(np.array_equal(getattr(a, f), getattr(b, f)) for f in fields), name
            plain, shown = statistics.median(times[False]), statistics.median(times[True])
            out[name] = {"plain_s": plain, "progress_s": shown, "ratio": shown / plain}
            print(f"{name}: plain {plain * 1e3:.1f} ms, progress {shown * 1e3:.1f} ms (median of {args.reps}), "
                  f"ratio {shown / plain:.3f}")
    return out


if __name__ == "__main__":
    main()
