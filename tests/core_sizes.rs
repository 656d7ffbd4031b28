//! Sizes that cannot fit (issue 16, class 5): work the core's API is given whose buffers
//! could not be allocated is refused with `InvalidParameter` naming what sizes it and
//! giving the size, before anything is allocated (a failed allocation aborts the
//! process: these tests would die with SIGABRT, not fail).

use std::sync::Arc;

use ilc_core::nalgebra::DMatrix;
use ilc_core::{
    check_memory, estimate_constants, invert_reference, learn, IlcError, LearningGain, LearningSetup, Linearization, PType, Plant, RunOptions,
    StateBox,
};

/// A plant of the user's with the dimensions it declares (x(k+1) = x, y = first m states):
/// a matrix of p x r or p x p of it may not fit in memory.
struct Wide {
    p: usize,
    r: usize,
    m: usize,
}

impl Plant for Wide {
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
    fn output(&self, _k: usize, x: &[f64], y: &mut [f64]) {
        y.copy_from_slice(&x[..self.m]);
    }
    fn input_matrix(&self, _k: usize, _x: &[f64], out: &mut DMatrix<f64>) {
        out.fill(0.0);
    }
    fn output_matrix(&self, _k: usize, out: &mut DMatrix<f64>) {
        out.fill(0.0);
    }
}

#[track_caller]
fn too_large<T: std::fmt::Debug>(r: Result<T, IlcError>, name: &str, size: &str) {
    match r {
        Err(IlcError::InvalidParameter { what, message }) if what == name => {
            assert!(message.starts_with("too large") && message.contains(size), "{message}");
        }
        other => panic!("expected InvalidParameter for {name:?} (too large, {size}), got {other:?}"),
    }
}

#[test]
fn a_plant_whose_input_matrix_cannot_fit_is_refused_before_the_run() {
    // B(x, k) is 10^6 x 10^6: 8 TB; every vector of the run is small.
    let plant = Wide { p: 1_000_000, r: 1_000_000, m: 1 };
    let n = 2;
    let setup = LearningSetup {
        reference: vec![0.0; n + 1],
        x0: vec![0.0; plant.p],
        u0: vec![0.0; n * plant.r],
        law: Arc::new(PType::new(LearningGain::Constant(DMatrix::zeros(plant.r, 1)))),
        disturbance: Default::default(),
        region: None,
    };
    too_large(learn(&plant, &setup, &RunOptions { trials: 1, keep_history: false, alpha: 1.0 }), "plant", "1000001000000 numbers (8.00 TB)");
}

#[test]
fn a_jacobian_that_cannot_fit_is_refused_by_the_analyses() {
    // B and A fit (p x 1, 1 x p); the p x p Jacobian (8 TB) does not.
    let plant = Wide { p: 1_000_000, r: 1, m: 1 };
    let region = StateBox { lo: vec![-1.0; plant.p], hi: vec![1.0; plant.p], samples: 1, seed: 0 };
    too_large(estimate_constants(&plant, 2, &region), "plant", "(8.00 TB)");
    too_large(invert_reference(&plant, &[0.0; 3], &vec![0.0; plant.p]), "plant", "(8.00 TB)");
}

#[test]
fn a_linearization_whose_matrices_cannot_fit_is_refused() {
    // 10^5 states, 10 steps: the F_k would be 10^11 numbers.
    let plant = Wide { p: 100_000, r: 1, m: 1 };
    let n = 10;
    let states = vec![0.0; (n + 1) * plant.p];
    too_large(Linearization::new(&plant, &states, &vec![0.0; n]), "horizon", "numbers (800 GB)");
}

#[test]
fn check_memory_gives_the_size_and_takes_what_fits() {
    too_large(check_memory("trials", Some(usize::MAX / 8)), "trials", "numbers (18.4 EB)");
    too_large(check_memory("trials", None), "trials", "more than 2^64 numbers");
    assert_eq!(check_memory("trials", Some(1 << 20)), Ok(()));
    assert_eq!(check_memory("trials", Some(0)), Ok(()));
}
