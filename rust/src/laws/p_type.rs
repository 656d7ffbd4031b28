//! The learning law (3): `u_{i+1}(k) = u_i(k) + L(k) e_i(k+1)`, k = 0..n-1,
//! with e_i = y_d - y_i. The one-step advance is what the theorem needs: u(k) first
//! moves the output at k + 1.

use nalgebra::DMatrix;

use super::{CausalForm, Law, LawState, Problem, Trial};
use crate::error::{check_finite, check_len, IlcError};

/// Law (3), `u_{i+1}(k) = u_i(k) + L(k) e_i(k+1)`: the P-type law of the paper, with a
/// constant or time-varying gain L(k) (r x m).
#[derive(Debug, Clone, PartialEq)]
pub struct PType {
    gain: LearningGain,
}

impl PType {
    pub fn new(gain: LearningGain) -> Self {
        PType { gain }
    }

    /// L(k).
    pub fn gain(&self) -> &LearningGain {
        &self.gain
    }
}

impl Law for PType {
    fn kind(&self) -> &'static str {
        "p"
    }

    fn check(&self, problem: &Problem<'_>) -> Result<(), IlcError> {
        let (_, r, m) = problem.dims;
        self.gain.validate(r, m, problem.horizon)
    }

    fn start<'a>(&'a self, _problem: &Problem<'_>) -> Result<Box<dyn LawState + 'a>, IlcError> {
        Ok(Box::new(PTypeRun { gain: &self.gain }))
    }

    fn causal_form(&self) -> Option<CausalForm<'_>> {
        Some(CausalForm { gain: &self.gain })
    }
}

/// A run of law (3): it keeps nothing but the gain.
struct PTypeRun<'a> {
    gain: &'a LearningGain,
}

impl LawState for PTypeRun<'_> {
    fn next_input(&mut self, trial: &Trial<'_>, next: &mut [f64]) -> Result<(), IlcError> {
        update_unchecked(self.gain, next, trial.error);
        Ok(())
    }
}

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

/// [`update`] without the checks: u(k) += L(k) e(k+1), k = 0..n-1, summing over the
/// outputs j in order, every input i for each j (the order the per-step forms and the
/// fused kernels use too). The common small shapes get their own copy.
#[inline]
pub(crate) fn update_unchecked(gain: &LearningGain, u: &mut [f64], e: &[f64]) {
    match gain.at(0).shape() {
        (1, 1) => update_shape::<1, 1>(gain, u, e),
        (1, 2) => update_shape::<1, 2>(gain, u, e),
        (2, 2) => update_shape::<2, 2>(gain, u, e),
        _ => update_shape::<0, 0>(gain, u, e),
    }
}

/// [`update_unchecked`] for r = `R_`, m = `M_` (0: read from the gain).
fn update_shape<const R_: usize, const M_: usize>(gain: &LearningGain, u: &mut [f64], e: &[f64]) {
    let (r, m) = gain.at(0).shape();
    let (r, m) = (if R_ == 0 { r } else { R_ }, if M_ == 0 { m } else { M_ });
    let n = u.len() / r;
    // L(k) is column-major r x m; a plain loop beats a general gemv at these sizes.
    let apply = |l: &[f64], uk: &mut [f64], ek: &[f64]| {
        for (j, &ej) in ek[..m].iter().enumerate() {
            for (i, ui) in uk[..r].iter_mut().enumerate() {
                *ui += l[i + j * r] * ej;
            }
        }
    };
    let steps = u.chunks_exact_mut(r).zip(e[m..].chunks_exact(m)).take(n);
    match gain {
        LearningGain::Constant(l) => {
            let l = l.as_slice();
            for (uk, ek) in steps {
                apply(l, uk, ek);
            }
        }
        LearningGain::TimeVarying(ls) => {
            for ((uk, ek), l) in steps.zip(ls) {
                apply(l.as_slice(), uk, ek);
            }
        }
    }
}
