//! Learning laws: how the input of the next trial is computed from what a trial
//! measured. A learning run ([`crate::learn`]) is rollout, metrics and then the law, trial
//! after trial; the engine knows no law and a plant knows no law.
//!
//! * [`Law`]: a law's parameters. [`Law::check`] checks them against a problem (the
//!   plant's dimensions and the horizon) before anything runs; [`Law::start`] gives the
//!   [`LawState`] of one learning run, which may keep what it needs between trials.
//! * [`LawState::next_input`]: from one experiment's measured [`Trial`] (u, y, e), the
//!   input of the next experiment.
//! * [`CausalForm`]: the per-step form of a causal law, u_{i+1}(k) = u_i(k) + L(k) e_i(k+1)
//!   for law (3). The engine and the fused kernels use it to apply the law step by step
//!   during the rollout; they give the numbers of [`LawState::next_input`] bit for bit.
//!
//! Built in: [`PType`], law (3) of the paper.

mod p_type;

pub use p_type::{update, LearningGain, PType};

use crate::error::IlcError;

/// What a law is run on: the plant's dimensions, the horizon and the run's start.
#[derive(Debug, Clone, Copy)]
pub struct Problem<'a> {
    /// (p, r, m): state, input and output dimensions of the plant.
    pub dims: (usize, usize, usize),
    /// n: inputs u(0..n-1), outputs y(0..n).
    pub horizon: usize,
    /// y_d, (n+1) x m, time-major.
    pub reference: &'a [f64],
    /// x_d(0), p values.
    pub x0: &'a [f64],
}

/// What one experiment measured: its input and the resulting outputs and errors, all
/// time-major.
#[derive(Debug, Clone, Copy)]
pub struct Trial<'a> {
    /// The index i of the trial within its run.
    pub index: usize,
    /// u_i, n x r.
    pub input: &'a [f64],
    /// y_i, (n+1) x m, with the output disturbance.
    pub output: &'a [f64],
    /// e_i = y_d - y_i, (n+1) x m.
    pub error: &'a [f64],
}

/// The per-step form of a causal law: law (3), u_{i+1}(k) = u_i(k) + L(k) e_i(k+1), with
/// `gain` = L.
#[derive(Debug, Clone, Copy)]
pub struct CausalForm<'a> {
    pub gain: &'a LearningGain,
}

/// A learning law: its parameters. Implement it (with a [`LawState`]) for a law of your
/// own; [`PType`] is the paper's law (3).
pub trait Law: Send + Sync + std::fmt::Debug {
    /// The law's name, as in a configuration's `[law] type` ("p" for law (3)).
    fn kind(&self) -> &'static str;

    /// Checks the law's parameters against `problem` (dimensions, horizon). A run calls
    /// it once before its first trial, and [`Law::start`] only after it passed.
    fn check(&self, problem: &Problem<'_>) -> Result<(), IlcError>;

    /// The state of one learning run of this law on `problem` (checked).
    fn start<'a>(&'a self, problem: &Problem<'_>) -> Result<Box<dyn LawState + 'a>, IlcError>;

    /// The per-step form, for a causal law that has one.
    fn causal_form(&self) -> Option<CausalForm<'_>> {
        None
    }
}

/// One learning run of a law: what it keeps between trials.
pub trait LawState: Send {
    /// Writes the input of the next trial (n x r, time-major) into `next`, from the trial
    /// just measured. `next` holds that trial's input on entry.
    fn next_input(&mut self, trial: &Trial<'_>, next: &mut [f64]) -> Result<(), IlcError>;
}
