"""Time of theory.lifted_analysis against max_power J: linear in J (docs/theory.md, section 6),
and the cost of the transient prediction a LearningRun of law (3) makes when it is built.

A 6-state linear plant over 472 steps (the size issue 14 measured), L = 50: median of
`--repeat` runs per J, and the time per power, which stays flat when the cost is linear.
Then the paper's single link, 50 trials, `LearningRun(..., keep_history=False)` built and
run, with the default `transient_warning=10` and with `transient_warning=None`,
alternated (medians of the best of 5 x 20 calls, `--repeat` rounds each).

    python benches/lifted_transient.py [--repeat 3] [--powers 10 30 100 300 1000]
"""
import argparse
import statistics
import time

import numpy as np

import ilc


def plant_and_law():
    rng = np.random.default_rng(1)
    p = 6
    A = np.eye(p) + 0.01 * (0.3 * rng.standard_normal((p, p)) - 0.2 * np.eye(p))
    B = np.zeros((p, 1))
    B[-1, 0] = 0.01
    C = np.zeros((1, p))
    C[0, -1] = 1.0
    return ilc.LinearTimeVarying(A, B, C), ilc.LearningLaw([[50.0]])


def cpu():
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return "unknown"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--powers", type=int, nargs="+", default=[10, 30, 100, 300, 1000])
    ap.add_argument("--horizon", type=int, default=472)
    args = ap.parse_args(argv)
    plant, law = plant_and_law()
    n = args.horizon
    x, u = np.zeros((6, n + 1)), np.zeros((1, n))
    print(f"CPU: {cpu()}; 6 states, n = {n}; median of {args.repeat}")
    print("J      seconds   ms per power  peak ||M^j||  at j")
    for J in args.powers:
        times = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            rep = ilc.theory.lifted_analysis(plant, law, x, u, max_power=J)
            times.append(time.perf_counter() - t)
        med = statistics.median(times)
        print(f"{J:<6} {med:8.3f}  {1e3 * med / J:12.3f}  {rep.peak_norm:12.4g}  {rep.peak_power}")
    short_call(args.repeat)


def short_call(repeat):
    import timeit

    link = ilc.SingleLink()
    reference, x0 = link.reference()
    law = ilc.LearningLaw([[2.0, 2.0]])
    steps = 50 * (reference.shape[1] - 1)
    times = {10.0: [], None: []}
    for _ in range(repeat):
        for factor in times:
            call = lambda: ilc.LearningRun(link, law, reference, x0, trials=50, keep_history=False,  # noqa: E731
                                           transient_warning=factor).run()
            times[factor].append(min(timeit.repeat(call, number=20, repeat=5)) / 20)
    on, off = (statistics.median(times[f]) for f in (10.0, None))
    print(f"single link, 50 trials, built and run: {1e9 * on / steps:.1f} ns per plant-step with the transient "
          f"prediction, {1e9 * off / steps:.1f} without (transient_warning=None); ratio {on / off:.2f}")


if __name__ == "__main__":
    main()
