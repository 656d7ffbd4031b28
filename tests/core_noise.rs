//! The disturbances: the SplitMix64 generator against its reference definition, the
//! uniform-in-ball draws (bounds and distribution), given disturbances, and the
//! reproducibility of a learning run's noise.

use std::f64::consts::PI;

use ilc_core::nalgebra::DMatrix;
use ilc_core::plants::{SingleLink, SingleLinkParams};
use ilc_core::PType;
use ilc_core::{
    euclidean, learn, single_link_reference, Disturbance, LearningGain, LearningResult, LearningSetup, Noise, Plant, RunOptions, Signal, SplitMix64,
};
use std::sync::Arc;

/// SplitMix64 written from its definition (Steele, Lea, Flood 2014; Vigna's
/// `splitmix64.c`): state += 0x9E3779B97F4A7C15, then the variant-13 finaliser.
struct ReferenceSplitMix64(u64);

impl ReferenceSplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

#[test]
fn splitmix64_known_answers() {
    // Published first outputs of splitmix64.c seeded with 0.
    let mut g = SplitMix64::new(0);
    assert_eq!(g.next_u64(), 0xE220_A839_7B1D_CDAF);
    assert_eq!(g.next_u64(), 0x6E78_9E6A_A1B9_65F4);
    assert_eq!(g.next_u64(), 0x06C4_5D18_8009_454F);
    // The hand-written definition gives the same published value.
    assert_eq!(ReferenceSplitMix64(0).next(), 0xE220_A839_7B1D_CDAF);
    // And the whole stream against the definition, for a few seeds.
    for seed in [0_u64, 1, 42, 0xDEAD_BEEF, u64::MAX] {
        let mut ours = SplitMix64::new(seed);
        let mut reference = ReferenceSplitMix64(seed);
        for i in 0..10_000 {
            let want = reference.next();
            if i % 2 == 0 {
                assert_eq!(ours.next_u64(), want, "seed {seed}, output {i}");
            } else {
                // next_f64 is the top 53 bits of the next output, scaled to [0, 1).
                let f = ours.next_f64();
                assert_eq!(f, (want >> 11) as f64 / 9_007_199_254_740_992.0, "seed {seed}, output {i}");
                assert!((0.0..1.0).contains(&f));
            }
        }
    }
}

#[test]
fn per_trial_streams_differ_by_trial_and_signal() {
    let first = |seed, trial, signal| SplitMix64::for_trial(seed, trial, signal).next_u64();
    let mut seen = std::collections::HashSet::new();
    for seed in 0..4_u64 {
        for trial in 0..50_u64 {
            for signal in [Signal::State, Signal::Output, Signal::InitialState] {
                assert!(seen.insert(first(seed, trial, signal)), "stream collision at {seed}, {trial}, {signal:?}");
                // Deterministic.
                assert_eq!(first(seed, trial, signal), first(seed, trial, signal));
            }
        }
    }
}

/// Draws obey their bound (to a few ulps of rounding in the scaling) and are uniform in
/// the ball: for z uniform in the ball of radius b in R^d, (||z||/b)^d is uniform on
/// [0, 1), E||z||^2/b^2 = d/(d+2), and each coordinate has mean 0 and variance
/// b^2/(d+2). Every statistic is checked to 5 standard errors.
#[test]
fn fill_ball_draws_are_bounded_and_uniform_in_the_ball() {
    let bound = 0.37;
    let draws = 20_000;
    for dim in [1_usize, 2, 3, 4, 5, 64] {
        let mut rng = SplitMix64::new(1000 + dim as u64);
        let mut z = vec![0.0; dim];
        let (mut sum_u, mut sum_r2, mut below_quarter) = (0.0, 0.0, 0_usize);
        let mut coord_sum = vec![0.0; dim];
        let mut largest: f64 = 0.0;
        for _ in 0..draws {
            rng.fill_ball(bound, &mut z);
            let r = euclidean(&z) / bound;
            assert!(r <= 1.0 + 4.0 * f64::EPSILON, "dim {dim}: ||z|| = {} > {bound}", r * bound);
            largest = largest.max(r);
            let u = r.powi(dim as i32);
            sum_u += u;
            below_quarter += usize::from(u < 0.25);
            sum_r2 += r * r;
            for (s, v) in coord_sum.iter_mut().zip(&z) {
                *s += v / bound;
            }
        }
        let nf = draws as f64;
        let se_u = (1.0 / 12.0 / nf).sqrt();
        let mean_u = sum_u / nf;
        assert!((mean_u - 0.5).abs() < 5.0 * se_u, "dim {dim}: mean (||z||/b)^d = {mean_u}");
        let frac = below_quarter as f64 / nf;
        assert!((frac - 0.25).abs() < 5.0 * (0.25 * 0.75 / nf).sqrt(), "dim {dim}: P(u < 1/4) = {frac}");
        let d = dim as f64;
        let (m2, m4) = (d / (d + 2.0), d / (d + 4.0));
        let mean_r2 = sum_r2 / nf;
        assert!((mean_r2 - m2).abs() < 5.0 * ((m4 - m2 * m2) / nf).sqrt(), "dim {dim}: E r^2 = {mean_r2}");
        let se_c = (1.0 / (d + 2.0) / nf).sqrt();
        for (c, s) in coord_sum.iter().enumerate() {
            assert!((s / nf).abs() < 5.0 * se_c, "dim {dim}: mean of coordinate {c} = {}", s / nf);
        }
        // The draws fill the ball out to its edge.
        assert!(largest > 0.999, "dim {dim}: largest radius {largest}");
    }
    // Zero radius: zeros. Empty output: nothing to do (this used to loop forever).
    let mut rng = SplitMix64::new(5);
    let mut z = vec![1.0; 3];
    rng.fill_ball(0.0, &mut z);
    assert_eq!(z, vec![0.0; 3]);
    rng.fill_ball(1.0, &mut []);
}

const N: usize = 40;

fn setup(disturbance: Disturbance) -> (SingleLink, LearningSetup) {
    let plant = SingleLink::new(SingleLinkParams::REPRODUCTION).unwrap();
    let (reference, x0) = single_link_reference(&plant, N, PI / 2.0).unwrap();
    let setup = LearningSetup {
        reference,
        x0: x0.to_vec(),
        u0: vec![0.0; N],
        law: Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0])))),
        disturbance,
        region: None,
    };
    (plant, setup)
}

/// The disturbances a run actually applied, recovered from its history:
/// w(k) = x(k+1) - f(x(k)) - B u(k), v(k) = y(k) - A x(k), x0 error = x(0) - x_d(0).
/// Trial-major, time-major.
fn recovered(plant: &SingleLink, setup: &LearningSetup, res: &LearningResult) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let h = res.history.as_ref().unwrap();
    let (mut w, mut v, mut x0) = (vec![], vec![], vec![]);
    for i in 0..res.trials {
        let x = &h.x[i * 2 * (N + 1)..(i + 1) * 2 * (N + 1)];
        let y = &h.y[i * 2 * (N + 1)..(i + 1) * 2 * (N + 1)];
        let u = &h.u[i * N..(i + 1) * N];
        for k in 0..N {
            let mut next = [0.0; 2];
            plant.step(k, &x[2 * k..2 * k + 2], &u[k..k + 1], &mut next);
            w.extend([x[2 * k + 2] - next[0], x[2 * k + 3] - next[1]]);
        }
        for k in 0..=N {
            let mut out = [0.0; 2];
            plant.output(k, &x[2 * k..2 * k + 2], &mut out);
            v.extend([y[2 * k] - out[0], y[2 * k + 1] - out[1]]);
        }
        x0.extend([x[0] - setup.x0[0], x[1] - setup.x0[1]]);
    }
    (w, v, x0)
}

fn max_norm(z: &[f64]) -> f64 {
    z.chunks_exact(2).map(euclidean).fold(0.0, f64::max)
}

#[test]
fn applied_disturbances_obey_their_bounds() {
    let trials = 20;
    let opts = RunOptions { trials, keep_history: true, alpha: 1.0 };

    // Given values: applied verbatim (which also validates the recovery above).
    let w_given: Vec<f64> = (0..trials * 2 * N).map(|i| 1e-3 * (0.7 * i as f64).sin()).collect();
    let v_given: Vec<f64> = (0..2 * (N + 1)).map(|i| 1e-4 * (1.3 * i as f64).cos()).collect();
    let x0_given: Vec<f64> = (0..trials * 2).map(|i| 1e-3 * (2.1 * i as f64).sin()).collect();
    let given = Disturbance {
        w: Noise::Given { values: w_given.clone(), per_trial: true },
        v: Noise::Given { values: v_given.clone(), per_trial: false },
        x0: Noise::Given { values: x0_given.clone(), per_trial: true },
        seed: 0,
        first_trial: 0,
    };
    let (plant, s) = setup(given.clone());
    let res = learn(&plant, &s, &opts).unwrap();
    let (w, v, x0) = recovered(&plant, &s, &res);
    let close = |a: &[f64], b: &[f64], tol: f64| a.iter().zip(b).all(|(p, q)| (p - q).abs() <= tol);
    assert!(close(&w, &w_given, 1e-13), "w is applied as given");
    assert!(close(&v, &v_given.repeat(trials), 1e-15), "v is applied as given, in every trial");
    assert!(close(&x0, &x0_given, 1e-15), "the initial-state error is applied as given");
    assert_eq!(given.w.bound(2), max_norm(&w_given));
    assert_eq!(given.v.bound(2), max_norm(&v_given));

    // Uniform in balls: every applied vector is inside its ball, and the draws use it.
    let (b_w, b_v, b_x0) = (1e-3, 1e-4, 1e-3);
    let uniform = Disturbance::uniform(b_w, b_v, b_x0, 11);
    assert_eq!((uniform.w.bound(2), uniform.v.bound(2), uniform.x0.bound(2)), (b_w, b_v, b_x0));
    let (plant, s) = setup(uniform);
    let res = learn(&plant, &s, &opts).unwrap();
    let (w, v, x0) = recovered(&plant, &s, &res);
    // The recovery rounds at the level of an ulp of x (|x| < 16): allow 1e-13.
    for (what, z, b, tol) in [("w", &w, b_w, 1e-13), ("v", &v, b_v, 1e-15), ("x0", &x0, b_x0, 1e-15)] {
        let worst = max_norm(z);
        assert!(worst <= b + tol, "{what}: ||.|| reaches {worst:e} > {b:e}");
        assert!(worst > 0.9 * b, "{what}: the draws stay far inside the ball ({worst:e})");
    }
}

fn bits(res: &LearningResult) -> Vec<u64> {
    let h = res.history.as_ref().unwrap();
    [&res.max_abs_error, &res.sup_norm_error, &res.alpha_norm_error, &res.next_input, &h.u, &h.x, &h.y, &h.e]
        .iter()
        .flat_map(|v| v.iter().map(|f| f.to_bits()))
        .collect()
}

#[test]
fn same_seed_same_result_and_draws_do_not_depend_on_the_number_of_trials() {
    let run = |seed: u64, trials: usize| {
        let (plant, s) = setup(Disturbance::uniform(1e-3, 1e-4, 1e-3, seed));
        learn(&plant, &s, &RunOptions { trials, keep_history: true, alpha: 1.5 }).unwrap()
    };
    let a = run(7, 10);
    let b = run(7, 10);
    assert_eq!(bits(&a), bits(&b), "same seed: bit-identical");
    assert_eq!(a, b);
    let c = run(8, 10);
    assert_ne!(a.max_abs_error, c.max_abs_error, "another seed, other draws");
    assert_ne!(a.next_input, c.next_input);

    // Trial i's draw depends on (seed, i) only: the first 5 of 10 trials are those of a
    // 5-trial run, bit for bit.
    let short = run(7, 5);
    let m = 2;
    assert_eq!(short.max_abs_error, a.max_abs_error[..5 * m].to_vec());
    assert_eq!(short.sup_norm_error, a.sup_norm_error[..5].to_vec());
    assert_eq!(short.alpha_norm_error, a.alpha_norm_error[..5].to_vec());
    let (hs, ha) = (short.history.as_ref().unwrap(), a.history.as_ref().unwrap());
    assert_eq!(hs.x, ha.x[..5 * 2 * (N + 1)].to_vec());
    assert_eq!(hs.e, ha.e[..5 * 2 * (N + 1)].to_vec());
    assert_eq!(short.next_input, ha.u[5 * N..6 * N].to_vec(), "u_5 is the same in both runs");
}

#[test]
fn a_signal_draw_does_not_depend_on_the_other_signals() {
    let trials = 4;
    let opts = RunOptions { trials, keep_history: true, alpha: 1.0 };
    let only_w = Disturbance { w: Noise::UniformBall { bound: 1e-3 }, ..Disturbance { seed: 3, ..Disturbance::default() } };
    let (plant, s) = setup(only_w);
    let res = learn(&plant, &s, &opts).unwrap();
    let (w_alone, v_alone, x0_alone) = recovered(&plant, &s, &res);
    assert!(v_alone.iter().chain(&x0_alone).all(|&z| z == 0.0));
    let (plant, s) = setup(Disturbance::uniform(1e-3, 1e-4, 1e-3, 3));
    let res = learn(&plant, &s, &opts).unwrap();
    let (w_all, _, _) = recovered(&plant, &s, &res);
    let diff = w_alone.iter().zip(&w_all).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(diff < 1e-13, "w changed by {diff:e} when v and x0 were switched on");
    assert!(max_norm(&w_alone) > 5e-4);
}
