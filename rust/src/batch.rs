//! Batch learning: B independent realizations (plants that may differ, each with its own
//! disturbance draw) in one call, in parallel over all cores.
//!
//! Realization b uses the disturbance streams of seed
//! [`SplitMix64::realization_seed`]`(seed, first_realization + b)`, so a batch can be
//! split into chunks (threads, processes, machines) without changing any number, and
//! realization 0 of a batch is the single run with the same seed.
//!
//! When every plant is a [`SingleLink`] and L(k) is 1 x 2, a lane kernel runs
//! [`LANES`] realizations side by side (structure of arrays, realizations innermost) so
//! that the compiler vectorises across them; it is compiled twice, for the baseline
//! x86-64 target and for AVX2, and the faster one is chosen at run time. Its `sin` is
//! [`crate::trig`]'s, as in single runs, so realization b is the single run of its
//! plant and draws, bit for bit.

use std::sync::atomic::{AtomicBool, Ordering};

use std::sync::Arc;

use crate::engine::{by_shape, known_dim, learn_cancellable, LearningSetup, RunOptions};
use crate::error::{check_finite, check_len, product, IlcError};
use crate::laws::{Law, LearningGain, Problem};
use crate::noise::{Disturbance, Noise, Signal, SplitMix64};
use crate::plant::{Builtin, Plant};
use crate::plants::SingleLink;
use crate::trig::{in_kernel_range, sin_lanes, SIN_LIMIT, SIN_TINY};

mod stepwise;
pub use stepwise::{learn_batch_stepwise, BatchPlant};

/// Realizations per lane group of the vectorised kernel.
pub const LANES: usize = 16;

/// What a batch is given besides its plants (one plant for all realizations, or one per
/// realization). The reference, x_d(0), u_0 and the law are shared; each realization
/// runs the law from its own start.
#[derive(Debug, Clone)]
pub struct BatchSetup {
    pub realizations: usize,
    /// The index of this batch's first realization in a larger batch (0 for a whole one).
    pub first_realization: u64,
    pub reference: Vec<f64>,
    pub x0: Vec<f64>,
    /// u_0: n x r for all realizations, or B x n x r, one per realization (as a run
    /// resumed from a checkpoint needs).
    pub u0: Vec<f64>,
    pub law: Arc<dyn Law>,
    /// Zero or uniform-ball noise (given arrays are for single runs).
    pub disturbance: Disturbance,
}

/// How a batch is run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatchOptions {
    pub trials: usize,
    /// Keep max |e| per output for every realization and trial (B x T x m); otherwise
    /// only the largest over the batch per trial (T x m), whatever B is.
    pub per_realization: bool,
}

/// What a batch returns.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchResult {
    pub realizations: usize,
    pub trials: usize,
    /// T x m: for each trial, the largest max_k |e(k)| per output over the batch.
    pub batch_max_abs_error: Vec<f64>,
    /// B x T x m when `per_realization`.
    pub max_abs_error: Option<Vec<f64>>,
    /// B x n x r: each realization's u_T.
    pub next_input: Vec<f64>,
    /// Whether the vectorised single-link kernel ran.
    pub vectorized: bool,
    /// T: for each trial, the samples of the inputs at an input limit summed over the
    /// batch ([`crate::LearningResult::saturated`]); zeros for plants without limits.
    pub saturated: Vec<usize>,
}

/// Realization b's plant: the only one, or the b-th.
fn plant_of<P>(plants: &[P], b: usize) -> &P {
    if plants.len() == 1 {
        &plants[0]
    } else {
        &plants[b]
    }
}

impl BatchSetup {
    fn validate<P: Plant>(&self, plants: &[P], options: &BatchOptions) -> Result<(usize, usize, usize, usize), IlcError> {
        if self.realizations == 0 {
            return Err(IlcError::InvalidParameter { what: "realizations", message: "must be >= 1".into() });
        }
        if plants.is_empty() || plants.len() != 1 && plants.len() != self.realizations {
            return Err(IlcError::DimensionMismatch {
                what: "plants",
                expected: format!("1 or {} (one per realization)", self.realizations),
                got: format!("{}", plants.len()),
            });
        }
        let first = &plants[0];
        crate::rollout::check_dims(first)?;
        let dims = (first.state_dim(), first.input_dim(), first.output_dim());
        for (b, plant) in plants.iter().enumerate() {
            let d = (plant.state_dim(), plant.input_dim(), plant.output_dim());
            if d != dims {
                return Err(IlcError::DimensionMismatch {
                    what: "plants",
                    expected: format!("(p, r, m) = {dims:?} for every plant"),
                    got: format!("{d:?} for plant {b}"),
                });
            }
        }
        let n = self.validate_common(options, dims, Some(first))?;
        for plant in plants {
            crate::rollout::check_horizon(plant, n)?;
        }
        Ok((dims.0, dims.1, dims.2, n))
    }

    /// The checks of everything but the plants, for a plant of dimensions `dims`;
    /// returns the horizon n.
    fn validate_common(&self, options: &BatchOptions, dims: (usize, usize, usize), plant: Option<&dyn Plant>) -> Result<usize, IlcError> {
        if self.realizations == 0 {
            return Err(IlcError::InvalidParameter { what: "realizations", message: "must be >= 1".into() });
        }
        if options.trials == 0 {
            return Err(IlcError::InvalidParameter { what: "trials", message: "must be >= 1".into() });
        }
        for (what, noise) in [("w", &self.disturbance.w), ("v", &self.disturbance.v), ("x0_error", &self.disturbance.x0)] {
            if let Noise::Given { .. } = noise {
                return Err(IlcError::InvalidParameter {
                    what,
                    message: "a batch draws its disturbances (bounds); given arrays are for single runs".into(),
                });
            }
            noise.validate(what, 0, 0)?;
        }
        let (p, r, m) = dims;
        let n = crate::engine::reference_horizon(&self.reference, m)?;
        check_finite("reference", &self.reference)?;
        check_len("x0", self.x0.len(), p)?;
        check_finite("x0", &self.x0)?;
        if self.u0.len() != n * r && self.u0.len() != self.realizations * n * r {
            return Err(IlcError::DimensionMismatch {
                what: "u0",
                expected: format!("n x r = {} values, or B x n x r = {} (one input per realization)", n * r, self.realizations * n * r),
                got: format!("{} values", self.u0.len()),
            });
        }
        check_finite("u0", &self.u0)?;
        self.law.check(&Problem {
            dims,
            horizon: n,
            reference: &self.reference,
            x0: &self.x0,
            u0: &self.u0[..(n * r).min(self.u0.len())],
            plant,
            input_limits: plant.and_then(|p| p.input_limits()),
        })?;
        // Every realization's u_T (and metrics, when kept); the metrics of the groups in
        // flight.
        let per = if options.per_realization { options.trials.checked_mul(m) } else { Some(0) };
        let values = product(&[self.realizations, n, r])
            .zip(per.and_then(|v| v.checked_mul(self.realizations)))
            .zip(product(&[options.trials, m, GROUPS_PER_WAVE + 1]))
            .and_then(|((a, b), c)| a.checked_add(b)?.checked_add(c));
        crate::error::check_memory(if options.per_realization { "trials" } else { "realizations" }, values)?;
        Ok(n)
    }

    /// Realization b's u_0 (n x r values).
    fn u0_of(&self, b: usize, len: usize) -> &[f64] {
        if self.u0.len() == len {
            &self.u0
        } else {
            &self.u0[b * len..(b + 1) * len]
        }
    }

    fn realization_disturbance(&self, b: usize) -> Disturbance {
        let mut d = self.disturbance.clone();
        d.seed = SplitMix64::realization_seed(self.disturbance.seed, self.first_realization + b as u64);
        d
    }
}

/// Runs the batch of `plants` (one for all realizations, or one per realization: any
/// [`Plant`], including one of your own) on the rayon thread pool, each realization a
/// learning run of its own. Law (3) on single links or on expression plants with the same
/// expressions runs in lane kernels, [`LANES`] realizations at once, with the numbers of
/// the single runs. `cancel` stops it (with [`IlcError::Interrupted`]) within one trial
/// of one lane group.
pub fn learn_batch<P: Plant + Sync>(plants: &[P], setup: &BatchSetup, options: &BatchOptions, cancel: &AtomicBool) -> Result<BatchResult, IlcError> {
    use rayon::prelude::*;
    let (p, r, m, n) = setup.validate(plants, options)?;
    // The working buffers of the groups running at once (a lane group's draws, states
    // and inputs: LANES x (n+1) x (p + 2m + r) at most).
    crate::error::check_memory("horizon", product(&[rayon::current_num_threads(), LANES, n + 1, p + 2 * m + r]))?;
    let (big_b, t) = (setup.realizations, options.trials);
    // Law (3) of relative degree 1 is what the lane kernels run.
    let gain = setup.law.causal_form().filter(|form| form.relative_degree == 1).map(|form| form.gain);
    let vectorized = gain.is_some_and(|g| single_link_kernel_applies(plants, g));
    let expression_lanes = !vectorized && gain.is_some() && expression_kernel_applies(plants);
    let group = if vectorized || expression_lanes { LANES } else { 1 };
    let groups = big_b.div_ceil(group);
    let per_realization = options.per_realization;
    let mut batch_max = vec![0.0_f64; t * m];
    let mut per = per_realization.then(|| Vec::with_capacity(big_b * t * m));
    let mut next_input = Vec::with_capacity(big_b * n * r);
    let mut saturated = vec![0_usize; t];
    // Groups run a wave at a time and their metrics are folded in before the next wave,
    // so that without per-realization metrics the memory does not grow with B x T.
    for wave in (0..groups).step_by(GROUPS_PER_WAVE) {
        let outputs: Vec<Result<GroupOutput, IlcError>> = (wave..groups.min(wave + GROUPS_PER_WAVE))
            .into_par_iter()
            .map(|g| {
                let start = g * group;
                let count = group.min(big_b - start);
                match gain {
                    Some(gain) if vectorized => {
                        return single_link_group(&Lanes { plants, setup, gain, start, count }, t, n, per_realization, cancel)
                    }
                    Some(gain) if expression_lanes => {
                        let group = Lanes { plants, setup, gain, start, count };
                        return by_shape!((p, r, m), expression_group::<P>(&group, t, n, per_realization, true, cancel));
                    }
                    _ => {}
                }
                {
                    let plant = plant_of(plants, start);
                    let run = LearningSetup {
                        reference: setup.reference.clone(),
                        x0: setup.x0.clone(),
                        u0: setup.u0_of(start, n * r).to_vec(),
                        law: setup.law.clone(),
                        disturbance: setup.realization_disturbance(start),
                        region: None,
                    };
                    let res = learn_cancellable(plant, &run, &RunOptions { trials: t, keep_history: false, alpha: 1.0 }, cancel)
                        .map_err(|e| tag_realization(e, setup.first_realization + start as u64))?;
                    let per = if per_realization { res.max_abs_error.clone() } else { Vec::new() };
                    Ok(GroupOutput { max: res.max_abs_error, per, inputs: res.next_input, saturated: res.saturated })
                }
            })
            .collect();
        for out in outputs {
            let out = out?;
            for (a, b) in batch_max.iter_mut().zip(&out.max) {
                *a = a.max(*b);
            }
            if let Some(p) = per.as_mut() {
                p.extend_from_slice(&out.per);
            }
            next_input.extend_from_slice(&out.inputs);
            for (a, b) in saturated.iter_mut().zip(&out.saturated) {
                *a += b;
            }
        }
    }
    Ok(BatchResult { realizations: big_b, trials: t, batch_max_abs_error: batch_max, max_abs_error: per, next_input, vectorized, saturated })
}

/// Groups in flight between two folds of their metrics (enough to keep every core busy).
const GROUPS_PER_WAVE: usize = 256;

/// What a group of realizations returns: for each trial the largest max |e| per output
/// over the group (T x m), each realization's (count x T x m, when asked), and u_T of
/// each (count x n x r).
struct GroupOutput {
    max: Vec<f64>,
    per: Vec<f64>,
    inputs: Vec<f64>,
    /// T: samples at an input limit per trial (empty for the lane kernels: their plants
    /// have none).
    saturated: Vec<usize>,
}

/// The metrics of a lane group as its trials complete.
struct GroupMetrics {
    count: usize,
    trials: usize,
    outputs: usize,
    max: Vec<f64>,
    per: Option<Vec<f64>>,
}

impl GroupMetrics {
    fn new(count: usize, trials: usize, outputs: usize, per_realization: bool) -> Self {
        let per = per_realization.then(|| vec![0.0; count * trials * outputs]);
        GroupMetrics { count, trials, outputs, max: vec![0.0; trials * outputs], per }
    }

    /// Trial i's max |e| of output j in each lane (the padding lanes after `count` are
    /// dropped).
    fn record(&mut self, i: usize, j: usize, lanes: &[f64]) {
        let lanes = &lanes[..self.count];
        self.max[i * self.outputs + j] = lanes.iter().fold(0.0, |a, &b| a.max(b));
        if let Some(per) = self.per.as_mut() {
            for (l, &value) in lanes.iter().enumerate() {
                per[(l * self.trials + i) * self.outputs + j] = value;
            }
        }
    }

    /// The group's output, with each realization's u_T read lane by lane from `u`.
    fn finish(self, u: &[[f64; LANES]]) -> GroupOutput {
        let inputs = (0..self.count).flat_map(|l| u.iter().map(move |row| row[l])).collect();
        GroupOutput { max: self.max, per: self.per.unwrap_or_default(), inputs, saturated: Vec::new() }
    }
}

fn tag_realization(err: IlcError, b: u64) -> IlcError {
    match err {
        IlcError::Divergence { trial, step, what, completed } => IlcError::RealizationDivergence { realization: b, trial, step, what, completed },
        other => other,
    }
}

/// Whether law (3) with `gain` on `plants` runs in the single-link lane kernel.
fn single_link_kernel_applies<P: Plant>(plants: &[P], gain: &LearningGain) -> bool {
    let gain_ok = match gain {
        LearningGain::Constant(l) => l.shape() == (1, 2),
        LearningGain::TimeVarying(ls) => ls.iter().all(|l| l.shape() == (1, 2)),
    };
    gain_ok && plants.iter().all(|p| matches!(p.builtin(), Some(Builtin::SingleLink(_))))
}

/// Whether every plant is an expression plant with the same expressions (parameter
/// values may differ): then [`expression_group`] evaluates each operation for
/// [`LANES`] realizations at once.
fn expression_kernel_applies<P: Plant>(plants: &[P]) -> bool {
    let Some(Builtin::Expression(first)) = plants[0].builtin() else { return false };
    let a = first.spec();
    plants.iter().all(|p| match p.builtin() {
        Some(Builtin::Expression(e)) => {
            let b = e.spec();
            (&a.states, &a.inputs, &a.f, &a.b, &a.a) == (&b.states, &b.inputs, &b.f, &b.b, &b.a)
                && a.dt == b.dt
                && a.parameters.iter().map(|p| &p.0).eq(b.parameters.iter().map(|p| &p.0))
        }
        _ => false,
    })
}

/// The first (lane, k) among lanes `0..count` with a non-finite `rows[k]`: one pass
/// that vectorises, the search only after it failed.
fn first_non_finite(rows: &[[f64; LANES]], count: usize) -> Option<(usize, usize)> {
    let mut finite = true;
    for row in rows {
        for v in row {
            finite &= v.is_finite();
        }
    }
    if finite {
        return None;
    }
    (0..count).find_map(|l| rows.iter().position(|row| !row[l].is_finite()).map(|k| (l, k)))
}

/// Step `k` as the first non-finite one of every lane that has a non-finite value in
/// `rows` and none before.
fn mark_non_finite(bad: &mut [Option<usize>; LANES], rows: &[[f64; LANES]], k: usize) {
    for row in rows {
        for (b, v) in bad.iter_mut().zip(row) {
            if !v.is_finite() && b.is_none() {
                *b = Some(k);
            }
        }
    }
}

/// A lane group of a batch under law (3) with `gain`: realizations `start` to
/// `start + count - 1`, padded to [`LANES`] with copies of the first.
struct Lanes<'a, P> {
    plants: &'a [P],
    setup: &'a BatchSetup,
    gain: &'a LearningGain,
    start: usize,
    count: usize,
}

/// [`LANES`] realizations of an expression plant side by side: the same operations, in
/// the same order, as the engine's per-step form of law (3) on one realization (the
/// programs' lanes give the scalar bits), so the numbers are those of single runs. With
/// `fused`, a trial runs as one AVX2 function where there is one
/// ([`crate::expr::ExpressionPlant::trial_kernel`]), else step by step.
fn expression_group<P: Plant, const P_: usize, const R_: usize, const M_: usize>(
    group: &Lanes<'_, P>,
    t: usize,
    n: usize,
    per_realization: bool,
    fused: bool,
    cancel: &AtomicBool,
) -> Result<GroupOutput, IlcError> {
    let Lanes { plants, setup, gain, start, count } = *group;
    let expression_of = |b: usize| -> &crate::expr::ExpressionPlant {
        match plant_of(plants, b).builtin() {
            Some(Builtin::Expression(e)) => e,
            _ => unreachable!("checked by expression_kernel_applies"),
        }
    };
    let lane_b = |l: usize| start + if l < count { l } else { 0 };
    let first = expression_of(start);
    // P_, R_, M_: the dimensions of a `by_shape` copy.
    let (p, r, m) = (known_dim(P_, first.state_dim()), known_dim(R_, first.input_dim()), known_dim(M_, first.output_dim()));
    let values: Vec<[f64; LANES]> =
        (0..first.spec().parameters.len()).map(|i| std::array::from_fn(|l| expression_of(lane_b(l)).spec().parameters[i].1)).collect();
    let lanes = first.lanes(&values)?;
    let d = &setup.disturbance;
    let seeds: Vec<u64> = (0..LANES).map(|l| setup.realization_disturbance(lane_b(l)).seed).collect();
    // u(k), time-major, r rows of lanes per step
    let mut u: Vec<[f64; LANES]> = (0..n * r).map(|i| std::array::from_fn(|l| setup.u0_of(lane_b(l), n * r)[i])).collect();
    let (mut x, mut next, mut y) = (vec![[0.0; LANES]; p], vec![[0.0; LANES]; p], vec![[0.0; LANES]; m]);
    let (mut w, mut v, mut e0) = (vec![0.0; n * p], vec![0.0; (n + 1) * m], vec![0.0; p]);
    let mut wl = vec![[0.0; LANES]; n * p];
    let mut vl = vec![[0.0; LANES]; (n + 1) * m];
    let (mut has_w, mut has_v) = (false, false);
    let mut metrics = GroupMetrics::new(count, t, m, per_realization);
    #[cfg(all(target_arch = "x86_64", unix))]
    let mut fused = fused.then(|| FusedTrial::new(gain, first.dt(), n, p, r, m));
    #[cfg(not(all(target_arch = "x86_64", unix)))]
    let _ = fused;
    // Nothing to draw: the noise streams are not run (their fills would say "none").
    let quiet = d.is_zero();
    let mut max_abs = vec![[0.0_f64; LANES]; m];
    for i in 0..t {
        if cancel.load(Ordering::Relaxed) {
            return Err(IlcError::Interrupted { completed: i });
        }
        for (j, xj) in x.iter_mut().enumerate() {
            *xj = [setup.x0[j]; LANES];
        }
        for l in (0..LANES).filter(|_| !quiet) {
            if let Some(err) = d.fill(Signal::InitialState, seeds[l], i, p, &mut e0) {
                for (xj, ej) in x.iter_mut().zip(err) {
                    xj[l] += ej;
                }
            }
            has_w = d.fill(Signal::State, seeds[l], i, p, &mut w).is_some();
            has_v = d.fill(Signal::Output, seeds[l], i, m, &mut v).is_some();
            if has_w {
                for (slot, value) in wl.iter_mut().zip(&w) {
                    slot[l] = *value;
                }
            }
            if has_v {
                for (slot, value) in vl.iter_mut().zip(&v) {
                    slot[l] = *value;
                }
            }
        }
        max_abs.fill([0.0; LANES]);
        // The first step of each lane with a non-finite error or next input.
        let mut bad: [Option<usize>; LANES] = [None; LANES];
        #[cfg(all(target_arch = "x86_64", unix))]
        // The batch's first plant's kernel serves every group: the expressions, hence
        // the programs, are the same (expression_kernel_applies), and a kernel is
        // compiled once per plant object, so a batch of distinct objects compiles one.
        let done = match fused.as_mut().map(|f| (f, expression_of(0).trial_kernel(has_w, has_v))) {
            Some((f, Some(kernel))) => f.run(kernel, &lanes, &x, &mut u, &wl, &vl, &setup.reference, &mut max_abs, &mut bad),
            _ => false,
        };
        #[cfg(not(all(target_arch = "x86_64", unix)))]
        let done = false;
        for k in (0..=n).filter(|_| !done) {
            if k > 0 {
                lanes.step_lanes(k - 1, &x, &u[(k - 1) * r..k * r], &mut next);
                if has_w {
                    for (xj, wj) in next.iter_mut().zip(&wl[(k - 1) * p..k * p]) {
                        for l in 0..LANES {
                            xj[l] += wj[l];
                        }
                    }
                }
                std::mem::swap(&mut x, &mut next);
            }
            lanes.output_lanes(k, &x, &mut y);
            if has_v {
                for (yj, vj) in y.iter_mut().zip(&vl[k * m..(k + 1) * m]) {
                    for l in 0..LANES {
                        yj[l] += vj[l];
                    }
                }
            }
            // e(k) = y_d(k) - y(k) into y, its max per output; then law (3) for u(k-1).
            // Lanes are checked together, one by one only when one failed.
            let mut finite = true;
            for (j, yj) in y.iter_mut().enumerate() {
                let target = setup.reference[k * m + j];
                for l in 0..LANES {
                    let e = target - yj[l];
                    yj[l] = e;
                    finite &= e.is_finite();
                    // `a > m`: f64::max's value for everything but NaN, which fails the check
                    let a = e.abs();
                    max_abs[j][l] = if a > max_abs[j][l] { a } else { max_abs[j][l] };
                }
            }
            if !finite {
                mark_non_finite(&mut bad, &y, k);
            }
            if k > 0 {
                let gain = gain.at(k - 1).as_slice();
                let uk = &mut u[(k - 1) * r..k * r];
                let mut finite = true;
                for (j, ej) in y.iter().enumerate() {
                    for (ii, ui) in uk.iter_mut().enumerate() {
                        for l in 0..LANES {
                            ui[l] += gain[ii + j * r] * ej[l];
                            finite &= ui[l].is_finite();
                        }
                    }
                }
                if !finite {
                    mark_non_finite(&mut bad, uk, k - 1);
                }
            }
        }
        if let Some(l) = (0..count).find(|&l| bad[l].is_some()) {
            return Err(IlcError::RealizationDivergence {
                realization: setup.first_realization + (start + l) as u64,
                trial: i,
                step: bad[l].unwrap_or(0),
                what: "the output or the next input",
                completed: i,
            });
        }
        for (j, lanes_of_output) in max_abs.iter().enumerate() {
            metrics.record(i, j, lanes_of_output);
        }
    }
    Ok(metrics.finish(&u))
}

/// The tables and buffers of a lane group's fused trials (see
/// [`crate::expr::avx2`]).
#[cfg(all(target_arch = "x86_64", unix))]
struct FusedTrial {
    /// L(k), column-major, for k = 0..n.
    gains: Vec<f64>,
    /// (k, t) for k = 0..=n.
    kt: Vec<f64>,
    x: Vec<[f64; LANES]>,
    x_next: Vec<[f64; LANES]>,
    u_next: Vec<[f64; LANES]>,
    marks: Vec<[f64; LANES]>,
}

#[cfg(all(target_arch = "x86_64", unix))]
impl FusedTrial {
    fn new(gain: &LearningGain, dt: f64, n: usize, p: usize, r: usize, m: usize) -> FusedTrial {
        FusedTrial {
            gains: (0..n).flat_map(|k| gain.at(k).as_slice().to_vec()).collect(),
            // t as ExpressionPlant::time computes it
            kt: (0..=n).flat_map(|k| [k as f64, k as f64 * dt]).collect(),
            x: vec![[0.0; LANES]; p],
            x_next: vec![[0.0; LANES]; p],
            u_next: vec![[0.0; LANES]; n * r],
            marks: vec![[0.0; LANES]; m + 1],
        }
    }

    /// One trial from x(0) = `x0`: `true` with `u` the next input and the metrics
    /// written, or `false` with nothing changed (then the trial runs step by step).
    #[allow(clippy::too_many_arguments)]
    fn run(
        &mut self,
        kernel: &crate::expr::avx2::TrialKernel,
        lanes: &crate::expr::LanePlants,
        x0: &[[f64; LANES]],
        u: &mut Vec<[f64; LANES]>,
        w: &[[f64; LANES]],
        v: &[[f64; LANES]],
        reference: &[f64],
        max_abs: &mut [[f64; LANES]],
        bad: &mut [Option<usize>; LANES],
    ) -> bool {
        let m = max_abs.len();
        self.x.copy_from_slice(x0);
        self.marks[..m].fill([0.0; LANES]);
        self.marks[m] = [f64::INFINITY; LANES];
        let (step_consts, output_consts) = lanes.constants();
        let data = crate::expr::avx2::TrialData {
            x: &mut self.x,
            x_next: &mut self.x_next,
            step_consts,
            output_consts,
            u,
            u_next: &mut self.u_next,
            w,
            v,
            reference,
            gains: &self.gains,
            kt: &self.kt,
            marks: &mut self.marks,
        };
        if !kernel.run(data) {
            return false;
        }
        std::mem::swap(u, &mut self.u_next);
        max_abs.copy_from_slice(&self.marks[..m]);
        for (b, &k) in bad.iter_mut().zip(&self.marks[m]) {
            *b = (k != f64::INFINITY).then_some(k as usize);
        }
        true
    }
}

// ------------------------------------------------------------------ the lane kernel

/// Per-lane constants of the single link, in the order its step uses them.
struct LinkLanes {
    inv_n: [f64; LANES],
    dt: [f64; LANES],
    dt_over_j: [f64; LANES],
    damping: [f64; LANES],
    gravity_torque: [f64; LANES],
}

fn single_link_group<P: Plant>(
    group: &Lanes<'_, P>,
    t: usize,
    n: usize,
    per_realization: bool,
    cancel: &AtomicBool,
) -> Result<GroupOutput, IlcError> {
    let Lanes { plants, setup, gain, start, count } = *group;
    let link = |b: usize| -> &SingleLink {
        match plant_of(plants, b).builtin() {
            Some(Builtin::SingleLink(l)) => l,
            _ => unreachable!("checked by single_link_kernel_applies"),
        }
    };
    // Padding lanes repeat the group's first realization; their results are dropped.
    let lane_b = |l: usize| start + if l < count { l } else { 0 };
    let mut lanes = LinkLanes { inv_n: [0.0; LANES], dt: [0.0; LANES], dt_over_j: [0.0; LANES], damping: [0.0; LANES], gravity_torque: [0.0; LANES] };
    for l in 0..LANES {
        let c = link(lane_b(l)).step_constants();
        lanes.inv_n[l] = c.0;
        lanes.dt[l] = c.1;
        lanes.dt_over_j[l] = c.2;
        lanes.damping[l] = c.3;
        lanes.gravity_torque[l] = c.4;
    }
    let gains: Vec<[f64; 2]> = (0..n)
        .map(|k| {
            let l = gain.at(k);
            [l[(0, 0)], l[(0, 1)]]
        })
        .collect();
    let d = &setup.disturbance;
    let noisy = !d.is_zero();
    let seeds: Vec<u64> = (0..LANES).map(|l| setup.realization_disturbance(lane_b(l)).seed).collect();

    let mut u: Vec<[f64; LANES]> = (0..n).map(|k| std::array::from_fn(|l| setup.u0_of(lane_b(l), n)[k])).collect();
    // One trial's max |e| per output and lane, then recorded in `group`.
    let mut metrics = vec![0.0; 2 * LANES];
    let mut group = GroupMetrics::new(count, t, 2, per_realization);
    // Noise of one trial, per lane: drawn by the same streams as a single run.
    let (mut w, mut v, mut e0) = (vec![0.0; n * 2], vec![0.0; (n + 1) * 2], [0.0; 2]);
    let steps = |count: usize| if noisy { count } else { 0 };
    let mut wl = vec![[[0.0; LANES]; 2]; steps(n)];
    let mut vl = vec![[[0.0; LANES]; 2]; steps(n + 1)];
    for i in 0..t {
        if cancel.load(Ordering::Relaxed) {
            return Err(IlcError::Interrupted { completed: i });
        }
        let mut x1 = [setup.x0[0]; LANES];
        let mut x2 = [setup.x0[1]; LANES];
        if noisy {
            for l in 0..LANES {
                if let Some(err) = d.fill(Signal::InitialState, seeds[l], i, 2, &mut e0) {
                    x1[l] += err[0];
                    x2[l] += err[1];
                }
                let has_w = d.fill(Signal::State, seeds[l], i, 2, &mut w).is_some();
                let has_v = d.fill(Signal::Output, seeds[l], i, 2, &mut v).is_some();
                for (k, wk) in wl.iter_mut().enumerate() {
                    for j in 0..2 {
                        wk[j][l] = if has_w { w[k * 2 + j] } else { 0.0 };
                    }
                }
                for (k, vk) in vl.iter_mut().enumerate() {
                    for j in 0..2 {
                        vk[j][l] = if has_v { v[k * 2 + j] } else { 0.0 };
                    }
                }
            }
        }
        let bad_output =
            dispatch_trial(&lanes, &setup.reference, &gains, &mut u, &mut x1, &mut x2, noisy, &wl, &vl, &mut metrics).filter(|&(l, _)| l < count);
        // The kernel checks the errors; law (3) can overflow the next input on its own
        // (a huge gain), as the engine reports in a single run.
        let bad_input = first_non_finite(&u, count);
        let divergence = match (bad_output, bad_input) {
            (Some((lo, _)), Some((li, k))) if li < lo => Some((li, k, "the next input")),
            (Some((l, k)), _) => Some((l, k, "the output")),
            (None, Some((l, k))) => Some((l, k, "the next input")),
            (None, None) => None,
        };
        if let Some((l, k, what)) = divergence {
            return Err(IlcError::RealizationDivergence {
                realization: setup.first_realization + (start + l) as u64,
                trial: i,
                step: k,
                what,
                completed: i,
            });
        }
        // metrics are output-major, then lane
        for j in 0..2 {
            group.record(i, j, &metrics[j * LANES..(j + 1) * LANES]);
        }
    }
    Ok(group.finish(&u))
}

/// One trial of the lane kernel on the best instruction set available.
#[allow(clippy::too_many_arguments)]
fn dispatch_trial(
    c: &LinkLanes,
    reference: &[f64],
    gains: &[[f64; 2]],
    u: &mut [[f64; LANES]],
    x1: &mut [f64; LANES],
    x2: &mut [f64; LANES],
    noisy: bool,
    w: &[[[f64; LANES]; 2]],
    v: &[[[f64; LANES]; 2]],
    metrics: &mut [f64],
) -> Option<(usize, usize)> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            return unsafe { trial_avx2(c, reference, gains, u, x1, x2, noisy, w, v, metrics) };
        }
    }
    trial_lanes(c, reference, gains, u, x1, x2, noisy, w, v, metrics)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn trial_avx2(
    c: &LinkLanes,
    reference: &[f64],
    gains: &[[f64; 2]],
    u: &mut [[f64; LANES]],
    x1: &mut [f64; LANES],
    x2: &mut [f64; LANES],
    noisy: bool,
    w: &[[[f64; LANES]; 2]],
    v: &[[[f64; LANES]; 2]],
    metrics: &mut [f64],
) -> Option<(usize, usize)> {
    // SAFETY: AVX2 is available (the caller checked).
    unsafe { avx2::trial_quads(c, reference, gains, u, x1, x2, noisy, w, v, metrics) }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    //! The lane kernel for 4 lanes in AVX2 registers: the same operations, in the same
    //! order, as `trial_lanes` and `sin_lanes` (no FMA), so the results are identical.
    use super::*;
    use crate::trig::consts::*;
    use std::arch::x86_64::*;

    #[inline(always)]
    unsafe fn ld(p: &[f64; LANES], o: usize) -> __m256d {
        unsafe { _mm256_loadu_pd(p.as_ptr().add(o)) }
    }

    #[target_feature(enable = "avx2")]
    unsafe fn sin4(x: __m256d) -> __m256d {
        let c = |v: f64| _mm256_set1_pd(v);
        let shifted = _mm256_add_pd(_mm256_mul_pd(x, c(FRAC_2_PI)), c(SHIFT));
        let q = _mm256_castpd_si256(shifted);
        let k = _mm256_sub_pd(shifted, c(SHIFT));
        let r = _mm256_sub_pd(_mm256_sub_pd(_mm256_sub_pd(x, _mm256_mul_pd(k, c(P1))), _mm256_mul_pd(k, c(P2))), _mm256_mul_pd(k, c(P3)));
        let z = _mm256_mul_pd(r, r);
        // trig::poly: (c0 + z c1) + z^2 ((c2 + z c3) + z^2 (c4 + z c5))
        let z2 = _mm256_mul_pd(z, z);
        let poly = |k: &[f64; 6]| {
            let pair = |a: f64, b: f64| _mm256_add_pd(c(a), _mm256_mul_pd(z, c(b)));
            let tail = _mm256_add_pd(pair(k[2], k[3]), _mm256_mul_pd(z2, pair(k[4], k[5])));
            _mm256_add_pd(pair(k[0], k[1]), _mm256_mul_pd(z2, tail))
        };
        let sp = poly(&S);
        let sin_r = _mm256_add_pd(r, _mm256_mul_pd(_mm256_mul_pd(z, r), sp));
        let cp = poly(&C);
        let hz = _mm256_mul_pd(c(0.5), z);
        let w = _mm256_sub_pd(c(1.0), hz);
        let tail = _mm256_add_pd(_mm256_sub_pd(_mm256_sub_pd(c(1.0), w), hz), _mm256_mul_pd(z, _mm256_mul_pd(z, cp)));
        let cos_r = _mm256_add_pd(w, tail);
        let one = _mm256_set1_epi64x(1);
        let odd = _mm256_castsi256_pd(_mm256_cmpeq_epi64(_mm256_and_si256(q, one), one));
        let v = _mm256_blendv_pd(sin_r, cos_r, odd);
        let neg = _mm256_castsi256_pd(_mm256_slli_epi64(_mm256_and_si256(q, _mm256_set1_epi64x(2)), 62));
        _mm256_xor_pd(v, neg)
    }

    const Q: usize = LANES / 4;

    /// All LANES lanes as Q groups of 4, interleaved at every step so that the Q
    /// dependency chains (x1 -> sin -> x2) overlap in the pipeline.
    #[target_feature(enable = "avx2")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn trial_quads(
        c: &LinkLanes,
        reference: &[f64],
        gains: &[[f64; 2]],
        u: &mut [[f64; LANES]],
        x1s: &mut [f64; LANES],
        x2s: &mut [f64; LANES],
        noisy: bool,
        w: &[[[f64; LANES]; 2]],
        v: &[[[f64; LANES]; 2]],
        metrics: &mut [f64],
    ) -> Option<(usize, usize)> {
        unsafe {
            let n = u.len();
            let abs_mask = _mm256_castsi256_pd(_mm256_set1_epi64x(i64::MAX));
            let zero = _mm256_setzero_pd();
            let (limit, tiny) = (_mm256_set1_pd(SIN_LIMIT), _mm256_set1_pd(SIN_TINY));
            let neg_zero = _mm256_set1_pd(-0.0);
            let mut x1: [__m256d; Q] = std::array::from_fn(|q| ld(x1s, 4 * q));
            let mut x2: [__m256d; Q] = std::array::from_fn(|q| ld(x2s, 4 * q));
            let mut max1 = [zero; Q];
            let mut max2 = [zero; Q];
            // the first k with a non-finite error (e * 0 is NaN for NaN and inf), or inf
            let mut bad_k = [_mm256_set1_pd(f64::INFINITY); Q];
            for k in 0..=n {
                let (r1, r2) = (_mm256_set1_pd(reference[2 * k]), _mm256_set1_pd(reference[2 * k + 1]));
                let kf = _mm256_set1_pd(k as f64);
                let mut arg = [zero; Q];
                let mut e1 = [zero; Q];
                let mut e2 = [zero; Q];
                for q in 0..Q {
                    let o = 4 * q;
                    let inv_n = ld(&c.inv_n, o);
                    arg[q] = _mm256_mul_pd(x1[q], inv_n);
                    let mut y1 = arg[q];
                    let mut y2 = _mm256_mul_pd(x2[q], inv_n);
                    if noisy {
                        y1 = _mm256_add_pd(y1, ld(&v[k][0], o));
                        y2 = _mm256_add_pd(y2, ld(&v[k][1], o));
                    }
                    e1[q] = _mm256_sub_pd(r1, y1);
                    e2[q] = _mm256_sub_pd(r2, y2);
                    max1[q] = _mm256_max_pd(_mm256_and_pd(e1[q], abs_mask), max1[q]);
                    max2[q] = _mm256_max_pd(_mm256_and_pd(e2[q], abs_mask), max2[q]);
                    let probe = _mm256_add_pd(_mm256_mul_pd(e1[q], zero), _mm256_mul_pd(e2[q], zero));
                    let is_bad = _mm256_cmp_pd::<_CMP_UNORD_Q>(probe, probe);
                    bad_k[q] = _mm256_blendv_pd(bad_k[q], _mm256_min_pd(bad_k[q], kf), is_bad);
                }
                if k > 0 {
                    let g = gains[k - 1];
                    let (g0, g1) = (_mm256_set1_pd(g[0]), _mm256_set1_pd(g[1]));
                    for q in 0..Q {
                        let p = u[k - 1].as_mut_ptr().add(4 * q);
                        let un = _mm256_add_pd(_mm256_add_pd(_mm256_loadu_pd(p), _mm256_mul_pd(g0, e1[q])), _mm256_mul_pd(g1, e2[q]));
                        _mm256_storeu_pd(p, un);
                    }
                }
                if k == n {
                    break;
                }
                let mut all_in_range = true;
                let mut s = [zero; Q];
                for q in 0..Q {
                    s[q] = sin4(arg[q]);
                    let a = _mm256_and_pd(arg[q], abs_mask);
                    let in_range = _mm256_and_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(a, limit), _mm256_cmp_pd::<_CMP_GE_OQ>(a, tiny));
                    all_in_range &= _mm256_movemask_pd(in_range) == 0b1111;
                }
                if !all_in_range {
                    for q in 0..Q {
                        let mut a = [0.0; 4];
                        let mut sv = [0.0; 4];
                        _mm256_storeu_pd(a.as_mut_ptr(), arg[q]);
                        _mm256_storeu_pd(sv.as_mut_ptr(), s[q]);
                        for l in 0..4 {
                            if !in_kernel_range(a[l]) {
                                sv[l] = a[l].sin();
                            }
                        }
                        s[q] = _mm256_loadu_pd(sv.as_ptr());
                    }
                }
                for q in 0..Q {
                    let o = 4 * q;
                    let (dt, dtj, damp, gt) = (ld(&c.dt, o), ld(&c.dt_over_j, o), ld(&c.damping, o), ld(&c.gravity_torque, o));
                    let uk = _mm256_loadu_pd(u[k].as_ptr().add(o));
                    let (a, b) = (x1[q], x2[q]);
                    x1[q] = _mm256_add_pd(a, _mm256_mul_pd(dt, b));
                    let inner = _mm256_sub_pd(_mm256_mul_pd(_mm256_xor_pd(damp, neg_zero), b), _mm256_mul_pd(gt, s[q]));
                    x2[q] = _mm256_add_pd(_mm256_add_pd(b, _mm256_mul_pd(dtj, inner)), _mm256_mul_pd(dtj, uk));
                    if noisy {
                        x1[q] = _mm256_add_pd(x1[q], ld(&w[k][0], o));
                        x2[q] = _mm256_add_pd(x2[q], ld(&w[k][1], o));
                    }
                }
            }
            let mut bk = [0.0; LANES];
            for q in 0..Q {
                let o = 4 * q;
                _mm256_storeu_pd(x1s.as_mut_ptr().add(o), x1[q]);
                _mm256_storeu_pd(x2s.as_mut_ptr().add(o), x2[q]);
                _mm256_storeu_pd(metrics.as_mut_ptr().add(o), max1[q]);
                _mm256_storeu_pd(metrics.as_mut_ptr().add(LANES + o), max2[q]);
                _mm256_storeu_pd(bk.as_mut_ptr().add(o), bad_k[q]);
            }
            (0..LANES).find(|&l| bk[l].is_finite()).map(|l| (l, bk[l] as usize))
        }
    }
}

/// One trial for LANES realizations, fused: output, error and law (3) for u(k-1) at
/// each k, then the step. The arithmetic is that of `SingleLink::step`, `output` and
/// `update`, in the same order, lane by lane. Returns the first (lane, k) with a
/// non-finite error, if any.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn trial_lanes(
    c: &LinkLanes,
    reference: &[f64],
    gains: &[[f64; 2]],
    u: &mut [[f64; LANES]],
    x1: &mut [f64; LANES],
    x2: &mut [f64; LANES],
    noisy: bool,
    w: &[[[f64; LANES]; 2]],
    v: &[[[f64; LANES]; 2]],
    metrics: &mut [f64],
) -> Option<(usize, usize)> {
    let n = u.len();
    let mut max1 = [0.0_f64; LANES];
    let mut max2 = [0.0_f64; LANES];
    let mut bad_k = [usize::MAX; LANES];
    let mut s = [0.0; LANES];
    let mut arg = [0.0; LANES];
    for k in 0..=n {
        let (r1, r2) = (reference[2 * k], reference[2 * k + 1]);
        let mut e1 = [0.0; LANES];
        let mut e2 = [0.0; LANES];
        for l in 0..LANES {
            arg[l] = x1[l] * c.inv_n[l];
            let mut y1 = arg[l];
            let mut y2 = x2[l] * c.inv_n[l];
            if noisy {
                y1 += v[k][0][l];
                y2 += v[k][1][l];
            }
            e1[l] = r1 - y1;
            e2[l] = r2 - y2;
            max1[l] = max1[l].max(e1[l].abs());
            max2[l] = max2[l].max(e2[l].abs());
            if !(e1[l].is_finite() && e2[l].is_finite()) && bad_k[l] == usize::MAX {
                bad_k[l] = k;
            }
        }
        if k > 0 {
            let g = gains[k - 1];
            let uk = &mut u[k - 1];
            for l in 0..LANES {
                uk[l] = (uk[l] + g[0] * e1[l]) + g[1] * e2[l];
            }
        }
        if k == n {
            break;
        }
        sin_lanes(&arg, &mut s);
        let uk = &u[k];
        for l in 0..LANES {
            let (a, b) = (x1[l], x2[l]);
            x1[l] = a + c.dt[l] * b;
            x2[l] = b + c.dt_over_j[l] * (-c.damping[l] * b - c.gravity_torque[l] * s[l]) + c.dt_over_j[l] * uk[l];
            if noisy {
                x1[l] += w[k][0][l];
                x2[l] += w[k][1][l];
            }
        }
    }
    metrics[..LANES].copy_from_slice(&max1);
    metrics[LANES..2 * LANES].copy_from_slice(&max2);
    (0..LANES).find(|&l| bad_k[l] != usize::MAX).map(|l| (l, bad_k[l]))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 kernel and the portable one give the same bits.
    #[test]
    fn avx2_kernel_equals_portable_kernel() {
        #[cfg(target_arch = "x86_64")]
        {
            if !std::is_x86_feature_detected!("avx2") {
                return;
            }
            let mut rng = SplitMix64::new(3);
            let mut f = |scale: f64| (rng.next_f64() - 0.5) * scale;
            for noisy in [false, true] {
                let lanes = LinkLanes {
                    inv_n: std::array::from_fn(|_| 1.0 / (5.0 + f(4.0))),
                    dt: std::array::from_fn(|_| 0.05 + f(0.02)),
                    dt_over_j: std::array::from_fn(|_| 3.0 + f(1.0)),
                    damping: std::array::from_fn(|_| 0.2 + f(0.1)),
                    gravity_torque: std::array::from_fn(|_| 0.5 + f(0.5)),
                };
                let n = 40;
                let reference: Vec<f64> = (0..2 * (n + 1)).map(|_| f(3.0)).collect();
                let gains: Vec<[f64; 2]> = (0..n).map(|_| [f(4.0), f(4.0)]).collect();
                let u0: Vec<[f64; LANES]> = (0..n).map(|_| std::array::from_fn(|_| f(2.0))).collect();
                let w: Vec<[[f64; LANES]; 2]> = (0..n).map(|_| [std::array::from_fn(|_| f(1e-2)), std::array::from_fn(|_| f(1e-2))]).collect();
                let v: Vec<[[f64; LANES]; 2]> = (0..=n).map(|_| [std::array::from_fn(|_| f(1e-2)), std::array::from_fn(|_| f(1e-2))]).collect();
                let x1: [f64; LANES] = std::array::from_fn(|_| f(20.0));
                let x2: [f64; LANES] = std::array::from_fn(|_| f(2.0));
                let (mut ua, mut ub) = (u0.clone(), u0);
                let (mut x1a, mut x2a, mut x1b, mut x2b) = (x1, x2, x1, x2);
                let (mut ma, mut mb) = (vec![0.0; 2 * LANES], vec![0.0; 2 * LANES]);
                for _ in 0..5 {
                    let ra = trial_lanes(&lanes, &reference, &gains, &mut ua, &mut x1a, &mut x2a, noisy, &w, &v, &mut ma);
                    // SAFETY: AVX2 checked above.
                    let rb = unsafe { trial_avx2(&lanes, &reference, &gains, &mut ub, &mut x1b, &mut x2b, noisy, &w, &v, &mut mb) };
                    assert_eq!(ra, rb);
                    assert_eq!(ma, mb);
                    assert_eq!(ua, ub);
                    assert_eq!((x1a, x2a), (x1b, x2b));
                }
            }
        }
    }

    /// Random expressions over `vars`, of every operation and function.
    #[cfg(all(target_arch = "x86_64", unix))]
    fn expression(rng: &mut SplitMix64, vars: &[String], depth: usize) -> String {
        let mut pick = |n: usize| (rng.next_u64() % n as u64) as usize;
        if depth == 0 || pick(4) == 0 {
            let literals = ["0.5", "-1.5", "0", "3", "a", "b", "k", "t"];
            let i = pick(vars.len() + literals.len());
            return if i < vars.len() { vars[i].clone() } else { literals[i - vars.len()].to_string() };
        }
        let kind = pick(7);
        let f = ["sin", "cos", "sqrt", "abs", "sin", "cos", "exp", "log", "tan", "tanh"][pick(10)];
        let g = ["min", "max", "atan2", "pow"][pick(4)];
        let op = ["+", "-", "*", "/", "*", "**"][pick(6)];
        let a = expression(rng, vars, depth - 1);
        let b = expression(rng, vars, depth - 1);
        match kind {
            0 => format!("-{a}"),
            1 | 2 => format!("{f}({a})"),
            3 => format!("{g}({a}, {b})"),
            _ => format!("({a} {op} {b})"),
        }
    }

    /// The fused AVX2 trials give the step-by-step path's bits: next inputs, metrics
    /// and the errors of diverging lanes, on random plants (1 to 3 states, 1 to 2 inputs
    /// and outputs, and 40 with 4 to 6 states and deeper expressions, which spill;
    /// per-lane parameters, every noise combination, constant and
    /// time-varying gains), and on a plant whose sin arguments leave the kernel's range
    /// (those trials run step by step).
    #[cfg(all(target_arch = "x86_64", unix))]
    #[test]
    fn fused_trials_equal_the_step_by_step_path_bit_for_bit() {
        use crate::expr::{ExpressionPlant, ExpressionPlantSpec};
        if !std::is_x86_feature_detected!("avx2") {
            return;
        }
        let mut rng = SplitMix64::new(11);
        let (mut fused, mut diverged, mut cases) = (0, 0, 0);
        for case in 0..240 {
            let mut pick = |n: usize| (rng.next_u64() % n as u64) as usize;
            // the last 40: larger plants, whose bodies spill registers to the stack
            let large = case >= 200;
            let (p, r, m) = if large { (4 + pick(3), 1 + pick(3), 1 + pick(3)) } else { (1 + pick(3), 1 + pick(2), 1 + pick(2)) };
            let noise = pick(4);
            let time_varying = pick(2) == 0;
            let states: Vec<String> = (0..p).map(|j| format!("x{j}")).collect();
            let inputs: Vec<String> = (0..r).map(|j| format!("u{j}")).collect();
            let mut f: Vec<String> = (0..p).map(|j| format!("x{j} + 0.1*{}", expression(&mut rng, &states, if large { 5 } else { 3 }))).collect();
            let mut b: Vec<Vec<String>> = (0..p).map(|_| (0..r).map(|_| expression(&mut rng, &states, 1)).collect()).collect();
            let a: Vec<Vec<String>> = (0..m).map(|_| (0..p).map(|_| expression(&mut rng, &[], 1)).collect()).collect();
            if case == 0 {
                // sin arguments of 1e5 and more: outside the lane kernel's range
                f[0] = "x0 + 0.01*sin(1e6*x0 + 2e5)".into();
                b[0][0] = "1".into();
            }
            let spec = ExpressionPlantSpec::new(0.05)
                .states(states.clone())
                .inputs(inputs)
                .parameter("a", 0.7)
                .parameter("b", -1.3)
                .f(f.clone())
                .b(b.clone())
                .a(a.clone());
            let plant = ExpressionPlant::new(&spec).unwrap_or_else(|e| panic!("case {case}: {e}"));
            let plants: Vec<ExpressionPlant> = (0..19)
                .map(|l| {
                    let mut one = plant.clone();
                    one.set_parameters(&[0.7 + 0.01 * l as f64, -1.3 - 0.02 * l as f64]).expect("finite");
                    one
                })
                .collect();
            let n = 9;
            let mut value = |scale: f64| (rng.next_f64() - 0.5) * scale;
            // case 1: gains so large that a finite error makes the next input infinite
            let scale = if case == 1 { 1e306 } else { 1.0 };
            let gain = |value: &mut dyn FnMut(f64) -> f64| nalgebra::DMatrix::from_fn(r, m, |_, _| value(1.0) * scale);
            // drawn in this order: reference, x0, u0, gain
            let reference = (0..(n + 1) * m).map(|_| value(2.0)).collect();
            let x0 = (0..p).map(|_| value(1.0)).collect();
            let u0 = (0..19 * n * r).map(|_| value(0.5)).collect();
            let gain = if time_varying {
                LearningGain::TimeVarying((0..n).map(|_| gain(&mut value)).collect())
            } else {
                LearningGain::Constant(gain(&mut value))
            };
            let setup = BatchSetup {
                realizations: 19,
                first_realization: 4,
                reference,
                x0,
                u0,
                law: Arc::new(crate::laws::PType::new(gain.clone())),
                disturbance: Disturbance::uniform(if noise & 1 == 1 { 1e-2 } else { 0.0 }, if noise & 2 == 2 { 1e-2 } else { 0.0 }, 1e-2, case),
            };
            assert!(expression_kernel_applies(&plants));
            cases += 1;
            if plant.trial_kernel(noise & 1 == 1, noise & 2 == 2).is_some() {
                fused += 1;
            }
            let cancel = AtomicBool::new(false);
            for start in [0, 16] {
                let count = LANES.min(19 - start);
                let group = Lanes { plants: &plants, setup: &setup, gain: &gain, start, count };
                let by_steps = expression_group::<_, 0, 0, 0>(&group, 6, n, true, false, &cancel);
                let at_once = expression_group::<_, 0, 0, 0>(&group, 6, n, true, true, &cancel);
                let what = format!("case {case}: f {f:?}, B {b:?}, A {a:?}, noise {noise}, group at {start}");
                match (by_steps, at_once) {
                    (Ok(s), Ok(o)) => {
                        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                        assert_eq!(bits(&s.inputs), bits(&o.inputs), "{what}: next inputs");
                        assert_eq!(bits(&s.per), bits(&o.per), "{what}: max |e|");
                        assert_eq!(bits(&s.max), bits(&o.max), "{what}: group max |e|");
                    }
                    (Err(s), Err(o)) => {
                        assert_eq!(s, o, "{what}");
                        diverged += 1;
                    }
                    (s, o) => panic!("{what}: step by step {:?}, fused {:?}", s.err(), o.err()),
                }
            }
        }
        eprintln!("{cases} plants, {fused} with a fused trial, {diverged} diverging groups");
        // a comparison of two paths, not of one with itself; and diverging lanes seen
        assert!(cases >= 200 && fused == cases && diverged >= 10, "{cases} {fused} {diverged}");
    }
}
