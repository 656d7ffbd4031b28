"""No silent wrong numbers in the analysis: a quantity computed over values that are not
finite is an error that names it (or is itself not finite), never a plausible number;
estimates meet their known bounds; norms do not overflow or underflow for finite errors;
reserved expression names; an unstable inversion is not called "NOT reachable"."""

import math
import re
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import ilc
from ilc import theory


def scalar_plant(f="0.5*x", B="1", A="1", **parameters):
    return ilc.ExpressionPlant(states=["x"], inputs=["u"], f=[f], B=[[B]], A=[[A]], parameters=parameters)


GAIN = ilc.LearningLaw([[0.5]])


# --------------------------------------------------------------------------- reductions


def test_constants_over_a_region_where_the_jacobian_is_nan_name_it():
    # sqrt(x) has a NaN derivative for x < 0: a maximum over the box used to drop it.
    plant = scalar_plant(f="sqrt(x)")
    with pytest.raises(ilc.ParameterError, match=r"c_f: the jacobian of f: not finite at k = 0 .*at x = \[-"):
        theory.proof_constants(plant, GAIN, np.ones((1, 6)), [1.0], region=([-1.0], [1.0]))


def test_constants_of_a_python_plant_that_overflows_later_name_the_step():
    # The case found: c_f came back as 9.0, the NaN dropped by a maximum.
    plant = ilc.CallablePlant(f=lambda x, k: 0.9 * x * (1e308 if k > 1 else 1.0) * 10, B=lambda x, k: np.array([[1.0]]),
                              A=lambda k: np.array([[1.0]]), state_dim=1, input_dim=1, output_dim=1)
    for region in (None, ([-1.0], [1.0])):
        with pytest.raises(ilc.ParameterError, match=r"plant f\(x, k\) at step k = 2: expected finite values"):
            theory.proof_constants(plant, GAIN, np.linspace(0.0, 1.0, 11)[None], [0.0], region=region)


def test_condition_over_a_region_wider_than_the_floating_point_range_is_refused():
    # hi - lo overflows: the sample points would be infinite (the SVD then panicked).
    with pytest.raises(ilc.ParameterError, match="wider than the floating-point range"):
        theory.condition_over_region(scalar_plant(B="1 + x"), GAIN, 5, [-1e308], [1e308])


def test_lifted_sigma_max_is_not_below_the_spectral_radius_when_the_products_overflow():
    plant = ilc.LinearTimeVarying(A=[[1e300, 1e300], [1e300, 1e300]], B=[[1.0], [0.0]], C=[[1.0, 0.0]])
    rep = theory.lifted_analysis(plant, GAIN, np.zeros((2, 11)), np.zeros((1, 10)))
    assert rep.spectral_radius == pytest.approx(0.5, abs=1e-15)
    # M = I - L P holds C F^j B = 2^(j-1) 1e300^j: ||M|| is far beyond 1.8e308 (it was 0.0).
    assert rep.sigma_max == math.inf and rep.peak_norm == math.inf
    assert np.all(rep.power_norms[1:] == math.inf)


def test_lifted_norms_reach_the_spectral_radius_bound_with_few_iterations():
    # ||M^j|| >= rho(M)^j; one Lanczos vector need not reach it, the report must.
    rng = np.random.default_rng(3)
    n = 40
    A = rng.normal(size=(n, 2, 2)) * 0.6
    plant = ilc.LinearTimeVarying(A=A, B=np.tile([[1.0], [0.3]], (n, 1, 1)), C=np.tile([[1.0, 0.0]], (n + 1, 1, 1)))
    rep = theory.lifted_analysis(plant, ilc.LearningLaw([[0.2]]), np.zeros((2, n + 1)), np.zeros((1, n)), max_power=8, iterations=1)
    powers = rep.spectral_radius ** np.arange(9)
    assert np.all(rep.power_norms >= powers * (1 - 1e-15))
    assert rep.sigma_max >= rep.spectral_radius


def test_an_inversion_whose_output_is_not_finite_names_it():
    # A(0) = inf and x(0) = 0: y(0) = inf * 0 = NaN, so the residual at k = 0 is NaN;
    # the largest residual used to skip it and come out finite.
    plant = scalar_plant(A="1 + exp(1000 - 1000*k)")
    with pytest.raises(ilc.ParameterError, match=r"output A\(k\) x\(k\) of the inverted trajectory is not finite at k = 0"):
        theory.invert_reference(plant, np.ones((1, 6)), [0.0])


def test_an_inversion_through_an_infinite_input_matrix_names_it():
    plant = scalar_plant(B="exp(200*k)")  # inf from k = 4 (e^800)
    with pytest.raises(ilc.ParameterError, match=r"A\(k\+1\) B\(x, k\): not finite at k = 4"):
        theory.invert_reference(plant, np.ones((1, 8)), [0.0])


# --------------------------------------------------------------------------- run metrics


@pytest.mark.parametrize("scale", [1e200, 1e-289, 1e-160])
@pytest.mark.parametrize("plant", ["single link", "linear"])
def test_run_norms_are_scaled(scale, plant):
    if plant == "single link":  # the fused kernel
        link = ilc.SingleLink()
        ref, x0 = link.reference(30)
        model, ref, x0 = link, ref * scale, x0 * scale
        law = ilc.LearningLaw([[2.0, 2.0]])
    else:  # the general engine
        model, law = ilc.LinearTimeVarying(A=[[0.9]], B=[[1.0]], C=[[1.0]]), GAIN
        ref, x0 = scale * np.linspace(1.0, 2.0, 31)[None], [0.0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = ilc.LearningRun(plant=model, law=law, reference=ref, x0=x0, trials=2, alpha=1.5).run()
    for i, e in enumerate(res.e):
        norms = np.linalg.norm(e / scale, axis=0) * scale  # numpy, scaled by hand
        assert res.sup_norm_error[i] == pytest.approx(norms.max(), rel=1e-14)
        assert res.alpha_norm_error[i] == pytest.approx((norms * 1.5 ** -np.arange(e.shape[1])).max(), rel=1e-14)
        assert res.error_norm[i] == pytest.approx(np.sqrt(np.sum((norms / scale) ** 2)) * scale, rel=1e-14)
        assert res.sup_norm_error[i] == pytest.approx(ilc.alpha_norm(e, 1.0), rel=1e-14)


def test_ordinary_run_norms_are_unchanged_bit_for_bit():
    link = ilc.SingleLink()
    ref, x0 = link.reference(60)
    res = ilc.LearningRun(plant=link, law=ilc.LearningLaw([[2.0, 2.0]]), reference=ref, x0=x0, trials=3).run()
    for i, e in enumerate(res.e):
        squares = e[0] * e[0] + e[1] * e[1]
        assert res.sup_norm_error[i] == math.sqrt(squares.max())


# --------------------------------------------------------------------------- expressions


@pytest.mark.parametrize("name", ["dt", "e", "pi", "k", "t"])
def test_reserved_names_are_refused_everywhere(name):
    with pytest.raises(ilc.ParameterError, match=f"'{name}' is reserved"):
        ilc.ExpressionPlant(states=["x"], inputs=["u"], f=["x"], B=[["1"]], A=[["1"]], parameters={name: 2.0})
    with pytest.raises(ilc.ParameterError, match=f"'{name}' is reserved"):
        ilc.ExpressionPlant(states=[name], inputs=["u"], f=["1"], B=[["1"]], A=[["1"]])


def test_dt_in_an_expression_is_the_plants_time_step():
    plant = ilc.ExpressionPlant(states=["x"], inputs=["u"], f=["x + dt"], B=[["0"]], A=[["1"]], dt=0.25)
    x, _ = plant.rollout([0.0], np.zeros((1, 4)))
    np.testing.assert_array_equal(x[0], [0.0, 0.25, 0.5, 0.75, 1.0])


# --------------------------------------------------------------------------- inversion


def non_minimum_phase(zero):
    # y = C x of x(k+1) = A x + B u, transfer (z - zero) / ((z - 0.5)(z - 0.3)), CB = 1.
    return ilc.LinearTimeVarying(A=[[0.8, -0.15], [1.0, 0.0]], B=[[1.0], [0.0]], C=[[1.0, -zero]])


@pytest.mark.parametrize("n", [60, 80, 120])
def test_an_unstable_inversion_is_not_called_unreachable(n):
    plant = non_minimum_phase(2.0)
    u = np.sin(0.3 * np.arange(n))[None]
    _, y = plant.rollout([0.0, 0.0], u)  # reachable by construction
    inv = theory.invert_reference(plant, y, [0.0, 0.0])
    # The inverse dynamics (I - B (CB)^-1 C) A = [[2, 0], [1, 0]]: a deviation doubles per step.
    assert 2.0 ** (n - 2) <= inv.amplification <= 2.0 ** (n + 1)
    assert inv.unstable
    if not inv.reachable():
        assert "undecided, the inversion is unstable" in inv.summary()
        assert "NOT reachable" not in inv.summary()
    else:  # a tiny residual, but u_d drifted: found at n = 80, u_d reached 8e4 for |u| <= 1
        assert "reachable; but the inversion is unstable" in inv.summary()
    report = theory.analyze(plant, ilc.LearningLaw([[0.5]]), y, [0.0, 0.0])
    assert "NOT reachable" not in "\n".join(report.lines())


def test_a_stable_inversion_keeps_its_verdicts():
    plant = non_minimum_phase(0.5)
    n = 60
    _, y = plant.rollout([0.0, 0.0], np.sin(0.3 * np.arange(n))[None])
    inv = theory.invert_reference(plant, y, [0.0, 0.0])
    assert inv.amplification <= 1.0 and not inv.unstable
    assert inv.reachable() and inv.summary().endswith("(reachable)")
    far = theory.invert_reference(ilc.LinearTimeVarying(A=[[0.5, 0.0], [0.0, 0.5]], B=[[1.0], [0.0]], C=np.eye(2)),
                                  np.ones((2, n + 1)), [1.0, 1.0])
    assert not far.unstable and far.summary().endswith("NOT reachable")


# --------------------------------------------------------------------------- property


# Which of f(x, k), B(x, k), A(k) each analysis reads (all of them for steps up to n).
READS = {
    "invert_reference": {"f", "B", "A"},
    "law_rest_point": {"f", "B", "A"},
    "condition_rho": {"B", "A"},
    "condition_over_region": {"B", "A"},
    "lifted_analysis": {"f", "B", "A"},
    "proof_constants": {"f", "B", "A"},
}


def call(name, plant, ref, x0, n):
    law = ilc.LearningLaw([[0.5]])
    states = np.zeros((1, n + 1))
    if name == "invert_reference":
        return theory.invert_reference(plant, ref, x0)
    if name == "law_rest_point":
        return theory.law_rest_point(plant, law, ref, x0)
    if name == "condition_rho":
        return theory.condition_rho(plant, law, states)
    if name == "condition_over_region":
        return theory.condition_over_region(plant, law, n, [-1.0], [1.0], samples=4)
    if name == "lifted_analysis":
        return theory.lifted_analysis(plant, law, states, np.zeros((1, n)), max_power=3, iterations=4)
    return theory.proof_constants(plant, law, ref, x0, region=([-1.0], [1.0]), samples=4)[0]


def numbers(result):
    """Every float a result holds (dataclass fields, arrays)."""
    out = []
    for value in vars(result).values():
        if isinstance(value, (float, np.floating)) and not isinstance(value, bool):
            out.append(float(value))
        elif isinstance(value, np.ndarray) and value.dtype.kind == "f":
            out += value.ravel().tolist()
    return out


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    where=st.sampled_from(["f", "B", "A"]),
    kind=st.sampled_from(["nan from k0 on", "inf at k0"]),
    k0=st.integers(1, 6),
    gain=st.floats(0.2, 2.0),
    name=st.sampled_from(sorted(READS)),
)
def test_a_non_finite_value_at_a_random_step_is_never_hidden(where, kind, k0, gain, name):
    # The injected term is 0 before step k0; from there NaN (0 * log of <= 0) or, at
    # k0 only, infinite (1 / 0^2).
    bad = f"0*log({k0} - k)" if kind == "nan from k0 on" else f"1/(k - {k0})**2"
    parts = {"f": "0.5*x", "B": f"{gain}", "A": "1"}
    # In f through x, so that f's Jacobian (what the lifted view reads) has it too.
    parts[where] = f"{parts[where]} + {'(1 + x)*' if where == 'f' else ''}({bad})"
    plant = scalar_plant(**parts)
    n = 8
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            out = call(name, plant, np.linspace(0.0, 1.0, n + 1)[None], [0.0], n)
        except ilc.IlcError as err:
            assert re.search(r"not finite|diverged|overflows", str(err)), f"{name}: {err}"
            return
    values = numbers(out)
    assert values, f"{name} returned no numbers"
    if where in READS[name]:
        assert not all(np.isfinite(values)), f"{name}: finite numbers over a non-finite {where} at k = {k0}: {out}"


def test_a_huge_initial_state_error_gives_finite_norms():
    # Reliability class 6: Disturbance(b_x0=1e308) returned sup_norm_error = inf; the
    # states stay finite (about 1e308), so the norms must too.
    link = ilc.SingleLink()
    ref, x0 = link.reference(30)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = ilc.LearningRun(link, ilc.LearningLaw([[2.0, 2.0]]), ref, x0, trials=3, disturbance=ilc.Disturbance(b_x0=1e308)).run()
    assert np.all(np.isfinite(res.sup_norm_error)) and np.all(res.sup_norm_error > 1e300)
    for i, e in enumerate(res.e):
        assert res.sup_norm_error[i] == pytest.approx(ilc.alpha_norm(e, 1.0), rel=1e-14)


@pytest.mark.parametrize("definition", ["builtin", "expression", "vectorized"])
def test_a_batch_whose_next_input_overflows_diverges_where_the_single_run_does(definition):
    # Reliability class 6: with L = 1e150 the single link's lane kernel returned an
    # infinite next_input from a 3-trial batch (it checked only the errors); every batch
    # kernel must stop where the single run stops: trial 2, k = 0, the next input.
    from ilc.plants import single_link_as

    link = ilc.SingleLink()
    ref, x0 = link.reference(30)
    plant = single_link_as(link, definition)
    law = ilc.LearningLaw([[1e150, 1e150]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(ilc.DivergenceError, match="the next input is not finite") as single:
            ilc.LearningRun(plant, law, ref, x0, trials=3).run()
        with pytest.raises(ilc.DivergenceError, match="next input") as batch:
            ilc.BatchRun(plant, law, ref, x0, realizations=11, trials=3).run()
        assert ilc.BatchRun(plant, law, ref, x0, realizations=11, trials=2).run().next_input.max() < np.inf
    assert (single.value.trial, single.value.step) == (2, 0)
    assert (batch.value.realization, batch.value.trial, batch.value.step, batch.value.completed) == (0, 2, 0, 2)


def test_inverting_reachable_references_of_one_input_two_output_plants():
    # Reliability item 9: a reachable reference of a 3-state, 1-input, 2-output linear
    # plant gave a u_d 0.079 away from the input that made it. The cause is the
    # step-by-step inversion's own instability: u_d(k) = (CB)^+ (y_d(k+1) - CA x_d(k))
    # runs the inverse dynamics (I - B (CB)^+ C) A, which can be unstable although the
    # plant (1 input, 2 outputs) has no zeros; round-off then grows by `amplification`.
    # Over 300 random plants: where the inversion is stable, u_d is the input to
    # round-off (magnified at most `amplification`-fold) and the reference is called reachable (relative to its size: an
    # open-loop unstable plant's reference of 1e9 was called "NOT reachable" for a
    # residual of 5e-7); where u_d is off, the inversion says it is unstable.
    rng = np.random.default_rng(0)
    stable = unstable = 0
    for _ in range(300):
        plant = ilc.LinearTimeVarying(0.6 * rng.normal(size=(3, 3)), rng.normal(size=(3, 1)), rng.normal(size=(2, 3)))
        u, x0 = rng.normal(size=(1, 20)), rng.normal(size=3)
        _, y = plant.rollout(x0, u)
        inv = theory.invert_reference(plant, y, x0)
        assert inv.reference_scale == np.abs(y).max()
        gap = np.abs(inv.u - u).max()
        if inv.unstable:
            unstable += 1
            assert "unstable" in inv.summary()
        else:
            stable += 1
            # round-off (1e-16 relative, a few per step) magnified by at most `amplification`
            assert gap <= 1e-14 * max(1.0, inv.amplification) * max(1.0, inv.reference_scale), (gap, inv)
            assert inv.reachable() and inv.summary().endswith("(reachable)")
    assert stable > 200 and unstable > 10  # both kinds were met


def test_lifted_analysis_of_a_block_near_the_identity_returns():
    # Adversarial run: I - L A B within 1e-10 of the identity made nalgebra's Schur
    # iteration loop for good (no limit, no Ctrl-C). The limited iteration falls back
    # to exact rearrangements; the radius is numpy's to round-off.
    import threading

    plant = ilc.LinearTimeVarying(
        A=[[-0.0794856, -0.062967, -0.0646062], [-0.0502158, 0.1737072, -0.2861046], [0.4456086, -0.130122, -0.3834144]],
        B=[[0.4743276, -0.397314, -0.5661216], [-0.3535074, -0.4366992, 0.0648348], [0.4334394, 0.0442656, -0.5129802]],
        C=[[-0.439998, -0.970802, 0.800291], [-0.056842, -0.243357, -0.561861], [-0.056447, 0.541641, 0.998243]])
    law = ilc.LearningLaw([[5.16985e-11, 6.61817e-11, 9.6602e-12], [-2.44695e-11, 7.9502e-11, -8.70487e-11],
                           [-1.27753e-11, 1.7482e-11, -7.30502e-11]])
    inv = theory.invert_reference(plant, [[-0.3403, -0.7945], [-0.8382, 0.7605], [0.1, 0.2]], [-0.255428, -0.190409, 0.4213185])
    out = []
    worker = threading.Thread(target=lambda: out.append(theory.lifted_analysis(plant, law, inv.x, inv.u, max_power=5)), daemon=True)
    worker.start()
    worker.join(60)
    assert not worker.is_alive(), "lifted_analysis did not return"
    block = np.eye(3) - np.asarray(law.learning_gain) @ np.asarray(plant.C) @ np.asarray(plant.B)
    assert out[0].spectral_radius == pytest.approx(np.abs(np.linalg.eigvals(block)).max(), abs=1e-14)
    assert out[0].sigma_max >= out[0].spectral_radius


def test_the_predicted_transient_of_a_huge_gain_is_inf_past_the_range_never_nan():
    # Adversarial run: with L = 1e150, ||M^j du0|| overflowed at j = 3 and the next
    # product gave NaN. The iterate is now kept in range by exact powers of two: the
    # norms are numpy's (M / 1e150 to stay in range, scaled back), inf only beyond f64.
    plant = ilc.LinearTimeVarying([[0.5]], [[1.0]], [[1.0]])
    n, gain = 4, 1e150
    law = ilc.LearningLaw([[gain]])
    x, u = np.zeros((1, n + 1)), np.zeros((1, n))
    du0 = np.array([[1.0, -0.5, 0.25, 2.0]])
    rep = theory.lifted_analysis(plant, law, x, u, max_power=6, initial_input_error=du0)
    lifted = np.array([[0.5 ** (k - i) if i <= k else 0.0 for i in range(n)] for k in range(n)])  # y(k+1) from u(i)
    scaled = (np.eye(n) - gain * lifted) / gain
    v, expected = du0[0].copy(), [np.linalg.norm(du0)]
    for j in range(1, 7):
        v = scaled @ v
        log10 = np.log10(np.linalg.norm(v)) + 150 * j
        expected.append(10.0 ** log10 if log10 < 308 else np.inf)
    assert not np.isnan(rep.predicted_input_error).any()
    np.testing.assert_allclose(rep.predicted_input_error[:3], expected[:3], rtol=1e-13)
    assert np.all(np.isinf(rep.predicted_input_error[3:])) and np.all(np.isinf(expected[3:]))
