//! Lane groups: [`LANES`] realizations of a batch under law (3), run side by side by a
//! kernel of their plant's own. The single link's kernel is built in
//! (plants/single_link_lanes.rs); a plant of another crate brings its own through
//! [`Plant::lane_batch`](crate::Plant::lane_batch) and [`LaneBatch`] (the expression
//! plants of ilc-expr do). A kernel must give each lane the numbers of the single run of
//! its realization, bit for bit: the batch's promise does not depend on which path ran.
//!
//! A leaf beside the plant trait: it uses the noise, the errors and the lanes only, so
//! that [`crate::Plant`] can name [`LaneBatch`] without a circle through the batch.

use std::any::Any;
use std::sync::atomic::AtomicBool;

use crate::error::IlcError;
use crate::lanes::LANES;
use crate::noise::{Disturbance, SplitMix64};

/// A plant whose batches under law (3) of relative degree 1 run in lane groups.
pub trait LaneBatch: Any + Sync {
    /// Whether `other`'s realizations can share lanes with this plant's (the same
    /// structure; parameter values may differ). A batch uses [`LaneBatch::learn_group`]
    /// only when every plant shares lanes with the first.
    fn shares_lanes_with(&self, other: &dyn LaneBatch) -> bool;

    /// The trials of `group`, with `lanes[l]` lane l's plant (one that shares lanes with
    /// this one; padding lanes repeat lane 0's). Called on the batch's first plant for
    /// every group, so that what it prepares once (compiled code) serves them all.
    fn learn_group(&self, lanes: &[&dyn LaneBatch; LANES], group: &LaneGroup<'_>) -> Result<GroupOutput, IlcError>;
}

/// One lane group of a batch: realizations `start` to `start + count - 1`, padded to
/// [`LANES`] with copies of the first. Sequences are time-major, as in the batch's
/// setup (`crate::BatchSetup`).
#[derive(Debug, Clone, Copy)]
pub struct LaneGroup<'a> {
    /// y_d(k), (n + 1) x m.
    pub reference: &'a [f64],
    /// x_d(0), p.
    pub x0: &'a [f64],
    /// u_0: one n x r sequence for all realizations, or one per realization.
    pub u0: &'a [f64],
    /// The batch's disturbance (lane l draws with [`LaneGroup::seed`]).
    pub disturbance: &'a Disturbance,
    /// The number of the batch's realization 0.
    pub first_realization: u64,
    /// Law (3)'s L(k) for k = 0..n, each r x m column-major.
    pub gains: &'a [f64],
    pub start: usize,
    pub count: usize,
    /// T, the trials to run.
    pub trials: usize,
    /// n, the steps of a trial.
    pub horizon: usize,
    /// Whether each realization's max |e| per trial is kept.
    pub per_realization: bool,
    /// Set from elsewhere to stop the group with [`IlcError::Interrupted`].
    pub cancel: &'a AtomicBool,
}

impl LaneGroup<'_> {
    /// The realization (its index in the batch) that lane `l` runs.
    pub fn realization(&self, l: usize) -> usize {
        self.start + if l < self.count { l } else { 0 }
    }

    /// The seed of lane `l`'s disturbance streams.
    pub fn seed(&self, l: usize) -> u64 {
        SplitMix64::realization_seed(self.disturbance.seed, self.first_realization + self.realization(l) as u64)
    }

    /// Lane `l`'s u_0 (`len` = n r values).
    pub fn first_input(&self, l: usize, len: usize) -> &[f64] {
        realization_input(self.u0, self.realization(l), len)
    }

    /// L(k), r x m column-major.
    pub fn gain(&self, k: usize, len: usize) -> &[f64] {
        &self.gains[k * len..(k + 1) * len]
    }

    /// The group's metrics for a plant of `outputs` outputs, before its first trial.
    pub fn metrics(&self, outputs: usize) -> GroupMetrics {
        GroupMetrics::new(self.count, self.trials, outputs, self.per_realization)
    }

    /// The error of lane `l` diverging at `step` of `trial` (in `what`).
    pub fn divergence(&self, l: usize, trial: usize, step: usize, what: &'static str) -> IlcError {
        IlcError::RealizationDivergence { realization: self.first_realization + (self.start + l) as u64, trial, step, what, completed: trial }
    }
}

/// Realization b's u_0 (`len` values) of `u0`: one sequence for all, or one each.
pub(crate) fn realization_input(u0: &[f64], b: usize, len: usize) -> &[f64] {
    if u0.len() == len {
        u0
    } else {
        &u0[b * len..(b + 1) * len]
    }
}

/// What a group of realizations returns: for each trial the largest max |e| per output
/// over the group (T x m), each realization's (count x T x m, when asked), and u_T of
/// each (count x n x r). Lane kernels make it with [`GroupMetrics::finish`].
#[derive(Debug)]
pub struct GroupOutput {
    /// T x m: per trial and output, the largest max |e| over the group.
    pub max: Vec<f64>,
    /// count x T x m: each realization's max |e| (empty unless asked for).
    pub per: Vec<f64>,
    /// count x n x r: each realization's u_T.
    pub inputs: Vec<f64>,
    /// T: samples at an input limit per trial (empty for the lane kernels: their plants
    /// have none).
    pub saturated: Vec<usize>,
}

/// The metrics of a group as its trials complete.
#[derive(Debug)]
pub struct GroupMetrics {
    count: usize,
    trials: usize,
    outputs: usize,
    max: Vec<f64>,
    per: Option<Vec<f64>>,
}

impl GroupMetrics {
    pub(crate) fn new(count: usize, trials: usize, outputs: usize, per_realization: bool) -> Self {
        let per = per_realization.then(|| vec![0.0; count * trials * outputs]);
        GroupMetrics { count, trials, outputs, max: vec![0.0; trials * outputs], per }
    }

    /// Trial i's max |e| of output j in each lane (the lanes after `count` are dropped).
    pub fn record(&mut self, i: usize, j: usize, lanes: &[f64]) {
        let lanes = &lanes[..self.count];
        self.max[i * self.outputs + j] = lanes.iter().fold(0.0, |a, &b| a.max(b));
        if let Some(per) = self.per.as_mut() {
            for (l, &value) in lanes.iter().enumerate() {
                per[(l * self.trials + i) * self.outputs + j] = value;
            }
        }
    }

    /// The group's output, with each realization's u_T read lane by lane from `u`
    /// (time-major, r rows of lanes per step).
    pub fn finish(self, u: &[[f64; LANES]]) -> GroupOutput {
        let inputs = (0..self.count).flat_map(|l| u.iter().map(move |row| row[l])).collect();
        GroupOutput { max: self.max, per: self.per.unwrap_or_default(), inputs, saturated: Vec::new() }
    }

    /// The metrics as one realization's output (a group of one lane, `count` = 1).
    pub(crate) fn into_parts(self) -> (Vec<f64>, Option<Vec<f64>>) {
        (self.max, self.per)
    }
}

/// The first (lane, k) among lanes `0..count` with a non-finite `rows[k]`: one pass
/// that vectorises, the search only after it failed.
pub fn first_non_finite(rows: &[[f64; LANES]], count: usize) -> Option<(usize, usize)> {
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
pub fn mark_non_finite(bad: &mut [Option<usize>; LANES], rows: &[[f64; LANES]], k: usize) {
    for row in rows {
        for (b, v) in bad.iter_mut().zip(row) {
            if !v.is_finite() && b.is_none() {
                *b = Some(k);
            }
        }
    }
}
