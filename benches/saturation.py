"""The cost of input limits: law (3) on the single link with and without ilc.Saturated,
a single run and a batch, nanoseconds per (plant-)step, medians of several runs in the
same process (a saturated plant runs the general engine, not the fused or lane kernels).

    python benches/saturation.py [--quick]
"""

import argparse
import time

import numpy as np

import ilc


def median_ns(run, steps: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return float(np.median(times)) / steps * 1e9


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, for the test")
    args = ap.parse_args(argv)
    link = ilc.SingleLink()
    yd, x0 = link.reference(60)
    law = ilc.LearningLaw([[2.0, 2.0]])
    trials, batch, repeats = (5, 50, 3) if args.quick else (50, 2000, 7)
    rows = []
    for name, plant in (("single link", link), ("saturated, |u| <= 1.5", ilc.Saturated(link, u_min=-1.5, u_max=1.5))):
        single = ilc.LearningRun(plant, law, yd, x0, trials=trials, keep_history=False)
        many = ilc.BatchRun(plant, law, yd, x0, realizations=batch, trials=trials)
        rows.append((name, median_ns(single.run, trials * 60, 3 * repeats), median_ns(many.run, batch * trials * 60, repeats)))
    print(f"law (3), single link, n = 60, {trials} trials; batch of {batch}; ns per (plant-)step, median of {repeats}+")
    for name, single, many in rows:
        print(f"  {name:24} single run {single:8.2f}   batch {many:8.2f}")
    print(f"  saturated / unsaturated: single run {rows[1][1] / rows[0][1]:.2f}x, batch {rows[1][2] / rows[0][2]:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
