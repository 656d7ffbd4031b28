//! The fused kernel of law (3) on the single link: a learning run whose every trial
//! is one pass over k that steps the plant, observes y and e, takes the metrics and
//! applies law (3) to u(k-1) as soon as e(k) is known, two trials in flight.

use std::sync::atomic::{AtomicBool, Ordering};

use super::SingleLink;
use crate::engine::{causal_shape, History, LearningResult, LearningSetup, RunOptions, Stopped};
use crate::error::IlcError;
use crate::laws::{CausalForm, LearningGain};
use crate::noise::{Noise, Signal};

/// Law (3) with gain `gain` on the single link, for a checked run of horizon n (so L(k)
/// is 1 x 2): per trial one pass over k that steps the plant, observes y and e, takes
/// the metrics and applies law (3) to u(k-1) as soon as e(k) is known; scalars in
/// registers, no intermediate arrays unless the history is kept. Each operation is
/// that of the engine's per-step form, in the same order, so the numbers are the same
/// bit for bit (a test checks it against the general engine). A non-finite value, or an
/// error whose square would under- or overflow, sends the run to the engine's loop, which
/// stops at the first non-finite value and says where, and scales the norms.
pub(crate) fn learn_single_link(
    link: &SingleLink,
    n: usize,
    setup: &LearningSetup,
    gain: &LearningGain,
    options: &RunOptions,
    cancel: &AtomicBool,
) -> Result<LearningResult, Stopped> {
    let d = &setup.disturbance;
    let noisy = !(matches!(d.w, Noise::Zero) && matches!(d.v, Noise::Zero) && matches!(d.x0, Noise::Zero));
    let keep = options.keep_history;
    let unit_alpha = options.alpha == 1.0;
    // The common cases compiled without their branches.
    macro_rules! run {
        ($($noisy:literal, $keep:literal, $unit:literal);*) => {
            match (noisy, keep, unit_alpha) {
                $(($noisy, $keep, $unit) => single_link_kernel::<$noisy, $keep, $unit>(link, setup, gain, options, cancel, n),)*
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
    /// sup_k |e(k)|^2 (its sqrt is the sup norm), the alpha-weighted sup and
    /// sum_k |e(k)|^2.
    sup: f64,
    alpha_sup: f64,
    sum: f64,
    /// Every value finite; otherwise the general engine runs the whole run again.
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
        LinkState { x, max: [0.0; 2], sup: 0.0, alpha_sup: 0.0, sum: 0.0, finite: true }
    }

    /// Time k of the trial: y(k) and e(k), law (3) for u(k-1), the metrics, and the step
    /// to x(k+1) with u(k). `u` holds this trial's input at k and beyond, and receives
    /// the next trial's at k-1; `h` the history when kept.
    #[inline(always)]
    fn visit<const KEEP: bool, const UNIT_ALPHA: bool>(
        &self,
        mut s: LinkState,
        k: usize,
        run: &LinkRun,
        u: &mut [f64],
        h: &mut TrialHistory,
    ) -> LinkState {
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
        s.sum += square;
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
            s.x = super::single_link::euler_step((dt, dt_over_j, damping, gravity_torque), x, crate::trig::sin(x[0] * inv_n), u[k]);
            if self.has_w {
                s.x[0] += self.w[2 * k];
                s.x[1] += self.w[2 * k + 1];
            }
        }
        s
    }
}

impl LinkState {
    const IDLE: LinkState = LinkState { x: [0.0; 2], max: [0.0; 2], sup: 0.0, alpha_sup: 0.0, sum: 0.0, finite: true };

    /// Trial i's metrics into the result's arrays.
    fn finish<const UNIT_ALPHA: bool>(&self, i: usize, m: &mut Metrics) {
        m.max_abs_error[2 * i] = self.max[0];
        m.max_abs_error[2 * i + 1] = self.max[1];
        m.sup_norm_error[i] = self.sup.sqrt();
        m.alpha_norm_error[i] = if UNIT_ALPHA { m.sup_norm_error[i] } else { self.alpha_sup };
        m.error_norm[i] = self.sum.sqrt();
    }
}

/// The per-trial metrics of a run.
struct Metrics {
    max_abs_error: Vec<f64>,
    sup_norm_error: Vec<f64>,
    alpha_norm_error: Vec<f64>,
    error_norm: Vec<f64>,
}

impl Metrics {
    fn new(t: usize) -> Self {
        Metrics { max_abs_error: vec![0.0; t * 2], sup_norm_error: vec![0.0; t], alpha_norm_error: vec![0.0; t], error_norm: vec![0.0; t] }
    }

    /// The result of a run of `t` trials and horizon n.
    fn result(self, t: usize, n: usize, next_input: Vec<f64>, history: Option<History>) -> LearningResult {
        let Metrics { max_abs_error, sup_norm_error, alpha_norm_error, error_norm } = self;
        LearningResult {
            trials: t,
            horizon: n,
            max_abs_error,
            sup_norm_error,
            alpha_norm_error,
            error_norm,
            experiments: t,
            next_input,
            saturated: vec![0; t],
            history,
            left_region: None,
        }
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
    gain: &LearningGain,
    options: &RunOptions,
    cancel: &AtomicBool,
    n: usize,
) -> Result<LearningResult, Stopped> {
    let t = options.trials;
    let run = LinkRun {
        consts: link.step_constants(),
        reference: &setup.reference[..2 * (n + 1)],
        gains: (0..n).map(|k| [gain.at(k)[(0, 0)], gain.at(k)[(0, 1)]]).collect(),
        alpha_weights: crate::norms::alpha_weights(options.alpha, n),
        n,
    };
    let mut metrics = Metrics::new(t);
    // Written by index: measured faster than appending, zeroing included.
    let keep_len = |len: usize| if KEEP { t * len } else { 0 };
    let mut h = History {
        u: vec![0.0; keep_len(n)],
        x: vec![0.0; keep_len(2 * (n + 1))],
        y: vec![0.0; keep_len(2 * (n + 1))],
        e: vec![0.0; keep_len(2 * (n + 1))],
    };
    let mut u = setup.u0.clone();
    let mut noise: [LinkNoise; WAVE] = std::array::from_fn(|_| LinkNoise::new(NOISY, n));

    let mut i = 0;
    if !NOISY && t >= LANE_TRIALS {
        // Groups of LANE_TRIALS trials as lanes (see `wave_group`); the rest in pairs.
        let inputs = WaveInputs::new(&run, matches!(gain, LearningGain::Constant(_)), UNIT_ALPHA);
        let x0 = [setup.x0[0], setup.x0[1]];
        while t - i >= LANE_TRIALS {
            if cancel.load(Ordering::Relaxed) {
                break; // (the pairs' loop below reports the interruption)
            }
            let group = crate::lanes::run(WaveGroup::<KEEP, UNIT_ALPHA> { run: &run, inputs: &inputs, x0, u: &mut u, history: &mut h, first: i });
            let inputs_finite = u.iter().all(|v| v.is_finite());
            for (w, trial) in group.iter().enumerate() {
                if !(trial.finite && inputs_finite) || crate::norms::needs_scaling(trial.sup, &trial.max) {
                    return causal_shape::<_, 2, 1, 2>(link, n, setup, CausalForm { gain, relative_degree: 1 }, options, cancel);
                }
                trial.finish::<UNIT_ALPHA>(i + w, &mut metrics);
            }
            i += LANE_TRIALS;
        }
    }
    while i < t {
        if cancel.load(Ordering::Relaxed) {
            let mut result = metrics.result(t, n, Vec::new(), KEEP.then_some(h));
            result.experiments = i;
            return Err(Stopped { error: IlcError::Interrupted { completed: i }, completed: Some(Box::new(result.truncated(i, u, (2, 1, 2)))) });
        }
        let group = WAVE.min(t - i);
        let mut state: [LinkState; WAVE] = std::array::from_fn(|w| if w < group { noise[w].start::<NOISY>(setup, i + w) } else { LinkState::IDLE });
        let mut rows: [TrialHistory; WAVE] = Default::default();
        if KEEP {
            let (lu, lx) = (n, 2 * (n + 1));
            let trials =
                h.u[i * lu..].chunks_mut(lu).zip(h.x[i * lx..].chunks_mut(lx)).zip(h.y[i * lx..].chunks_mut(lx).zip(h.e[i * lx..].chunks_mut(lx)));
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
            if !trial.finite || crate::norms::needs_scaling(trial.sup, &trial.max) {
                // The engine's loop stops at the first non-finite value and says where
                // (the numbers are the same up to there), and scales norms whose
                // squares would under- or overflow.
                return causal_shape::<_, 2, 1, 2>(link, n, setup, CausalForm { gain, relative_degree: 1 }, options, cancel);
            }
            trial.finish::<UNIT_ALPHA>(i + w, &mut metrics);
        }
        i += group;
    }
    Ok(metrics.result(t, n, u, KEEP.then_some(h)))
}

/// Trials side by side in the lanes of one vector in the fused kernel's runs without
/// disturbance.
const LANE_TRIALS: usize = 8;
/// Each trial of a group runs LANE_LAG steps behind the one before.
const LANE_LAG: usize = 2;
/// How far the group's last trial is behind its first.
const LANE_SPAN: usize = LANE_LAG * (LANE_TRIALS - 1);

/// A per-step value of C components (y_d(k) and L(k-1): 2; alpha^-k: 1) as the lanes of
/// one wave read it: at wave j the lane in position p runs trial i + LANE_TRIALS - 1 - p,
/// at k = j - LANE_SPAN + 2p (k clamped to 0..=n: a lane outside reads an end's value and
/// does not use it). The series padded by LANE_SPAN at both ends and split by parity, so
/// that the values of wave j (indices j + 2p of the padded series) are one contiguous
/// slice.
struct LaneSeries<const C: usize> {
    /// [parity][component]
    parts: [[Vec<f64>; C]; 2],
}

impl<const C: usize> LaneSeries<C> {
    fn new(n: usize, value: impl Fn(usize) -> [f64; C]) -> Self {
        let len = n + 1 + 2 * LANE_SPAN;
        let mut parts: [[Vec<f64>; C]; 2] = std::array::from_fn(|parity| std::array::from_fn(|_| vec![0.0; (len + 1 - parity) / 2]));
        for q in 0..len {
            let v = value(q.saturating_sub(LANE_SPAN).min(n));
            for (part, v) in parts[q % 2].iter_mut().zip(v) {
                part[q / 2] = v;
            }
        }
        LaneSeries { parts }
    }

    /// The values of the lanes at wave j (0 <= j <= n + LANE_SPAN).
    #[inline(always)]
    fn at(&self, j: usize) -> [[f64; LANE_TRIALS]; C] {
        let mut out = [[0.0; LANE_TRIALS]; C];
        for (lanes, part) in out.iter_mut().zip(&self.parts[j % 2]) {
            lanes.copy_from_slice(&part[j / 2..j / 2 + LANE_TRIALS]);
        }
        out
    }
}

/// What the wave groups of a run read: y_d, L(k-1) and (alpha > 1) alpha^-k per lane.
struct WaveInputs {
    reference: LaneSeries<2>,
    gains: WaveGains,
    /// alpha^-k, or None for alpha = 1.
    alpha_weights: Option<LaneSeries<1>>,
}

/// L(k-1) per lane, or a constant gain as itself.
enum WaveGains {
    Constant([f64; 2]),
    PerStep(LaneSeries<2>),
}

impl WaveInputs {
    fn new(run: &LinkRun, constant_gain: bool, unit_alpha: bool) -> Self {
        let n = run.n;
        let gains =
            if constant_gain { WaveGains::Constant(run.gains[0]) } else { WaveGains::PerStep(LaneSeries::new(n, |k| run.gains[k.max(1) - 1])) };
        let alpha_weights = (!unit_alpha).then(|| LaneSeries::new(n, |k| [run.alpha_weights[k]]));
        WaveInputs { reference: LaneSeries::new(n, |k| [run.reference[2 * k], run.reference[2 * k + 1]]), gains, alpha_weights }
    }
}

/// One group of LANE_TRIALS trials, trials `first`.. of the run, from the inputs `u` of
/// its first (left holding the inputs of the trial after its last), for
/// [`crate::lanes::run`]; `KEEP`: their rows of `history` are written.
struct WaveGroup<'a, const KEEP: bool, const UNIT_ALPHA: bool> {
    run: &'a LinkRun<'a>,
    inputs: &'a WaveInputs,
    x0: [f64; 2],
    u: &'a mut [f64],
    history: &'a mut History,
    first: usize,
}

impl<const KEEP: bool, const UNIT_ALPHA: bool> crate::lanes::Kernel for WaveGroup<'_, KEEP, UNIT_ALPHA> {
    type Output = [LinkState; LANE_TRIALS];

    #[inline(always)]
    fn run_portable(self) -> Self::Output {
        wave_group(self)
    }
}

/// One group of trials as a wavefront in lanes (see [`LaneSeries`] for which lane runs
/// which trial at which k). The input a trial steps with, u_t(k), is what trial t - 1
/// made at the wave before (it made u_t(k) once it had e(k+1), LANE_LAG steps ahead), so
/// the lanes hand their inputs on in registers; the group's first trial reads its input
/// from `u` and its last writes the next trial's there. Every lane performs the
/// operations of [`LinkNoise::visit`] at each of its k, in the same order, so that each
/// trial's numbers are those of the pairs and the general engine, bit for bit (the tests
/// compare them); a lane outside 0 <= k <= n computes values that are not kept. One
/// plant's step is a chain of dependent operations through `sin`; here LANE_TRIALS
/// chains advance in the same vector operations.
#[inline(always)]
fn wave_group<const KEEP: bool, const UNIT_ALPHA: bool>(group: WaveGroup<KEEP, UNIT_ALPHA>) -> [LinkState; LANE_TRIALS] {
    const L: usize = LANE_TRIALS;
    let WaveGroup { run, inputs, x0, u, history, first } = group;
    let n = run.n;
    let (inv_n, dt, dt_over_j, damping, gravity_torque) = run.consts;
    let (mut x1, mut x2) = ([x0[0]; L], [x0[1]; L]);
    let (mut max0, mut max1, mut sup, mut sum, mut alpha_sup) = ([0.0_f64; L], [0.0_f64; L], [0.0_f64; L], [0.0_f64; L], [0.0_f64; L]);
    // Each lane's u_t(k - 1) (the input of its last step) and u_{t+1}(k - 1) (law (3)'s).
    let (mut used, mut made) = ([0.0_f64; L], [0.0_f64; L]);
    let (mut arg, mut sine) = ([0.0_f64; L], [0.0_f64; L]);
    for j in 0..=n + LANE_SPAN {
        let k: [i64; L] = std::array::from_fn(|p| j as i64 - (LANE_SPAN - LANE_LAG * p) as i64);
        let reference = inputs.reference.at(j);
        let gains = match &inputs.gains {
            WaveGains::Constant(g) => [[g[0]; L], [g[1]; L]],
            WaveGains::PerStep(series) => series.at(j),
        };
        let weights = if UNIT_ALPHA { None } else { inputs.alpha_weights.as_ref().map(|w| w.at(j)[0]) };
        let mut input = [0.0_f64; L];
        input[..L - 1].copy_from_slice(&made[1..]);
        input[L - 1] = if j < n { u[j] } else { 0.0 };
        let (mut y_kept, mut e_kept) = ([[0.0_f64; 2]; L], [[0.0_f64; 2]; L]);
        for p in 0..L {
            let active = 0 <= k[p] && k[p] <= n as i64;
            let y = [x1[p] * inv_n, x2[p] * inv_n];
            let e0 = reference[0][p] - y[0];
            let e1 = reference[1][p] - y[1];
            made[p] = (used[p] + gains[0][p] * e0) + gains[1][p] * e1;
            let (a0, a1) = (e0.abs(), e1.abs());
            max0[p] = if active && a0 > max0[p] { a0 } else { max0[p] };
            max1[p] = if active && a1 > max1[p] { a1 } else { max1[p] };
            let square = e0 * e0 + e1 * e1;
            sup[p] = if active && square > sup[p] { square } else { sup[p] };
            sum[p] = if active { sum[p] + square } else { sum[p] };
            if let Some(w) = weights {
                alpha_sup[p] = if active { alpha_sup[p].max(square.sqrt() * w[p]) } else { alpha_sup[p] };
            }
            if KEEP {
                (y_kept[p], e_kept[p]) = (y, [e0, e1]);
            }
            // (a lane not yet started sits at x0, which may be 0: its sin is not needed,
            // and 1 keeps it off the C library's path)
            arg[p] = if active { y[0] } else { 1.0 };
        }
        if KEEP {
            // Each trial's row at its own k (before the step: x(k), and u(k) if k < n).
            for (p, &kp) in k.iter().enumerate() {
                if 0 <= kp && kp <= n as i64 {
                    let (trial, k) = (first + L - 1 - p, kp as usize);
                    let at = trial * 2 * (n + 1) + 2 * k;
                    history.x[at..at + 2].copy_from_slice(&[x1[p], x2[p]]);
                    history.y[at..at + 2].copy_from_slice(&y_kept[p]);
                    history.e[at..at + 2].copy_from_slice(&e_kept[p]);
                    if k < n {
                        history.u[trial * n + k] = input[p];
                    }
                }
            }
        }
        crate::trig::sin_lanes(&arg, &mut sine);
        for p in 0..L {
            let next = super::single_link::euler_step((dt, dt_over_j, damping, gravity_torque), [x1[p], x2[p]], sine[p], input[p]);
            let stepping = 0 <= k[p] && k[p] < n as i64;
            x1[p] = if stepping { next[0] } else { x1[p] };
            x2[p] = if stepping { next[1] } else { x2[p] };
            used[p] = input[p];
        }
        if (1..=n as i64).contains(&k[0]) {
            u[k[0] as usize - 1] = made[0];
        }
    }
    // e(0) = y_d(0) - A x0 is the same in every trial of the group (no disturbance).
    let finite = (run.reference[0] - x0[0] * inv_n).is_finite() && (run.reference[1] - x0[1] * inv_n).is_finite();
    // Trial i + w is in position L - 1 - w.
    std::array::from_fn(|w| {
        let p = L - 1 - w;
        LinkState { x: [x1[p], x2[p]], max: [max0[p], max1[p]], sup: sup[p], alpha_sup: alpha_sup[p], sum: sum[p], finite }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::{learn_general, learn_until_stopped};
    use crate::laws::PType;
    use crate::noise::Disturbance;
    use crate::plants::SingleLinkParams;
    use nalgebra::DMatrix;
    use std::sync::Arc;

    fn setup(gain: LearningGain, disturbance: Disturbance) -> (SingleLink, LearningSetup) {
        let link = SingleLink::new(SingleLinkParams::REPRODUCTION).unwrap();
        let (reference, x0) = crate::single_link_reference(&link, 60, std::f64::consts::FRAC_PI_2).unwrap();
        let u0 = (0..60).map(|k| 0.01 * k as f64).collect();
        (link, LearningSetup { reference, x0: x0.to_vec(), u0, law: Arc::new(PType::new(gain)), disturbance, region: None })
    }

    /// The fused single-link kernel gives the general engine's numbers bit for bit, for
    /// trial counts that fill a wave or not, any disturbance source, time-varying gains
    /// and with or without the history.
    #[test]
    fn fused_single_link_equals_the_general_engine() {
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
                // (8 and more: groups of LANE_TRIALS in lanes, then pairs, where the run has no disturbance)
                for trials in [1, 3, 4, 5, 7, 8, 9, 16, 19] {
                    let disturbance = [Disturbance::default(), Disturbance::uniform(1e-3, 1e-4, 1e-3, 7), given(trials)][source].clone();
                    for (keep_history, alpha) in [(false, 1.0), (true, 1.0), (false, 1.3), (true, 1.3)] {
                        let (link, s) = setup(gain.clone(), disturbance.clone());
                        let options = RunOptions { trials, keep_history, alpha };
                        let fused = learn_single_link(&link, 60, &s, &gain, &options, &cancel).unwrap();
                        let general = learn_general(&link, &s, &options, &cancel).unwrap();
                        assert_eq!(fused, general, "trials {trials}, history {keep_history}, {:?}", disturbance.w);
                        assert_eq!(learn_until_stopped(&link, &s, &options, &cancel).unwrap(), fused, "the run takes the fused kernel");
                    }
                }
            }
        }
    }

    /// Horizons shorter than a group's span (n < LANE_SPAN, where no wave has every lane
    /// inside its trial) and around it: the lanes give the engine's numbers too.
    #[test]
    fn lanes_equal_the_general_engine_at_short_horizons() {
        let link = SingleLink::new(SingleLinkParams::REPRODUCTION).unwrap();
        let cancel = AtomicBool::new(false);
        for n in [1, 2, 13, 14, 15, 16] {
            let (reference, x0) = crate::single_link_reference(&link, n, std::f64::consts::FRAC_PI_2).unwrap();
            let gain = LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0]));
            let u0 = (0..n).map(|k| 0.02 * k as f64 - 0.1).collect();
            let s = LearningSetup {
                reference,
                x0: x0.to_vec(),
                u0,
                law: Arc::new(PType::new(gain.clone())),
                disturbance: Disturbance::default(),
                region: None,
            };
            for (trials, keep_history, alpha) in [(8, false, 1.0), (17, true, 1.2)] {
                let options = RunOptions { trials, keep_history, alpha };
                let fused = learn_single_link(&link, n, &s, &gain, &options, &cancel).unwrap();
                assert_eq!(fused, learn_general(&link, &s, &options, &cancel).unwrap(), "n {n}, trials {trials}");
            }
        }
    }

    /// A gain that violates condition (4) badly diverges; the fused kernel reports the
    /// same trial and step as the general engine.
    #[test]
    fn fused_single_link_reports_divergence_like_the_general_engine() {
        let gain = LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[400.0, 400.0]));
        let (link, s) = setup(gain.clone(), Disturbance::default());
        let cancel = AtomicBool::new(false);
        let options = RunOptions { trials: 200, keep_history: false, alpha: 1.0 };
        let fused = learn_single_link(&link, 60, &s, &gain, &options, &cancel);
        let general = learn_general(&link, &s, &options, &cancel);
        assert!(matches!(fused, Err(Stopped { error: IlcError::Divergence { .. }, .. })), "{fused:?}");
        assert_eq!(fused, general);
    }
}
