//! The plant of eqs. (1)-(2):
//!
//! ```text
//! x(k+1) = f(x(k), k) + B(x(k), k) u(k) + w(k)      (1)
//! y(k)   = A(k) x(k) + v(k)                          (2)
//! ```
//!
//! with x in R^p, u in R^r, y in R^m. The disturbances w, v are added by the rollout;
//! a plant only describes f, B and A.

use nalgebra::DMatrix;

use crate::lane_group::LaneBatch;

/// A plant of the form (1)-(2). Implement it for your own model.
///
/// All vectors are plain slices so that any storage works (arrays, `Vec`, nalgebra
/// vectors via `as_slice()`); the rollout calls [`Plant::step`] and [`Plant::output`]
/// once per time step with output parameters, so implementations should not allocate.
/// Matrices are column-major nalgebra matrices, pre-sized by the caller.
///
/// The slices the rollout passes always have the lengths the plant declares; an
/// implementation may index them without checks.
pub trait Plant {
    /// p, the state dimension.
    fn state_dim(&self) -> usize;
    /// r, the input dimension.
    fn input_dim(&self) -> usize;
    /// m, the output dimension.
    fn output_dim(&self) -> usize;

    /// `x_next = f(x, k) + B(x, k) u`, eq. (1) without the disturbance w.
    fn step(&self, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]);

    /// `y = A(k) x`, eq. (2) without the disturbance v.
    fn output(&self, k: usize, x: &[f64], y: &mut [f64]);

    /// Writes B(x, k) (p x r) into `out`.
    fn input_matrix(&self, k: usize, x: &[f64], out: &mut DMatrix<f64>);

    /// Writes A(k) (m x p, the paper's name for the output matrix) into `out`.
    fn output_matrix(&self, k: usize, out: &mut DMatrix<f64>);

    /// Whether B depends on x. When it does not, condition (4) evaluated at any state
    /// is exact; when it does, an evaluation along chosen states is an estimate.
    fn input_matrix_depends_on_state(&self) -> bool {
        true
    }

    /// Whether A(k) and B(x, k) are the same at every k (a time-invariant plant, or one
    /// whose time-varying part is in f alone): condition (4) at a fixed state, or at
    /// any states when B does not depend on x, is then that of one step. Default false.
    fn matrices_time_invariant(&self) -> bool {
        false
    }

    /// Writes the Jacobian d/dx [f(x, k) + B(x, k) u] (p x p) into `out`.
    ///
    /// The default is a central finite difference of [`Plant::step`] (step
    /// 1e-6 max(1, |x_j|), error about 1e-10 relative for smooth plants); plants with a
    /// closed form override it. Used by the analysis (linearisation, Lipschitz
    /// estimates), not by the rollout.
    fn state_jacobian(&self, k: usize, x: &[f64], u: &[f64], out: &mut DMatrix<f64>) {
        finite_difference_jacobian(self, k, x, u, out)
    }

    /// The longest horizon n the plant is defined for (a time-varying plant given as a
    /// finite sequence); `None` for no limit. The rollout refuses longer horizons.
    fn max_horizon(&self) -> Option<usize> {
        None
    }

    /// Whether the plant is linear: f(x, k) = F_k x and B independent of x, so that its
    /// linearisation (F_k, B_k, A(k)) does not depend on the trajectory and the
    /// model-based laws compute it once. Default false.
    fn is_linear(&self) -> bool {
        false
    }

    /// The limits of the plant's actuators, if it has any ([`crate::plants::Saturated`]):
    /// a learning run then projects every input a law computes onto them, and the
    /// constrained law takes them as bounds. Default `None`.
    fn input_limits(&self) -> Option<&crate::plants::InputLimits> {
        None
    }

    /// The built-in plant this is, if it is one: learning runs then call it without
    /// going through this trait object or wrapper at every step, and use its fused
    /// kernels. Every plant outside the crate keeps the default, `None`.
    fn builtin(&self) -> Option<Builtin<'_>> {
        None
    }

    /// The plant's own lane kernel for batches under law (3), if it has one
    /// ([`crate::lane_group`]; the expression plants of ilc-expr do). A wrapper that
    /// changes the plant's numbers must keep the default, `None`.
    fn lane_batch(&self) -> Option<&dyn LaneBatch> {
        None
    }
}

/// A reference to a built-in plant (see [`Plant::builtin`]). The single link has fused
/// kernels of law (3) for single runs and batches; they give the general engine's
/// numbers bit for bit.
#[derive(Debug, Clone, Copy)]
#[non_exhaustive]
pub enum Builtin<'a> {
    SingleLink(&'a crate::plants::SingleLink),
    LinearTimeVarying(&'a crate::plants::LinearTimeVarying),
    TwoLinkArm(&'a crate::plants::TwoLinkArm),
}

impl<P: Plant + ?Sized> Plant for &P {
    fn state_dim(&self) -> usize {
        (**self).state_dim()
    }
    fn input_dim(&self) -> usize {
        (**self).input_dim()
    }
    fn output_dim(&self) -> usize {
        (**self).output_dim()
    }
    fn step(&self, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) {
        (**self).step(k, x, u, x_next)
    }
    fn output(&self, k: usize, x: &[f64], y: &mut [f64]) {
        (**self).output(k, x, y)
    }
    fn input_matrix(&self, k: usize, x: &[f64], out: &mut DMatrix<f64>) {
        (**self).input_matrix(k, x, out)
    }
    fn output_matrix(&self, k: usize, out: &mut DMatrix<f64>) {
        (**self).output_matrix(k, out)
    }
    fn input_matrix_depends_on_state(&self) -> bool {
        (**self).input_matrix_depends_on_state()
    }
    fn max_horizon(&self) -> Option<usize> {
        (**self).max_horizon()
    }
    fn state_jacobian(&self, k: usize, x: &[f64], u: &[f64], out: &mut DMatrix<f64>) {
        (**self).state_jacobian(k, x, u, out)
    }
    fn is_linear(&self) -> bool {
        (**self).is_linear()
    }
    fn builtin(&self) -> Option<Builtin<'_>> {
        (**self).builtin()
    }
    fn lane_batch(&self) -> Option<&dyn LaneBatch> {
        (**self).lane_batch()
    }
    fn input_limits(&self) -> Option<&crate::plants::InputLimits> {
        (**self).input_limits()
    }
}

/// Central finite-difference Jacobian of [`Plant::step`] in x: the default of
/// [`Plant::state_jacobian`].
pub fn finite_difference_jacobian<P: Plant + ?Sized>(plant: &P, k: usize, x: &[f64], u: &[f64], out: &mut DMatrix<f64>) {
    let p = plant.state_dim();
    let mut xp = x.to_vec();
    let mut plus = vec![0.0; p];
    let mut minus = vec![0.0; p];
    for j in 0..p {
        let h = 1e-6 * x[j].abs().max(1.0);
        xp[j] = x[j] + h;
        plant.step(k, &xp, u, &mut plus);
        xp[j] = x[j] - h;
        plant.step(k, &xp, u, &mut minus);
        xp[j] = x[j];
        for i in 0..p {
            out[(i, j)] = (plus[i] - minus[i]) / (2.0 * h);
        }
    }
}
