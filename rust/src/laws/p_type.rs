//! The P-type law (3) of the paper, `u_{i+1}(k) = u_i(k) + L(k) e_i(k+1)`, k = 0..n-1,
//! with e_i = y_d - y_i, and the PD-type law. The one-step advance is what the theorem
//! needs: u(k) first moves the output at k + 1 (relative degree d = 1); for a plant of
//! relative degree d the laws pair u(k) with e(k+d).

use std::sync::Arc;

use nalgebra::DMatrix;

use super::{check_relative_degree, CausalForm, Law, LawState, Next, Problem, Trial};
use crate::error::{check_finite, check_len, IlcError};

/// Law (3), `u_{i+1}(k) = u_i(k) + L(k) e_i(k+d)`: the P-type law of the paper (d = 1),
/// with a constant or time-varying gain L(k) (r x m). For d > 1 the last d-1 inputs,
/// which move no output within the trial, stay as they are.
#[derive(Debug, Clone, PartialEq)]
pub struct PType {
    gain: Arc<LearningGain>,
    relative_degree: usize,
}

impl PType {
    /// Law (3) with relative degree 1, as in the paper.
    pub fn new(gain: LearningGain) -> Self {
        PType { gain: Arc::new(gain), relative_degree: 1 }
    }

    /// The law for a plant of relative degree `d` (>= 1, checked with the problem).
    pub fn with_relative_degree(mut self, d: usize) -> Self {
        self.relative_degree = d;
        self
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
        check_relative_degree(self.relative_degree, problem.horizon)?;
        self.gain.validate(r, m, problem.horizon)
    }

    fn start(&self, _problem: &Problem<'_>) -> Result<Box<dyn LawState>, IlcError> {
        Ok(Box::new(PTypeRun { gain: self.gain.clone(), d: self.relative_degree }))
    }

    fn causal_form(&self) -> Option<CausalForm<'_>> {
        Some(CausalForm { gain: &self.gain, relative_degree: self.relative_degree })
    }
}

/// A run of law (3): it keeps nothing but the gain.
struct PTypeRun {
    gain: Arc<LearningGain>,
    d: usize,
}

impl LawState for PTypeRun {
    fn next_input(&mut self, _problem: &Problem<'_>, trial: &Trial<'_>, next: &mut [f64]) -> Result<Next, IlcError> {
        update_unchecked(&self.gain, self.d, next, trial.error);
        Ok(Next::Trial)
    }
}

/// The PD-type law (Arimoto; Saab):
/// `u_{i+1}(k) = u_i(k) + Γp(k) e_i(k+d) + Γd(k) (e_i(k+d) - e_i(k+d-1))`, k = 0..n-d:
/// law (3) plus a gain on the error's change. With Γp = 0 it is the D-type law. Its
/// convergence condition, the analogue of (4) at a constant gain, is
/// `||I - (Γp + Γd) A(k+d) ... B|| < 1`: the difference term adds no direct feedthrough
/// of u(k) (e(k+d-1) does not depend on u(k)).
#[derive(Debug, Clone, PartialEq)]
pub struct PD {
    gain_p: Arc<LearningGain>,
    gain_d: Arc<LearningGain>,
    relative_degree: usize,
}

impl PD {
    pub fn new(gain_p: LearningGain, gain_d: LearningGain) -> Self {
        PD { gain_p: Arc::new(gain_p), gain_d: Arc::new(gain_d), relative_degree: 1 }
    }

    /// The law for a plant of relative degree `d` (>= 1, checked with the problem).
    pub fn with_relative_degree(mut self, d: usize) -> Self {
        self.relative_degree = d;
        self
    }
}

impl Law for PD {
    fn kind(&self) -> &'static str {
        "pd"
    }

    fn check(&self, problem: &Problem<'_>) -> Result<(), IlcError> {
        let (_, r, m) = problem.dims;
        check_relative_degree(self.relative_degree, problem.horizon)?;
        self.gain_p.validate(r, m, problem.horizon).map_err(|e| rename(e, "gain_p"))?;
        self.gain_d.validate(r, m, problem.horizon).map_err(|e| rename(e, "gain_d"))
    }

    fn start(&self, _problem: &Problem<'_>) -> Result<Box<dyn LawState>, IlcError> {
        Ok(Box::new(self.clone()))
    }
}

impl LawState for PD {
    fn next_input(&mut self, _problem: &Problem<'_>, trial: &Trial<'_>, next: &mut [f64]) -> Result<Next, IlcError> {
        let (r, m) = self.gain_p.at(0).shape();
        let (d, e) = (self.relative_degree, trial.error);
        let mut change = vec![0.0; m];
        for (k, uk) in next.chunks_exact_mut(r).enumerate().take((e.len() / m).saturating_sub(d)) {
            let (now, before) = (&e[(k + d) * m..(k + d + 1) * m], &e[(k + d - 1) * m..(k + d) * m]);
            for j in 0..m {
                change[j] = now[j] - before[j];
            }
            let (lp, ld) = (self.gain_p.at(k).as_slice(), self.gain_d.at(k).as_slice());
            for (j, (&ej, &dj)) in now.iter().zip(&change).enumerate() {
                for (i, ui) in uk.iter_mut().enumerate() {
                    *ui += lp[i + j * r] * ej + ld[i + j * r] * dj;
                }
            }
        }
        Ok(Next::Trial)
    }
}

/// An error about "learning_gain" named after the gain it is about.
fn rename(error: IlcError, what: &'static str) -> IlcError {
    match error {
        IlcError::DimensionMismatch { expected, got, .. } => IlcError::DimensionMismatch { what, expected, got },
        IlcError::InvalidParameter { message, .. } => IlcError::InvalidParameter { what, message },
        other => other,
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
            None => return Err(IlcError::InvalidParameter { what: "learning_gain", message: "the time-varying gain has no matrices".into() }),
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
    update_unchecked(gain, 1, u, e);
    Ok(())
}

/// [`update`] without the checks, for relative degree d: u(k) += L(k) e(k+d),
/// k = 0..n-d, summing over the outputs j in order, every input i for each j (the order
/// the per-step forms and the fused kernels use too). The common small shapes get their
/// own copy.
#[inline]
pub(crate) fn update_unchecked(gain: &LearningGain, d: usize, u: &mut [f64], e: &[f64]) {
    match gain.at(0).shape() {
        (1, 1) => update_shape::<1, 1>(gain, d, u, e),
        (1, 2) => update_shape::<1, 2>(gain, d, u, e),
        (2, 2) => update_shape::<2, 2>(gain, d, u, e),
        _ => update_shape::<0, 0>(gain, d, u, e),
    }
}

/// [`update_unchecked`] for r = `R_`, m = `M_` (0: read from the gain).
fn update_shape<const R_: usize, const M_: usize>(gain: &LearningGain, d: usize, u: &mut [f64], e: &[f64]) {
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
    let steps = u.chunks_exact_mut(r).zip(e[d * m..].chunks_exact(m)).take(n);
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
