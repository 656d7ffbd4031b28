#!/usr/bin/env python3
"""An adversarial run over ilc's public Python API and its command line (issue 16).

    python fuzz/adversarial.py --cases 100000 --seed 0 [--out report.json] [--cli-cases 300]
    python fuzz/adversarial.py --seed 0 --replay 1234        # one case, in this process, verbose

Case i of seed s is drawn from ``random.Random(f"{s}:{i}")`` alone, so every case is
reproducible from (seed, index) and a slice of the run draws the cases of the full run.
A case picks a family (plants, laws, runs, batches, rollouts, law updates, trial by
trial, theory, design, checks, norms, configuration dicts and TOML files, trial logs,
pickling, threads, the CLI's ``main`` in this process), draws its arguments near the
valid ones and far from them (shapes, dtypes, NaN/inf, 1e300, 1e-300, zero, negative
and huge-but-refused sizes, wrong types, Python callbacks that return wrong shapes,
None, complex numbers, generators, NaN at a later step, that raise, re-enter the
library or mutate their argument), calls the API and classifies what happened:

* ``ok``: a result, finite (theory/design/check results may report a norm as inf,
  as documented; NaN is never allowed);
* ``IlcError:<subclass>``: refused with an ``ilc.IlcError`` that has a message;
* ``user-passthrough``: the callback's own exception reached the caller unchanged;
* ``exit:<code>``: the CLI's ``main`` exited (argparse) with 0 or 2;
* DEFECTS (``DEFECT:...``): a ``PanicException`` or another ``BaseException``, a bare
  non-ilc exception, a user exception wrapped or replaced, a non-finite value in a
  returned result (or in a ``DivergenceError.result``), a result that differs after
  pickling, resuming or running in threads, a timeout, a crash of the process.

Cases run in a forked worker process (a segfault or an abort kills the worker, which
is counted as a crash of the case it was running and replaced) under a per-case
timeout (``signal.setitimer``; a hard timeout in the parent kills a worker stuck in
native code). The CLI cases run ``python -m ilc ...`` in subprocesses (random
arguments, damaged TOML files) beside the API cases, and must exit with 0, 1 or 2 and a
message, never a traceback, within their timeout.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import decimal
import fractions
import io
import json
import math
import os
import pickle
import random
import re
import resource
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

import ilc
from ilc import theory, design, checks
import ilc.cli

try:
    import control  # noqa: F401
except ImportError:  # pragma: no cover
    control = None
try:  # imported once here, so that no worker pays for the first import within a case's timeout
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401
    import scipy.optimize  # noqa: F401
    import scipy.signal  # noqa: F401
except ImportError:  # pragma: no cover
    pass

HERE = Path(__file__).resolve().parent
SOFT_TIMEOUT = 5.0   # seconds per API case (signal.setitimer in the worker)
HARD_TIMEOUT = 40.0   # seconds without progress before the parent kills the worker
CLI_TIMEOUT = 120.0
MEMORY_LIMIT = 4 << 30  # the worker's address space: a real huge allocation fails, not the machine

NAN, INF = float("nan"), float("inf")


# =========================================================================== cases


class CaseTimeout(BaseException):
    """Raised by the per-case timer (a BaseException, so that no ``except Exception`` keeps it)."""


class UserError(Exception):
    """A user callback's own exception: must reach the caller unchanged."""


class UserBaseError(BaseException):
    """A user callback's own BaseException: must reach the caller unchanged."""


def _user(exc: BaseException) -> BaseException:
    exc._adv_user = True  # type: ignore[attr-defined]
    return exc


def short(v, depth: int = 0) -> str:
    """A short, readable description of a drawn value (for the report)."""
    if isinstance(v, np.ndarray):
        flat = v.reshape(-1)[:4] if v.size else v.reshape(-1)
        try:
            vals = np.array2string(flat, threshold=4, precision=4)
        except Exception:  # noqa: BLE001
            vals = "?"
        layout = "" if v.flags.c_contiguous else (" F" if v.flags.f_contiguous else " strided")
        return f"array{v.shape}{layout} {v.dtype} {vals}"
    if isinstance(v, int) and not isinstance(v, bool) and v.bit_length() > 64:
        return f"<int {'-' if v < 0 else ''}2**{v.bit_length() - 1}+>"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)) and depth < 2:
        inner = ", ".join(short(x, depth + 1) for x in list(v)[:5])
        more = ", ..." if len(v) > 5 else ""
        return ("[%s%s]" if isinstance(v, list) else "(%s%s)") % (inner, more)
    if isinstance(v, dict) and depth < 2:
        items = list(v.items())[:6]
        return "{" + ", ".join(f"{short(k, depth + 1)}: {short(x, depth + 1)}" for k, x in items) + (", ..." if len(v) > 6 else "") + "}"
    if isinstance(v, str):
        return repr(v if len(v) <= 80 else v[:60] + f"...<{len(v)} chars>")
    if isinstance(v, (ilc.Plant, ilc.Law)):
        return type(v).__name__
    if callable(v) and not isinstance(v, type):
        return f"<{type(v).__name__}>"
    r = repr(v)
    return r if len(r) <= 80 else r[:77] + "..."


class Case:
    def __init__(self, seed: int, index: int):
        self.seed, self.index = seed, index
        self.rng = random.Random(f"{seed}:{index}")
        self.np = np.random.default_rng(self.rng.getrandbits(64))
        self.bad = self.rng.choice([0.0, 0.0, 0.0, 0.03, 0.1, 0.25])  # how often a value is damaged
        self.params: dict = {}
        self.tmp: list[str] = []
        self.inf_ok = False  # theory/design/checks may report a norm as inf

    def draw(self, name: str, value):
        key = name
        j = 2
        while key in self.params:
            key = f"{name}#{j}"
            j += 1
        self.params[key] = short(value)
        return value

    def choice(self, name: str, options):
        return self.draw(name, options[self.rng.randrange(len(options))])

    def coin(self, p: float) -> bool:
        return self.rng.random() < p

    def damaged(self) -> bool:
        return self.rng.random() < self.bad

    def tmpdir(self) -> str:
        base = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None
        d = tempfile.mkdtemp(prefix="ilc-adv-", dir=base)
        self.tmp.append(d)
        return d

    def cleanup(self) -> None:
        for d in self.tmp:
            shutil.rmtree(d, ignore_errors=True)


# --------------------------------------------------------------------------- values


SPECIAL = [NAN, INF, -INF, 1e300, -1e300, 1e-300, -1e-300, 5e-324, 0.0, -0.0, 1.7e308, 1e155, -1e155]


def junk(c: Case):
    makers = [
        lambda: None, lambda: "1.0", lambda: "abc", lambda: b"\x00", lambda: [], lambda: (), lambda: {}, lambda: {"a": 1},
        lambda: object(), lambda: 1j, lambda: complex(NAN, 1), lambda: True, lambda: False, lambda: 10**400,
        lambda: -(10**400), lambda: 2**64, lambda: fractions.Fraction(1, 3), lambda: decimal.Decimal("2.5"),
        lambda: decimal.Decimal("NaN"), lambda: np.float32(1.5), lambda: np.int8(-3), lambda: np.uint64(7),
        lambda: np.complex64(1), lambda: np.datetime64("2020-01-01"), lambda: [[1.0, 2.0], [3.0]], lambda: [None, 1.0],
        lambda: ["1", "2"], lambda: np.array(["x"]), lambda: np.array([None]), lambda: np.zeros((0, 0, 0)),
        lambda: range(3), lambda: iter([1.0, 2.0]), lambda: slice(1), lambda: Ellipsis, lambda: np.array(3.0),
        lambda: np.zeros(2, dtype=[("a", "f8")]), lambda: np.ma.masked_array([1.0, 2.0], mask=[0, 1]),
        lambda: (x for x in [1.0]), lambda: np.bool_(True), lambda: float("nan"), lambda: {1.0, 2.0},
        lambda: np.broadcast_to(np.float64(0.0), (3, 10**12)), lambda: memoryview(b"abcd"), lambda: bytearray(8),
        lambda: type, lambda: print, lambda: np.float64, lambda: Path("/"), lambda: -1, lambda: 0, lambda: 2**63,
    ]
    return makers[c.rng.randrange(len(makers))]()


def real(c: Case, name: str, lo: float, hi: float, default=None):
    """A real number, mostly in [lo, hi]."""
    if c.damaged():
        u = c.rng.random()
        v = c.rng.choice(SPECIAL) if u < 0.5 else junk(c) if u < 0.85 else c.rng.choice([-1.0, 0.0, -1e-9, 1e9, 2, -3])
    elif default is not None and c.coin(0.5):
        v = default
    else:
        v = round(c.rng.uniform(lo, hi), 6)
    return c.draw(name, v)


HUGE_COUNTS = [2**64, 2**64 + 1, 10**30, 10**400, -(2**64), 2**62, 2**64 - 1]


def count(c: Case, name: str, lo: int, hi: int, default=None, huge: bool = True):
    if c.damaged():
        u = c.rng.random()
        opts = [0, -1, -2, -(2**63), 1.5, 2.0, "2", None, True, False, np.int64(2), np.uint8(3), np.int8(-1), np.float64(2.0),
                fractions.Fraction(2, 1), decimal.Decimal(2), 1j, [2]]
        v = c.rng.choice(HUGE_COUNTS) if (u < 0.3 and huge) else c.rng.choice(opts)
    elif default is not None and c.coin(0.3):
        v = default
    else:
        v = c.rng.randint(lo, hi)
    return c.draw(name, v)


def _values(c: Case, shape, scale: float = 1.0) -> np.ndarray:
    return np.round(c.np.uniform(-1.0, 1.0, size=shape), 6) * scale


def arr(c: Case, name: str, shape: tuple, scale: float = 1.0, valid=None):
    """An array of ``shape`` (or ``valid``, an array to use when not damaged), or a damaged one."""
    a = _values(c, shape, scale) if valid is None else np.array(valid, dtype=float)
    if not c.damaged():
        if c.coin(0.1):  # valid but in another form
            form = c.rng.randrange(5)
            if form == 0:
                a = a.tolist()
            elif form == 1 and a.ndim >= 2:
                a = np.asfortranarray(a)
            elif form == 2:
                big = np.zeros(tuple(2 * s for s in a.shape))
                big[tuple(slice(None, None, 2) for _ in a.shape)] = a
                a = big[tuple(slice(None, None, 2) for _ in a.shape)]  # strided
            elif form == 3:
                a = a.astype(np.float32) if c.coin(0.5) else np.round(a).astype(np.int64)
            else:
                a = a.copy()
                a.flags.writeable = False
        return c.draw(name, a)
    how = c.rng.randrange(22)
    a = np.array(a, dtype=float)
    if how == 0 and a.size:
        a.reshape(-1)[c.rng.randrange(a.size)] = NAN
    elif how == 1 and a.size:
        a.reshape(-1)[c.rng.randrange(a.size)] = c.rng.choice([INF, -INF])
    elif how == 2:
        a = a * c.rng.choice([1e300, 1e200, 1e155, 1.7e308])
    elif how == 3:
        a = a * c.rng.choice([1e-300, 5e-324, 0.0])
    elif how == 4 and a.ndim:  # one more or one fewer along an axis
        ax = c.rng.randrange(a.ndim)
        sh = list(a.shape)
        sh[ax] = max(0, sh[ax] + c.rng.choice([-1, 1, 2]))
        a = _values(c, tuple(sh))
    elif how == 5:
        a = a.T.copy() if a.ndim >= 2 else a[None]
    elif how == 6:
        a = a[..., None] if c.coin(0.5) else a[None]
    elif how == 7:
        a = np.zeros(tuple(0 if c.coin(0.5) else s for s in a.shape) or (0,))
    elif how == 8:
        a = np.float64(c.rng.uniform(-1, 1)) if c.coin(0.5) else c.rng.uniform(-1, 1)
    elif how == 9:
        a = a.astype(c.rng.choice([np.complex128, np.float16, np.longdouble, np.uint8, np.bool_, object, "U4", "S3"]))
    elif how == 10:
        a = junk(c)
    elif how == 11:
        a = a.tolist()
        if isinstance(a, list) and a:
            a[-1] = [a[-1], 1.0] if c.coin(0.5) else "x"  # ragged / a string inside
    elif how == 12:
        a = np.broadcast_to(np.float64(0.5), (max(1, a.shape[0] if a.ndim else 1), 10**12))
    elif how == 13:
        a = np.broadcast_to(np.float64(0.5), a.shape)  # zero strides, valid shape
    elif how == 14:
        a = np.ma.masked_array(a, mask=np.zeros(a.shape, bool))
    elif how == 15:
        a = np.full(a.shape, c.rng.choice([1e308, -1e308, 1e-308, 4.9e-324]))
    elif how == 16 and a.ndim:
        a = np.lib.stride_tricks.as_strided(a, shape=a.shape, strides=(0,) * a.ndim)
    elif how == 17:
        a = a.astype(np.float32) * np.float32(3e38) if a.size else a
    elif how == 18:
        a = np.matrix(a) if a.ndim == 2 else a
    elif how == 19:
        a = np.array(a, dtype=object)
    elif how == 20:
        a = [a.tolist(), a.tolist()] if a.ndim else [a]
    else:
        a = a.astype(np.float64).view(np.int64) if a.size else a
    return c.draw(name, a)


# --------------------------------------------------------------------------- callbacks


CALLBACK_MODES = ["ok"] * 12 + [
    "none", "str", "complex", "complex0", "generator", "wrong_shape", "extra_axis", "transposed", "scalar", "nan", "inf",
    "huge", "tiny", "raise_user", "raise_zerodiv_user", "raise_base_user", "list", "int_array", "float32", "bool_array",
    "object_array", "masked", "matrix", "dict", "mutate_x", "return_x", "reenter", "fortran", "zerod", "empty",
    "list_of_str", "bytes", "fraction_list", "subclass", "raise_keyboard_user", "nan_later", "readonly",
]


class _Sub(np.ndarray):
    pass


class Callback:
    """A plant function (f, B or A, of a CallablePlant, VectorizedPlant or a python-control
    update/output function) that misbehaves in ``mode`` at step ``step``. A module-level
    class, so that plants of it can be pickled."""

    def __init__(self, which: str, kind: str, p: int, r: int, m: int, mode: str, step: int, dt: float = 0.1):
        self.which, self.kind, self.p, self.r, self.m, self.mode, self.step, self.dt = which, kind, p, r, m, mode, step, dt
        self.target = None  # the plant, for "reenter"
        # The plant declares dimensions other than p, r, m: this function, written for
        # p, r, m, may fail on the shapes the library gives it, and that exception is the
        # user's own (it must reach the caller unchanged), not the library's.
        self.misdeclared = False

    def good(self, x, k):
        p, r, m = self.p, self.r, self.m
        if self.which == "f":
            return 0.9 * np.asarray(x, float) + 0.01 * np.sin(np.asarray(x, float))
        if self.which == "B":
            base = 0.1 * np.ones((p, r)) + 0.05 * np.eye(p, r)
            if self.kind == "vectorized":
                X = np.asarray(x, float)
                return base[:, :, None] * (1.0 + 0.01 * np.cos(X[:, None, :]))
            return base * (1.0 + 0.01 * math.cos(float(np.asarray(x).reshape(-1)[0])))
        return np.ones((m, p)) / p + 0.1 * np.eye(m, p)  # A

    def __call__(self, *args):
        if self.kind == "control":
            t, x, u, params = args
            k = int(round(t / self.dt))
            if self.which == "f":  # the update function
                x = np.asarray(x, float)
                val = 0.9 * x + 0.01 * np.sin(x) + (0.1 * np.ones((self.p, self.r)) + 0.05 * np.eye(self.p, self.r)) @ np.asarray(u, float)
            else:  # the output function
                val = (np.ones((self.m, self.p)) / self.p + 0.1 * np.eye(self.m, self.p)) @ np.asarray(x, float)
            x_arg = x
        elif self.which == "A":
            (k,) = args
            val, x_arg = self.good(None, k), None
        else:
            x_arg, k = args
            try:
                val = self.good(x_arg, k)
            except Exception as exc:
                if self.misdeclared:
                    raise _user(exc)
                raise
        if self.mode == "ok":
            return val
        if self.mode == "nan_later":
            return val * NAN if k >= self.step + 1 else val
        if k != self.step:
            return val
        return self.bad(val, x_arg, k)

    def bad(self, val, x, k):
        mode = self.mode
        val = np.asarray(val, float)
        if mode == "none":
            return None
        if mode == "str":
            return "1.0"
        if mode == "complex":
            return val + 1e-3j
        if mode == "complex0":
            return val.astype(complex)
        if mode == "generator":
            return (v for v in val.reshape(-1))
        if mode == "wrong_shape":
            return np.append(val.reshape(-1), 0.0)
        if mode == "extra_axis":
            return np.stack([val, val], axis=-1)
        if mode == "transposed":
            return val.T
        if mode == "scalar":
            return 0.5
        if mode == "nan":
            return val * NAN
        if mode == "inf":
            return val - INF
        if mode == "huge":
            return val * 1e300 + 1e300
        if mode == "tiny":
            return val * 1e-320
        if mode == "raise_user":
            raise _user(UserError(f"user callback {self.which} failed at k = {k}"))
        if mode == "raise_zerodiv_user":
            try:
                1 / 0
            except ZeroDivisionError as exc:
                raise _user(exc)
        if mode == "raise_base_user":
            raise _user(UserBaseError("user BaseException"))
        if mode == "raise_keyboard_user":
            raise _user(KeyboardInterrupt())
        if mode == "list":
            return val.tolist()
        if mode == "int_array":
            return np.round(val).astype(np.int64)
        if mode == "float32":
            return val.astype(np.float32)
        if mode == "bool_array":
            return val > 0
        if mode == "object_array":
            return val.astype(object)
        if mode == "masked":
            return np.ma.masked_array(val, mask=np.ones(val.shape, bool))
        if mode == "matrix":
            return np.matrix(val) if val.ndim <= 2 else val
        if mode == "dict":
            return {"x": 1.0}
        if mode == "mutate_x":
            if isinstance(x, np.ndarray) and x.flags.writeable:
                x[...] = 1e308
            return val
        if mode == "return_x":
            return x if x is not None else val
        if mode == "reenter":
            target, self.target = self.target, None  # once: an endless recursion would be the callback's own
            if target is not None:
                p, r, _ = target.dims
                target.rollout(np.zeros(p), np.zeros((r, 2)))
            return val
        if mode == "fortran":
            return np.asfortranarray(val)
        if mode == "zerod":
            return np.array(1.0)
        if mode == "empty":
            return np.zeros((0,))
        if mode == "list_of_str":
            return [str(v) for v in val.reshape(-1)]
        if mode == "bytes":
            return val.tobytes()
        if mode == "fraction_list":
            return [fractions.Fraction(1, 3)] * val.size
        if mode == "subclass":
            return val.view(_Sub)
        if mode == "readonly":
            val = val.copy()
            val.flags.writeable = False
            return val
        return val


# --------------------------------------------------------------------------- plants


def dims(c: Case) -> tuple[int, int, int]:
    p = c.rng.randint(1, 3)
    r = c.rng.randint(1, p)
    m = c.rng.randint(1, 3)
    return p, r, m


LINK_FIELDS = {"n": (5, 20), "Jm": (0.005, 0.05), "Jl": (0.1, 1.0), "Bm": (0.0, 0.5), "Bl": (0.0, 3.0), "M": (0.5, 3.0),
               "g": (9.0, 10.0), "l": (0.1, 0.5), "dt": (0.01, 0.1)}
ARM_FIELDS = ["m1", "m2", "l1", "lc1", "lc2", "inertia1", "inertia2", "damping1", "damping2", "g", "dt"]


def _expr_leaf(c: Case, names: list[str]) -> str:
    if c.coin(0.55) and names:
        return c.rng.choice(names + ["k", "t", "dt", "pi", "e"])
    return c.rng.choice(["1", "0.5", "2", "0", "3.25", "1e-3", "1e308", "1e-308", "10", "0.0", "1e400", "7"])


def rand_expr(c: Case, names: list[str], depth: int) -> str:
    u = c.rng.random()
    if depth <= 0 or u < 0.3:
        return _expr_leaf(c, names)
    if u < 0.6:
        op = c.rng.choice(["+", "-", "*", "/", "**", "+", "*"])
        return f"({rand_expr(c, names, depth - 1)} {op} {rand_expr(c, names, depth - 1)})"
    if u < 0.8:
        fn = c.rng.choice(["sin", "cos", "tan", "exp", "log", "sqrt", "abs", "tanh"])
        return f"{fn}({rand_expr(c, names, depth - 1)})"
    if u < 0.9:
        fn = c.rng.choice(["atan2", "min", "max", "pow"])
        return f"{fn}({rand_expr(c, names, depth - 1)}, {rand_expr(c, names, depth - 1)})"
    return f"-{rand_expr(c, names, depth - 1)}"


def damage_expr(c: Case, s: str) -> str:
    how = c.rng.randrange(16)
    if how == 0 and s:
        i = c.rng.randrange(len(s) + 1)
        return s[:i] + c.rng.choice(list("()*+-/,.^&|!@#$ \t\n0123456789eE_xλ€\x00;[]{}=<>%~`'\"\\")) + s[i:]
    if how == 1 and s:
        i = c.rng.randrange(len(s))
        return s[:i] + s[i + 1:]
    if how == 2:
        return s[: c.rng.randrange(len(s) + 1)]
    if how == 3:
        d = c.rng.choice([50, 300, 2000, 20000, 200000])
        return "(" * d + s + ")" * d
    if how == 4:
        return "+".join([s] * c.rng.choice([100, 3000, 30000]))
    if how == 5:
        return c.rng.choice(["", " ", "\t", "()", "(", ")", ",", "1 2", "x x", "sin", "sin()", "sin(1, 2)", "atan2(1)",
                             "min()", "pow(1,2,3)", "1..2", "1e", "1e+", ".", "--1", "+-+-1", "**2", "2**", "x**-**2",
                             "_", "__import__('os')", "lambda: 1", "[1]", "{}", "1 if 1 else 2", "x[0]", "x.real", "not x",
                             "x and y", "x < 1", "0x10", "1_000", "1j", "inf", "nan", "NaN", "Infinity", "e**1000"])
    if how == 6:
        return "-" * c.rng.choice([100, 10000, 200000]) + "1"
    if how == 7:
        return "sin(" * c.rng.choice([100, 5000, 100000]) + "1" + ")" * c.rng.choice([0, 100, 5000, 100000])
    if how == 8:
        return "9" * c.rng.choice([20, 400, 5000])
    if how == 9:
        return s + "**" + rand_expr(c, ["x"], 1) + "**1e308"
    if how == 10:
        return "2**" * c.rng.choice([50, 3000, 100000]) + "2"
    if how == 11:
        return f"log({s} - {s})"  # log(0)
    if how == 12:
        return f"sqrt(-1 - abs({s}))"
    if how == 13:
        return f"1 / ({s} - {s})"
    if how == 14:
        return s.encode("utf-8", "ignore").decode("latin-1")
    return f"{s} / 0"


def expression_plant(c: Case):
    p, r, m = dims(c)
    pool = ["x", "v", "theta", "omega", "q1", "q2"]
    states = c.rng.sample(pool, p)
    inputs = [f"u{i}" for i in range(r)]
    params = {"a": 0.9, "b": 0.1}
    if c.damaged():
        how = c.rng.randrange(9)
        if how == 0:
            states[0] = c.rng.choice(["k", "t", "dt", "pi", "e", "sin", "", "1x", "θ", "x y", "u0", "a", "__class__"])
        elif how == 1 and p > 1:
            states[1] = states[0]
        elif how == 2:
            inputs[0] = c.rng.choice(["x", "k", "", "a", states[0], "sin", "pi"])
        elif how == 3:
            params[c.rng.choice(["k", "x", "e", "", "a b", states[0], "u0", "sqrt"])] = 1.0
        elif how == 4:
            params["a"] = c.rng.choice([NAN, INF, 1e308, "1", None, 1j, True, 10**400])
        elif how == 5:
            states = c.rng.choice([[], "x", None, [1, 2], ("x",) * 3])
        elif how == 6:
            params = c.rng.choice([None, [], {"a": [1.0]}, {1: 1.0}, "a=1"])
        elif how == 7:
            inputs = []
        else:
            states = states + ["z"]  # one more state than f has
    names = list(states) if isinstance(states, list) and all(isinstance(s, str) for s in states) else ["x"]
    pnames = list(params) if isinstance(params, dict) else []
    pnames = [n for n in pnames if isinstance(n, str)]
    f = []
    for i in range(p):
        s = names[i % len(names)] if names else "x"
        e = f"a*{s} + b*sin({s})" if c.coin(0.5) else rand_expr(c, names + pnames, c.rng.randint(0, 4))
        if c.damaged():
            e = damage_expr(c, e)
        f.append(e)
    B = [[("b" if i == j else "0.05") if c.coin(0.7) else rand_expr(c, names + pnames, 2) for j in range(r)] for i in range(p)]
    if c.damaged():
        i, j = c.rng.randrange(p), c.rng.randrange(r)
        B[i][j] = damage_expr(c, B[i][j])
    A = [["1" if i == j else "0.5" for j in range(p)] for i in range(m)]
    if c.damaged():
        A[0][0] = c.rng.choice([damage_expr(c, "1"), names[0] if names else "x", "k", "sin(t)", "1/k", "log(k)"])
    if c.damaged():
        how = c.rng.randrange(5)
        if how == 0:
            f = f[:-1]
        elif how == 1:
            B = [row[:-1] for row in B]
        elif how == 2:
            A = []
        elif how == 3:
            f = [1.0] * p
        else:
            B = "b"
    dt = real(c, "dt", 0.01, 0.2, default=0.1)
    c.draw("states", states)
    c.draw("inputs", inputs)
    c.draw("parameters", params)
    c.draw("f", f)
    c.draw("B", B)
    c.draw("A", A)
    plant = ilc.ExpressionPlant(states=states, inputs=inputs, f=f, B=B, A=A, parameters=params, dt=dt)
    return plant


def callable_plant(c: Case, kind: str):
    p, r, m = dims(c)
    n_guess = 6
    fns = {}
    bad_which = c.choice("bad_function", ["f", "B", "A"])
    for which in ("f", "B", "A"):
        mode = c.choice(f"{which}_mode", CALLBACK_MODES) if which == bad_which else "ok"
        step = c.rng.randint(0, n_guess)
        if which == bad_which:
            c.draw(f"{which}_step", step)
        fns[which] = Callback(which, kind, p, r, m, mode, step)
    sd, idim, od = p, r, m
    if c.damaged():
        which = c.rng.randrange(3)
        v = c.rng.choice([0, -1, p + 1, 2**64, 10**7, 1.5, None, "2", True])
        sd, idim, od = [(v, r, m), (p, v, m), (p, r, v)][which]
        c.draw("dims", (sd, idim, od))
        for fn in fns.values():
            fn.misdeclared = True
    f, B, A = fns["f"], fns["B"], fns["A"]
    if c.damaged():
        slot = c.rng.randrange(3)
        # (not functions of the wrong arity: the TypeError of calling them is the user's own, raised by Python)
        bad = c.rng.choice([None, 1.0, "f", 3, [], np.zeros(2)])
        c.draw("not_a_function", bad)
        f, B, A = [(bad, B, A), (f, bad, A), (f, B, bad)][slot]
    cls = ilc.VectorizedPlant if kind == "vectorized" else ilc.CallablePlant
    plant = cls(f, B, A, sd, idim, od)
    for fn in fns.values():
        fn.target = plant
    return plant


def control_plant(c: Case):
    if control is None:
        return ilc.SingleLink()
    p, r, m = dims(c)
    what = c.choice("control_kind", ["ss", "ss", "nlsys", "nlsys", "tf", "other"])
    dt = c.choice("control_dt", [0.1, 0.1, 0.1, 0.05, True, None, 0, -1.0, NAN, INF, 1e-300])
    if what == "ss":
        A = arr(c, "A", (p, p), 0.5)
        Bm = arr(c, "B", (p, r), 0.5)
        C = arr(c, "C", (m, p), 1.0)
        D = np.zeros((m, r)) if not c.damaged() else np.ones((m, r))
        try:
            sys_ = control.ss(A, Bm, C, D, dt=dt)
        except Exception:  # noqa: BLE001 - python-control refused it: draw a clean one
            sys_ = control.ss(np.eye(p) * 0.5, np.ones((p, r)) * 0.1, np.ones((m, p)), np.zeros((m, r)), dt=0.1)
        return ilc.from_control(sys_)
    if what == "nlsys":
        bad = c.choice("bad_function", ["update", "output"])
        mode = c.choice("mode", CALLBACK_MODES)
        step = c.draw("step", c.rng.randint(0, 6))
        d = 0.1 if not isinstance(dt, float) or not (dt > 0) or math.isinf(dt) else dt
        upd = Callback("f", "control", p, r, m, mode if bad == "update" else "ok", step, d)
        out = Callback("A", "control", p, r, m, mode if bad == "output" else "ok", step, d)
        try:
            sys_ = control.nlsys(upd, out, states=p, inputs=r, outputs=m, dt=dt)
        except Exception:  # noqa: BLE001
            sys_ = control.nlsys(upd, out, states=p, inputs=r, outputs=m, dt=0.1)
        plant = ilc.from_control(sys_, params=c.choice("params", [None, None, {}, {"a": 1.0}, "junk", [1]]))
        upd.target = out.target = plant
        return plant
    if what == "tf":
        return ilc.from_control(control.tf([1.0], [1.0, -0.5], dt=0.1))
    return ilc.from_control(junk(c))


def make_plant(c: Case, allow=None):
    kinds = ["single_link"] * 4 + ["ltv"] * 4 + ["arm"] * 2 + ["expression"] * 3 + ["callable"] * 3 + ["vectorized"] * 2 + \
            ["control"] * 2 + ["saturated"] * 2 + ["known_inputs"] + ["serial_parallel"] + ["junk"]
    if allow is not None:
        kinds = [k for k in kinds if k in allow] or kinds
    kind = c.choice("plant", kinds)
    if kind == "single_link":
        kw = {}
        for name, (lo, hi) in LINK_FIELDS.items():
            if c.coin(0.15) or c.damaged():
                kw[name] = real(c, name, lo, hi)
        return ilc.SingleLink(**kw)
    if kind == "arm":
        kw = {}
        for name in ARM_FIELDS:
            if c.coin(0.1) or c.damaged():
                kw[name] = real(c, name, 0.01, 1.0)
        return ilc.TwoLinkArm(**kw)
    if kind == "ltv":
        p, r, m = dims(c)
        scale = c.choice("ltv_scale", [1.0] * 8 + [1e3, 1e150, 1e-150, 1e200])
        steps = c.rng.randint(1, 7)
        seq = c.coin(0.3)
        A = arr(c, "A", (steps, p, p) if seq else (p, p), 0.6 * (scale if scale > 1 else 1.0))
        B = arr(c, "B", (steps, p, r) if seq and c.coin(0.5) else (p, r), 0.5 * (1.0 if scale > 1 else scale) + 0.1)
        C = arr(c, "C", (steps + 1, m, p) if seq and c.coin(0.5) else (m, p), 1.0)
        return ilc.LinearTimeVarying(A=A, B=B, C=C)
    if kind == "expression":
        return expression_plant(c)
    if kind in ("callable", "vectorized"):
        return callable_plant(c, kind)
    if kind == "control":
        return control_plant(c)
    if kind == "saturated":
        base = make_plant(c, allow=["single_link", "ltv", "arm", "expression", "callable"])
        r = base.dims[1]
        lo = c.choice("u_min", [-1.0, -10.0, None, -INF, 0.0, [-1.0] * r, NAN, [-1.0] * (r + 1), "a", 1e308, 5.0, -1e-300,
                                np.full(r, -2.0), [[-1.0]], INF])
        hi = c.choice("u_max", [1.0, 10.0, None, INF, 0.0, [1.0] * r, NAN, -5.0, -INF, 1e-300, [2.0] * max(1, r - 1), np.full(r, 3.0)])
        return ilc.Saturated(base, u_min=lo, u_max=hi)
    if kind == "known_inputs":
        base = make_plant(c, allow=["single_link", "ltv", "expression", "callable"])
        r = base.dims[1]
        n = c.rng.randint(2, 8)
        known = arr(c, "known", (r, n), 0.5)
        learned = c.choice("learned", [(0,), tuple(range(r)), (r,), (-1,), (), (0, 0), [0], "0", 0, (2**64,), (True,), (0.0,),
                                       None, range(r), (1,), iter([0])])
        return ilc.KnownInputs(base, known, learned)
    if kind == "serial_parallel":
        p, r, m = dims(c)
        lti = ilc.LinearTimeVarying(A=np.eye(p) * 0.5, B=np.ones((p, m)) * 0.2, C=np.ones((m, p)))
        n = c.rng.randint(1, 6)
        ref = arr(c, "reference", (m, n + 1))
        if c.coin(0.5):
            return ilc.parallel(c.choice("loop", [lti, lti, ilc.SingleLink(), "x", None]), ref)
        other = ilc.LinearTimeVarying(A=np.eye(p) * 0.3, B=np.ones((p, c.rng.randint(1, 2))) * 0.2, C=np.ones((m, p)))
        return ilc.serial(lti, c.choice("input_loop", [other, other, ilc.SingleLink(), None]), ref)
    return c.draw("plant_junk", junk(c))


# --------------------------------------------------------------------------- laws


def gain(c: Case, name: str, r: int, m: int, n: int, scale: float = 1.0):
    if c.coin(0.2):
        return arr(c, name, (n, r, m), scale)
    return arr(c, name, (r, m), scale)


def weight(c: Case, name: str, dim: int):
    u = c.rng.random()
    if u < 0.6:
        return real(c, name, 0.0, 2.0, default=1.0)
    if u < 0.85:
        w = _values(c, (dim, dim))
        return arr(c, name, (dim, dim), valid=w @ w.T + 0.1 * np.eye(dim))
    return c.draw(name, c.rng.choice([-1.0, 0.0, np.zeros((dim, dim)), -np.eye(dim), np.ones((dim, dim)), np.eye(dim + 1),
                                      np.array([[1.0, 2.0], [0.0, 1.0]]), 1e300, 1e-300, "1", None]))


def model_of(c: Case, plant):
    if not c.coin(0.15):
        return {}
    kw = {"model": c.choice("model", [plant, ilc.SingleLink(), ilc.TwoLinkArm(), "plant", None, object()])}
    if kw["model"] is None or c.coin(0.3):
        kw["model_x0"] = arr(c, "model_x0", (2,))
    return kw


LAW_KINDS = ["p"] * 4 + ["pd", "filtered", "inverse", "gradient", "norm_optimal", "optimization", "model_free", "constrained",
                        "constrained", "junk"]


def make_law(c: Case, plant, r: int, m: int, n: int, kinds=None):
    kind = c.choice("law", kinds or LAW_KINDS)
    rd = {}
    if c.coin(0.1):
        rd["relative_degree"] = count(c, "relative_degree", 1, 3)
    if kind == "p":
        scale = c.choice("gain_scale", [1.0] * 6 + [10.0, 1e3, 1e150, 1e-10])
        if isinstance(plant, ilc.SingleLink) and not c.damaged() and c.coin(0.5):
            return ilc.LearningLaw(c.draw("learning_gain", [[2.0, 2.0]]), **rd)
        return ilc.LearningLaw(gain(c, "learning_gain", r, m, n, scale), **rd)
    if kind == "pd":
        return ilc.PDLaw(gain(c, "gain_p", r, m, n), gain(c, "gain_d", r, m, n), **rd)
    if kind == "filtered":
        kw = {}
        if c.coin(0.8):
            kw["learning_gain"] = arr(c, "learning_gain", (r, m))
            if c.coin(0.3):
                kw["lead"] = count(c, "lead", 1, 3)
            if c.coin(0.3):
                kw["l_b"] = arr(c, "l_b", (2,), valid=[0.5, 0.5])
                kw["l_a"] = arr(c, "l_a", (1,), valid=[1.0])
        else:
            kw["inverse_gamma"] = real(c, "inverse_gamma", 0.1, 1.0)
            kw.update(model_of(c, plant))
        q = c.rng.randrange(3)
        if q == 0:
            kw["q_cutoff"] = real(c, "q_cutoff", 0.5, 8.0)
            kw["q_order"] = count(c, "q_order", 1, 4)
            if c.coin(0.3):
                kw["dt"] = real(c, "dt", 0.01, 0.1)
        elif q == 1:
            kw["q_b"] = arr(c, "q_b", (2,), valid=[0.3, 0.3])
            kw["q_a"] = arr(c, "q_a", (2,), valid=[1.0, -0.4])
        if c.coin(0.3):
            kw["edge"] = c.choice("edge", ["zero", "pad", "x", None, 1])
        if c.coin(0.2):
            kw["filter_deviation"] = c.choice("filter_deviation", [True, False, 1, None])
        if c.damaged():
            kw[c.rng.choice(["learning_gain", "inverse_gamma", "q_b", "l_a"])] = junk(c)
        return ilc.FilteredLaw(**kw)
    if kind == "inverse":
        return ilc.InverseModelLaw(gamma=real(c, "gamma", 0.1, 1.2, default=1.0), **model_of(c, plant))
    if kind == "gradient":
        kw = {"q_weight": weight(c, "q_weight", m)}
        if c.coin(0.5):
            kw["beta"] = real(c, "beta", 0.01, 2.0)
        return ilc.GradientLaw(**kw, **model_of(c, plant))
    if kind == "norm_optimal":
        return ilc.NormOptimalLaw(q_weight=weight(c, "q_weight", m), r_weight=weight(c, "r_weight", r), **model_of(c, plant))
    if kind == "optimization":
        return ilc.OptimizationLaw(rho=real(c, "rho", 0.0, 0.1, default=1e-3), lam=real(c, "lam", 0.0, 0.1), **model_of(c, plant))
    if kind == "model_free":
        return ilc.ModelFreeLaw(beta=real(c, "beta", 0.01, 1.0), alpha=real(c, "alpha", 0.1, 2.0))
    if kind == "constrained":
        kw = {}
        for name in ("q_weight", "r_weight", "s_weight"):
            if c.coin(0.4):
                kw[name] = weight(c, name, m if name == "q_weight" else r)
        if c.coin(0.3):
            kw["step"] = real(c, "step", 0.1, 1.0)
        bounds = {"u_min": (r, n), "u_max": (r, n), "du_max": (r, max(n - 1, 0)), "y_min": (m, n + 1), "y_max": (m, n + 1)}
        for name, shape in bounds.items():
            if c.coin(0.3):
                sign = -1.0 if name.endswith("min") else 1.0
                form = c.rng.randrange(4)
                if form == 0:
                    kw[name] = c.draw(name, sign * c.rng.choice([0.5, 2.0, 10.0, 0.0, 1e-9, INF, 1e300]))
                elif form == 1:
                    kw[name] = arr(c, name, (shape[0],), valid=np.full(shape[0], sign * 2.0))
                elif form == 2:
                    kw[name] = arr(c, name, shape, valid=np.full(shape, sign * 2.0))
                else:
                    kw[name] = c.draw(name, junk(c))
        if c.coin(0.2):
            kw["iterations"] = count(c, "iterations", 1, 3)
        kw.update(model_of(c, plant))
        return ilc.ConstrainedLaw(**kw)
    return c.draw("law_junk", junk(c))


def reference_for(c: Case, plant, n: int):
    p, r, m = pdims(plant)
    if isinstance(plant, ilc.SingleLink) and c.coin(0.5) and not c.damaged():
        ref, x0 = plant.reference(horizon=n)
        return c.draw("reference", ref), c.draw("x0", x0)
    return arr(c, "reference", (m, n + 1), c.choice("ref_scale", [1.0] * 6 + [0.0, 100.0, 1e150, 1e-300])), arr(c, "x0", (p,), 0.5)


def disturbance(c: Case, p: int, m: int, n: int, trials: int, batch: bool = False):
    if not c.coin(0.3):
        return None
    kw = {}
    for name in ("b_w", "b_v", "b_x0"):
        if c.coin(0.5):
            kw[name] = real(c, name, 0.0, 1e-2)
    if c.coin(0.5):
        kw["seed"] = count(c, "seed", 0, 2**64 - 1, huge=False)
    if not batch and c.coin(0.3):
        which = c.rng.choice(["w", "v", "x0_error"])
        shape = {"w": (p, n), "v": (m, n + 1), "x0_error": (p,)}[which]
        if c.coin(0.3):
            shape = (trials,) + shape
        kw[which] = arr(c, which, shape, 1e-3)
        kw.pop("b" + ("_x0" if which == "x0_error" else "_" + which), None)
    return ilc.Disturbance(**kw)


# =========================================================================== families


def pdims(plant) -> tuple[int, int, int]:
    """The plant's dimensions, or (2, 1, 2) for a junk "plant" (which goes to the API as it is)."""
    return plant.dims if isinstance(plant, ilc.Plant) else (2, 1, 2)


def _setup(c: Case, laws=None, plants=None, max_n: int = 5):
    plant = make_plant(c, allow=plants)
    p, r, m = pdims(plant)
    n = c.rng.randint(1, max_n)
    c.draw("n", n)
    law = make_law(c, plant, r, m, n, kinds=laws)
    ref, x0 = reference_for(c, plant, n)
    return plant, law, ref, x0, (p, r, m, n)


def _run_kwargs(c: Case, p, r, m, n, batch=False):
    kw = {}
    trials = 3
    if c.coin(0.7):
        trials = kw["trials"] = count(c, "trials", 1, 4)
    if c.coin(0.2):
        kw["u0"] = arr(c, "u0", (c.rng.randint(1, 3), r, n) if batch and c.coin(0.3) else (r, n), 0.5)
    t = trials if isinstance(trials, int) and 0 < trials < 100 else 3
    d = disturbance(c, p, m, n, t, batch)
    if d is not None:
        kw["disturbance"] = d
    if c.coin(0.2):
        kw["first_trial"] = count(c, "first_trial", 0, 5)
    if not batch:
        if c.coin(0.2):
            kw["keep_history"] = c.choice("keep_history", [True, False, False, 1, None, "yes"])
        if c.coin(0.2):
            kw["alpha"] = real(c, "alpha", 1.0, 3.0)
    else:
        if c.coin(0.2):
            kw["per_realization"] = c.choice("per_realization", [True, False, 0, None])
        if c.coin(0.2):
            kw["first_realization"] = count(c, "first_realization", 0, 5)
    return kw


def fam_run(c: Case):
    plant, law, ref, x0, (p, r, m, n) = _setup(c)
    run = ilc.LearningRun(plant, law, ref, x0, **_run_kwargs(c, p, r, m, n))
    return run.run()


_POOL = None


def _pool():
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(2)
    return _POOL


def fam_batch(c: Case):
    plant, law, ref, x0, (p, r, m, n) = _setup(c, plants=["single_link", "ltv", "arm", "expression", "vectorized", "saturated",
                                                          "known_inputs", "callable", "control"])
    kw = _run_kwargs(c, p, r, m, n, batch=True)
    if c.coin(0.6):
        kw["realizations"] = count(c, "realizations", 1, 4)
    if c.coin(0.15):
        k = c.rng.randint(1, 3)
        plant = c.draw("plants", [plant] * k if c.coin(0.7) else [plant, ilc.SingleLink()][:k])
    batch = ilc.BatchRun(plant, law, ref, x0, **kw)
    if c.coin(0.2):
        start, cnt = count(c, "chunk_start", 0, 2), count(c, "chunk_count", 1, 2)
        batch = batch.chunk(start, cnt)
    if c.coin(0.15):
        return batch.run(executor=c.choice("executor", [_pool(), _pool(), "pool", None]),
                         chunk_size=c.choice("chunk_size", [None, 1, 2, 0, -1, 2**64, 1.5, "2"]))
    res = batch.run()
    if c.coin(0.2):
        res.quantiles(c.choice("q", [0.5, [0.1, 0.9], 1.5, -0.1, NAN, "a", [], np.array([[0.5]]), None]))
    return res


def fam_rollout(c: Case):
    plant = make_plant(c)
    p, r, m = pdims(plant)
    n = c.rng.randint(1, 6)
    u = arr(c, "u", (r, n), c.choice("u_scale", [1.0] * 6 + [1e100, 1e300, 1e-300]))
    x0 = arr(c, "x0", (p,), 0.5)
    kw = {}
    if c.coin(0.2):
        kw["w"] = arr(c, "w", (p, n), 1e-2)
    if c.coin(0.2):
        kw["v"] = arr(c, "v", (m, n + 1), 1e-2)
    if not isinstance(plant, ilc.Plant):  # a junk "plant" has no methods: give it to a run instead
        return ilc.LearningRun(plant, ilc.LearningLaw([[1.0, 1.0]]), np.zeros((2, n + 1)), x0, trials=1).run()
    out = [plant.rollout(x0, u, **kw)]
    if c.coin(0.4):
        out.append(plant.input_matrix(count(c, "k", 0, n), arr(c, "x", (p,), 0.5)))
    if c.coin(0.4):
        out.append(plant.output_matrix(count(c, "k_out", 0, n)))
    if c.coin(0.2):
        out.append(plant.output_label(count(c, "label", 0, 4)))
        out.append(plant.input_label(count(c, "label_in", 0, 4)))
    if c.coin(0.1) and isinstance(plant, ilc.LinearTimeVarying):
        out.append(plant.max_horizon)
    if c.coin(0.1) and isinstance(plant, ilc.SingleLink):
        out.append(plant.inertia)
        out.append(plant.reference(horizon=count(c, "horizon", 1, 10), final_angle=real(c, "final_angle", 0.0, 3.0)))
    return out


def fam_law(c: Case):
    r, m = c.rng.randint(1, 3), c.rng.randint(1, 3)
    n = c.rng.randint(1, 6)
    what = c.choice("what", ["update", "update", "update", "gain_at", "checked_gain", "pd_gain", "q_filter", "filter_coefficients",
                             "parameters"])
    if what in ("update", "gain_at", "checked_gain"):
        law = ilc.LearningLaw(gain(c, "learning_gain", r, m, n, c.choice("scale", [1.0, 1.0, 1.0, 1e200, 1e-300])),
                              **({"relative_degree": count(c, "relative_degree", 1, 2)} if c.coin(0.1) else {}))
        if what == "update":
            u = arr(c, "u", (r, n), c.choice("u_scale", [1.0, 1.0, 1e300]))
            e = arr(c, "e", (m, n + 1), c.choice("e_scale", [1.0, 1.0, 1e300]))
            return law.update(u, e)
        if what == "gain_at":
            return law.gain_at(count(c, "k", 0, n))
        return law.checked_gain(count(c, "n_check", 1, n + 1))
    if what == "pd_gain":
        law = ilc.PDLaw(gain(c, "gain_p", r, m, n), gain(c, "gain_d", r, m, n))
        return law.condition_gain(count(c, "n_check", 1, n + 1, huge=False))
    if what == "q_filter":
        law = make_law(c, None, r, m, n, kinds=["filtered"])
        return law.q_filter(c.choice("plant_for_dt", [None, ilc.SingleLink(), ilc.TwoLinkArm(), "x"]))
    if what == "filter_coefficients":
        if control is not None and c.coin(0.6):
            num = arr(c, "num", (c.rng.randint(1, 3),), valid=[1.0, 0.5][: c.rng.randint(1, 2)])
            den = arr(c, "den", (c.rng.randint(1, 3),), valid=[1.0, -0.5, 0.1][: c.rng.randint(1, 3)])
            try:
                system = control.tf(num, den, c.choice("dt", [0.1, True, None, 0]))
            except Exception:  # noqa: BLE001 - python-control's own refusal is not under test
                system = control.tf([1.0], [1.0, -0.5], 0.1)
        else:
            class TF:
                pass
            system = TF()
            system.num = c.draw("num", junk(c) if c.coin(0.5) else [[[1.0, 0.5]]])
            system.den = c.draw("den", junk(c) if c.coin(0.5) else [[[1.0, -0.2]]])
            system.dt = c.choice("dt", [0.1, None, 0, True, "x"])
        return ilc.filter_coefficients(system)
    law = make_law(c, None, r, m, n)
    if not isinstance(law, ilc.Law):  # a junk "law" has no methods: give it to a learner instead
        return ilc.TrialByTrial(law, np.zeros((m, n + 1)))
    return law.parameters()


def fam_trial_by_trial(c: Case):
    r, m = c.rng.randint(1, 3), c.rng.randint(1, 3)
    n = c.rng.randint(1, 5)
    plant = None
    if c.coin(0.3):
        plant = ilc.LinearTimeVarying(A=np.eye(2) * 0.5, B=np.ones((2, r)) * 0.1, C=np.ones((m, 2)))
    law = make_law(c, plant, r, m, n)
    ref = arr(c, "reference", (m, n + 1))
    kw = {}
    if c.coin(0.4):
        kw["u0"] = arr(c, "u0", (r, n), 0.5)
    if c.coin(0.2):
        kw["x0"] = arr(c, "x0", (c.rng.randint(1, 3),), 0.5)
    if c.coin(0.2):
        kw["u_min"] = c.choice("u_min", [-1.0, None, [-1.0] * r, NAN, "a", 1.0, -INF])
    if c.coin(0.2):
        kw["u_max"] = c.choice("u_max", [1.0, None, [1.0] * r, -5.0, INF, [1.0] * (r + 1)])
    if c.coin(0.1):
        kw["log"] = c.choice("log", [c.tmpdir(), 3, object(), "\x00bad", "/proc/nonexistent/dir"])
    learner = ilc.TrialByTrial(law, ref, **kw)
    out = []
    for t in range(c.rng.randint(1, 4)):
        y = arr(c, f"y{t}", np.shape(ref), c.choice(f"y_scale{t}", [1.0] * 6 + [1e300, 1e-300, 1e150]))
        out.append(learner.record(y))
    out.append(learner.max_abs_error)
    out.append(learner.trial)
    if c.coin(0.2):
        out.append(learner.saturated)
    if c.coin(0.1):
        out.append(learner.logged_trials())
    return out


def fam_theory(c: Case):
    c.inf_ok = True
    plant, law, ref, x0, (p, r, m, n) = _setup(c, laws=["p"] * 9 + ["pd"], max_n=4)
    what = c.choice("what", ["analyze", "proof_constants", "invert_reference", "law_rest_point", "inverse_gain",
                             "condition_over_region", "lifted_analysis", "condition_rho", "bounds", "measured"])
    region = None
    if c.coin(0.2):
        region = c.draw("region", (arr(c, "lower", (p,), 1.0), arr(c, "upper", (p,), 1.0)) if c.coin(0.8) else junk(c))
    if what == "analyze":
        kw = {}
        if c.coin(0.3):
            kw["alpha"] = real(c, "alpha", 1.0, 5.0)
        if c.coin(0.3):
            kw["lifted_power"] = count(c, "lifted_power", 0, 10)
        d = disturbance(c, p, m, n, 1)
        return theory.analyze(plant, law, ref, x0, disturbance=d, region=region, **kw).lines()
    if what == "proof_constants":
        kw = {}
        if c.coin(0.3):
            kw["samples"] = count(c, "samples", 1, 20)
        if c.coin(0.2):
            kw["seed"] = count(c, "seed", 0, 100)
        return theory.proof_constants(plant, law, ref, x0, disturbance=disturbance(c, p, m, n, 1), region=region, **kw)
    if what == "invert_reference":
        inv = theory.invert_reference(plant, ref, x0)
        return [inv, inv.summary(), inv.reachable(), inv.unstable]
    if what == "law_rest_point":
        return theory.law_rest_point(plant, law, ref, x0)
    if what == "inverse_gain":
        return theory.inverse_gain(plant, arr(c, "states", (p, n + 1), 0.5), real(c, "gamma", 0.1, 1.5))
    if what == "condition_over_region":
        lo, hi = arr(c, "lower", (p,), 1.0), arr(c, "upper", (p,), 1.0)
        return theory.condition_over_region(plant, law, count(c, "horizon", 1, 5), np.minimum(lo, hi) if isinstance(lo, np.ndarray) and isinstance(hi, np.ndarray) and lo.shape == hi.shape and lo.dtype.kind == "f" and c.coin(0.7) else lo, hi,
                                            samples=count(c, "samples", 1, 20), seed=count(c, "seed", 0, 10))
    if what == "lifted_analysis":
        kw = {}
        if c.coin(0.3):
            kw["initial_input_error"] = arr(c, "initial_input_error", (r, n))
        return theory.lifted_analysis(plant, law, arr(c, "states", (p, n + 1), 0.5), arr(c, "inputs", (r, n), 0.5),
                                      max_power=count(c, "max_power", 1, 10), iterations=count(c, "iterations", 1, 10), **kw)
    if what == "condition_rho":
        return ilc.condition_rho(plant, law, arr(c, "states", (p, n + 1), 0.5))
    if what == "bounds":
        const, _, _ = theory.proof_constants(plant, law, ref, x0)
        return const.bounds(c.choice("alpha", [None, 1.0, 2.0, 10.0, 1e300, NAN, 0.5, "x", 1e-300]))
    # measured
    res = ilc.LearningRun(plant, law, ref, x0, trials=2).run()
    inv = theory.invert_reference(plant, ref, x0)
    return theory.measured_alpha_norms(res, inv, real(c, "alpha", 1.0, 3.0))


def _lti(c: Case):
    p, r, m = dims(c)
    m = r if c.coin(0.7) else m
    A = arr(c, "A", (p, p), 0.5)
    return ilc.LinearTimeVarying(A=A, B=arr(c, "B", (p, r), 0.5, valid=0.2 + 0.1 * np.eye(p, r)), C=arr(c, "C", (m, p), 1.0, valid=np.eye(m, p) + 0.3))


def fam_design(c: Case):
    c.inf_ok = True
    what = c.choice("what", ["p_gain"] + ["q_cutoff"] * 3 + ["gradient_step"] * 3 + ["norm_optimal_weights"] * 3)
    if what == "p_gain":
        plant = make_plant(c, allow=["single_link", "ltv", "expression"])
        p, r, m = pdims(plant)
        n = c.draw("n", c.rng.randint(1, 3))
        ref, x0 = reference_for(c, plant, n)
        kw = {"samples": count(c, "samples", 1, 8)}
        if c.coin(0.3):
            kw["max_transient"] = real(c, "max_transient", 1.0, 5.0)
        if c.coin(0.2):
            kw["derivative_share"] = real(c, "derivative_share", 0.0, 1.0)
        if c.coin(0.2):
            kw["lower"], kw["upper"] = arr(c, "lower", (p,), 1.0), arr(c, "upper", (p,), 1.0)
        d = design.p_gain(plant, ref, x0, **kw)
        return [d, d.lines()] + ([d.check(trials=count(c, "check_trials", 1, 3))] if c.coin(0.3) else [])
    plant = _lti(c) if c.coin(0.9) else make_plant(c)
    p, r, m = pdims(plant)
    n = c.draw("n", c.rng.randint(1, 5))
    ref, x0 = reference_for(c, plant, n)
    if what == "q_cutoff":
        kw = {}
        for name, lo, hi in (("margin", 0.0, 0.5), ("dt", 0.01, 0.1)):
            if c.coin(0.3):
                kw[name] = real(c, name, lo, hi)
        if c.coin(0.3):
            kw["q_order"] = count(c, "q_order", 1, 4)
        if c.coin(0.2):
            kw["lead"] = count(c, "lead", 1, 2)
        d = design.q_cutoff(plant, arr(c, "learning_gain", (r, m)), ref, x0, **kw)
        return [d, d.lines()] + ([d.check(trials=count(c, "check_trials", 1, 3))] if c.coin(0.2) else [])
    kw = {"trials": count(c, "trials", 1, 6)}
    if what == "gradient_step":
        if c.coin(0.5):
            kw["rate"] = real(c, "rate", 0.1, 0.99)
        d = design.gradient_step(plant, ref, x0, **kw)
    else:
        d = design.norm_optimal_weights(plant, ref, x0, real(c, "rate", 0.05, 0.99), **kw)
    return [d, d.lines()] + ([d.check()] if c.coin(0.3) else [])


def fam_checks(c: Case):
    c.inf_ok = True
    plant, law, ref, x0, (p, r, m, n) = _setup(c, plants=["single_link", "ltv", "arm", "expression", "saturated", "callable"], max_n=3)
    if c.coin(0.3):
        return checks.iteration_map(plant, law, ref, x0, u0=arr(c, "u0", (r, n)) if c.coin(0.3) else None)
    kw = {}
    if c.coin(0.2):
        kw["max_dim"] = count(c, "max_dim", 1, 20)
    if c.coin(0.2):
        kw["max_power"] = count(c, "max_power", 1, 10)
    chk = checks.check_law(plant, law, ref, x0, **kw)
    return [chk, chk.lines(), chk.as_dict()]


def fam_norms(c: Case):
    what = c.choice("what", ["alpha", "sup"])
    shape = c.choice("shape", [(5,), (2, 4), (1, 1), (3,), (0,), (2, 0)])
    sig = arr(c, "signal", shape, c.choice("scale", [1.0, 1.0, 1e300, 1e-300, 1e308]))
    if what == "sup":
        return ilc.sup_norm(sig)
    return ilc.alpha_norm(sig, real(c, "alpha", 1.0, 3.0))


# --------------------------------------------------------------------------- configuration


def _base_configs():
    return [
        {},
        {"plant": {"model": "single_link"}, "run": {"trials": 3}, "reference": {"horizon": 5}},
        {"plant": {"model": "linear_time_varying", "A": [[1.0, 0.1], [0.0, 0.9]], "B": [[0.0], [0.1]], "C": [[1.0, 1.0]]},
         "reference": {"values": [[0.0, 0.1, 0.3, 0.6, 1.0]], "x0": [0.0, 0.0]}, "law": {"learning_gain": [[5.0]]},
         "disturbance": {"b_w": 0.0, "b_v": 0.0, "b_x0": 0.0}, "run": {"trials": 4}},
        {"plant": {"model": "two_link_arm"}, "reference": {"values": [[0.0] * 4] * 4, "x0": [0.0] * 4},
         "law": {"learning_gain": [[0.0, 0.0, 10.0, 0.0], [0.0, 0.0, 0.0, 10.0]]}, "run": {"trials": 2},
         "theory": {"region_lower": [-1.0] * 4, "region_upper": [1.0] * 4, "lifted_power": 3}},
        {"plant": {"model": "expression", "states": ["x"], "inputs": ["u"], "f": ["0.9*x"], "B": [["0.1"]], "A": [["1"]], "dt": 0.1},
         "reference": {"values": [[0.0, 0.1, 0.2]], "x0": [0.0]}, "law": {"type": "norm_optimal", "r_weight": 0.01},
         "run": {"trials": 3, "keep_history": False}},
        {"plant": {"u_min": -5.0, "u_max": 5.0}, "law": {"type": "constrained", "u_min": -5.0, "u_max": 5.0},
         "reference": {"horizon": 4}, "run": {"trials": 2}},
        {"law": {"type": "filtered", "learning_gain": [[2.0, 2.0]], "q_cutoff": 2.0, "q_order": 2}, "reference": {"horizon": 6},
         "run": {"trials": 2}, "model": {"model": "single_link", "Jm": 0.02}},
        {"law": {"type": "pd", "gain_p": [[1.0, 1.0]], "gain_d": [[0.5, 0.5]]}, "reference": {"horizon": 5, "final_angle_deg": 45.0},
         "run": {"trials": 2, "alpha": 2.0}, "theory": {"alpha": 3.0, "lifted_power": 0}},
        {"law": {"type": "gradient"}, "reference": {"horizon": 4}, "run": {"trials": 2}, "disturbance": {"seed": 5}},
        {"law": {"type": "model_free", "beta": 0.5}, "plant": {"model": "linear_time_varying", "A": [[0.5]], "B": [[1.0]], "C": [[1.0]]},
         "reference": {"values": [[0.0, 1.0, 1.0]], "x0": [0.0]}, "run": {"trials": 2}},
    ]


CONFIG_JUNK = [None, "", "x", 0, -1, 1.5, NAN, INF, True, [], [1], [[1.0]], {}, {"a": 1}, 10**30, 2**64, "single_link",
               "linear_time_varying", "expression", "norm_optimal", "p", [[1.0, 2.0], [3.0]], [["a"]], 1e300, -1e300, "nan"]


def _paths(d, prefix=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))


def damage_config(c: Case, d: dict) -> dict:
    d = copy.deepcopy(d)
    for _ in range(c.rng.randint(1, 3)):
        paths = list(_paths(d))
        how = c.rng.randrange(7)
        if how == 0 and paths:  # delete
            path = c.rng.choice(paths)
            parent = d
            for k in path[:-1]:
                parent = parent[k]
            parent.pop(path[-1], None)
        elif how in (1, 2) and paths:  # replace a value
            path = c.rng.choice(paths)
            parent = d
            for k in path[:-1]:
                parent = parent[k]
            parent[path[-1]] = c.rng.choice(CONFIG_JUNK) if how == 1 else junk(c)
        elif how == 3:  # unknown key or table
            table = c.rng.choice([None] + [k for k in d if isinstance(d.get(k), dict)])
            (d if table is None else d[table])[c.rng.choice(["bogus", "Trials", "", 1, "model", "type", "values"])] = 1
        elif how == 4:  # a table of the wrong type
            d[c.rng.choice(["plant", "law", "run", "reference", "theory", "disturbance", "model"])] = c.rng.choice(CONFIG_JUNK)
        elif how == 5:  # a known key with another table's schema
            tbl = d.setdefault(c.rng.choice(["plant", "law", "run", "reference", "model"]), {})
            if isinstance(tbl, dict):
                tbl[c.rng.choice(["trials", "horizon", "learning_gain", "Jm", "q_weight", "A", "u_min", "lifted_power", "b_w",
                                  "model", "type", "x0", "values", "states", "region_lower", "iterations"])] = \
                    c.rng.choice(CONFIG_JUNK + [3, 0.5, [[2.0, 2.0]]])
        else:  # a count: small, zero, negative or huge
            tbl = d.setdefault(c.rng.choice(["run", "reference", "theory"]), {})
            if isinstance(tbl, dict):
                key = {"run": "trials", "reference": "horizon", "theory": "lifted_power"}
                k = [kk for kk, vv in key.items() if d.get(kk) is tbl][0]
                tbl[key[k]] = c.rng.choice([0, -1, 1, 2, 2**62, 2**64, 2**64 - 1, 10**400, 1.0, "3"])
    return d


def use_config(c: Case, config):
    out = [config]
    if c.coin(0.8):
        rc = config.run
        if rc.trials > 6:
            config = dataclasses.replace(config, run=dataclasses.replace(rc, trials=c.rng.randint(1, 4)))
        if config.reference.horizon > 100 and config.reference.values is None:
            return out
        out.append(config.reference_and_x0())
        run = config.learning_run()
        if run.horizon > 200:
            return out
        out.append(run.run())
    if c.coin(0.2):
        out.append(config.theory.region)
    return out


def fam_config(c: Case):
    base = c.choice("base", _base_configs())
    d = damage_config(c, base) if c.coin(0.85) else copy.deepcopy(base)
    c.draw("config", d)
    if c.coin(0.05):
        d = c.draw("config_junk", junk(c))
    return use_config(c, ilc.config_from_dict(d))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == INF else "-inf" if v == -INF else repr(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return json.dumps(str(v))


def to_toml(d: dict) -> str:
    lines = []
    for table, body in d.items():
        if isinstance(body, dict):
            lines.append(f"[{table}]")
            for k, v in body.items():
                lines.append(f"{json.dumps(str(k))} = {_toml_value(v)}")
        else:
            lines.insert(0, f"{json.dumps(str(table))} = {_toml_value(body)}")
    return "\n".join(lines) + "\n"


def damage_text(c: Case, text: str) -> bytes:
    data = bytearray(text.encode())
    for _ in range(c.rng.randint(1, 3)):
        how = c.rng.randrange(10)
        if how == 0 and data:
            i = c.rng.randrange(len(data))
            data[i] = c.rng.randrange(256)
        elif how == 1 and data:
            del data[c.rng.randrange(len(data)):]
        elif how == 2:
            i = c.rng.randrange(len(data) + 1)
            data[i:i] = c.rng.choice([b"[", b"]", b"=", b"\"", b"\n[plant]\n", b"\x00", b"\xff\xfe", b"\r", b"#", b"'''", b"\\",
                                      b"[[law]]\n", b"x = 1\n", b"trials = 99999999999999999999\n", b"\xe2\x80\xae"])
        elif how == 3:
            data = bytearray(b"a = " + b"[" * c.rng.choice([100, 2000, 50000]) + b"]" * c.rng.choice([0, 100, 50000]))
        elif how == 4:
            data = bytearray(text.encode("utf-16"))
        elif how == 5:
            data = bytearray(b"")
        elif how == 6:
            data += b"\n[run]\ntrials = 2\n"  # a duplicate table
        elif how == 7 and data:
            i = c.rng.randrange(len(data))
            data[i:i] = data[i:i + c.rng.randint(1, 40)]
        elif how == 8:
            data = bytearray(b"x = {" * c.rng.choice([50, 3000]) + b"}" * 3)
        else:
            data = bytearray(text.encode("latin-1", "replace")) + b"\n# \xe9\xe8\n"
    return bytes(data)


def fam_toml(c: Case):
    base = c.choice("base", _base_configs())
    d = damage_config(c, base) if c.coin(0.4) else base
    text = to_toml(d)
    data = damage_text(c, text) if c.coin(0.7) else text.encode()
    c.draw("toml", data[:200].decode("utf-8", "replace"))
    path = Path(c.tmpdir()) / "exp.toml"
    path.write_bytes(data)
    where = c.choice("path", ["file"] * 8 + ["dir", "missing", "nul", "bytes", "pathobj", "int", "none", "fifo"])
    arg = {"file": str(path), "dir": str(path.parent), "missing": str(path) + ".nope", "nul": str(path) + "\x00",
           "bytes": str(path).encode(), "pathobj": path, "int": 3, "none": None, "fifo": "/dev/null"}[where]
    return use_config(c, ilc.load_config(arg))


# --------------------------------------------------------------------------- logs


def _damage_log(c: Case, d: Path) -> str:
    how = c.choice("damage", ["none", "truncate_tail", "truncate_checkpoint", "flip_record", "flip_checkpoint", "delete_checkpoint",
                              "delete_records", "run_json_junk", "run_json_field", "append_junk", "records_dir", "empty_run_json",
                              "checkpoint_from_other", "swap"])
    rec, ck, meta = d / "trials.log", d / "checkpoint.bin", d / "run.json"
    try:
        if how == "truncate_tail" and rec.exists():
            data = rec.read_bytes()
            rec.write_bytes(data[: max(0, len(data) - c.rng.randint(1, 30))])
        elif how == "truncate_checkpoint" and ck.exists():
            ck.write_bytes(ck.read_bytes()[: c.rng.randint(0, 30)])
        elif how == "flip_record" and rec.exists() and rec.stat().st_size:
            data = bytearray(rec.read_bytes())
            data[c.rng.randrange(len(data))] ^= 1 << c.rng.randrange(8)
            rec.write_bytes(bytes(data))
        elif how == "flip_checkpoint" and ck.exists():
            data = bytearray(ck.read_bytes())
            data[c.rng.randrange(len(data))] ^= 1 << c.rng.randrange(8)
            ck.write_bytes(bytes(data))
        elif how == "delete_checkpoint" and ck.exists():
            ck.unlink()
        elif how == "delete_records" and rec.exists():
            rec.unlink()
        elif how == "run_json_junk":
            meta.write_bytes(c.rng.choice([b"", b"{", b"[]", b"null", b"1", b"\xff", b'{"format": 2}', b"NaN", b'"x"', b"{}" * 3]))
        elif how == "run_json_field" and meta.exists():
            m = json.loads(meta.read_text())
            key = c.rng.choice(list(m))
            m[key] = c.rng.choice([None, "x", 1.5, -1, [], {}, True, 2**70, [1, 2], {"a": None}])
            meta.write_text(json.dumps(m))
        elif how == "append_junk" and rec.exists():
            with open(rec, "ab") as f:
                f.write(c.rng.choice([b"ILCR", b"\x00" * 50, os.urandom(7), b"ILCR" + b"\xff" * 40]))
        elif how == "records_dir" and rec.exists():
            rec.unlink()
            rec.mkdir()
        elif how == "empty_run_json":
            meta.write_bytes(b"")
        elif how == "checkpoint_from_other" and ck.exists():
            import struct
            import zlib
            values = np.zeros(c.rng.randint(0, 5))
            body = struct.pack("<4sQQ", b"ILCC", c.rng.choice([0, 1, 5, 2**63]), values.size) + values.tobytes()
            ck.write_bytes(body + struct.pack("<I", zlib.crc32(body)))
        elif how == "swap" and rec.exists() and ck.exists():
            a, b = rec.read_bytes(), ck.read_bytes()
            rec.write_bytes(b)
            ck.write_bytes(a)
    except OSError:
        pass
    return how


def fam_log(c: Case):
    kind = c.choice("kind", ["run", "run", "batch", "tbt"])
    d = Path(c.tmpdir()) / "log"
    if kind == "tbt":
        law = ilc.LearningLaw([[2.0, 2.0]])
        ref, x0 = ilc.SingleLink().reference(horizon=4)
        first = ilc.TrialByTrial(law, ref, log=d)
        link = ilc.SingleLink()
        for _ in range(c.rng.randint(1, 3)):
            first.record(link.rollout(x0, first.input)[1])
        how = _damage_log(c, d)
        later = ilc.TrialByTrial(law if c.coin(0.8) else ilc.LearningLaw([[1.0, 1.0]]), ref, log=d)
        if how == "none" and later.trial != first.trial:
            raise Mismatch(f"TrialByTrial resumed at trial {later.trial}, {first.trial} were recorded")
        return [later.input, later.max_abs_error, later.logged_trials()]
    plant, law, ref, x0, (p, r, m, n) = _setup(c, plants=["single_link", "ltv", "expression"] + (["callable"] if kind == "run" else []),
                                               laws=["p", "p", "pd", "norm_optimal", "filtered"], max_n=4)
    T = c.rng.randint(2, 5)
    dist = ilc.Disturbance(b_w=1e-3, seed=1) if c.coin(0.5) else ilc.Disturbance()
    if kind == "run":
        mk = lambda t: ilc.LearningRun(plant, law, ref, x0, trials=t, disturbance=dist, keep_history=c.coin(0.5))  # noqa: E731
    else:
        B = c.rng.randint(1, 3)
        mk = lambda t: ilc.BatchRun(plant, law, ref, x0, realizations=B, trials=t, disturbance=dist)  # noqa: E731
    whole = mk(T)
    short_run = mk(c.rng.randint(1, T))
    short_run.run(log=d)
    how = _damage_log(c, d)
    log_arg = c.choice("log_arg", [d] * 8 + [str(d), 5, None, object(), str(d) + "\x00", "/proc/self/nope"])
    resumed = whole.run(log=log_arg, resume=c.choice("resume", [True] * 8 + [False, 1, "yes"]))
    if how in ("none", "truncate_tail", "append_junk") and log_arg is d:
        ref_res = whole.run()
        if not np.array_equal(ref_res.max_abs_error, resumed.max_abs_error, equal_nan=True):
            raise Mismatch(f"resumed run differs from the uninterrupted run after damage {how!r}")
    return resumed


# --------------------------------------------------------------------------- pickling, threads


class Mismatch(Exception):
    """A result that should equal another does not (pickling, resuming, threads)."""


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return all(_same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a)
                   if f.name not in ("plant", "law", "model"))
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (a != a and b != b)
    return True


def fam_pickle(c: Case):
    what = c.choice("what", ["plant", "law", "run", "result", "batch", "batch_result", "config", "error", "disturbance"])
    proto = c.choice("protocol", list(range(0, pickle.HIGHEST_PROTOCOL + 1)))
    plant, law, ref, x0, (p, r, m, n) = _setup(c, plants=["single_link", "ltv", "arm", "expression", "callable", "vectorized",
                                                          "saturated", "known_inputs", "control"], max_n=4)
    if what == "plant":
        obj = plant
    elif what == "law":
        obj = law
    elif what in ("run", "result"):
        obj = ilc.LearningRun(plant, law, ref, x0, trials=2)
        if what == "result":
            obj = obj.run()
    elif what in ("batch", "batch_result"):
        obj = ilc.BatchRun(plant, law, ref, x0, realizations=2, trials=2)
        if what == "batch_result":
            obj = obj.run()
    elif what == "config":
        obj = ilc.config_from_dict(c.choice("base", _base_configs()))
    elif what == "error":
        try:
            ilc.LearningRun(ilc.LinearTimeVarying(A=[[1e200]], B=[[1.0]], C=[[1.0]]), ilc.LearningLaw([[1.0]]), [[0.0, 1.0, 1.0]],
                            [1.0], trials=3).run()
            obj = ilc.DivergenceError("x", 1, 2, 3)
        except ilc.DivergenceError as exc:
            obj = exc
    else:
        obj = ilc.Disturbance(b_w=1e-3, seed=3)
    back = pickle.loads(pickle.dumps(obj, protocol=proto))
    if c.coin(0.3):
        back = copy.deepcopy(back)
    if what == "plant":
        a, b = obj.rollout(x0, np.zeros((r, n))), back.rollout(x0, np.zeros((r, n)))
        if not _same(a, b):
            raise Mismatch("the unpickled plant's rollout differs")
    elif what == "run":
        if not _same(obj.run(), back.run()):
            raise Mismatch("the unpickled run's result differs")
    elif what == "batch":
        if not _same(obj.run().max_abs_error, back.run().max_abs_error):
            raise Mismatch("the unpickled batch's result differs")
    elif what == "result":
        if not _same(obj, back):
            raise Mismatch("the unpickled result differs")
    elif what == "error":
        if (back.trial, back.step, back.completed) != (obj.trial, obj.step, obj.completed) or str(back) != str(obj):
            raise Mismatch(f"the unpickled DivergenceError differs: {(back.trial, back.step, back.completed)} vs "
                           f"{(obj.trial, obj.step, obj.completed)}")
    return back


def fam_threads(c: Case):
    what = c.choice("what", ["run", "batch", "rollout", "tbt_separate"])
    plant, law, ref, x0, (p, r, m, n) = _setup(c, plants=["single_link", "ltv", "expression", "callable", "arm", "saturated"]
                                               + (["vectorized"] if what == "batch" else []), max_n=4)
    k = c.rng.randint(2, 4)
    if what == "run":
        obj = ilc.LearningRun(plant, law, ref, x0, trials=3, disturbance=ilc.Disturbance(b_w=1e-3, seed=2))
        fn = obj.run
    elif what == "batch":
        obj = ilc.BatchRun(plant, law, ref, x0, realizations=3, trials=2, disturbance=ilc.Disturbance(b_v=1e-3, seed=2))
        fn = lambda: obj.run().max_abs_error  # noqa: E731
    elif what == "rollout":
        u = _values(c, (r, n), 0.5)
        fn = lambda: plant.rollout(x0, u)  # noqa: E731
    else:
        def fn():
            learner = ilc.TrialByTrial(law, ref, u0=np.zeros((r, n)) if not isinstance(law, (ilc.LearningLaw, ilc.PDLaw)) else None)
            y = np.asarray(ref) * 0.5
            return [learner.record(y), learner.record(y)]
    expected = fn()
    results, errors = [None] * k, [None] * k
    barrier = threading.Barrier(k)

    def work(j):
        try:
            barrier.wait(5)
            results[j] = fn()
        except BaseException as exc:  # noqa: B036 - collected and classified by the caller
            errors[j] = exc

    threads = [threading.Thread(target=work, args=(j,)) for j in range(k)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(SOFT_TIMEOUT)
    if any(t.is_alive() for t in threads):
        raise CaseTimeout("a thread did not finish")
    for e in errors:
        if e is not None:
            raise e
    for res in results:
        if not _same(expected, res):
            raise Mismatch(f"a result computed in one of {k} threads differs from the sequential one")
    return results


# --------------------------------------------------------------------------- misc, cli


def fam_misc(c: Case):
    what = c.choice("what", ["disturbance", "paper_experiment", "error_alpha_norm", "concatenate", "plot", "result_props", "plant_junk"])
    if what == "disturbance":
        kw = {}
        for name in ("b_w", "b_v", "b_x0"):
            if c.coin(0.5):
                kw[name] = real(c, name, 0.0, 1.0)
        for name in ("w", "v", "x0_error"):
            if c.coin(0.2):
                kw[name] = arr(c, name, (2, 3))
        if c.coin(0.3):
            kw["seed"] = count(c, "seed", 0, 10)
        return ilc.Disturbance(**kw)
    if what == "paper_experiment":
        cfg = ilc.paper_experiment(trials=count(c, "trials", 1, 3), disturbance=c.choice("disturbance", [True, False, 1, None, "no"]),
                                   seed=count(c, "seed", 0, 10), keep_history=c.choice("keep_history", [True, False, 0]))
        return use_config(c, cfg)
    link = ilc.SingleLink()
    ref, x0 = link.reference(horizon=4)
    res = ilc.LearningRun(link, ilc.LearningLaw([[2.0, 2.0]]), ref, x0, trials=3, keep_history=c.coin(0.8)).run()
    if what == "error_alpha_norm":
        return res.error_alpha_norm(real(c, "alpha", 1.0, 5.0))
    if what == "concatenate":
        b = ilc.BatchRun(link, ilc.LearningLaw([[2.0, 2.0]]), ref, x0, realizations=2, trials=3).run()
        parts = c.choice("parts", [[b, b], [b], [], [b, res], [b, None], "ab", [b, b.__class__.concatenate([b])]])
        return ilc.BatchResult.concatenate(parts)
    if what == "plot":
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig = res.plot(trials=c.choice("trials", [None, [0], [0, 2], [5], [-1], [], "0", [0.5], 2**64, [[0]], [True]]),
                       path=c.choice("path", [None, None, str(Path(c.tmpdir()) / "f.png"), "/proc/nope/f.png", 3, str(Path(c.tmpdir()))]))
        plt.close("all")
        return fig
    if what == "result_props":
        return [res.trials, res.horizon, res.next_input, res.error_norm, res.saturated]
    return ilc.LearningRun(make_plant(c), make_law(c, ilc.SingleLink(), 1, 2, 4), ref, x0, trials=2).run()


def fam_cli_inproc(c: Case):
    argv = cli_argv(c, inproc=True)
    c.draw("argv", argv)
    out, err = io.StringIO(), io.StringIO()
    old = os.getcwd()
    os.chdir(c.tmpdir())
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = ilc.cli.main(argv)
    except SystemExit as exc:
        code = exc.code
        if code not in (0, 2):
            raise
        if code == 2 and not err.getvalue().strip():
            raise Mismatch("exit code 2 without a message") from None
        return CliExit(code)
    finally:
        os.chdir(old)
    if code not in (0, 1, 2, 130):
        raise Mismatch(f"main returned {code!r}")
    if code == 2 and not err.getvalue().strip():
        raise Mismatch("exit code 2 without a message")
    return CliExit(code)


class CliExit:
    def __init__(self, code):
        self.code = code


def _cli_config(c: Case, d: str) -> str:
    base = c.choice("base", _base_configs())
    cfg = damage_config(c, base) if c.coin(0.5) else copy.deepcopy(base)
    for t, key, cap in (("run", "trials", 4), ("reference", "horizon", 30)):
        tbl = cfg.get(t)
        if isinstance(tbl, dict) and isinstance(tbl.get(key), int) and not isinstance(tbl.get(key), bool) and tbl[key] > cap and tbl[key] < 2**40:
            tbl[key] = cap
    if not isinstance(cfg.get("run"), dict) or "trials" not in cfg["run"]:
        if isinstance(cfg.get("run", {}), dict):
            cfg.setdefault("run", {})["trials"] = 2
    text = to_toml(cfg)
    data = damage_text(c, text) if c.coin(0.3) else text.encode()
    path = Path(d) / "exp.toml"
    path.write_bytes(data)
    return c.choice("config_path", [str(path)] * 10 + [d, str(path) + ".nope", "", "/dev/null", "-"])


def cli_argv(c: Case, inproc: bool) -> list[str]:
    d = c.tmpdir()
    cmd = c.choice("command", ["reproduce"] * 3 + ["run"] * 3 + ["analyze"] * 3 + ["design"] * 2 + ["compare", "bogus", "", "--help"])
    argv = [cmd] if cmd else []
    if cmd in ("run", "analyze", "design"):
        if c.coin(0.95):
            argv.append(_cli_config(c, d))
    opts = {
        "--trials": ["1", "2", "3", "0", "-1", "abc", "1e3", str(2**63), str(2**70), "", "2.5"],
        "--seed": ["0", "1", "-1", str(2**64), "x", str(2**64 - 1)],
        "--batch": ["1", "2", "3", "0", "-2", "x"],
        "--json": [str(Path(d) / "out.json"), d, "/proc/nope/out.json", "", str(Path(d) / "sub" / "o.json")],
        "--plot": [str(Path(d) / "p.png"), d, "/proc/nope/p.png"],
        "--no-plot": None, "--quiet": None, "--no-disturbance": None, "--resume": None,
        "--log": [str(Path(d) / "log"), d, "/proc/nope", ""],
        "--plant": ["builtin", "expression", "python", "vectorized", "x"],
        "--law": ["p", "pd", "filtered", "inverse", "gradient", "norm_optimal", "optimization", "constrained", "model_free", "x"],
        "--max-transient": ["2", "1", "0.5", "nan", "inf", "-1", "x", "1e308"],
        "--margin": ["0.05", "0", "1", "-0.1", "nan", "x"],
        "--rate": ["0.5", "0", "1", "2", "nan", "-inf", "x", "1e-300"],
        "--benchmark": ["paper", "two_mass", "x"],
        "--bogus": None,
    }
    names = list(opts)
    for _ in range(c.rng.randint(0, 4)):
        name = c.rng.choice(names)
        vals = opts[name]
        argv.append(name)
        if vals is not None:
            argv.append(c.rng.choice(vals))
    if cmd in ("reproduce", "run", "compare") and "--trials" not in argv and c.coin(0.9):
        argv += ["--trials", c.rng.choice(["1", "2"])] if cmd != "run" else []
    if cmd == "reproduce" and "--batch" in argv:
        # a batch of the python plant at n = 60 is slow: keep it small
        pass
    if "--plot" not in argv and c.coin(0.97 if inproc else 0.9):
        argv.append("--no-plot")
    return argv


# =========================================================================== the runner

FAMILIES = [
    ("run", 22, fam_run),
    ("batch", 9, fam_batch),
    ("rollout", 14, fam_rollout),
    ("law", 8, fam_law),
    ("trial_by_trial", 7, fam_trial_by_trial),
    ("theory", 7, fam_theory),
    ("design", 0.6, fam_design),
    ("checks", 1.2, fam_checks),
    ("norms", 4, fam_norms),
    ("config", 6, fam_config),
    ("toml", 3, fam_toml),
    ("log", 2, fam_log),
    ("pickle", 4, fam_pickle),
    ("threads", 2, fam_threads),
    ("misc", 2, fam_misc),
    ("cli_inproc", 1.0, fam_cli_inproc),
]
_TOTAL = sum(w for _, w, _ in FAMILIES)
_CUM = np.cumsum([w for _, w, _ in FAMILIES]) / _TOTAL


def family_of(seed: int, index: int) -> int:
    u = random.Random(f"family:{seed}:{index}").random()
    return int(np.searchsorted(_CUM, u, side="right"))


def _walk_nonfinite(v, inf_ok: bool, depth: int = 0, path: str = "result", seen=None):
    """The path of the first non-finite number in a returned value, or None."""
    if depth > 6:
        return None
    seen = set() if seen is None else seen
    if id(v) in seen:
        return None
    seen.add(id(v))
    if isinstance(v, (ilc.Plant, ilc.Law, CliExit)) or v is None:
        return None
    if isinstance(v, np.ndarray):
        if v.dtype.kind in "fc":
            bad = np.isnan(v) if inf_ok else ~np.isfinite(v)
            if bad.any():
                idx = tuple(int(i) for i in np.argwhere(bad)[0])
                return f"{path}[{idx}] = {v[idx]}"
        return None
    if isinstance(v, (float, np.floating, complex)):
        if (v != v) or (not inf_ok and not np.isfinite(v)):
            return f"{path} = {v}"
        return None
    if isinstance(v, dict):
        for k, x in v.items():
            p = _walk_nonfinite(x, inf_ok, depth + 1, f"{path}[{k!r}]", seen)
            if p:
                return p
        return None
    if isinstance(v, (list, tuple)):
        for j, x in enumerate(v):
            p = _walk_nonfinite(x, inf_ok, depth + 1, f"{path}[{j}]", seen)
            if p:
                return p
        return None
    if isinstance(v, ilc.ExperimentConfig):
        return None
    skip: tuple[str, ...] = ()
    if isinstance(v, ilc.LearningResult) and v.max_abs_error is not None:
        # A norm is inf, by the docs, only where the true value is beyond f64: allowed
        # where the largest |e| times sqrt(its sample count) can exceed it.
        skip = ("sup_norm_error", "alpha_norm_error", "error_norm")
        samples = v.reference.size if v.reference is not None else 1
        for k in skip:
            a = getattr(v, k)
            if a is None:
                continue
            for i in np.flatnonzero(~np.isfinite(a)):
                largest = float(np.max(v.max_abs_error[i])) if i < len(v.max_abs_error) else np.inf
                if np.isnan(a[i]) or not (np.isfinite(largest) and largest * np.sqrt(samples) > np.finfo(float).max):
                    return f"{path}.{k}[{i}] = {a[i]}"
    if hasattr(v, "__dict__") and type(v).__module__.startswith("ilc"):
        for k, x in vars(v).items():
            if k.startswith("_") or k in ("plant", "law", "model", "reference") + skip:
                continue
            p = _walk_nonfinite(x, inf_ok, depth + 1, f"{path}.{k}", seen)
            if p:
                return p
    return None


def _where(exc: BaseException) -> str:
    """The innermost frame of the traceback inside the ilc package (or the last one)."""
    tb = traceback.extract_tb(exc.__traceback__)
    inner = [f for f in tb if "/ilc/" in f.filename and "adversarial" not in f.filename]
    f = (inner or tb or [None])[-1]
    if f is None:
        return "?"
    return f"{Path(f.filename).name}:{f.name}:{f.lineno}"


def classify(exc: BaseException | None, result, c: Case) -> tuple[str, dict]:
    if exc is None:
        if isinstance(result, CliExit):
            return f"exit:{result.code}", {}
        bad = _walk_nonfinite(result, c.inf_ok)
        if bad:
            return "DEFECT:non-finite-result", {"where": bad}
        return "ok", {}
    detail = {"exception": f"{type(exc).__module__}.{type(exc).__qualname__}", "message": str(exc)[:400], "where": _where(exc)}
    if isinstance(exc, CaseTimeout):
        return "DEFECT:timeout", detail
    if getattr(exc, "_adv_user", False):
        return "user-passthrough", {}
    chain = exc.__cause__ or exc.__context__
    while chain is not None:
        if getattr(chain, "_adv_user", False):
            return "DEFECT:user-exception-replaced", detail
        chain = chain.__cause__ or chain.__context__
    if isinstance(exc, Mismatch):
        return "DEFECT:mismatch", detail
    if isinstance(exc, ilc.IlcError):
        if not str(exc).strip():
            return "DEFECT:ilc-error-without-message", detail
        if isinstance(exc, ilc.DivergenceError):
            partial = getattr(exc, "result", None)
            if partial is not None:
                bad = _walk_nonfinite(partial, False)
                if bad:
                    return "DEFECT:non-finite-in-DivergenceError.result", {**detail, "where": bad}
        return f"IlcError:{type(exc).__name__}", {}
    if type(exc).__name__ == "PanicException":
        return "DEFECT:panic", detail
    if not isinstance(exc, Exception):
        return f"DEFECT:BaseException:{type(exc).__name__}", detail
    return f"DEFECT:bare:{type(exc).__name__}", detail


def _on_alarm(signum, frame):
    raise CaseTimeout(f"case exceeded {SOFT_TIMEOUT} s")


def run_case(seed: int, index: int, verbose: bool = False) -> dict:
    fam = family_of(seed, index)
    name, _, fn = FAMILIES[fam]
    c = Case(seed, index)
    result, exc = None, None
    start = time.perf_counter()
    old = signal.signal(signal.SIGALRM, _on_alarm)
    signal.setitimer(signal.ITIMER_REAL, SOFT_TIMEOUT)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with np.errstate(all="ignore"):
                result = fn(c)
                signal.setitimer(signal.ITIMER_REAL, 0)
                outcome, detail = classify(None, result, c)
    except BaseException as e:  # noqa: B036 - classifying is the point
        signal.setitimer(signal.ITIMER_REAL, 0)
        exc = e
        outcome, detail = classify(e, None, c)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        c.cleanup()
    rec = {"i": index, "family": name, "outcome": outcome, "ms": round(1e3 * (time.perf_counter() - start), 2)}
    if outcome.startswith("DEFECT"):
        rec.update(detail)
        rec["params"] = c.params
    if verbose:
        print(json.dumps({"seed": seed, **rec, "params": c.params}, indent=1, default=str))
        if exc is not None:
            traceback.print_exception(exc)
    return rec


def signature(rec: dict) -> str:
    msg = rec.get("message", rec.get("where", ""))
    msg = re.sub(r"0x[0-9a-f]+", "X", msg)
    msg = re.sub(r"-?\d+(\.\d+)?(e[-+]?\d+)?", "N", msg)
    msg = re.sub(r"'[^']*'", "'S'", msg)[:90]
    where = rec.get("where", "") if rec["outcome"] != "DEFECT:non-finite-result" else ""
    where = re.sub(r":\d+$", "", where)
    return f"{rec['outcome']} | {rec.get('exception', '')} | {where} | {msg}"


def _worker(seed: int, start: int, end: int, wfd: int) -> None:
    try:
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    except (ValueError, OSError):
        pass
    os.environ["RUST_BACKTRACE"] = "0"
    for i in range(start, end):
        os.write(wfd, (json.dumps({"begin": i}) + "\n").encode())
        rec = run_case(seed, i)
        os.write(wfd, (json.dumps(rec, default=str) + "\n").encode())
    os.write(wfd, b'{"end": true}\n')


def run_range(seed: int, start: int, end: int, progress=None, stderr_path: str | None = None) -> list[dict]:
    """Cases start..end-1 in forked workers: a worker that crashes or hangs is replaced,
    its case counted as a crash or a timeout."""
    records: list[dict] = []
    i = start
    err_path = stderr_path or os.devnull
    while i < end:
        r, w = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # the worker
            code = 0
            try:
                os.close(r)
                fd = os.open(err_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
                os.dup2(fd, 2)
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, 1)
                _worker(seed, i, end, w)
            except BaseException:  # noqa: B036
                code = 3
            finally:
                os._exit(code)
        os.close(w)
        buf = b""
        current = None
        last = time.monotonic()
        finished = False
        killed = False
        while True:
            ready, _, _ = select.select([r], [], [], 1.0)
            if ready:
                data = os.read(r, 1 << 16)
                if not data:
                    break
                buf += data
                *lines, buf = buf.split(b"\n")
                for line in lines:
                    msg = json.loads(line)
                    if "begin" in msg:
                        current = msg["begin"]
                        last = time.monotonic()
                    elif "end" in msg:
                        finished = True
                    else:
                        records.append(msg)
                        i = msg["i"] + 1
                        current = None
                        if progress:
                            progress(msg)
            elif current is not None and time.monotonic() - last > HARD_TIMEOUT:
                os.kill(pid, signal.SIGKILL)
                killed = True
        os.close(r)
        _, status = os.waitpid(pid, 0)
        if finished:
            break
        if current is None:
            current = i
        fam = FAMILIES[family_of(seed, current)][0]
        if killed:
            rec = {"i": current, "family": fam, "outcome": "DEFECT:hang", "message": f"no progress for {HARD_TIMEOUT} s (killed)"}
        else:
            sig = os.WTERMSIG(status) if os.WIFSIGNALED(status) else None
            rec = {"i": current, "family": fam, "outcome": "DEFECT:crash",
                   "message": f"worker died: {'signal ' + signal.Signals(sig).name if sig else 'exit ' + str(os.WEXITSTATUS(status))}"}
            rec["stderr_tail"] = _tail(err_path)
        try:  # the params of the case, drawn again here (without running it)
            c = Case(seed, current)
            rec["params"] = "replay: python fuzz/adversarial.py --seed %d --replay %d" % (seed, current)
        except Exception:  # noqa: BLE001
            pass
        records.append(rec)
        if progress:
            progress(rec)
        i = current + 1
    return records


def _tail(path: str, size: int = 1500) -> str:
    if path == os.devnull:
        return ""
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            n = f.tell()
            f.seek(max(0, n - size))
            return f.read().decode("utf-8", "replace")
    except OSError:
        return ""


# --------------------------------------------------------------------------- CLI subprocess cases


def run_cli_case(seed: int, index: int) -> dict:
    c = Case(seed + 7_777_777, index)
    argv = cli_argv(c, inproc=False)
    env = {**os.environ, "RUST_BACKTRACE": "0", "MPLBACKEND": "Agg", "PYTHONWARNINGS": "ignore"}
    start = time.perf_counter()
    rec = {"i": index, "family": "cli", "argv": argv}
    try:
        proc = subprocess.run([sys.executable, "-m", "ilc", *argv], capture_output=True, text=True, timeout=CLI_TIMEOUT,
                              cwd=c.tmp[0] if c.tmp else None, env=env)
        err = proc.stderr
        if "Traceback (most recent call last)" in err or "panicked" in err or "PanicException" in err:
            rec.update(outcome="DEFECT:traceback", code=proc.returncode, stderr_tail=err[-1500:])
        elif proc.returncode not in (0, 1, 2):
            rec.update(outcome=f"DEFECT:exit-{proc.returncode}", stderr_tail=err[-1500:])
        elif proc.returncode != 0 and not err.strip():
            rec.update(outcome="DEFECT:exit-without-message", code=proc.returncode)
        else:
            rec["outcome"] = f"exit:{proc.returncode}"
    except subprocess.TimeoutExpired:
        rec["outcome"] = "DEFECT:timeout"
    finally:
        c.cleanup()
    rec["ms"] = round(1e3 * (time.perf_counter() - start), 1)
    if not rec["outcome"].startswith("DEFECT"):
        rec.pop("argv")
    return rec


# --------------------------------------------------------------------------- main


def summarize(records: list[dict]) -> dict:
    counts: dict[str, dict[str, int]] = {}
    for rec in records:
        counts.setdefault(rec["family"], {}).setdefault(rec["outcome"], 0)
        counts[rec["family"]][rec["outcome"]] += 1
    return counts


def print_table(counts: dict, out=sys.stdout) -> None:
    def group(o):
        return "ok" if o == "ok" else "IlcError" if o.startswith("IlcError") else "exit" if o.startswith("exit") else \
            "user" if o == "user-passthrough" else "DEFECT"
    cols = ["ok", "IlcError", "user", "exit", "DEFECT"]
    print(f"{'family':<16}" + "".join(f"{c:>10}" for c in cols) + f"{'total':>10}", file=out)
    tot = {c: 0 for c in cols}
    for fam in sorted(counts):
        row = {c: 0 for c in cols}
        for o, n in counts[fam].items():
            row[group(o)] += n
        for c_ in cols:
            tot[c_] += row[c_]
        print(f"{fam:<16}" + "".join(f"{row[c_]:>10}" for c_ in cols) + f"{sum(row.values()):>10}", file=out)
    print(f"{'TOTAL':<16}" + "".join(f"{tot[c_]:>10}" for c_ in cols) + f"{sum(tot.values()):>10}", file=out)
    print("\noutcomes in detail:", file=out)
    for fam in sorted(counts):
        print(f"  {fam}: " + ", ".join(f"{o} {n}" for o, n in sorted(counts[fam].items(), key=lambda t: -t[1])), file=out)


def defect_classes(records: list[dict], seed: int) -> list[dict]:
    classes: dict[str, dict] = {}
    for rec in records:
        if not rec["outcome"].startswith("DEFECT"):
            continue
        sig = rec.get("signature") or signature(rec)
        cl = classes.setdefault(sig, {"signature": sig, "count": 0, "families": {}, "examples": []})
        cl["count"] += 1
        cl["families"][rec["family"]] = cl["families"].get(rec["family"], 0) + 1
        if len(cl["examples"]) < 5:
            cl["examples"].append({"seed": seed, "index": rec["i"], "replay": f"python fuzz/adversarial.py --seed {seed} --replay {rec['i']}"
                                   if rec["family"] != "cli" else None,
                                   **{k: v for k, v in rec.items() if k not in ("i", "ms")}})
    return sorted(classes.values(), key=lambda d: -d["count"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=100_000)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cli-cases", type=int, default=300)
    ap.add_argument("--out", default=None)
    ap.add_argument("--replay", type=int, default=None, help="run case INDEX in this process and print it")
    ap.add_argument("--replay-cli", type=int, default=None)
    args = ap.parse_args(argv)
    if args.replay is not None:
        rec = run_case(args.seed, args.replay, verbose=True)
        return 1 if rec["outcome"].startswith("DEFECT") else 0
    if args.replay_cli is not None:
        print(json.dumps(run_cli_case(args.seed, args.replay_cli), indent=1))
        return 0
    t0, cpu0 = time.time(), os.times()
    cli_records: list[dict] = []

    def cli_phase():
        for j in range(args.cli_cases):
            cli_records.append(run_cli_case(args.seed, j))

    cli_thread = threading.Thread(target=cli_phase, daemon=True)
    cli_thread.start()
    done = [0]
    stderr_path = os.path.join(tempfile.gettempdir(), f"ilc-adversarial-{os.getpid()}.stderr")

    def progress(rec):
        done[0] += 1
        if done[0] % 10000 == 0:
            print(f"  {done[0]} cases, {time.time() - t0:.0f} s", file=sys.stderr, flush=True)

    records = run_range(args.seed, args.start, args.start + args.cases, progress, stderr_path)
    api_wall = time.time() - t0
    cli_thread.join()
    wall = time.time() - t0
    cpu1 = os.times()
    counts = summarize(records + cli_records)
    print_table(counts)
    classes = defect_classes(records + cli_records, args.seed)
    ndef = sum(cl["count"] for cl in classes)
    slow = sorted(records, key=lambda r: -r.get("ms", 0))[:10]
    seconds: dict[str, float] = {}
    for rec in records + cli_records:
        seconds[rec["family"]] = seconds.get(rec["family"], 0.0) + rec.get("ms", 0.0) / 1e3
    print("\nseconds per family: " + ", ".join(f"{k} {v:.1f}" for k, v in sorted(seconds.items(), key=lambda t: -t[1])))
    print(f"\n{len(records)} API cases + {len(cli_records)} CLI cases in {wall:.1f} s (API cases: {api_wall:.1f} s); "
          f"CPU (children included) user {cpu1.children_user - cpu0.children_user + cpu1.user - cpu0.user:.1f} s, "
          f"sys {cpu1.children_system - cpu0.children_system + cpu1.system - cpu0.system:.1f} s")
    print(f"{ndef} defects in {len(classes)} classes")
    for cl in classes:
        ex = cl["examples"][0]
        print(f"  [{cl['count']}] {cl['signature']}\n      e.g. {ex.get('replay') or ex.get('argv')}")
    report = {"seed": args.seed, "start": args.start, "cases": len(records), "cli_cases": len(cli_records), "wall_seconds": round(wall, 1),
              "api_wall_seconds": round(api_wall, 1), "counts": counts,
              "seconds_per_family": {k: round(v, 1) for k, v in seconds.items()}, "defects": ndef, "defect_classes": classes,
              "slowest": [{k: r.get(k) for k in ("i", "family", "outcome", "ms")} for r in slow]}
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1, default=str))
        print(f"report: {args.out}")
    try:
        os.unlink(stderr_path)
    except OSError:
        pass
    return 1 if ndef else 0


if __name__ == "__main__":
    sys.exit(main())
