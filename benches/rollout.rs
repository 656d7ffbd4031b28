//! Benchmarks of the core next to hand-written, dependency-free loops of the same
//! arithmetic (the `hand/...` entries of each group), so that the cost of the generic
//! plant interface, the checks and nalgebra's small-matrix products is visible as a ratio.
//!
//! Groups: `single_link_step`, `rollout_60`, `law3_update_60`, `learn_50_trials`,
//! `law3_paths_50_trials` (the engine's fused, per-step and general paths of law 3),
//! `batch_1000x50` (the batch on all cores against a hand-written loop on two threads).
//! Kept short (20 samples, 1.5 s each) so that `cargo bench` ends in well under two
//! minutes on two cores.

use std::f64::consts::PI;
use std::hint::black_box;
use std::time::Duration;

use criterion::measurement::WallTime;
use criterion::{criterion_group, criterion_main, BenchmarkGroup, Criterion};
use ilc_core::nalgebra::DMatrix;
use std::sync::atomic::AtomicBool;

use ilc_core::plants::{SingleLink, SingleLinkParams};
use ilc_core::PType;
use ilc_core::{
    learn, learn_batch, learn_general, rollout, single_link_reference, update, BatchOptions, BatchSetup, Disturbance, LearningGain, LearningSetup,
    Plant, RunOptions,
};
use std::sync::Arc;

const N: usize = 60;
const TRIALS: usize = 50;

/// The single link of eqs. (23)-(26), by hand: the constants the step needs, precomputed.
#[derive(Clone, Copy)]
struct HandLink {
    dt: f64,
    inv_n: f64,
    dt_over_j: f64,
    damping: f64,
    gravity_torque: f64,
}

impl HandLink {
    fn new(p: &SingleLinkParams) -> Self {
        let j = p.jm + p.jl / (p.n * p.n);
        HandLink {
            dt: p.dt,
            inv_n: 1.0 / p.n,
            dt_over_j: p.dt / j,
            damping: p.bm + p.bl / (p.n * p.n),
            gravity_torque: p.mass * p.gravity * p.length / p.n,
        }
    }

    #[inline(always)]
    fn step(&self, x: [f64; 2], u: f64) -> [f64; 2] {
        [x[0] + self.dt * x[1], x[1] + self.dt_over_j * (-self.damping * x[1] - self.gravity_torque * (x[0] * self.inv_n).sin()) + self.dt_over_j * u]
    }

    /// One trial: x, y time-major, (N+1) x 2.
    #[inline(always)]
    fn rollout(&self, x0: [f64; 2], u: &[f64], x: &mut [f64], y: &mut [f64]) {
        let mut s = x0;
        for k in 0..u.len() {
            x[2 * k] = s[0];
            x[2 * k + 1] = s[1];
            y[2 * k] = s[0] * self.inv_n;
            y[2 * k + 1] = s[1] * self.inv_n;
            s = self.step(s, u[k]);
        }
        let n = u.len();
        x[2 * n] = s[0];
        x[2 * n + 1] = s[1];
        y[2 * n] = s[0] * self.inv_n;
        y[2 * n + 1] = s[1] * self.inv_n;
    }
}

/// Law (3) with L = [l0, l1], by hand (in the order of a column-wise product, as
/// nalgebra's gemv sums, so that the results agree bit for bit).
#[inline(always)]
fn hand_update(l: [f64; 2], u: &mut [f64], e: &[f64]) {
    for k in 0..u.len() {
        u[k] += l[0] * e[2 * k + 2];
        u[k] += l[1] * e[2 * k + 3];
    }
}

/// What `learn` computes with metrics only, by hand: per trial the rollout, e = y_d - y,
/// max |e| per output, sup_k ||e(k)||, the alpha-norm, and law (3).
fn hand_learn(link: &HandLink, reference: &[f64], x0: [f64; 2], l: [f64; 2], trials: usize, alpha: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut u = vec![0.0; N];
    let mut x = vec![0.0; 2 * (N + 1)];
    let mut y = vec![0.0; 2 * (N + 1)];
    let mut e = vec![0.0; 2 * (N + 1)];
    let mut max_abs = vec![0.0_f64; 2 * trials];
    let mut sup = vec![0.0; trials];
    let mut alpha_norm = vec![0.0; trials];
    let weights: Vec<f64> = (0..=N).map(|k| alpha.powi(-(k as i32))).collect();
    for i in 0..trials {
        link.rollout(x0, &u, &mut x, &mut y);
        let (mut s, mut a) = (0.0_f64, 0.0_f64);
        for k in 0..=N {
            let e0 = reference[2 * k] - y[2 * k];
            let e1 = reference[2 * k + 1] - y[2 * k + 1];
            e[2 * k] = e0;
            e[2 * k + 1] = e1;
            max_abs[2 * i] = max_abs[2 * i].max(e0.abs());
            max_abs[2 * i + 1] = max_abs[2 * i + 1].max(e1.abs());
            let norm = (e0 * e0 + e1 * e1).sqrt();
            s = s.max(norm);
            a = a.max(norm * weights[k]);
        }
        sup[i] = s;
        alpha_norm[i] = a;
        hand_update(l, &mut u, &e);
    }
    (max_abs, sup, alpha_norm, u)
}

fn configure(group: &mut BenchmarkGroup<'_, WallTime>) {
    group.sample_size(20).warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_millis(1500));
}

struct Fixture {
    plant: SingleLink,
    hand: HandLink,
    reference: Vec<f64>,
    x0: [f64; 2],
    u: Vec<f64>,
    e: Vec<f64>,
}

/// The core's `sin` (`ilc_core::trig`) is within 1 ulp of the standard one that the
/// hand loops call, so the two agree to 1e-12 of each quantity's largest value, not bit
/// for bit (an error learned down to 1e-15 differs in its leading digit).
fn assert_close(what: &str, ours: &[f64], hand: &[f64]) {
    assert_eq!(ours.len(), hand.len(), "{what}: lengths");
    let scale = hand.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    for (i, (a, b)) in ours.iter().zip(hand).enumerate() {
        assert!((a - b).abs() <= 1e-12 * scale, "{what}[{i}]: {a} vs {b}, hand loop differs");
    }
}

fn fixture() -> Fixture {
    let plant = SingleLink::new(SingleLinkParams::REPRODUCTION).unwrap();
    let hand = HandLink::new(&SingleLinkParams::REPRODUCTION);
    let (reference, x0) = single_link_reference(&plant, N, PI / 2.0).unwrap();
    let u: Vec<f64> = (0..N).map(|k| 0.3 * (0.1 * k as f64).sin() + 0.2).collect();
    let e: Vec<f64> = (0..2 * (N + 1)).map(|i| 1e-2 * (0.7 * i as f64).cos()).collect();
    // The two implementations agree (to rounding), or the comparison means nothing.
    let mut x = vec![0.0; 2 * (N + 1)];
    let mut y = vec![0.0; 2 * (N + 1)];
    let (mut xh, mut yh) = (x.clone(), y.clone());
    rollout(&plant, &x0, &u, None, None, &mut x, &mut y).unwrap();
    hand.rollout(x0, &u, &mut xh, &mut yh);
    assert_close("rollout x", &x, &xh);
    assert_close("rollout y", &y, &yh);
    Fixture { plant, hand, reference, x0, u, e }
}

fn bench_step(c: &mut Criterion, f: &Fixture) {
    let mut group = c.benchmark_group("single_link_step");
    configure(&mut group);
    group.bench_function("ilc_core/Plant::step", |b| {
        let mut next = [0.0; 2];
        b.iter(|| {
            f.plant.step(0, black_box(&[0.3, -1.2]), black_box(&[0.5]), &mut next);
            black_box(next)
        })
    });
    group.bench_function("hand/step", |b| b.iter(|| black_box(f.hand.step(black_box([0.3, -1.2]), black_box(0.5)))));
    group.finish();
}

fn bench_rollout(c: &mut Criterion, f: &Fixture) {
    let mut group = c.benchmark_group("rollout_60");
    configure(&mut group);
    let mut x = vec![0.0; 2 * (N + 1)];
    let mut y = vec![0.0; 2 * (N + 1)];
    group.bench_function("ilc_core/rollout", |b| {
        b.iter(|| {
            rollout(&f.plant, black_box(&f.x0), black_box(&f.u), None, None, &mut x, &mut y).unwrap();
            black_box(y[2 * N])
        })
    });
    group.bench_function("hand/rollout", |b| {
        b.iter(|| {
            f.hand.rollout(black_box(f.x0), black_box(&f.u), &mut x, &mut y);
            black_box(y[2 * N])
        })
    });
    group.finish();
}

fn bench_update(c: &mut Criterion, f: &Fixture) {
    let mut group = c.benchmark_group("law3_update_60");
    configure(&mut group);
    let gain = LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0]));
    let mut u = f.u.clone();
    // Check that both compute the same thing before timing them.
    let (mut ua, mut ub) = (f.u.clone(), f.u.clone());
    update(&gain, &mut ua, &f.e).unwrap();
    hand_update([2.0, 2.0], &mut ub, &f.e);
    assert_eq!(ua, ub, "hand law (3) differs from ilc_core::update");
    group.bench_function("ilc_core/update", |b| {
        b.iter(|| {
            update(&gain, &mut u, black_box(&f.e)).unwrap();
            black_box(u[N - 1])
        })
    });
    group.bench_function("hand/update", |b| {
        b.iter(|| {
            hand_update(black_box([2.0, 2.0]), &mut u, black_box(&f.e));
            black_box(u[N - 1])
        })
    });
    group.finish();
}

/// The paper's run: law (3) with L = [2, 2] from u_0 = 0, no disturbance.
fn paper_setup(f: &Fixture) -> LearningSetup {
    LearningSetup {
        reference: f.reference.clone(),
        x0: f.x0.to_vec(),
        u0: vec![0.0; N],
        law: Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0])))),
        disturbance: Disturbance::default(),
        region: None,
    }
}

fn bench_learn(c: &mut Criterion, f: &Fixture) {
    let mut group = c.benchmark_group("learn_50_trials");
    configure(&mut group);
    let setup = paper_setup(f);
    let options = RunOptions { trials: TRIALS, keep_history: false, alpha: 1.5 };
    let ours = learn(&f.plant, &setup, &options).unwrap();
    let hand = hand_learn(&f.hand, &f.reference, f.x0, [2.0, 2.0], TRIALS, 1.5);
    assert_close("learn max_abs_error", &ours.max_abs_error, &hand.0);
    assert_close("learn sup_norm_error", &ours.sup_norm_error, &hand.1);
    assert_close("learn alpha_norm_error", &ours.alpha_norm_error, &hand.2);
    assert_close("learn next_input", &ours.next_input, &hand.3);
    group.bench_function("ilc_core/learn", |b| b.iter(|| black_box(learn(&f.plant, black_box(&setup), &options).unwrap())));
    group.bench_function("hand/learn", |b| b.iter(|| black_box(hand_learn(&f.hand, black_box(&f.reference), f.x0, [2.0, 2.0], TRIALS, 1.5))));
    group.finish();
}

/// The single link behind a plant type of one's own: a run of it takes law (3)'s
/// per-step path of the engine, not the single link's fused kernel.
struct Wrapped(SingleLink);

impl Plant for Wrapped {
    fn state_dim(&self) -> usize {
        2
    }
    fn input_dim(&self) -> usize {
        1
    }
    fn output_dim(&self) -> usize {
        2
    }
    #[inline]
    fn step(&self, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) {
        self.0.step(k, x, u, x_next)
    }
    #[inline]
    fn output(&self, k: usize, x: &[f64], y: &mut [f64]) {
        self.0.output(k, x, y)
    }
    fn input_matrix(&self, k: usize, x: &[f64], out: &mut DMatrix<f64>) {
        self.0.input_matrix(k, x, out)
    }
    fn output_matrix(&self, k: usize, out: &mut DMatrix<f64>) {
        self.0.output_matrix(k, out)
    }
}

/// Law (3) on the single link by the engine's three paths, which give the same numbers
/// (checked here): the fused kernel, the per-step form on any plant, and the general
/// trial-by-trial engine (rollout, then the law).
fn bench_engine_paths(c: &mut Criterion, f: &Fixture) {
    let mut group = c.benchmark_group("law3_paths_50_trials");
    configure(&mut group);
    let setup = paper_setup(f);
    let options = RunOptions { trials: TRIALS, keep_history: false, alpha: 1.0 };
    let cancel = AtomicBool::new(false);
    let wrapped = Wrapped(f.plant.clone());
    let fused = learn(&f.plant, &setup, &options).unwrap();
    assert_eq!(learn(&wrapped, &setup, &options).unwrap(), fused);
    assert_eq!(learn_general(&f.plant, &setup, &options, &cancel).unwrap(), fused);
    group.bench_function("fused", |b| b.iter(|| black_box(learn(&f.plant, black_box(&setup), &options).unwrap())));
    group.bench_function("per_step", |b| b.iter(|| black_box(learn(&wrapped, black_box(&setup), &options).unwrap())));
    group.bench_function("general", |b| b.iter(|| black_box(learn_general(&f.plant, black_box(&setup), &options, &cancel).unwrap())));
    group.finish();
}

const BATCH: usize = 1000;

/// What `learn_batch` computes, by hand on two threads with the standard `sin`: for
/// each plant the learning run of `hand_learn` without the norms, and per trial the
/// largest max |e| per output over the batch.
fn hand_batch(link: &HandLink, reference: &[f64], x0: [f64; 2], l: [f64; 2], plants: usize, trials: usize) -> Vec<f64> {
    let half = plants / 2;
    let run = |count: usize| {
        let mut batch_max = vec![0.0_f64; 2 * trials];
        let mut e = vec![0.0; 2 * (N + 1)];
        for _ in 0..count {
            let mut u = vec![0.0; N];
            for i in 0..trials {
                let mut s = x0;
                for k in 0..=N {
                    let e0 = reference[2 * k] - s[0] * link.inv_n;
                    let e1 = reference[2 * k + 1] - s[1] * link.inv_n;
                    e[2 * k] = e0;
                    e[2 * k + 1] = e1;
                    batch_max[2 * i] = batch_max[2 * i].max(e0.abs());
                    batch_max[2 * i + 1] = batch_max[2 * i + 1].max(e1.abs());
                    if k < N {
                        s = link.step(s, u[k]);
                    }
                }
                hand_update(l, &mut u, &e);
            }
        }
        batch_max
    };
    let (a, b) = std::thread::scope(|scope| {
        let other = scope.spawn(|| run(plants - half));
        let mine = run(half);
        (mine, other.join().expect("hand batch thread"))
    });
    a.iter().zip(&b).map(|(x, y)| x.max(*y)).collect()
}

fn bench_batch(c: &mut Criterion, f: &Fixture) {
    let mut group = c.benchmark_group("batch_1000x50");
    configure(&mut group);
    let plants = [f.plant.clone()];
    let setup = BatchSetup {
        realizations: BATCH,
        first_realization: 0,
        reference: f.reference.clone(),
        x0: f.x0.to_vec(),
        u0: vec![0.0; N],
        law: Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0])))),
        disturbance: Disturbance::default(),
    };
    let options = BatchOptions { trials: TRIALS, per_realization: false };
    let cancel = AtomicBool::new(false);
    let ours = learn_batch(&plants, &setup, &options, &cancel).unwrap();
    let hand = hand_batch(&f.hand, &f.reference, f.x0, [2.0, 2.0], BATCH, TRIALS);
    assert_close("batch max_abs_error", &ours.batch_max_abs_error, &hand);
    group.bench_function("ilc_core/learn_batch", |b| b.iter(|| black_box(learn_batch(&plants, black_box(&setup), &options, &cancel).unwrap())));
    group.bench_function("hand/two_threads", |b| b.iter(|| black_box(hand_batch(&f.hand, black_box(&f.reference), f.x0, [2.0, 2.0], BATCH, TRIALS))));
    group.finish();
}

fn benches(c: &mut Criterion) {
    let f = fixture();
    bench_step(c, &f);
    bench_rollout(c, &f);
    bench_update(c, &f);
    bench_learn(c, &f);
    bench_engine_paths(c, &f);
    bench_batch(c, &f);
}

criterion_group!(rollout_benches, benches);
criterion_main!(rollout_benches);
