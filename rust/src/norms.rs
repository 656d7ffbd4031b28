//! The alpha-norm of the paper: for a sequence q(k) >= 0, k = 0..n,
//! `||q||_alpha = sup_k q(k) alpha^-k` (alpha >= 1); for a vector sequence,
//! q(k) = ||z(k)|| (Euclidean). `||q||_alpha <= ||q||_inf <= alpha^n ||q||_alpha`.

use crate::error::IlcError;

fn check_alpha(alpha: f64) -> Result<(), IlcError> {
    if alpha.is_finite() && alpha >= 1.0 {
        Ok(())
    } else {
        Err(IlcError::InvalidParameter { what: "alpha", message: format!("must be finite and >= 1, got {alpha}") })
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

/// The power of two at or below `largest` (> 0; clamped to 2^-1000..2^1023): dividing a
/// matrix whose largest entry is `largest` by it is exact and brings the entries to
/// [1, 2) at most, so a decomposition of the quotient cannot overflow.
pub(crate) fn scale_below(largest: f64) -> f64 {
    2.0_f64.powi((largest.log2().floor() as i32).clamp(-1000, 1023))
}

/// The singular values of `m`, computed on `m` divided by the power of two nearest
/// below its largest entry and scaled back (exact, so the values are those of an SVD of
/// `m` itself), so the decomposition cannot overflow (nalgebra panics on a NaN singular
/// value). An entry that is not finite is an error naming `what` and step `k`: a
/// maximum over such values would drop the NaN and return a plausible number.
pub(crate) fn singular_values(what: &'static str, k: usize, m: &nalgebra::DMatrix<f64>) -> Result<nalgebra::DVector<f64>, IlcError> {
    crate::error::check_finite_at(what, k, m.as_slice())?;
    let largest = m.amax();
    if largest == 0.0 {
        return Ok(nalgebra::DVector::zeros(m.nrows().min(m.ncols())));
    }
    let scale = scale_below(largest);
    let scaled = m / scale;
    if scaled.shape() == (1, 1) {
        // A 1 x 1 matrix's singular value is its magnitude: what the SVD gives, bit for
        // bit (a test checks it), without the decomposition's allocations. (Condition (4)
        // of a single-input plant takes one per step it evaluates. A longer row or column
        // is left to the SVD, whose length can differ from `norm()`'s in the last bit.)
        return Ok(nalgebra::DVector::from_element(1, scaled[(0, 0)].abs() * scale));
    }
    Ok(svd(what, k, scaled, false)?.singular_values * scale)
}

/// nalgebra's SVD with an iteration limit (its own has none): no convergence is an
/// error naming `what` and step `k`, not a loop without end.
pub(crate) fn svd(
    what: &'static str,
    k: usize,
    m: nalgebra::DMatrix<f64>,
    vectors: bool,
) -> Result<nalgebra::SVD<f64, nalgebra::Dyn, nalgebra::Dyn>, IlcError> {
    let limit = 1000 * m.nrows().max(m.ncols()).max(1);
    nalgebra::SVD::try_new(m, vectors, vectors, f64::EPSILON, limit)
        .ok_or_else(|| IlcError::InvalidParameter { what, message: format!("its singular value decomposition at k = {k} did not converge") })
}

/// ||m||_2 (0 for an empty matrix), by [`singular_values`]; an error when an entry is
/// not finite or the norm overflows.
pub(crate) fn spectral_norm(what: &'static str, k: usize, m: &nalgebra::DMatrix<f64>) -> Result<f64, IlcError> {
    if m.is_empty() {
        return Ok(0.0);
    }
    let norm = singular_values(what, k, m)?.max();
    if !norm.is_finite() {
        return Err(IlcError::InvalidParameter { what, message: format!("its norm at k = {k} overflows") });
    }
    Ok(norm)
}

/// The per-trial error norms sup_k ||e(k)||, sup_k ||e(k)|| alpha^-k and
/// (sum_k ||e(k)||^2)^(1/2) are accumulated from squares in the trial loops (one sqrt
/// per trial, no check per step). Where the largest square is in this range, sqrt of
/// it is exact and the sum neither overflows nor loses to underflow more than rounding;
/// outside it (with some error nonzero), [`trial_norms`] computes them with scaling.
pub(crate) const SQUARES: std::ops::RangeInclusive<f64> = 1e-290..=1e290;

/// Whether a trial whose largest ||e(k)||^2 is `sup_square` and largest |e_j(k)| per
/// output `max_abs` needs [`trial_norms`].
#[inline]
pub(crate) fn needs_scaling(sup_square: f64, max_abs: &[f64]) -> bool {
    !SQUARES.contains(&sup_square) && max_abs.iter().any(|v| *v != 0.0)
}

/// (sup-norm, alpha-norm, 2-norm) of a trial's error e ((n+1) x m, time-major), each
/// with scaling, as [`euclidean`].
#[cold]
pub(crate) fn trial_norms(e: &[f64], m: usize, alpha: f64) -> (f64, f64, f64) {
    (alpha_norm_unchecked(e, m, 1.0), alpha_norm_unchecked(e, m, alpha), euclidean(e))
}

/// The eigendecomposition of the symmetric matrix `m`, on `m` over a power of two
/// (exact; the eigenvalues scaled back) and with an iteration limit: nalgebra's plain
/// `symmetric_eigen` iterates without end on a NaN. An entry that is not finite, or no
/// convergence, is an error naming `what`.
pub(crate) fn symmetric_eigen(what: &'static str, m: &nalgebra::DMatrix<f64>) -> Result<nalgebra::SymmetricEigen<f64, nalgebra::Dyn>, IlcError> {
    if let Some(v) = m.iter().find(|v| !v.is_finite()) {
        return Err(IlcError::InvalidParameter { what, message: format!("not finite (an entry is {v})") });
    }
    let largest = m.amax();
    let scale = if largest > 0.0 { scale_below(largest) } else { 1.0 };
    let mut eig = nalgebra::SymmetricEigen::try_new(m / scale, f64::EPSILON, 1000 * m.nrows().max(1))
        .ok_or_else(|| IlcError::InvalidParameter { what, message: "its eigenvalues did not converge".into() })?;
    eig.eigenvalues *= scale;
    Ok(eig)
}

/// The eigenvalues of the symmetric matrix `m`, by [`symmetric_eigen`].
pub(crate) fn symmetric_eigenvalues(what: &'static str, m: &nalgebra::DMatrix<f64>) -> Result<nalgebra::DVector<f64>, IlcError> {
    Ok(symmetric_eigen(what, m)?.eigenvalues)
}

/// The spectral radius of the square matrix `m` (block `k` of `what`). nalgebra's
/// Schur iteration has no limit and loops for good on some matrices (a block within
/// 1e-10 of the identity did); here it is limited, and on no convergence it runs again
/// on two exact rearrangements that change the QR iteration's path but not the
/// eigenvalues: m - I (shifted back) and the reversed order of rows and columns. An
/// entry that is not finite, or no convergence, is an error naming `what` and `k`.
pub(crate) fn spectral_radius(what: &'static str, k: usize, m: &nalgebra::DMatrix<f64>) -> Result<f64, IlcError> {
    crate::error::check_finite_at(what, k, m.as_slice())?;
    let d = m.nrows();
    let radius = |a: nalgebra::DMatrix<f64>, shift: f64| {
        nalgebra::Schur::try_new(a, f64::EPSILON, 100 * d.max(1))
            .map(|s| s.complex_eigenvalues().iter().map(|z| (z + shift).norm()).fold(0.0, f64::max))
    };
    let identity = nalgebra::DMatrix::<f64>::identity(d, d);
    let reversed = nalgebra::DMatrix::from_fn(d, d, |i, j| m[(d - 1 - i, d - 1 - j)]);
    radius(m.clone(), 0.0)
        .or_else(|| radius(m - &identity, 1.0))
        .or_else(|| radius(reversed, 0.0))
        .ok_or_else(|| IlcError::InvalidParameter { what, message: format!("the eigenvalues at k = {k} did not converge") })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    /// The shortcut for a 1 x 1 matrix gives the SVD's singular value bit for bit, over
    /// magnitudes from 1e-300 to 1e300 and both signs; a row or a column of 2 to 6 gives
    /// the SVD's own (no shortcut).
    #[test]
    fn a_one_by_one_matrix_has_the_singular_value_of_its_svd() {
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for case in 0..6000 {
            let len = if case % 2 == 0 { 1 } else { 2 + case % 5 };
            let exponent = (case % 61) as i32 * 10 - 300;
            let values: Vec<f64> = (0..len).map(|_| next() * 10f64.powi(exponent)).collect();
            for m in [DMatrix::from_row_slice(1, len, &values), DMatrix::from_column_slice(len, 1, &values)] {
                let scale = scale_below(m.amax());
                let by_svd = svd("m", 0, &m / scale, false).unwrap().singular_values * scale;
                let shortcut = singular_values("m", 0, &m).unwrap();
                assert_eq!(shortcut.as_slice(), by_svd.as_slice(), "case {case}: {:e} {:e}", shortcut[0], by_svd[0]);
            }
        }
    }
}
