//! Runs continued from a checkpoint (the inputs u_c after c trials, and the trial index
//! c for the disturbance draws) give the numbers of the uninterrupted run bit for bit;
//! runs that stop early return the trials they completed.

use std::sync::atomic::AtomicBool;

use ilc_core::nalgebra::DMatrix;
use ilc_core::plants::{SingleLink, SingleLinkParams};
use ilc_core::PType;
use ilc_core::{
    learn, learn_batch, learn_until_stopped, single_link_reference, BatchOptions, BatchSetup, Disturbance, IlcError, LearningGain, LearningSetup,
    Plant, RunOptions,
};
use std::sync::Arc;

fn link() -> SingleLink {
    SingleLink::new(SingleLinkParams::REPRODUCTION).expect("valid parameters")
}

fn link_setup(gain: f64, disturbance: Disturbance) -> LearningSetup {
    let (reference, x0) = single_link_reference(&link(), 60, std::f64::consts::FRAC_PI_2).expect("reference");
    LearningSetup {
        reference,
        x0: x0.to_vec(),
        u0: vec![0.0; 60],
        law: Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[gain, gain])))),
        disturbance,
        region: None,
    }
}

/// Runs `trials` trials as chunks of the given sizes, each continued from the last.
/// Returns (max |e|, alpha-norms, the states if kept, u after the last trial).
fn chunked<P: Plant>(plant: &P, setup: &LearningSetup, chunks: &[usize], keep_history: bool) -> [Vec<f64>; 4] {
    let [mut max_abs, mut alpha, mut x] = [Vec::new(), Vec::new(), Vec::new()];
    let mut s = setup.clone();
    for &t in chunks {
        let res = learn(plant, &s, &RunOptions { trials: t, keep_history, alpha: 1.2 }).expect("chunk");
        max_abs.extend_from_slice(&res.max_abs_error);
        alpha.extend_from_slice(&res.alpha_norm_error);
        if let Some(h) = res.history {
            x.extend_from_slice(&h.x);
        }
        s.disturbance.first_trial += t as u64;
        s.u0 = res.next_input;
    }
    [max_abs, alpha, x, s.u0]
}

#[test]
fn a_single_run_continued_from_a_checkpoint_equals_the_whole_run() {
    let disturbance = Disturbance::uniform(1e-3, 1e-4, 1e-3, 11);
    let setup = link_setup(2.0, disturbance.clone());
    for keep in [false, true] {
        let whole = chunked(&link(), &setup, &[30], keep);
        let parts = chunked(&link(), &setup, &[7, 1, 13, 9], keep);
        assert_eq!(whole, parts, "keep_history {keep}");
    }
    // The general loop too (a plant without a fused kernel): a damped oscillator.
    use ilc_core::plants::{LinearTimeVarying, MatrixSequence};
    let m = |r, c, v: &[f64]| MatrixSequence::Constant(DMatrix::from_row_slice(r, c, v));
    let plant = LinearTimeVarying::new(m(2, 2, &[1.0, 0.1, -0.1, 0.95]), m(2, 1, &[0.0, 0.1]), m(1, 2, &[0.0, 1.0])).expect("plant");
    let general = LearningSetup {
        reference: (0..=40).map(|k| (0.1 * k as f64).sin()).collect(),
        x0: vec![0.0, 0.0],
        u0: vec![0.0; 40],
        law: Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(1, 1, &[5.0])))),
        disturbance: Disturbance::uniform(1e-4, 1e-5, 1e-4, 5),
        region: None,
    };
    assert_eq!(chunked(&plant, &general, &[12], true), chunked(&plant, &general, &[5, 7], true));
}

#[test]
fn a_batch_continued_from_a_checkpoint_equals_the_whole_batch() {
    let (reference, x0) = single_link_reference(&link(), 60, std::f64::consts::FRAC_PI_2).expect("reference");
    let plants = [link()];
    let setup = BatchSetup {
        realizations: 37,
        first_realization: 0,
        reference,
        x0: x0.to_vec(),
        u0: vec![0.0; 60],
        law: Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0])))),
        disturbance: Disturbance::uniform(1e-3, 1e-4, 1e-3, 3),
    };
    let cancel = AtomicBool::new(false);
    let whole = learn_batch(&plants, &setup, &BatchOptions { trials: 20, per_realization: true }, &cancel).expect("whole");
    let mut s = setup.clone();
    let (mut per, mut worst) = (Vec::new(), Vec::new());
    let mut parts = Vec::new();
    for t in [6, 14] {
        let res = learn_batch(&plants, &s, &BatchOptions { trials: t, per_realization: true }, &cancel).expect("chunk");
        parts.push(res.max_abs_error.clone().expect("kept"));
        worst.extend_from_slice(&res.batch_max_abs_error);
        s.u0 = res.next_input;
        s.disturbance.first_trial += t as u64;
    }
    assert_eq!(worst, whole.batch_max_abs_error);
    assert_eq!(s.u0, whole.next_input);
    // Per realization: the whole run's 20 trials are the two chunks' 6 and 14.
    let all = whole.max_abs_error.expect("kept");
    for b in 0..37 {
        per.extend_from_slice(&parts[0][b * 12..(b + 1) * 12]);
        per.extend_from_slice(&parts[1][b * 28..(b + 1) * 28]);
    }
    assert_eq!(per, all);
}

#[test]
fn a_diverging_run_returns_the_trials_it_completed() {
    // A gain far outside condition (4): the error grows until it is not finite.
    let setup = link_setup(400.0, Disturbance::default());
    let stopped = learn_until_stopped(&link(), &setup, &RunOptions { trials: 500, keep_history: true, alpha: 1.0 }, &AtomicBool::new(false))
        .expect_err("diverges");
    let IlcError::Divergence { trial, completed, .. } = stopped.error else { panic!("{:?}", stopped.error) };
    assert_eq!(trial, completed);
    assert!(completed > 0);
    let partial = stopped.completed.expect("trials completed");
    let shorter = learn(&link(), &setup, &RunOptions { trials: completed, keep_history: true, alpha: 1.0 }).expect("fits");
    assert_eq!(*partial, shorter);
}

#[test]
fn a_cancelled_run_returns_no_trials_and_its_first_input() {
    let setup = link_setup(2.0, Disturbance::default());
    let stopped = learn_until_stopped(&link(), &setup, &RunOptions { trials: 5, keep_history: false, alpha: 1.0 }, &AtomicBool::new(true))
        .expect_err("cancelled");
    assert_eq!(stopped.error, IlcError::Interrupted { completed: 0 });
    let partial = stopped.completed.expect("a result");
    assert_eq!((partial.trials, partial.max_abs_error.len()), (0, 0));
    assert_eq!(partial.next_input, setup.u0);
}
