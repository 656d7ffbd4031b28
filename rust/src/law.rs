//! The learning law (3): `u_{i+1}(k) = u_i(k) + L(k) e_i(k+1)`, k = 0..n-1,
//! with e_i = y_d - y_i. The one-step advance is what the theorem needs: u(k) first
//! moves the output at k + 1.

use nalgebra::DMatrix;

use crate::error::{check_finite, check_len, IlcError};

/// The learning gain L(k), r x m: constant, or one matrix for each k = 0..n-1.
#[derive(Debug, Clone, PartialEq)]
pub enum LearningGain {
    /// The same L at every step k.
    Constant(DMatrix<f64>),
    /// L(0), ..., L(n-1): one matrix per step, all r x m.
    TimeVarying(Vec<DMatrix<f64>>),
}

impl LearningGain {
    /// L(k).
    ///
    /// Panics if the gain is time-varying and has no matrix for k (use
    /// [`LearningGain::validate`] first).
    #[inline]
    pub fn at(&self, k: usize) -> &DMatrix<f64> {
        match self {
            LearningGain::Constant(l) => l,
            LearningGain::TimeVarying(ls) => &ls[k],
        }
    }

    /// Checks that L(k) is r x m and finite for every k < n (a time-varying gain must
    /// have exactly n matrices).
    pub fn validate(&self, r: usize, m: usize, n: usize) -> Result<(), IlcError> {
        let mats: &[DMatrix<f64>] = match self {
            LearningGain::Constant(l) => std::slice::from_ref(l),
            LearningGain::TimeVarying(ls) => {
                check_len("learning_gain (number of steps)", ls.len(), n)?;
                ls
            }
        };
        for (k, l) in mats.iter().enumerate() {
            if l.shape() != (r, m) {
                return Err(IlcError::DimensionMismatch {
                    what: "learning_gain",
                    expected: format!("{r} x {m} (r x m)"),
                    got: format!("{} x {} at k = {k}", l.nrows(), l.ncols()),
                });
            }
            check_finite("learning_gain", l.as_slice())?;
        }
        Ok(())
    }
}

/// Applies law (3) in place: `u(k) += L(k) e(k+1)` for k = 0..n-1.
///
/// `u` is n x r and `e` is (n+1) x m, both time-major; both must be finite.
pub fn update(gain: &LearningGain, u: &mut [f64], e: &[f64]) -> Result<(), IlcError> {
    let (r, m) = match gain {
        LearningGain::Constant(l) => l.shape(),
        LearningGain::TimeVarying(ls) => match ls.first() {
            Some(l) => l.shape(),
            None => {
                return Err(IlcError::InvalidParameter {
                    what: "learning_gain",
                    message: "the time-varying gain has no matrices".into(),
                })
            }
        },
    };
    if r == 0 || !u.len().is_multiple_of(r) {
        return Err(IlcError::DimensionMismatch {
            what: "u",
            expected: format!("a non-empty multiple of r = {r} values"),
            got: format!("{}", u.len()),
        });
    }
    let n = u.len() / r;
    gain.validate(r, m, n)?;
    check_len("e", e.len(), (n + 1) * m)?;
    check_finite("u", u)?;
    check_finite("e", e)?;
    update_unchecked(gain, u, e);
    Ok(())
}

#[inline]
pub(crate) fn update_unchecked(gain: &LearningGain, u: &mut [f64], e: &[f64]) {
    let (r, m) = gain.at(0).shape();
    let n = u.len() / r;
    for k in 0..n {
        // L(k) is column-major r x m; a plain loop beats a general gemv at these sizes.
        let l = gain.at(k).as_slice();
        let ek = &e[(k + 1) * m..(k + 2) * m];
        let uk = &mut u[k * r..(k + 1) * r];
        for (j, &ej) in ek.iter().enumerate() {
            for (i, ui) in uk.iter_mut().enumerate() {
                *ui += l[i + j * r] * ej;
            }
        }
    }
}
