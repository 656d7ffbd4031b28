//! Input saturation as a property of the plant: an actuator that gives at most
//! `upper[j]` and at least `lower[j]` on input channel j. The plant clips every input
//! it is given; a learning run also projects every input a law computes onto the limits
//! before it is applied (so that no law winds up an input the actuator cannot give) and
//! counts, per trial, the samples at a limit ([`crate::LearningResult::saturated`]). The
//! constrained law takes the limits as bounds of its QP.

use std::sync::Arc;

use nalgebra::DMatrix;

use crate::error::IlcError;
use crate::plant::Plant;

/// Per-channel input limits `lower[j] <= u_j(k) <= upper[j]`; an infinite value is no
/// limit on that side.
#[derive(Debug, Clone, PartialEq)]
pub struct InputLimits {
    /// The lower limit of each input channel (r values).
    pub lower: Vec<f64>,
    /// The upper limit of each input channel (r values).
    pub upper: Vec<f64>,
}

impl InputLimits {
    /// Checks r values each, no NaN, `lower <= upper`, and not -inf as an upper or +inf as
    /// a lower limit.
    pub fn new(lower: Vec<f64>, upper: Vec<f64>, inputs: usize) -> Result<Self, IlcError> {
        for (what, values) in [("u_min", &lower), ("u_max", &upper)] {
            if values.len() != inputs {
                return Err(IlcError::DimensionMismatch {
                    what,
                    expected: format!("{inputs} values (one per input)"),
                    got: format!("{} values", values.len()),
                });
            }
        }
        for (j, (&lo, &hi)) in lower.iter().zip(&upper).enumerate() {
            if lo.is_nan() || lo == f64::INFINITY {
                return Err(IlcError::InvalidParameter { what: "u_min", message: format!("input {j}: must be a number or -inf, got {lo}") });
            }
            if hi.is_nan() || hi == f64::NEG_INFINITY {
                return Err(IlcError::InvalidParameter { what: "u_max", message: format!("input {j}: must be a number or inf, got {hi}") });
            }
            if lo > hi {
                return Err(IlcError::InvalidParameter { what: "u_min", message: format!("input {j}: u_min = {lo} is above u_max = {hi}") });
            }
        }
        Ok(InputLimits { lower, upper })
    }

    /// Clips the time-major input `u` (steps x r) onto the limits in place.
    pub fn project(&self, u: &mut [f64]) {
        let r = self.lower.len();
        for (i, v) in u.iter_mut().enumerate() {
            *v = v.clamp(self.lower[i % r], self.upper[i % r]);
        }
    }

    /// How many samples of the time-major input `u` (steps x r) are at a limit: within
    /// 1e-9 (1 + |limit|) of it or beyond (the constrained law's interior-point solution
    /// meets an active bound to the solver's tolerance, not exactly).
    pub fn at_limits(&self, u: &[f64]) -> usize {
        let r = self.lower.len();
        let near = |v: f64, limit: f64| (v - limit).abs() <= AT_LIMIT * (1.0 + limit.abs());
        u.iter()
            .enumerate()
            .filter(|&(i, &v)| {
                let (lo, hi) = (self.lower[i % r], self.upper[i % r]);
                v <= lo || v >= hi || near(v, lo) || near(v, hi)
            })
            .count()
    }
}

/// `plant` behind actuators with [`InputLimits`]: its step is the plant's at the clipped
/// input. The Jacobians are the plant's (the one-sided ones at a limit): a learning run
/// applies only inputs within the limits.
#[derive(Clone)]
pub struct Saturated {
    plant: Arc<dyn Plant + Send + Sync>,
    limits: InputLimits,
}

impl std::fmt::Debug for Saturated {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Saturated")
            .field("dims (p, r, m)", &(self.plant.state_dim(), self.plant.input_dim(), self.plant.output_dim()))
            .field("limits", &self.limits)
            .finish()
    }
}

/// The relative distance within which an input counts as at its limit.
const AT_LIMIT: f64 = 1e-9;

/// Inputs above this many are clipped on the heap (a step allocates).
const STACK_INPUTS: usize = 16;

impl Saturated {
    /// `plant` with input limits of its r inputs (see [`InputLimits::new`]).
    pub fn new(plant: Arc<dyn Plant + Send + Sync>, lower: Vec<f64>, upper: Vec<f64>) -> Result<Self, IlcError> {
        crate::rollout::check_dims(&*plant)?;
        let limits = InputLimits::new(lower, upper, plant.input_dim())?;
        Ok(Saturated { plant, limits })
    }

    /// `f(u clipped)`, the clipped input on the stack when it fits.
    #[inline]
    fn with_clipped<T>(&self, u: &[f64], f: impl FnOnce(&[f64]) -> T) -> T {
        let clip = |out: &mut [f64]| {
            for ((o, &v), (&lo, &hi)) in out.iter_mut().zip(u).zip(self.limits.lower.iter().zip(&self.limits.upper)) {
                *o = v.clamp(lo, hi);
            }
        };
        if u.len() <= STACK_INPUTS {
            let mut buf = [0.0; STACK_INPUTS];
            clip(&mut buf[..u.len()]);
            f(&buf[..u.len()])
        } else {
            let mut buf = vec![0.0; u.len()];
            clip(&mut buf);
            f(&buf)
        }
    }
}

impl Plant for Saturated {
    fn state_dim(&self) -> usize {
        self.plant.state_dim()
    }
    fn input_dim(&self) -> usize {
        self.plant.input_dim()
    }
    fn output_dim(&self) -> usize {
        self.plant.output_dim()
    }
    fn step(&self, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) {
        self.with_clipped(u, |u| self.plant.step(k, x, u, x_next))
    }
    fn output(&self, k: usize, x: &[f64], y: &mut [f64]) {
        self.plant.output(k, x, y)
    }
    fn input_matrix(&self, k: usize, x: &[f64], out: &mut DMatrix<f64>) {
        self.plant.input_matrix(k, x, out)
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
        self.with_clipped(u, |u| self.plant.state_jacobian(k, x, u, out))
    }
    fn max_horizon(&self) -> Option<usize> {
        self.plant.max_horizon()
    }
    /// Linear within the limits, which is where a learning run keeps its inputs.
    fn is_linear(&self) -> bool {
        self.plant.is_linear()
    }
    fn input_limits(&self) -> Option<&InputLimits> {
        Some(&self.limits)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plants::SingleLink;

    #[test]
    fn the_step_is_the_plants_at_the_clipped_input() {
        let link = Arc::new(SingleLink::new(crate::plants::SingleLinkParams::REPRODUCTION).expect("the paper's link"));
        let sat = Saturated::new(link.clone(), vec![-1.0], vec![1.5]).expect("limits");
        let x = [0.3, -0.2];
        for (u, clipped) in [(2.0, 1.5), (-3.0, -1.0), (0.7, 0.7)] {
            let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
            sat.step(4, &x, &[u], &mut a);
            link.step(4, &x, &[clipped], &mut b);
            assert_eq!(a, b);
        }
        let limits = sat.input_limits().expect("limits");
        let mut u = vec![2.0, -3.0, 0.5, 1.5 - 1e-12, 1.4];
        assert_eq!(limits.at_limits(&u), 3);
        limits.project(&mut u);
        assert_eq!(u, vec![1.5, -1.0, 0.5, 1.5 - 1e-12, 1.4]);
        assert_eq!(limits.at_limits(&u), 3);
    }

    #[test]
    fn bad_limits_are_named() {
        let link: Arc<dyn Plant + Send + Sync> = Arc::new(SingleLink::new(crate::plants::SingleLinkParams::REPRODUCTION).expect("the paper's link"));
        let err = |lo: Vec<f64>, hi: Vec<f64>| Saturated::new(link.clone(), lo, hi).expect_err("refused").to_string();
        assert!(err(vec![1.0], vec![0.0]).contains("u_min"));
        assert!(err(vec![f64::NAN], vec![0.0]).contains("u_min"));
        assert!(err(vec![0.0], vec![f64::NEG_INFINITY]).contains("u_max"));
        assert!(err(vec![0.0, 0.0], vec![1.0, 1.0]).contains("u_min"));
    }
}
