//! A planar two-link arm in a vertical plane: 4 states, 2 inputs, 4 outputs, so that
//! multi-input multi-output learning with a state-dependent B(x, k) is exercised.

use nalgebra::DMatrix;

use crate::error::{check_nonnegative, check_positive, IlcError};
use crate::plant::Plant;

/// Physical parameters of [`TwoLinkArm`] (SI units). Link i has mass `m_i`, length `l_i`,
/// centre of mass at `lc_i` from its joint, inertia `inertia_i` about its centre of mass,
/// and viscous joint damping `damping_i`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoLinkArmParams {
    /// Mass of link 1.
    pub m1: f64,
    /// Mass of link 2.
    pub m2: f64,
    /// Length of link 1.
    pub l1: f64,
    /// Distance of link 1's centre of mass from joint 1.
    pub lc1: f64,
    /// Distance of link 2's centre of mass from joint 2.
    pub lc2: f64,
    /// Inertia of link 1 about its centre of mass.
    pub inertia1: f64,
    /// Inertia of link 2 about its centre of mass.
    pub inertia2: f64,
    /// Viscous damping of joint 1.
    pub damping1: f64,
    /// Viscous damping of joint 2.
    pub damping2: f64,
    /// Gravitational acceleration g.
    pub gravity: f64,
    /// Sampling interval of the Euler discretisation.
    pub dt: f64,
}

impl TwoLinkArmParams {
    /// A light arm (1 kg and 0.8 kg links of 0.5 m and 0.4 m), sampled at 10 ms.
    pub const DEFAULT: TwoLinkArmParams = TwoLinkArmParams {
        m1: 1.0,
        m2: 0.8,
        l1: 0.5,
        lc1: 0.25,
        lc2: 0.2,
        inertia1: 1.0 / 12.0 * 1.0 * 0.25,
        inertia2: 1.0 / 12.0 * 0.8 * 0.16,
        damping1: 0.5,
        damping2: 0.5,
        gravity: 9.81,
        dt: 0.01,
    };
}

/// Two-link planar arm, Euler-discretised:
///
/// ```text
/// x = (q1, q2, q1', q2'),  u = joint torques (tau1, tau2),  y = x  (A = I)
/// M(q) q'' + c(q, q') + D q' + g(q) = tau
/// f(x) = ( q + dt q',  q' - dt M(q)^-1 [c(q, q') + D q' + g(q)] )
/// B(x) = ( 0, dt M(q)^-1 )
/// ```
///
/// with M11 = a1 + 2 a2 cos q2, M12 = a3 + a2 cos q2, M22 = a3,
/// a1 = I1 + I2 + m1 lc1^2 + m2 (l1^2 + lc2^2), a2 = m2 l1 lc2, a3 = I2 + m2 lc2^2,
/// c = a2 sin q2 (-(2 q1' q2' + q2'^2), q1'^2), and
/// g = ((m1 lc1 + m2 l1) g cos q1 + m2 lc2 g cos(q1 + q2), m2 lc2 g cos(q1 + q2)).
/// Outputs include the rates because with Euler's method the angles alone have relative
/// degree two, and A(k+1) B would be zero (assumption A3).
#[derive(Debug, Clone, PartialEq)]
pub struct TwoLinkArm {
    params: TwoLinkArmParams,
    a1: f64,
    a2: f64,
    a3: f64,
}

impl TwoLinkArm {
    /// Checks the parameters: masses, lengths and inertias >= 0, dt > 0, and an inertia
    /// matrix that is positive definite.
    pub fn new(p: TwoLinkArmParams) -> Result<Self, IlcError> {
        for (what, v) in [
            ("m1", p.m1),
            ("m2", p.m2),
            ("l1", p.l1),
            ("lc1", p.lc1),
            ("lc2", p.lc2),
            ("inertia1", p.inertia1),
            ("inertia2", p.inertia2),
            ("damping1", p.damping1),
            ("damping2", p.damping2),
            ("g", p.gravity),
        ] {
            check_nonnegative(what, v)?;
        }
        check_positive("dt", p.dt)?;
        let a1 = p.inertia1 + p.inertia2 + p.m1 * p.lc1 * p.lc1 + p.m2 * (p.l1 * p.l1 + p.lc2 * p.lc2);
        let a2 = p.m2 * p.l1 * p.lc2;
        let a3 = p.inertia2 + p.m2 * p.lc2 * p.lc2;
        // det M = a1 a3 - a3^2 - a2^2 cos^2 q2 >= a1 a3 - a3^2 - a2^2 for all q2.
        check_positive("inertia matrix determinant (min over q2)", a1 * a3 - a3 * a3 - a2 * a2)?;
        Ok(TwoLinkArm { params: p, a1, a2, a3 })
    }

    /// The parameters the arm was built from.
    pub fn params(&self) -> TwoLinkArmParams {
        self.params
    }

    /// M(q)^-1 as (i11, i12, i22).
    #[inline]
    fn inverse_inertia(&self, q2: f64) -> (f64, f64, f64) {
        let c2 = q2.cos();
        let m11 = self.a1 + 2.0 * self.a2 * c2;
        let m12 = self.a3 + self.a2 * c2;
        let m22 = self.a3;
        let det = m11 * m22 - m12 * m12;
        (m22 / det, -m12 / det, m11 / det)
    }
}

impl Plant for TwoLinkArm {
    fn builtin(&self) -> Option<crate::plant::Builtin<'_>> {
        Some(crate::plant::Builtin::TwoLinkArm(self))
    }
    fn state_dim(&self) -> usize {
        4
    }
    fn input_dim(&self) -> usize {
        2
    }
    fn output_dim(&self) -> usize {
        4
    }

    fn step(&self, _k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) {
        let p = &self.params;
        let (q1, q2, w1, w2) = (x[0], x[1], x[2], x[3]);
        let (i11, i12, i22) = self.inverse_inertia(q2);
        let s2 = q2.sin();
        let g12 = p.m2 * p.lc2 * p.gravity * (q1 + q2).cos();
        // c(q, q') + D q' + g(q)
        let h1 = -self.a2 * s2 * (2.0 * w1 * w2 + w2 * w2) + p.damping1 * w1 + (p.m1 * p.lc1 + p.m2 * p.l1) * p.gravity * q1.cos() + g12;
        let h2 = self.a2 * s2 * w1 * w1 + p.damping2 * w2 + g12;
        x_next[0] = q1 + p.dt * w1;
        x_next[1] = q2 + p.dt * w2;
        x_next[2] = w1 - p.dt * (i11 * h1 + i12 * h2) + p.dt * (i11 * u[0] + i12 * u[1]);
        x_next[3] = w2 - p.dt * (i12 * h1 + i22 * h2) + p.dt * (i12 * u[0] + i22 * u[1]);
    }

    fn output(&self, _k: usize, x: &[f64], y: &mut [f64]) {
        y[..4].copy_from_slice(&x[..4]);
    }

    fn input_matrix(&self, _k: usize, x: &[f64], out: &mut DMatrix<f64>) {
        let dt = self.params.dt;
        let (i11, i12, i22) = self.inverse_inertia(x[1]);
        out.fill(0.0);
        out[(2, 0)] = dt * i11;
        out[(2, 1)] = dt * i12;
        out[(3, 0)] = dt * i12;
        out[(3, 1)] = dt * i22;
    }

    fn output_matrix(&self, _k: usize, out: &mut DMatrix<f64>) {
        out.fill_with_identity();
    }

    fn matrices_time_invariant(&self) -> bool {
        true
    }
}
