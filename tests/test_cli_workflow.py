"""A control engineer's workflow on the command line (issue 14): the version and the
help, summary tables of long runs, the progress bar, the learned input and the last
trial in the JSON, extending a logged run, the disturbance of a configuration of one's
own plant, units that agree in every column, and the plain-language summary."""

import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import ilc
from ilc import cli

ROOT = Path(__file__).resolve().parents[1]


def ilc_cmd(*args, env=None):
    return subprocess.run([sys.executable, "-m", "ilc", *args], capture_output=True, text=True, timeout=300, env=env)


def table_rows(stdout):
    """The trial numbers and values of the per-trial table (rows that start with a number
    and have only numbers)."""
    rows = []
    for line in stdout.splitlines():
        parts = line.split()
        if parts and parts[0].isdigit():
            try:
                rows.append((int(parts[0]), [float(v) for v in parts[1:]]))
            except ValueError:
                continue
    return rows


def one_error_line(proc, *needles):
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and all(n in lines[0] for n in needles), proc.stderr
    return lines[0]


# ------------------------------------------------------------------ 1. version, help


def test_version_and_bare_ilc_print_the_version_and_the_commands():
    proc = ilc_cmd("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"ilc {ilc.__version__}", proc
    proc = ilc_cmd()
    assert proc.returncode == 0 and proc.stderr == ""
    assert proc.stdout.startswith("usage: ilc")
    for command in ("reproduce", "run", "analyze", "design", "compare"):
        assert f"\n    {command}" in proc.stdout, command


# ------------------------------------------------------------------ 2. summary tables


def expected_rows(trials):
    rows = set(range(1, 6)) | {trials}
    power = 10
    while power <= trials:
        rows |= set(range(power, min(10 * power, trials + 1), power))
        power *= 10
    return sorted(rows)


def test_the_summary_rule():
    assert cli._table_trials(5000, False) == [1, 2, 3, 4, 5, *range(10, 100, 10), *range(100, 1000, 100), *range(1000, 5001, 1000)]
    assert len(cli._table_trials(5000, False)) == 28
    assert cli._table_trials(57, False) == [1, 2, 3, 4, 5, 10, 20, 30, 40, 50, 57]
    assert cli._table_trials(20, False) == list(range(1, 21))
    assert cli._table_trials(57, True) == list(range(1, 58))


def test_a_long_reproduction_prints_a_summary_table_in_degrees(tmp_path):
    out = tmp_path / "r.json"
    proc = ilc_cmd("reproduce", "--trials", "5000", "--no-disturbance", "--no-plot", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    rows = table_rows(proc.stdout)
    assert [t for t, _ in rows] == expected_rows(5000)
    assert "(28 of 5000 trials shown; --every-trial prints all)" in proc.stdout
    d = json.loads(out.read_text())
    err, sup, total = (np.array(d[k]) for k in ("max_abs_error", "sup_norm_error", "error_norm"))
    for t, values in rows:  # every column in degrees (printed to 7 significant digits)
        want = np.degrees([*err[t - 1], sup[t - 1], total[t - 1]])
        np.testing.assert_allclose(values, want, rtol=1e-6, atol=1e-300)


def test_every_trial_and_ilc_run_with_trials(tmp_path):
    proc = ilc_cmd("reproduce", "--trials", "57", "--no-plot", "--every-trial")
    assert [t for t, _ in table_rows(proc.stdout)] == list(range(1, 58))
    proc = ilc_cmd("run", str(ROOT / "examples" / "single_link.toml"), "--trials", "57", "--no-plot")
    assert proc.returncode == 0, proc.stderr
    assert [t for t, _ in table_rows(proc.stdout)] == [1, 2, 3, 4, 5, 10, 20, 30, 40, 50, 57]
    proc = ilc_cmd("reproduce", "--trials", "57", "--batch", "3", "--no-plot")
    assert [t for t, _ in table_rows(proc.stdout)] == [1, 2, 3, 4, 5, 10, 20, 30, 40, 50, 57]


# ------------------------------------------------------------------ 3. progress bar


def test_progress_bar_on_request_with_the_same_numbers(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    plain = ilc_cmd("reproduce", "--trials", "300", "--no-plot", "--quiet", "--json", str(a))
    shown = ilc_cmd("reproduce", "--trials", "300", "--no-plot", "--quiet", "--progress", "--json", str(b))
    assert plain.returncode == shown.returncode == 0, shown.stderr
    assert "300/300" in shown.stderr and "300/300" not in plain.stderr  # not a terminal: only on request
    assert json.loads(a.read_text()) == json.loads(b.read_text())
    batch = ilc_cmd("reproduce", "--trials", "40", "--batch", "3", "--no-plot", "--quiet", "--progress")
    assert batch.returncode == 0 and "40/40" in batch.stderr


def test_without_tqdm_runs_work_and_progress_is_a_clear_error(tmp_path):
    fake = tmp_path / "site" / "tqdm"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('No module named tqdm (hidden by the test)')\n")
    env = {**__import__("os").environ, "PYTHONPATH": str(fake.parent)}
    assert ilc_cmd("reproduce", "--trials", "30", "--no-plot", "--quiet", env=env).returncode == 0
    one_error_line(ilc_cmd("reproduce", "--trials", "30", "--no-plot", "--progress", env=env), "progress", "tqdm")


# ------------------------------------------------------------------ 4. JSON: learned input, last trial


def test_json_holds_the_learned_input_and_the_last_trial(tmp_path):
    out = tmp_path / "r.json"
    assert ilc_cmd("reproduce", "--trials", "12", "--no-plot", "--quiet", "--json", str(out)).returncode == 0
    d = json.loads(out.read_text())
    last = d["last_trial"]
    u, x, y, e = (np.array(last[k]) for k in ("u", "x", "y", "e"))
    assert last["trial"] == 12 and u.shape == (1, 60) and x.shape == (2, 61) and y.shape == e.shape == (2, 61)
    reference, n_gear = np.array(d["reference"]), d["plant"]["n"]
    # checked by hand: y = x / n + v (|v| <= b_v), e = y_d - y, and law (3) u_T = u + L e(k+1)
    assert np.abs(y - x / n_gear).max() <= d["disturbance"]["b_v"]
    np.testing.assert_array_equal(e, reference - y)
    L = np.array(d["learning_gain"])
    np.testing.assert_allclose(np.array(d["next_input"]), u + L @ e[:, 1:], rtol=1e-13, atol=1e-15)
    assert np.abs(e).max(axis=1).tolist() == d["max_abs_error"][-1]
    assert d["labels"] == {"x": ["motor angle (rad)", "motor rate (rad/s)"], "u": ["motor torque (N m)"],
                           "y": ["link angle (rad)", "link rate (rad/s)"]}
    assert "degrees" in d["units"] and "N m" in d["units"]
    for key in ("max_abs_error", "sup_norm_error", "error_norm", "rho", "theory", "u0", "x0"):  # kept
        assert key in d
    batch = tmp_path / "b.json"
    assert ilc_cmd("reproduce", "--trials", "5", "--batch", "3", "--no-plot", "--quiet", "--json", str(batch)).returncode == 0
    assert np.array(json.loads(batch.read_text())["next_input"]).shape == (3, 1, 60)


# ------------------------------------------------------------------ 5. extending a logged run


@pytest.mark.parametrize("command", [["reproduce"], ["run", str(ROOT / "examples" / "single_link.toml")]])
def test_resume_with_more_trials_extends_a_finished_log(tmp_path, command):
    log, a, b = tmp_path / "log", tmp_path / "a.json", tmp_path / "b.json"
    common = [*command, "--no-plot", "--quiet"]
    assert ilc_cmd(*common, "--trials", "30", "--log", str(log)).returncode == 0
    proc = ilc_cmd(*common, "--trials", "75", "--log", str(log), "--resume", "--json", str(a))
    assert proc.returncode == 0, proc.stderr
    assert ilc_cmd(*common, "--trials", "75", "--json", str(b)).returncode == 0
    extended, whole = json.loads(a.read_text()), json.loads(b.read_text())
    assert extended["trials"] == 75
    assert extended == whole  # every number, bit for bit (JSON floats round-trip)
    one_error_line(ilc_cmd(*common, "--trials", "40", "--log", str(log), "--resume"), "trials", "75 complete trials", "40")


# ------------------------------------------------------------------ 6. the disturbance of one's own plant

LINEAR = """
[plant]
model = "linear_time_varying"
A = [[1.0, 0.1], [0.0, 1.0]]
B = [[0.0], [0.1]]
C = [[0.0, 1.0]]
[reference]
values = [[0.0, 0.0, 0.01, 0.03, 0.06, 0.1]]
x0 = [0.0, 0.0]
[law]
learning_gain = [[5.0]]
[run]
trials = 8
"""


def test_a_configuration_of_another_plant_has_no_disturbance_unless_it_gives_one(tmp_path):
    cfg = tmp_path / "own.toml"
    cfg.write_text(LINEAR)
    assert ilc.load_config(cfg).disturbance.b_w == 0.0  # before: the paper's 1e-3
    out = tmp_path / "own.json"
    proc = ilc_cmd("run", str(cfg), "--no-plot", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    assert json.loads(out.read_text())["disturbance"] == {"b_w": 0.0, "b_v": 0.0, "b_x0": 0.0, "seed": 0}
    assert "disturbance floor: none (no disturbance)" in proc.stdout
    cfg.write_text(LINEAR + "[disturbance]\nb_v = 1e-3\n")
    d = ilc.load_config(cfg).disturbance
    assert (d.b_w, d.b_v, d.b_x0, d.seed) == (0.0, 1e-3, 0.0, 0)
    # the paper's single link keeps the paper's bounds, also for the keys a table leaves out
    cfg.write_text("[plant]\nJm = 0.015\n[disturbance]\nseed = 4\n")
    d = ilc.load_config(cfg).disturbance
    assert (d.b_w, d.b_v, d.b_x0, d.seed) == (1e-3, 1e-4, 1e-3, 4)
    cfg.write_text("[plant]\nu_max = 1.5\nu_min = -1.5\n")
    assert ilc.load_config(cfg).disturbance == ilc.config.DEFAULT_DISTURBANCE
    assert ilc.ExperimentConfig(plant=ilc.TwoLinkArm()).disturbance.b_w == 0.0
    assert ilc.ExperimentConfig().disturbance.b_w == 1e-3


# ------------------------------------------------------------------ 7. units


def header_and_condition(stdout):
    lines = stdout.splitlines()
    header = next(line for line in lines if line.split()[:1] == ["trial"])
    condition = [line for line in lines if "condition (4)" in line or "single link: rho" in line]
    return header, condition


def test_every_column_says_its_unit_and_the_definitions_of_the_link_agree(tmp_path):
    proc = ilc_cmd("reproduce", "--trials", "30", "--no-plot")
    header, _ = header_and_condition(proc.stdout)
    assert header.split("  ")[0].strip() == "trial"
    columns = [c.strip() for c in header.split("  ") if c.strip()][1:]
    assert columns == ["max|e| link angle (deg)", "max|e| link rate (deg/s)", "sup_k ||e(k)|| (deg, deg/s)",
                       "||e|| (all k) (deg, deg/s)"]
    outs = {}
    for plant in ("builtin", "expression"):
        out = tmp_path / f"{plant}.json"
        proc = ilc_cmd("reproduce", "--plant", plant, "--batch", "4", "--trials", "12", "--no-plot", "--json", str(out))
        assert proc.returncode == 0, proc.stderr
        outs[plant] = (header_and_condition(proc.stdout), table_rows(proc.stdout), json.loads(out.read_text()))
    (head_b, cond_b), rows_b, json_b = outs["builtin"]
    (head_e, cond_e), rows_e, json_e = outs["expression"]
    assert head_e == head_b and "link angle (deg)" in head_e  # before: y1, y2 in radians
    assert cond_e == cond_b and len(cond_e) == 2  # before: no condition (4) for the expression plant
    for (t, values), (_, values_b) in zip(rows_e, rows_b):
        np.testing.assert_allclose(values, np.degrees(json_e["max_abs_error"][t - 1]), rtol=1e-6)
        np.testing.assert_allclose(values, values_b, rtol=1e-9)


def test_the_outputs_of_an_expression_plant_take_the_users_names(tmp_path):
    cfg = tmp_path / "pendulum.toml"
    cfg.write_text("""
[plant]
model = "expression"
states = ["theta", "omega"]
inputs = ["tau"]
f = ["theta + dt*omega", "omega - dt*(g_over_l*sin(theta) + c*omega)"]
B = [["0"], ["dt"]]
A = [["0", "1"]]
dt = 0.02
parameters = { g_over_l = 9.81, c = 0.5 }
[reference]
values = [[0.0, 0.1, 0.2, 0.1, 0.0]]
x0 = [0.0, 0.0]
[law]
learning_gain = [[25.0]]
[run]
trials = 10
""")
    out = tmp_path / "p.json"
    proc = ilc_cmd("run", str(cfg), "--no-plot", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    header, _ = header_and_condition(proc.stdout)
    assert "max|e| omega" in header
    assert json.loads(out.read_text())["labels"] == {"x": ["theta", "omega"], "u": ["tau"], "y": ["omega"]}


# ------------------------------------------------------------------ 8. the plain-language summary


def paper_report(**kw):
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    return ilc.theory.analyze(link, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, **kw)


def test_the_summary_of_the_paper_experiment():
    report = paper_report(disturbance=ilc.config.DEFAULT_DISTURBANCE)
    lines = cli.summary(report)
    assert lines[0].startswith(f"convergence: rho = {7 / 17:.4g} < 1 in condition (4) (for every state): converges in the limit")
    lf = report.lifted
    assert lf.sigma_max > 1  # the paper's example is not monotone: a transient of ||(I - L P)^j|| up to peak_norm
    assert lines[1] == (f"transient: not monotone, ||I - L P|| = {lf.sigma_max:.4g} >= 1 (linearised along x_d); predicted "
                        f"peak: the input error can grow to {lf.peak_norm:.4g} times its first value, after {lf.peak_power} "
                        f"trial{'' if lf.peak_power == 1 else 's'}, before it falls")
    assert lines[2].startswith("error floor (reachability, A1): none, the reference is reachable")
    b = report.bounds
    # in the link's display units (deg, deg/s), as the trial table and the figure
    assert f"<= {math.degrees(b.bound_dy_sup):.4g} deg, deg/s (" in lines[3]
    assert f"alpha-norm {math.degrees(b.bound_dy_alpha):.4g} at alpha = {b.alpha:.4g}" in lines[3] and "very loose" in lines[3]
    assert not any(line.rstrip().endswith("holds") for line in lines)


def test_the_summary_of_a_failing_condition_an_unreachable_reference_and_a_monotone_law():
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ilc.theory.ConditionWarning)
        failing = ilc.theory.analyze(link, ilc.LearningLaw([[2.0, 60.0]]), reference, x0)
    lines = cli.summary(failing)
    assert "rho = 16.65 >= 1" in lines[0] and "NOT guaranteed" in lines[0] and "converges in the limit" not in lines[0]
    assert lines[3] == "disturbance floor: no bound (rho >= 1: the theorem does not apply)"
    # The analytic rate of (28) is not what the Euler model produces: not reachable (A1).
    t = np.arange(61) * link.dt
    angle = np.radians(90) * (1 - np.cos(np.pi * t / t[-1])) / 2
    rate = np.radians(90) * np.pi / (2 * t[-1]) * np.sin(np.pi * t / t[-1])
    unreachable = ilc.theory.analyze(link, ilc.LearningLaw([[2.0, 2.0]]), np.array([angle, rate]), x0)
    floor = unreachable.rest_point.max_residual
    assert floor > 1e-6
    assert cli.summary(unreachable)[2] == ("error floor (reachability, A1): the reference is NOT reachable; law (3) comes to "
                                           f"rest with max_k ||e(k)|| = {math.degrees(floor):.4g} deg, deg/s, which no number "
                                           "of trials removes")
    lin = ilc.LinearTimeVarying(A=[[0.5]], B=[[1.0]], C=[[1.0]])
    monotone = ilc.theory.analyze(lin, ilc.LearningLaw([[0.5]]), np.array([[0.0, 1.0, 0.5, 0.2]]), [0.0])
    assert monotone.lifted.sigma_max < 1
    assert cli.summary(monotone)[1].startswith(f"transient: monotone, ||I - L P|| = {monotone.lifted.sigma_max:.4g} < 1")


def test_each_plant_names_the_units_of_its_output_norms():
    assert ilc.SingleLink().norm_units() == (180.0 / math.pi, "deg, deg/s")
    assert ilc.Saturated(ilc.SingleLink(), -5.0, 5.0).norm_units() == (180.0 / math.pi, "deg, deg/s")
    assert ilc.TwoLinkArm().norm_units() == (1.0, "rad, rad, rad/s, rad/s")
    assert ilc.LinearTimeVarying(A=[[0.5]], B=[[1.0]], C=[[1.0]]).norm_units() == (1.0, "")


def test_the_theory_print_out_uses_the_units_of_the_trial_table():
    # The link's output norms in deg, deg/s as the table and the figure show them; the
    # inputs and states in the plant's units, each row labelled.
    link = ilc.SingleLink()
    reference, x0 = link.reference()
    report = paper_report(disturbance=ilc.config.DEFAULT_DISTURBANCE)
    run = ilc.LearningRun(link, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, trials=5, transient_warning=None)
    result = run.run()
    b = report.bounds
    measured = ilc.theory.measured_alpha_norms(result, report.inversion, b.alpha)
    lines = report.lines(measured)
    rows = {line.split("(")[0].strip(): line for line in lines if line.startswith("||d")}
    scale = b.alpha ** report.constants.n
    deg = 180.0 / math.pi
    assert rows["||dy||"] == (f"{'||dy|| (20)':<18}{deg * b.bound_dy_alpha:>13.4g}{deg * b.bound_dy_alpha * scale:>22.4g}"
                              f"{deg * measured['dy_alpha'][-1]:>22.4g}{deg * measured['dy_sup'][-1]:>14.4g}  deg, deg/s")
    assert rows["||du||"].endswith(f"{measured['du_sup'][-1]:>14.4g}  N m")
    assert rows["||dx||"].startswith(f"{'||dx|| (18)':<18}{b.bound_dx_alpha:>13.4g}") and rows["||dx||"].endswith("  rad, rad/s")
    assert f"inversion residual {deg * report.inversion.max_residual:.3g} deg, deg/s (reachable)" in lines[2]
    # the measured sup of dy is the table's last sup_k ||e(k)|| (deg): one unit system
    assert math.isclose(deg * measured["dy_sup"][-1], deg * result.sup_norm_error[-1], rel_tol=1e-12)
    # a plant without units: its own numbers, said to be in its units
    lin = ilc.LinearTimeVarying(A=[[0.5]], B=[[1.0]], C=[[1.0]])
    plain = ilc.theory.analyze(lin, ilc.LearningLaw([[0.5]]), np.array([[0.0, 1.0, 0.5, 0.2]]), [0.0],
                               disturbance=ilc.Disturbance(b_w=1e-3))
    dy = next(line for line in plain.lines() if line.startswith("||dy||"))
    assert dy.startswith(f"{'||dy|| (20)':<18}{plain.bounds.bound_dy_alpha:>13.4g}") and dy.endswith("  the plant's")


def test_analyze_and_reproduce_start_with_the_summary():
    for args in (["analyze", str(ROOT / "examples" / "single_link.toml")], ["reproduce", "--trials", "30", "--no-plot"]):
        proc = ilc_cmd(*args)
        assert proc.returncode == 0, proc.stderr
        lines = proc.stdout.splitlines()
        at = lines.index("summary:")
        assert lines[at + 1].startswith("  convergence: rho = 0.4118 < 1") and "converges in the limit" in lines[at + 1]
        assert at < min(i for i, line in enumerate(lines) if line.startswith("condition (4)"))
        assert at < min(i for i, line in enumerate(lines) if "constants of the proof" in line)


def test_a_long_run_draws_a_bar_on_a_terminal_and_a_short_one_does_not():
    import os
    import pty

    def stderr_on_a_terminal(*args):
        import fcntl
        import struct
        import termios

        master, slave = pty.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # a terminal 100 columns wide
        proc = subprocess.run([sys.executable, "-m", "ilc", *args], stdout=subprocess.PIPE, stderr=slave, timeout=300)
        os.close(slave)
        chunks = []
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:
                break
            if not data:
                break
            chunks.append(data)
        os.close(master)
        assert proc.returncode == 0
        return b"".join(chunks).decode(errors="replace")

    # 2000 x 100 x 60 = 1.2e7 plant-steps: long; 30 trials of 60 steps: short
    assert "100/100" in stderr_on_a_terminal("reproduce", "--batch", "2000", "--trials", "100", "--no-plot")
    assert "30/30" not in stderr_on_a_terminal("reproduce", "--trials", "30", "--no-plot")


def test_the_summary_says_where_rho_is_exact_and_where_it_is_an_estimate():
    pendulum = ilc.ExpressionPlant(states=["theta", "omega"], inputs=["tau"],
                                   f=["theta + dt*omega", "omega - dt*(9.81*sin(theta) + 0.5*omega)"],
                                   B=[["0"], ["dt"]], A=[["0", "1"]], dt=0.02)
    y_d = np.array([[0.0, 0.1, 0.2, 0.1, 0.0]])
    report = ilc.theory.analyze(pendulum, ilc.LearningLaw([[25.0]]), y_d, [0.0, 0.0])
    assert report.region is not None and report.condition.exact  # constants estimated over a box, rho exact (B = (0, dt))
    assert abs(report.constants.rho - 0.5) < 1e-12  # |1 - 25 * 0.02|
    assert cli.summary(report)[0].startswith("convergence: rho = 0.5 < 1 in condition (4) (for every state)")
    arm = ilc.TwoLinkArm()
    q = np.linspace(0.0, 0.2, 21)
    reference = np.array([q, q, np.gradient(q, arm.dt), np.gradient(q, arm.dt)])
    x0 = reference[:, 0]
    states = np.repeat(x0[:, None], 21, axis=1)
    law = ilc.theory.inverse_gain(arm, states, 0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ilc.theory.ConditionWarning)
        report = ilc.theory.analyze(arm, law, reference, x0)
    assert isinstance(report.condition, ilc.theory.RegionCondition) or not report.condition.exact
    assert "(estimated" in cli.summary(report)[0]


def test_a_plant_of_python_functions_counts_as_long_sooner():
    import argparse

    link = ilc.SingleLink()
    reference, x0 = link.reference()
    terminal = argparse.Namespace(progress=False, quiet=False)
    python = ilc.Saturated(ilc.plants.single_link_as(link, "python"), -2.0, 2.0)
    # 2000 trials x 60 steps = 1.2e5 plant-steps: long for Python functions, short for the built-in plant
    runs = {name: ilc.LearningRun(plant, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, trials=2000)
            for name, plant in (("python", python), ("builtin", link))}
    real = sys.stderr
    try:
        sys.stderr = type("Terminal", (), {"isatty": lambda self: True, "write": real.write, "flush": real.flush})()
        assert cli._show_progress(runs["python"], terminal) and not cli._show_progress(runs["builtin"], terminal)
        sys.stderr = type("Pipe", (), {"isatty": lambda self: False, "write": real.write, "flush": real.flush})()
        assert not cli._show_progress(runs["python"], terminal)
        assert cli._show_progress(runs["builtin"], argparse.Namespace(progress=True, quiet=False))
    finally:
        sys.stderr = real
