//! Batch learning: the lane kernel and the generic path against single runs, determinism
//! across thread counts and splits, cancellation.

use std::sync::atomic::AtomicBool;

use ilc_core::nalgebra::DMatrix;
use ilc_core::plants::{SingleLink, SingleLinkParams, TwoLinkArm, TwoLinkArmParams};
use ilc_core::trig::{sin, sin_lanes};
use ilc_core::PType;
use ilc_core::{
    learn, learn_batch, learn_batch_stepwise, single_link_reference, BatchOptions, BatchPlant, BatchSetup, Disturbance, IlcError, LearningGain,
    LearningSetup, Plant, RunOptions, SplitMix64, LANES,
};
use std::sync::Arc;

fn link(scale: f64) -> SingleLink {
    let mut p = SingleLinkParams::REPRODUCTION;
    p.jm *= scale;
    p.bm *= scale;
    SingleLink::new(p).expect("valid parameters")
}

fn link_batch(realizations: usize, first: u64, disturbance: Disturbance, varied: bool) -> (Vec<SingleLink>, BatchSetup) {
    let base = link(1.0);
    let (reference, x0) = single_link_reference(&base, 60, std::f64::consts::FRAC_PI_2).expect("reference");
    let plants = if varied { (0..realizations).map(|b| link(1.0 + 0.01 * (first as f64 + b as f64))).collect() } else { vec![base] };
    let setup = BatchSetup {
        realizations,
        first_realization: first,
        reference,
        x0: x0.to_vec(),
        u0: vec![0.0; 60],
        law: Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0])))),
        disturbance,
    };
    (plants, setup)
}

#[test]
fn our_sin_is_within_an_ulp_of_std_sin() {
    let mut rng = SplitMix64::new(9);
    let mut worst: f64 = 0.0;
    for round in 0..20_000 {
        let scale = [1.0, 10.0, 1e3, 9e4][round % 4];
        let x: [f64; LANES] = std::array::from_fn(|_| (rng.next_f64() - 0.5) * 2.0 * scale);
        let mut out = [0.0; LANES];
        sin_lanes(&x, &mut out);
        for l in 0..LANES {
            let exact = x[l].sin();
            let ulp = f64::EPSILON * exact.abs().max(f64::MIN_POSITIVE);
            worst = worst.max((out[l] - exact).abs() / ulp.max(1e-300));
            assert_eq!(sin(x[l]).to_bits(), out[l].to_bits(), "x = {}", x[l]);
            assert!((out[l] - exact).abs() <= 2.2e-16_f64.max(2.0 * ulp) + 1e-16 * (x[l].abs() / 1e4), "x = {}", x[l]);
        }
    }
    // special values and the fallback beyond 1e5
    let mut x = [0.5; LANES];
    x[..8].copy_from_slice(&[0.0, -0.0, f64::NAN, f64::INFINITY, 1e6, -3e7, std::f64::consts::PI, 1e-300]);
    let mut out = [0.0; LANES];
    sin_lanes(&x, &mut out);
    assert_eq!(out[0], 0.0);
    assert!(out[2].is_nan() && out[3].is_nan());
    assert_eq!(out[4], 1e6_f64.sin());
    assert_eq!(out[5], (-3e7_f64).sin());
    assert!((out[6] - std::f64::consts::PI.sin()).abs() < 1e-16);
    assert_eq!(out[7], 1e-300);
    eprintln!("sin_lanes: worst error {worst:.3} ulp over {} draws", 20_000 * LANES);
}

fn single<P: Plant>(plants: &[P], setup: &BatchSetup, b: usize, trials: usize) -> ilc_core::LearningResult {
    let plant = if plants.len() == 1 { &plants[0] } else { &plants[b] };
    let mut d = setup.disturbance.clone();
    d.seed = SplitMix64::realization_seed(d.seed, setup.first_realization + b as u64);
    let run = LearningSetup {
        reference: setup.reference.clone(),
        x0: setup.x0.clone(),
        u0: setup.u0.clone(),
        law: setup.law.clone(),
        disturbance: d,
        region: None,
    };
    learn(plant, &run, &RunOptions { trials, keep_history: false, alpha: 1.0 }).expect("single run")
}

#[test]
fn lane_kernel_matches_single_runs() {
    for noisy in [false, true] {
        let d = if noisy { Disturbance::uniform(1e-3, 1e-4, 1e-3, 5) } else { Disturbance::default() };
        let (plants, setup) = link_batch(19, 0, d, true); // 19: two full lane groups and a partial one
        let t = 40;
        let res = learn_batch(&plants, &setup, &BatchOptions { trials: t, per_realization: true }, &AtomicBool::new(false)).expect("batch");
        assert!(res.vectorized);
        let per = res.max_abs_error.as_ref().expect("per realization");
        for b in 0..19 {
            let one = single(&plants, &setup, b, t);
            // one sin (ilc_core::trig) for lanes and single runs: the same bits
            assert_eq!(&per[b * t * 2..(b + 1) * t * 2], &one.max_abs_error[..], "realization {b}");
            assert_eq!(&res.next_input[b * 60..(b + 1) * 60], &one.next_input[..], "realization {b}");
        }
        // the batch maximum is the maximum of the realizations
        for i in 0..t * 2 {
            let m = (0..19).map(|b| per[b * t * 2 + i]).fold(0.0, f64::max);
            assert_eq!(res.batch_max_abs_error[i], m);
        }
        // realization 0 of a batch is the single run with the same seed
        assert_eq!(SplitMix64::realization_seed(5, 0), 5);
    }
}

#[test]
fn generic_path_equals_single_runs_bit_for_bit() {
    let arm = TwoLinkArm::new(TwoLinkArmParams { dt: 0.02, ..TwoLinkArmParams::DEFAULT }).expect("arm");
    let n = 20;
    let reference = vec![0.0; (n + 1) * 4];
    let plants = [arm];
    let setup = BatchSetup {
        realizations: 5,
        first_realization: 3,
        reference,
        x0: vec![-std::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0],
        u0: vec![0.0; n * 2],
        law: Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(2, 4, &[0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0, 0.05])))),
        disturbance: Disturbance::uniform(1e-3, 1e-3, 1e-3, 77),
    };
    let res = learn_batch(&plants, &setup, &BatchOptions { trials: 10, per_realization: true }, &AtomicBool::new(false)).expect("batch");
    assert!(!res.vectorized);
    let per = res.max_abs_error.expect("per realization");
    for b in 0..5 {
        let one = single(&plants, &setup, b, 10);
        assert_eq!(&per[b * 40..(b + 1) * 40], &one.max_abs_error[..]);
    }
}

#[test]
fn same_numbers_for_any_thread_count_and_split() {
    let d = Disturbance::uniform(1e-3, 1e-4, 1e-3, 21);
    let whole = link_batch(37, 0, d.clone(), true);
    let opts = BatchOptions { trials: 25, per_realization: true };
    let run_with = |threads: usize, (plants, setup): &(Vec<SingleLink>, BatchSetup)| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool")
            .install(|| learn_batch(plants, setup, &opts, &AtomicBool::new(false)).expect("batch"))
    };
    let one = run_with(1, &whole);
    let two = run_with(2, &whole);
    assert_eq!(one, two);
    // the same 37 realizations as 13 + 24, the second starting at realization 13
    let head = link_batch(13, 0, d.clone(), true);
    let tail = link_batch(24, 13, d, true);
    let (h, t) = (run_with(2, &head), run_with(2, &tail));
    let per = one.max_abs_error.expect("per");
    let mut joined = h.max_abs_error.expect("per");
    joined.extend(t.max_abs_error.expect("per"));
    assert_eq!(per, joined);
    let mut inputs = h.next_input;
    inputs.extend(t.next_input);
    assert_eq!(one.next_input, inputs);
}

#[test]
fn summary_mode_keeps_no_per_realization_metrics() {
    let (plants, setup) = link_batch(50, 0, Disturbance::uniform(1e-3, 1e-4, 1e-3, 1), false);
    let full = learn_batch(&plants, &setup, &BatchOptions { trials: 12, per_realization: true }, &AtomicBool::new(false)).expect("batch");
    let lean = learn_batch(&plants, &setup, &BatchOptions { trials: 12, per_realization: false }, &AtomicBool::new(false)).expect("batch");
    assert!(lean.max_abs_error.is_none());
    assert_eq!(full.batch_max_abs_error, lean.batch_max_abs_error);
}

#[test]
fn cancellation_and_bad_setups_are_errors() {
    let (plants, setup) = link_batch(16, 0, Disturbance::default(), false);
    let cancelled = AtomicBool::new(true);
    let err = learn_batch(&plants, &setup, &BatchOptions { trials: 5, per_realization: false }, &cancelled).expect_err("cancelled");
    assert_eq!(err, IlcError::Interrupted { completed: 0 });
    let mut bad = setup.clone();
    bad.realizations = 0;
    assert!(matches!(
        learn_batch(&plants, &bad, &BatchOptions { trials: 5, per_realization: false }, &AtomicBool::new(false)),
        Err(IlcError::InvalidParameter { what: "realizations", .. })
    ));
    let two = [plants[0].clone(), plants[0].clone()];
    assert!(matches!(
        learn_batch(&two, &setup, &BatchOptions { trials: 5, per_realization: false }, &AtomicBool::new(false)),
        Err(IlcError::DimensionMismatch { what: "plants", .. })
    ));
    let none: [SingleLink; 0] = [];
    assert!(matches!(
        learn_batch(&none, &setup, &BatchOptions { trials: 5, per_realization: false }, &AtomicBool::new(false)),
        Err(IlcError::DimensionMismatch { what: "plants", .. })
    ));
    let mut bad = setup;
    bad.law = Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 400.0]))));
    let err = learn_batch(&plants, &bad, &BatchOptions { trials: 400, per_realization: false }, &AtomicBool::new(false))
        .expect_err("an exploding run is an error");
    assert!(matches!(err, IlcError::RealizationDivergence { trial, completed, .. } if trial == completed && trial > 0), "{err:?}");
}

/// A [`BatchPlant`] that steps each realization with a built-in plant, as a vectorised
/// plant evaluated elsewhere would; `fail_at` makes its step fail at that k.
struct Stepped {
    plant: TwoLinkArm,
    fail_at: Option<usize>,
}

impl BatchPlant for Stepped {
    fn dims(&self) -> (usize, usize, usize) {
        (4, 2, 4)
    }
    fn step(&mut self, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) -> Result<(), IlcError> {
        if self.fail_at == Some(k) {
            return Err(IlcError::InvalidParameter { what: "f", message: "failed on purpose".into() });
        }
        for ((xb, ub), nb) in x.chunks(4).zip(u.chunks(2)).zip(x_next.chunks_mut(4)) {
            self.plant.step(k, xb, ub, nb);
        }
        Ok(())
    }
    fn output(&mut self, k: usize, x: &[f64], y: &mut [f64]) -> Result<(), IlcError> {
        for (xb, yb) in x.chunks(4).zip(y.chunks_mut(4)) {
            self.plant.output(k, xb, yb);
        }
        Ok(())
    }
}

#[test]
fn stepwise_batch_equals_the_batch_bit_for_bit_and_stops_on_errors() {
    let arm = TwoLinkArm::new(TwoLinkArmParams { dt: 0.02, ..TwoLinkArmParams::DEFAULT }).expect("arm");
    let n = 20;
    let plants = [arm.clone()];
    let mut setup = BatchSetup {
        realizations: 6,
        first_realization: 3,
        reference: (0..(n + 1) * 4).map(|i| 0.01 * (i as f64 * 0.3).sin()).collect(),
        x0: vec![0.0; 4],
        u0: (0..6 * n * 2).map(|i| 0.001 * i as f64).collect(),
        law: Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(2, 4, &[0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0, 0.05])))),
        disturbance: Disturbance::uniform(1e-3, 1e-3, 1e-3, 77),
    };
    let cancel = AtomicBool::new(false);
    for per_realization in [true, false] {
        let opts = BatchOptions { trials: 7, per_realization };
        let whole = learn_batch(&plants, &setup, &opts, &cancel).expect("batch");
        let stepped = learn_batch_stepwise(&mut Stepped { plant: arm.clone(), fail_at: None }, &setup, &opts, &cancel).expect("stepwise");
        assert_eq!(stepped, whole);
    }
    let opts = BatchOptions { trials: 3, per_realization: true };
    let err = learn_batch_stepwise(&mut Stepped { plant: arm.clone(), fail_at: Some(5) }, &setup, &opts, &cancel).unwrap_err();
    assert!(matches!(err, IlcError::InvalidParameter { what: "f", .. }), "{err:?}");
    // a divergent realization is named, with its trial and step
    setup.u0[2 * n * 2 + 6] = 1e300;
    let err = learn_batch_stepwise(&mut Stepped { plant: arm.clone(), fail_at: None }, &setup, &opts, &cancel).unwrap_err();
    assert!(matches!(err, IlcError::RealizationDivergence { realization: 5, trial: 0, .. }), "{err:?}");
    // the setup's checks apply (here u0's length)
    setup.u0.pop();
    assert!(learn_batch_stepwise(&mut Stepped { plant: arm, fail_at: None }, &setup, &opts, &cancel).is_err());
}
