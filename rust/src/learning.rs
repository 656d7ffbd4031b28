//! The learning run: T trials of rollout and law (3) in one call.

use std::sync::atomic::{AtomicBool, Ordering};

use crate::error::{check_finite, check_len, product, IlcError};
use crate::law::LearningGain;
use crate::noise::{Disturbance, Noise, Signal};
use crate::plant::Plant;
use crate::plants::SingleLink;
use crate::rollout::{check_dims, check_horizon};

/// What a learning run is given.
#[derive(Debug, Clone, PartialEq)]
pub struct LearningSetup {
    /// y_d, (n+1) x m, time-major.
    pub reference: Vec<f64>,
    /// x_d(0), the nominal initial state (p); trial i starts at x_d(0) plus its
    /// initial-state error.
    pub x0: Vec<f64>,
    /// u_0, n x r, time-major.
    pub u0: Vec<f64>,
    /// L(k) of law (3).
    pub gain: LearningGain,
    /// w, v and the initial-state error of every trial.
    pub disturbance: Disturbance,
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
    /// u_T, the input law (3) computes after the last trial (n x r).
    pub next_input: Vec<f64>,
    /// Every trial's signals when [`RunOptions::keep_history`] is set.
    pub history: Option<History>,
}

/// Runs T trials: trial i applies u_i from x_d(0) + initial error, with that trial's
/// disturbances; then law (3) gives u_{i+1}.
///
/// Errors: dimensions or values that do not fit the plant, and
/// [`IlcError::Divergence`] when a trial's state, output or next input is not finite.
pub fn learn<P: Plant + ?Sized>(
    plant: &P,
    setup: &LearningSetup,
    options: &RunOptions,
) -> Result<LearningResult, IlcError> {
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
/// returns the trials it completed. Runs the plant's [`Plant::learning_run`].
pub fn learn_until_stopped<P: Plant + ?Sized>(
    plant: &P,
    setup: &LearningSetup,
    options: &RunOptions,
    cancel: &AtomicBool,
) -> Result<LearningResult, Stopped> {
    plant.learning_run(setup, options, cancel)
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
    fn truncated(mut self, trials: usize, next_input: Vec<f64>, (p, r, m): (usize, usize, usize)) -> Self {
        let n = self.horizon;
        self.max_abs_error.truncate(trials * m);
        self.sup_norm_error.truncate(trials);
        self.alpha_norm_error.truncate(trials);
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

/// The general learning loop over the [`Plant`] methods. Per trial one pass over k:
/// x(k+1) from the plant (plus w), y(k) and e(k) (plus v), the metrics, and law (3)
/// for u(k-1) as soon as e(k) is known. It stops at the first non-finite error (naming
/// the state or the output) and, after the trial, at a non-finite next input.
pub(crate) fn learn_general<P: Plant + ?Sized>(
    plant: &P,
    setup: &LearningSetup,
    options: &RunOptions,
    cancel: &AtomicBool,
) -> Result<LearningResult, Stopped> {
    let n = check_run(plant, setup, options)?;
    let dims = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    by_shape!(dims, general_loop::<P>(plant, n, setup, options, cancel))
}

/// Calls `f::<.., P_, R_, M_>(args)` with the dimensions (p, r, m) as constants for the
/// few small shapes, (0, 0, 0) ("read them at run time") for the others. The small
/// shapes get their own copy of a loop: the same source, so the same operations, with
/// the inner loops unrolled and without bounds checks. Pair with [`known_dim`].
macro_rules! by_shape {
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
pub(crate) use by_shape;

/// A dimension of a [`by_shape`] copy: the constant, or `dim` where it is 0.
#[inline(always)]
pub(crate) const fn known_dim(fixed: usize, dim: usize) -> usize {
    if fixed == 0 {
        dim
    } else {
        fixed
    }
}

/// [`learn_general`]'s loop for a checked run of horizon n; `P_`, `R_`, `M_` are the
/// plant's dimensions, or 0 for "read them from the plant".
fn general_loop<P: Plant + ?Sized, const P_: usize, const R_: usize, const M_: usize>(
    plant: &P,
    n: usize,
    setup: &LearningSetup,
    options: &RunOptions,
    cancel: &AtomicBool,
) -> Result<LearningResult, Stopped> {
    let (p, r, m) = (known_dim(P_, plant.state_dim()), known_dim(R_, plant.input_dim()), known_dim(M_, plant.output_dim()));
    let t = options.trials;
    let d = &setup.disturbance;

    let mut u = setup.u0.clone();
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
    let mut history = options.keep_history.then(|| History {
        u: Vec::with_capacity(t * n * r),
        x: Vec::with_capacity(t * (n + 1) * p),
        y: Vec::with_capacity(t * (n + 1) * m),
        e: Vec::with_capacity(t * (n + 1) * m),
    });

    // u_i: u is updated in place during trial i, and a stop returns the trial's input.
    let mut u_before = vec![0.0; n * r];
    let result = |max_abs_error, sup_norm_error, alpha_norm_error, next_input, history| LearningResult {
        trials: t,
        horizon: n,
        max_abs_error,
        sup_norm_error,
        alpha_norm_error,
        next_input,
        history,
    };
    for i in 0..t {
        // Stops with the i trials completed and u_i.
        macro_rules! stop {
            ($error:expr) => {
                return Err(Stopped {
                    error: $error,
                    completed: Some(Box::new(
                        result(max_abs_error, sup_norm_error, alpha_norm_error, Vec::new(), history).truncated(i, u_before, (p, r, m)),
                    )),
                })
            };
        }
        u_before.copy_from_slice(&u);
        if cancel.load(Ordering::Relaxed) {
            stop!(IlcError::Interrupted { completed: i });
        }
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
        let (mut sup, mut alpha_sup) = (0.0_f64, 0.0_f64);
        let mut bad_input: Option<usize> = None;
        for k in 0..=n {
            if k > 0 {
                // x(k) = f(x(k-1), k-1) + B u(k-1) + w(k-1)
                plant.step(k - 1, &xk, &u_before[(k - 1) * r..k * r], &mut x_next);
                if let Some(w) = w {
                    for (a, b) in x_next.iter_mut().zip(&w[(k - 1) * p..k * p]) {
                        *a += b;
                    }
                }
                std::mem::swap(&mut xk, &mut x_next);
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
            if !unit_alpha {
                alpha_sup = alpha_sup.max(square.sqrt() * alpha_weights[k]);
            }
            if let Some(h) = history.as_mut() {
                h.x.extend_from_slice(&xk);
                h.y.extend_from_slice(&yk);
                h.e.extend_from_slice(&ek);
            }
            if k > 0 {
                // Law (3) for u(k-1), in the order of update_unchecked.
                let l = setup.gain.at(k - 1).as_slice();
                let uk = &mut u[(k - 1) * r..k * r];
                for (j, &ej) in ek.iter().enumerate() {
                    for (ii, ui) in uk.iter_mut().enumerate() {
                        *ui += l[ii + j * r] * ej;
                    }
                }
                if bad_input.is_none() && !uk.iter().all(|v| v.is_finite()) {
                    bad_input = Some(k - 1);
                }
            }
        }
        if let Some(step) = bad_input {
            stop!(IlcError::Divergence { trial: i, step, what: "the next input", completed: i });
        }
        sup_norm_error[i] = sup.sqrt();
        alpha_norm_error[i] = if unit_alpha { sup_norm_error[i] } else { alpha_sup };
    }
    Ok(result(max_abs_error, sup_norm_error, alpha_norm_error, u, history))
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

/// Checks a run's arguments against the plant; returns the horizon n.
fn check_run<P: Plant + ?Sized>(plant: &P, setup: &LearningSetup, options: &RunOptions) -> Result<usize, IlcError> {
    check_dims(plant)?;
    let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    let n = reference_horizon(&setup.reference, m)?;
    check_horizon(plant, n)?;
    check_finite("reference", &setup.reference)?;
    check_len("x0", setup.x0.len(), p)?;
    check_finite("x0", &setup.x0)?;
    check_len("u0", setup.u0.len(), n * r)?;
    check_finite("u0", &setup.u0)?;
    setup.gain.validate(r, m, n)?;
    if options.trials == 0 {
        return Err(IlcError::InvalidParameter {
            what: "trials",
            message: "must be >= 1".into(),
        });
    }
    if !(options.alpha.is_finite() && options.alpha >= 1.0) {
        return Err(IlcError::InvalidParameter {
            what: "alpha",
            message: format!("must be finite and >= 1, got {}", options.alpha),
        });
    }
    let t = options.trials;
    let d = &setup.disturbance;
    d.w.validate("w", n * p, t)?;
    d.v.validate("v", (n + 1) * m, t)?;
    d.x0.validate("x0_error", p, t)?;
    // The metrics of every trial, and the history when kept.
    let per_trial = if options.keep_history { n * r + (n + 1) * (p + 2 * m) + m + 2 } else { m + 2 };
    crate::error::check_memory("trials", product(&[t, per_trial]))?;
    Ok(n)
}

/// The learning run of the single link ([`Plant::learning_run`]): per trial one pass
/// over k that steps the plant, observes y and e, takes the metrics and applies law (3)
/// to u(k-1) as soon as e(k) is known; scalars in registers, no intermediate arrays
/// unless the history is kept. Each operation is that of the
/// general loop, in the same order, so the numbers are the same bit for bit (a test
/// checks it). A non-finite value sends the run to the general loop, which stops at the
/// first one and says where.
pub(crate) fn learn_single_link(
    link: &SingleLink,
    setup: &LearningSetup,
    options: &RunOptions,
    cancel: &AtomicBool,
) -> Result<LearningResult, Stopped> {
    // The check makes L(k) 1 x 2 (r = 1, m = 2).
    let n = check_run(link, setup, options)?;
    let d = &setup.disturbance;
    let noisy = !(matches!(d.w, Noise::Zero) && matches!(d.v, Noise::Zero) && matches!(d.x0, Noise::Zero));
    let keep = options.keep_history;
    let unit_alpha = options.alpha == 1.0;
    // The common cases compiled without their branches.
    macro_rules! run {
        ($($noisy:literal, $keep:literal, $unit:literal);*) => {
            match (noisy, keep, unit_alpha) {
                $(($noisy, $keep, $unit) => single_link_kernel::<$noisy, $keep, $unit>(link, setup, options, cancel, n),)*
            }
        };
    }
    run!(false, false, true; false, false, false; false, true, true; false, true, false;
         true, false, true; true, false, false; true, true, true; true, true, false)
}

/// The running values of one trial of the fused single-link kernel, passed by value so
/// that they stay in registers.
#[derive(Clone, Copy)]
struct LinkState {
    x: [f64; 2],
    max: [f64; 2],
    /// sup_k |e(k)|^2 (its sqrt is the sup norm) and the alpha-weighted sup.
    sup: f64,
    alpha_sup: f64,
    finite: bool,
}

/// One trial's disturbances.
struct LinkNoise {
    w: Vec<f64>,
    v: Vec<f64>,
    has_w: bool,
    has_v: bool,
}

/// One trial's rows of the history (empty unless it is kept).
#[derive(Default)]
struct TrialHistory<'a> {
    u: &'a mut [f64],
    x: &'a mut [f64],
    y: &'a mut [f64],
    e: &'a mut [f64],
}

/// What every trial of the fused kernel reads.
struct LinkRun<'a> {
    consts: (f64, f64, f64, f64, f64),
    reference: &'a [f64],
    gains: Vec<[f64; 2]>,
    alpha_weights: Vec<f64>,
    n: usize,
}

impl LinkNoise {
    /// Buffers for a horizon of n, or none without noise.
    fn new(noisy: bool, n: usize) -> Self {
        let len = |l: usize| if noisy { l } else { 0 };
        LinkNoise { w: vec![0.0; len(2 * n)], v: vec![0.0; len(2 * (n + 1))], has_w: false, has_v: false }
    }

    /// Trial i starts: x(0) = x_d(0) + its initial-state error, its w and v drawn.
    #[inline(always)]
    fn start<const NOISY: bool>(&mut self, setup: &LearningSetup, i: usize) -> LinkState {
        let mut x = [setup.x0[0], setup.x0[1]];
        (self.has_w, self.has_v) = (false, false);
        if NOISY {
            let d = &setup.disturbance;
            let mut x0_err = [0.0; 2];
            if let Some(err) = d.fill(Signal::InitialState, d.seed, i, 2, &mut x0_err) {
                x[0] += err[0];
                x[1] += err[1];
            }
            self.has_w = d.fill(Signal::State, d.seed, i, 2, &mut self.w).is_some();
            self.has_v = d.fill(Signal::Output, d.seed, i, 2, &mut self.v).is_some();
        }
        LinkState { x, max: [0.0; 2], sup: 0.0, alpha_sup: 0.0, finite: true }
    }

    /// Time k of the trial: y(k) and e(k), law (3) for u(k-1), the metrics, and the step
    /// to x(k+1) with u(k). `u` holds this trial's input at k and beyond, and receives
    /// the next trial's at k-1; `h` the history when kept.
    #[inline(always)]
    fn visit<const KEEP: bool, const UNIT_ALPHA: bool>(&self, mut s: LinkState, k: usize, run: &LinkRun, u: &mut [f64], h: &mut TrialHistory) -> LinkState {
        let (inv_n, dt, dt_over_j, damping, gravity_torque) = run.consts;
        let x = s.x;
        // y = A x + v, e = y_d - y, as Plant::output and the general loop.
        let mut y = [x[0] * inv_n, x[1] * inv_n];
        if self.has_v {
            y[0] += self.v[2 * k];
            y[1] += self.v[2 * k + 1];
        }
        let e0 = run.reference[2 * k] - y[0];
        let e1 = run.reference[2 * k + 1] - y[1];
        if k == 0 {
            // e(0) enters no input; the others do, so the inputs' check covers them.
            s.finite = e0.is_finite() & e1.is_finite();
        } else {
            // Law (3) for u(k-1), used already: in the order of update_unchecked.
            let uk = &mut u[k - 1];
            *uk += run.gains[k - 1][0] * e0;
            *uk += run.gains[k - 1][1] * e1;
            s.finite &= uk.is_finite();
        }
        // `a > m` picks what f64::max picks for the values here (no NaN reaches a
        // result: a NaN or inf in e(k+1) makes u(k) non-finite, checked after the
        // trial), in one instruction instead of four.
        let (a0, a1) = (e0.abs(), e1.abs());
        s.max[0] = if a0 > s.max[0] { a0 } else { s.max[0] };
        s.max[1] = if a1 > s.max[1] { a1 } else { s.max[1] };
        // sup_k sqrt(s_k) = sqrt(sup_k s_k) exactly (sqrt is monotone and correctly
        // rounded): one sqrt per trial, unless alpha > 1 needs one per step.
        let square = e0 * e0 + e1 * e1;
        s.sup = if square > s.sup { square } else { s.sup };
        if !UNIT_ALPHA {
            s.alpha_sup = s.alpha_sup.max(square.sqrt() * run.alpha_weights[k]);
        }
        if KEEP {
            h.x[2 * k..2 * k + 2].copy_from_slice(&x);
            h.y[2 * k..2 * k + 2].copy_from_slice(&y);
            h.e[2 * k..2 * k + 2].copy_from_slice(&[e0, e1]);
        }
        if k < run.n {
            if KEEP {
                h.u[k] = u[k];
            }
            // Plant::step of SingleLink, then w.
            let [x1, x2] = x;
            s.x = [x1 + dt * x2, x2 + dt_over_j * (-damping * x2 - gravity_torque * crate::trig::sin(x1 * inv_n)) + dt_over_j * u[k]];
            if self.has_w {
                s.x[0] += self.w[2 * k];
                s.x[1] += self.w[2 * k + 1];
            }
        }
        s
    }
}

impl LinkState {
    const IDLE: LinkState = LinkState { x: [0.0; 2], max: [0.0; 2], sup: 0.0, alpha_sup: 0.0, finite: true };

    /// Trial i's metrics into the result's arrays.
    fn finish<const UNIT_ALPHA: bool>(&self, i: usize, max_abs_error: &mut [f64], sup_norm_error: &mut [f64], alpha_norm_error: &mut [f64]) {
        max_abs_error[2 * i] = self.max[0];
        max_abs_error[2 * i + 1] = self.max[1];
        sup_norm_error[i] = self.sup.sqrt();
        alpha_norm_error[i] = if UNIT_ALPHA { sup_norm_error[i] } else { self.alpha_sup };
    }
}

/// Trials in flight at once in the fused single-link kernel (3 and 4 were slower).
const WAVE: usize = 2;

/// Trials run in pairs, the second one step behind the first: its u(k) is final once
/// the first has seen e(k+1), so the two chains through `sin` (one plant's step is a
/// dependency chain) overlap in the pipeline. Each trial's operations are those of a
/// trial run alone, in the same order, so the numbers do not change.
#[inline(always)]
fn single_link_kernel<const NOISY: bool, const KEEP: bool, const UNIT_ALPHA: bool>(
    link: &SingleLink,
    setup: &LearningSetup,
    options: &RunOptions,
    cancel: &AtomicBool,
    n: usize,
) -> Result<LearningResult, Stopped> {
    let t = options.trials;
    let run = LinkRun {
        consts: link.step_constants(),
        reference: &setup.reference[..2 * (n + 1)],
        gains: (0..n).map(|k| [setup.gain.at(k)[(0, 0)], setup.gain.at(k)[(0, 1)]]).collect(),
        alpha_weights: crate::norms::alpha_weights(options.alpha, n),
        n,
    };
    let mut max_abs_error = vec![0.0_f64; t * 2];
    let mut sup_norm_error = vec![0.0; t];
    let mut alpha_norm_error = vec![0.0; t];
    // Written by index: measured faster than appending, zeroing included.
    let keep_len = |len: usize| if KEEP { t * len } else { 0 };
    let mut h = History { u: vec![0.0; keep_len(n)], x: vec![0.0; keep_len(2 * (n + 1))], y: vec![0.0; keep_len(2 * (n + 1))], e: vec![0.0; keep_len(2 * (n + 1))] };
    let mut u = setup.u0.clone();
    let mut noise: [LinkNoise; WAVE] = std::array::from_fn(|_| LinkNoise::new(NOISY, n));

    let mut i = 0;
    while i < t {
        if cancel.load(Ordering::Relaxed) {
            let result = LearningResult { trials: t, horizon: n, max_abs_error, sup_norm_error, alpha_norm_error, next_input: Vec::new(), history: KEEP.then_some(h) };
            return Err(Stopped { error: IlcError::Interrupted { completed: i }, completed: Some(Box::new(result.truncated(i, u, (2, 1, 2)))) });
        }
        let group = WAVE.min(t - i);
        let mut state: [LinkState; WAVE] = std::array::from_fn(|w| if w < group { noise[w].start::<NOISY>(setup, i + w) } else { LinkState::IDLE });
        let mut rows: [TrialHistory; WAVE] = Default::default();
        if KEEP {
            let (lu, lx) = (n, 2 * (n + 1));
            let trials = h.u[i * lu..].chunks_mut(lu).zip(h.x[i * lx..].chunks_mut(lx)).zip(h.y[i * lx..].chunks_mut(lx).zip(h.e[i * lx..].chunks_mut(lx)));
            for (row, ((u, x), (y, e))) in rows.iter_mut().zip(trials) {
                *row = TrialHistory { u, x, y, e };
            }
        }
        if group == WAVE {
            // Trial i + w is w steps behind trial i.
            for j in 0..=n + WAVE - 1 {
                for w in 0..WAVE {
                    let k = j.wrapping_sub(w);
                    if k <= n {
                        state[w] = noise[w].visit::<KEEP, UNIT_ALPHA>(state[w], k, &run, &mut u, &mut rows[w]);
                    }
                }
            }
        } else {
            for w in 0..group {
                for k in 0..=n {
                    state[w] = noise[w].visit::<KEEP, UNIT_ALPHA>(state[w], k, &run, &mut u, &mut rows[w]);
                }
            }
        }
        for (w, trial) in state.iter().take(group).enumerate() {
            if !trial.finite {
                // The general loop stops at the first non-finite value and says where
                // (the numbers are the same up to there).
                return learn_general(link, setup, options, cancel);
            }
            trial.finish::<UNIT_ALPHA>(i + w, &mut max_abs_error, &mut sup_norm_error, &mut alpha_norm_error);
        }
        i += group;
    }
    let history = KEEP.then_some(h);
    Ok(LearningResult { trials: t, horizon: n, max_abs_error, sup_norm_error, alpha_norm_error, next_input: u, history })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plants::SingleLinkParams;
    use nalgebra::DMatrix;

    fn setup(gain: LearningGain, disturbance: Disturbance) -> (SingleLink, LearningSetup) {
        let link = SingleLink::new(SingleLinkParams::REPRODUCTION).unwrap();
        let (reference, x0) = crate::single_link_reference(&link, 60, std::f64::consts::FRAC_PI_2).unwrap();
        let u0 = (0..60).map(|k| 0.01 * k as f64).collect();
        (link, LearningSetup { reference, x0: x0.to_vec(), u0, gain, disturbance })
    }

    /// The fused single-link kernel gives the general loop's numbers bit for bit, for
    /// trial counts that fill a wave or not, any disturbance source, time-varying gains
    /// and with or without the history.
    #[test]
    fn fused_single_link_equals_the_general_loop() {
        let constant = LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0]));
        let varying = LearningGain::TimeVarying((0..60).map(|k| DMatrix::from_row_slice(1, 2, &[1.5 + 0.01 * k as f64, 2.0])).collect());
        let given = |trials: usize| Disturbance {
            w: Noise::Given { values: (0..trials * 120).map(|i| 1e-4 * ((i as f64) * 0.37).sin()).collect(), per_trial: true },
            v: Noise::Given { values: (0..122).map(|i| 1e-5 * ((i as f64) * 0.11).cos()).collect(), per_trial: false },
            x0: Noise::Given { values: vec![1e-3, -2e-3], per_trial: false },
            seed: 0,
            first_trial: 0,
        };
        let cancel = AtomicBool::new(false);
        for gain in [constant, varying] {
            for source in 0..3 {
                for trials in [1, 3, 4, 5, 7] {
                    let disturbance = [Disturbance::default(), Disturbance::uniform(1e-3, 1e-4, 1e-3, 7), given(trials)][source].clone();
                    for (keep_history, alpha) in [(false, 1.0), (true, 1.0), (false, 1.3), (true, 1.3)] {
                        let (link, s) = setup(gain.clone(), disturbance.clone());
                        let options = RunOptions { trials, keep_history, alpha };
                        let fused = learn_single_link(&link, &s, &options, &cancel).unwrap();
                        let general = learn_general(&link, &s, &options, &cancel).unwrap();
                        assert_eq!(fused, general, "trials {trials}, history {keep_history}, {:?}", disturbance.w);
                    }
                }
            }
        }
    }

    /// A gain that violates condition (4) badly diverges; the fused kernel reports the
    /// same trial and step as the general loop.
    #[test]
    fn fused_single_link_reports_divergence_like_the_general_loop() {
        let (link, s) = setup(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[400.0, 400.0])), Disturbance::default());
        let cancel = AtomicBool::new(false);
        let options = RunOptions { trials: 200, keep_history: false, alpha: 1.0 };
        let fused = learn_single_link(&link, &s, &options, &cancel);
        let general = learn_general(&link, &s, &options, &cancel);
        assert!(matches!(fused, Err(Stopped { error: IlcError::Divergence { .. }, .. })), "{fused:?}");
        assert_eq!(fused, general);
    }
}
