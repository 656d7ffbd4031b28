"""Law (3) designs (ilc.design.p_gain) for the paper's single link, the two-link arm and a
linear benchmark, each run and measured: the table of docs/design.md.

    python examples/designs.py
"""

import numpy as np

import ilc
from ilc import design


def cases():
    link = ilc.SingleLink()
    yd, xd0 = link.reference(60)
    yield "single link (paper)", "rho-optimal", design.p_gain(link, yd, xd0)

    arm = ilc.TwoLinkArm()
    n = 60
    torque = np.vstack([np.interp(np.arange(n), [0, n], [8.0, 6.0]), np.full(n, 1.0)])
    _, target = arm.rollout(np.zeros(4), torque)
    box = dict(lower=target.min(axis=1) - 0.2, upper=target.max(axis=1) + 0.2, samples=64)
    yield "two-link arm", "rho-optimal", design.p_gain(arm, target, np.zeros(4), **box)
    yield "two-link arm", "max_transient 10", design.p_gain(arm, target, np.zeros(4), max_transient=10.0, **box)

    dt = 0.05
    osc = ilc.LinearTimeVarying(A=[[1.0, dt], [-4.0 * dt, 1 - 0.2 * dt]], B=[[0.0], [dt]], C=[[1.0, 0.0], [0.0, 1.0]])
    k = np.arange(200)
    _, wave = osc.rollout(np.zeros(2), (np.sin(0.05 * k) * (1 - np.cos(0.05 * k)))[None, :])
    yield "linear oscillator", "rho-optimal", design.p_gain(osc, wave, np.zeros(2), max_power=40)
    yield "linear oscillator", "max_transient 2", design.p_gain(osc, wave, np.zeros(2), max_transient=2.0, max_power=200)


def rows():
    for plant, how, d in cases():
        c = d.check()
        peak = "-" if c.predicted_input_error is None else f"{c.predicted_input_error.max():.3g}"
        def rate(v):
            return "-" if v is None else f"{v:.3g}"

        yield (plant, how, f"{d.rho:.3g}", f"{c.measured_rho:.3g}", peak, f"{c.measured_input_error.max():.3g}",
               rate(c.predicted_rate), rate(c.measured_rate) + (f" (diverged in trial {c.diverged})" if c.diverged is not None else ""))


def main():
    head = ("plant", "design", "rho predicted", "rho measured", "transient predicted", "transient measured",
            "rate predicted", "rate measured")
    print("| " + " | ".join(head) + " |")
    print("| " + " | ".join("---" for _ in head) + " |")
    for row in rows():
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
