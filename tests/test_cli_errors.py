"""Bad command lines and bad configuration files: the ``ilc`` command prints one line,
``ilc: error: ...`` saying what is wrong, on stderr, and exits with code 2; never a
traceback, never usage text. Run as a subprocess, the way a user runs it.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest


def ilc(*args, cwd, limit_memory=False):
    def cap():  # for the cases that would allocate: fail fast instead of swapping
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))

    return subprocess.run([sys.executable, "-m", "ilc", *args], capture_output=True, text=True, cwd=cwd, timeout=120,
                          env={**os.environ, "RUST_BACKTRACE": "0", "MPLBACKEND": "Agg"},
                          preexec_fn=cap if limit_memory else None)


def assert_one_error_line(proc, *needles):
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert len(lines) == 1, proc.stderr
    line = lines[0]
    assert line.startswith("ilc: error: "), line
    assert "Traceback" not in proc.stderr and "usage:" not in proc.stderr
    for needle in needles:
        assert needle in line, (needle, line)
    return line


# --------------------------------------------------------------------------- arguments

ARGUMENT_CASES = {
    "trials -1": (["reproduce", "--trials", "-1"], ["--trials", "-1"]),
    "trials 0": (["reproduce", "--trials", "0"], ["--trials", "0"]),
    "trials abc": (["reproduce", "--trials", "abc"], ["--trials", "'abc'"]),
    "trials 1.5": (["reproduce", "--trials", "1.5"], ["--trials"]),
    "trials empty": (["reproduce", "--trials", ""], ["--trials"]),
    "trials missing value": (["reproduce", "--trials"], ["--trials"]),
    "trials beyond 64 bits": (["reproduce", "--trials", "99999999999999999999999", "--no-plot"], ["trials"]),
    "batch 0": (["reproduce", "--batch", "0"], ["--batch", "0"]),
    "batch -3": (["reproduce", "--batch", "-3"], ["--batch", "-3"]),
    "batch x": (["reproduce", "--batch", "x"], ["--batch"]),
    "seed -1": (["reproduce", "--seed", "-1"], ["--seed", "-1"]),
    "seed 2**64": (["reproduce", "--seed", str(2**64)], ["--seed"]),
    "seed abc": (["reproduce", "--seed", "abc"], ["--seed"]),
    "unknown option": (["reproduce", "--trails", "3"], ["--trails"]),
    "unknown plant definition": (["reproduce", "--plant", "bogus"], ["--plant", "bogus"]),
    "unknown command": (["frobnicate"], ["frobnicate"]),
    # (no command prints the help: tests/test_cli_workflow.py)
    "run without a file": (["run"], ["config"]),
    "analyze without a file": (["analyze"], ["config"]),
    "analyze with a run option": (["analyze", "x.toml", "--no-plot"], ["--no-plot"]),
    "resume without log": (["run", "x.toml", "--resume"], ["--resume"]),
}


@pytest.mark.parametrize("args, needles", ARGUMENT_CASES.values(), ids=ARGUMENT_CASES.keys())
def test_bad_arguments(tmp_path, args, needles):
    proc = ilc(*args, cwd=tmp_path)
    assert_one_error_line(proc, *needles)
    assert proc.stdout == ""


# --------------------------------------------------------------------------- configuration files

CONFIG_CASES = {
    "unclosed array": ("[run]\ntrials = [1,\n", ["not valid TOML"]),
    "unclosed table header": ("[plant\nn = 1.0\n", ["not valid TOML"]),
    "duplicate table": ("[run]\ntrials = 2\n[run]\nalpha = 1.0\n", ["not valid TOML"]),
    "duplicate key": ("[run]\ntrials = 2\ntrials = 3\n", ["not valid TOML"]),
    "NUL byte": ("[run]\ntrials = 2\x00\n", ["not valid TOML"]),
    "nested too deeply": ("a = " + "[" * 3000 + "\n", ["not valid TOML"]),
    "unknown table": ("[runn]\ntrials = 2\n", ["unknown table", "runn"]),
    "unknown key": ("[run]\ntrails = 2\n", ["[run]", "trails"]),
    "unknown plant key": ("[plant]\nmodel = \"two_link_arm\"\nn = 10.0\n", ["[plant]", "n"]),
    "unknown model": ("[plant]\nmodel = \"bicycle\"\n", ["bicycle"]),
    "model not a string": ("[plant]\nmodel = [1]\n", ["model"]),
    "table given as a value": ('plant = "single_link"\n', ["[plant]", "table"]),
    "array of tables": ("[[run]]\ntrials = 2\n", ["[run]", "table"]),
    "trials a string": ("[run]\ntrials = \"many\"\n", ["[run]", "trials", "many"]),
    "trials negative": ("[run]\ntrials = -1\n", ["[run]", "trials", "-1"]),
    "trials beyond 64 bits": ("[run]\ntrials = 18446744073709551616\n", ["trials"]),
    "keep_history a number": ("[run]\nkeep_history = 1\n", ["keep_history"]),
    "alpha below 1": ("[run]\nalpha = 0.5\n", ["alpha"]),
    "horizon zero": ("[reference]\nhorizon = 0\n", ["[reference]", "horizon"]),
    "horizon a date": ("[reference]\nhorizon = 1979-05-27\n", ["horizon", "date"]),
    "final angle a string": ("[reference]\nfinal_angle_deg = \"x\"\n", ["final_angle_deg"]),
    "plant constant a string": ("[plant]\nn = \"ten\"\n", ["[plant]", "n"]),
    "plant constant negative": ("[plant]\ndt = -0.05\n", ["dt"]),
    "plant constant inf": ("[plant]\nJm = inf\n", ["Jm"]),
    "gain a string": ("[law]\nlearning_gain = \"2\"\n", ["learning_gain"]),
    "gain ragged": ("[law]\nlearning_gain = [[2.0], [2.0, 2.0]]\n", ["learning_gain"]),
    "gain of the wrong shape": ("[law]\nlearning_gain = [[2.0, 2.0, 2.0]]\n", ["learning_gain"]),
    "gain nan": ("[law]\nlearning_gain = [[nan, 2.0]]\n", ["learning_gain"]),
    "law without gain": ("[law]\n", ["[law]", "learning_gain"]),
    "seed negative": ("[disturbance]\nseed = -1\n", ["seed"]),
    "bound negative": ("[disturbance]\nb_w = -1e-3\n", ["b_w"]),
    "given w and a bound": ("[disturbance]\nb_w = 1e-3\nw = [[0.0, 0.0], [0.0, 0.0]]\n", ["w", "b_w"]),
    "given reference without x0": ("[reference]\nvalues = [[0.0, 0.1], [0.0, 0.0]]\n", ["x0"]),
    "given reference ragged": ("[reference]\nvalues = [[0.0], [0.0, 0.0]]\nx0 = [0.0, 0.0]\n", ["reference.values"]),
    "linear plant without matrices": ("[plant]\nmodel = \"linear_time_varying\"\n", ["[plant]"]),
    "arm without a reference": ("[plant]\nmodel = \"two_link_arm\"\n", ["reference.values"]),
    "lifted_power a string": ("[theory]\nlifted_power = \"x\"\n", ["[theory]", "lifted_power"]),
}


@pytest.fixture(params=["run", "analyze"])
def command(request):
    return request.param


@pytest.mark.parametrize("text, needles", CONFIG_CASES.values(), ids=CONFIG_CASES.keys())
def test_bad_configuration(tmp_path, command, text, needles):
    (tmp_path / "bad.toml").write_text(text, encoding="utf-8")
    extra = ["--no-plot"] if command == "run" else []
    proc = ilc(command, "bad.toml", *extra, "--quiet", cwd=tmp_path)
    assert_one_error_line(proc, *needles)


@pytest.mark.parametrize("make, needles", [
    (lambda d: "missing.toml", ["missing.toml", "No such file"]),
    (lambda d: ".", ["Is a directory"]),
    (lambda d: (d / "latin1.toml").write_bytes("# \xe9\n[run]\ntrials = 2\n".encode("latin-1")) and "latin1.toml",
     ["latin1.toml", "utf-8"]),
    (lambda d: (d / "utf16.toml").write_bytes("[run]\ntrials = 2\n".encode("utf-16")) and "utf16.toml", ["utf16.toml"]),
])
def test_unreadable_configuration(tmp_path, command, make, needles):
    proc = ilc(command, make(tmp_path), cwd=tmp_path)
    assert_one_error_line(proc, *needles)
    assert proc.stdout == ""


def test_a_region_of_the_wrong_size_fails_analyze_with_one_line(tmp_path):
    (tmp_path / "r.toml").write_text("[theory]\nregion_lower = [0.0]\nregion_upper = [1.0]\n", encoding="utf-8")
    proc = ilc("analyze", "r.toml", cwd=tmp_path)
    assert_one_error_line(proc, "region")


def test_unwritable_outputs_fail_with_one_line(tmp_path):
    proc = ilc("reproduce", "--trials", "2", "--no-plot", "--quiet", "--json", str(tmp_path / "no" / "x.json"), cwd=tmp_path)
    assert_one_error_line(proc, "x.json")
    proc = ilc("reproduce", "--trials", "2", "--quiet", "--plot", str(tmp_path / "no" / "x.png"), cwd=tmp_path)
    assert_one_error_line(proc, "x.png")


def test_good_command_lines_still_work(tmp_path):
    (tmp_path / "ok.toml").write_text("[reference]\nhorizon = 10\n[run]\ntrials = 3\n", encoding="utf-8")
    for args in (["reproduce", "--trials", "2", "--no-plot", "--quiet"], ["run", "ok.toml", "--no-plot", "--quiet"],
                 ["analyze", "ok.toml"], ["reproduce", "--trials", "2", "--batch", "2", "--no-plot", "--quiet"]):
        proc = ilc(*args, cwd=tmp_path)
        assert proc.returncode == 0 and proc.stderr == "", (args, proc.stderr)


def test_too_many_trials_is_one_line_not_an_abort(tmp_path):
    # The core asks for the memory first (it used to abort: memory allocation failed).
    proc = ilc("reproduce", "--trials", "100000000", "--no-plot", "--quiet", cwd=tmp_path, limit_memory=True)
    assert_one_error_line(proc, "trials")
