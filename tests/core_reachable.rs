//! The core's reachable reference and predicted transient, checked against the plant's own
//! rollout and a learning run (for Rust users who embed the core without Python).

use std::sync::Arc;

use ilc_core::nalgebra::DMatrix;
use ilc_core::plants::{LinearTimeVarying, MatrixSequence};
use ilc_core::{learn, reachable_reference, rollout, Disturbance, LearningGain, LearningSetup, LiftedSystem, PType, RunOptions};

/// A double integrator, position measured: relative degree 2.
fn double_integrator() -> LinearTimeVarying {
    let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.1, 0.0, 1.0]);
    let b = DMatrix::from_row_slice(2, 1, &[0.0, 0.1]);
    let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
    LinearTimeVarying::new(MatrixSequence::Constant(a), MatrixSequence::Constant(b), MatrixSequence::Constant(c)).expect("a valid plant")
}

#[test]
fn a_position_profile_is_produced_by_its_inputs() {
    let plant = double_integrator();
    let n = 30;
    let desired: Vec<f64> = (0..=n).map(|k| (k as f64 / n as f64 * std::f64::consts::PI).sin().powi(2)).collect();
    // no input reaches y(1): x0's velocity must give it (the Python wrapper fits x0)
    let x0 = [0.0, desired[1] / 0.1];
    let built = reachable_reference(&plant, &desired, &[0], &x0).expect("reachable");
    assert_eq!(built.relative_degree, 2);
    assert!(built.max_residual < 1e-12, "{}", built.max_residual);
    let (mut x, mut y) = (vec![0.0; 2 * (n + 1)], vec![0.0; n + 1]);
    rollout(&plant, &x0, &built.u, None, None, &mut x, &mut y).expect("rollout");
    for k in 0..=n {
        assert!((y[k] - desired[k]).abs() < 1e-12, "k = {k}: {} vs {}", y[k], desired[k]);
    }
}

#[test]
fn the_predicted_transient_of_a_linear_plant_is_its_run() {
    let plant = double_integrator();
    let n = 30;
    let desired: Vec<f64> = (0..=n).map(|k| (k as f64 / n as f64 * std::f64::consts::PI).sin().powi(2)).collect();
    let gain = LearningGain::Constant(DMatrix::from_element(1, 1, 20.0));
    let u0 = vec![0.0; n];
    let (predicted, rest) = LiftedSystem::predicted_transient(&plant, &[0.0, 0.0], &u0, &desired, &gain, 2, 8).expect("prediction");
    assert!(rest.is_none(), "relative degree 2: along the first trial");
    let law = PType::new(gain).with_relative_degree(2);
    let setup =
        LearningSetup { reference: desired.clone(), x0: vec![0.0, 0.0], u0, law: Arc::new(law), disturbance: Disturbance::default(), region: None };
    let run = learn(&plant, &setup, &RunOptions { trials: 8, keep_history: false, alpha: 1.0 }).expect("run");
    // e(0) = 0 (x0 gives y_d(0)), so max over k of |e_i(k)| is the prediction's max over k >= 1
    for (j, (p, e)) in predicted.iter().zip(&run.max_abs_error).enumerate() {
        assert!((p - e).abs() <= 1e-9 * e.max(1e-300), "trial {j}: {p} vs {e}");
    }
}
