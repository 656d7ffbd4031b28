//! The paper's experiment: a DC motor driving a single rigid link through a gear,
//! eqs. (21)-(26), discretised by Euler's method with step `dt` (the paper's Delta).

use nalgebra::DMatrix;

use crate::error::{check_nonnegative, check_positive, IlcError};
use crate::plant::Plant;

/// DC motor + gear + link, eqs. (21)-(26).
///
/// State x = (theta_m, omega_m) (motor angle and rate), input u = motor torque,
/// output y = (theta_l, omega_l) = x / n (link angle and rate, eqs. 22, 25, 26).
///
/// ```text
/// J = Jm + Jl / n^2,   Bt = Bm + Bl / n^2
/// f(x) = ( x1 + dt x2,  x2 + dt/J [ -Bt x2 - (M g l / n) sin(x1 / n) ] )   (23)
/// B    = ( 0, dt / J )                                                   (24)
/// A    = I / n                                                           (26)
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct SingleLink {
    n: f64,
    jm: f64,
    jl: f64,
    bm: f64,
    bl: f64,
    mass: f64,
    gravity: f64,
    length: f64,
    dt: f64,
    // Derived once: the step uses only these. x * (1/n) instead of x / n: a division is
    // the slowest operation of the step.
    inv_n: f64,
    dt_over_j: f64,
    damping: f64,
    gravity_torque: f64,
}

/// Physical parameters of [`SingleLink`], in SI units at the motor side
/// (inertia kg m^2, damping N m s/rad, mass kg, lengths m, time s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SingleLinkParams {
    /// Gear ratio n.
    pub n: f64,
    /// Motor inertia Jm.
    pub jm: f64,
    /// Link inertia Jl.
    pub jl: f64,
    /// Motor damping Bm.
    pub bm: f64,
    /// Link damping Bl.
    pub bl: f64,
    /// Lumped mass M.
    pub mass: f64,
    /// Gravitational acceleration g.
    pub gravity: f64,
    /// Distance l of the centre of mass from the axis.
    pub length: f64,
    /// Sampling interval Delta.
    pub dt: f64,
}

impl SingleLinkParams {
    /// The constants this project uses to reproduce the paper's experiment (the paper does
    /// not give its own). With the paper's gains l1 = l2 = 2 they give
    /// rho = |1 - 2 dt / (n J)| = 7/17 ~ 0.412 in condition (4); docs/experiment.md explains
    /// the choice.
    pub const REPRODUCTION: SingleLinkParams =
        SingleLinkParams { n: 10.0, jm: 0.012, jl: 0.5, bm: 0.2, bl: 2.0, mass: 2.0, gravity: 9.81, length: 0.25, dt: 0.05 };
}

impl SingleLink {
    /// Checks the parameters: n, Jm + Jl/n^2 and dt must be > 0, the others >= 0.
    pub fn new(p: SingleLinkParams) -> Result<Self, IlcError> {
        check_positive("n", p.n)?;
        check_nonnegative("Jm", p.jm)?;
        check_nonnegative("Jl", p.jl)?;
        check_nonnegative("Bm", p.bm)?;
        check_nonnegative("Bl", p.bl)?;
        check_nonnegative("M", p.mass)?;
        check_nonnegative("g", p.gravity)?;
        check_nonnegative("l", p.length)?;
        check_positive("dt", p.dt)?;
        let j = p.jm + p.jl / (p.n * p.n);
        check_positive("Jm + Jl/n^2", j)?;
        Ok(SingleLink {
            n: p.n,
            jm: p.jm,
            jl: p.jl,
            bm: p.bm,
            bl: p.bl,
            mass: p.mass,
            gravity: p.gravity,
            length: p.length,
            dt: p.dt,
            inv_n: 1.0 / p.n,
            dt_over_j: p.dt / j,
            damping: p.bm + p.bl / (p.n * p.n),
            gravity_torque: p.mass * p.gravity * p.length / p.n,
        })
    }

    /// The parameters the plant was built from.
    pub fn params(&self) -> SingleLinkParams {
        SingleLinkParams {
            n: self.n,
            jm: self.jm,
            jl: self.jl,
            bm: self.bm,
            bl: self.bl,
            mass: self.mass,
            gravity: self.gravity,
            length: self.length,
            dt: self.dt,
        }
    }

    /// The total inertia at the motor, J = Jm + Jl / n^2.
    pub fn inertia(&self) -> f64 {
        self.jm + self.jl / (self.n * self.n)
    }

    /// The constants the step uses, (1/n, dt, dt/J, Bt, M g l / n), for kernels and
    /// models that repeat its arithmetic (ilc-expr's `ExpressionPlantSpec::single_link`).
    pub fn step_constants(&self) -> (f64, f64, f64, f64, f64) {
        (self.inv_n, self.dt, self.dt_over_j, self.damping, self.gravity_torque)
    }

    /// The state x = n y that produces link output y (the inverse of eq. 26).
    pub fn state_from_output(&self, y: &[f64; 2]) -> [f64; 2] {
        [self.n * y[0], self.n * y[1]]
    }
}

/// The link's step (eqs. (21)-(26) by Euler's method): x(k+1) from x(k) = (x1, x2), u(k)
/// and sin(x1 / n), with c = (dt, dt/J, Bt, M g l / n), the last four of
/// [`SingleLink::step_constants`]. The sine comes in as an argument so that each path
/// computes it its own way (one call, or a lane group's at once); the rest is written
/// here once. `Plant::step`, the fused learning kernel (single_link_fused.rs) and the
/// lane kernel (single_link_lanes.rs) all evaluate it, so they agree bit for bit; the
/// AVX2 kernel (single_link_avx2.rs) is its transcription into intrinsics, in the same
/// order, and the batch tests (tests/core_batch.rs) hold it to single runs' numbers.
#[inline(always)]
pub(crate) fn euler_step((dt, dt_over_j, damping, gravity_torque): (f64, f64, f64, f64), [x1, x2]: [f64; 2], sin_x1: f64, u: f64) -> [f64; 2] {
    [x1 + dt * x2, x2 + dt_over_j * (-damping * x2 - gravity_torque * sin_x1) + dt_over_j * u]
}

impl Plant for SingleLink {
    fn state_dim(&self) -> usize {
        2
    }
    fn input_dim(&self) -> usize {
        1
    }
    fn output_dim(&self) -> usize {
        2
    }

    #[inline]
    fn step(&self, _k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) {
        let c = (self.dt, self.dt_over_j, self.damping, self.gravity_torque);
        let next = euler_step(c, [x[0], x[1]], crate::trig::sin(x[0] * self.inv_n), u[0]);
        x_next[..2].copy_from_slice(&next);
    }

    #[inline]
    fn output(&self, _k: usize, x: &[f64], y: &mut [f64]) {
        y[0] = x[0] * self.inv_n;
        y[1] = x[1] * self.inv_n;
    }

    fn input_matrix(&self, _k: usize, _x: &[f64], out: &mut DMatrix<f64>) {
        out[(0, 0)] = 0.0;
        out[(1, 0)] = self.dt_over_j;
    }

    fn output_matrix(&self, _k: usize, out: &mut DMatrix<f64>) {
        out.fill(0.0);
        out[(0, 0)] = 1.0 / self.n;
        out[(1, 1)] = 1.0 / self.n;
    }

    fn input_matrix_depends_on_state(&self) -> bool {
        false
    }

    fn matrices_time_invariant(&self) -> bool {
        true
    }

    /// Runs get the fused kernel of law (3) (single_link_fused.rs), batches its lanes.
    fn builtin(&self) -> Option<crate::plant::Builtin<'_>> {
        Some(crate::plant::Builtin::SingleLink(self))
    }

    fn state_jacobian(&self, _k: usize, x: &[f64], _u: &[f64], out: &mut DMatrix<f64>) {
        out[(0, 0)] = 1.0;
        out[(0, 1)] = self.dt;
        out[(1, 0)] = -self.dt_over_j * self.gravity_torque * self.inv_n * crate::trig::cos(x[0] * self.inv_n);
        out[(1, 1)] = 1.0 - self.dt_over_j * self.damping;
    }
}
