//! Rollouts of the built-in plants against independent, hand-written evaluations of
//! their equations, written here from the raw parameters (not through the crate's
//! `Plant::step`).

use ilc_core::nalgebra::{DMatrix, Matrix2, Vector2};
use ilc_core::plants::{BuiltinPlant, LinearTimeVarying, MatrixSequence, SingleLink, SingleLinkParams, TwoLinkArm, TwoLinkArmParams};
use ilc_core::{rollout, Plant};

/// `|got - want| <= tol * max(|got|, |want|)` element by element.
fn assert_rel_close(got: &[f64], want: &[f64], tol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let scale = g.abs().max(w.abs());
        assert!((g - w).abs() <= tol * scale, "{what}[{i}]: got {g:e}, want {w:e} (relative difference {:e})", (g - w).abs() / scale);
    }
}

/// Eqs. (23)-(26) with the disturbances of (1)-(2), straight from the parameters.
fn single_link_by_hand(p: &SingleLinkParams, x0: [f64; 2], u: &[f64], w: &[f64], v: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let n_steps = u.len();
    let j = p.jm + p.jl / (p.n * p.n); // J of (21)
    let bt = p.bm + p.bl / (p.n * p.n); // damping of (21)
    let mut x = vec![0.0; 2 * (n_steps + 1)];
    let mut y = vec![0.0; 2 * (n_steps + 1)];
    x[0] = x0[0];
    x[1] = x0[1];
    for k in 0..n_steps {
        let (x1, x2) = (x[2 * k], x[2 * k + 1]);
        // (23) + (24) u + w
        let f1 = x1 + p.dt * x2;
        let f2 = x2 + p.dt / j * (-bt * x2 - p.mass * p.gravity * p.length / p.n * (x1 / p.n).sin());
        x[2 * k + 2] = f1 + w[2 * k];
        x[2 * k + 3] = f2 + p.dt / j * u[k] + w[2 * k + 1];
    }
    for k in 0..=n_steps {
        // (26): A = I / n, plus v
        y[2 * k] = x[2 * k] / p.n + v[2 * k];
        y[2 * k + 1] = x[2 * k + 1] / p.n + v[2 * k + 1];
    }
    (x, y)
}

#[test]
fn single_link_rollout_matches_hand_loop_of_eqs_23_to_26() {
    let other = SingleLinkParams { n: 5.0, jm: 0.02, jl: 0.3, bm: 0.1, bl: 0.7, mass: 1.5, gravity: 9.81, length: 0.3, dt: 0.02 };
    for params in [SingleLinkParams::REPRODUCTION, other] {
        let plant = SingleLink::new(params).unwrap();
        let n_steps = 80;
        let x0 = [0.3, -0.1];
        let u: Vec<f64> = (0..n_steps).map(|k| 0.2 + 0.5 * (0.1 * k as f64).sin()).collect();
        let w: Vec<f64> = (0..2 * n_steps).map(|i| 1e-2 * (1.3 * i as f64 + 0.4).sin()).collect();
        let v: Vec<f64> = (0..2 * (n_steps + 1)).map(|i| 1e-3 * (0.7 * i as f64 + 1.1).cos()).collect();
        let mut x = vec![0.0; 2 * (n_steps + 1)];
        let mut y = vec![0.0; 2 * (n_steps + 1)];
        rollout(&plant, &x0, &u, Some(&w), Some(&v), &mut x, &mut y).unwrap();
        let (xh, yh) = single_link_by_hand(&params, x0, &u, &w, &v);
        assert_rel_close(&x, &xh, 1e-12, "x");
        assert_rel_close(&y, &yh, 1e-12, "y");
        // The trajectory is not trivial: the motor moves by a sizeable angle.
        let travel = x.iter().step_by(2).map(|a| (a - x0[0]).abs()).fold(0.0, f64::max);
        assert!(travel > 0.5, "motor travel {travel}");

        // Through the enum too, and without disturbances.
        let builtin = BuiltinPlant::SingleLink(plant.clone());
        let zero_w = vec![0.0; w.len()];
        let zero_v = vec![0.0; v.len()];
        rollout(&builtin, &x0, &u, None, None, &mut x, &mut y).unwrap();
        let (xh, yh) = single_link_by_hand(&params, x0, &u, &zero_w, &zero_v);
        assert_rel_close(&x, &xh, 1e-12, "x (no disturbance)");
        assert_rel_close(&y, &yh, 1e-12, "y (no disturbance)");
    }
}

#[test]
fn single_link_matrices_are_eqs_24_and_26() {
    let p = SingleLinkParams::REPRODUCTION;
    let plant = SingleLink::new(p).unwrap();
    let j = p.jm + p.jl / (p.n * p.n);
    let mut b = DMatrix::from_element(2, 1, f64::NAN);
    plant.input_matrix(3, &[0.7, -2.0], &mut b);
    assert_eq!(b[(0, 0)], 0.0);
    assert!((b[(1, 0)] - p.dt / j).abs() <= 1e-15 * (p.dt / j));
    let mut a = DMatrix::from_element(2, 2, f64::NAN);
    plant.output_matrix(5, &mut a);
    assert_eq!(a, DMatrix::from_row_slice(2, 2, &[0.1, 0.0, 0.0, 0.1]));
    assert!((plant.inertia() - j).abs() <= 1e-16);
    assert!(!plant.input_matrix_depends_on_state());
    assert_eq!(plant.max_horizon(), None);
}

/// Deterministic, irregular entries for the time-varying matrices.
fn entry(which: u32, i: usize, j: usize, k: usize) -> f64 {
    let s = (0.37 * which as f64 + 1.1 * i as f64 + 2.3 * j as f64 + 0.71 * k as f64 + 0.2).sin();
    match which {
        0 => s * 0.4 + if i == j { 0.8 } else { 0.0 }, // A_k: stable-ish
        1 => s,                                        // B_k
        _ => 0.5 * s + if i == j { 1.0 } else { 0.0 }, // C_k
    }
}

#[test]
fn linear_time_varying_rollout_matches_hand_matrix_loop() {
    const P: usize = 3;
    const R: usize = 2;
    const M: usize = 2;
    let n_steps = 12;
    let seq = |which: u32, rows: usize, cols: usize, steps: usize| {
        MatrixSequence::PerStep((0..steps).map(|k| DMatrix::from_fn(rows, cols, |i, j| entry(which, i, j, k))).collect())
    };
    let plant = LinearTimeVarying::new(seq(0, P, P, n_steps), seq(1, P, R, n_steps), seq(2, M, P, n_steps + 1)).unwrap();
    assert_eq!((plant.state_dim(), plant.input_dim(), plant.output_dim()), (P, R, M));
    assert_eq!(plant.max_horizon(), Some(n_steps));

    let x0 = [0.5, -1.0, 2.0];
    let u: Vec<f64> = (0..n_steps * R).map(|i| (0.9 * i as f64).cos()).collect();
    let w: Vec<f64> = (0..n_steps * P).map(|i| 0.05 * (1.7 * i as f64).sin()).collect();
    let v: Vec<f64> = (0..(n_steps + 1) * M).map(|i| 0.01 * (0.3 * i as f64).cos()).collect();
    let mut x = vec![0.0; (n_steps + 1) * P];
    let mut y = vec![0.0; (n_steps + 1) * M];
    rollout(&plant, &x0, &u, Some(&w), Some(&v), &mut x, &mut y).unwrap();

    // By hand with fixed-size arrays.
    let mut xh = vec![[0.0; P]; n_steps + 1];
    let mut yh = vec![[0.0; M]; n_steps + 1];
    xh[0] = x0;
    for k in 0..n_steps {
        let mut next = [0.0; P];
        for (i, nx) in next.iter_mut().enumerate() {
            let mut acc = 0.0;
            for (j, xj) in xh[k].iter().enumerate() {
                acc += entry(0, i, j, k) * xj;
            }
            for j in 0..R {
                acc += entry(1, i, j, k) * u[k * R + j];
            }
            *nx = acc + w[k * P + i];
        }
        xh[k + 1] = next;
    }
    for k in 0..=n_steps {
        for i in 0..M {
            let mut acc = 0.0;
            for (j, xj) in xh[k].iter().enumerate() {
                acc += entry(2, i, j, k) * xj;
            }
            yh[k][i] = acc + v[k * M + i];
        }
    }
    let xh: Vec<f64> = xh.concat();
    let yh: Vec<f64> = yh.concat();
    assert_rel_close(&x, &xh, 1e-12, "x");
    assert_rel_close(&y, &yh, 1e-12, "y");

    // The matrices the plant reports are the ones given.
    let mut b = DMatrix::zeros(P, R);
    let mut c = DMatrix::zeros(M, P);
    plant.input_matrix(4, &x0, &mut b);
    plant.output_matrix(n_steps, &mut c);
    assert_eq!(b, DMatrix::from_fn(P, R, |i, j| entry(1, i, j, 4)));
    assert_eq!(c, DMatrix::from_fn(M, P, |i, j| entry(2, i, j, n_steps)));
    assert!(!plant.input_matrix_depends_on_state());

    // Constant sequences mixed with per-step ones: the horizon is set by the shortest.
    let mixed = LinearTimeVarying::new(MatrixSequence::Constant(DMatrix::from_fn(P, P, |i, j| entry(0, i, j, 0))), seq(1, P, R, 20), seq(2, M, P, 8))
        .unwrap();
    assert_eq!(mixed.max_horizon(), Some(7));
    let constant = LinearTimeVarying::new(
        MatrixSequence::Constant(DMatrix::identity(P, P)),
        MatrixSequence::Constant(DMatrix::zeros(P, R)),
        MatrixSequence::Constant(DMatrix::identity(M, P)),
    )
    .unwrap();
    assert_eq!(constant.max_horizon(), None);
}

/// The two-link dynamics written from the doc comment of `TwoLinkArm`:
/// M(q) q'' + c(q, q') + D q' + g(q) = tau, Euler step, with M inverted by nalgebra.
/// Returns (x_next, rounding scale of each component).
fn two_link_by_hand(p: &TwoLinkArmParams, x: &[f64; 4], tau: [f64; 2]) -> ([f64; 4], [f64; 4]) {
    let a1 = p.inertia1 + p.inertia2 + p.m1 * p.lc1.powi(2) + p.m2 * (p.l1.powi(2) + p.lc2.powi(2));
    let a2 = p.m2 * p.l1 * p.lc2;
    let a3 = p.inertia2 + p.m2 * p.lc2.powi(2);
    let (q1, q2, w1, w2) = (x[0], x[1], x[2], x[3]);
    let mass = Matrix2::new(a1 + 2.0 * a2 * q2.cos(), a3 + a2 * q2.cos(), a3 + a2 * q2.cos(), a3);
    let coriolis = a2 * q2.sin() * Vector2::new(-(2.0 * w1 * w2 + w2 * w2), w1 * w1);
    let damping = Vector2::new(p.damping1 * w1, p.damping2 * w2);
    let grav = Vector2::new(
        (p.m1 * p.lc1 + p.m2 * p.l1) * p.gravity * q1.cos() + p.m2 * p.lc2 * p.gravity * (q1 + q2).cos(),
        p.m2 * p.lc2 * p.gravity * (q1 + q2).cos(),
    );
    let inv = mass.try_inverse().expect("M(q) is invertible");
    let rhs = Vector2::new(tau[0], tau[1]) - coriolis - damping - grav;
    let qdd = inv * rhs;
    let next = [q1 + p.dt * w1, q2 + p.dt * w2, w1 + p.dt * qdd[0], w2 + p.dt * qdd[1]];
    // Size of the terms that are summed, for a rounding tolerance.
    let terms = inv.abs() * (Vector2::new(tau[0].abs(), tau[1].abs()) + coriolis.abs() + damping.abs() + grav.abs());
    let scale = [q1.abs() + (p.dt * w1).abs(), q2.abs() + (p.dt * w2).abs(), w1.abs() + p.dt * terms[0], w2.abs() + p.dt * terms[1]];
    (next, scale)
}

#[test]
fn two_link_step_matches_hand_dynamics() {
    let p = TwoLinkArmParams::DEFAULT;
    let plant = TwoLinkArm::new(p).unwrap();
    let mut rng = ilc_core::SplitMix64::new(7);
    let mut uniform = |lo: f64, hi: f64| lo + (hi - lo) * rng.next_f64();
    for _ in 0..500 {
        let x = [uniform(-3.2, 3.2), uniform(-3.2, 3.2), uniform(-5.0, 5.0), uniform(-5.0, 5.0)];
        let tau = [uniform(-20.0, 20.0), uniform(-10.0, 10.0)];
        let mut next = [0.0; 4];
        plant.step(0, &x, &tau, &mut next);
        let (want, scale) = two_link_by_hand(&p, &x, tau);
        for i in 0..4 {
            assert!((next[i] - want[i]).abs() <= 1e-13 * scale[i], "x = {x:?}, tau = {tau:?}: component {i}: {} vs {}", next[i], want[i]);
        }
        // B(x) = (0; dt M(q)^-1), A = I.
        let mut b = DMatrix::zeros(4, 2);
        plant.input_matrix(0, &x, &mut b);
        let a1 = p.inertia1 + p.inertia2 + p.m1 * p.lc1.powi(2) + p.m2 * (p.l1.powi(2) + p.lc2.powi(2));
        let a2 = p.m2 * p.l1 * p.lc2;
        let a3 = p.inertia2 + p.m2 * p.lc2.powi(2);
        let c2 = x[1].cos();
        let inv = Matrix2::new(a1 + 2.0 * a2 * c2, a3 + a2 * c2, a3 + a2 * c2, a3).try_inverse().unwrap();
        for i in 0..2 {
            for j in 0..2 {
                assert_eq!(b[(i, j)], 0.0);
                let want = p.dt * inv[(i, j)];
                assert!((b[(i + 2, j)] - want).abs() <= 1e-14 * want.abs().max(p.dt * inv.abs().max()));
            }
        }
    }
    let mut a = DMatrix::zeros(4, 4);
    plant.output_matrix(3, &mut a);
    assert_eq!(a, DMatrix::identity(4, 4));
    assert!(plant.input_matrix_depends_on_state());
}

#[test]
fn two_link_rollout_iterates_the_hand_step() {
    let p = TwoLinkArmParams::DEFAULT;
    let plant = TwoLinkArm::new(p).unwrap();
    let n_steps = 150;
    let x0 = [0.2, 0.4, 0.0, 0.0];
    let u: Vec<f64> = (0..n_steps)
        .flat_map(|k| {
            let t = k as f64 * p.dt;
            [6.0 + 2.0 * (3.0 * t).sin(), 1.0 + (5.0 * t).cos()]
        })
        .collect();
    let w: Vec<f64> = (0..4 * n_steps).map(|i| 1e-4 * (0.37 * i as f64).sin()).collect();
    let v: Vec<f64> = (0..4 * (n_steps + 1)).map(|i| 1e-3 * (0.11 * i as f64).cos()).collect();
    let mut x = vec![0.0; 4 * (n_steps + 1)];
    let mut y = vec![0.0; 4 * (n_steps + 1)];
    rollout(&plant, &x0, &u, Some(&w), Some(&v), &mut x, &mut y).unwrap();
    let mut xh = x0;
    for k in 0..n_steps {
        let (mut next, _) = two_link_by_hand(&p, &xh, [u[2 * k], u[2 * k + 1]]);
        for (a, b) in next.iter_mut().zip(&w[4 * k..4 * k + 4]) {
            *a += b;
        }
        xh = next;
        assert_rel_close(&x[4 * (k + 1)..4 * (k + 2)], &xh, 1e-11, "x");
    }
    let yh: Vec<f64> = x.iter().zip(&v).map(|(a, b)| a + b).collect();
    assert_eq!(y, yh, "y = x + v (A = I)");
    // The arm moves.
    assert!((x[4 * n_steps] - x0[0]).abs() > 0.1);
}
