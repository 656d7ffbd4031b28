//! Batch learning: B independent realizations (plants that may differ, each with its own
//! disturbance draw) in one call, in parallel over all cores.
//!
//! Realization b uses the disturbance streams of seed
//! [`SplitMix64::realization_seed`]`(seed, first_realization + b)`, so a batch can be
//! split into chunks (threads, processes, machines) without changing any number, and
//! realization 0 of a batch is the single run with the same seed.
//!
//! When every plant is a [`SingleLink`] and L(k) is 1 x 2, the single link's lane kernel
//! (rust/src/plants/single_link_lanes.rs) runs [`LANES`] realizations side by side; for
//! expression plants, their lane programs and fused trials ([`crate::expr`]). Either
//! way realization b is the single run of its plant and draws, bit for bit.

use std::sync::atomic::{AtomicBool, Ordering};

use std::sync::Arc;

use crate::engine::{by_shape, known_dim, learn_cancellable, LearningSetup, RunOptions};
use crate::error::{check_finite, check_len, product, IlcError};
use crate::expr::{ExpressionPlant, FusedTrial};
use crate::lanes::LANES;
use crate::laws::{Law, LearningGain, Problem};
use crate::noise::{Disturbance, Noise, Signal, SplitMix64};
use crate::plant::{Builtin, Plant};
use crate::plants::{LaneTrial, LinkLanes, SingleLink};

mod stepwise;
pub use stepwise::{learn_batch_stepwise, BatchPlant};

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
/// ([`FusedTrial`]), else step by step.
fn expression_group<P: Plant, const P_: usize, const R_: usize, const M_: usize>(
    group: &Lanes<'_, P>,
    t: usize,
    n: usize,
    per_realization: bool,
    fused: bool,
    cancel: &AtomicBool,
) -> Result<GroupOutput, IlcError> {
    let Lanes { plants, setup, gain, start, count } = *group;
    let expression_of = |b: usize| -> &ExpressionPlant {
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
    let mut fused = fused.then(|| FusedTrial::new((0..n).flat_map(|k| gain.at(k).as_slice().to_vec()).collect(), first.dt(), n, p, r, m));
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
        // The batch's first plant's kernel serves every group: the expressions, hence
        // the programs, are the same (expression_kernel_applies), and a kernel is
        // compiled once per plant object, so a batch of distinct objects compiles one.
        let done = fused
            .as_mut()
            .is_some_and(|f| f.run(expression_of(0), &lanes, (has_w, has_v), &x, &mut u, (&wl, &vl), &setup.reference, &mut max_abs, &mut bad));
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
    let lanes = LinkLanes::new(|l| link(lane_b(l)));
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
        let trial = LaneTrial {
            c: &lanes,
            reference: &setup.reference,
            gains: &gains,
            u: &mut u,
            x1: &mut x1,
            x2: &mut x2,
            noisy,
            w: &wl,
            v: &vl,
            metrics: &mut metrics,
        };
        let bad_output = trial.run().filter(|&(l, _)| l < count);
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

#[cfg(test)]
mod tests {
    use super::*;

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
        if !crate::lanes::avx2() {
            eprintln!("skipped: fused_trials_equal_the_step_by_step_path_bit_for_bit (no AVX2, or ILC_PORTABLE=1)");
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
