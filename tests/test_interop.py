"""python-control interop: TimeResponseData into TrialByTrial.record and out of
LearningResult.to_timeresponse / TrialByTrial.to_timeresponse, checked against a plain
numpy simulation of the same system."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import ilc  # noqa: E402

control = pytest.importorskip("control")

DT = 0.1
A = np.array([[1.0, DT], [0.0, 0.9]])
B = np.array([[0.0], [DT]])
C = np.array([[0.0, 1.0]])
N = 30
T = np.arange(N + 1) * DT
REFERENCE = np.sin(np.pi * np.arange(N + 1) / N)[None, :] * 0.5  # y_d(0) = 0 = C x0
LAW = ilc.LearningLaw([[5.0]])  # |1 - L C B| = 0.5


def machine():
    return control.ss(A, B, C, 0, dt=DT, inputs=["force"], outputs=["speed"], states=["position", "velocity"])


def numpy_trial(u):
    """x(k+1) = A x + B u, y = C x, from x = 0, by hand."""
    x = np.zeros((2, N + 1))
    for k in range(N):
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k]
    return x, C @ x


def test_record_takes_a_timeresponse_and_exports_it_back():
    sys = machine()
    learner = ilc.TrialByTrial(LAW, REFERENCE)
    applied = []
    for _ in range(50):
        u = learner.input
        applied.append(u)
        resp = control.input_output_response(sys, T, np.hstack([u, u[:, -1:]]), X0=[0.0, 0.0])
        learner.record(resp)  # failed before with "inhomogeneous shape"
    out = learner.to_timeresponse(5)
    assert isinstance(out, control.TimeResponseData)
    _, y_np = numpy_trial(applied[5])
    np.testing.assert_allclose(out.y[0], y_np[0], rtol=0, atol=1e-14)
    np.testing.assert_array_equal(out.u[:, :N], applied[5])
    np.testing.assert_array_equal(out.u[:, N], applied[5][:, -1])  # u(n) holds u(n-1)
    np.testing.assert_array_equal(out.time, T)
    assert out.output_labels == ["speed"] and out.input_labels == ["force"]
    # the learning itself: law (3) by hand, u_{i+1}(k) = u_i(k) + L e_i(k+1)
    e = REFERENCE - y_np
    np.testing.assert_allclose(applied[6], applied[5] + 5.0 * e[:, 1:], rtol=0, atol=1e-14)
    assert learner.max_abs_error[-1, 0] < 1e-4 * learner.max_abs_error[0, 0]  # it learned (after a transient)

    cplt = out.plot()  # python-control's own plot of the exported trial
    fig = cplt.figure
    lines = [ln for ax in fig.axes for ln in ax.get_lines()]
    np.testing.assert_allclose(lines[0].get_ydata(), y_np[0], rtol=0, atol=1e-14)
    labels = " ".join(ax.get_ylabel() for ax in fig.axes)
    assert "speed" in labels and "force" in labels
    plt.close(fig)


def test_learning_result_to_timeresponse_matches_numpy_and_the_learner():
    plant = ilc.from_control(machine())
    assert plant.dt == DT  # kept from the system: time in seconds
    result = ilc.LearningRun(plant, LAW, REFERENCE, [0.0, 0.0], trials=12).run()
    np.testing.assert_array_equal(result.time, np.arange(N + 1) * DT)
    resp = result.to_timeresponse(5)
    x_np, y_np = numpy_trial(result.u[5])
    np.testing.assert_allclose(resp.x, x_np, rtol=0, atol=1e-14)
    np.testing.assert_allclose(resp.y, y_np, rtol=0, atol=1e-14)
    assert resp.u.shape == (1, N + 1) and resp.x.shape == (2, N + 1) and resp.y.shape == (1, N + 1)
    np.testing.assert_array_equal(resp.u[:, -1], result.u[5][:, -1])
    assert resp.state_labels == ["position", "velocity"] and resp.input_labels == ["force"] and resp.output_labels == ["speed"]
    # the run's trial 5 is the same as the learner's on the python-control simulation
    learner = ilc.TrialByTrial(LAW, REFERENCE)
    for _ in range(6):
        u = learner.input
        learner.record(control.input_output_response(machine(), T, np.hstack([u, u[:, -1:]]), X0=[0.0, 0.0]))
    np.testing.assert_allclose(learner.to_timeresponse(5).u, resp.u, rtol=0, atol=1e-13)
    # python-control computes the same response from the exported input
    again = control.input_output_response(machine(), resp.time, resp.u, X0=[0.0, 0.0])
    np.testing.assert_allclose(again.y, resp.y, rtol=0, atol=1e-14)


def test_signal_names_of_the_plant_label_the_response():
    link = ilc.SingleLink()
    reference, x0 = link.reference(horizon=20)
    result = ilc.LearningRun(link, ilc.LearningLaw([[2.0, 2.0]]), reference, x0, trials=3).run()
    resp = result.to_timeresponse(-1)
    assert resp.output_labels == ["link angle (rad)", "link rate (rad/s)"]
    assert resp.input_labels == ["motor torque (N m)"] and resp.state_labels == ["motor angle (rad)", "motor rate (rad/s)"]
    np.testing.assert_allclose(resp.time, np.arange(21) * 0.05, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(resp.y, result.y[-1])
    pend = ilc.ExpressionPlant(states=["theta", "omega"], inputs=["tau"], f=["theta + dt*omega", "omega - dt*sin(theta)"],
                               B=[["0"], ["dt"]], A=[["0", "1"]], dt=0.02)
    res = ilc.LearningRun(pend, ilc.LearningLaw([[25.0]]), [[0.0, 0.1, 0.2, 0.1, 0.0]], [0.0, 0.0], trials=2).run()
    r2 = res.to_timeresponse(0)
    assert r2.state_labels == ["theta", "omega"] and r2.input_labels == ["tau"] and r2.output_labels == ["omega"]


def test_timeresponse_errors_name_the_argument():
    learner = ilc.TrialByTrial(LAW, REFERENCE)
    short = control.input_output_response(machine(), T[:-1], np.zeros(N), X0=[0.0, 0.0])
    with pytest.raises(ilc.DimensionError, match=r"^y: the TimeResponseData has 30 time points, the reference n\+1 = 31"):
        learner.record(short)
    with pytest.raises(ilc.ParameterError, match="^trial: no trial has been recorded yet"):
        learner.to_timeresponse()
    lean = ilc.LearningRun(ilc.from_control(machine()), LAW, REFERENCE, [0.0, 0.0], trials=2, keep_history=False).run()
    with pytest.raises(ilc.ParameterError, match="^keep_history"):
        lean.to_timeresponse(0)
    full = ilc.LearningRun(ilc.from_control(machine()), LAW, REFERENCE, [0.0, 0.0], trials=2).run()
    with pytest.raises(ilc.ParameterError, match=r"^trial: trial 2 is outside 0..1"):
        full.to_timeresponse(2)
