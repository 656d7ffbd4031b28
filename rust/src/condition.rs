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
}

/// Evaluates condition (4) at the states `states` ((n or n+1) x p, time-major; only
/// x(0..n-1) are used) for a horizon of n steps.
pub fn condition_rho<P: Plant + ?Sized>(
    plant: &P,
    gain: &LearningGain,
    states: &[f64],
    horizon: usize,
) -> Result<ConditionReport, IlcError> {
    crate::rollout::check_dims(plant)?;
    let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    crate::rollout::check_horizon(plant, horizon)?;
    gain.validate(r, m, horizon)?;
    if states.len() != (horizon + 1) * p {
        check_len("states", states.len(), horizon * p)?;
    }
    check_finite("states", states)?;
    let mut a = DMatrix::zeros(m, p);
    let mut b = DMatrix::zeros(p, r);
    let identity = DMatrix::<f64>::identity(r, r);
    let mut report = ConditionReport {
        rho: 0.0,
        worst_step: 0,
        exact: !plant.input_matrix_depends_on_state(),
        min_singular_value: f64::INFINITY,
    };
    for k in 0..horizon {
        plant.output_matrix(k + 1, &mut a);
        plant.input_matrix(k, &states[k * p..(k + 1) * p], &mut b);
        let ab = &a * &b;
        let sv = ab.singular_values();
        let smallest = if m >= r { sv.min() } else { 0.0 };
        report.min_singular_value = report.min_singular_value.min(smallest);
        let contraction = (&identity - gain.at(k) * &ab).singular_values().max();
        if !contraction.is_finite() {
            return Err(IlcError::InvalidParameter {
                what: "plant",
                message: format!("A(k+1) B(x, k) is not finite at k = {k}"),
            });
        }
        if contraction > report.rho {
            report.rho = contraction;
            report.worst_step = k;
        }
    }
    Ok(report)
}
