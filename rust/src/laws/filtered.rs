//! The filtered (Q, L) law, the workhorse of industrial ILC:
//! u_{i+1} = Q[u_i + L e_i], with
//!
//! * L: a gain with a lead, (L e)(k) = Γ e(k + γ); or a given causal filter F of each
//!   output followed by the gain and the lead, (L e)(k) = Γ (F e)(k + γ); or γ times
//!   the inverse of a model, L e = γ T^+ ē (as in the inverse-model law). Errors beyond
//!   the trial (k + γ > n) count as 0.
//! * Q: a low-pass filter of each input, applied forwards and backwards over the trial
//!   (zero phase, |Q(e^jw)|² overall), or none.
//!
//! Ends of the trial ([`Edge`]): `Zero` filters from a zero state with no padding, the
//! backward pass first and then the forward one (IterativeLearningControl2.jl's
//! HeuristicILC); `Pad` is `scipy.signal.filtfilt`'s default (odd extension by
//! 3 max(len a, len b) samples, the steady-state initial condition scaled by the first
//! sample, forward pass first). With a baseline, Q filters u - u_b and adds u_b back.
//!
//! For an LTI plant G (lead γ = d), the error converges (Norrlöf's condition) when
//! sup_w |Q(e^jw)|² |1 - L(e^jw) G(e^jw)| < 1.

use std::sync::Arc;

use nalgebra::{Complex, DMatrix};

use super::model_based::{Model, QuadraticRun};
use super::{Law, LawState, Next, Problem, Trial};
use crate::error::{check_finite, check_len, IlcError};

/// A causal linear filter b(z)/a(z) with coefficients in powers of z^-1, as
/// `scipy.signal.lfilter` takes them (normalised so that a[0] = 1).
#[derive(Debug, Clone, PartialEq)]
pub struct IirFilter {
    b: Vec<f64>,
    a: Vec<f64>,
}

impl IirFilter {
    /// b(z)/a(z); a[0] must not be 0.
    pub fn new(what: &'static str, b: &[f64], a: &[f64]) -> Result<Self, IlcError> {
        if b.is_empty() || a.is_empty() {
            return Err(IlcError::InvalidParameter { what, message: "needs at least one numerator and one denominator coefficient".into() });
        }
        check_finite(what, b)?;
        check_finite(what, a)?;
        if a[0] == 0.0 {
            return Err(IlcError::InvalidParameter { what, message: "the first denominator coefficient a[0] must not be 0".into() });
        }
        let (b, a): (Vec<f64>, Vec<f64>) = (b.iter().map(|v| v / a[0]).collect(), a.iter().map(|v| v / a[0]).collect());
        if !(b.iter().chain(&a).all(|v| v.is_finite())) {
            return Err(IlcError::InvalidParameter { what, message: "the coefficients divided by a[0] are not finite".into() });
        }
        Ok(IirFilter { b, a })
    }

    /// The numerator and denominator (a[0] = 1).
    pub fn coefficients(&self) -> (&[f64], &[f64]) {
        (&self.b, &self.a)
    }

    fn order(&self) -> usize {
        self.b.len().max(self.a.len()) - 1
    }

    /// The frequency response at z = e^(j w).
    pub fn response(&self, w: f64) -> Complex<f64> {
        let poly = |c: &[f64]| c.iter().enumerate().fold(Complex::new(0.0, 0.0), |acc, (i, &v)| acc + Complex::from_polar(v, -w * i as f64));
        poly(&self.b) / poly(&self.a)
    }

    /// `y = filter(x)` from the state `z` (direct form II transposed, as lfilter), which
    /// it updates; `x` and `y` are one channel.
    fn run(&self, x: &[f64], z: &mut [f64], y: &mut [f64]) {
        let order = self.order();
        for (xi, yi) in x.iter().zip(y.iter_mut()) {
            let b0 = self.b[0];
            let out = b0 * xi + if order > 0 { z[0] } else { 0.0 };
            for i in 0..order {
                let bi = self.b.get(i + 1).copied().unwrap_or(0.0);
                let ai = self.a.get(i + 1).copied().unwrap_or(0.0);
                let next = if i + 1 < order { z[i + 1] } else { 0.0 };
                z[i] = bi * xi + next - ai * out;
            }
            *yi = out;
        }
    }

    /// The state of a filter at rest at input 1 (`scipy.signal.lfilter_zi`): the solution
    /// of (I - A^T) z = b[1:] - a[1:] b[0], A the companion matrix of a.
    fn steady_state(&self) -> Result<Vec<f64>, IlcError> {
        let order = self.order();
        let coef = |c: &[f64], i: usize| c.get(i).copied().unwrap_or(0.0);
        let mut m = DMatrix::<f64>::identity(order, order);
        for i in 0..order {
            // companion(a)^T: first column -a[1:], ones above the diagonal
            m[(i, 0)] += coef(&self.a, i + 1);
            if i + 1 < order {
                m[(i, i + 1)] -= 1.0;
            }
        }
        let rhs = nalgebra::DVector::from_fn(order, |i, _| coef(&self.b, i + 1) - coef(&self.a, i + 1) * self.b[0]);
        m.lu()
            .solve(&rhs)
            .map(|z| z.as_slice().to_vec())
            .ok_or_else(|| IlcError::InvalidParameter { what: "q filter", message: "has a pole at z = 1: no steady state for edge = \"pad\"".into() })
    }

    /// Forward and backward over one channel `x` (length n) into `y`.
    fn zero_phase(&self, x: &[f64], edge: Edge, y: &mut [f64]) -> Result<(), IlcError> {
        let order = self.order();
        match edge {
            Edge::Zero => {
                // backward (the reversed signal), then forward, from rest
                let reversed: Vec<f64> = x.iter().rev().copied().collect();
                let mut once = vec![0.0; x.len()];
                self.run(&reversed, &mut vec![0.0; order], &mut once);
                once.reverse();
                self.run(&once, &mut vec![0.0; order], y);
            }
            Edge::Pad => {
                let n = x.len();
                let pad = 3 * (self.a.len().max(self.b.len()));
                if n <= pad {
                    return Err(IlcError::InvalidParameter {
                        what: "edge",
                        message: format!("\"pad\" needs a horizon longer than the padding, 3 max(len a, len b) = {pad}; got {n} inputs"),
                    });
                }
                let mut ext = Vec::with_capacity(n + 2 * pad);
                ext.extend((1..=pad).rev().map(|i| 2.0 * x[0] - x[i]));
                ext.extend_from_slice(x);
                ext.extend((1..=pad).map(|i| 2.0 * x[n - 1] - x[n - 1 - i]));
                let zi = self.steady_state()?;
                let mut forward = vec![0.0; ext.len()];
                let mut z: Vec<f64> = zi.iter().map(|v| v * ext[0]).collect();
                self.run(&ext, &mut z, &mut forward);
                forward.reverse();
                let mut z: Vec<f64> = zi.iter().map(|v| v * forward[0]).collect();
                let mut back = vec![0.0; ext.len()];
                self.run(&forward, &mut z, &mut back);
                back.reverse();
                y.copy_from_slice(&back[pad..pad + n]);
            }
        }
        Ok(())
    }
}

/// A digital Butterworth low-pass filter of `order` with cutoff `cutoff` Hz at sampling
/// interval `dt`, as `scipy.signal.butter(order, cutoff, fs=1/dt)` designs it (bilinear
/// transform with pre-warping).
pub fn butterworth(order: usize, cutoff: f64, dt: f64) -> Result<IirFilter, IlcError> {
    if order == 0 || order > 20 {
        return Err(IlcError::InvalidParameter { what: "q_order", message: format!("must be in 1..=20, got {order}") });
    }
    let fs = 1.0 / dt;
    if !(dt.is_finite() && dt > 0.0) {
        return Err(IlcError::InvalidParameter { what: "dt", message: format!("must be finite and > 0, got {dt}") });
    }
    if !(cutoff.is_finite() && cutoff > 0.0 && cutoff < fs / 2.0) {
        return Err(IlcError::InvalidParameter {
            what: "q_cutoff",
            message: format!("must be in (0, {}) Hz (the Nyquist frequency), got {cutoff}", fs / 2.0),
        });
    }
    // scipy: Wn = cutoff / (fs/2), then the analog prototype at 2 fs' tan(pi Wn / fs')
    // with fs' = 2.
    let wn = cutoff / (fs / 2.0);
    let warped = 4.0 * (std::f64::consts::PI * wn / 2.0).tan();
    let poles: Vec<Complex<f64>> = (0..order)
        .map(|k| {
            let m = -(order as f64) + 1.0 + 2.0 * k as f64;
            -Complex::from_polar(1.0, std::f64::consts::PI * m / (2.0 * order as f64)) * warped
        })
        .collect();
    let gain = warped.powi(order as i32);
    // bilinear with fs' = 2: z = (4 + s) / (4 - s)
    let digital: Vec<Complex<f64>> = poles.iter().map(|p| (Complex::new(4.0, 0.0) + p) / (Complex::new(4.0, 0.0) - p)).collect();
    let k = gain * poles.iter().fold(Complex::new(1.0, 0.0), |acc, p| acc / (Complex::new(4.0, 0.0) - p)).re;
    let poly = |roots: &[Complex<f64>]| {
        let mut c = vec![Complex::new(1.0, 0.0)];
        for root in roots {
            let mut next = vec![Complex::new(0.0, 0.0); c.len() + 1];
            for (i, ci) in c.iter().enumerate() {
                next[i] += ci;
                next[i + 1] -= ci * root;
            }
            c = next;
        }
        c.iter().map(|v| v.re).collect::<Vec<f64>>()
    };
    let zeros = vec![Complex::new(-1.0, 0.0); order];
    let b: Vec<f64> = poly(&zeros).iter().map(|v| v * k).collect();
    let a = poly(&digital);
    // A low cutoff puts the poles next to z = 1, where the coefficients of (b, a) cancel in
    // round-off: the filter passes less than the signal's mean (order 8 at 1% of Nyquist is
    // off by 5e-3). Refused, as a Q that does not pass w = 0 stops the learning there.
    let dc = b.iter().sum::<f64>() / a.iter().sum::<f64>();
    if !((dc - 1.0).abs() <= DC_GAIN_TOLERANCE) {
        return Err(IlcError::InvalidParameter {
            what: "q_cutoff",
            message: format!(
                "{cutoff} Hz is too low for a Butterworth of order {order} at dt = {dt}: its coefficients lose the \
                 filter to round-off (its gain at w = 0 is {dc:e}, not 1); raise the cutoff or lower the order"
            ),
        });
    }
    IirFilter::new("q filter", &b, &a)
}

/// How far from 1 [`butterworth`]'s gain at w = 0 may be before the design is refused.
pub const DC_GAIN_TOLERANCE: f64 = 1e-6;

/// How the zero-phase filter Q treats the ends of the trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Edge {
    /// From rest, no padding, backward pass first (IterativeLearningControl2.jl).
    Zero,
    /// `scipy.signal.filtfilt`'s odd padding and steady-state start.
    Pad,
}

/// The learning filter L of the filtered law.
#[derive(Debug, Clone)]
pub enum LearningFilter {
    /// (L e)(k) = Γ e(k + lead), Γ r x m.
    Lead { gain: DMatrix<f64>, lead: usize },
    /// (L e)(k) = Γ (F e)(k + lead), F a causal filter of each output from rest.
    Filter { gain: DMatrix<f64>, filter: IirFilter, lead: usize },
    /// L e = γ T^+ ē, the least-squares inverse of the model's lifted map.
    Inverse { gamma: f64, model: Model },
}

/// The filtered law u_{i+1} = Q[u_i + L e_i] (see the module's docs).
#[derive(Debug, Clone)]
pub struct Filtered {
    learning: LearningFilter,
    q: Option<IirFilter>,
    edge: Edge,
    baseline: Option<Arc<Vec<f64>>>,
}

impl Filtered {
    /// Q[u_i + L e_i]; without `q`, no filtering (the law is then causal L alone).
    pub fn new(learning: LearningFilter, q: Option<IirFilter>, edge: Edge) -> Self {
        Filtered { learning, q, edge, baseline: None }
    }

    /// Filter u - `baseline` (n x r) instead of u, and add it back.
    pub fn with_baseline(mut self, baseline: Vec<f64>) -> Self {
        self.baseline = Some(Arc::new(baseline));
        self
    }
}

impl Law for Filtered {
    fn kind(&self) -> &'static str {
        "filtered"
    }

    fn check(&self, problem: &Problem<'_>) -> Result<(), IlcError> {
        let (_, r, m) = problem.dims;
        let n = problem.horizon;
        let check_gain = |gain: &DMatrix<f64>| -> Result<(), IlcError> {
            if gain.shape() != (r, m) {
                return Err(IlcError::DimensionMismatch {
                    what: "learning_gain",
                    expected: format!("{r} x {m} (r x m)"),
                    got: format!("{} x {}", gain.nrows(), gain.ncols()),
                });
            }
            check_finite("learning_gain", gain.as_slice())
        };
        let check_lead = |lead: usize| -> Result<(), IlcError> {
            if lead == 0 || lead > n {
                return Err(IlcError::InvalidParameter { what: "lead", message: format!("must be in 1..={n} (the horizon), got {lead}") });
            }
            Ok(())
        };
        match &self.learning {
            LearningFilter::Lead { gain, lead } => {
                check_gain(gain)?;
                check_lead(*lead)?;
            }
            LearningFilter::Filter { gain, lead, .. } => {
                check_gain(gain)?;
                check_lead(*lead)?;
            }
            LearningFilter::Inverse { gamma, model } => {
                if !gamma.is_finite() {
                    return Err(IlcError::InvalidParameter { what: "gamma", message: format!("must be finite, got {gamma}") });
                }
                if r > m {
                    return Err(IlcError::InvalidParameter {
                        what: "plant",
                        message: format!("the inverse of a model needs r <= m, got r = {r}, m = {m}"),
                    });
                }
                model.check(problem)?;
            }
        }
        if let (Some(q), Edge::Pad) = (&self.q, self.edge) {
            let pad = 3 * q.a.len().max(q.b.len());
            if n <= pad {
                return Err(IlcError::InvalidParameter {
                    what: "edge",
                    message: format!("\"pad\" needs a horizon longer than the padding, 3 max(len a, len b) = {pad}; got n = {n}"),
                });
            }
            q.steady_state()?;
        }
        if let Some(b) = &self.baseline {
            check_len("baseline", b.len(), n * r)?;
            check_finite("baseline", b)?;
        }
        Ok(())
    }

    fn start(&self, problem: &Problem<'_>) -> Result<Box<dyn LawState>, IlcError> {
        let (_, r, m) = problem.dims;
        let n = problem.horizon;
        let inverse = match &self.learning {
            LearningFilter::Inverse { model, .. } => Some(QuadraticRun::inverse(model, problem)),
            _ => None,
        };
        Ok(Box::new(FilteredRun {
            law: self.clone(),
            inverse,
            le: vec![0.0; n * r],
            channel: vec![0.0; n],
            out: vec![0.0; n],
            filtered_e: vec![0.0; (n + 1) * m],
        }))
    }
}

struct FilteredRun {
    law: Filtered,
    inverse: Option<QuadraticRun>,
    le: Vec<f64>,
    channel: Vec<f64>,
    out: Vec<f64>,
    filtered_e: Vec<f64>,
}

impl LawState for FilteredRun {
    fn next_input(&mut self, problem: &Problem<'_>, trial: &Trial<'_>, next: &mut [f64]) -> Result<Next, IlcError> {
        let (_, r, m) = problem.dims;
        let n = problem.horizon;
        // L e
        let lead_of = |gain: &DMatrix<f64>, e: &[f64], lead: usize, le: &mut [f64]| {
            le.fill(0.0);
            let g = gain.as_slice();
            for k in 0..n {
                if k + lead > n {
                    break;
                }
                let ek = &e[(k + lead) * m..(k + lead + 1) * m];
                let uk = &mut le[k * r..(k + 1) * r];
                for (j, &ej) in ek.iter().enumerate() {
                    for (i, ui) in uk.iter_mut().enumerate() {
                        *ui += g[i + j * r] * ej;
                    }
                }
            }
        };
        match &self.law.learning {
            LearningFilter::Lead { gain, lead } => lead_of(gain, trial.error, *lead, &mut self.le),
            LearningFilter::Filter { gain, filter, lead } => {
                let order = filter.order();
                for j in 0..m {
                    let x: Vec<f64> = (0..=n).map(|k| trial.error[k * m + j]).collect();
                    let mut y = vec![0.0; n + 1];
                    filter.run(&x, &mut vec![0.0; order], &mut y);
                    for (k, yk) in y.iter().enumerate() {
                        self.filtered_e[k * m + j] = *yk;
                    }
                }
                lead_of(gain, &self.filtered_e, *lead, &mut self.le);
            }
            LearningFilter::Inverse { gamma, .. } => {
                let inverse = self.inverse.as_mut().ok_or_else(|| IlcError::InvalidParameter { what: "model", message: "no inverse".into() })?;
                for (le, du) in self.le.iter_mut().zip(inverse.solve(problem, trial)?) {
                    *le = gamma * du;
                }
            }
        }
        let baseline = self.law.baseline.as_deref();
        // v = u_i - u_b + L e, then Q per input channel
        for (idx, v) in next.iter_mut().enumerate() {
            *v = trial.input[idx] - baseline.map_or(0.0, |b| b[idx]) + self.le[idx];
        }
        if let Some(q) = &self.law.q {
            for j in 0..r {
                for k in 0..n {
                    self.channel[k] = next[k * r + j];
                }
                q.zero_phase(&self.channel, self.law.edge, &mut self.out)?;
                for k in 0..n {
                    next[k * r + j] = self.out[k];
                }
            }
        }
        if let Some(b) = baseline {
            next.iter_mut().zip(b.iter()).for_each(|(v, b)| *v += b);
        }
        Ok(Next::Trial)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn butterworth_refuses_coefficients_that_lose_the_gain_at_w_0() {
        // order 8 at 1% of Nyquist: sum(b) / sum(a) is 1 - 5e-3 in (b, a) form (scipy's too)
        match butterworth(8, 0.5, 0.01) {
            Err(IlcError::InvalidParameter { what, message }) => {
                assert_eq!(what, "q_cutoff");
                assert!(message.contains("too low for a Butterworth of order 8"), "{message}");
            }
            other => panic!("expected a refusal, got {other:?}"),
        }
        assert!(butterworth(4, 0.5, 0.01).is_ok());
        assert!(butterworth(8, 5.0, 0.01).is_ok());
    }
}
