"""The ``ilc`` command, run as a subprocess the way a user runs it."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import numpy_reference as ref

ROOT = Path(__file__).resolve().parents[1]


def ilc(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "ilc", *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_reproduce_noise_free_converges_and_agrees_with_independent_rollout(tmp_path):
    out = tmp_path / "out.json"
    png = tmp_path / "fig.png"
    proc = ilc("reproduce", "--trials", "300", "--no-disturbance", "--json", str(out), "--plot", str(png))
    assert proc.returncode == 0, proc.stderr
    assert "rho = 0.411765" in proc.stdout
    assert png.stat().st_size > 10_000
    d = json.loads(out.read_text())
    for key in ("model", "n", "Jm", "Jl", "Bm", "Bl", "M", "g", "l", "dt"):
        assert key in d["plant"]
    assert d["plant"]["model"] == "single_link"
    assert d["disturbance"] == {"b_w": 0.0, "b_v": 0.0, "b_x0": 0.0, "seed": 0}
    err = np.array(d["max_abs_error"])
    assert err.shape == (300, 2)
    assert math.degrees(err[-1, 0]) < 1e-6

    # Recompute everything from the JSON alone with the numpy loop.
    prm = d["plant"]
    L = np.array(d["learning_gain"])
    y_d = np.array(d["reference"])
    x0 = np.array(d["x0"])
    assert L.shape == (1, 2) and y_d.shape == (2, 61)
    np.testing.assert_allclose(y_d, ref.reachable_link_reference(prm["dt"], 60, math.pi / 2), rtol=1e-12, atol=1e-15)
    step = lambda k, x, u: ref.single_link_step(prm, x, u)  # noqa: E731
    output = lambda k, x: ref.single_link_output(prm, x)  # noqa: E731
    mine = ref.learn(step, output, y_d, x0, L, 300)
    # the early trials carry the information; late ones are round-off
    np.testing.assert_allclose(err[:40], mine["max_abs_error"][:40], rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(err, mine["max_abs_error"], rtol=0, atol=1e-13)
    J = prm["Jm"] + prm["Jl"] / prm["n"] ** 2
    assert d["rho"] == pytest.approx(abs(1 - L[0, 1] * prm["dt"] / (prm["n"] * J)), rel=1e-14)


def test_reproduce_with_disturbance_stays_bounded(tmp_path):
    out = tmp_path / "out.json"
    proc = ilc("reproduce", "--trials", "100", "--json", str(out), "--no-plot", "--quiet")
    assert proc.returncode == 0, proc.stderr
    d = json.loads(out.read_text())
    assert d["disturbance"]["b_w"] > 0 and d["disturbance"]["b_v"] > 0 and d["disturbance"]["b_x0"] > 0
    err = np.array(d["max_abs_error"])
    assert err[30:, 0].max() < math.radians(0.5)
    assert err[30:, 0].min() > 0


def test_reproduce_prints_a_table_row_per_trial():
    proc = ilc("reproduce", "--trials", "7", "--no-plot")
    assert proc.returncode == 0, proc.stderr
    rows = [line for line in proc.stdout.splitlines() if line.strip()[:1].isdigit()]
    assert [int(r.split()[0]) for r in rows] == list(range(1, 8))


def test_run_config_equals_reproduce(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert ilc("run", str(ROOT / "examples" / "single_link.toml"), "--json", str(a), "--no-plot", "--quiet").returncode == 0
    assert ilc("reproduce", "--json", str(b), "--no-plot", "--quiet").returncode == 0
    assert json.loads(a.read_text()) == json.loads(b.read_text())


def test_run_linear_config_converges(tmp_path):
    out = tmp_path / "lin.json"
    proc = ilc("run", str(ROOT / "examples" / "lti_double_integrator.toml"), "--json", str(out), "--no-plot")
    assert proc.returncode == 0, proc.stderr
    d = json.loads(out.read_text())
    assert d["rho"] == pytest.approx(0.5, rel=1e-14)
    assert d["max_abs_error"][-1][0] < 1e-8


@pytest.mark.parametrize(
    "args, needle",
    [
        (["reproduce", "--trials", "-1"], "--trials"),
        (["reproduce", "--trials", "abc"], "--trials"),
        (["reproduce", "--trials", "0"], "--trials"),
        (["reproduce", "--seed", "-3"], "--seed"),
        (["run", "does-not-exist.toml"], "does-not-exist.toml"),
        (["frobnicate"], "frobnicate"),
    ],
)
def test_bad_arguments_give_one_line_and_exit_2(args, needle):
    proc = ilc(*args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    "text, needle",
    [
        ("[plant\nmodel = 1", "not valid TOML"),
        ("[plant]\nmodel = 'rocket'", "rocket"),
        ("[plant]\nJmm = 1.0", "Jmm"),
        ("[plnt]\n", "plnt"),
        ("[plant]\ndt = -1.0", "dt"),
        ("[law]\nlearning_gain = [[2.0, 2.0, 2.0]]", "learning_gain"),
        ("[run]\ntrials = 0", "trials"),
        ("[disturbance]\nb_w = -1.0", "b_w"),
        ("[plant]\nmodel = 'two_link_arm'", "reference.values"),
    ],
)
def test_malformed_config_gives_one_line_and_exit_2(tmp_path, text, needle):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    proc = ilc("run", str(cfg), "--no-plot")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr


def test_reproduce_json_theory_is_consistent(tmp_path):
    from test_theory import link_inverse, numpy_bounds

    out = tmp_path / "out.json"
    proc = ilc("reproduce", "--trials", "100", "--json", str(out), "--no-plot", "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert "||dy|| (20)" in proc.stdout and "rho_hat (14)" in proc.stdout
    d = json.loads(out.read_text())
    th = d["theory"]
    c = th["constants"]
    prm = d["plant"]
    n, dt = prm["n"], prm["dt"]
    J = prm["Jm"] + prm["Jl"] / n**2
    # the constants of the single link, by hand
    assert c["b_L"] == pytest.approx(np.linalg.norm(d["learning_gain"], 2), rel=1e-12)
    assert c["b_A"] == pytest.approx(1 / n, rel=1e-12)
    assert c["b_B"] == pytest.approx(dt / J, rel=1e-12)
    assert c["c_B"] == 0.0
    Bt = prm["Bm"] + prm["Bl"] / n**2
    gamma = dt / J * prm["M"] * prm["g"] * prm["l"] / n**2
    c_f = max(np.linalg.norm([[1, dt], [-gamma * s, 1 - dt * Bt / J]], 2) for s in (-1.0, 1.0))
    assert c["c_f"] == pytest.approx(c_f, rel=1e-12)
    u_d = link_inverse(prm, np.array(d["reference"]))
    assert c["b_ud"] == pytest.approx(np.abs(u_d).max(), rel=1e-10)
    assert (c["b_w"], c["b_v"], c["b_x0"], c["n"]) == (d["disturbance"]["b_w"], d["disturbance"]["b_v"], d["disturbance"]["b_x0"], 60)
    assert th["rho"] == pytest.approx(d["rho"], rel=1e-15)
    # the derived numbers follow from the constants
    mine = numpy_bounds(c | {"rho": th["rho"]}, th["alpha"])
    for key, name in (("rho_hat", "rho_hat"), ("eps", "eps"), ("du", "bound_du_alpha"), ("dx", "bound_dx_alpha"), ("dy", "bound_dy_alpha")):
        assert th[name] == pytest.approx(mine[key], rel=1e-11), name
    assert th["rho_hat"] < 1
    # measured alpha-norms, recomputed from u_d, x_d and... stay under the bounds
    meas = th["measured"]
    for key in ("du_alpha", "dx_alpha", "dy_alpha"):
        assert len(meas[key]) == 100
    assert max(meas["du_alpha"][50:]) <= th["bound_du_alpha"]
    assert max(meas["dx_alpha"][50:]) <= th["bound_dx_alpha"]
    assert max(meas["dy_alpha"][50:]) <= th["bound_dy_alpha"]
    np.testing.assert_allclose(np.array(th["u_d"])[0], u_d, rtol=1e-10, atol=1e-12)


def test_analyze_does_not_run(tmp_path):
    out = tmp_path / "a.json"
    proc = ilc("analyze", str(ROOT / "examples" / "single_link.toml"), "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "max|e|" not in proc.stdout and "rho_hat (14)" in proc.stdout
    d = json.loads(out.read_text())
    assert d["theory"]["rho"] == pytest.approx(7 / 17, rel=1e-12) and "measured" not in d["theory"]
    assert ilc("analyze", "missing.toml").returncode == 2
