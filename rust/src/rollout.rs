//! One trial: the plant (1)-(2) driven by a given input from a given initial state.
//!
//! Layout: all sequences are flat, time-major slices: the value at time k of a signal of
//! dimension d is `s[k*d .. (k+1)*d]`. The input has n entries (k = 0..n-1; u(n) is never
//! used), states and outputs have n + 1 (k = 0..n).

use crate::error::{check_finite, check_len, IlcError};
use crate::plant::Plant;

/// Checks that a plant declares p, r, m >= 1 (a user-implemented [`Plant`] might not;
/// every length computation divides by them).
pub(crate) fn check_dims<P: Plant + ?Sized>(plant: &P) -> Result<(), IlcError> {
    let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    if p == 0 || r == 0 || m == 0 {
        return Err(IlcError::DimensionMismatch {
            what: "plant",
            expected: "state, input and output dimensions >= 1".into(),
            got: format!("p = {p}, r = {r}, m = {m}"),
        });
    }
    // Its B(x, k) (p x r) and A(k) (m x p), formed at every step: dimensions are the
    // user's (a callable plant's up to 10^6 each), and a failed allocation aborts.
    crate::error::check_memory("plant", crate::error::product(&[p, r]).zip(crate::error::product(&[m, p])).and_then(|(a, b)| a.checked_add(b)))
}

/// Refuses a plant whose p x p Jacobian (formed by the analyses: the proof constants,
/// reference inversion, the lifted system) cannot be allocated.
pub(crate) fn check_jacobian<P: Plant + ?Sized>(plant: &P) -> Result<(), IlcError> {
    let p = plant.state_dim();
    crate::error::check_memory("plant", crate::error::product(&[p, p]))
}

/// Checks that a plant can run a horizon of `n` steps.
pub(crate) fn check_horizon<P: Plant + ?Sized>(plant: &P, n: usize) -> Result<(), IlcError> {
    if n == 0 {
        return Err(IlcError::InvalidParameter { what: "horizon", message: "must be >= 1 step".into() });
    }
    match plant.max_horizon() {
        Some(max) if n > max => {
            Err(IlcError::InvalidParameter { what: "horizon", message: format!("the plant is defined for at most {max} steps, got {n}") })
        }
        _ => Ok(()),
    }
}

/// Runs one trial of eqs. (1)-(2):
/// `x(k+1) = f(x(k), k) + B(x(k), k) u(k) + w(k)`, `y(k) = A(k) x(k) + v(k)`.
///
/// * `u`: n x r inputs, time-major (n = `u.len() / r`).
/// * `w`: n x p state disturbances, or `None` for zero.
/// * `v`: (n+1) x m output disturbances, or `None` for zero.
/// * `x`, `y`: outputs, (n+1) x p and (n+1) x m.
///
/// `x0`, `u`, `w` and `v` must be finite. Does not allocate.
pub fn rollout<P: Plant + ?Sized>(
    plant: &P,
    x0: &[f64],
    u: &[f64],
    w: Option<&[f64]>,
    v: Option<&[f64]>,
    x: &mut [f64],
    y: &mut [f64],
) -> Result<(), IlcError> {
    check_dims(plant)?;
    let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    if !u.len().is_multiple_of(r) {
        return Err(IlcError::DimensionMismatch { what: "u", expected: format!("a multiple of r = {r} values"), got: format!("{}", u.len()) });
    }
    let n = u.len() / r;
    check_horizon(plant, n)?;
    check_len("x0", x0.len(), p)?;
    check_len("x", x.len(), (n + 1) * p)?;
    check_len("y", y.len(), (n + 1) * m)?;
    if let Some(w) = w {
        check_len("w", w.len(), n * p)?;
    }
    if let Some(v) = v {
        check_len("v", v.len(), (n + 1) * m)?;
    }
    check_finite("x0", x0)?;
    check_finite("u", u)?;
    check_finite("w", w.unwrap_or(&[]))?;
    check_finite("v", v.unwrap_or(&[]))?;
    rollout_unchecked(plant, x0, u, w, v, x, y);
    Ok(())
}

/// [`rollout`] without the length checks; the caller guarantees them.
#[inline]
pub(crate) fn rollout_unchecked<P: Plant + ?Sized>(
    plant: &P,
    x0: &[f64],
    u: &[f64],
    w: Option<&[f64]>,
    v: Option<&[f64]>,
    x: &mut [f64],
    y: &mut [f64],
) {
    let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    let n = u.len() / r;
    x[..p].copy_from_slice(x0);
    for k in 0..n {
        let (done, next) = x.split_at_mut((k + 1) * p);
        let xk = &done[k * p..];
        let xn = &mut next[..p];
        plant.step(k, xk, &u[k * r..(k + 1) * r], xn);
        if let Some(w) = w {
            for (a, b) in xn.iter_mut().zip(&w[k * p..(k + 1) * p]) {
                *a += b;
            }
        }
        plant.output(k, xk, &mut y[k * m..(k + 1) * m]);
    }
    plant.output(n, &x[n * p..], &mut y[n * m..]);
    if let Some(v) = v {
        for (a, b) in y.iter_mut().zip(v) {
            *a += b;
        }
    }
}
