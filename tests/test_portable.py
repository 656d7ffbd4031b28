"""The portable switch (ILC_PORTABLE=1, docs/performance.md): it forces the paths of
machines without AVX2 and without native code (the interpreter, lane code compiled for
the baseline target), and those give the default paths' numbers bit for bit."""

import hashlib
import os
import pathlib
import platform
import subprocess
import sys

import pytest

# Batches of expression plants (the fused AVX2 trials by default; with a function call,
# the per-step lane programs, native code by default), of the built-in single link (its
# lane kernel, compiled for AVX2 by default) and single runs, with and without noise;
# prints a digest of every number's bits.
SCRIPT = r"""
import hashlib
import numpy as np
import ilc

digest = hashlib.sha256()
def add(*arrays):
    for a in arrays:
        digest.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())

link = ilc.SingleLink()
reference, x0 = link.reference(horizon=60)
law = ilc.LearningLaw([[2.0, 2.0]])
def expression(f2):
    return ilc.ExpressionPlant(["x1", "x2"], ["u"], ["x1 + dt*x2", f2], [["0"], ["dt*3"]], [["1/5", "0"], ["0", "1/5"]],
                               {"g": 3.0}, 0.05)
plants = [expression("x2 + dt*(-0.2*x2 - g*sin(x1/5) + 0.1*cos(x2))"),
          expression("x2 + dt*(-0.2*x2 - g*sin(x1/5) + 0.1*tanh(x1))"), link]
for plant in plants:
    for noise in [ilc.Disturbance(), ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=3)]:
        batch = ilc.BatchRun(plant, law, reference, x0, realizations=37, trials=20, disturbance=noise).run()
        add(batch.next_input, batch.max_abs_error)
        single = ilc.LearningRun(plant, law, reference, x0, trials=20, keep_history=False, disturbance=noise).run()
        add(single.next_input, single.max_abs_error)
print(digest.hexdigest())
"""


def digest(portable):
    env = {k: v for k, v in os.environ.items() if k != "ILC_PORTABLE"}
    if portable:
        env["ILC_PORTABLE"] = "1"
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def fast_paths_here():
    """What the default run has that the portable one has not (empty: nothing)."""
    machine = platform.machine().lower()
    paths = []
    if machine in ("x86_64", "amd64", "aarch64", "arm64"):
        paths.append("native code")
    cpuinfo = pathlib.Path("/proc/cpuinfo")
    if machine in ("x86_64", "amd64") and cpuinfo.exists() and " avx2" in cpuinfo.read_text():
        paths.append("AVX2")
    return paths


def test_the_portable_paths_give_the_default_paths_bits():
    if not fast_paths_here():
        pytest.skip("no AVX2 and no native code on this machine: both runs would take the portable paths")
    default, portable = digest(False), digest(True)
    assert len(default) == 64
    assert portable == default, f"ILC_PORTABLE=1 changed the numbers (default paths here: {fast_paths_here()})"
