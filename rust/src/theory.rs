//! The constants and bounds of the theorem's proof, eqs. (6)-(20).
//!
//! With b_L >= ||L(k)||, b_A >= ||A(k)||, b_B >= ||B(x, k)||, Lipschitz constants c_f and
//! c_B of f and B (A2), b_ud >= ||u_d(k)||, disturbance bounds b_w, b_v (A4), b_x0 (A5),
//! rho of condition (4), and horizon n:
//!
//! ```text
//! h1 = c_f + b_ud c_B,   h2 = b_L b_A h1,   b1 = b_L (b_A b_w + b_v)          (6)
//! s(alpha) = (1 - (h1/alpha)^n) / (alpha - h1),   alpha > max(1, h1)
//! rho_hat(alpha) = rho + h2 b_B s(alpha)                                      (14)
//! eps(alpha) = b1 + h2 b_x0 + h2 b_w s(alpha)                                 (13)
//! limsup ||du||_alpha <= eps / (1 - rho_hat)                                  (15)
//! limsup ||dx||_alpha <= b_B s eps / (1 - rho_hat) + b_w s + b_x0             (18)
//! limsup ||dy||_alpha <= b_A (bound 18) + b_v                                 (20)
//! ```
//!
//! (20) uses b_A for the paper's undefined c_g (docs/maths.md, "The theorem and the bounds"). Each bound holds
//! in the sup-norm times alpha^n (`||q||_inf <= alpha^n ||q||_alpha`).

use crate::error::IlcError;

/// The constants the bounds are built from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProofConstants {
    /// rho of condition (4).
    pub rho: f64,
    /// sup_k ||L(k)||.
    pub b_l: f64,
    /// sup_k ||A(k)||.
    pub b_a: f64,
    /// sup_{x,k} ||B(x, k)||.
    pub b_b: f64,
    /// Lipschitz constant of f in x (A2).
    pub c_f: f64,
    /// Lipschitz constant of B in x (A2).
    pub c_b: f64,
    /// sup_k ||u_d(k)||.
    pub b_ud: f64,
    /// Bound of ||w_i(k)|| (A4).
    pub b_w: f64,
    /// Bound of ||v_i(k)|| (A4).
    pub b_v: f64,
    /// Bound of ||x_i(0) - x_d(0)|| (A5).
    pub b_x0: f64,
    /// The horizon n (time k = 0..n).
    pub horizon: usize,
}

/// The bounds at one alpha. `*_alpha` are in the alpha-norm, `*_sup` the same bounds in
/// the sup-norm (times alpha^n; may be astronomically loose, or infinite in f64).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub alpha: f64,
    pub s: f64,
    pub rho_hat: f64,
    pub eps: f64,
    pub du_alpha: f64,
    pub dx_alpha: f64,
    pub dy_alpha: f64,
    pub du_sup: f64,
    pub dx_sup: f64,
    pub dy_sup: f64,
}

impl ProofConstants {
    /// Checks that every constant is finite and >= 0, and the horizon >= 1.
    pub fn validate(&self) -> Result<(), IlcError> {
        for (what, v) in [
            ("rho", self.rho),
            ("b_L", self.b_l),
            ("b_A", self.b_a),
            ("b_B", self.b_b),
            ("c_f", self.c_f),
            ("c_B", self.c_b),
            ("b_ud", self.b_ud),
            ("b_w", self.b_w),
            ("b_v", self.b_v),
            ("b_x0", self.b_x0),
        ] {
            crate::error::check_nonnegative(what, v)?;
        }
        if self.horizon == 0 {
            return Err(IlcError::InvalidParameter { what: "horizon", message: "must be >= 1 step".into() });
        }
        Ok(())
    }

    /// h1 = c_f + b_ud c_B.
    pub fn h1(&self) -> f64 {
        self.c_f + self.b_ud * self.c_b
    }

    /// h2 = b_L b_A h1.
    pub fn h2(&self) -> f64 {
        self.b_l * self.b_a * self.h1()
    }

    /// b1 = b_L (b_A b_w + b_v).
    pub fn b1(&self) -> f64 {
        self.b_l * (self.b_a * self.b_w + self.b_v)
    }

    /// alpha must exceed this: max(1, h1).
    pub fn alpha_floor(&self) -> f64 {
        self.h1().max(1.0)
    }

    /// s(alpha) = (1 - (h1/alpha)^n) / (alpha - h1), for alpha > max(1, h1).
    pub fn s(&self, alpha: f64) -> f64 {
        let h1 = self.h1();
        let ratio = h1 / alpha;
        // (1 - ratio^n) / (alpha - h1) without cancellation when alpha is near h1:
        // 1 - ratio^n = -expm1(n ln ratio).
        let one_minus = if ratio > 0.0 { -(self.horizon as f64 * ratio.ln()).exp_m1() } else { 1.0 };
        one_minus / (alpha - h1)
    }

    /// rho_hat(alpha) of (14).
    pub fn rho_hat(&self, alpha: f64) -> f64 {
        self.rho + self.h2() * self.b_b * self.s(alpha)
    }

    /// eps(alpha) of (13).
    pub fn eps(&self, alpha: f64) -> f64 {
        self.b1() + self.h2() * self.b_x0 + self.h2() * self.b_w * self.s(alpha)
    }

    /// The bounds (15), (18), (20) at `alpha`. Errors when alpha <= max(1, h1) or
    /// rho_hat(alpha) >= 1 (then (12) is no contraction and the theorem gives nothing).
    pub fn bounds(&self, alpha: f64) -> Result<Bounds, IlcError> {
        self.validate()?;
        let floor = self.alpha_floor();
        if !(alpha.is_finite() && alpha > floor) {
            return Err(IlcError::InvalidParameter { what: "alpha", message: format!("must be finite and > max(1, h1) = {floor}, got {alpha}") });
        }
        let s = self.s(alpha);
        let rho_hat = self.rho_hat(alpha);
        if !(rho_hat < 1.0) {
            return Err(IlcError::InvalidParameter {
                what: "alpha",
                message: format!("rho_hat({alpha}) = {rho_hat} >= 1: (12) is not a contraction"),
            });
        }
        let eps = self.eps(alpha);
        let du = eps / (1.0 - rho_hat);
        let dx = self.b_b * s * du + self.b_w * s + self.b_x0;
        let dy = self.b_a * dx + self.b_v;
        // Each is >= 0 by construction (and rho_hat >= rho): a value that is not says the
        // arithmetic left the floating-point range, and is not returned as a bound.
        for (what, v) in [("s", s), ("rho_hat - rho", rho_hat - self.rho), ("eps", eps), ("bound (15)", du), ("bound (18)", dx), ("bound (20)", dy)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(IlcError::InvalidParameter {
                    what: "constants",
                    message: format!("{what} at alpha = {alpha} is {v}, not a finite number >= 0: the constants are beyond the floating-point range"),
                });
            }
        }
        let scale = alpha.powf(self.horizon as f64);
        // A zero bound stays zero in the sup-norm (0 * inf would be NaN); a positive one
        // times an overflowing alpha^n is honestly infinite.
        let sup = |bound: f64| if bound == 0.0 { 0.0 } else { bound * scale };
        Ok(Bounds { alpha, s, rho_hat, eps, du_alpha: du, dx_alpha: dx, dy_alpha: dy, du_sup: sup(du), dx_sup: sup(dx), dy_sup: sup(dy) })
    }

    /// The infimum of the alphas with rho_hat(alpha) < 1 (rho_hat decreases in alpha);
    /// `None` when rho >= 1, since then no alpha works.
    pub fn smallest_alpha(&self) -> Option<f64> {
        self.alpha_for_rho_hat(1.0)
    }

    /// The infimum of the alphas with rho_hat(alpha) < target, for rho < target <= 1:
    /// the floor max(1, h1) when rho_hat is below target just above it, else the root of
    /// rho_hat(alpha) = target by bisection.
    pub fn alpha_for_rho_hat(&self, target: f64) -> Option<f64> {
        if !(self.rho < target) || self.validate().is_err() {
            return None;
        }
        let floor = self.alpha_floor();
        let near = floor * (1.0 + 1e-12) + 1e-300;
        if self.rho_hat(near) < target {
            return Some(floor);
        }
        let mut hi = floor * 2.0 + 1.0;
        while !(self.rho_hat(hi) < target) {
            hi *= 2.0;
            if !hi.is_finite() {
                return None;
            }
        }
        let mut lo = near;
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if self.rho_hat(mid) < target {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        Some(hi)
    }

    /// The alpha that minimises the sup-norm form of bound (20), alpha^n times the
    /// alpha-norm bound on ||dy||: a larger alpha weakens the alpha-norm, a smaller one
    /// makes rho_hat approach 1. Found on a log grid, then refined by golden section.
    /// Without disturbances every bound is 0 at every admissible alpha; then the alpha
    /// with rho_hat = (1 + rho) / 2, a contraction with margin.
    pub fn best_alpha(&self) -> Option<f64> {
        let lo = self.smallest_alpha()?;
        if self.b1() + self.h2() * (self.b_x0 + self.b_w) == 0.0 {
            let mid = self.alpha_for_rho_hat(0.5 * (1.0 + self.rho))?;
            return Some(mid * (1.0 + 1e-12) + 1e-12);
        }
        let lo = lo * (1.0 + 1e-9) + 1e-12;
        let cost = |log_a: f64| -> f64 {
            match self.bounds(log_a.exp()) {
                Ok(b) => self.horizon as f64 * log_a + b.dy_alpha.ln(),
                Err(_) => f64::INFINITY,
            }
        };
        let (l0, l1) = (lo.ln(), (lo * 1e3).ln());
        let grid = 400;
        let mut best = (f64::INFINITY, l0);
        for i in 0..=grid {
            let t = l0 + (l1 - l0) * i as f64 / grid as f64;
            let c = cost(t);
            if c < best.0 {
                best = (c, t);
            }
        }
        let step = (l1 - l0) / grid as f64;
        let (mut a, mut b) = ((best.1 - step).max(l0), (best.1 + step).min(l1));
        let g = 0.5 * (5f64.sqrt() - 1.0);
        for _ in 0..100 {
            let c = b - g * (b - a);
            let d = a + g * (b - a);
            if cost(c) < cost(d) {
                b = d;
            } else {
                a = c;
            }
        }
        Some((0.5 * (a + b)).exp())
    }
}
