//! The model-free gradient law (Huo et al., as IterativeLearningControl2.jl's
//! `ModelFreeILC`): the gradient law's T^T e measured by two extra experiments with
//! time-reversed signals instead of computed from a model.
//!
//! Trial i runs u_i and measures e_i. With û the constant input at the mean of u_i over
//! time (per input), experiment 1 runs û and experiment 2 runs û + α rev(ē_i), where
//! rev(ē)(k) = e(n-k), k = 0..n-1 (the lifted error e(1..n) backwards). Then
//! u_{i+1} = u_i + (β/α) rev(y_2 - y_1), rev over y(1..n). For a linear time-invariant
//! plant G(û + α v) - G(û) = α T v, and reversing T's input and output gives T^T
//! (T is lower block-triangular Toeplitz), so the step is β T^T ē: the gradient law with
//! the plant's own T, which needs no model. It needs r = m, and for MIMO plants a
//! symmetric T (the Markov parameters symmetric, e.g. the same signal as input and
//! output); for a nonlinear or time-varying plant it is an approximation.

use super::{Law, LawState, Next, Problem, Trial};
use crate::error::IlcError;

/// The model-free gradient law with perturbation size α and step size β.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelFree {
    alpha: f64,
    beta: f64,
}

impl ModelFree {
    pub fn new(alpha: f64, beta: f64) -> Self {
        ModelFree { alpha, beta }
    }
}

impl Law for ModelFree {
    fn kind(&self) -> &'static str {
        "model_free"
    }

    fn check(&self, problem: &Problem<'_>) -> Result<(), IlcError> {
        for (what, v) in [("alpha", self.alpha), ("beta", self.beta)] {
            if !(v.is_finite() && v != 0.0) {
                return Err(IlcError::InvalidParameter { what, message: format!("must be finite and nonzero, got {v}") });
            }
        }
        let (_, r, m) = problem.dims;
        if r != m {
            return Err(IlcError::InvalidParameter {
                what: "plant",
                message: format!("the model-free law feeds the reversed error back as an input: it needs r = m, got r = {r}, m = {m}"),
            });
        }
        Ok(())
    }

    fn start(&self, problem: &Problem<'_>) -> Result<Box<dyn LawState>, IlcError> {
        let (_, r, m) = problem.dims;
        let n = problem.horizon;
        Ok(Box::new(ModelFreeRun { law: self.clone(), u: vec![0.0; n * r], y_mean: vec![0.0; (n + 1) * m], rev_e: vec![0.0; n * m] }))
    }

    fn experiments_per_trial(&self) -> usize {
        3
    }
}

/// What a run keeps between the three experiments of a trial: u_i, the reversed error
/// of the trial, and the output of the constant input.
struct ModelFreeRun {
    law: ModelFree,
    u: Vec<f64>,
    y_mean: Vec<f64>,
    rev_e: Vec<f64>,
}

impl LawState for ModelFreeRun {
    fn next_input(&mut self, problem: &Problem<'_>, trial: &Trial<'_>, next: &mut [f64]) -> Result<Next, IlcError> {
        let (_, r, m) = problem.dims;
        let n = problem.horizon;
        match trial.experiment {
            0 => {
                // The trial: keep u_i and rev(ē_i); run û, the mean input.
                self.u.copy_from_slice(trial.input);
                for k in 0..n {
                    self.rev_e[k * m..(k + 1) * m].copy_from_slice(&trial.error[(n - k) * m..(n - k + 1) * m]);
                }
                for j in 0..r {
                    let mean = (0..n).map(|k| self.u[k * r + j]).sum::<f64>() / n as f64;
                    for k in 0..n {
                        next[k * r + j] = mean;
                    }
                }
                Ok(Next::Experiment)
            }
            1 => {
                // û measured; run û + α rev(ē_i).
                self.y_mean.copy_from_slice(trial.output);
                for (v, (&u_hat, &e)) in next.iter_mut().zip(trial.input.iter().zip(&self.rev_e)) {
                    *v = u_hat + self.law.alpha * e;
                }
                Ok(Next::Experiment)
            }
            2 => {
                // u_{i+1} = u_i + (β/α) rev(y_2 - y_1) over y(1..n).
                let scale = self.law.beta / self.law.alpha;
                for k in 0..n {
                    let t = n - k;
                    for j in 0..m {
                        next[k * r + j] = self.u[k * r + j] + scale * (trial.output[t * m + j] - self.y_mean[t * m + j]);
                    }
                }
                Ok(Next::Trial)
            }
            j => Err(IlcError::InvalidParameter {
                what: "experiment",
                message: format!("the model-free law runs 2 extra experiments per trial, got experiment {j}"),
            }),
        }
    }
}
