//! Batch learning: B independent realizations (plants that may differ, each with its own
//! disturbance draw) in one call, in parallel over all cores.
//!
//! Realization b uses the disturbance streams of seed
//! [`SplitMix64::realization_seed`]`(seed, first_realization + b)`, so a batch can be
//! split into chunks (threads, processes, machines) without changing any number, and
//! realization 0 of a batch is the single run with the same seed.
//!
//! When every plant is a [`SingleLink`](crate::plants::SingleLink) and L(k) is 1 x 2, the
//! single link's lane kernel (rust/src/plants/single_link_lanes.rs) runs [`LANES`]
//! realizations side by side; for plants with a [`LaneBatch`] (ilc-expr's expression
//! plants), their own kernel ([`lane_group`]). Either way realization b is the single run
//! of its plant and draws, bit for bit.

use std::sync::atomic::{AtomicBool, Ordering};

use std::sync::Arc;

use crate::engine::{learn_cancellable, LearningSetup, RunOptions};
use crate::error::{check_finite, check_len, product, IlcError};
use crate::lane_group::{first_non_finite, GroupOutput, LaneBatch, LaneGroup};
use crate::lanes::LANES;
use crate::laws::{Law, LearningGain, Problem};
use crate::noise::{Disturbance, Noise, Signal, SplitMix64};
use crate::plant::{Builtin, Plant};
use crate::plants::{LaneTrial, LinkLanes};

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
        crate::lane_group::realization_input(&self.u0, b, len)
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
    // A plant's own lane kernel, when every plant shares lanes with the first.
    let lane_kernel = plants[0]
        .lane_batch()
        .filter(|first| !vectorized && gain.is_some() && plants.iter().all(|p| p.lane_batch().is_some_and(|other| first.shares_lanes_with(other))));
    let group = if vectorized || lane_kernel.is_some() { LANES } else { 1 };
    // L(k) for k = 0..n, each r x m column-major, for the lane kernels.
    let gains: Vec<f64> = match gain {
        Some(gain) if group == LANES => (0..n).flat_map(|k| gain.at(k).as_slice().to_vec()).collect(),
        _ => Vec::new(),
    };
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
                if group == LANES {
                    let lanes = LaneGroup {
                        reference: &setup.reference,
                        x0: &setup.x0,
                        u0: &setup.u0,
                        disturbance: &setup.disturbance,
                        first_realization: setup.first_realization,
                        gains: &gains,
                        start,
                        count,
                        trials: t,
                        horizon: n,
                        per_realization,
                        cancel,
                    };
                    return match lane_kernel {
                        Some(kernel) => {
                            let lane = |l: usize| plant_of(plants, lanes.realization(l)).lane_batch();
                            let plants: [&dyn LaneBatch; LANES] = std::array::from_fn(|l| lane(l).unwrap_or(kernel));
                            kernel.learn_group(&plants, &lanes)
                        }
                        None => single_link_group(plants, &lanes),
                    };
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

/// The single link's lane kernel on `group` (checked by single_link_kernel_applies).
fn single_link_group<P: Plant>(plants: &[P], group: &LaneGroup<'_>) -> Result<GroupOutput, IlcError> {
    let LaneGroup { reference, x0, disturbance: d, count, trials: t, horizon: n, cancel, .. } = *group;
    // Padding lanes repeat the group's first realization; their results are dropped.
    let lanes = LinkLanes::new(|l| match plant_of(plants, group.realization(l)).builtin() {
        Some(Builtin::SingleLink(link)) => link,
        _ => unreachable!("checked by single_link_kernel_applies"),
    });
    let gains: Vec<[f64; 2]> = (0..n).map(|k| [group.gain(k, 2)[0], group.gain(k, 2)[1]]).collect();
    let noisy = !d.is_zero();
    let seeds: Vec<u64> = (0..LANES).map(|l| group.seed(l)).collect();

    let mut u: Vec<[f64; LANES]> = (0..n).map(|k| std::array::from_fn(|l| group.first_input(l, n)[k])).collect();
    // One trial's max |e| per output and lane, then recorded in `group`.
    let mut metrics = vec![0.0; 2 * LANES];
    let mut recorded = group.metrics(2);
    // Noise of one trial, per lane: drawn by the same streams as a single run.
    let (mut w, mut v, mut e0) = (vec![0.0; n * 2], vec![0.0; (n + 1) * 2], [0.0; 2]);
    let steps = |count: usize| if noisy { count } else { 0 };
    let mut wl = vec![[[0.0; LANES]; 2]; steps(n)];
    let mut vl = vec![[[0.0; LANES]; 2]; steps(n + 1)];
    for i in 0..t {
        if cancel.load(Ordering::Relaxed) {
            return Err(IlcError::Interrupted { completed: i });
        }
        let mut x1 = [x0[0]; LANES];
        let mut x2 = [x0[1]; LANES];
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
        let trial =
            LaneTrial { c: &lanes, reference, gains: &gains, u: &mut u, x1: &mut x1, x2: &mut x2, noisy, w: &wl, v: &vl, metrics: &mut metrics };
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
            return Err(group.divergence(l, i, k, what));
        }
        // metrics are output-major, then lane
        for j in 0..2 {
            recorded.record(i, j, &metrics[j * LANES..(j + 1) * LANES]);
        }
    }
    Ok(recorded.finish(&u))
}
