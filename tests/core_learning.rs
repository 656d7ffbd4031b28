//! Learning runs: convergence without disturbances (constant, time-varying and MIMO
//! gains), bounded errors with bounded disturbances, and reproducibility of the noise.

use std::f64::consts::PI;

use ilc_core::nalgebra::DMatrix;
use ilc_core::plants::{SingleLink, SingleLinkParams, TwoLinkArm, TwoLinkArmParams};
use ilc_core::PType;
use ilc_core::{condition_rho, learn, rollout, single_link_reference, Disturbance, LearningGain, LearningResult, LearningSetup, Plant, RunOptions};
use std::sync::Arc;

const N: usize = 60;

fn reproduction() -> (SingleLink, Vec<f64>, [f64; 2]) {
    let plant = SingleLink::new(SingleLinkParams::REPRODUCTION).unwrap();
    let (reference, x0) = single_link_reference(&plant, N, PI / 2.0).unwrap();
    (plant, reference, x0)
}

fn paper_gain() -> LearningGain {
    // L = [l2, l1] = [2, 2] in the order of y = (angle, rate) (eq. (27) gains in y's order, docs/experiment.md).
    LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0]))
}

fn options(trials: usize) -> RunOptions {
    RunOptions { trials, keep_history: false, alpha: 1.0 }
}

fn angle_errors(res: &LearningResult) -> Vec<f64> {
    res.max_abs_error.iter().step_by(2).copied().collect()
}

#[test]
fn noise_free_single_link_converges_to_machine_precision() {
    let (plant, reference, x0) = reproduction();
    let setup = LearningSetup {
        reference,
        x0: x0.to_vec(),
        u0: vec![0.0; N],
        law: Arc::new(PType::new(paper_gain())),
        disturbance: Disturbance::default(),
        region: None,
    };
    let res = learn(&plant, &setup, &options(300)).unwrap();
    assert_eq!((res.trials, res.horizon), (300, N));
    let angle = angle_errors(&res);
    // Trial 0 (u = 0) is far off: the link falls back under gravity instead of rising.
    assert!(angle[0] > 1.0, "first-trial angle error {} rad", angle[0]);
    let last = angle[299];
    assert!(last < 1e-6 * PI / 180.0, "last angle error {last:e} rad");
    // In fact it reaches rounding level.
    assert!(last < 1e-13, "last angle error {last:e} rad");
    assert!(res.sup_norm_error[299] < 1e-12, "last sup-norm error {:e}", res.sup_norm_error[299]);
    // The converged input reproduces the reference.
    let mut x = vec![0.0; 2 * (N + 1)];
    let mut y = vec![0.0; 2 * (N + 1)];
    rollout(&plant, &x0, &res.next_input, None, None, &mut x, &mut y).unwrap();
    let worst = y.iter().zip(&setup.reference).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-12, "u_T leaves an error of {worst:e}");
}

#[test]
fn time_varying_gain_converges() {
    let (plant, reference, x0) = reproduction();
    let p = plant.params();
    // L(k) = gamma(k) pinv(A(k+1) B) + a position gain that varies with k; A B = (0, dt/(nJ)),
    // so pinv(A B) = (0, nJ/dt) and rho(k) = |1 - gamma(k)|.
    let nj_over_dt = p.n * plant.inertia() / p.dt;
    let gamma = |k: usize| 0.3 + 0.9 * (k as f64 / N as f64);
    let gains: Vec<DMatrix<f64>> = (0..N).map(|k| DMatrix::from_row_slice(1, 2, &[1.0 + (0.2 * k as f64).sin(), gamma(k) * nj_over_dt])).collect();
    let gain = LearningGain::TimeVarying(gains);
    let report = condition_rho(&plant, &gain, &vec![0.0; 2 * N], N).unwrap();
    let rho_want = (0..N).map(|k| (1.0 - gamma(k)).abs()).fold(0.0, f64::max);
    assert!((report.rho - rho_want).abs() < 1e-14, "rho {} vs {}", report.rho, rho_want);
    assert_eq!(report.worst_step, 0, "gamma(0) = 0.3 is the furthest from 1");
    assert!(report.exact);

    let setup = LearningSetup {
        reference,
        x0: x0.to_vec(),
        u0: vec![0.0; N],
        law: Arc::new(PType::new(gain)),
        disturbance: Disturbance::default(),
        region: None,
    };
    let res = learn(&plant, &setup, &options(200)).unwrap();
    let angle = angle_errors(&res);
    assert!(angle[0] > 1.0);
    assert!(angle[199] < 1e-12, "last angle error {:e}", angle[199]);
    assert!(res.sup_norm_error[199] < 1e-12, "last sup-norm error {:e}", res.sup_norm_error[199]);
}

#[test]
fn two_link_mimo_learning_converges_to_the_generating_input() {
    let params = TwoLinkArmParams::DEFAULT;
    let plant = TwoLinkArm::new(params).unwrap();
    // 0.2 s at 10 ms. Longer horizons show the learning transient in full:
    // the arm's rates persist (1 - dt d / M ~ 0.95 per step) and law (3) only sees the
    // rate error, so early trials' errors grow roughly like binomial coefficients in k
    // before the contraction wins; with n >= 30 the Euler model's quadratic Coriolis
    // terms escape to infinity first (learn reports IlcError::Divergence).
    let n = 20;
    let x0: [f64; 4] = [0.2, 0.4, 0.0, 0.0];
    // Gravity torque at q0, so that u_d holds the arm roughly up, plus smooth motion.
    let (q1, q2) = (x0[0], x0[1]);
    let g = params.gravity;
    let g2 = params.m2 * params.lc2 * g * (q1 + q2).cos();
    let g1 = (params.m1 * params.lc1 + params.m2 * params.l1) * g * q1.cos() + g2;
    let u_d: Vec<f64> = (0..n)
        .flat_map(|k| {
            let t = k as f64 * params.dt;
            [g1 + 1.5 * (2.0 * PI * t).sin(), g2 + 0.8 * (2.0 * PI * t + 0.5).sin()]
        })
        .collect();
    // y_d from the plant itself: reachable (A1) by construction.
    let mut x_d = vec![0.0; 4 * (n + 1)];
    let mut y_d = vec![0.0; 4 * (n + 1)];
    rollout(&plant, &x0, &u_d, None, None, &mut x_d, &mut y_d).unwrap();
    assert!((x_d[4 * n] - x0[0]).abs() > 0.01, "the reference moves");
    assert!(x_d[4 * n + 2].abs() > 0.1, "the reference moves");

    // L(k) = gamma pinv(A(k+1) B(x_d(k), k)).
    let gamma = 0.5;
    let mut a = DMatrix::zeros(4, 4);
    let mut b = DMatrix::zeros(4, 2);
    let gains: Vec<DMatrix<f64>> = (0..n)
        .map(|k| {
            plant.output_matrix(k + 1, &mut a);
            plant.input_matrix(k, &x_d[4 * k..4 * k + 4], &mut b);
            (&a * &b).pseudo_inverse(1e-14).unwrap() * gamma
        })
        .collect();
    let gain = LearningGain::TimeVarying(gains);
    // Along x_d, I - L A B = (1 - gamma) I; elsewhere B(x) differs, so rho is an estimate.
    let report = condition_rho(&plant, &gain, &x_d, n).unwrap();
    assert!((report.rho - (1.0 - gamma)).abs() < 1e-12, "rho along x_d = {}", report.rho);
    assert!(!report.exact);
    assert!(report.min_singular_value > 0.0);

    let setup = LearningSetup {
        reference: y_d,
        x0: x0.to_vec(),
        u0: vec![0.0; 2 * n],
        law: Arc::new(PType::new(gain)),
        disturbance: Disturbance::default(),
        region: None,
    };
    let trials = 100;
    let res = learn(&plant, &setup, &options(trials)).unwrap();
    assert!(res.sup_norm_error[0] > 1.0, "first trial error {}", res.sup_norm_error[0]);
    let input_error = res.next_input.iter().zip(&u_d).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(input_error < 1e-9, "max |u_T - u_d| = {input_error:e}");
    assert!(res.sup_norm_error[trials - 1] < 1e-10, "last error {:e}", res.sup_norm_error[trials - 1]);
    // The learning transient: the error first grows (about 11-fold, trial 3), then falls
    // geometrically (about 0.7 per trial here: I - L A B is not normal in the lifted sense).
    let peak = res.sup_norm_error.iter().copied().fold(0.0, f64::max);
    assert!(peak > 5.0 * res.sup_norm_error[0], "peak {peak}");
    for i in 20..trials - 10 {
        let ratio = res.sup_norm_error[i + 10] / res.sup_norm_error[i];
        assert!(ratio < 0.1, "trials {i}..{}: the error fell by a factor {ratio} only", i + 10);
    }
}

/// Jacobian of f of eq. (23) with respect to x = (theta_m, omega_m), from the raw
/// parameters.
fn single_link_jacobian(p: &SingleLinkParams, x1: f64) -> DMatrix<f64> {
    let j = p.jm + p.jl / (p.n * p.n);
    let bt = p.bm + p.bl / (p.n * p.n);
    let dtj = p.dt / j;
    DMatrix::from_row_slice(2, 2, &[1.0, p.dt, -dtj * p.mass * p.gravity * p.length / (p.n * p.n) * (x1 / p.n).cos(), 1.0 - dtj * bt])
}

/// The worst case, over all disturbances with ||w(k)|| <= b_w, ||v(k)|| <= b_v and
/// ||x_i(0) - x_d(0)|| <= b_x0 in every trial, of the steady-state error of the learning
/// loop linearised about the learned trajectory x_d. Returns, for each k, the bound on
/// |angle error(k)| and on ||e(k)||.
///
/// With z = x - x_d, du = u - u_d and the trial's disturbances d = (z(0), w, v):
/// Z = Phi_u du + Phi_d d (the linearised (1)), E = -(C Z + V) = -(E_u du + D d), and
/// law (3) gives du_{i+1} = M du_i - K D d_i with M = I - K E_u. In the steady state
/// E_i = -D d_i + sum_{l >= 1} E_u M^(l-1) K D d_{i-l}: a linear map of all past
/// disturbances, each ball-bounded per time step, so the worst case of a row is the sum
/// of the norms of its blocks times the blocks' radii (attained by aligned draws).
fn linearised_worst_case(p: &SingleLinkParams, x_d: &[f64], l: [f64; 2], b_w: f64, b_v: f64, b_x0: f64) -> (Vec<f64>, Vec<f64>) {
    let n = x_d.len() / 2 - 1;
    let j = p.jm + p.jl / (p.n * p.n);
    let nz = 2 * (n + 1);
    let nd = 2 + 2 * n + 2 * (n + 1); // z(0), w(0..n-1), v(0..n)
    let (w_col, v_col) = (|k: usize| 2 + 2 * k, |k: usize| 2 + 2 * n + 2 * k);
    let mut phi_u = DMatrix::<f64>::zeros(nz, n);
    let mut phi_d = DMatrix::<f64>::zeros(nz, nd);
    phi_d[(0, 0)] = 1.0;
    phi_d[(1, 1)] = 1.0;
    for k in 0..n {
        let f = single_link_jacobian(p, x_d[2 * k]);
        let next_u = &f * phi_u.rows(2 * k, 2);
        let next_d = &f * phi_d.rows(2 * k, 2);
        phi_u.rows_mut(2 * k + 2, 2).copy_from(&next_u);
        phi_d.rows_mut(2 * k + 2, 2).copy_from(&next_d);
        phi_u[(2 * k + 3, k)] += p.dt / j; // B of (24)
        phi_d[(2 * k + 2, w_col(k))] += 1.0;
        phi_d[(2 * k + 3, w_col(k) + 1)] += 1.0;
    }
    let e_u = &phi_u / p.n; // C = I / n (26)
    let mut d = &phi_d / p.n;
    for k in 0..=n {
        d[(2 * k, v_col(k))] += 1.0;
        d[(2 * k + 1, v_col(k) + 1)] += 1.0;
    }
    // K: u(k) += L e(k+1).
    let mut gain = DMatrix::<f64>::zeros(n, nz);
    for k in 0..n {
        gain[(k, 2 * k + 2)] = l[0];
        gain[(k, 2 * k + 3)] = l[1];
    }
    let m = DMatrix::<f64>::identity(n, n) - &gain * &e_u;
    let radius = |c: usize| {
        if c < 2 {
            b_x0
        } else if c < v_col(0) {
            b_w
        } else {
            b_v
        }
    };
    let mut angle = vec![0.0; n + 1];
    let mut total = vec![0.0; n + 1];
    let mut add = |h: &DMatrix<f64>| {
        for k in 0..=n {
            for c in (0..nd).step_by(2) {
                let (a0, a1) = (h[(2 * k, c)], h[(2 * k, c + 1)]);
                let (r0, r1) = (h[(2 * k + 1, c)], h[(2 * k + 1, c + 1)]);
                angle[k] += (a0 * a0 + a1 * a1).sqrt() * radius(c);
                // Frobenius >= spectral norm of the 2 x 2 block.
                total[k] += (a0 * a0 + a1 * a1 + r0 * r0 + r1 * r1).sqrt() * radius(c);
            }
        }
    };
    add(&d); // H_0 = -D (the sign does not matter)
    let mut pl = &gain * &d; // M^(l-1) K D
    let first = pl.amax();
    for _ in 0..10_000 {
        add(&(&e_u * &pl));
        pl = &m * &pl;
        if pl.amax() < 1e-12 * first {
            break;
        }
    }
    assert!(pl.amax() < 1e-12 * first, "the lifted iteration did not converge");
    (angle, total)
}

/// Wang's bound (20) (with b_A for c_g, docs/maths.md) on limsup ||e_i||_alpha for
/// SingleLink with a constant gain; `None` if alpha does not make rho_hat < 1.
fn theorem_bound_20(plant: &SingleLink, l: [f64; 2], rho: f64, alpha: f64, b: [f64; 3]) -> Option<f64> {
    let p = plant.params();
    let [b_w, b_v, b_x0] = b;
    let n = N as f64;
    let b_l = (l[0] * l[0] + l[1] * l[1]).sqrt();
    let b_a = 1.0 / p.n;
    let b_b = p.dt / plant.inertia();
    // c_f = sup ||df/dx||: ||J(c)|| is convex in c = cos(x1/n), so the sup over
    // c in [-1, 1] is at an end point. c_B = 0 (B is constant), so h1 = c_f.
    let spectral = |m: DMatrix<f64>| m.singular_values().max();
    let c_f = spectral(single_link_jacobian(&p, 0.0)).max(spectral(single_link_jacobian(&p, PI * p.n)));
    let h1 = c_f;
    if alpha <= h1.max(1.0) {
        return None;
    }
    let h2 = b_l * b_a * h1;
    let b1 = b_l * (b_a * b_w + b_v);
    let s = (1.0 - (h1 / alpha).powf(n)) / (alpha - h1);
    let rho_hat = rho + h2 * b_b * s; // (14)
    if rho_hat >= 1.0 {
        return None;
    }
    let eps = b1 + h2 * b_x0 + h2 * b_w * s; // (13)
    let dx = b_b * s * eps / (1.0 - rho_hat) + b_w * s + b_x0; // (18)
    Some(b_a * dx + b_v) // (20), c_g = b_A
}

#[test]
fn bounded_disturbances_give_bounded_errors() {
    let (plant, reference, x0) = reproduction();
    let p = plant.params();
    let (b_w, b_v, b_x0) = (1e-3, 1e-4, 1e-3);
    let l = [2.0, 2.0];
    let trials = 300;

    // The noise-free run: its u_T is u_d (to ~1e-15) and its errors are the deterministic
    // learning transient that the noisy run carries on top of the noise.
    let clean = LearningSetup {
        reference: reference.clone(),
        x0: x0.to_vec(),
        u0: vec![0.0; N],
        law: Arc::new(PType::new(paper_gain())),
        disturbance: Disturbance::default(),
        region: None,
    };
    let alpha = 3.0;
    let opts = RunOptions { trials, keep_history: false, alpha };
    let clean_res = learn(&plant, &clean, &opts).unwrap();
    let mut x_d = vec![0.0; 2 * (N + 1)];
    let mut y_d = vec![0.0; 2 * (N + 1)];
    rollout(&plant, &x0, &clean_res.next_input, None, None, &mut x_d, &mut y_d).unwrap();

    let (angle_bound, norm_bound) = linearised_worst_case(&p, &x_d, l, b_w, b_v, b_x0);
    let angle_sup = angle_bound.iter().copied().fold(0.0, f64::max);
    let norm_sup = norm_bound.iter().copied().fold(0.0, f64::max);
    let rho = condition_rho(&plant, &paper_gain(), &x_d, N).unwrap().rho;
    let theorem = theorem_bound_20(&plant, l, rho, alpha, [b_w, b_v, b_x0]).expect("alpha = 3 makes rho_hat < 1");

    // After the transient: from the first trial after which the noise-free error stays
    // below 1e-3 of the bound.
    let clean_angle = angle_errors(&clean_res);
    let settled = (0..trials).find(|&i| clean_angle[i..].iter().all(|&e| e < 1e-3 * angle_sup)).unwrap();
    assert!(settled < 100, "the noise-free transient lasts {settled} trials");

    // A 5 % margin for the linearisation. The neglected term of f is
    // (dt/J)(M g l/n) [sin(x1/n) - sin(x1d/n) - cos(x1d/n)(x1 - x1d)/n], at most
    // r = (dt/J)(M g l/n^3) delta^2 / 2 with delta = |x1 - x1d|: an extra state
    // disturbance, and the worst case is linear in b_w. Checked below: r < 1 % of b_w.
    let margin = 1.05;
    let curvature = p.dt / plant.inertia() * p.mass * p.gravity * p.length / p.n.powi(3) / 2.0;
    for seed in [1_u64, 2, 3] {
        let noisy = LearningSetup { disturbance: Disturbance::uniform(b_w, b_v, b_x0, seed), ..clean.clone() };
        let res = learn(&plant, &noisy, &RunOptions { keep_history: true, ..opts }).unwrap();
        let hx = &res.history.as_ref().unwrap().x;
        let delta = (settled..trials)
            .flat_map(|i| (0..=N).map(move |k| (i, k)))
            .map(|(i, k)| (hx[(i * (N + 1) + k) * 2] - x_d[2 * k]).abs())
            .fold(0.0, f64::max);
        assert!(curvature * delta * delta < 0.01 * b_w, "seed {seed}: deviation {delta} too large to linearise");
        let angle = angle_errors(&res);
        let mut worst_ratio: f64 = 0.0;
        for i in settled..trials {
            assert!(angle[i] <= margin * angle_sup + clean_angle[i], "seed {seed}, trial {i}: angle error {:e} > bound {:e}", angle[i], angle_sup);
            assert!(
                res.sup_norm_error[i] <= margin * norm_sup + clean_res.sup_norm_error[i],
                "seed {seed}, trial {i}: sup-norm error {:e} > bound {:e}",
                res.sup_norm_error[i],
                norm_sup
            );
            assert!(
                res.alpha_norm_error[i] <= theorem,
                "seed {seed}, trial {i}: alpha-norm error {:e} > bound (20) {theorem:e}",
                res.alpha_norm_error[i]
            );
            worst_ratio = worst_ratio.max(angle[i] / angle_sup);
        }
        // Not zero either: the noise cannot be learned away (it is fresh every trial).
        let floor = angle[settled..].iter().copied().fold(f64::INFINITY, f64::min);
        assert!(floor > 0.01 * b_v, "seed {seed}: error floor {floor:e}");
        eprintln!(
            "seed {seed}: max |x1 - x1d| = {delta:.2e}; transient over after {settled} trials; max angle error after it {:.3e} rad, \
             linearised worst case {angle_sup:.3e} rad (ratio {worst_ratio:.3}); sup-norm bound {norm_sup:.3e}; \
             bound (20) in the alpha-norm (alpha = {alpha}) {theorem:.3e}, \
             i.e. {:.1e} in the sup-norm",
            angle[settled..].iter().copied().fold(0.0, f64::max),
            theorem * alpha.powi(N as i32)
        );
    }
}
