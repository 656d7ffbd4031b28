//! The reference of the paper's experiment, eq. (28), made reachable (assumption A1).

use crate::error::{check_positive, IlcError};
use crate::plant::Plant;
use crate::plants::SingleLink;

/// The link-angle reference of eq. (28), generalised to any horizon and final angle:
/// `theta_d(t) = theta_f (3 (t/T)^2 - 2 (t/T)^3)`, t = k dt, T = n dt. With dt = 50 ms,
/// n = 60 and theta_f = pi/2 this is exactly (28):
/// `theta_d(k) = pi dt^2 k^2 / 6 - pi dt^3 k^3 / 27`.
pub fn link_angle_reference(dt: f64, horizon: usize, final_angle: f64) -> Result<Vec<f64>, IlcError> {
    check_positive("dt", dt)?;
    if horizon == 0 {
        return Err(IlcError::InvalidParameter { what: "horizon", message: "must be >= 1 step".into() });
    }
    crate::error::check_memory("horizon", horizon.checked_add(1).and_then(|v| v.checked_mul(3)))?;
    if !final_angle.is_finite() {
        return Err(IlcError::InvalidParameter { what: "final_angle", message: format!("must be finite, got {final_angle}") });
    }
    let total = horizon as f64 * dt;
    Ok((0..=horizon)
        .map(|k| {
            let s = k as f64 * dt / total;
            final_angle * (3.0 * s * s - 2.0 * s * s * s)
        })
        .collect())
}

/// A reference for y = (theta_l, omega_l) that the Euler model of [`SingleLink`] can
/// produce exactly, with the state x_d(0) it starts from.
///
/// The angle is (28); the rate is its forward difference,
/// `omega_d(k) = (theta_d(k+1) - theta_d(k)) / dt` for k < n, because the model's angle
/// obeys `theta(k+1) = theta(k) + dt omega(k)`: the analytic rate of (28) is not
/// reachable (docs/theory.md, "Reachability (A1)"). omega_d(n) = 0, the analytic final rate (any
/// value is reachable there). x_d(0) = n y_d(0).
///
/// Returns ((n+1) x 2 time-major reference, x_d(0)).
pub fn single_link_reference(plant: &SingleLink, horizon: usize, final_angle: f64) -> Result<(Vec<f64>, [f64; 2]), IlcError> {
    let dt = plant.params().dt;
    let theta = link_angle_reference(dt, horizon, final_angle)?;
    let mut y = vec![0.0; 2 * (horizon + 1)];
    for k in 0..=horizon {
        y[2 * k] = theta[k];
        y[2 * k + 1] = if k < horizon { (theta[k + 1] - theta[k]) / dt } else { 0.0 };
    }
    debug_assert_eq!(plant.output_dim(), 2);
    let x0 = plant.state_from_output(&[y[0], y[1]]);
    Ok((y, x0))
}
