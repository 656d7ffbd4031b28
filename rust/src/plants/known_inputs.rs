//! A plant some of whose inputs are known, not learned: the reference fed to an inner
//! feedback loop, a measured load. Learning runs around an existing feedback loop in
//! either standard form:
//!
//! * serial: a closed loop with inputs (reference, plant input), the reference known and
//!   the learned input added at the plant's input;
//! * parallel: a closed loop with input (reference), the learned input added to the
//!   known reference.
//!
//! Both are one rule: the wrapped plant's input at step k is `known(k) + E u(k)`, with E
//! placing the learned inputs u(k) on the chosen channels.

use std::sync::Arc;

use nalgebra::DMatrix;

use crate::error::{check_finite, IlcError};
use crate::plant::Plant;

/// Inputs above this many are passed on through the heap (a step allocates).
const STACK_INPUTS: usize = 16;

/// `plant` with input `known(k) + E u(k)`: `known` (n x r_plant, time-major) the known
/// inputs of each step, `learned` the channels (indices into the plant's inputs) the
/// learned input u (of dimension `learned.len()`) is added to.
#[derive(Clone)]
pub struct KnownInputs {
    plant: Arc<dyn Plant + Send + Sync>,
    known: Vec<f64>,
    learned: Vec<usize>,
    inputs: usize,
}

impl std::fmt::Debug for KnownInputs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KnownInputs")
            .field("plant (p, r, m)", &(self.plant.state_dim(), self.inputs, self.plant.output_dim()))
            .field("steps", &(self.known.len() / self.inputs))
            .field("learned", &self.learned)
            .finish()
    }
}

impl KnownInputs {
    /// Checks that `known` has whole steps of the plant's inputs and is finite, and that
    /// `learned` names distinct inputs of the plant.
    pub fn new(plant: Arc<dyn Plant + Send + Sync>, known: Vec<f64>, learned: Vec<usize>) -> Result<Self, IlcError> {
        crate::rollout::check_dims(&*plant)?;
        let inputs = plant.input_dim();
        if known.is_empty() || !known.len().is_multiple_of(inputs) {
            return Err(IlcError::DimensionMismatch {
                what: "known",
                expected: format!("n x {inputs} values (the plant's {inputs} inputs at each step k = 0..n-1), n >= 1"),
                got: format!("{} values", known.len()),
            });
        }
        check_finite("known", &known)?;
        if learned.is_empty() {
            return Err(IlcError::InvalidParameter { what: "learned", message: "needs at least one learned input".into() });
        }
        for (i, &c) in learned.iter().enumerate() {
            if c >= inputs {
                return Err(IlcError::InvalidParameter {
                    what: "learned",
                    message: format!("input {c} does not exist: the plant has inputs 0..{}", inputs - 1),
                });
            }
            if learned[..i].contains(&c) {
                return Err(IlcError::InvalidParameter { what: "learned", message: format!("input {c} is named twice") });
            }
        }
        Ok(KnownInputs { plant, known, learned, inputs })
    }

    /// The wrapped plant's input at step k for the learned input `u`, into `full`.
    #[inline]
    fn full_input(&self, k: usize, u: &[f64], full: &mut [f64]) {
        full.copy_from_slice(&self.known[k * self.inputs..(k + 1) * self.inputs]);
        for (&c, &v) in self.learned.iter().zip(u) {
            full[c] += v;
        }
    }

    /// `f(full input)` with the full input on the stack when it fits.
    #[inline]
    fn with_full<T>(&self, k: usize, u: &[f64], f: impl FnOnce(&[f64]) -> T) -> T {
        if self.inputs <= STACK_INPUTS {
            let mut full = [0.0; STACK_INPUTS];
            self.full_input(k, u, &mut full[..self.inputs]);
            f(&full[..self.inputs])
        } else {
            let mut full = vec![0.0; self.inputs];
            self.full_input(k, u, &mut full);
            f(&full)
        }
    }
}

impl Plant for KnownInputs {
    fn state_dim(&self) -> usize {
        self.plant.state_dim()
    }
    fn input_dim(&self) -> usize {
        self.learned.len()
    }
    fn output_dim(&self) -> usize {
        self.plant.output_dim()
    }
    fn step(&self, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) {
        self.with_full(k, u, |full| self.plant.step(k, x, full, x_next))
    }
    fn output(&self, k: usize, x: &[f64], y: &mut [f64]) {
        self.plant.output(k, x, y)
    }
    /// The columns of the plant's B(x, k) that the learned inputs enter.
    fn input_matrix(&self, k: usize, x: &[f64], out: &mut DMatrix<f64>) {
        let mut full = DMatrix::zeros(self.plant.state_dim(), self.inputs);
        self.plant.input_matrix(k, x, &mut full);
        for (i, &c) in self.learned.iter().enumerate() {
            out.set_column(i, &full.column(c));
        }
    }
    fn output_matrix(&self, k: usize, out: &mut DMatrix<f64>) {
        self.plant.output_matrix(k, out)
    }
    fn input_matrix_depends_on_state(&self) -> bool {
        self.plant.input_matrix_depends_on_state()
    }
    fn matrices_time_invariant(&self) -> bool {
        self.plant.matrices_time_invariant()
    }
    fn state_jacobian(&self, k: usize, x: &[f64], u: &[f64], out: &mut DMatrix<f64>) {
        // k may be one past the known steps only in the analysis of a longer horizon,
        // which max_horizon refuses.
        self.with_full(k, u, |full| self.plant.state_jacobian(k, x, full, out))
    }
    /// The plant's horizon, and no longer than the known inputs.
    fn max_horizon(&self) -> Option<usize> {
        let known = self.known.len() / self.inputs;
        Some(self.plant.max_horizon().map_or(known, |m| m.min(known)))
    }
    /// Known inputs make a linear plant affine: its linearisation still does not depend
    /// on the trajectory.
    fn is_linear(&self) -> bool {
        self.plant.is_linear()
    }
}
