"""Time of theory.lifted_analysis against max_power J: linear in J (docs/theory.md, section 6).

A 6-state linear plant over 472 steps (the size issue 14 measured), L = 50: median of
`--repeat` runs per J, and the time per power, which stays flat when the cost is linear.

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


if __name__ == "__main__":
    main()
