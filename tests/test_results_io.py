"""Results: time in seconds, save/load bit for bit, short reprs."""

import dataclasses
import math
import zipfile

import numpy as np
import pytest

import ilc

LINK = ilc.SingleLink()
REFERENCE, X0 = LINK.reference(horizon=40)
LAW = ilc.LearningLaw([[2.0, 2.0]])
NOISE = ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=5)


def assert_same_result(a, b):
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), f.name  # bit for bit
        elif f.name in ("plant", "run"):
            assert repr(x) == repr(y), f.name
        else:
            assert x == y, f.name


def test_time_is_seconds_from_the_plant_dt():
    res = ilc.LearningRun(LINK, LAW, REFERENCE, X0, trials=2).run()
    np.testing.assert_array_equal(res.time, np.arange(41) * 0.05)
    batch = ilc.BatchRun(LINK, LAW, REFERENCE, X0, realizations=3, trials=2).run()
    np.testing.assert_array_equal(batch.time, np.arange(41) * 0.05)
    lin = ilc.LinearTimeVarying(A=[[0.5]], B=[[1.0]], C=[[1.0]])  # no dt: samples
    res = ilc.LearningRun(lin, ilc.LearningLaw([[0.5]]), [[0.0, 1.0, 1.0]], [0.0], trials=2).run()
    np.testing.assert_array_equal(res.time, [0.0, 1.0, 2.0])
    with pytest.raises(ilc.ParameterError, match="^dt: must be > 0"):
        ilc.LinearTimeVarying(A=[[0.5]], B=[[1.0]], C=[[1.0]], dt=0.0)


@pytest.mark.parametrize("keep_history", [True, False])
def test_learning_result_round_trips_bit_for_bit(tmp_path, keep_history):
    res = ilc.LearningRun(LINK, LAW, REFERENCE, X0, trials=15, disturbance=NOISE, alpha=1.5,
                          keep_history=keep_history).run()
    path = tmp_path / "run.result"  # any name: no ".npz" appended
    res.save(path)
    back = ilc.load_result(path)
    assert_same_result(res, back)
    assert back.run.law.learning_gain.tolist() == [[2.0, 2.0]] and back.run.disturbance.seed == 5
    assert back.run.trials == 15 and back.run.alpha == 1.5 and np.array_equal(back.run.x0, X0)
    # the rebuilt run gives the same result again
    assert_same_result(back.run.run(), res)


def test_other_plants_laws_and_region_round_trip(tmp_path):
    pend = ilc.ExpressionPlant(states=["theta", "omega"], inputs=["tau"], f=["theta + dt*omega", "omega - dt*g*sin(theta)"],
                               B=[["0"], ["dt"]], A=[["0", "1"]], parameters={"g": 9.81}, dt=0.02)
    sat = ilc.Saturated(pend, u_min=-3.0, u_max=3.0)
    box = (np.array([-1.0, -1e-3]), np.array([1.0, 1e-3]))
    with pytest.warns(ilc.theory.RegionWarning):
        res = ilc.LearningRun(sat, ilc.FilteredLaw(learning_gain=[[25.0]], q_cutoff=5.0), [[0.0, 0.1, 0.2, 0.1, 0.0]],
                              [0.0, 0.0], trials=4, region=box).run()
    assert res.left_region is not None
    res.save(tmp_path / "r.npz")
    back = ilc.load_result(tmp_path / "r.npz")
    assert_same_result(res, back)
    assert back.plant == sat.plant or repr(back.plant) == repr(sat)
    lti = ilc.LinearTimeVarying(A=np.stack([np.eye(2) * (1 + 0.01 * k) for k in range(6)]), B=[[0.0], [0.1]],
                                C=[[0.0, 1.0]], dt=0.1, labels={"states": ["p", "v"], "outputs": ["speed"]})
    res = ilc.LearningRun(lti, ilc.NormOptimalLaw(q_weight=1.0, r_weight=1e-3), np.ones((1, 6)) * [0, 1, 1, 1, 1, 1],
                          [0.0, 0.0], trials=3).run()
    res.save(tmp_path / "n.npz")
    back = ilc.load_result(tmp_path / "n.npz")
    assert_same_result(res, back)
    assert np.array_equal(back.plant.A, lti.A) and back.plant.dt == 0.1
    assert back.plant.labels == {"states": ("p", "v"), "outputs": ("speed",)} and back.plant.input_label(0) == "u1"
    with pytest.raises(ilc.DimensionError, match=r"^labels\['states'\]: expected 2 entries, got 1"):
        ilc.LinearTimeVarying(A=np.eye(2), B=[[0.0], [0.1]], C=[[0.0, 1.0]], labels={"states": ["p"]})


def test_batch_result_round_trips(tmp_path):
    res = ilc.BatchRun([LINK, dataclasses.replace(LINK, Jl=0.6)], LAW, REFERENCE, X0, trials=6, disturbance=NOISE).run()
    res.save(tmp_path / "b.npz")
    back = ilc.load_result(tmp_path / "b.npz")
    assert_same_result(res, back)
    assert back.run.plants[1].Jl == 0.6


def test_a_plant_of_python_functions_is_given_back(tmp_path):
    plant = ilc.single_link_as(LINK, "python") if hasattr(ilc, "single_link_as") else ilc.plants.single_link_as(LINK, "python")
    res = ilc.LearningRun(plant, LAW, REFERENCE, X0, trials=3).run()
    res.save(tmp_path / "p.npz")
    with pytest.raises(ilc.ParameterError, match=r"^plant: the result saved in .*p\.npz' ran CallablePlant\(.*pass it"):
        ilc.load_result(tmp_path / "p.npz")
    back = ilc.load_result(tmp_path / "p.npz", plant=plant)
    assert_same_result(res, back)
    assert back.plant is plant and back.run.plant is plant


def test_missing_and_damaged_files_name_the_path(tmp_path):
    with pytest.raises(ilc.ParameterError, match=r"^path: no such file: '.*nothing\.npz'"):
        ilc.load_result(tmp_path / "nothing.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(ilc.ParameterError, match=r"^path: '.*bad\.npz' is not a saved ilc result"):
        ilc.load_result(bad)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ilc.ParameterError, match=r"^path: '.*other\.npz' is not a saved ilc result"):
        ilc.load_result(other)
    res = ilc.LearningRun(LINK, LAW, REFERENCE, X0, trials=2).run()
    good = tmp_path / "good.npz"
    res.save(good)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])  # truncated on the way
    with pytest.raises(ilc.ParameterError, match=r"^path: '.*cut\.npz' is not a saved ilc result"):
        ilc.load_result(cut)
    with zipfile.ZipFile(good) as z:  # an array missing
        names = [n for n in z.namelist() if n != "a1.npy"]
        parts = {n: z.read(n) for n in names}
    with zipfile.ZipFile(tmp_path / "gap.npz", "w") as z:
        for n, data in parts.items():
            z.writestr(n, data)
    with pytest.raises(ilc.ParameterError, match=r"^path: '.*gap\.npz' is not a saved ilc result"):
        ilc.load_result(tmp_path / "gap.npz")
    with pytest.raises(ilc.ParameterError, match="^path: cannot save the result to"):
        res.save(tmp_path / "no" / "such" / "dir.npz")
    with pytest.raises(ilc.ArgumentTypeError, match="^path"):
        res.save(3.5)


def test_reprs_are_short_and_html_summarises():
    res = ilc.LearningRun(LINK, LAW, REFERENCE, X0, trials=300).run()
    text = repr(res)
    assert len(text) < 300 and "\n" not in text and "array(" not in text
    assert text.startswith("LearningResult(SingleLink(") and "trials=300" in text and "n=40" in text
    page = res._repr_html_()
    assert "<table>" in page and "300" in page and "dt = 0.05 s" in page and "array(" not in page
    batch = ilc.BatchRun(LINK, LAW, REFERENCE, X0, realizations=50, trials=20).run()
    text = repr(batch)
    assert len(text) < 200 and "realizations=50" in text and "trials=20" in text and "array(" not in text
    assert "<table>" in batch._repr_html_() and "SingleLink" in batch._repr_html_()
    report = ilc.theory.analyze(LINK, LAW, REFERENCE, X0, lifted_power=0)
    text = repr(report)
    assert len(text) < 300 and "\n" not in text and "array(" not in text
    assert f"rho={7 / 17:.4g}" in text
    page = report._repr_html_()
    assert "<pre" in page and "constants of the proof" in page
    assert math.isclose(report.constants.rho, 7 / 17, rel_tol=0, abs_tol=1e-12)
