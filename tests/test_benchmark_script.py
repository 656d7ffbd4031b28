"""benches/compare.py in its quick mode: it runs, its JSON is well-formed, and every
implementation computes the same numbers. Timings are only checked to be positive and
finite: tests check behaviour, not speed."""

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benches" / "compare.py"
HAS_NUMBA = importlib.util.find_spec("numba") is not None
HAS_CONTROL = importlib.util.find_spec("control") is not None


@pytest.fixture(scope="module")
def bench():
    """The script as a module (registered while in use: its dataclasses need that)."""
    spec = importlib.util.spec_from_file_location("bench_compare", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        del sys.modules[spec.name]


def test_quick_run_writes_well_formed_figures_and_agrees(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--json", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "agreement: passed" in proc.stdout
    assert "numpy vectorised / ilc batch = " in proc.stdout

    d = json.loads(out.read_text())
    s = d["settings"]
    assert s["quick"] and s["repeats"] == 3
    for key in ("platform", "cpu_model", "cpu_count", "python", "numpy", "numba", "date"):
        assert key in d["machine"]
    assert d["machine"]["cpu_count"] >= 1

    expected = {"numpy loop", "numpy vector form", "ilc single run", "ilc single run, no prediction", "ilc single run, history",
                "ilc run() only",
                "ilc expression plant", "ilc python plant", "numpy vectorised", "ilc batch", "ilc expression batch",
                "ilc vectorized python"}
    if HAS_NUMBA:
        expected |= {"numba njit", "numba prange"}
    if HAS_CONTROL:
        expected |= {"python-control"}
    results = {r["implementation"]: r for r in d["results"]}
    # python-control may also end up skipped if it fails; every other one must run
    assert expected - {"python-control"} <= set(results) <= expected
    skipped = {s["implementation"] for s in d["skipped"]}
    assert HAS_NUMBA or "numba njit, numba prange" in skipped
    assert HAS_CONTROL or "python-control" in skipped

    for name, r in results.items():
        batch = r["group"] == "batch"
        assert r["B"] == (s["batch"] if batch else 1), name
        assert 1 <= r["trials"] <= s["trials"] and r["horizon"] == s["horizon"]
        times = r["repeat_seconds"]
        assert len(times) == s["repeats"]
        assert all(math.isfinite(t) and t > 0 for t in times), name
        assert math.isfinite(r["median_seconds"]) and r["median_seconds"] > 0
        assert r["median_seconds"] == pytest.approx(float(np.median(times)))
        steps = r["B"] * r["trials"] * r["horizon"]
        assert r["ns_per_plant_step"] == pytest.approx(r["median_seconds"] / steps * 1e9)
        assert math.isfinite(r["ratio_vs_ilc"]) and r["ratio_vs_ilc"] > 0
    assert results["ilc single run"]["ratio_vs_ilc"] == 1.0 and results["ilc batch"]["ratio_vs_ilc"] == 1.0

    agreement = d["agreement"]
    assert agreement["passed"] and agreement["tolerance"] == 1e-9
    assert {c["implementation"] for c in agreement["checks"]} == set(results)
    for c in agreement["checks"]:
        assert c["passed"]
        assert c["max_abs_error_deviation"] <= 1e-9 and c["next_input_deviation"] <= 1e-9


def test_the_kernels_are_a_learning_run_that_converges(bench):
    import ilc

    plant = ilc.SingleLink()
    y_d, x0 = plant.reference(horizon=60)
    pb = bench.Problem(plant, bench.Link.of(plant), np.ascontiguousarray(y_d), x0)
    err, u = bench.numpy_vectorised(pb, 30, 3)
    assert err.shape == (3, 30, 2) and u.shape == (3, 60)
    # the paper's noise-free run: from ~90 degrees down to well below a millidegree
    assert err[0, 0, 0] > 1.5 and err[0, -1, 0] < 1e-7
    one = bench.numpy_loop(pb, 30)
    assert bench.compare("numpy loop", one, (err[:1], u[:1]))["passed"]


def test_disagreement_is_reported_and_fails_the_run(bench, monkeypatch, tmp_path, capsys):
    real = bench.numpy_vectorised

    def off_by_a_little(pb, trials, big_b):
        err, u = real(pb, trials, big_b)
        u = u.copy()
        u[-1, 3] += 1e-6  # one input of the last realization
        return err, u

    monkeypatch.setattr(bench, "numpy_vectorised", off_by_a_little)
    out = tmp_path / "bad.json"
    assert bench.main(["--quick", "--repeats", "1", "--json", str(out)]) == 1
    assert "agreement: FAILED" in capsys.readouterr().out
    d = json.loads(out.read_text())
    bad = [c for c in d["agreement"]["checks"] if not c["passed"]]
    assert not d["agreement"]["passed"] and [c["implementation"] for c in bad] == ["numpy vectorised"]
    assert bad[0]["next_input_deviation"] == pytest.approx(1e-6, rel=1e-6)


def test_the_laws_benchmark_runs_in_quick_mode(tmp_path):
    script = SCRIPT.parent / "laws.py"
    out = tmp_path / "laws.json"
    proc = subprocess.run([sys.executable, str(script), "--quick", "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    figures = json.loads(out.read_text())
    rows = figures["rows"] + figures["constrained"]
    assert {r["law"] for r in rows} >= {"p (law 3)", "gradient", "norm_optimal", "constrained", "constrained (all bounds)"}
    assert all(math.isfinite(r["us_per_trial"]) and r["us_per_trial"] > 0 for r in rows)


def test_the_saturation_benchmark_runs_in_its_quick_mode():
    script = SCRIPT.parent / "saturation.py"
    proc = subprocess.run([sys.executable, str(script), "--quick"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "saturated / unsaturated: single run" in proc.stdout


def test_the_lifted_transient_benchmark_runs_and_reports_the_peak():
    script = SCRIPT.parent / "lifted_transient.py"
    proc = subprocess.run([sys.executable, str(script), "--repeat", "1", "--powers", "5", "20", "--horizon", "60"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = [line.split() for line in proc.stdout.splitlines()[2:] if line[:1].isdigit()]
    assert [int(r[0]) for r in rows] == [5, 20] and all(float(r[3]) >= 1.0 for r in rows)
    assert "ns per plant-step with the transient prediction" in proc.stdout


def test_the_short_call_benchmark_checks_its_numbers_and_reports_the_construction():
    script = SCRIPT.parent / "short_call.py"
    proc = subprocess.run([sys.executable, str(script), "--quick"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = {line.split("  ")[1].strip(): line for line in proc.stdout.splitlines() if line.startswith("  ilc")}
    assert set(rows) == {"ilc run() (built once)", "ilc built and run"}, proc.stdout
    assert ("numba @njit" in proc.stdout) == HAS_NUMBA, proc.stdout
    construction = float(proc.stdout.split("construction (law and run, checked): ")[1].split()[0])
    assert math.isfinite(construction), proc.stdout
    # --build-only: the construction alone, for an instruction count
    proc = subprocess.run([sys.executable, str(script), "--build-only", "2"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == "built 3 runs of horizon 60", proc.stdout + proc.stderr
