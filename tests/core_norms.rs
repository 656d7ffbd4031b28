//! The alpha-norm and sup-norm against hand values, and condition (4) against its closed
//! form for SingleLink and its state dependence for TwoLinkArm.

use ilc_core::nalgebra::DMatrix;
use ilc_core::plants::{LinearTimeVarying, MatrixSequence, SingleLink, SingleLinkParams, TwoLinkArm, TwoLinkArmParams};
use ilc_core::{alpha_norm, condition_rho, condition_rho_at_start, euclidean, sup_norm, IlcError, LearningGain, Plant};

#[test]
fn alpha_and_sup_norms_match_hand_values() {
    // ||z(k)|| = 5, 0, 10, 1 (3-4-5 and 6-8-10 triangles).
    let z = [3.0, 4.0, 0.0, 0.0, -6.0, 8.0, 1.0, 0.0];
    assert_eq!(euclidean(&[3.0, -4.0]), 5.0);
    assert_eq!(sup_norm(&z, 2).unwrap(), 10.0);
    assert_eq!(alpha_norm(&z, 2, 1.0).unwrap(), 10.0);
    // alpha = 2: max(5, 0, 10/4, 1/8) = 5.
    assert_eq!(alpha_norm(&z, 2, 2.0).unwrap(), 5.0);
    // alpha = 1.25: max(5, 0, 10/1.5625 = 6.4, 1/1.953125 = 0.512) = 6.4.
    let a = alpha_norm(&z, 2, 1.25).unwrap();
    assert!((a - 6.4).abs() <= 1e-15 * 6.4, "{a}");
    // A scalar sequence: |q(k)| alpha^-k; here the last term wins for alpha close to 1.
    let q = [1.0, -2.0, 3.0, -4.0];
    assert_eq!(sup_norm(&q, 1).unwrap(), 4.0);
    let a = alpha_norm(&q, 1, 1.1).unwrap();
    assert!((a - 4.0 / 1.331).abs() <= 1e-15 * a, "{a}");
    assert_eq!(alpha_norm(&q, 1, 10.0).unwrap(), 1.0);
    // The equivalence ||q||_alpha <= ||q||_inf <= alpha^n ||q||_alpha of the remark.
    let long: Vec<f64> = (0..61).map(|k| (0.3 * k as f64).sin() * k as f64).collect();
    for alpha in [1.0, 1.01, 1.5, 3.0] {
        let (an, sn) = (alpha_norm(&long, 1, alpha).unwrap(), sup_norm(&long, 1).unwrap());
        assert!(an <= sn && sn <= alpha.powi(60) * an * (1.0 + 1e-14), "alpha {alpha}");
    }
    // Large k stays accurate: 2^500 * 2^-500 = 1 exactly, and for alpha = 1.01 at
    // k = 1000 the weight is alpha^-k to a few ulps.
    let mut spike = vec![0.0; 1001];
    spike[500] = 2f64.powi(500);
    assert_eq!(alpha_norm(&spike, 1, 2.0).unwrap(), 1.0);
    let mut spike = vec![0.0; 1001];
    spike[1000] = 1.0;
    let want = (-1000.0 * 1.01f64.ln()).exp();
    let a = alpha_norm(&spike, 1, 1.01).unwrap();
    assert!((a - want).abs() <= 1e-12 * want, "{a} vs {want}");
    // Empty sequence: zero.
    assert_eq!(sup_norm(&[], 3).unwrap(), 0.0);
}

#[test]
fn single_link_condition_is_the_closed_form_and_exact() {
    let params = SingleLinkParams::REPRODUCTION;
    let plant = SingleLink::new(params).unwrap();
    let j = params.jm + params.jl / (params.n * params.n);
    let n_steps = 60;
    // Any states: B does not depend on x.
    let states: Vec<f64> = (0..2 * (n_steps + 1)).map(|i| (i as f64).sin() * 10.0).collect();
    for (l_angle, l_rate) in [(2.0, 2.0), (0.0, 2.0), (-5.0, 2.0), (1.0, 0.5), (3.0, 4.0), (0.0, -1.0)] {
        let gain = LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[l_angle, l_rate]));
        let report = condition_rho(&plant, &gain, &states, n_steps).unwrap();
        let closed = (1.0 - l_rate * params.dt / (params.n * j)).abs();
        assert!((report.rho - closed).abs() <= 1e-15, "L = [{l_angle}, {l_rate}]: {} vs {closed}", report.rho);
        assert!(report.exact);
        // A(k+1) B = (0, dt/(nJ)): its one singular value.
        let sv = params.dt / (params.n * j);
        assert!((report.min_singular_value - sv).abs() <= 1e-15 * sv);
    }
    // The paper's gains with the reproduction parameters: 7/17.
    let gain = LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0]));
    let report = condition_rho(&plant, &gain, &states[..2 * n_steps], n_steps).unwrap();
    assert!((report.rho - 7.0 / 17.0).abs() <= 1e-15, "{}", report.rho);
    // Time-varying: the worst step is reported.
    let gains: Vec<DMatrix<f64>> = (0..n_steps).map(|k| DMatrix::from_row_slice(1, 2, &[0.0, if k == 17 { 0.5 } else { 3.4 }])).collect();
    let report = condition_rho(&plant, &LearningGain::TimeVarying(gains), &states, n_steps).unwrap();
    assert_eq!(report.worst_step, 17);
    assert!((report.rho - (1.0 - 0.5 * params.dt / (params.n * j))).abs() <= 1e-15);
}

#[test]
fn two_link_condition_depends_on_the_state_and_is_not_exact() {
    let plant = TwoLinkArm::new(TwoLinkArmParams::DEFAULT).unwrap();
    let n_steps = 10;
    // L = gamma pinv(A B(x*)) for one fixed state x*: rho = 1 - gamma there only.
    let x_star = [0.3, 0.0, 0.0, 0.0];
    let mut a = DMatrix::zeros(4, 4);
    let mut b = DMatrix::zeros(4, 2);
    plant.output_matrix(1, &mut a);
    plant.input_matrix(0, &x_star, &mut b);
    let gamma = 0.6;
    let gain = LearningGain::Constant((&a * &b).pseudo_inverse(1e-14).unwrap() * gamma);
    let at_star: Vec<f64> = x_star.repeat(n_steps + 1);
    let report = condition_rho(&plant, &gain, &at_star, n_steps).unwrap();
    assert!((report.rho - (1.0 - gamma)).abs() < 1e-12, "{}", report.rho);
    assert!(!report.exact, "B depends on x: the value along states is an estimate");
    assert!(report.min_singular_value > 0.0);
    // Elsewhere (q2 far from 0, where M(q) differs) the contraction is worse.
    let states: Vec<f64> = (0..=n_steps).flat_map(|k| [0.3, 0.3 * k as f64, 0.0, 0.0]).collect();
    let report = condition_rho(&plant, &gain, &states, n_steps).unwrap();
    assert!(report.rho > 1.0 - gamma + 1e-3, "{}", report.rho);
    assert!(report.worst_step > 0);
    assert!(!report.exact);
    assert!(report.min_singular_value > 0.0);
    // The smallest singular value of A B = dt M(q)^-1 is dt / lambda_max(M(q)).
    let p = TwoLinkArmParams::DEFAULT;
    let a1 = p.inertia1 + p.inertia2 + p.m1 * p.lc1.powi(2) + p.m2 * (p.l1.powi(2) + p.lc2.powi(2));
    let (a2, a3) = (p.m2 * p.l1 * p.lc2, p.inertia2 + p.m2 * p.lc2.powi(2));
    let m = DMatrix::from_row_slice(2, 2, &[a1 + 2.0 * a2, a3 + a2, a3 + a2, a3]); // q2 = 0
    let lambda_max = m.symmetric_eigenvalues().max();
    let report = condition_rho(&plant, &gain, &at_star, n_steps).unwrap();
    assert!((report.min_singular_value - p.dt / lambda_max).abs() < 1e-15, "{}", report.min_singular_value);
}

/// A run's check before its first trial (x(k) = x0 at every k) is the report of x0
/// repeated, to the bit, on a plant whose B depends on x and on one whose B does not;
/// a wrong or non-finite x0 is refused by name.
#[test]
fn condition_at_the_start_state_is_that_of_the_repeated_state() {
    let arm = TwoLinkArm::new(TwoLinkArmParams::DEFAULT).unwrap();
    let gain = LearningGain::Constant(DMatrix::from_row_slice(2, 4, &[3.0, 0.1, 0.0, 0.2, -0.4, 5.0, 0.3, 0.0]));
    let x0 = [0.3, -0.7, 0.1, 0.0];
    for n in [1, 2, 17] {
        assert_eq!(condition_rho_at_start(&arm, &gain, &x0, n).unwrap(), condition_rho(&arm, &gain, &x0.repeat(n + 1), n).unwrap());
    }
    let link = SingleLink::new(SingleLinkParams::REPRODUCTION).unwrap();
    let paper = LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0]));
    let start = [0.01, -0.2];
    assert_eq!(condition_rho_at_start(&link, &paper, &start, 60).unwrap(), condition_rho(&link, &paper, &start.repeat(61), 60).unwrap());
    let short = condition_rho_at_start(&arm, &gain, &x0[..3], 5).unwrap_err();
    assert!(matches!(short, IlcError::DimensionMismatch { what: "x0", .. }), "{short:?}");
    let nan = condition_rho_at_start(&link, &paper, &[f64::NAN, 0.0], 5).unwrap_err();
    assert!(nan.to_string().starts_with("x0"), "{nan}");
}

/// A plant as `P` in every number, but not declaring its matrices time-invariant: its
/// condition (4) is evaluated at every k.
struct Undeclared<P>(P);

impl<P: Plant> Plant for Undeclared<P> {
    fn state_dim(&self) -> usize {
        self.0.state_dim()
    }
    fn input_dim(&self) -> usize {
        self.0.input_dim()
    }
    fn output_dim(&self) -> usize {
        self.0.output_dim()
    }
    fn step(&self, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) {
        self.0.step(k, x, u, x_next)
    }
    fn output(&self, k: usize, x: &[f64], y: &mut [f64]) {
        self.0.output(k, x, y)
    }
    fn input_matrix(&self, k: usize, x: &[f64], out: &mut DMatrix<f64>) {
        self.0.input_matrix(k, x, out)
    }
    fn output_matrix(&self, k: usize, out: &mut DMatrix<f64>) {
        self.0.output_matrix(k, out)
    }
    fn input_matrix_depends_on_state(&self) -> bool {
        self.0.input_matrix_depends_on_state()
    }
}

/// A time-invariant plant's condition (4) is evaluated at k = 0 alone where every step
/// repeats it; the report is the one of the evaluation at every k, to the bit. A
/// time-varying gain is still evaluated at every k (its worst step found).
#[test]
fn time_invariant_plants_give_the_report_of_every_step() {
    let link = SingleLink::new(SingleLinkParams::REPRODUCTION).unwrap();
    let arm = TwoLinkArm::new(TwoLinkArmParams::DEFAULT).unwrap();
    assert!(link.matrices_time_invariant() && arm.matrices_time_invariant());
    let m = |r: usize, c: usize, v: &[f64]| MatrixSequence::Constant(DMatrix::from_row_slice(r, c, v));
    let lti = LinearTimeVarying::new(m(1, 1, &[0.9]), m(1, 1, &[0.5]), m(1, 1, &[1.0])).unwrap();
    let ltv = LinearTimeVarying::new(m(1, 1, &[0.9]), MatrixSequence::PerStep(vec![DMatrix::from_element(1, 1, 0.5); 3]), m(1, 1, &[1.0])).unwrap();
    assert!(lti.matrices_time_invariant() && !ltv.matrices_time_invariant());
    let unit = LearningGain::Constant(DMatrix::from_element(1, 1, 1.0));
    assert_eq!(condition_rho_at_start(&lti, &unit, &[0.0], 3).unwrap(), condition_rho_at_start(&ltv, &unit, &[0.0], 3).unwrap());
    let paper = LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0]));
    let start = [0.01, -0.2];
    let states: Vec<f64> = (0..61).flat_map(|k| [0.05 * k as f64, -0.01 * k as f64]).collect();
    for n in [1, 2, 60] {
        let fast = condition_rho_at_start(&link, &paper, &start, n).unwrap();
        assert_eq!(fast, condition_rho_at_start(&Undeclared(link.clone()), &paper, &start, n).unwrap());
        // B free of x: any states, one step.
        let along = condition_rho(&link, &paper, &states[..2 * (n + 1)], n).unwrap();
        assert_eq!(along, condition_rho(&Undeclared(link.clone()), &paper, &states[..2 * (n + 1)], n).unwrap());
        assert_eq!((along.rho, along.worst_step), (fast.rho, 0));
    }
    let gain = LearningGain::Constant(DMatrix::from_row_slice(2, 4, &[3.0, 0.1, 0.0, 0.2, -0.4, 5.0, 0.3, 0.0]));
    let x0 = [0.3, -0.7, 0.1, 0.0];
    assert_eq!(condition_rho_at_start(&arm, &gain, &x0, 17).unwrap(), condition_rho_at_start(&Undeclared(arm.clone()), &gain, &x0, 17).unwrap());
    // L(k) = [2, 2 + 0.01 |k - 5|]: A(k+1) B = (0, c), c = dt/(J n) with 2c < 1, so
    // 1 - L(k) A B = 1 - L_2(k) c is largest where L_2 is smallest: at k = 5, where L(5)
    // is the paper's gain and rho is the constant gain's to the bit.
    let varying = LearningGain::TimeVarying((0..60).map(|k| DMatrix::from_row_slice(1, 2, &[2.0, 2.0 + 0.01 * (k as f64 - 5.0).abs()])).collect());
    let report = condition_rho_at_start(&link, &varying, &start, 60).unwrap();
    assert_eq!(report, condition_rho_at_start(&Undeclared(link.clone()), &varying, &start, 60).unwrap());
    assert_eq!((report.rho, report.worst_step), (condition_rho_at_start(&link, &paper, &start, 60).unwrap().rho, 5));
}

/// The Euclidean norm does not overflow or underflow where the norm itself is a
/// normal number (the plain sum of squares would give inf or 0).
#[test]
fn euclidean_norm_of_huge_and_tiny_vectors() {
    let close = |a: f64, b: f64| (a - b).abs() <= 4.0 * f64::EPSILON * b;
    assert!(close(ilc_core::euclidean(&[3e200, 4e200]), 5e200));
    assert!(close(ilc_core::euclidean(&[3e-200, 4e-200]), 5e-200));
    assert_eq!(ilc_core::euclidean(&[1e200]), 1e200);
    assert_eq!(ilc_core::euclidean(&[0.0, 0.0]), 0.0);
    assert!(ilc_core::euclidean(&[f64::NAN, 1.0]).is_nan());
    assert_eq!(ilc_core::euclidean(&[f64::INFINITY, 1.0]), f64::INFINITY);
    // the usual range is the plain formula, bit for bit
    assert_eq!(ilc_core::euclidean(&[0.3, 0.4]), (0.3f64 * 0.3 + 0.4 * 0.4).sqrt());
}

#[test]
fn condition_of_repeated_steps_is_that_of_each_step() {
    // C(k) = [1, 0] up to k = 30, then a larger gain on the output, then zero from k = 46:
    // runs of identical steps (evaluated once) between changes (evaluated again).
    use ilc_core::plants::{LinearTimeVarying, MatrixSequence};
    let n = 60;
    let weight = |k: usize| match k {
        0..=30 => 1.0,
        31..=46 => 3.0,
        _ => 0.0,
    };
    let c: Vec<DMatrix<f64>> = (0..=n).map(|k| DMatrix::from_row_slice(1, 2, &[weight(k), 0.0])).collect();
    let plant = LinearTimeVarying::new(
        MatrixSequence::Constant(DMatrix::from_row_slice(2, 2, &[1.0, 0.1, 0.0, 1.0])),
        MatrixSequence::Constant(DMatrix::from_row_slice(2, 1, &[0.2, 0.1])),
        MatrixSequence::PerStep(c),
    )
    .unwrap();
    let gain = LearningGain::Constant(DMatrix::from_element(1, 1, 4.0));
    let report = condition_rho(&plant, &gain, &vec![0.0; 2 * (n + 1)], n).unwrap();
    // |1 - 4 C(k+1) B|: 0.2 for k < 30, |1 - 4 * 0.6| = 1.4 for k = 30..45, 1 from k = 46
    assert!((report.rho - 1.4).abs() <= 1e-15, "{}", report.rho);
    assert_eq!(report.worst_step, 30);
    assert_eq!(report.zero_step, Some(46));
    assert_eq!(report.min_singular_value, 0.0);
}
