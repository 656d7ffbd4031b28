//! Learning laws: how the input of the next trial is computed from what a trial
//! measured. A learning run ([`crate::learn`]) is rollout, metrics and then the law, trial
//! after trial; the engine knows no law and a plant knows no law.
//!
//! * [`Law`]: a law's parameters. [`Law::check`] checks them against a [`Problem`] (the
//!   plant's dimensions, the horizon) before anything runs; [`Law::start`] gives the
//!   [`LawState`] of one learning run, which may keep what it needs between trials.
//! * [`LawState::next_input`]: from one experiment's measured [`Trial`] (u, y, e), the
//!   input of the next one: the next trial's ([`Next::Trial`]), or that of an extra
//!   experiment the law needs first ([`Next::Experiment`], the model-free law).
//! * [`CausalForm`]: the per-step form of law (3), u_{i+1}(k) = u_i(k) + L(k) e_i(k+d).
//!   The engine and the fused kernels use it to apply the law during the rollout; they
//!   give the numbers of [`LawState::next_input`] bit for bit.
//!
//! Notation: u_i is n x r (k = 0..n-1), y_i and e_i = y_d - y_i are (n+1) x m
//! (k = 0..n), all time-major. A law pairs u(k) with e(k+d), d the relative degree
//! (d = 1 in the paper). The model-based laws work with T, the lifted map from input
//! deviations du(0..n-1) to output deviations dy(1..n) of a model linearised along the
//! current trial ([`crate::Linearization`]), and with the lifted error
//! e_i(1..n).
//!
//! Built in: [`PType`] (law 3 of the paper), [`PD`], [`Filtered`], [`InverseModel`],
//! [`Gradient`], [`NormOptimal`], [`Optimization`], [`ModelFree`] and [`Constrained`].

mod constrained;
mod filtered;
mod model_based;
mod model_free;
mod p_type;

pub use constrained::{Constrained, Limits};
pub use filtered::{butterworth, Edge, Filtered, IirFilter, LearningFilter};
pub use model_based::{Gradient, InverseModel, Model, NormOptimal, Optimization, Weight};
pub use model_free::ModelFree;
pub use p_type::{update, LearningGain, PType, PD};

use crate::error::IlcError;
use crate::plant::Plant;

/// What a law is run on: the plant's dimensions, the horizon, the run's start and, in
/// simulation, the plant (the default model of the model-based laws).
#[derive(Clone, Copy)]
pub struct Problem<'a> {
    /// (p, r, m): state, input and output dimensions of the plant.
    pub dims: (usize, usize, usize),
    /// n: inputs u(0..n-1), outputs y(0..n).
    pub horizon: usize,
    /// y_d, (n+1) x m, time-major.
    pub reference: &'a [f64],
    /// x_d(0), p values.
    pub x0: &'a [f64],
    /// u_0, the run's first input (n x r).
    pub u0: &'a [f64],
    /// The plant that runs the trials, when the trials are simulated; `None` on a real
    /// machine (then a model-based law needs its own model).
    pub plant: Option<&'a dyn Plant>,
    /// The actuator's limits (the plant's [`Plant::input_limits`], or a real machine's):
    /// the run projects every input onto them; the constrained law takes them as bounds.
    pub input_limits: Option<&'a crate::plants::InputLimits>,
}

impl std::fmt::Debug for Problem<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Problem").field("dims", &self.dims).field("horizon", &self.horizon).field("plant", &self.plant.is_some()).finish()
    }
}

/// What one experiment measured: its input and the resulting outputs and errors, all
/// time-major.
#[derive(Debug, Clone, Copy)]
pub struct Trial<'a> {
    /// The index i of the trial within its run.
    pub index: usize,
    /// 0 for the trial itself; j >= 1 for the j-th extra experiment a law asked for
    /// after it ([`Next::Experiment`]).
    pub experiment: usize,
    /// The input applied, n x r.
    pub input: &'a [f64],
    /// y, (n+1) x m, with the output disturbance.
    pub output: &'a [f64],
    /// e = y_d - y, (n+1) x m.
    pub error: &'a [f64],
}

/// What [`LawState::next_input`] wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// The input of the next trial, u_{i+1}.
    Trial,
    /// The input of an extra experiment to run (and report back) before the next trial.
    Experiment,
}

/// The per-step form of law (3): u_{i+1}(k) = u_i(k) + L(k) e_i(k+d), k = 0..n-d, with
/// `gain` = L and `relative_degree` = d; the last d-1 inputs stay as they are.
#[derive(Debug, Clone, Copy)]
pub struct CausalForm<'a> {
    pub gain: &'a LearningGain,
    pub relative_degree: usize,
}

/// A learning law: its parameters. Implement it (with a [`LawState`]) for a law of your
/// own.
pub trait Law: Send + Sync + std::fmt::Debug {
    /// The law's name, as in a configuration's `[law] type` ("p" for law (3)).
    fn kind(&self) -> &'static str;

    /// Checks the law's parameters against `problem` (dimensions, horizon). A run calls
    /// it once before its first trial, and [`Law::start`] only after it passed.
    fn check(&self, problem: &Problem<'_>) -> Result<(), IlcError>;

    /// The state of one learning run of this law on `problem` (checked).
    fn start(&self, problem: &Problem<'_>) -> Result<Box<dyn LawState>, IlcError>;

    /// The per-step form, for law (3).
    fn causal_form(&self) -> Option<CausalForm<'_>> {
        None
    }

    /// Experiments per trial: 1, or more for a law that asks for extra experiments.
    fn experiments_per_trial(&self) -> usize {
        1
    }
}

/// One learning run of a law: what it keeps between trials.
pub trait LawState: Send {
    /// Writes the input of the next experiment (n x r, time-major) into `next`, from
    /// the experiment just measured, and says what it is. `next` holds that
    /// experiment's input on entry.
    fn next_input(&mut self, problem: &Problem<'_>, trial: &Trial<'_>, next: &mut [f64]) -> Result<Next, IlcError>;
}

/// Checks that a law's relative degree d is in 1..=n.
pub(crate) fn check_relative_degree(d: usize, n: usize) -> Result<(), IlcError> {
    if d == 0 || d > n {
        return Err(IlcError::InvalidParameter { what: "relative_degree", message: format!("must be in 1..={n} (the horizon), got {d}") });
    }
    Ok(())
}
