//! The learning run: T trials of rollout and law (3) in one call.

use std::sync::atomic::{AtomicBool, Ordering};

use crate::error::{check_finite, check_len, IlcError};
use crate::law::{update_unchecked, LearningGain};
use crate::noise::{Disturbance, Signal};
use crate::norms::euclidean;
use crate::plant::Plant;
use crate::rollout::{check_dims, check_horizon, rollout_unchecked};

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
    check_dims(plant)?;
    let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    if setup.reference.len() % m != 0 || setup.reference.len() < 2 * m {
        return Err(IlcError::DimensionMismatch {
            what: "reference",
            expected: format!("(n+1) x m values with m = {m} and n >= 1"),
            got: format!("{} values", setup.reference.len()),
        });
    }
    let n = setup.reference.len() / m - 1;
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

    let mut u = setup.u0.clone();
    let mut x = vec![0.0; (n + 1) * p];
    let mut y = vec![0.0; (n + 1) * m];
    let mut e = vec![0.0; (n + 1) * m];
    let mut w_buf = vec![0.0; n * p];
    let mut v_buf = vec![0.0; (n + 1) * m];
    let mut x0 = vec![0.0; p];
    let mut x0_err = vec![0.0; p];

    let alpha_weights = crate::norms::alpha_weights(options.alpha, n);
    let mut max_abs_error = vec![0.0_f64; t * m];
    let mut sup_norm_error = vec![0.0; t];
    let mut alpha_norm_error = vec![0.0; t];
    let mut history = options.keep_history.then(|| History {
        u: Vec::with_capacity(t * n * r),
        x: Vec::with_capacity(t * (n + 1) * p),
        y: Vec::with_capacity(t * (n + 1) * m),
        e: Vec::with_capacity(t * (n + 1) * m),
    });

    for i in 0..t {
        if cancel.load(Ordering::Relaxed) {
            return Err(IlcError::Interrupted { completed: i });
        }
        x0.copy_from_slice(&setup.x0);
        if let Some(err) = d.x0.fill(d.seed, i, Signal::InitialState, p, &mut x0_err) {
            for (a, b) in x0.iter_mut().zip(err) {
                *a += b;
            }
        }
        let w = d.w.fill(d.seed, i, Signal::State, p, &mut w_buf);
        let v = d.v.fill(d.seed, i, Signal::Output, m, &mut v_buf);
        rollout_unchecked(plant, &x0, &u, w, v, &mut x, &mut y);

        let maxes = &mut max_abs_error[i * m..(i + 1) * m];
        let (mut sup, mut alpha_sup) = (0.0_f64, 0.0_f64);
        for k in 0..=n {
            let ek = &mut e[k * m..(k + 1) * m];
            for j in 0..m {
                ek[j] = setup.reference[k * m + j] - y[k * m + j];
                if !ek[j].is_finite() {
                    let what = if x[k * p..(k + 1) * p].iter().all(|v| v.is_finite()) {
                        "the output"
                    } else {
                        "the state"
                    };
                    return Err(IlcError::Divergence { trial: i, step: k, what, completed: i });
                }
                maxes[j] = maxes[j].max(ek[j].abs());
            }
            let norm = euclidean(ek);
            sup = sup.max(norm);
            alpha_sup = alpha_sup.max(norm * alpha_weights[k]);
        }
        sup_norm_error[i] = sup;
        alpha_norm_error[i] = alpha_sup;
        if let Some(h) = history.as_mut() {
            h.u.extend_from_slice(&u);
            h.x.extend_from_slice(&x);
            h.y.extend_from_slice(&y);
            h.e.extend_from_slice(&e);
        }
        update_unchecked(&setup.gain, &mut u, &e);
        if let Some(k) = u.iter().position(|v| !v.is_finite()) {
            return Err(IlcError::Divergence { trial: i, step: k / r, what: "the next input", completed: i });
        }
    }
    Ok(LearningResult {
        trials: t,
        horizon: n,
        max_abs_error,
        sup_norm_error,
        alpha_norm_error,
        next_input: u,
        history,
    })
}
