//! Bad input returns `Err(IlcError::...)` with the right variant and argument name; it
//! never panics (a panic fails the test).

use ilc_core::nalgebra::DMatrix;
use ilc_core::plants::{LinearTimeVarying, MatrixSequence, SingleLink, SingleLinkParams, TwoLinkArm, TwoLinkArmParams};
use ilc_core::PType;
use ilc_core::{
    alpha_norm, condition_rho, learn, link_angle_reference, rollout, single_link_reference, sup_norm, update, Disturbance, IlcError, LearningGain,
    LearningSetup, Noise, Plant, RunOptions,
};
use std::sync::Arc;

#[track_caller]
fn dimension<T: std::fmt::Debug>(r: Result<T, IlcError>, name: &str) {
    match r {
        Err(IlcError::DimensionMismatch { what, .. }) if what == name => {}
        other => panic!("expected DimensionMismatch for {name:?}, got {other:?}"),
    }
}

#[track_caller]
fn invalid<T: std::fmt::Debug>(r: Result<T, IlcError>, name: &str) {
    match r {
        Err(IlcError::InvalidParameter { what, .. }) if what == name => {}
        other => panic!("expected InvalidParameter for {name:?}, got {other:?}"),
    }
}

fn link() -> SingleLink {
    SingleLink::new(SingleLinkParams::REPRODUCTION).unwrap()
}

fn gain_22() -> LearningGain {
    LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0]))
}

fn link_setup(n: usize) -> LearningSetup {
    let plant = link();
    let (reference, x0) = single_link_reference(&plant, n, 1.0).unwrap();
    LearningSetup {
        reference,
        x0: x0.to_vec(),
        u0: vec![0.0; n],
        law: Arc::new(PType::new(gain_22())),
        disturbance: Disturbance::default(),
        region: None,
    }
}

const OPTS: RunOptions = RunOptions { trials: 3, keep_history: false, alpha: 1.0 };

/// A three-step linear time-varying plant (p = 3, r = 2, m = 2).
fn ltv(steps: usize) -> LinearTimeVarying {
    LinearTimeVarying::new(
        MatrixSequence::PerStep(vec![DMatrix::identity(3, 3) * 0.5; steps]),
        MatrixSequence::PerStep(vec![DMatrix::from_element(3, 2, 1.0); steps]),
        MatrixSequence::PerStep(vec![DMatrix::from_row_slice(2, 3, &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]); steps + 1]),
    )
    .unwrap()
}

#[test]
fn rollout_rejects_wrong_lengths_and_non_finite_values() {
    let plant = link();
    let n = 5;
    let (x0, u) = ([0.0, 0.0], vec![0.1; n]);
    let (mut x, mut y) = (vec![0.0; 2 * (n + 1)], vec![0.0; 2 * (n + 1)]);
    let (w, v) = (vec![0.0; 2 * n], vec![0.0; 2 * (n + 1)]);
    assert!(rollout(&plant, &x0, &u, Some(&w), Some(&v), &mut x, &mut y).is_ok());
    dimension(rollout(&plant, &[0.0], &u, None, None, &mut x, &mut y), "x0");
    dimension(rollout(&plant, &x0, &u, None, None, &mut x[1..], &mut y), "x");
    dimension(rollout(&plant, &x0, &u, None, None, &mut x, &mut [0.0; 3]), "y");
    dimension(rollout(&plant, &x0, &u, Some(&w[1..]), None, &mut x, &mut y), "w");
    dimension(rollout(&plant, &x0, &u, None, Some(&v[..2 * n]), &mut x, &mut y), "v");
    // An input that is not a whole number of r-vectors.
    let arm = TwoLinkArm::new(TwoLinkArmParams::DEFAULT).unwrap();
    let (mut xa, mut ya) = (vec![0.0; 4 * 3], vec![0.0; 4 * 3]);
    dimension(rollout(&arm, &[0.0; 4], &[1.0; 5], None, None, &mut xa, &mut ya), "u");
    // No steps at all.
    invalid(rollout(&plant, &x0, &[], None, None, &mut x[..2], &mut y[..2]), "horizon");

    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        invalid(rollout(&plant, &[bad, 0.0], &u, None, None, &mut x, &mut y), "x0");
        let mut ub = u.clone();
        ub[3] = bad;
        invalid(rollout(&plant, &x0, &ub, None, None, &mut x, &mut y), "u");
        let mut wb = w.clone();
        wb[7] = bad;
        invalid(rollout(&plant, &x0, &u, Some(&wb), None, &mut x, &mut y), "w");
        let mut vb = v.clone();
        vb[0] = bad;
        invalid(rollout(&plant, &x0, &u, None, Some(&vb), &mut x, &mut y), "v");
    }
}

#[test]
fn horizon_longer_than_a_time_varying_sequence_is_refused() {
    let plant = ltv(3);
    assert_eq!(plant.max_horizon(), Some(3));
    let (mut x, mut y) = (vec![0.0; 3 * 5], vec![0.0; 2 * 5]);
    assert!(rollout(&plant, &[1.0; 3], &[0.0; 6], None, None, &mut x[..12], &mut y[..8]).is_ok());
    invalid(rollout(&plant, &[1.0; 3], &[0.0; 8], None, None, &mut x, &mut y), "horizon");

    let gain = LearningGain::Constant(DMatrix::from_element(2, 2, 0.1));
    let setup = |n: usize| LearningSetup {
        reference: vec![0.0; 2 * (n + 1)],
        x0: vec![0.0; 3],
        u0: vec![0.0; 2 * n],
        law: Arc::new(PType::new(gain.clone())),
        disturbance: Disturbance::default(),
        region: None,
    };
    assert!(learn(&plant, &setup(3), &OPTS).is_ok());
    invalid(learn(&plant, &setup(4), &OPTS), "horizon");
    assert!(condition_rho(&plant, &gain, &[0.0; 3 * 3], 3).is_ok());
    invalid(condition_rho(&plant, &gain, &[0.0; 3 * 4], 4), "horizon");
    invalid(condition_rho(&plant, &gain, &[], 0), "horizon");
}

#[test]
fn update_rejects_bad_gains_lengths_and_values() {
    let mut u = vec![0.0; 4];
    let e = vec![0.0; 10];
    assert!(update(&gain_22(), &mut u, &e).is_ok());
    dimension(update(&gain_22(), &mut u, &e[..9]), "e");
    let arm_gain = LearningGain::Constant(DMatrix::zeros(2, 4));
    dimension(update(&arm_gain, &mut [0.0; 3], &[0.0; 8]), "u");
    dimension(update(&LearningGain::Constant(DMatrix::zeros(0, 2)), &mut u, &e), "u");
    // A time-varying gain needs exactly n matrices of one shape.
    let tv = |k: usize| LearningGain::TimeVarying(vec![DMatrix::from_element(1, 2, 1.0); k]);
    assert!(update(&tv(4), &mut u, &e).is_ok());
    dimension(update(&tv(3), &mut u, &e), "learning_gain (number of steps)");
    dimension(update(&tv(5), &mut u, &e), "learning_gain (number of steps)");
    let mixed = LearningGain::TimeVarying(vec![DMatrix::zeros(1, 2), DMatrix::zeros(1, 2), DMatrix::zeros(2, 2), DMatrix::zeros(1, 2)]);
    dimension(update(&mixed, &mut u, &e), "learning_gain");
    // An empty time-varying gain (a Python (0, r, m) array): this used to panic.
    invalid(update(&LearningGain::TimeVarying(vec![]), &mut u, &e), "learning_gain");
    invalid(update(&LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[f64::NAN, 1.0])), &mut u, &e), "learning_gain");
    let mut ub = u.clone();
    ub[2] = f64::NAN;
    invalid(update(&gain_22(), &mut ub, &e), "u");
    let mut eb = e.clone();
    eb[9] = f64::INFINITY;
    invalid(update(&gain_22(), &mut u, &eb), "e");
    assert_eq!(u, vec![0.0; 4], "a refused update leaves u alone");
}

#[test]
fn learn_rejects_bad_setups_and_options() {
    let plant = link();
    let n = 10;
    let good = link_setup(n);
    assert!(learn(&plant, &good, &OPTS).is_ok());

    invalid(learn(&plant, &good, &RunOptions { trials: 0, ..OPTS }), "trials");
    for alpha in [0.5, 0.999_999, -1.0, f64::NAN, f64::INFINITY] {
        invalid(learn(&plant, &good, &RunOptions { alpha, ..OPTS }), "alpha");
    }
    let with = |f: &dyn Fn(&mut LearningSetup)| {
        let mut s = good.clone();
        f(&mut s);
        learn(&plant, &s, &OPTS)
    };
    dimension(with(&|s| s.reference.truncate(2 * n + 1)), "reference");
    dimension(with(&|s| s.reference.truncate(2)), "reference");
    dimension(with(&|s| s.x0.push(0.0)), "x0");
    dimension(with(&|s| s.u0.pop().map(|_| ()).unwrap()), "u0");
    dimension(with(&|s| s.law = Arc::new(PType::new(LearningGain::Constant(DMatrix::zeros(2, 1))))), "learning_gain");
    dimension(
        with(&|s| s.law = Arc::new(PType::new(LearningGain::TimeVarying(vec![DMatrix::zeros(1, 2); n - 1])))),
        "learning_gain (number of steps)",
    );
    invalid(with(&|s| s.reference[5] = f64::NAN), "reference");
    invalid(with(&|s| s.x0[1] = f64::INFINITY), "x0");
    invalid(with(&|s| s.u0[0] = f64::NAN), "u0");
    invalid(with(&|s| s.law = Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, f64::NAN]))))), "learning_gain");
    // Disturbances: bad radii, given values of the wrong size or not finite.
    invalid(with(&|s| s.disturbance = Disturbance::uniform(-1e-3, 0.0, 0.0, 0)), "w");
    invalid(with(&|s| s.disturbance = Disturbance::uniform(0.0, f64::NAN, 0.0, 0)), "v");
    invalid(with(&|s| s.disturbance = Disturbance::uniform(0.0, 0.0, f64::INFINITY, 0)), "x0_error");
    let given = |values: Vec<f64>, per_trial: bool| Noise::Given { values, per_trial };
    dimension(with(&|s| s.disturbance.w = given(vec![0.0; 2 * n + 1], false)), "w");
    dimension(with(&|s| s.disturbance.w = given(vec![0.0; 2 * n], true)), "w");
    assert!(with(&|s| s.disturbance.w = given(vec![0.0; 3 * 2 * n], true)).is_ok());
    dimension(with(&|s| s.disturbance.v = given(vec![0.0; 2 * n], false)), "v");
    dimension(with(&|s| s.disturbance.x0 = given(vec![0.0; 3], false)), "x0_error");
    invalid(with(&|s| s.disturbance.v = given(vec![f64::NAN; 2 * (n + 1)], false)), "v");
}

#[test]
fn divergence_is_an_error_not_a_panic() {
    // |1 - 1000 dt/(nJ)| ~ 293: every trial multiplies the error by ~293 until it overflows.
    let plant = link();
    let mut setup = link_setup(20);
    setup.law = Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[0.0, 1000.0]))));
    match learn(&plant, &setup, &RunOptions { trials: 1000, ..OPTS }) {
        Err(IlcError::Divergence { trial, completed, .. }) => {
            assert_eq!(trial, completed);
            assert!(trial > 1 && trial < 1000, "diverged at trial {trial}");
        }
        other => panic!("expected Divergence, got {other:?}"),
    }
}

#[test]
fn norms_and_condition_reject_bad_arguments() {
    let z = [1.0; 6];
    for alpha in [0.9, 0.0, -2.0, f64::NAN, f64::INFINITY] {
        invalid(alpha_norm(&z, 2, alpha), "alpha");
    }
    dimension(alpha_norm(&z, 4, 1.0), "sequence");
    dimension(alpha_norm(&z, 0, 1.0), "sequence");
    dimension(sup_norm(&z, 5), "sequence");

    let plant = link();
    let n = 4;
    assert!(condition_rho(&plant, &gain_22(), &[0.0; 2 * 4], n).is_ok());
    assert!(condition_rho(&plant, &gain_22(), &[0.0; 2 * 5], n).is_ok());
    dimension(condition_rho(&plant, &gain_22(), &[0.0; 2 * 3], n), "states");
    dimension(condition_rho(&plant, &gain_22(), &[0.0; 2 * 6], n), "states");
    invalid(condition_rho(&plant, &gain_22(), &[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], n), "states");
    dimension(condition_rho(&plant, &LearningGain::Constant(DMatrix::zeros(1, 3)), &[0.0; 8], n), "learning_gain");
    dimension(condition_rho(&plant, &LearningGain::TimeVarying(vec![]), &[0.0; 8], n), "learning_gain (number of steps)");
}

#[test]
fn bad_plant_parameters_are_refused() {
    let ok = SingleLinkParams::REPRODUCTION;
    let single = |f: &dyn Fn(&mut SingleLinkParams)| {
        let mut p = ok;
        f(&mut p);
        SingleLink::new(p)
    };
    invalid(single(&|p| p.dt = -0.05), "dt");
    invalid(single(&|p| p.dt = 0.0), "dt");
    invalid(single(&|p| p.dt = f64::NAN), "dt");
    invalid(single(&|p| p.n = 0.0), "n");
    invalid(single(&|p| p.n = -10.0), "n");
    invalid(single(&|p| p.jm = -0.1), "Jm");
    invalid(single(&|p| p.jl = f64::INFINITY), "Jl");
    invalid(single(&|p| p.bm = -1.0), "Bm");
    invalid(single(&|p| p.bl = f64::NAN), "Bl");
    invalid(single(&|p| p.mass = -2.0), "M");
    invalid(single(&|p| p.gravity = -9.81), "g");
    invalid(single(&|p| p.length = -0.25), "l");
    invalid(single(&|p| (p.jm, p.jl) = (0.0, 0.0)), "Jm + Jl/n^2");
    assert!(single(&|p| (p.bm, p.bl, p.mass) = (0.0, 0.0, 0.0)).is_ok());

    let arm = |f: &dyn Fn(&mut TwoLinkArmParams)| {
        let mut p = TwoLinkArmParams::DEFAULT;
        f(&mut p);
        TwoLinkArm::new(p)
    };
    invalid(arm(&|p| p.dt = -0.01), "dt");
    invalid(arm(&|p| p.m1 = -1.0), "m1");
    invalid(arm(&|p| p.lc2 = f64::NAN), "lc2");
    invalid(arm(&|p| p.damping2 = -0.5), "damping2");
    invalid(arm(&|p| p.gravity = f64::INFINITY), "g");
    // A point mass at the tip of link 2 with no inertia of its own: M(q) is singular
    // (a1 a3 - a3^2 - a2^2 = 0 at q2 = 0).
    invalid(arm(&|p| (p.inertia1, p.inertia2, p.m1, p.lc1) = (0.0, 0.0, 0.0, 0.0)), "inertia matrix determinant (min over q2)");

    // Linear time-varying: shapes, emptiness, finiteness.
    let m = |r: usize, c: usize| DMatrix::<f64>::from_element(r, c, 0.5);
    let c = MatrixSequence::Constant;
    dimension(LinearTimeVarying::new(c(m(3, 2)), c(m(3, 1)), c(m(1, 3))), "A");
    dimension(LinearTimeVarying::new(c(m(0, 0)), c(m(0, 1)), c(m(1, 0))), "A");
    dimension(LinearTimeVarying::new(c(m(3, 3)), c(m(2, 1)), c(m(1, 3))), "B");
    dimension(LinearTimeVarying::new(c(m(3, 3)), c(m(3, 0)), c(m(1, 3))), "B");
    dimension(LinearTimeVarying::new(c(m(3, 3)), c(m(3, 1)), c(m(1, 2))), "C");
    dimension(LinearTimeVarying::new(c(m(3, 3)), c(m(3, 1)), c(m(0, 3))), "C");
    dimension(LinearTimeVarying::new(MatrixSequence::PerStep(vec![m(3, 3), m(3, 3), m(3, 2)]), c(m(3, 1)), c(m(1, 3))), "A");
    invalid(LinearTimeVarying::new(MatrixSequence::PerStep(vec![]), c(m(3, 1)), c(m(1, 3))), "A");
    invalid(LinearTimeVarying::new(c(m(3, 3)), c(m(3, 1)), MatrixSequence::PerStep(vec![])), "C");
    let mut nan = m(3, 1);
    nan[(2, 0)] = f64::NAN;
    invalid(LinearTimeVarying::new(c(m(3, 3)), MatrixSequence::PerStep(vec![m(3, 1), nan]), c(m(1, 3))), "B");

    // References.
    invalid(link_angle_reference(-0.05, 60, 1.0), "dt");
    invalid(link_angle_reference(0.05, 0, 1.0), "horizon");
    invalid(link_angle_reference(0.05, 60, f64::NAN), "final_angle");
    invalid(single_link_reference(&link(), 0, 1.0), "horizon");
}

/// A user-written plant that declares a zero dimension.
struct Degenerate {
    p: usize,
    r: usize,
    m: usize,
}

impl Plant for Degenerate {
    fn state_dim(&self) -> usize {
        self.p
    }
    fn input_dim(&self) -> usize {
        self.r
    }
    fn output_dim(&self) -> usize {
        self.m
    }
    fn step(&self, _k: usize, x: &[f64], _u: &[f64], x_next: &mut [f64]) {
        x_next.copy_from_slice(x);
    }
    fn output(&self, _k: usize, _x: &[f64], y: &mut [f64]) {
        y.fill(0.0);
    }
    fn input_matrix(&self, _k: usize, _x: &[f64], out: &mut DMatrix<f64>) {
        out.fill(1.0);
    }
    fn output_matrix(&self, _k: usize, out: &mut DMatrix<f64>) {
        out.fill(1.0);
    }
}

#[test]
fn plants_with_a_zero_dimension_are_refused() {
    // These used to divide by zero (r = 0 in rollout, m = 0 in learn) or hand
    // chunks_exact a zero size (p = 0 with random noise).
    for (p, r, m) in [(1, 0, 1), (1, 1, 0), (0, 1, 1)] {
        let plant = Degenerate { p, r, m };
        let (mut x, mut y) = (vec![0.0; 4], vec![0.0; 4]);
        dimension(rollout(&plant, &vec![0.0; p], &[0.0; 3], None, None, &mut x, &mut y), "plant");
        let setup = LearningSetup {
            reference: vec![0.0; 4],
            x0: vec![0.0; p],
            u0: vec![0.0; 3 * r],
            law: Arc::new(PType::new(LearningGain::Constant(DMatrix::zeros(r, m)))),
            disturbance: Disturbance::uniform(1e-3, 1e-3, 1e-3, 0),
            region: None,
        };
        dimension(learn(&plant, &setup, &OPTS), "plant");
        dimension(condition_rho(&plant, &LearningGain::Constant(DMatrix::zeros(r, m)), &[0.0; 4], 3), "plant");
    }
}

#[test]
fn no_length_combination_panics() {
    // A sweep over small, mostly wrong, lengths: every call returns, Ok or Err.
    let plant = link();
    let arm = TwoLinkArm::new(TwoLinkArmParams::DEFAULT).unwrap();
    let lti = ltv(3);
    for lu in 0..9 {
        for lx in [0, 1, 2, 3, 7, 8, 9, 12, 16, 24] {
            let u = vec![0.1; lu];
            let x0 = vec![0.0; lx.min(4)];
            let (mut x, mut y) = (vec![0.0; lx], vec![0.0; lx]);
            let _ = rollout(&plant, &x0, &u, None, None, &mut x, &mut y);
            let _ = rollout(&arm, &x0, &u, Some(&u), Some(&u), &mut x, &mut y);
            let _ = rollout(&lti, &x0, &u, None, Some(&x), &mut x.clone(), &mut y);
            let mut uu = u.clone();
            let _ = update(&gain_22(), &mut uu, &x);
            let _ = update(&LearningGain::TimeVarying(vec![DMatrix::zeros(2, 4); lx]), &mut uu, &x);
            let _ = alpha_norm(&u, lx, 1.5);
            let _ = condition_rho(&arm, &LearningGain::Constant(DMatrix::zeros(2, 4)), &x, lu);
            let setup = LearningSetup {
                reference: x.clone(),
                x0: x0.clone(),
                u0: u.clone(),
                law: Arc::new(PType::new(LearningGain::TimeVarying(vec![DMatrix::zeros(2, 2); lu]))),
                disturbance: Disturbance::uniform(1e-3, 1e-3, 1e-3, 1),
                region: None,
            };
            let _ = learn(&lti, &setup, &OPTS);
            let _ = learn(&plant, &setup, &OPTS);
        }
    }
}
