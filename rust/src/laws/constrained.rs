//! The constrained law: the next input is the minimiser of the predicted error of the
//! next trial and of an input penalty, subject to bounds on the input, on its rate and
//! on the predicted outputs. It is solved per trial as a sparse QP by Clarabel (a
//! pure-Rust interior-point solver with a sparse LDL factorisation).
//!
//! With ē = e_i(1..n), T the lifted map of the model linearised along trial i
//! ([`Linearization`]) and du = u - u_i, the law takes u_{i+1} = u_i + du with
//!
//! ```text
//! du = argmin  du^T H du + 2 γ g^T du,   H = T^T Q T + R + S,   g = -T^T Q ē + S u_i,
//!      subject to  u_min <= u_i + du <= u_max,  |u(k+1) - u(k)| <= du_max,
//!                  y_min <= y_i(1..n) + T du <= y_max.
//! ```
//!
//! With the step γ = 1 this is argmin ||ē - T du||²_Q + ||du||²_R + ||u_i + du||²_S
//! under the constraints (without constraints: the norm-optimal law for S = 0, Norrlöf's
//! optimization law for Q = I, R = λ, S = ρ). γ < 1 is the relaxed step of
//! Liao-McPherson, Balta, Wüest, Rupenyan and Lygeros (2022), which
//! IterativeLearningControl2.jl's `ConstrainedILC` implements with α = 2γ and its R as
//! S. y_i is the measured output of trial i, so on a linear plant equal to its model
//! the output bounds hold in every trial after the first.
//!
//! T is never formed: the QP keeps the model's state deviations dx(1..n) as variables
//! with the linearised dynamics dx(k+1) = F_k dx(k) + G_k du(k) as equality
//! constraints, so every row couples one step with the next and the QP has O(n (p+r)²)
//! nonzeros: the factorisation, and so a trial, costs time linear in n.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::{DMatrix, DVectorView};

use super::model_based::{lifted_error, ModelRun};
use super::{Law, LawState, Model, Next, Problem, Trial, Weight};
use crate::error::IlcError;
use crate::lifted::Linearization;

/// The constraints of the constrained law; each is optional. A bound holds one value
/// (every channel, every step), one per channel (the same at every step) or one per
/// step and channel (time-major); an infinite value is no bound.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Limits {
    /// u(k) >= u_min, k = 0..n-1: r or n x r values.
    pub u_min: Option<Vec<f64>>,
    /// u(k) <= u_max, k = 0..n-1: r or n x r values.
    pub u_max: Option<Vec<f64>>,
    /// |u(k+1) - u(k)| <= du_max, k = 0..n-2: r or (n-1) x r values.
    pub du_max: Option<Vec<f64>>,
    /// Predicted y(k) >= y_min, k = 1..n: m or n x m values.
    pub y_min: Option<Vec<f64>>,
    /// Predicted y(k) <= y_max, k = 1..n: m or n x m values.
    pub y_max: Option<Vec<f64>>,
}

/// A bound's value at step index `k` (counted from the bound's first step), channel `j`.
fn value(bound: &[f64], dim: usize, k: usize, j: usize) -> f64 {
    if bound.len() == 1 {
        bound[0]
    } else if bound.len() == dim {
        bound[j]
    } else {
        bound[k * dim + j]
    }
}

/// Checks one bound: 1, `dim` or `steps * dim` values, each allowed by `allowed`.
fn check_bound(what: &'static str, bound: Option<&[f64]>, dim: usize, steps: usize, allowed: fn(f64) -> bool, rule: &str) -> Result<(), IlcError> {
    let Some(bound) = bound else { return Ok(()) };
    if ![1, dim, steps * dim].contains(&bound.len()) {
        return Err(IlcError::DimensionMismatch {
            what,
            expected: format!("1 value, {dim} (one per channel) or {steps} x {dim} (one per step and channel)"),
            got: format!("{} values", bound.len()),
        });
    }
    match bound.iter().position(|&v| !allowed(v)) {
        Some(i) => Err(IlcError::InvalidParameter { what, message: format!("{rule}, element {i} is {}", bound[i]) }),
        None => Ok(()),
    }
}

/// Checks that `lower <= upper` at every step and channel.
fn check_order(
    names: (&'static str, &str),
    lower: Option<&[f64]>,
    upper: Option<&[f64]>,
    dim: usize,
    steps: usize,
    first_step: usize,
) -> Result<(), IlcError> {
    let (Some(lower), Some(upper)) = (lower, upper) else { return Ok(()) };
    for k in 0..steps {
        for j in 0..dim {
            let (lo, hi) = (value(lower, dim, k, j), value(upper, dim, k, j));
            if lo > hi {
                return Err(IlcError::InvalidParameter {
                    what: names.0,
                    message: format!("{} = {lo} is above {} = {hi} at k = {}, channel {}", names.0, names.1, k + first_step, j + 1),
                });
            }
        }
    }
    Ok(())
}

impl Limits {
    /// Checks the bounds against the dimensions r, m and the horizon n.
    fn check(&self, r: usize, m: usize, n: usize) -> Result<(), IlcError> {
        check_bound("u_min", self.u_min.as_deref(), r, n, |v| v < f64::INFINITY, "must be below +inf (-inf is no bound)")?;
        check_bound("u_max", self.u_max.as_deref(), r, n, |v| v > f64::NEG_INFINITY, "must be above -inf (+inf is no bound)")?;
        check_bound("du_max", self.du_max.as_deref(), r, n.saturating_sub(1), |v| v >= 0.0, "must be >= 0 (+inf is no bound)")?;
        check_bound("y_min", self.y_min.as_deref(), m, n, |v| v < f64::INFINITY, "must be below +inf (-inf is no bound)")?;
        check_bound("y_max", self.y_max.as_deref(), m, n, |v| v > f64::NEG_INFINITY, "must be above -inf (+inf is no bound)")?;
        check_order(("u_min", "u_max"), self.u_min.as_deref(), self.u_max.as_deref(), r, n, 0)?;
        check_order(("y_min", "y_max"), self.y_min.as_deref(), self.y_max.as_deref(), m, n, 1)
    }

    /// Checks that an input (n x r) meets the input bounds and the rate limit.
    fn check_input(&self, what: &'static str, u: &[f64], r: usize) -> Result<(), IlcError> {
        let n = u.len() / r;
        let outside = |k: usize, j: usize, message: String| IlcError::InvalidParameter {
            what,
            message: format!("the input of the first trial must meet the constrained law's bounds: at k = {k}, u{} {message}", j + 1),
        };
        for k in 0..n {
            for j in 0..r {
                let u_kj = u[k * r + j];
                if let Some(lo) = self.u_min.as_deref().map(|b| value(b, r, k, j)).filter(|lo| u_kj < *lo) {
                    return Err(outside(k, j, format!("= {u_kj} is below u_min = {lo}")));
                }
                if let Some(hi) = self.u_max.as_deref().map(|b| value(b, r, k, j)).filter(|hi| u_kj > *hi) {
                    return Err(outside(k, j, format!("= {u_kj} is above u_max = {hi}")));
                }
                if let (Some(b), true) = (self.du_max.as_deref(), k + 1 < n) {
                    let step = u[(k + 1) * r + j] - u_kj;
                    if step.abs() > value(b, r, k, j) {
                        return Err(outside(k, j, format!("changes by {step} to k + 1, more than du_max = {}", value(b, r, k, j))));
                    }
                }
            }
        }
        Ok(())
    }

    /// These limits with the actuator's ([`crate::plants::InputLimits`]) as further
    /// bounds on u: u_min and u_max become the tighter of the two at every step.
    fn with_actuator(&self, actuator: Option<&crate::plants::InputLimits>, r: usize, n: usize) -> Limits {
        let Some(plant) = actuator else { return self.clone() };
        let merge = |own: Option<&[f64]>, actuator: &[f64], tighter: fn(f64, f64) -> f64| {
            (0..n * r).map(|i| own.map_or(actuator[i % r], |b| tighter(value(b, r, i / r, i % r), actuator[i % r]))).collect::<Vec<f64>>()
        };
        Limits {
            u_min: Some(merge(self.u_min.as_deref(), &plant.lower, f64::max)),
            u_max: Some(merge(self.u_max.as_deref(), &plant.upper, f64::min)),
            ..self.clone()
        }
    }

    /// `u` moved into [u_min, u_max] (the interior-point solution meets the bounds only
    /// to the solver's tolerance).
    fn clip(&self, u: &mut [f64], r: usize) {
        for (i, u) in u.iter_mut().enumerate() {
            let (k, j) = (i / r, i % r);
            if let Some(b) = &self.u_max {
                *u = u.min(value(b, r, k, j));
            }
            if let Some(b) = &self.u_min {
                *u = u.max(value(b, r, k, j));
            }
        }
    }
}

/// The constrained law (module docs): weights Q (m x m) on the predicted error, R
/// (r x r) on the input change and S (r x r) on the input itself, the step γ in (0, 1],
/// the [`Limits`] and the model. R + S must be positive definite.
#[derive(Debug, Clone)]
pub struct Constrained {
    q_weight: Weight,
    r_weight: Weight,
    s_weight: Weight,
    step: f64,
    limits: Limits,
    model: Model,
    iterations: usize,
}

impl Constrained {
    pub fn new(q_weight: Weight, r_weight: Weight, s_weight: Weight, step: f64, limits: Limits, model: Model) -> Self {
        Constrained { q_weight, r_weight, s_weight, step, limits, model, iterations: 1 }
    }

    /// Up to `iterations` QPs per trial (sequential quadratic programming): each
    /// re-linearises the model along the candidate input of the one before and predicts
    /// the next trial's outputs as y_i + y_model(u_c) - y_model(u_i), so that on a
    /// nonlinear model the output bounds hold for the model's own prediction, not only
    /// for its linearisation about trial i. Stops early once a QP moves the input by at
    /// most 1e-10 (1 + max |u|). Needs step = 1. One iteration is the law of the module
    /// docs.
    pub fn with_iterations(mut self, iterations: usize) -> Self {
        self.iterations = iterations;
        self
    }

    /// The limits.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }
}

impl Law for Constrained {
    fn kind(&self) -> &'static str {
        "constrained"
    }

    fn check(&self, problem: &Problem<'_>) -> Result<(), IlcError> {
        let (_, r, m) = problem.dims;
        self.q_weight.matrix("q_weight", m)?;
        let penalty = self.r_weight.matrix("r_weight", r)? + self.s_weight.matrix("s_weight", r)?;
        let lowest = crate::norms::symmetric_eigenvalues("r_weight + s_weight", &penalty)?.min();
        if !(lowest > 0.0) {
            return Err(IlcError::InvalidParameter {
                what: "r_weight",
                message: format!(
                    "r_weight + s_weight must be positive definite, so that every input has a penalty (its lowest eigenvalue is {lowest:e})"
                ),
            });
        }
        if !(self.step > 0.0 && self.step <= 1.0) {
            return Err(IlcError::InvalidParameter { what: "step", message: format!("must be in (0, 1], got {}", self.step) });
        }
        if self.iterations == 0 {
            return Err(IlcError::InvalidParameter { what: "iterations", message: "must be >= 1".into() });
        }
        if self.iterations > 1 && self.step != 1.0 {
            return Err(IlcError::InvalidParameter {
                what: "iterations",
                message: format!(
                    "more than one QP per trial needs step = 1 (the relaxed step has no single objective to iterate on), got step = {}",
                    self.step
                ),
            });
        }
        self.limits.check(r, m, problem.horizon)?;
        let actuator = problem.input_limits;
        let limits = self.limits.with_actuator(actuator, r, problem.horizon);
        limits.check(r, m, problem.horizon)?;
        // The run clips u_0 onto the actuator's limits before the first trial.
        let mut u0 = problem.u0.to_vec();
        if let Some(actuator) = actuator {
            actuator.project(&mut u0);
        }
        limits.check_input("u0", &u0, r)?;
        self.model.check(problem)
    }

    fn start(&self, problem: &Problem<'_>) -> Result<Box<dyn LawState>, IlcError> {
        let (_, r, m) = problem.dims;
        let s = self.s_weight.matrix("s_weight", r)?;
        let rw = self.r_weight.matrix("r_weight", r)?;
        Ok(Box::new(ConstrainedRun {
            run: ModelRun::new(&self.model),
            q: self.q_weight.matrix("q_weight", m)?,
            penalty: &rw + &s,
            r: rw,
            s,
            iterations: self.iterations,
            step: self.step,
            limits: self.limits.with_actuator(problem.input_limits, r, problem.horizon),
        }))
    }
}

struct ConstrainedRun {
    run: ModelRun,
    q: DMatrix<f64>,
    /// R + S.
    penalty: DMatrix<f64>,
    r: DMatrix<f64>,
    s: DMatrix<f64>,
    iterations: usize,
    step: f64,
    limits: Limits,
}

impl LawState for ConstrainedRun {
    fn next_input(&mut self, problem: &Problem<'_>, trial: &Trial<'_>, next: &mut [f64]) -> Result<Next, IlcError> {
        let lin = self.run.linearize(problem, trial.input)?;
        let qp = Qp::new(lin, trial, &self.q, &self.penalty, &self.s, self.step, &self.limits, None)?;
        let du = qp.solve_or_explain(trial.index)?;
        let (r, p) = (qp.r, qp.p);
        let mut moved = 0.0_f64;
        for (k, u) in next.chunks_exact_mut(r).enumerate() {
            for (j, u) in u.iter_mut().enumerate() {
                *u += du[k * (r + p) + j];
                moved = moved.max(du[k * (r + p) + j].abs());
            }
        }
        self.limits.clip(next, r);
        if self.iterations > 1 && moved > 0.0 {
            self.refine(problem, trial, next)?;
        }
        Ok(Next::Trial)
    }
}

impl ConstrainedRun {
    /// The SQP iterations after the first QP ([`Constrained::with_iterations`]): `next`
    /// holds the candidate u_c and is improved in place.
    fn refine(&mut self, problem: &Problem<'_>, trial: &Trial<'_>, next: &mut [f64]) -> Result<(), IlcError> {
        let (_, r, m) = problem.dims;
        let n = problem.horizon;
        let y_of_ui = self.run.predict(problem, trial.input)?;
        let (mut y_hat, mut e_hat) = (vec![0.0; (n + 1) * m], vec![0.0; (n + 1) * m]);
        for _ in 1..self.iterations {
            // ŷ = y_i + y_model(u_c) - y_model(u_i): the measured outputs, moved as the model moves.
            let y_of_uc = self.run.predict(problem, next)?;
            for i in 0..(n + 1) * m {
                y_hat[i] = trial.output[i] + y_of_uc[i] - y_of_ui[i];
                e_hat[i] = problem.reference[i] - y_hat[i];
            }
            let candidate = next.to_vec();
            let offset: Vec<f64> = candidate.iter().zip(trial.input).map(|(c, u)| c - u).collect();
            let lin = self.run.linearize_at(problem, &candidate)?;
            let at = Trial { index: trial.index, experiment: trial.experiment, input: &candidate, output: &y_hat, error: &e_hat };
            let qp = Qp::new(&lin, &at, &self.q, &self.penalty, &self.s, 1.0, &self.limits, Some((&self.r, &offset)))?;
            let du = qp.solve_or_explain(trial.index)?;
            let p = qp.p;
            let (mut moved, mut size) = (0.0_f64, 0.0_f64);
            for (k, u) in next.chunks_exact_mut(r).enumerate() {
                for (j, u) in u.iter_mut().enumerate() {
                    *u += du[k * (r + p) + j];
                    moved = moved.max(du[k * (r + p) + j].abs());
                    size = size.max(u.abs());
                }
            }
            self.limits.clip(next, r);
            if moved <= CONVERGED * (1.0 + size) {
                break;
            }
        }
        Ok(())
    }
}

/// The SQP iterations stop once a QP moves the input by at most this, relative.
const CONVERGED: f64 = 1e-10;

/// The solver's tolerance on the duality gap (absolute and relative) and on the
/// residuals; Clarabel's default is 1e-8.
const TOLERANCE: f64 = 1e-10;

/// Which constraint a QP row is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    UMin,
    UMax,
    DuMax,
    YMin,
    YMax,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::UMin => "u_min",
            Kind::UMax => "u_max",
            Kind::DuMax => "du_max",
            Kind::YMin => "y_min",
            Kind::YMax => "y_max",
        }
    }

    fn signal(self) -> &'static str {
        match self {
            Kind::YMin | Kind::YMax => "y",
            _ => "u",
        }
    }
}

/// An inequality row: its step (u(k) and y(k): k; the rate from k-1 to k: k), kind and
/// channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Tag {
    step: usize,
    kind: Kind,
    channel: usize,
}

/// Sparse rows `a z (=|<=) b`.
#[derive(Default)]
struct Rows {
    start: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
    b: Vec<f64>,
}

impl Rows {
    fn push(&mut self, entries: impl IntoIterator<Item = (usize, f64)>, b: f64) {
        if self.start.is_empty() {
            self.start.push(0);
        }
        for (c, v) in entries {
            if v != 0.0 {
                self.cols.push(c);
                self.vals.push(v);
            }
        }
        self.start.push(self.cols.len());
        self.b.push(b);
    }

    fn len(&self) -> usize {
        self.b.len()
    }

    fn row(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let span = self.start[i]..self.start[i + 1];
        self.cols[span.clone()].iter().copied().zip(self.vals[span].iter().copied())
    }
}

/// One trial's QP in the variables z = (du(0), dx(1), du(1), dx(2), ..., du(n-1), dx(n)):
/// minimise ½ z^T P z + c^T z subject to the dynamics (equalities) and the inequality
/// rows.
struct Qp {
    r: usize,
    p: usize,
    vars: usize,
    /// The upper triangle of P.
    cost: CscMatrix<f64>,
    linear: Vec<f64>,
    dynamics: Rows,
    bounds: Rows,
    tags: Vec<Tag>,
}

impl Qp {
    /// The QP about `trial` (its input, outputs and errors, maybe predicted ones); with
    /// `offset` = (R, c) the input-change penalty is ||du + c||²_R, the change counted from
    /// u_i when the QP is taken about u_c = u_i + c (an SQP iteration).
    #[allow(clippy::too_many_arguments)]
    fn new(
        lin: &Linearization,
        trial: &Trial<'_>,
        q: &DMatrix<f64>,
        penalty: &DMatrix<f64>,
        s: &DMatrix<f64>,
        step: f64,
        limits: &Limits,
        offset: Option<(&DMatrix<f64>, &[f64])>,
    ) -> Result<Self, IlcError> {
        let (p, r, m) = lin.dims();
        let n = lin.horizon();
        let (f, g, h) = lin.parts();
        let block = r + p;
        let du = |k: usize, j: usize| k * block + j;
        let dx = |k: usize, l: usize| (k - 1) * block + r + l; // dx(k), k = 1..n
        let u = trial.input;
        let e = lifted_error(trial, m);

        let (mut pi, mut pj, mut pv) = (Vec::new(), Vec::new(), Vec::new());
        let mut upper = |i: usize, j: usize, v: f64| {
            if v != 0.0 {
                pi.push(i);
                pj.push(j);
                pv.push(v);
            }
        };
        let mut linear = vec![0.0; n * block];
        for k in 0..n {
            for a in 0..r {
                for b in a..r {
                    upper(du(k, a), du(k, b), penalty[(a, b)]);
                }
            }
            let hqh = h[k].transpose() * q * &h[k];
            for a in 0..p {
                for b in a..p {
                    upper(dx(k + 1, a), dx(k + 1, b), hqh[(a, b)]);
                }
            }
            let su = s * DVectorView::from_slice(&u[k * r..(k + 1) * r], r);
            let hqe = h[k].transpose() * (q * DVectorView::from_slice(&e[k * m..(k + 1) * m], m));
            let rc = offset.map(|(rw, c)| rw * DVectorView::from_slice(&c[k * r..(k + 1) * r], r));
            for j in 0..r {
                linear[du(k, j)] = step * su[j] + rc.as_ref().map_or(0.0, |v| v[j]);
            }
            for l in 0..p {
                linear[dx(k + 1, l)] = -step * hqe[l];
            }
        }
        let cost = CscMatrix::new_from_triplets(n * block, n * block, pi, pj, pv);

        // dx(k+1) - F_k dx(k) - G_k du(k) = 0, dx(0) = 0.
        let mut dynamics = Rows::default();
        for k in 0..n {
            for i in 0..p {
                let from_state = (0..p).filter(|_| k > 0).map(|l| (dx(k, l), -f[k][(i, l)]));
                let from_input = (0..r).map(|j| (du(k, j), -g[k][(i, j)]));
                dynamics.push(std::iter::once((dx(k + 1, i), 1.0)).chain(from_state).chain(from_input), 0.0);
            }
        }

        let mut bounds = Rows::default();
        let mut tags = Vec::new();
        let mut add = |bounds: &mut Rows, entries: Vec<(usize, f64)>, b: f64, tag: Tag| {
            bounds.push(entries, b);
            tags.push(tag);
        };
        for k in 0..n {
            for j in 0..r {
                let u_kj = u[k * r + j];
                if let Some(hi) = limits.u_max.as_deref().map(|b| value(b, r, k, j)).filter(|v| v.is_finite()) {
                    add(&mut bounds, vec![(du(k, j), 1.0)], hi - u_kj, Tag { step: k, kind: Kind::UMax, channel: j });
                }
                if let Some(lo) = limits.u_min.as_deref().map(|b| value(b, r, k, j)).filter(|v| v.is_finite()) {
                    add(&mut bounds, vec![(du(k, j), -1.0)], u_kj - lo, Tag { step: k, kind: Kind::UMin, channel: j });
                }
                if k + 1 < n {
                    if let Some(rate) = limits.du_max.as_deref().map(|b| value(b, r, k, j)).filter(|v| v.is_finite()) {
                        let change = u[(k + 1) * r + j] - u_kj;
                        let tag = Tag { step: k + 1, kind: Kind::DuMax, channel: j };
                        add(&mut bounds, vec![(du(k + 1, j), 1.0), (du(k, j), -1.0)], rate - change, tag);
                        add(&mut bounds, vec![(du(k + 1, j), -1.0), (du(k, j), 1.0)], rate + change, tag);
                    }
                }
            }
        }
        for k in 1..=n {
            for j in 0..m {
                let y_kj = trial.output[k * m + j];
                let row = |sign: f64| (0..p).map(|l| (dx(k, l), sign * h[k - 1][(j, l)])).collect::<Vec<_>>();
                if let Some(hi) = limits.y_max.as_deref().map(|b| value(b, m, k - 1, j)).filter(|v| v.is_finite()) {
                    add(&mut bounds, row(1.0), hi - y_kj, Tag { step: k, kind: Kind::YMax, channel: j });
                }
                if let Some(lo) = limits.y_min.as_deref().map(|b| value(b, m, k - 1, j)).filter(|v| v.is_finite()) {
                    add(&mut bounds, row(-1.0), y_kj - lo, Tag { step: k, kind: Kind::YMin, channel: j });
                }
            }
        }
        let qp = Qp { r, p, vars: n * block, cost, linear, dynamics, bounds, tags };
        let finite = |v: &[f64]| v.iter().all(|v| v.is_finite());
        if !(finite(&qp.cost.nzval) && finite(&qp.linear) && finite(&qp.bounds.b) && finite(&qp.bounds.vals)) {
            return Err(IlcError::InvalidParameter {
                what: "constrained law",
                message: format!(
                    "the QP built from trial {} is not finite (a bound minus the trial's value, or the weighted error, overflows)",
                    trial.index
                ),
            });
        }
        Ok(qp)
    }

    /// Solves the QP with the inequality rows that `keep` selects.
    fn solve(&self, keep: &dyn Fn(&Tag) -> bool, trial: usize) -> Result<(SolverStatus, Vec<f64>), IlcError> {
        let failure = |status: String| IlcError::SolverFailure { trial, status };
        let (mut ai, mut aj, mut av, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut append = |rows_of: &Rows, i: usize| {
            let row = b.len();
            for (c, v) in rows_of.row(i) {
                ai.push(row);
                aj.push(c);
                av.push(v);
            }
            b.push(rows_of.b[i]);
        };
        for i in 0..self.dynamics.len() {
            append(&self.dynamics, i);
        }
        let mut inequalities = 0;
        for (i, tag) in self.tags.iter().enumerate() {
            if keep(tag) {
                append(&self.bounds, i);
                inequalities += 1;
            }
        }
        let (equalities, rows) = (self.dynamics.len(), b.len());
        let a = CscMatrix::new_from_triplets(rows, self.vars, ai, aj, av);
        let mut cones = vec![SupportedConeT::ZeroConeT(equalities)];
        if inequalities > 0 {
            cones.push(SupportedConeT::NonnegativeConeT(inequalities));
        }
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .tol_gap_abs(TOLERANCE)
            .tol_gap_rel(TOLERANCE)
            .tol_feas(TOLERANCE)
            .build()
            .map_err(|e| failure(format!("settings: {e}")))?;
        let mut solver = DefaultSolver::new(&self.cost, &self.linear, &a, &b, &cones, settings).map_err(|e| failure(format!("setup: {e}")))?;
        solver.solve();
        let solution = &solver.solution;
        if solution.status == SolverStatus::Solved && !solution.x.iter().all(|v| v.is_finite()) {
            return Err(failure("a solution that is not finite".into()));
        }
        Ok((solution.status, solution.x.clone()))
    }

    /// The solution z, or an error that says which constraint cannot be met or how the
    /// solver failed.
    fn solve_or_explain(&self, trial: usize) -> Result<Vec<f64>, IlcError> {
        let (status, z) = self.solve(&|_| true, trial)?;
        match status {
            SolverStatus::Solved => Ok(z),
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => Err(self.explain_infeasible(trial)),
            other => Err(IlcError::SolverFailure { trial, status: format!("{other:?}") }),
        }
    }

    /// Finds the first step K at which the constraints up to K cannot be met (bisection:
    /// with causal dynamics, dropping the rows after K cannot make a feasible problem
    /// infeasible), then which constraints at K are to blame.
    fn explain_infeasible(&self, trial: usize) -> IlcError {
        let feasible = |keep: &dyn Fn(&Tag) -> bool| -> Result<bool, IlcError> {
            match self.solve(keep, trial)?.0 {
                SolverStatus::Solved | SolverStatus::AlmostSolved => Ok(true),
                SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => Ok(false),
                other => Err(IlcError::SolverFailure { trial, status: format!("{other:?} (while finding the infeasible constraint)") }),
            }
        };
        let explain = || -> Result<IlcError, IlcError> {
            let last = self.tags.iter().map(|t| t.step).max().unwrap_or(0);
            if feasible(&|_| true)? {
                return Ok(IlcError::SolverFailure { trial, status: "PrimalInfeasible, then feasible when solved again".into() });
            }
            // The first step K whose rows up to K cannot be met (those up to `last` cannot).
            let (mut lo, mut hi) = (0, last);
            while lo < hi {
                let mid = lo + (hi - lo) / 2;
                if feasible(&|t| t.step <= mid)? {
                    lo = mid + 1;
                } else {
                    hi = mid;
                }
            }
            let step = hi;
            let mut groups: Vec<(Kind, usize)> = Vec::new();
            for t in self.tags.iter().filter(|t| t.step == step) {
                if !groups.contains(&(t.kind, t.channel)) {
                    groups.push((t.kind, t.channel));
                }
            }
            let mut culprits = Vec::new();
            for &(kind, channel) in &groups {
                if feasible(&|t| t.step < step || (t.step == step && (t.kind, t.channel) != (kind, channel)))? {
                    culprits.push((kind, channel));
                }
            }
            if culprits.is_empty() {
                culprits = groups;
            }
            let constraint =
                culprits.iter().map(|(kind, c)| format!("{} on {}{}", kind.name(), kind.signal(), c + 1)).collect::<Vec<_>>().join(" and ");
            Ok(IlcError::Infeasible { trial, step, constraint })
        };
        explain().unwrap_or_else(|e| e)
    }
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::AtomicBool;
    use std::sync::Arc;

    use super::*;
    use crate::laws::NormOptimal;
    use crate::plants::{LinearTimeVarying, MatrixSequence};
    use crate::{learn_general, Disturbance, LearningSetup, RunOptions};

    /// A lightly damped second-order plant, position measured (relative degree 2 would
    /// leave the last input idle; the output here is position + 0.5 velocity).
    fn plant() -> LinearTimeVarying {
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.1, -0.2, 0.95]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 0.1]);
        let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.5]);
        LinearTimeVarying::new(MatrixSequence::Constant(a), MatrixSequence::Constant(b), MatrixSequence::Constant(c)).expect("plant")
    }

    fn run(law: Arc<dyn Law>, n: usize, trials: usize) -> Result<crate::LearningResult, IlcError> {
        let reference = (0..=n).map(|k| (std::f64::consts::PI * k as f64 / n as f64).sin()).collect();
        let setup = LearningSetup { reference, x0: vec![0.0; 2], u0: vec![0.0; n], law, disturbance: Disturbance::default(), region: None };
        learn_general(&plant(), &setup, &RunOptions { trials, keep_history: true, alpha: 1.0 }, &AtomicBool::new(false)).map_err(|s| s.error)
    }

    fn constrained(limits: Limits) -> Arc<dyn Law> {
        Arc::new(Constrained::new(Weight::Scalar(1.0), Weight::Scalar(1e-3), Weight::Scalar(0.0), 1.0, limits, Model::default()))
    }

    #[test]
    fn without_limits_it_is_the_norm_optimal_law() {
        let n = 40;
        let free = run(constrained(Limits::default()), n, 4).expect("constrained");
        let norm_optimal = run(Arc::new(NormOptimal::new(Weight::Scalar(1.0), Weight::Scalar(1e-3), Model::default())), n, 4).expect("norm-optimal");
        let (a, b) = (free.history.expect("history").u, norm_optimal.history.expect("history").u);
        let scale = b.iter().fold(0.0_f64, |s, v| s.max(v.abs()));
        let worst = a.iter().zip(&b).fold(0.0_f64, |s, (x, y)| s.max((x - y).abs()));
        assert!(worst < 1e-6 * scale, "largest difference {worst:e}, scale {scale}");
    }

    #[test]
    fn inputs_stay_within_their_bounds_and_rate() {
        let n = 40;
        let limits = Limits { u_min: Some(vec![-0.5]), u_max: Some(vec![0.5]), du_max: Some(vec![0.2]), ..Limits::default() };
        let history = run(constrained(limits), n, 6).expect("run").history.expect("history");
        assert!(history.u.iter().all(|u| (-0.5..=0.5).contains(u)));
        for trial in history.u.chunks_exact(n) {
            assert!(trial.windows(2).all(|w| (w[1] - w[0]).abs() <= 0.2 + 1e-7));
        }
        // The bound is active: the unconstrained law asks for more.
        let free = run(constrained(Limits::default()), n, 6).expect("run").history.expect("history");
        assert!(free.u.iter().any(|u| u.abs() > 0.6));
        assert!(history.u.iter().any(|u| (u.abs() - 0.5).abs() < 1e-9));
    }

    #[test]
    fn output_bounds_hold_after_the_first_trial_on_an_exact_linear_model() {
        let n = 40;
        let limits = Limits { y_max: Some(vec![0.8]), ..Limits::default() };
        let history = run(constrained(limits), n, 5).expect("run").history.expect("history");
        for (i, y) in history.y.chunks_exact(n + 1).enumerate().skip(1) {
            assert!(y[1..].iter().all(|&y| y <= 0.8 + 1e-7), "trial {i}: {:?}", y.iter().cloned().fold(f64::MIN, f64::max));
        }
    }

    #[test]
    fn infeasible_output_bounds_name_the_step_and_the_constraint() {
        let n = 40;
        // The input can move y(k) by at most about 0.05 k^2 / 2 ... in a few steps it
        // cannot reach y >= 0.3 by k = 3.
        let mut y_min = vec![f64::NEG_INFINITY; n];
        y_min[2] = 0.3; // y(3)
        let limits = Limits { u_min: Some(vec![-1.0]), u_max: Some(vec![1.0]), y_min: Some(y_min), ..Limits::default() };
        match run(constrained(limits), n, 3) {
            Err(IlcError::Infeasible { trial, step, constraint }) => {
                assert_eq!((trial, step), (0, 3));
                assert_eq!(constraint, "y_min on y1");
            }
            other => panic!("expected infeasibility, got {other:?}"),
        }
    }

    #[test]
    fn bad_limits_are_refused_by_name() {
        let check = |limits: Limits| run(constrained(limits), 10, 1).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(check(Limits { u_min: Some(vec![1.0]), u_max: Some(vec![0.0]), ..Limits::default() }).starts_with("u_min"));
        assert!(check(Limits { du_max: Some(vec![-1.0]), ..Limits::default() }).starts_with("du_max"));
        assert!(check(Limits { y_max: Some(vec![1.0, 2.0]), ..Limits::default() }).starts_with("y_max"));
        assert!(check(Limits { u_min: Some(vec![f64::NAN]), ..Limits::default() }).starts_with("u_min"));
        assert!(check(Limits { u_min: Some(vec![0.5]), ..Limits::default() }).starts_with("u0"));
        let no_penalty = Constrained::new(Weight::Scalar(1.0), Weight::Scalar(0.0), Weight::Scalar(0.0), 1.0, Limits::default(), Model::default());
        assert!(run(Arc::new(no_penalty), 10, 1).err().map(|e| e.to_string()).unwrap_or_default().starts_with("r_weight"));
    }
}
