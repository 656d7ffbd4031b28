//! The learning run: T trials of rollout, metrics and the learning law in one call.
//!
//! The engine runs any [`Law`] on any [`Plant`]: per trial, the rollout from x_d(0) plus
//! the trial's initial-state error with its disturbances, the error e = y_d - y and the
//! metrics, then [`LawState::next_input`] for the next trial ([`learn_general`]). Two faster
//! paths give the same numbers bit for bit (tests check it): a law with a per-step form
//! ([`Law::causal_form`]) is applied during the rollout, u(k-1) as soon as e(k) is known;
//! and the single link has a fused kernel of law (3) ([`crate::plant::Builtin`]).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use crate::error::{check_finite, check_len, product, IlcError};
use crate::laws::{CausalForm, Law, LawState, LearningGain, Next, Problem, Trial};
use crate::noise::{Disturbance, Signal};
use crate::plant::{Builtin, Plant};
use crate::rollout::{check_dims, check_horizon};

/// What a learning run is given.
#[derive(Debug, Clone)]
pub struct LearningSetup {
    /// y_d, (n+1) x m, time-major.
    pub reference: Vec<f64>,
    /// x_d(0), the nominal initial state (p); trial i starts at x_d(0) plus its
    /// initial-state error.
    pub x0: Vec<f64>,
    /// u_0, n x r, time-major.
    pub u0: Vec<f64>,
    /// The learning law, e.g. [`crate::PType`] (law 3).
    pub law: Arc<dyn Law>,
    /// w, v and the initial-state error of every trial.
    pub disturbance: Disturbance,
    /// The box of states over which the run's guarantees (the constants of the proof,
    /// condition (4)) were estimated: the run records where its state first leaves it
    /// ([`LearningResult::left_region`]). `None`: no check (the numbers are the same
    /// either way).
    pub region: Option<Region>,
}

/// A box of states lower <= x <= upper (p values each).
#[derive(Debug, Clone, PartialEq)]
pub struct Region {
    /// The lower corner.
    pub lower: Vec<f64>,
    /// The upper corner.
    pub upper: Vec<f64>,
}

/// Where a run's state first left its [`Region`]: trial `trial` (of this run, from 0),
/// time step `step`, state coordinate `state`, whose value `value` is not within
/// `lower`..`upper` (a non-finite value counts as outside).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegionExit {
    pub trial: usize,
    pub step: usize,
    pub state: usize,
    pub value: f64,
    pub lower: f64,
    pub upper: f64,
}

impl Region {
    /// The first coordinate of `x` outside the box, as a record at (trial, step).
    #[inline]
    fn exit(&self, x: &[f64], trial: usize, step: usize) -> Option<RegionExit> {
        let (lo, hi) = (&self.lower[..x.len()], &self.upper[..x.len()]);
        let state = (0..x.len()).find(|&j| !(lo[j] <= x[j] && x[j] <= hi[j]))?;
        Some(RegionExit { trial, step, state, value: x[state], lower: lo[state], upper: hi[state] })
    }

    fn validate(&self, p: usize) -> Result<(), IlcError> {
        check_len("region lower corner", self.lower.len(), p)?;
        check_len("region upper corner", self.upper.len(), p)?;
        check_finite("region lower corner", &self.lower)?;
        check_finite("region upper corner", &self.upper)?;
        match (0..p).find(|&j| self.lower[j] > self.upper[j]) {
            Some(j) => Err(IlcError::InvalidParameter {
                what: "region",
                message: format!("lower corner exceeds upper corner in coordinate {j} ({} > {})", self.lower[j], self.upper[j]),
            }),
            None => Ok(()),
        }
    }
}

/// How a learning run is carried out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunOptions {
    /// Number of trials T >= 1.
    pub trials: usize,
    /// Keep u, x, y, e of every trial; otherwise only the per-trial metrics.
    pub keep_history: bool,
    /// alpha of the per-trial alpha-norm of the error (>= 1).
    pub alpha: f64,
}

/// Every trial's u, x, y, e, trial-major then time-major: trial i's x at time k is
/// `x[(i*(n+1) + k)*p ..][..p]`.
#[derive(Debug, Clone, PartialEq)]
pub struct History {
    /// u_i, T x n x r.
    pub u: Vec<f64>,
    /// x_i, T x (n+1) x p.
    pub x: Vec<f64>,
    /// y_i, T x (n+1) x m (with the output disturbance).
    pub y: Vec<f64>,
    /// e_i = y_d - y_i, T x (n+1) x m.
    pub e: Vec<f64>,
}

/// What a learning run returns.
#[derive(Debug, Clone, PartialEq)]
pub struct LearningResult {
    /// T, the number of trials run.
    pub trials: usize,
    /// n, the horizon (time steps k = 0..n).
    pub horizon: usize,
    /// T x m: max over k of |e_i(k)| per output.
    pub max_abs_error: Vec<f64>,
    /// T: sup_k ||e_i(k)||.
    pub sup_norm_error: Vec<f64>,
    /// T: sup_k ||e_i(k)|| alpha^-k.
    pub alpha_norm_error: Vec<f64>,
    /// T: the Euclidean norm of e_i over k = 0..n and every output, (sum_k |e_i(k)|^2)^(1/2)
    /// (the "norm of the error" ILC studies compare).
    pub error_norm: Vec<f64>,
    /// The experiments of the trials: `trials`, plus the extra experiments of a law that
    /// asks for them ([`crate::laws::Next::Experiment`]).
    pub experiments: usize,
    /// u_T, the input law (3) computes after the last trial (n x r).
    pub next_input: Vec<f64>,
    /// T: for a plant with input limits ([`Plant::input_limits`]), how many samples of
    /// u_i are at a limit ([`crate::plants::InputLimits::at_limits`]): the limits were
    /// active in trial i where this is not 0. Zeros for a plant without limits.
    pub saturated: Vec<usize>,
    /// Every trial's signals when [`RunOptions::keep_history`] is set.
    pub history: Option<History>,
    /// Where the state first left [`LearningSetup::region`], if it did (`None` without
    /// a region). In a run that stopped early it may name the trial that stopped.
    pub left_region: Option<RegionExit>,
}

/// Runs T trials: trial i applies u_i from x_d(0) + initial error, with that trial's
/// disturbances; then the law gives u_{i+1}.
///
/// Errors: dimensions or values that do not fit the plant, and
/// [`IlcError::Divergence`] when a trial's state, output or next input is not finite.
pub fn learn<P: Plant + ?Sized>(plant: &P, setup: &LearningSetup, options: &RunOptions) -> Result<LearningResult, IlcError> {
    learn_cancellable(plant, setup, options, &AtomicBool::new(false))
}

/// [`learn`] that stops with [`IlcError::Interrupted`] before the next trial once
/// `cancel` is set (from another thread, e.g. on Ctrl-C).
pub fn learn_cancellable<P: Plant + ?Sized>(
    plant: &P,
    setup: &LearningSetup,
    options: &RunOptions,
    cancel: &AtomicBool,
) -> Result<LearningResult, IlcError> {
    learn_until_stopped(plant, setup, options, cancel).map_err(|stopped| stopped.error)
}

/// [`learn_cancellable`] that, when a run stops early (divergence, cancel), also
/// returns the trials it completed. Takes the fastest path for the plant and the law.
pub fn learn_until_stopped<P: Plant + ?Sized>(
    plant: &P,
    setup: &LearningSetup,
    options: &RunOptions,
    cancel: &AtomicBool,
) -> Result<LearningResult, Stopped> {
    let n = check_run(plant, setup, options)?;
    let Some(form) = setup.law.causal_form() else {
        return on_builtin!(plant, p => learn_checked(p, n, setup, options, cancel));
    };
    // The fused kernel does not watch a region; the per-step path gives its numbers.
    if let (Some(Builtin::SingleLink(link)), 1, None) = (plant.builtin(), form.relative_degree, &setup.region) {
        return crate::plants::learn_single_link(link, n, setup, form.gain, options, cancel);
    }
    on_builtin!(plant, p => causal_run(p, n, setup, form, options, cancel))
}

/// `$run` with `$p` the built-in plant `$plant` is (so that its steps are called
/// directly, not through a wrapper's `match` or a trait object), or `$plant` itself.
macro_rules! on_builtin {
    ($plant:expr, $p:ident => $run:expr) => {
        match $plant.builtin() {
            Some(Builtin::SingleLink($p)) => $run,
            Some(Builtin::LinearTimeVarying($p)) => $run,
            Some(Builtin::TwoLinkArm($p)) => $run,
            None => {
                let $p = $plant;
                $run
            }
        }
    };
}
use on_builtin;

/// The general engine: every law, every plant, trial by trial (rollout and metrics,
/// then [`LawState::next_input`]), without the per-step forms or fused kernels that
/// [`learn_until_stopped`] uses where they apply (and which give its numbers bit for
/// bit).
pub fn learn_general<P: Plant + ?Sized>(
    plant: &P,
    setup: &LearningSetup,
    options: &RunOptions,
    cancel: &AtomicBool,
) -> Result<LearningResult, Stopped> {
    let n = check_run(plant, setup, options)?;
    on_builtin!(plant, p => learn_checked(p, n, setup, options, cancel))
}

/// A learning run that did not finish: why, and what it completed.
#[derive(Debug, Clone, PartialEq)]
pub struct Stopped {
    /// Why it stopped.
    pub error: IlcError,
    /// The trials completed before it stopped (`trials` of them, maybe 0), with
    /// `next_input` the input of the first trial not completed; `None` when the
    /// arguments were refused before any trial.
    pub completed: Option<Box<LearningResult>>,
}

impl From<IlcError> for Stopped {
    /// An error before any trial ran.
    fn from(error: IlcError) -> Self {
        Stopped { error, completed: None }
    }
}

impl LearningResult {
    /// The first `trials` trials of this result of a plant of dimensions (p, r, m), with
    /// `next_input` as given.
    pub(crate) fn truncated(mut self, trials: usize, next_input: Vec<f64>, (p, r, m): (usize, usize, usize)) -> Self {
        let n = self.horizon;
        self.max_abs_error.truncate(trials * m);
        self.sup_norm_error.truncate(trials);
        self.alpha_norm_error.truncate(trials);
        self.error_norm.truncate(trials);
        self.saturated.truncate(trials);
        if let Some(h) = self.history.as_mut() {
            h.u.truncate(trials * n * r);
            h.x.truncate(trials * (n + 1) * p);
            h.y.truncate(trials * (n + 1) * m);
            h.e.truncate(trials * (n + 1) * m);
        }
        self.trials = trials;
        self.next_input = next_input;
        self
    }
}

/// Calls `f::<.., P_, R_, M_>(args)` with the dimensions (p, r, m) as constants for the
/// few small shapes, (0, 0, 0) ("read them at run time") for the others. The small
/// shapes get their own copy of a loop: the same source, so the same operations, with
/// the inner loops unrolled and without bounds checks. Pair with [`known_dim`].
/// `by_shape!(dims, f(args))` for an `f` with no other generic parameters.
#[macro_export]
macro_rules! by_shape {
    ($dims:expr, $f:ident($($arg:expr),*)) => {
        $crate::by_shape!($dims, $f::<>($($arg),*))
    };
    ($dims:expr, $f:ident::<$($g:ty),*>($($arg:expr),*)) => {
        match $dims {
            (1, 1, 1) => $f::<$($g,)* 1, 1, 1>($($arg),*),
            (2, 1, 1) => $f::<$($g,)* 2, 1, 1>($($arg),*),
            (2, 1, 2) => $f::<$($g,)* 2, 1, 2>($($arg),*),
            (3, 1, 1) => $f::<$($g,)* 3, 1, 1>($($arg),*),
            (4, 2, 2) => $f::<$($g,)* 4, 2, 2>($($arg),*),
            _ => $f::<$($g,)* 0, 0, 0>($($arg),*),
        }
    };
}

/// A dimension of a [`by_shape`] copy: the constant, or `dim` where it is 0.
#[inline(always)]
pub const fn known_dim(fixed: usize, dim: usize) -> usize {
    if fixed == 0 {
        dim
    } else {
        fixed
    }
}

/// How a run turns its trials into inputs: law (3) step by step during the rollout
/// ([`PerStep`]), or a law after each experiment ([`PerTrial`]). The loop that runs the
/// trials ([`run_trials`]) is the same for both.
trait Learner {
    /// After y(k) and e(k) of the trial are known; `next` holds the trial's input on
    /// entry to the trial and becomes the next one.
    fn at_step(&mut self, k: usize, y: &[f64], e: &[f64], next: &mut [f64]);
    /// After trial i (with input `u`): the rest of the next input, or the input of an
    /// extra experiment.
    fn end(&mut self, problem: &Problem<'_>, i: usize, u: &[f64], next: &mut [f64]) -> Result<Next, IlcError>;
    /// After extra experiment `trial` (its input, y and e): as [`Learner::end`].
    fn extra(&mut self, problem: &Problem<'_>, trial: &Trial<'_>, next: &mut [f64]) -> Result<Next, IlcError>;
}

/// Law (3) by its per-step form: u(k-d) += L(k-d) e(k) as soon as e(k) is known, in the
/// order of [`crate::laws::update`].
struct PerStep<'a, const R_: usize, const M_: usize> {
    gain: &'a LearningGain,
    d: usize,
    r: usize,
    m: usize,
}

impl<const R_: usize, const M_: usize> Learner for PerStep<'_, R_, M_> {
    #[inline(always)]
    fn at_step(&mut self, k: usize, _y: &[f64], e: &[f64], next: &mut [f64]) {
        if k < self.d {
            return;
        }
        let (r, m) = (known_dim(R_, self.r), known_dim(M_, self.m));
        let at = k - self.d;
        let l = self.gain.at(at).as_slice();
        let uk = &mut next[at * r..(at + 1) * r];
        for (j, &ej) in e[..m].iter().enumerate() {
            for (ii, ui) in uk.iter_mut().enumerate() {
                *ui += l[ii + j * r] * ej;
            }
        }
    }

    fn end(&mut self, _problem: &Problem<'_>, _i: usize, _u: &[f64], _next: &mut [f64]) -> Result<Next, IlcError> {
        Ok(Next::Trial)
    }

    fn extra(&mut self, _problem: &Problem<'_>, _trial: &Trial<'_>, _next: &mut [f64]) -> Result<Next, IlcError> {
        Ok(Next::Trial)
    }
}

/// A law after each experiment: the trial's y and e are kept for [`LawState::next_input`].
struct PerTrial<'a> {
    law: &'a mut dyn LawState,
    y: Vec<f64>,
    e: Vec<f64>,
    m: usize,
}

impl Learner for PerTrial<'_> {
    #[inline(always)]
    fn at_step(&mut self, k: usize, y: &[f64], e: &[f64], _next: &mut [f64]) {
        let m = self.m;
        self.y[k * m..(k + 1) * m].copy_from_slice(y);
        self.e[k * m..(k + 1) * m].copy_from_slice(e);
    }

    fn end(&mut self, problem: &Problem<'_>, i: usize, u: &[f64], next: &mut [f64]) -> Result<Next, IlcError> {
        self.law.next_input(problem, &Trial { index: i, experiment: 0, input: u, output: &self.y, error: &self.e }, next)
    }

    fn extra(&mut self, problem: &Problem<'_>, trial: &Trial<'_>, next: &mut [f64]) -> Result<Next, IlcError> {
        self.law.next_input(problem, trial, next)
    }
}

/// The general engine on a checked run of horizon n.
fn learn_checked<P: Plant + ?Sized>(
    plant: &P,
    n: usize,
    setup: &LearningSetup,
    options: &RunOptions,
    cancel: &AtomicBool,
) -> Result<LearningResult, Stopped> {
    let dims = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    let mut law = setup.law.start(&problem(setup, dims, n, Some(&plant)))?;
    let m = dims.2;
    let mut learner = PerTrial { law: &mut *law, y: vec![0.0; (n + 1) * m], e: vec![0.0; (n + 1) * m], m };
    by_shape!(dims, run_trials::<P, PerTrial>(plant, n, setup, options, cancel, &mut learner))
}

/// Law (3) by its per-step form on a checked run.
fn causal_run<P: Plant + ?Sized>(
    plant: &P,
    n: usize,
    setup: &LearningSetup,
    form: CausalForm<'_>,
    options: &RunOptions,
    cancel: &AtomicBool,
) -> Result<LearningResult, Stopped> {
    let dims = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    by_shape!(dims, causal_shape::<P>(plant, n, setup, form, options, cancel))
}

/// [`causal_run`] in the copy for dimensions (`P_`, `R_`, `M_`).
pub(crate) fn causal_shape<P: Plant + ?Sized, const P_: usize, const R_: usize, const M_: usize>(
    plant: &P,
    n: usize,
    setup: &LearningSetup,
    form: CausalForm<'_>,
    options: &RunOptions,
    cancel: &AtomicBool,
) -> Result<LearningResult, Stopped> {
    let mut learner = PerStep::<R_, M_> { gain: form.gain, d: form.relative_degree, r: plant.input_dim(), m: plant.output_dim() };
    run_trials::<P, PerStep<R_, M_>, P_, R_, M_>(plant, n, setup, options, cancel, &mut learner)
}

/// The trials of a checked run of horizon n, for plant dimensions `P_`, `R_`, `M_` (or
/// 0: "read them from the plant", see [`by_shape`]). Per trial one pass over k: x(k)
/// from the plant (plus w), y(k) and e(k) (plus v), the metrics, and the learner's
/// step; then the learner's end of the trial. It stops at the first non-finite error
/// (naming the state or the output) and, after the trial, at a non-finite next input.
fn run_trials<P: Plant + ?Sized, L: Learner, const P_: usize, const R_: usize, const M_: usize>(
    plant: &P,
    n: usize,
    setup: &LearningSetup,
    options: &RunOptions,
    cancel: &AtomicBool,
    learner: &mut L,
) -> Result<LearningResult, Stopped> {
    let (p, r, m) = (known_dim(P_, plant.state_dim()), known_dim(R_, plant.input_dim()), known_dim(M_, plant.output_dim()));
    let t = options.trials;
    let d = &setup.disturbance;

    // A plant's input limits: every input applied is projected onto them.
    let limits = plant.input_limits();
    let mut u = setup.u0.clone();
    if let Some(limits) = limits {
        limits.project(&mut u);
    }
    let mut saturated = vec![0; t];
    let mut next = vec![0.0; n * r];
    let (mut xk, mut x_next) = (vec![0.0; p], vec![0.0; p]);
    let (mut yk, mut ek) = (vec![0.0; m], vec![0.0; m]);
    let mut w_buf = vec![0.0; n * p];
    let mut v_buf = vec![0.0; (n + 1) * m];
    let mut x0_err = vec![0.0; p];

    let alpha_weights = crate::norms::alpha_weights(options.alpha, n);
    let unit_alpha = options.alpha == 1.0;
    let mut max_abs_error = vec![0.0_f64; t * m];
    let mut sup_norm_error = vec![0.0; t];
    let mut alpha_norm_error = vec![0.0; t];
    let mut error_norm = vec![0.0; t];
    // Those of the completed trials, and those run.
    let (mut completed_experiments, mut experiments) = (0, 0);
    // The extra experiments some laws ask for (the model-free law): their buffers.
    let extra = setup.law.experiments_per_trial() > 1;
    let extra_len = |len: usize| if extra { len } else { 0 };
    let (mut extra_u, mut extra_x) = (vec![0.0; extra_len(n * r)], vec![0.0; extra_len((n + 1) * p)]);
    let (mut extra_y, mut extra_e) = (vec![0.0; extra_len((n + 1) * m)], vec![0.0; extra_len((n + 1) * m)]);
    let problem = problem(setup, (p, r, m), n, Some(&plant));
    let mut history = options.keep_history.then(|| History {
        u: Vec::with_capacity(t * n * r),
        x: Vec::with_capacity(t * (n + 1) * p),
        y: Vec::with_capacity(t * (n + 1) * m),
        e: Vec::with_capacity(t * (n + 1) * m),
    });
    // The region to watch, until the state first leaves it.
    let mut watch = setup.region.as_ref();
    let mut left_region = None;
    let result =
        |max_abs_error, sup_norm_error, alpha_norm_error, error_norm, experiments, next_input, saturated, history, left_region| LearningResult {
            trials: t,
            horizon: n,
            max_abs_error,
            sup_norm_error,
            alpha_norm_error,
            error_norm,
            experiments,
            next_input,
            saturated,
            history,
            left_region,
        };
    for i in 0..t {
        // Stops with the i trials completed and u_i.
        macro_rules! stop {
            ($error:expr) => {
                return Err(Stopped {
                    error: $error,
                    completed: Some(Box::new(
                        result(
                            max_abs_error,
                            sup_norm_error,
                            alpha_norm_error,
                            error_norm,
                            completed_experiments,
                            Vec::new(),
                            saturated,
                            history,
                            left_region,
                        )
                        .truncated(i, u, (p, r, m)),
                    )),
                })
            };
        }
        if cancel.load(Ordering::Relaxed) {
            stop!(IlcError::Interrupted { completed: i });
        }
        saturated[i] = limits.map_or(0, |l| l.at_limits(&u));
        next.copy_from_slice(&u);
        xk.copy_from_slice(&setup.x0);
        if let Some(err) = d.fill(Signal::InitialState, d.seed, i, p, &mut x0_err) {
            for (a, b) in xk.iter_mut().zip(err) {
                *a += b;
            }
        }
        let w = d.fill(Signal::State, d.seed, i, p, &mut w_buf);
        let v = d.fill(Signal::Output, d.seed, i, m, &mut v_buf);
        if let Some(h) = history.as_mut() {
            h.u.extend_from_slice(&u);
        }
        let maxes = &mut max_abs_error[i * m..(i + 1) * m];
        let (mut sup, mut alpha_sup, mut sum) = (0.0_f64, 0.0_f64, 0.0_f64);
        for k in 0..=n {
            if k > 0 {
                // x(k) = f(x(k-1), k-1) + B u(k-1) + w(k-1)
                plant.step(k - 1, &xk, &u[(k - 1) * r..k * r], &mut x_next);
                if let Some(w) = w {
                    for (a, b) in x_next.iter_mut().zip(&w[(k - 1) * p..k * p]) {
                        *a += b;
                    }
                }
                std::mem::swap(&mut xk, &mut x_next);
            }
            if let Some(region) = watch {
                if let Some(exit) = region.exit(&xk, i, k) {
                    left_region = Some(exit);
                    watch = None;
                }
            }
            plant.output(k, &xk, &mut yk);
            if let Some(v) = v {
                for (a, b) in yk.iter_mut().zip(&v[k * m..(k + 1) * m]) {
                    *a += b;
                }
            }
            for j in 0..m {
                ek[j] = setup.reference[k * m + j] - yk[j];
                if !ek[j].is_finite() {
                    let what = if xk.iter().all(|v| v.is_finite()) { "the output" } else { "the state" };
                    stop!(IlcError::Divergence { trial: i, step: k, what, completed: i });
                }
                maxes[j] = maxes[j].max(ek[j].abs());
            }
            // sup_k sqrt(s_k) = sqrt(sup_k s_k) exactly (sqrt is monotone and correctly
            // rounded): one sqrt per trial, unless alpha > 1 needs one per step.
            let square: f64 = ek.iter().map(|v| v * v).sum();
            sup = sup.max(square);
            sum += square;
            if !unit_alpha {
                alpha_sup = alpha_sup.max(square.sqrt() * alpha_weights[k]);
            }
            if let Some(h) = history.as_mut() {
                h.x.extend_from_slice(&xk);
                h.y.extend_from_slice(&yk);
                h.e.extend_from_slice(&ek);
            }
            learner.at_step(k, &yk, &ek, &mut next);
        }
        experiments += 1;
        sup_norm_error[i] = sup.sqrt();
        alpha_norm_error[i] = if unit_alpha { sup_norm_error[i] } else { alpha_sup };
        error_norm[i] = sum.sqrt();
        if crate::norms::needs_scaling(sup, maxes) {
            // The squares under- or overflowed: the trial again (the same disturbances,
            // experiment 0), its norms with scaling.
            let (mut x, mut y, mut e) = (vec![0.0; (n + 1) * p], vec![0.0; (n + 1) * m], vec![0.0; (n + 1) * m]);
            if let Err(error) = extra_experiment(plant, setup, (i, 0), &u, &mut x, &mut y, &mut e) {
                stop!(error);
            }
            (sup_norm_error[i], alpha_norm_error[i], error_norm[i]) = crate::norms::trial_norms(&e, m, options.alpha);
        }
        let mut asked = learner.end(&problem, i, &u, &mut next);
        // Extra experiments, until the law gives the next trial's input.
        let mut j = 0;
        while let Ok(Next::Experiment) = asked {
            j += 1;
            if let Some(at) = next.iter().position(|v| !v.is_finite()) {
                stop!(IlcError::Divergence { trial: i, step: at / r, what: "the input of an extra experiment", completed: i });
            }
            if let Some(limits) = limits {
                limits.project(&mut next);
            }
            extra_u.copy_from_slice(&next);
            if let Err(error) = extra_experiment(plant, setup, (i, j), &extra_u, &mut extra_x, &mut extra_y, &mut extra_e) {
                stop!(error);
            }
            experiments += 1;
            asked = learner.extra(&problem, &Trial { index: i, experiment: j, input: &extra_u, output: &extra_y, error: &extra_e }, &mut next);
        }
        if let Err(error) = asked {
            stop!(error);
        }
        if let Some(at) = next.iter().position(|v| !v.is_finite()) {
            stop!(IlcError::Divergence { trial: i, step: at / r, what: "the next input", completed: i });
        }
        if let Some(limits) = limits {
            limits.project(&mut next);
        }
        std::mem::swap(&mut u, &mut next);
        completed_experiments = experiments;
    }
    Ok(result(max_abs_error, sup_norm_error, alpha_norm_error, error_norm, experiments, u, saturated, history, left_region))
}

/// Extra experiment j of trial i with input `u`: from x_d(0) plus its initial-state
/// error, with its own disturbance draws (those of the seed
/// [`crate::SplitMix64::experiment_seed`]; given disturbances are the trial's), into
/// `x`, `y` and `e` = y_d - y. A non-finite state or output is a divergence of trial i.
fn extra_experiment<P: Plant + ?Sized>(
    plant: &P,
    setup: &LearningSetup,
    (i, j): (usize, usize),
    u: &[f64],
    x: &mut [f64],
    y: &mut [f64],
    e: &mut [f64],
) -> Result<(), IlcError> {
    let (p, m) = (plant.state_dim(), plant.output_dim());
    let n = u.len() / plant.input_dim();
    let d = &setup.disturbance;
    let seed = crate::noise::SplitMix64::experiment_seed(d.seed, j as u64);
    let mut x0 = setup.x0.clone();
    let mut x0_err = vec![0.0; p];
    if let Some(err) = d.fill(Signal::InitialState, seed, i, p, &mut x0_err) {
        x0.iter_mut().zip(err).for_each(|(a, b)| *a += b);
    }
    let (mut w, mut v) = (vec![0.0; n * p], vec![0.0; (n + 1) * m]);
    let w = d.fill(Signal::State, seed, i, p, &mut w);
    let v = d.fill(Signal::Output, seed, i, m, &mut v);
    crate::rollout::rollout_unchecked(plant, &x0, u, w, v, x, y);
    for (k, ((ek, yk), rk)) in e.chunks_exact_mut(m).zip(y.chunks_exact(m)).zip(setup.reference.chunks_exact(m)).enumerate() {
        for ((ej, yj), rj) in ek.iter_mut().zip(yk).zip(rk) {
            *ej = rj - yj;
        }
        if !ek.iter().all(|v| v.is_finite()) {
            let what = if x[k * p..(k + 1) * p].iter().all(|v| v.is_finite()) {
                "the output of an extra experiment"
            } else {
                "the state of an extra experiment"
            };
            return Err(IlcError::Divergence { trial: i, step: k, what, completed: i });
        }
    }
    Ok(())
}

/// The horizon n of a time-major reference of (n+1) x m values, n >= 1.
pub(crate) fn reference_horizon(reference: &[f64], m: usize) -> Result<usize, IlcError> {
    if !reference.len().is_multiple_of(m) || reference.len() < 2 * m {
        return Err(IlcError::DimensionMismatch {
            what: "reference",
            expected: format!("(n+1) x m values with m = {m} and n >= 1"),
            got: format!("{} values", reference.len()),
        });
    }
    Ok(reference.len() / m - 1)
}

/// The problem a run's law sees, with `plant` the plant that runs the trials.
fn problem<'a>(setup: &'a LearningSetup, dims: (usize, usize, usize), n: usize, plant: Option<&'a dyn Plant>) -> Problem<'a> {
    let input_limits = plant.and_then(|p| p.input_limits());
    Problem { dims, horizon: n, reference: &setup.reference, x0: &setup.x0, u0: &setup.u0, plant, input_limits }
}

/// Checks a run's arguments against the plant; returns the horizon n.
pub(crate) fn check_run<P: Plant + ?Sized>(plant: &P, setup: &LearningSetup, options: &RunOptions) -> Result<usize, IlcError> {
    check_dims(plant)?;
    let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    let n = reference_horizon(&setup.reference, m)?;
    check_horizon(plant, n)?;
    check_finite("reference", &setup.reference)?;
    check_len("x0", setup.x0.len(), p)?;
    check_finite("x0", &setup.x0)?;
    check_len("u0", setup.u0.len(), n * r)?;
    check_finite("u0", &setup.u0)?;
    if let Some(region) = &setup.region {
        region.validate(p)?;
    }
    setup.law.check(&problem(setup, (p, r, m), n, Some(&plant)))?;
    if options.trials == 0 {
        return Err(IlcError::InvalidParameter { what: "trials", message: "must be >= 1".into() });
    }
    if !(options.alpha.is_finite() && options.alpha >= 1.0) {
        return Err(IlcError::InvalidParameter { what: "alpha", message: format!("must be finite and >= 1, got {}", options.alpha) });
    }
    let t = options.trials;
    let d = &setup.disturbance;
    d.w.validate("w", n * p, t)?;
    d.v.validate("v", (n + 1) * m, t)?;
    d.x0.validate("x0_error", p, t)?;
    // The metrics of every trial, and the history when kept.
    let per_trial = if options.keep_history { n * r + (n + 1) * (p + 2 * m) + m + 2 } else { m + 2 };
    crate::error::check_memory("trials", product(&[t, per_trial]))?;
    // A trial's buffers: its draws (n x p, (n+1) x m), y and e, the next input.
    crate::error::check_memory("horizon", product(&[n + 1, p + 3 * m + r]))?;
    Ok(n)
}
