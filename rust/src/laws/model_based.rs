//! The model-based laws: each trial, the model (the plant itself unless another is
//! given) is run with the trial's input from x_d(0) and linearised along that prediction
//! ([`Linearization`]); T is the lifted map of that linearisation from input deviations
//! du(0..n-1) to output deviations dy(1..n), and ē = e_i(1..n) the lifted error. T is
//! never formed: T v and T^T w are sweeps through the model, and the quadratic problems
//! are solved by a Riccati recursion, so a trial costs O(n) time and memory.
//!
//! * [`InverseModel`]: u_{i+1} = u_i + γ T^+ ē.
//! * [`Gradient`]: u_{i+1} = u_i + β T^T Q ē.
//! * [`NormOptimal`]: u_{i+1} = argmin ||ē - T (u - u_i)||²_Q + ||u - u_i||²_R.
//! * [`Optimization`] (Norrlöf): u_{i+1} = Q_o (u_i + L_o ē) with
//!   Q_o = ((ρ+λ) I + T^T T)^-1 (λ I + T^T T), L_o = (λ I + T^T T)^-1 T^T, which is
//!   argmin ||ē - T (u - u_i)||² + λ ||u - u_i||² + ρ ||u||².

use std::sync::Arc;

use nalgebra::DMatrix;

use super::{Law, LawState, Next, Problem, Trial};
use crate::error::{check_finite, check_len, IlcError};
use crate::lifted::Linearization;
use crate::plant::Plant;

/// The model a model-based law uses: a plant of the same inputs and outputs as the one
/// that runs the trials, and its initial state. Default: the plant itself from x_d(0).
#[derive(Clone, Default)]
pub struct Model {
    plant: Option<Arc<dyn Plant + Send + Sync>>,
    x0: Option<Vec<f64>>,
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let dims = self.plant.as_ref().map(|p| (p.state_dim(), p.input_dim(), p.output_dim()));
        f.debug_struct("Model").field("plant (p, r, m)", &dims).field("x0", &self.x0).finish()
    }
}

impl Model {
    /// `plant` as the model, started from the run's x_d(0), or from `x0` when given
    /// (needed when the model's state dimension differs from the plant's).
    pub fn new(plant: Arc<dyn Plant + Send + Sync>, x0: Option<Vec<f64>>) -> Self {
        Model { plant: Some(plant), x0 }
    }

    pub(crate) fn check(&self, problem: &Problem<'_>) -> Result<(), IlcError> {
        let (p, r, m) = problem.dims;
        let Some(model) = &self.plant else {
            return match problem.plant {
                Some(_) => Ok(()),
                None => Err(IlcError::InvalidParameter {
                    what: "model",
                    message: "a model-based law needs a model of the plant when the trials are not simulated".into(),
                }),
            };
        };
        crate::rollout::check_dims(&**model)?;
        let dims = (model.state_dim(), model.input_dim(), model.output_dim());
        if (dims.1, dims.2) != (r, m) {
            return Err(IlcError::DimensionMismatch {
                what: "model",
                expected: format!("r = {r} inputs and m = {m} outputs, as the plant"),
                got: format!("r = {}, m = {}", dims.1, dims.2),
            });
        }
        crate::rollout::check_horizon(&**model, problem.horizon)?;
        match &self.x0 {
            Some(x0) => {
                check_len("model x0", x0.len(), dims.0)?;
                check_finite("model x0", x0)
            }
            None if dims.0 != p => Err(IlcError::InvalidParameter {
                what: "model x0",
                message: format!("the model has {} states and the plant {p}: give the model's initial state", dims.0),
            }),
            None => Ok(()),
        }
    }
}

/// A weight: a scalar times the identity, or a matrix (symmetric, positive
/// semi-definite).
#[derive(Debug, Clone, PartialEq)]
pub enum Weight {
    Scalar(f64),
    Matrix(DMatrix<f64>),
}

impl Weight {
    /// The weight as a dim x dim matrix, checked.
    pub(crate) fn matrix(&self, what: &'static str, dim: usize) -> Result<DMatrix<f64>, IlcError> {
        let w = match self {
            Weight::Scalar(s) => {
                if !(s.is_finite() && *s >= 0.0) {
                    return Err(IlcError::InvalidParameter { what, message: format!("must be finite and >= 0, got {s}") });
                }
                DMatrix::identity(dim, dim) * *s
            }
            Weight::Matrix(w) => {
                if w.shape() != (dim, dim) {
                    return Err(IlcError::DimensionMismatch {
                        what,
                        expected: format!("{dim} x {dim}"),
                        got: format!("{} x {}", w.nrows(), w.ncols()),
                    });
                }
                check_finite(what, w.as_slice())?;
                let scale = w.iter().fold(0.0_f64, |a, b| a.max(b.abs()));
                if (w - w.transpose()).iter().any(|v| v.abs() > 1e-12 * scale) {
                    return Err(IlcError::InvalidParameter { what, message: "must be symmetric".into() });
                }
                let lowest = crate::norms::symmetric_eigenvalues(what, w)?.min();
                if lowest < -1e-12 * scale {
                    return Err(IlcError::InvalidParameter {
                        what,
                        message: format!("must be positive semi-definite (an eigenvalue is {lowest:e})"),
                    });
                }
                w.clone()
            }
        };
        Ok(w)
    }
}

/// What each model-based law's run keeps: the model, and the linearisation where it does
/// not change from trial to trial (a linear model).
pub(super) struct ModelRun {
    model: Model,
    cached: Option<Linearization>,
}

impl ModelRun {
    pub(super) fn new(model: &Model) -> Self {
        ModelRun { model: model.clone(), cached: None }
    }

    /// The model, and its initial state.
    fn plant<'a>(&'a self, problem: &Problem<'a>) -> Result<(&'a dyn Plant, &'a [f64]), IlcError> {
        let plant: &dyn Plant = match (&self.model.plant, problem.plant) {
            (Some(model), _) => &**model,
            (None, Some(plant)) => plant,
            (None, None) => return Err(IlcError::InvalidParameter { what: "model", message: "no model of the plant".into() }),
        };
        Ok((plant, self.model.x0.as_deref().unwrap_or(problem.x0)))
    }

    /// T along the model's prediction of a trial with input `u`.
    pub(super) fn linearize(&mut self, problem: &Problem<'_>, u: &[f64]) -> Result<&Linearization, IlcError> {
        let (plant, x0) = self.plant(problem)?;
        if !(plant.is_linear() && self.cached.is_some()) {
            let lin = Linearization::along_trial(plant, x0, u)?;
            self.cached = Some(lin);
        }
        self.cached.as_ref().ok_or_else(|| IlcError::InvalidParameter { what: "model", message: "no linearisation".into() })
    }

    /// T along the model's prediction of a trial with input `u`, computed afresh (the
    /// cached one is along the trial's own input).
    pub(super) fn linearize_at(&self, problem: &Problem<'_>, u: &[f64]) -> Result<Linearization, IlcError> {
        let (plant, x0) = self.plant(problem)?;
        Linearization::along_trial(plant, x0, u)
    }

    /// The model's prediction of the outputs y(0..n) ((n+1) x m, time-major) of a trial
    /// with input `u`.
    pub(super) fn predict(&self, problem: &Problem<'_>, u: &[f64]) -> Result<Vec<f64>, IlcError> {
        let (plant, x0) = self.plant(problem)?;
        let (p, m) = (plant.state_dim(), plant.output_dim());
        let n = problem.horizon;
        let (mut x, mut y) = (vec![0.0; (n + 1) * p], vec![0.0; (n + 1) * m]);
        crate::rollout(plant, x0, u, None, None, &mut x, &mut y)?;
        if let Some(i) = y.iter().position(|v| !v.is_finite()) {
            return Err(IlcError::InvalidParameter {
                what: "model",
                message: format!("the model's prediction of the next trial is not finite at k = {}", i / m),
            });
        }
        Ok(y)
    }
}

/// e(1..n), the errors the inputs u(0..n-1) can change.
pub(super) fn lifted_error<'a>(trial: &Trial<'a>, m: usize) -> &'a [f64] {
    &trial.error[m..]
}

/// The inverse-model law u_{i+1} = u_i + γ T^+ ē: for r = m the exact inverse of the
/// model's lifted map (with γ = 1 the model's error is removed in one trial), for r < m
/// the least-squares one (the input that minimises the predicted ||e_{i+1}||). It needs
/// T^T T invertible: every input must move some output within the trial (for relative
/// degree d, the last d-1 inputs move nothing and stay as they are). Converges when
/// ||I - γ T_plant T^+|| < 1 (monotonically in ||ē|| for a linear plant equal to the
/// model: the error shrinks by |1 - γ| per trial).
#[derive(Debug, Clone)]
pub struct InverseModel {
    gamma: f64,
    model: Model,
}

impl InverseModel {
    pub fn new(gamma: f64, model: Model) -> Self {
        InverseModel { gamma, model }
    }
}

impl Law for InverseModel {
    fn kind(&self) -> &'static str {
        "inverse"
    }

    fn check(&self, problem: &Problem<'_>) -> Result<(), IlcError> {
        if !self.gamma.is_finite() {
            return Err(IlcError::InvalidParameter { what: "gamma", message: format!("must be finite, got {}", self.gamma) });
        }
        let (_, r, m) = problem.dims;
        if r > m {
            return Err(IlcError::InvalidParameter {
                what: "plant",
                message: format!("the inverse-model law needs at most as many inputs as outputs (r = {r}, m = {m})"),
            });
        }
        self.model.check(problem)
    }

    fn start(&self, problem: &Problem<'_>) -> Result<Box<dyn LawState>, IlcError> {
        Ok(Box::new(QuadraticRun { scale: self.gamma, ..QuadraticRun::inverse(&self.model, problem) }))
    }
}

/// The norm-optimal law (Amann, Owens and Rogers 1996):
/// u_{i+1} = argmin ||e_{i+1}||²_Q + ||u_{i+1} - u_i||²_R with e_{i+1} = ē - T (u_{i+1} - u_i)
/// predicted by the model linearised along trial i; on a linear plant
/// u_{i+1} = u_i + (R + T^T Q T)^-1 T^T Q ē. Solved by the Riccati recursion of that LQ
/// tracking problem. On a linear plant equal to its model, ||ē|| falls monotonically
/// for any Q, R > 0.
#[derive(Debug, Clone)]
pub struct NormOptimal {
    q_weight: Weight,
    r_weight: Weight,
    model: Model,
}

impl NormOptimal {
    pub fn new(q_weight: Weight, r_weight: Weight, model: Model) -> Self {
        NormOptimal { q_weight, r_weight, model }
    }
}

impl Law for NormOptimal {
    fn kind(&self) -> &'static str {
        "norm_optimal"
    }

    fn check(&self, problem: &Problem<'_>) -> Result<(), IlcError> {
        let (_, r, m) = problem.dims;
        self.q_weight.matrix("q_weight", m)?;
        self.r_weight.matrix("r_weight", r)?;
        self.model.check(problem)
    }

    fn start(&self, problem: &Problem<'_>) -> Result<Box<dyn LawState>, IlcError> {
        let (_, r, m) = problem.dims;
        Ok(Box::new(QuadraticRun {
            run: ModelRun::new(&self.model),
            q: self.q_weight.matrix("q_weight", m)?,
            r_weight: self.r_weight.matrix("r_weight", r)?,
            s_weight: DMatrix::zeros(r, r),
            scale: 1.0,
            du: vec![0.0; problem.horizon * r],
        }))
    }
}

/// Norrlöf's optimization-based law (as IterativeLearningControl2.jl's
/// `OptimizationILC`): u_{i+1} = Q_o (u_i + L_o ē), Q_o = ((ρ+λ) I + T^T T)^-1 (λ I + T^T T),
/// L_o = (λ I + T^T T)^-1 T^T: the minimiser of ||ē - T (u - u_i)||² + λ ||u - u_i||² +
/// ρ ||u||², solved by the same Riccati recursion as the norm-optimal law (no n x n
/// matrix, so every horizon fits). ρ > 0 trades the error for a smaller input; the error
/// then converges to a nonzero floor.
#[derive(Debug, Clone)]
pub struct Optimization {
    rho: f64,
    lam: f64,
    model: Model,
}

impl Optimization {
    pub fn new(rho: f64, lam: f64, model: Model) -> Self {
        Optimization { rho, lam, model }
    }
}

impl Law for Optimization {
    fn kind(&self) -> &'static str {
        "optimization"
    }

    fn check(&self, problem: &Problem<'_>) -> Result<(), IlcError> {
        Weight::Scalar(self.rho).matrix("rho", 1)?;
        Weight::Scalar(self.lam).matrix("lam", 1)?;
        self.model.check(problem)
    }

    fn start(&self, problem: &Problem<'_>) -> Result<Box<dyn LawState>, IlcError> {
        let (_, r, m) = problem.dims;
        Ok(Box::new(QuadraticRun {
            run: ModelRun::new(&self.model),
            q: DMatrix::identity(m, m),
            r_weight: DMatrix::identity(r, r) * self.lam,
            s_weight: DMatrix::identity(r, r) * self.rho,
            scale: 1.0,
            du: vec![0.0; problem.horizon * r],
        }))
    }
}

/// A run of a law whose step minimises ||ē - T du||²_Q + ||du||²_R + ||u + du||²_S
/// (then scaled): the inverse-model, norm-optimal and optimization laws, and the
/// filtered law's inverse of a model.
pub(crate) struct QuadraticRun {
    run: ModelRun,
    q: DMatrix<f64>,
    r_weight: DMatrix<f64>,
    s_weight: DMatrix<f64>,
    scale: f64,
    du: Vec<f64>,
}

impl QuadraticRun {
    /// T^+ ē: the least-squares inverse of `model`'s lifted map (Q = I, R = S = 0).
    pub(crate) fn inverse(model: &Model, problem: &Problem<'_>) -> Self {
        let (_, r, m) = problem.dims;
        QuadraticRun {
            run: ModelRun::new(model),
            q: DMatrix::identity(m, m),
            r_weight: DMatrix::zeros(r, r),
            s_weight: DMatrix::zeros(r, r),
            scale: 1.0,
            du: vec![0.0; problem.horizon * r],
        }
    }

    /// The minimiser du for the trial (unscaled).
    pub(crate) fn solve(&mut self, problem: &Problem<'_>, trial: &Trial<'_>) -> Result<&[f64], IlcError> {
        let m = problem.dims.2;
        let lin = self.run.linearize(problem, trial.input)?;
        lin.solve_quadratic(lifted_error(trial, m), trial.input, &self.q, &self.r_weight, &self.s_weight, &mut self.du)?;
        Ok(&self.du)
    }
}

impl LawState for QuadraticRun {
    fn next_input(&mut self, problem: &Problem<'_>, trial: &Trial<'_>, next: &mut [f64]) -> Result<Next, IlcError> {
        let scale = self.scale;
        let du = self.solve(problem, trial)?;
        for (u, du) in next.iter_mut().zip(du) {
            *u += scale * du;
        }
        Ok(Next::Trial)
    }
}

/// The gradient (adjoint) law u_{i+1} = u_i + β T^T Q ē: a steepest-descent step on
/// ||ē||²_Q, with T^T Q ē computed by the adjoint sweep backwards in time along the
/// trial. On a linear plant equal to its model, ||ē||_Q falls monotonically for
/// 0 < β < 2 / ||Q^(1/2) T||²; without a given β the law takes β = 1 / ||Q^(1/2) T||²
/// (the norm by 50 power iterations along the first trial), the step that removes the
/// error's largest-gain direction.
#[derive(Debug, Clone)]
pub struct Gradient {
    beta: Option<f64>,
    q_weight: Weight,
    model: Model,
}

impl Gradient {
    pub fn new(beta: Option<f64>, q_weight: Weight, model: Model) -> Self {
        Gradient { beta, q_weight, model }
    }
}

impl Law for Gradient {
    fn kind(&self) -> &'static str {
        "gradient"
    }

    fn check(&self, problem: &Problem<'_>) -> Result<(), IlcError> {
        if let Some(beta) = self.beta {
            if !(beta.is_finite() && beta > 0.0) {
                return Err(IlcError::InvalidParameter { what: "beta", message: format!("must be finite and > 0, got {beta}") });
            }
        }
        self.q_weight.matrix("q_weight", problem.dims.2)?;
        self.model.check(problem)
    }

    fn start(&self, problem: &Problem<'_>) -> Result<Box<dyn LawState>, IlcError> {
        let (_, r, m) = problem.dims;
        let n = problem.horizon;
        Ok(Box::new(GradientRun {
            run: ModelRun::new(&self.model),
            q: self.q_weight.matrix("q_weight", m)?,
            beta: self.beta,
            qe: vec![0.0; n * m],
            step: vec![0.0; n * r],
        }))
    }
}

/// The power iterations of the gradient law's step-size rule.
const POWER_ITERATIONS: usize = 50;

struct GradientRun {
    run: ModelRun,
    q: DMatrix<f64>,
    beta: Option<f64>,
    qe: Vec<f64>,
    step: Vec<f64>,
}

impl LawState for GradientRun {
    fn next_input(&mut self, problem: &Problem<'_>, trial: &Trial<'_>, next: &mut [f64]) -> Result<Next, IlcError> {
        let m = problem.dims.2;
        let lin = self.run.linearize(problem, trial.input)?;
        let beta = match self.beta {
            Some(beta) => beta,
            None => {
                let norm = lin.gain_squared(&self.q, POWER_ITERATIONS);
                if !(norm.is_finite() && norm > 0.0) {
                    return Err(IlcError::InvalidParameter {
                        what: "beta",
                        message: format!("the step-size rule needs ||Q^(1/2) T|| > 0 and finite, got ||Q^(1/2) T||^2 = {norm:e}"),
                    });
                }
                *self.beta.insert(1.0 / norm)
            }
        };
        for (out, e) in self.qe.chunks_exact_mut(m).zip(lifted_error(trial, m).chunks_exact(m)) {
            out.copy_from_slice((&self.q * nalgebra::DVectorView::from_slice(e, m)).as_slice());
        }
        lin.apply_tt(&self.qe, &mut self.step);
        for (u, s) in next.iter_mut().zip(&self.step) {
            *u += beta * s;
        }
        Ok(Next::Trial)
    }
}
