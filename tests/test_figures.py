"""What the figures show, read back from the Figure objects (Agg, headless)."""

import math

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402

import ilc  # noqa: E402

LINK = ilc.SingleLink()
REFERENCE, X0 = LINK.reference(horizon=60)
LAW = ilc.LearningLaw([[2.0, 2.0]])
NOISE = ilc.Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=0)
DEG = 180.0 / math.pi


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def panels(fig):
    return [ax for ax in fig.axes if ax.get_visible()]


def test_single_link_figure_seconds_degrees_reference_on_top():
    result = ilc.LearningRun(LINK, LAW, REFERENCE, X0, trials=50, disturbance=NOISE).run()
    fig = result.plot()
    axes = panels(fig)
    assert len(axes) == 1 + 2 + 1  # error per trial, two outputs, one input: no empty panel
    for ax in axes:
        assert ax.get_lines(), ax.get_ylabel()
    err, angle, rate, torque = axes
    assert err.get_xscale() == "linear" and err.get_yscale() == "log"
    # the error per trial in degrees, as `ilc reproduce`'s table
    np.testing.assert_allclose(err.get_lines()[0].get_ydata(), result.max_abs_error[:, 0] * DEG, rtol=1e-15, atol=0)
    assert [t.get_text() for t in err.get_legend().get_texts()] == ["link angle (deg)", "link rate (deg/s)"]
    for ax, j, unit in ((angle, 0, "link angle (deg)"), (rate, 1, "link rate (deg/s)")):
        assert ax.get_xlabel() == "time (s)" and ax.get_ylabel() == unit
        ref = [ln for ln in ax.get_lines() if ln.get_label() == "reference"]
        assert len(ref) == 1
        np.testing.assert_allclose(ref[0].get_xdata(), np.arange(61) * 0.05, rtol=0, atol=1e-15)
        np.testing.assert_allclose(ref[0].get_ydata(), REFERENCE[j] * DEG, rtol=1e-15, atol=0)
        others = [ln for ln in ax.get_lines() if ln is not ref[0]]
        assert len(others) == 3 and all(ref[0].get_zorder() > ln.get_zorder() for ln in others)  # drawn on top
        np.testing.assert_allclose(others[-1].get_ydata(), result.y[-1, j] * DEG, rtol=1e-15, atol=0)
    assert torque.get_ylabel() == "motor torque (N m)" and torque.get_xlabel() == "time (s)"
    held = torque.get_lines()[-1]
    np.testing.assert_array_equal(held.get_ydata(), np.append(result.u[-1, 0], result.u[-1, 0, -1]))  # held to t(n)
    # the input row is as wide as the outputs' row: not a half-empty grid
    assert torque.get_position().width > 1.8 * angle.get_position().width


def test_long_runs_get_a_log_trial_axis():
    long = ilc.LearningRun(LINK, LAW, REFERENCE, X0, trials=300, disturbance=NOISE, keep_history=False).run()
    fig = long.plot()
    assert [ax.get_xscale() for ax in panels(fig)] == ["log"]  # metrics only: one panel, no empty ones
    assert panels(fig)[0].get_xlabel() == "trial"


def test_user_names_and_samples_without_dt():
    pend = ilc.ExpressionPlant(states=["theta", "omega"], inputs=["tau"], f=["theta + dt*omega", "omega - dt*sin(theta)"],
                               B=[["0"], ["dt"]], A=[["0", "1"]], dt=0.02)
    y_d = [[0.0, 0.1, 0.2, 0.1, 0.0]]
    fig = ilc.LearningRun(pend, ilc.LearningLaw([[25.0]]), y_d, [0.0, 0.0], trials=5).run().plot()
    _, out, inp = panels(fig)
    assert out.get_ylabel() == "omega" and inp.get_ylabel() == "tau" and out.get_xlabel() == "time (s)"
    np.testing.assert_allclose(out.get_lines()[-1].get_xdata(), np.arange(5) * 0.02, rtol=0, atol=1e-15)
    by_hand = ilc.CallablePlant(lambda x, k: 0.5 * x, lambda x, k: np.array([[1.0]]), lambda k: np.array([[1.0]]), 1, 1, 1)
    fig = ilc.LearningRun(by_hand, ilc.LearningLaw([[0.5]]), [[0.0, 1.0, 1.0]], [0.0], trials=3).run().plot()
    _, out, inp = panels(fig)
    assert out.get_xlabel() == "time (samples)" and out.get_ylabel() == "y1" and inp.get_ylabel() == "u1"
    np.testing.assert_array_equal(out.get_lines()[0].get_xdata(), [0.0, 1.0, 2.0])


def test_batch_figure_a_band_of_quantiles():
    batch = ilc.BatchRun(LINK, LAW, REFERENCE, X0, realizations=40, trials=150, disturbance=NOISE).run()
    fig = batch.plot(quantiles=[0.1, 0.5, 0.9])
    axes = panels(fig)
    assert len(axes) == 2
    for j, ax in enumerate(axes):
        assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
        assert ax.get_ylabel() == f"max_k |e_i(k)|, {('link angle (deg)', 'link rate (deg/s)')[j]}"
        band = [c for c in ax.collections if isinstance(c, PolyCollection)]
        assert len(band) == 1
        lo, mid, hi = np.quantile(batch.max_abs_error[:, :, j], [0.1, 0.5, 0.9], axis=0) * DEG
        verts = band[0].get_paths()[0].vertices  # (1, hi), the lower edge forward, the upper edge backward
        np.testing.assert_allclose(verts[1:151, 1], lo, rtol=1e-12, atol=0)
        np.testing.assert_allclose(verts[152:302, 1], hi[::-1], rtol=1e-12, atol=0)
        np.testing.assert_array_equal(verts[1:151, 0], np.arange(1, 151))
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        np.testing.assert_allclose(lines["0.5 quantile"].get_ydata(), mid, rtol=1e-12, atol=0)
        np.testing.assert_allclose(lines["maximum"].get_ydata(), batch.batch_max_abs_error[:, j] * DEG, rtol=1e-15, atol=0)
        assert np.all(lines["maximum"].get_ydata() >= hi * (1 - 1e-12))
    lean = ilc.BatchRun(LINK, LAW, REFERENCE, X0, realizations=4, trials=5, per_realization=False).run()
    ax = panels(lean.plot())[0]
    assert not ax.collections and [ln.get_label() for ln in ax.get_lines()] == ["maximum"]
    assert "maximum only" in ax.get_title()
    with pytest.raises(ilc.ParameterError, match=r"^quantiles: expected quantiles in \[0, 1\]"):
        batch.plot(quantiles=[0.5, 2.0])


def test_jupyter_display_renders_once_and_leaves_pyplot():
    pytest.importorskip("IPython")
    from IPython.core.formatters import DisplayFormatter

    result = ilc.LearningRun(LINK, LAW, REFERENCE, X0, trials=3).run()
    fig = result.plot()
    assert plt.fignum_exists(fig.number)
    shown = []
    import IPython.display

    real = IPython.display.display
    IPython.display.display = lambda obj, raw=False, **kw: shown.append(obj)
    try:
        data, _ = DisplayFormatter().format(fig)  # what Jupyter does with a cell's last value
    finally:
        IPython.display.display = real
    assert data == {} and len(shown) == 1 and shown[0]["image/png"][:8] == b"\x89PNG\r\n\x1a\n"
    assert not plt.fignum_exists(fig.number)  # so the inline backend does not show it again
