//! Bounded disturbances (A4, A5): w, v and the initial-state error, either zero, given,
//! or drawn uniformly from the Euclidean ball of a given radius (the paper's norm).
//!
//! Reproducibility: every (trial, signal) pair has its own random stream, derived from
//! the seed, the trial index and the signal. A trial's draw therefore depends only on
//! (seed, trial), not on how many trials ran before it or on which other disturbances
//! are on.

use crate::error::{check_finite, check_len, check_nonnegative, IlcError};

/// SplitMix64 (Steele, Lea, Flood 2014): a small, fast generator with 64 bits of state.
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

#[inline]
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl SplitMix64 {
    /// The generator with state `seed` (its first output is that of the reference
    /// `splitmix64.c` seeded with `seed`).
    pub fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    /// The stream for one signal of one trial.
    pub fn for_trial(seed: u64, trial: u64, signal: Signal) -> Self {
        let s = mix64(seed ^ mix64(trial.wrapping_mul(GOLDEN_GAMMA) ^ (signal as u64 + 1)));
        SplitMix64::new(s)
    }

    /// The seed of realization `index` of a batch whose seed is `seed`: realization 0 is
    /// `seed` itself (a single run), the others are decorrelated from it and each other.
    pub fn realization_seed(seed: u64, index: u64) -> u64 {
        // mix64(0) = 0, so index 0 keeps the seed.
        seed ^ mix64(index.wrapping_mul(0xD1B5_4A32_D192_ED03))
    }

    /// The seed of extra experiment `j` (>= 1) of each trial of a run whose seed is
    /// `seed` (a law that asks for more than one experiment per trial): 0 is `seed`.
    pub fn experiment_seed(seed: u64, j: u64) -> u64 {
        seed ^ mix64(j.wrapping_mul(0xA24B_AED4_963E_E407))
    }

    /// The next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        mix64(self.state)
    }

    /// Uniform in [0, 1), 53 random bits.
    #[inline]
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal, by Box-Muller (one of the pair).
    fn next_normal(&mut self) -> f64 {
        let u1 = 1.0 - self.next_f64(); // (0, 1]: the log is finite
        let u2 = self.next_f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// A point uniform in the Euclidean ball of radius `bound` in R^dim, into `out`.
    /// Up to 3 dimensions by rejection from the cube (accepted with probability 0.79,
    /// 0.52 in 3-D; no transcendental function, so ten times faster than the general
    /// way); above, a normal direction times `bound * U^(1/dim)`. An empty `out` is
    /// left as it is.
    pub fn fill_ball(&mut self, bound: f64, out: &mut [f64]) {
        if bound == 0.0 || out.is_empty() {
            out.fill(0.0);
            return;
        }
        let dim = out.len();
        match dim {
            1 => return self.fill_small_balls::<1>(bound, out),
            2 => return self.fill_small_balls::<2>(bound, out),
            3 => return self.fill_small_balls::<3>(bound, out),
            _ => {}
        }
        loop {
            for o in out.iter_mut() {
                *o = self.next_normal();
            }
            let norm = crate::norms::euclidean(out);
            if norm > 0.0 {
                let radius = bound * self.next_f64().powf(1.0 / dim as f64);
                for o in out.iter_mut() {
                    *o *= radius / norm;
                }
                return;
            }
        }
    }
}

impl SplitMix64 {
    /// Consecutive points uniform in the ball of radius `bound` > 0 in R^D (D <= 3)
    /// into `out`, by rejection from the cube: each candidate is written where the next
    /// point goes and kept by advancing past it when it falls in the ball, so the loop
    /// has no branch on the (random) outcome and no call per point.
    #[inline]
    fn fill_small_balls<const D: usize>(&mut self, bound: f64, out: &mut [f64]) {
        let points = out.len() / D;
        let mut j = 0;
        while j < points {
            let mut candidate = [0.0; D];
            let mut square = 0.0;
            for c in candidate.iter_mut() {
                *c = 2.0 * self.next_f64() - 1.0;
                square += *c * *c;
            }
            for (o, c) in out[j * D..(j + 1) * D].iter_mut().zip(candidate) {
                *o = c * bound;
            }
            j += usize::from(square <= 1.0);
        }
    }
}

/// Which disturbance a stream is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// The state disturbance w.
    State = 0,
    /// The output disturbance v.
    Output = 1,
    /// The initial-state error x_i(0) - x_d(0).
    InitialState = 2,
}

/// One disturbance signal.
#[derive(Debug, Clone, PartialEq)]
pub enum Noise {
    /// Zero.
    Zero,
    /// Given values: one block used in every trial, or one block per trial
    /// (`per_trial`, trial-major).
    Given { values: Vec<f64>, per_trial: bool },
    /// Fresh each trial, uniform in the ball of radius `bound` at every time step.
    UniformBall { bound: f64 },
}

impl Noise {
    /// The bound this noise satisfies: the radius of a ball, or the largest norm of the
    /// given vectors of dimension `dim`.
    pub fn bound(&self, dim: usize) -> f64 {
        match self {
            Noise::Zero => 0.0,
            Noise::UniformBall { bound } => *bound,
            Noise::Given { values, .. } => values.chunks_exact(dim.max(1)).map(crate::norms::euclidean).fold(0.0, f64::max),
        }
    }

    pub(crate) fn validate(&self, what: &'static str, block: usize, trials: usize) -> Result<(), IlcError> {
        match self {
            Noise::Zero => Ok(()),
            Noise::UniformBall { bound } => check_nonnegative(what, *bound),
            Noise::Given { values, per_trial } => {
                check_len(what, values.len(), if *per_trial { block * trials } else { block })?;
                check_finite(what, values)
            }
        }
    }

    /// Zero noise (a ball of radius 0 too: nothing to draw or add).
    pub(crate) fn is_zero(&self) -> bool {
        matches!(self, Noise::Zero | Noise::UniformBall { bound: 0.0 })
    }

    /// Writes the block of trial `trial` of this run into `out` (a draw from the stream
    /// of trial `stream_trial` of the experiment); `None` when the noise is zero.
    fn fill<'a>(&self, seed: u64, stream_trial: u64, trial: usize, signal: Signal, dim: usize, out: &'a mut [f64]) -> Option<&'a [f64]> {
        if self.is_zero() {
            return None;
        }
        match self {
            Noise::Zero => None,
            Noise::Given { values, per_trial } => {
                let b = out.len();
                let start = if *per_trial { trial * b } else { 0 };
                out.copy_from_slice(&values[start..start + b]);
                Some(out)
            }
            Noise::UniformBall { bound } => {
                let mut rng = SplitMix64::for_trial(seed, stream_trial, signal);
                match dim {
                    1 => rng.fill_small_balls::<1>(*bound, out),
                    2 => rng.fill_small_balls::<2>(*bound, out),
                    3 => rng.fill_small_balls::<3>(*bound, out),
                    _ => {
                        for chunk in out.chunks_exact_mut(dim) {
                            rng.fill_ball(*bound, chunk);
                        }
                    }
                }
                Some(out)
            }
        }
    }
}

/// The disturbances of a learning run: w (A4), v (A4) and the initial-state error
/// x_i(0) - x_d(0) (A5).
#[derive(Debug, Clone, PartialEq)]
pub struct Disturbance {
    /// w, n x p per trial.
    pub w: Noise,
    /// v, (n+1) x m per trial.
    pub v: Noise,
    /// The initial-state error, p per trial.
    pub x0: Noise,
    /// The seed of the random streams ([`SplitMix64::for_trial`]).
    pub seed: u64,
    /// The experiment's index of this run's first trial: trial i of the run draws the
    /// noise of trial `first_trial + i`, so a run resumed at trial c with u_c draws what
    /// the uninterrupted run drew (given per-trial arrays are indexed from the run's
    /// first trial).
    pub first_trial: u64,
}

impl Default for Disturbance {
    fn default() -> Self {
        Disturbance { w: Noise::Zero, v: Noise::Zero, x0: Noise::Zero, seed: 0, first_trial: 0 }
    }
}

impl Disturbance {
    /// Uniform noise in balls of radius b_w, b_v, b_x0, drawn fresh each trial.
    pub fn uniform(b_w: f64, b_v: f64, b_x0: f64, seed: u64) -> Self {
        Disturbance {
            w: Noise::UniformBall { bound: b_w },
            v: Noise::UniformBall { bound: b_v },
            x0: Noise::UniformBall { bound: b_x0 },
            seed,
            first_trial: 0,
        }
    }

    /// Whether w, v and the initial-state error are all zero (nothing to draw).
    pub fn is_zero(&self) -> bool {
        self.w.is_zero() && self.v.is_zero() && self.x0.is_zero()
    }

    /// Writes trial `trial` (of this run) of `signal`, drawn with `seed`, into `out`
    /// (`dim` values per time step); `None` when that signal is zero. Lane kernels draw
    /// each lane's with its seed ([`crate::lane_group::LaneGroup::seed`]).
    pub fn fill<'a>(&self, signal: Signal, seed: u64, trial: usize, dim: usize, out: &'a mut [f64]) -> Option<&'a [f64]> {
        let noise = match signal {
            Signal::State => &self.w,
            Signal::Output => &self.v,
            Signal::InitialState => &self.x0,
        };
        noise.fill(seed, self.first_trial.wrapping_add(trial as u64), trial, signal, dim, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rejection from the cube written plainly, one point at a time, with a branch on
    /// the outcome: what the branch-free fill must reproduce.
    fn plain_point(rng: &mut SplitMix64, bound: f64, out: &mut [f64]) {
        loop {
            let mut square = 0.0;
            for o in out.iter_mut() {
                *o = 2.0 * rng.next_f64() - 1.0;
                square += *o * *o;
            }
            if square <= 1.0 {
                for o in out.iter_mut() {
                    *o *= bound;
                }
                return;
            }
        }
    }

    /// A trial's block and fill_ball point by point draw what the plain rejection loop
    /// draws, bit for bit.
    #[test]
    fn small_balls_equal_the_plain_rejection_loop() {
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for dim in 1..=3 {
            for (seed, bound) in [(0_u64, 1e-3), (7, 2.5), (u64::MAX, 1e300), (42, 5e-324)] {
                let points = 97;
                let mut plain = vec![0.0; points * dim];
                let mut rng = SplitMix64::for_trial(seed, 3, Signal::Output);
                for chunk in plain.chunks_exact_mut(dim) {
                    plain_point(&mut rng, bound, chunk);
                }
                let mut block = vec![0.0; points * dim];
                Noise::UniformBall { bound }.fill(seed, 3, 3, Signal::Output, dim, &mut block).expect("a draw");
                let mut one_by_one = vec![0.0; points * dim];
                let mut rng = SplitMix64::for_trial(seed, 3, Signal::Output);
                for chunk in one_by_one.chunks_exact_mut(dim) {
                    rng.fill_ball(bound, chunk);
                }
                assert_eq!(bits(&block), bits(&plain), "block: dim {dim}, seed {seed}, bound {bound}");
                assert_eq!(bits(&one_by_one), bits(&plain), "fill_ball: dim {dim}, seed {seed}, bound {bound}");
            }
        }
    }
}
