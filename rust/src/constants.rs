//! The constants of the proof that come from the plant and the law: b_L, b_A, b_B, c_f,
//! c_B (assumptions A2, A3), and condition (4) over a region of states.
//!
//! Built-in plants whose B does not depend on x have closed forms, valid for all x
//! (`exact`). For the others the constants are estimated over a box of states: sampled
//! sups of Jacobian norms, which are lower estimates of the true sups over the box and
//! say nothing outside it (`exact == false`).

use nalgebra::DMatrix;

use crate::error::{check_finite, check_len, IlcError};
use crate::laws::LearningGain;
use crate::noise::SplitMix64;
use crate::norms::{singular_values, spectral_norm};
use crate::plant::Plant;

/// Plant constants of A2-A3.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantConstants {
    /// sup_k ||A(k)||.
    pub b_a: f64,
    /// sup_{x,k} ||B(x, k)||.
    pub b_b: f64,
    /// Lipschitz constant of f in x.
    pub c_f: f64,
    /// Lipschitz constant of B in x.
    pub c_b: f64,
    /// True for closed forms valid for all x; false for estimates over a box.
    pub exact: bool,
}

/// A box of states lo <= x <= hi, sampled at `samples` points (its corners first when
/// there are few enough, then uniform draws from `seed`).
#[derive(Debug, Clone, PartialEq)]
pub struct StateBox {
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
    pub samples: usize,
    pub seed: u64,
}

impl StateBox {
    fn validate(&self, p: usize) -> Result<(), IlcError> {
        check_len("region lower corner", self.lo.len(), p)?;
        check_len("region upper corner", self.hi.len(), p)?;
        check_finite("region lower corner", &self.lo)?;
        check_finite("region upper corner", &self.hi)?;
        if let Some(j) = (0..p).find(|&j| self.lo[j] > self.hi[j]) {
            return Err(IlcError::InvalidParameter { what: "region", message: format!("lower corner exceeds upper corner in coordinate {j}") });
        }
        if let Some(j) = (0..p).find(|&j| !(self.hi[j] - self.lo[j]).is_finite()) {
            return Err(IlcError::InvalidParameter {
                what: "region",
                message: format!("the box is wider than the floating-point range in coordinate {j} (upper - lower overflows)"),
            });
        }
        if self.samples == 0 {
            return Err(IlcError::InvalidParameter { what: "samples", message: "must be >= 1".into() });
        }
        crate::error::check_memory("samples", crate::error::product(&[self.samples, p.max(1)]))
    }

    /// The sample points, (samples) x p.
    pub fn points(&self) -> Vec<Vec<f64>> {
        let p = self.lo.len();
        let mut pts = Vec::with_capacity(self.samples);
        if p < 20 && (1usize << p) <= self.samples / 2 {
            for mask in 0..(1usize << p) {
                pts.push((0..p).map(|j| if mask >> j & 1 == 1 { self.hi[j] } else { self.lo[j] }).collect());
            }
        }
        let mut rng = SplitMix64::new(self.seed);
        while pts.len() < self.samples {
            pts.push((0..p).map(|j| self.lo[j] + (self.hi[j] - self.lo[j]) * rng.next_f64()).collect());
        }
        pts
    }
}

/// sup_k ||L(k)|| over k = 0..n-1.
pub fn gain_bound(gain: &LearningGain, horizon: usize) -> Result<f64, IlcError> {
    (0..horizon).try_fold(0.0_f64, |sup, k| Ok(sup.max(spectral_norm("learning_gain", k, gain.at(k))?)))
}

/// Closed-form constants of the built-in plants, where they exist.
pub trait ExactConstants {
    /// The constants over the horizon n, or `None` when they depend on a region of states.
    fn exact_constants(&self, horizon: usize) -> Option<PlantConstants>;
}

impl ExactConstants for crate::plants::SingleLink {
    /// B = (0, dt/J) and A = I/n are constant, so b_B = dt/J, b_A = 1/n, c_B = 0.
    /// The Jacobian of f is [[1, dt], [-gamma c, a]] with c = cos(x1/n) in [-1, 1],
    /// gamma = dt M g l / (J n^2), a = 1 - dt Bt / J; its spectral norm is convex in c, so
    /// the Lipschitz constant c_f is its value at c = -1 or c = 1, whichever is larger.
    fn exact_constants(&self, _horizon: usize) -> Option<PlantConstants> {
        let p = self.params();
        let j = self.inertia();
        let dt_over_j = p.dt / j;
        let damping = p.bm + p.bl / (p.n * p.n);
        let gamma = dt_over_j * p.mass * p.gravity * p.length / (p.n * p.n);
        let a = 1.0 - dt_over_j * damping;
        // The link's parameters are finite and positive, so these norms are finite.
        let c_f = [-1.0, 1.0]
            .iter()
            .filter_map(|c| spectral_norm("plant jacobian", 0, &DMatrix::from_row_slice(2, 2, &[1.0, p.dt, -gamma * c, a])).ok())
            .fold(0.0, f64::max);
        Some(PlantConstants { b_a: 1.0 / p.n, b_b: dt_over_j, c_f, c_b: 0.0, exact: true })
    }
}

/// The constants of `plant` over a horizon of n steps: closed forms for the single link
/// and linear plants; estimates over `region` for the others.
pub fn plant_constants(plant: &crate::plants::BuiltinPlant, horizon: usize, region: Option<&StateBox>) -> Result<PlantConstants, IlcError> {
    use crate::plants::BuiltinPlant;
    crate::rollout::check_horizon(plant, horizon)?;
    match plant {
        BuiltinPlant::SingleLink(link) => {
            link.exact_constants(horizon).ok_or(IlcError::InvalidParameter { what: "plant", message: "no closed form".into() })
        }
        BuiltinPlant::LinearTimeVarying(_) => {
            // f(x, k) = A_k x, B(x, k) = B_k, output matrix C_k: all exact.
            let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
            let (mut a, mut b, mut c) = (DMatrix::zeros(p, p), DMatrix::zeros(p, r), DMatrix::zeros(m, p));
            let (zeros, zero_u) = (vec![0.0; p], vec![0.0; r]);
            let (mut c_f, mut b_b, mut b_a) = (0.0_f64, 0.0_f64, 0.0_f64);
            for k in 0..horizon {
                plant.state_jacobian(k, &zeros, &zero_u, &mut a);
                plant.input_matrix(k, &zeros, &mut b);
                c_f = c_f.max(spectral_norm("plant state matrix", k, &a)?);
                b_b = b_b.max(spectral_norm("plant input matrix B", k, &b)?);
            }
            for k in 0..=horizon {
                plant.output_matrix(k, &mut c);
                b_a = b_a.max(spectral_norm("plant output matrix A", k, &c)?);
            }
            Ok(PlantConstants { b_a, b_b, c_f, c_b: 0.0, exact: true })
        }
        _ => {
            let region = region.ok_or(IlcError::InvalidParameter {
                what: "region",
                message: "this plant has no closed-form constants: c_f, b_B and c_B are estimated over a region of states; give one".into(),
            })?;
            estimate_constants(plant, horizon, region)
        }
    }
}

/// Sampled estimates of the constants over a box of states, for any plant: c_f as the
/// largest ||d f / d x||, b_B as the largest ||B(x, k)||, c_B as the largest
/// sqrt(sum_j ||d B / d x_j||^2) (an upper bound of B's local Lipschitz constant), by
/// central differences; b_A exactly, as A(k) does not depend on x.
pub fn estimate_constants<P: Plant + ?Sized>(plant: &P, horizon: usize, region: &StateBox) -> Result<PlantConstants, IlcError> {
    let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    region.validate(p)?;
    crate::rollout::check_horizon(plant, horizon)?;
    crate::rollout::check_dims(plant)?;
    crate::rollout::check_jacobian(plant)?;
    let zero_u = vec![0.0; r];
    let mut jac = DMatrix::zeros(p, p);
    let mut b = DMatrix::zeros(p, r);
    let mut b_plus = DMatrix::zeros(p, r);
    let mut b_minus = DMatrix::zeros(p, r);
    let mut a = DMatrix::zeros(m, p);
    let (mut c_f, mut b_b, mut c_b, mut b_a) = (0.0_f64, 0.0_f64, 0.0_f64, 0.0_f64);
    for x in region.points() {
        let mut xp = x.clone();
        for k in 0..horizon {
            let at = |e: IlcError| at_state(e, &x);
            plant.state_jacobian(k, &x, &zero_u, &mut jac);
            c_f = c_f.max(spectral_norm("c_f: the jacobian of f", k, &jac).map_err(at)?);
            plant.input_matrix(k, &x, &mut b);
            b_b = b_b.max(spectral_norm("b_B: the input matrix B", k, &b).map_err(at)?);
            let mut sum = 0.0;
            for j in 0..p {
                let h = 1e-6 * x[j].abs().max(1.0);
                xp[j] = x[j] + h;
                plant.input_matrix(k, &xp, &mut b_plus);
                xp[j] = x[j] - h;
                plant.input_matrix(k, &xp, &mut b_minus);
                xp[j] = x[j];
                sum += spectral_norm("c_B: the derivative of B", k, &((&b_plus - &b_minus) / (2.0 * h))).map_err(at)?.powi(2);
            }
            c_b = c_b.max(sum.sqrt());
        }
    }
    for k in 0..=horizon {
        plant.output_matrix(k, &mut a);
        b_a = b_a.max(spectral_norm("b_A: the output matrix A", k, &a)?);
    }
    for (what, v) in [("c_f", c_f), ("b_B", b_b), ("c_B", c_b)] {
        if !v.is_finite() {
            return Err(IlcError::InvalidParameter { what, message: "the estimate over the region is not finite".into() });
        }
    }
    Ok(PlantConstants { b_a, b_b, c_f, c_b, exact: false })
}

/// `error` with the state where it happened appended.
fn at_state(error: IlcError, x: &[f64]) -> IlcError {
    match error {
        IlcError::InvalidParameter { what, message } => IlcError::InvalidParameter { what, message: format!("{message}, at x = {x:?}") },
        other => other,
    }
}

/// Condition (4) sampled over a box of states and all k < n: the largest value found,
/// with its k and x. Always an estimate (the sup over the box may be larger).
#[derive(Debug, Clone, PartialEq)]
pub struct RegionCondition {
    pub rho: f64,
    pub worst_step: usize,
    pub worst_state: Vec<f64>,
    /// The smallest singular value of A(k+1) B(x, k) found (A3).
    pub min_singular_value: f64,
}

/// See [`RegionCondition`].
pub fn condition_over_region<P: Plant + ?Sized>(
    plant: &P,
    gain: &LearningGain,
    horizon: usize,
    region: &StateBox,
) -> Result<RegionCondition, IlcError> {
    let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    region.validate(p)?;
    crate::rollout::check_horizon(plant, horizon)?;
    gain.validate(r, m, horizon)?;
    crate::rollout::check_dims(plant)?;
    let mut a = DMatrix::zeros(m, p);
    let mut b = DMatrix::zeros(p, r);
    let identity = DMatrix::<f64>::identity(r, r);
    let mut out = RegionCondition { rho: 0.0, worst_step: 0, worst_state: region.lo.clone(), min_singular_value: f64::INFINITY };
    for x in region.points() {
        for k in 0..horizon {
            plant.output_matrix(k + 1, &mut a);
            plant.input_matrix(k, &x, &mut b);
            let at = |e: IlcError| at_state(e, &x);
            let ab = &a * &b;
            let smallest = if m >= r { singular_values("A(k+1) B(x, k)", k, &ab).map_err(at)?.min() } else { 0.0 };
            out.min_singular_value = out.min_singular_value.min(smallest);
            let value = spectral_norm("I - L(k) A(k+1) B(x, k)", k, &(&identity - gain.at(k) * &ab)).map_err(at)?;
            if value > out.rho {
                out.rho = value;
                out.worst_step = k;
                out.worst_state = x.clone();
            }
        }
    }
    Ok(out)
}
