//! The alpha-norm of the paper: for a sequence q(k) >= 0, k = 0..n,
//! `||q||_alpha = sup_k q(k) alpha^-k` (alpha >= 1); for a vector sequence,
//! q(k) = ||z(k)|| (Euclidean). `||q||_alpha <= ||q||_inf <= alpha^n ||q||_alpha`.

use crate::error::IlcError;

fn check_alpha(alpha: f64) -> Result<(), IlcError> {
    if alpha.is_finite() && alpha >= 1.0 {
        Ok(())
    } else {
        Err(IlcError::InvalidParameter {
            what: "alpha",
            message: format!("must be finite and >= 1, got {alpha}"),
        })
    }
}

/// Euclidean norm of a vector.
#[inline]
pub fn euclidean(z: &[f64]) -> f64 {
    let plain = z.iter().map(|v| v * v).sum::<f64>().sqrt();
    if plain >= 1e-150 && plain.is_finite() {
        return plain;
    }
    // The squares overflowed or underflowed: scale by the largest entry (a NaN or an
    // infinite entry gives the plain result, NaN or inf).
    let scale = z.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    if scale == 0.0 || !scale.is_finite() || z.iter().any(|v| v.is_nan()) {
        return plain;
    }
    scale * z.iter().map(|v| (v / scale) * (v / scale)).sum::<f64>().sqrt()
}

/// `sup_k ||z(k)|| alpha^-k` for a time-major sequence of vectors of dimension `dim`.
/// With `dim = 1` and non-negative values this is the alpha-norm of a scalar sequence.
pub fn alpha_norm(z: &[f64], dim: usize, alpha: f64) -> Result<f64, IlcError> {
    check_alpha(alpha)?;
    if dim == 0 || !z.len().is_multiple_of(dim) {
        return Err(IlcError::DimensionMismatch {
            what: "sequence",
            expected: format!("a multiple of the dimension {dim}"),
            got: format!("length {}", z.len()),
        });
    }
    Ok(alpha_norm_unchecked(z, dim, alpha))
}

/// alpha^-k for k = 0..=n. powi keeps each accurate to an ulp for large k (a running
/// product drifts).
pub(crate) fn alpha_weights(alpha: f64, n: usize) -> Vec<f64> {
    if alpha == 1.0 {
        // powi costs ~40 ns per k: at a horizon of 10^6, more than a trial.
        return vec![1.0; n + 1];
    }
    (0..=n).map(|k| alpha.powi(-(k.min(i32::MAX as usize) as i32))).collect()
}

#[inline]
pub(crate) fn alpha_norm_unchecked(z: &[f64], dim: usize, alpha: f64) -> f64 {
    let mut sup: f64 = 0.0;
    for (k, zk) in z.chunks_exact(dim).enumerate() {
        let scaled = euclidean(zk) * alpha.powi(-(k.min(i32::MAX as usize) as i32));
        // NaN propagates instead of being skipped by f64::max.
        if scaled.is_nan() || scaled > sup {
            sup = scaled;
        }
    }
    sup
}

/// `sup_k ||z(k)||`, the sup-norm (the alpha-norm with alpha = 1).
pub fn sup_norm(z: &[f64], dim: usize) -> Result<f64, IlcError> {
    alpha_norm(z, dim, 1.0)
}
