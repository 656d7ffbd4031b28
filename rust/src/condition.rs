//! Condition (4), `||I - L(k) A(k+1) B(x, k)|| <= rho < 1` (spectral norm), and the rank
//! part of assumption A3, evaluated along a sequence of states.

use nalgebra::DMatrix;

use crate::error::{check_finite, check_len, IlcError};
use crate::laws::LearningGain;
use crate::plant::Plant;

/// Condition (4) evaluated along states x(0..n-1).
#[derive(Debug, Clone, PartialEq)]
pub struct ConditionReport {
    /// max over the evaluated k of ||I - L(k) A(k+1) B(x(k), k)||.
    pub rho: f64,
    /// The k where that maximum is reached.
    pub worst_step: usize,
    /// True when B does not depend on x, so `rho` is the sup over all states, exactly.
    /// False: `rho` is only the value along the given states (an estimate of the sup).
    pub exact: bool,
    /// min over k of the smallest singular value of A(k+1) B(x(k), k) (A3 asks for full
    /// rank; 0 means it fails).
    pub min_singular_value: f64,
    /// The first k where A(k+1) B(x(k), k) is zero (below 1e-12 of ||A(k+1)|| ||B||): the
    /// relative degree is then above 1 ([`relative_degree`]); `None` when none is.
    pub zero_step: Option<usize>,
}

/// Evaluates condition (4) at the states `states` ((n or n+1) x p, time-major; only
/// x(0..n-1) are used) for a horizon of n steps.
pub fn condition_rho<P: Plant + ?Sized>(plant: &P, gain: &LearningGain, states: &[f64], horizon: usize) -> Result<ConditionReport, IlcError> {
    crate::rollout::check_dims(plant)?;
    let p = plant.state_dim();
    if states.len() != (horizon + 1) * p {
        check_len("states", states.len(), horizon * p)?;
    }
    check_finite("states", states)?;
    condition_along(plant, gain, horizon, false, |k| &states[k * p..(k + 1) * p])
}

/// Condition (4) with x(k) = x0 at every k: what a run checks before its first trial
/// (exact where B does not depend on x; else along x0, where a failure means the sup
/// fails too). The same numbers as [`condition_rho`] of x0 repeated n times.
pub fn condition_rho_at_start<P: Plant + ?Sized>(plant: &P, gain: &LearningGain, x0: &[f64], horizon: usize) -> Result<ConditionReport, IlcError> {
    crate::rollout::check_dims(plant)?;
    check_len("x0", x0.len(), plant.state_dim())?;
    check_finite("x0", x0)?;
    condition_along(plant, gain, horizon, true, |_| x0)
}

/// `fixed_state`: `state` gives the same x at every k.
fn condition_along<'s, P: Plant + ?Sized>(
    plant: &P,
    gain: &LearningGain,
    horizon: usize,
    fixed_state: bool,
    state: impl Fn(usize) -> &'s [f64],
) -> Result<ConditionReport, IlcError> {
    let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    crate::rollout::check_horizon(plant, horizon)?;
    gain.validate(r, m, horizon)?;
    let mut a = DMatrix::zeros(m, p);
    let mut b = DMatrix::zeros(p, r);
    let identity = DMatrix::<f64>::identity(r, r);
    let mut report = ConditionReport {
        rho: 0.0,
        worst_step: 0,
        exact: !plant.input_matrix_depends_on_state(),
        min_singular_value: f64::INFINITY,
        zero_step: None,
    };
    // A step whose A(k+1), B(x(k), k) and L(k) are those of the step before gives what it
    // gave (a time-invariant plant along x0, the single link along any states): its two
    // SVDs are not computed again. The same numbers, once instead of n times.
    let (mut previous_a, mut previous_b) = (DMatrix::from_element(m, p, f64::NAN), DMatrix::from_element(p, r, f64::NAN));
    // (Compared as slices, and a constant gain by address: the matrices' own `==` cost
    // more than the rest of the step.)
    let same_gain = |k: usize| std::ptr::eq(gain.at(k), gain.at(k - 1)) || gain.at(k) == gain.at(k - 1);
    // Where every step repeats the first (a time-invariant plant, one state or a B free
    // of x, one gain), the loop below would skip all but k = 0: it is not run through.
    // This spares a run's check the evaluation of A(k+1) and B at each k (about 16,000
    // of the 143,000 instructions of building a run of the single link, n = 60).
    let repeats =
        plant.matrices_time_invariant() && (fixed_state || !plant.input_matrix_depends_on_state()) && matches!(gain, LearningGain::Constant(_));
    for k in 0..if repeats { horizon.min(1) } else { horizon } {
        plant.output_matrix(k + 1, &mut a);
        plant.input_matrix(k, state(k), &mut b);
        if k > 0 && a.as_slice() == previous_a.as_slice() && b.as_slice() == previous_b.as_slice() && same_gain(k) {
            continue;
        }
        previous_a.copy_from(&a);
        previous_b.copy_from(&b);
        let ab = &a * &b;
        if report.zero_step.is_none() && markov_is_zero(&ab, a.norm() * b.norm()) {
            report.zero_step = Some(k);
        }
        let sv = crate::norms::singular_values("plant: A(k+1) B(x, k)", k, &ab)?;
        let smallest = if m >= r { sv.min() } else { 0.0 };
        report.min_singular_value = report.min_singular_value.min(smallest);
        let contraction = crate::norms::spectral_norm("plant: I - L(k) A(k+1) B(x, k)", k, &(&identity - gain.at(k) * &ab))?;
        if contraction > report.rho {
            report.rho = contraction;
            report.worst_step = k;
        }
    }
    Ok(report)
}

impl crate::lifted::Linearization {
    /// The Markov parameters of relative degree d along the linearisation:
    /// M_d(k) = A(k+d) F_{k+d-1} ... F_{k+1} B(x(k), k) (m x r), for k = 0..n-d: how u(k)
    /// moves y(k+d). M_1(k) = A(k+1) B(x(k), k), the matrix of condition (4).
    pub fn markov(&self, d: usize) -> Vec<DMatrix<f64>> {
        let n = self.horizon();
        if d == 0 || d > n {
            return Vec::new();
        }
        (0..=n - d).map(|k| self.markov_at(k, d)).collect()
    }

    /// M_d(k) (see [`Self::markov`]); needs 1 <= d and k + d <= n.
    pub fn markov_at(&self, k: usize, d: usize) -> DMatrix<f64> {
        let (f, g, h) = self.parts();
        let mut carried = g[k].clone();
        for j in 1..d {
            carried = &f[k + j] * carried;
        }
        &h[k + d - 1] * carried
    }

    /// The relative degree: the smallest d such that M_d(k) != 0 for every k = 0..n-d,
    /// where an M_d(k) counts as 0 when its norm is below 1e-12 times the product of the
    /// norms it is made of (round-off of an exact zero). `None` when no d <= n works.
    pub fn relative_degree(&self) -> Option<usize> {
        let n = self.horizon();
        let (f, g, h) = self.parts();
        (1..=n).find(|&d| {
            (0..=n - d).all(|k| {
                let scale = h[k + d - 1].norm() * (1..d).map(|j| f[k + j].norm()).product::<f64>() * g[k].norm();
                !markov_is_zero(&self.markov_at(k, d), scale)
            })
        })
    }
}

/// The relative degree of `plant` along its trial from `x0` with input `u0` (n x r): the
/// smallest d with A(k+d) F_{k+d-1}..F_{k+1} B(x(k), k) != 0 for every k = 0..n-d (see
/// [`crate::Linearization::relative_degree`]); `None` when no d <= n works. When B does
/// not depend on x and every A(k+1) B is nonzero, d = 1 without a rollout.
pub fn relative_degree<P: Plant + ?Sized>(plant: &P, x0: &[f64], u0: &[f64]) -> Result<Option<usize>, IlcError> {
    crate::rollout::check_dims(plant)?;
    let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    check_len("x0", x0.len(), p)?;
    if u0.is_empty() || !u0.len().is_multiple_of(r) {
        return Err(IlcError::DimensionMismatch {
            what: "u0",
            expected: format!("n x r values with r = {r} and n >= 1"),
            got: format!("{} values", u0.len()),
        });
    }
    let n = u0.len() / r;
    crate::rollout::check_horizon(plant, n)?;
    check_finite("x0", x0)?;
    check_finite("u0", u0)?;
    if !plant.input_matrix_depends_on_state() {
        let (mut a, mut b) = (DMatrix::zeros(m, p), DMatrix::zeros(p, r));
        let one = (0..n).all(|k| {
            plant.output_matrix(k + 1, &mut a);
            plant.input_matrix(k, x0, &mut b);
            !markov_is_zero(&(&a * &b), a.norm() * b.norm())
        });
        if one {
            return Ok(Some(1));
        }
    }
    Ok(crate::lifted::Linearization::along_trial(plant, x0, u0)?.relative_degree())
}

/// Whether a Markov parameter M (a product of matrices whose norms multiply to `scale`)
/// is zero: below round-off of that product, or exactly 0.
fn markov_is_zero(markov: &DMatrix<f64>, scale: f64) -> bool {
    let norm = markov.norm();
    !(norm > 1e-12 * scale && norm > 0.0)
}
