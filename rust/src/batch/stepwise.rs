//! Batches of plants evaluated outside the core, one call per time step for the whole
//! batch (a vectorised Python function, another simulator, a GPU): the trials, the
//! disturbances, the law and the metrics are the core's, with the operations of a
//! single run in the same order, so realization b gives its single run's numbers when
//! the plant computes each realization's step as its single-plant form does.

use std::sync::atomic::{AtomicBool, Ordering};

use super::{BatchOptions, BatchResult, BatchSetup};
use crate::error::IlcError;
use crate::lane_group::GroupMetrics;
use crate::laws::{LawState, Next, Problem, Trial};
use crate::noise::Signal;

/// B plants stepped together. Arrays are realization-major: `x[b * p + i]` is state i
/// of realization b.
pub trait BatchPlant {
    /// (p, r, m): states, inputs, outputs.
    fn dims(&self) -> (usize, usize, usize);
    /// `x_next = f(x, k) + B(x, k) u` for all realizations (x, x_next: B x p; u: B x r).
    fn step(&mut self, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) -> Result<(), IlcError>;
    /// `y = A(k) x` for all realizations (y: B x m).
    fn output(&mut self, k: usize, x: &[f64], y: &mut [f64]) -> Result<(), IlcError>;
}

/// The batch of [`super::learn_batch`] with a [`BatchPlant`], on the calling thread: the
/// plant's calls are the parallel part. A law with a per-step form (law 3) is applied
/// during the steps; any other after each trial, realization by realization. `cancel`
/// stops it between steps.
pub fn learn_batch_stepwise(
    plant: &mut dyn BatchPlant,
    setup: &BatchSetup,
    options: &BatchOptions,
    cancel: &AtomicBool,
) -> Result<BatchResult, IlcError> {
    let dims = plant.dims();
    let (p, r, m) = dims;
    if p == 0 || r == 0 || m == 0 {
        return Err(IlcError::DimensionMismatch {
            what: "plant",
            expected: "state, input and output dimensions >= 1".into(),
            got: format!("p = {p}, r = {r}, m = {m}"),
        });
    }
    let n = setup.validate_common(options, dims, None)?;
    let causal = setup.law.causal_form();
    // Every realization's state, input and draws of a trial (and y and e, for a law
    // applied after the trial), besides what validate_common counted.
    // (Saturating: a plant of the user's may declare any dimensions; a sum that
    // saturates is refused as too large.)
    let width = p.saturating_add(m.saturating_mul(4)).saturating_add(r);
    let per_b = (n + 2).saturating_mul(width).saturating_add(p.saturating_add(m));
    crate::error::check_memory("realizations", setup.realizations.checked_mul(per_b))?;
    // The plant is stepped elsewhere: a model-based law needs a model of its own.
    let problem = Problem { dims, horizon: n, reference: &setup.reference, x0: &setup.x0, u0: &setup.u0[..n * r], plant: None, input_limits: None };
    // Each realization's run of a law without a per-step form, and its trial's y and e
    // (B x (n+1) x m).
    let mut laws: Vec<Box<dyn LawState + '_>> = match causal {
        Some(_) => Vec::new(),
        None => (0..setup.realizations).map(|_| setup.law.start(&problem)).collect::<Result<_, _>>()?,
    };
    let trial_len = if causal.is_some() { 0 } else { setup.realizations * (n + 1) * m };
    let (mut ys, mut es) = (vec![0.0; trial_len], vec![0.0; trial_len]);
    let mut next_b = vec![0.0; n * r];
    let (big_b, t) = (setup.realizations, options.trials);
    let d = &setup.disturbance;
    let seeds: Vec<u64> = (0..big_b).map(|b| setup.realization_disturbance(b).seed).collect();
    // u(k) of realization b at u[(b * n + k) * r..]
    let mut u: Vec<f64> = (0..big_b).flat_map(|b| setup.u0_of(b, n * r).iter().copied()).collect();
    let (mut x, mut next, mut y) = (vec![0.0; big_b * p], vec![0.0; big_b * p], vec![0.0; big_b * m]);
    let mut uk = vec![0.0; big_b * r];
    let (has_w, has_v) = (!d.w.is_zero(), !d.v.is_zero());
    // Each realization's draws of a trial: B x n x p and B x (n+1) x m.
    let mut w = vec![0.0; if has_w { big_b * n * p } else { 0 }];
    let mut v = vec![0.0; if has_v { big_b * (n + 1) * m } else { 0 }];
    let mut x0_err = vec![0.0; p];
    let mut metrics = GroupMetrics::new(big_b, t, m, options.per_realization);
    let mut max_abs = vec![0.0; m * big_b];
    for i in 0..t {
        for (b, xb) in x.chunks_exact_mut(p).enumerate() {
            xb.copy_from_slice(&setup.x0);
            if let Some(err) = d.fill(Signal::InitialState, seeds[b], i, p, &mut x0_err) {
                for (a, e) in xb.iter_mut().zip(err) {
                    *a += e;
                }
            }
        }
        if has_w {
            for (b, wb) in w.chunks_exact_mut(n * p).enumerate() {
                d.fill(Signal::State, seeds[b], i, p, wb);
            }
        }
        if has_v {
            for (b, vb) in v.chunks_exact_mut((n + 1) * m).enumerate() {
                d.fill(Signal::Output, seeds[b], i, m, vb);
            }
        }
        max_abs.fill(0.0);
        for k in 0..=n {
            if cancel.load(Ordering::Relaxed) {
                return Err(IlcError::Interrupted { completed: i });
            }
            if k > 0 {
                // x(k) = f(x(k-1), k-1) + B u(k-1) + w(k-1)
                for b in 0..big_b {
                    uk[b * r..(b + 1) * r].copy_from_slice(&u[(b * n + k - 1) * r..(b * n + k) * r]);
                }
                plant.step(k - 1, &x, &uk, &mut next)?;
                if has_w {
                    for b in 0..big_b {
                        for (a, e) in next[b * p..(b + 1) * p].iter_mut().zip(&w[(b * n + k - 1) * p..(b * n + k) * p]) {
                            *a += e;
                        }
                    }
                }
                std::mem::swap(&mut x, &mut next);
            }
            plant.output(k, &x, &mut y)?;
            for b in 0..big_b {
                let yb = &mut y[b * m..(b + 1) * m];
                if has_v {
                    for (a, e) in yb.iter_mut().zip(&v[(b * (n + 1) + k) * m..(b * (n + 1) + k + 1) * m]) {
                        *a += e;
                    }
                }
                if causal.is_none() {
                    ys[(b * (n + 1) + k) * m..(b * (n + 1) + k + 1) * m].copy_from_slice(yb);
                }
                // e(k) = y_d(k) - y(k), into y
                for (j, yj) in yb.iter_mut().enumerate() {
                    let e = setup.reference[k * m + j] - *yj;
                    *yj = e;
                    if !e.is_finite() {
                        let what = if x[b * p..(b + 1) * p].iter().all(|v| v.is_finite()) { "the output" } else { "the state" };
                        return Err(divergence(setup, b, i, k, what));
                    }
                    max_abs[j * big_b + b] = f64::max(max_abs[j * big_b + b], e.abs());
                }
                let Some(form) = causal else {
                    es[(b * (n + 1) + k) * m..(b * (n + 1) + k + 1) * m].copy_from_slice(yb);
                    continue;
                };
                if k > 0 {
                    // Law (3) for u(k-1), in the order of update_unchecked.
                    let l = form.gain.at(k - 1).as_slice();
                    let ub = &mut u[(b * n + k - 1) * r..(b * n + k) * r];
                    for (j, &ej) in yb.iter().enumerate() {
                        for (ii, ui) in ub.iter_mut().enumerate() {
                            *ui += l[ii + j * r] * ej;
                        }
                    }
                    if !ub.iter().all(|v| v.is_finite()) {
                        return Err(divergence(setup, b, i, k - 1, "the next input"));
                    }
                }
            }
        }
        // A law without a per-step form: each realization's next input from its trial.
        for (b, law) in laws.iter_mut().enumerate() {
            let ub = &mut u[b * n * r..(b + 1) * n * r];
            next_b.copy_from_slice(ub);
            let (ye, trial_values) = (b * (n + 1) * m, (n + 1) * m);
            let trial = Trial { index: i, experiment: 0, input: ub, output: &ys[ye..ye + trial_values], error: &es[ye..ye + trial_values] };
            if law.next_input(&problem, &trial, &mut next_b)? == Next::Experiment {
                return Err(IlcError::InvalidParameter {
                    what: "law",
                    message: format!(
                        "the {} law asks for extra experiments, which a batch of a plant stepped elsewhere does not run",
                        setup.law.kind()
                    ),
                });
            }
            if let Some(at) = next_b.iter().position(|v| !v.is_finite()) {
                return Err(divergence(setup, b, i, at / r, "the next input"));
            }
            ub.copy_from_slice(&next_b);
        }
        for j in 0..m {
            metrics.record(i, j, &max_abs[j * big_b..(j + 1) * big_b]);
        }
    }
    let (batch_max_abs_error, max_abs_error) = metrics.into_parts();
    Ok(BatchResult { realizations: big_b, trials: t, batch_max_abs_error, max_abs_error, next_input: u, vectorized: false, saturated: vec![0; t] })
}

fn divergence(setup: &BatchSetup, b: usize, trial: usize, step: usize, what: &'static str) -> IlcError {
    IlcError::RealizationDivergence { realization: setup.first_realization + b as u64, trial, step, what, completed: trial }
}
