//! Speed of expression plants next to the built-in single link (eqs. 21-26).
//!
//! Prints ns per plant step (median of 7 runs) for the built-in `SingleLink::step`, the
//! compiled expression plant's scalar step (the same model, with the built-in's
//! derived constants and with the raw physical constants), and the per-plant cost of
//! `step_lanes` (16 plants per call).
//!
//! The loops work like the rollout: trials of 60 steps, x(k+1) written into a
//! time-major trajectory and read back by the next step. One plant's trial is a chain
//! (each step waits for the previous one), so it measures latency; `step_lanes` runs
//! 16 independent chains, so it is also compared with 16 scalar plants stepped in turn
//! (throughput against throughput). Then `ilc_core::rollout` itself, and last whole
//! batches (`learn_batch`, 10,000 plants, 50 trials, the paper's gain) of the built-in
//! single link against its expression plant, without noise and with the default
//! bounds, timed in turn (median of 5 pairs, and the median of the pairs' ratios); the
//! two give the same next inputs (checked).
//!
//! Run: `cargo run --release -p ilc-expr --example expr_speed`.

use std::hint::black_box;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use ilc_core::nalgebra::DMatrix;
use ilc_core::plants::{SingleLink, SingleLinkParams};
use ilc_core::PType;
use ilc_core::{learn_batch, rollout, single_link_reference, BatchOptions, BatchSetup, Disturbance, LearningGain, Plant, LANES};
use ilc_expr::{ExpressionPlant, ExpressionPlantSpec};
use std::sync::Arc;

const N: usize = 60;
/// Trials per run: 60 x 32768 ~ 2 million steps.
const TRIALS: usize = 32_768;
const RUNS: usize = 7;

/// The single link written with the raw physical constants.
fn raw_spec(p: &SingleLinkParams) -> ExpressionPlantSpec {
    ExpressionPlantSpec::new(p.dt)
        .states(["x1", "x2"])
        .inputs(["u"])
        .parameter("n", p.n)
        .parameter("Jm", p.jm)
        .parameter("Jl", p.jl)
        .parameter("Bm", p.bm)
        .parameter("Bl", p.bl)
        .parameter("M", p.mass)
        .parameter("g", p.gravity)
        .parameter("l", p.length)
        .f(["x1 + dt*x2", "x2 + dt/(Jm + Jl/n**2)*(-(Bm + Bl/n**2)*x2 - M*g*l/n*sin(x1/n))"])
        .b([["0"], ["dt/(Jm + Jl/n**2)"]])
        .a([["1/n", "0"], ["0", "1/n"]])
}

/// A bounded, varying torque, n x 1.
fn inputs() -> Vec<f64> {
    (0..N).map(|k| 0.3 * (k as f64 * 0.08 - 2.4)).collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time(mut run: impl FnMut(), steps: usize) -> f64 {
    median(
        (0..RUNS)
            .map(|_| {
                let start = Instant::now();
                run();
                start.elapsed().as_nanos() as f64 / steps as f64
            })
            .collect(),
    )
}

/// One trial: x(k+1) = step(k, x(k), u(k)) into `traj` ((n+1) x 2, time-major).
#[inline(always)]
fn trial<P: Plant>(plant: &P, x0: [f64; 2], u: &[f64], traj: &mut [f64]) {
    traj[..2].copy_from_slice(&x0);
    for k in 0..N {
        let (done, rest) = traj.split_at_mut(2 * (k + 1));
        plant.step(k, &done[2 * k..], &u[k..k + 1], &mut rest[..2]);
    }
}

/// ns per step of one plant's trials (latency: each step waits for the previous one).
fn time_chain<P: Plant>(plant: &P) -> f64 {
    let u = inputs();
    let mut traj = vec![0.0; 2 * (N + 1)];
    time(
        || {
            for i in 0..TRIALS {
                trial(black_box(plant), [0.1 + 1e-6 * (i % 7) as f64, 0.0], &u, &mut traj);
                black_box(&mut traj);
            }
        },
        TRIALS * N,
    )
}

/// ns per plant step of LANES plants stepped in turn (throughput).
fn time_interleaved<P: Plant>(plant: &P) -> f64 {
    let u = inputs();
    let mut trajs = vec![vec![0.0; 2 * (N + 1)]; LANES];
    time(
        || {
            for _ in 0..TRIALS / LANES {
                for (l, traj) in trajs.iter_mut().enumerate() {
                    traj[0] = 0.1 + 0.01 * l as f64;
                    traj[1] = 0.0;
                }
                for k in 0..N {
                    for traj in trajs.iter_mut() {
                        let (done, rest) = traj.split_at_mut(2 * (k + 1));
                        black_box(plant).step(k, &done[2 * k..], &u[k..k + 1], &mut rest[..2]);
                    }
                }
                black_box(&mut trajs);
            }
        },
        TRIALS / LANES * LANES * N,
    )
}

/// ns per plant step of `step_lanes` (LANES plants per call).
fn time_lanes(plant: &ExpressionPlant) -> f64 {
    let u = inputs();
    let mut traj = vec![[0.0; LANES]; 2 * (N + 1)];
    time(
        || {
            for _ in 0..TRIALS / LANES {
                traj[0] = std::array::from_fn(|l| 0.1 + 0.01 * l as f64);
                traj[1] = [0.0; LANES];
                for k in 0..N {
                    let (done, rest) = traj.split_at_mut(2 * (k + 1));
                    black_box(plant).step_lanes(k, &done[2 * k..], &[[u[k]; LANES]], &mut rest[..2]);
                }
                black_box(&mut traj);
            }
        },
        TRIALS / LANES * LANES * N,
    )
}

/// ns per step of `ilc_core::rollout` (step and output, checks included).
fn time_rollout<P: Plant>(plant: &P) -> f64 {
    let u = inputs();
    let (mut x, mut y) = (vec![0.0; 2 * (N + 1)], vec![0.0; 2 * (N + 1)]);
    time(
        || {
            for _ in 0..TRIALS {
                rollout(black_box(plant), &[0.1, 0.0], &u, None, None, &mut x, &mut y).unwrap();
                black_box((&mut x, &mut y));
            }
        },
        TRIALS * N,
    )
}

/// ns per plant-step of whole batches, built-in then expression, in turn: (built-in,
/// expression, ratio), medians of 5 pairs.
fn time_batches(builtin: &SingleLink, expression: &ExpressionPlant, disturbance: Disturbance) -> Result<(f64, f64, f64), ilc_core::IlcError> {
    let (b, trials) = (10_000, 50);
    let (reference, x0) = single_link_reference(builtin, N, std::f64::consts::FRAC_PI_2)?;
    let setup = BatchSetup {
        realizations: b,
        first_realization: 0,
        reference: reference.clone(),
        x0: x0.to_vec(),
        u0: vec![0.0; N],
        law: Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0])))),
        disturbance,
    };
    let options = BatchOptions { trials, per_realization: false };
    let steps = (b * trials * N) as f64;
    let (mut tb, mut te, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..5 {
        let start = Instant::now();
        let rb = learn_batch(std::slice::from_ref(builtin), &setup, &options, &AtomicBool::new(false))?;
        let b_ns = start.elapsed().as_nanos() as f64 / steps;
        let start = Instant::now();
        let re = learn_batch(std::slice::from_ref(expression), &setup, &options, &AtomicBool::new(false))?;
        let e_ns = start.elapsed().as_nanos() as f64 / steps;
        assert_eq!(rb.next_input, re.next_input, "the expression batch differs from the built-in one");
        tb.push(b_ns);
        te.push(e_ns);
        ratio.push(e_ns / b_ns);
    }
    Ok((median(tb), median(te), median(ratio)))
}

fn main() -> Result<(), ilc_core::IlcError> {
    let params = SingleLinkParams::REPRODUCTION;
    let builtin = SingleLink::new(params)?;
    let derived = ExpressionPlant::new(&ExpressionPlantSpec::single_link(&builtin))?;
    let raw = ExpressionPlant::new(&raw_spec(&params))?;
    println!("step program, derived constants: {:?}", derived.step_program_size());
    println!("step program, raw constants:     {:?}", raw.step_program_size());

    let b = time_chain(&builtin);
    let d = time_chain(&derived);
    let r = time_chain(&raw);
    let bi = time_interleaved(&builtin);
    let di = time_interleaved(&derived);
    let ld = time_lanes(&derived);
    let lr = time_lanes(&raw);
    let rb = time_rollout(&builtin);
    let rd = time_rollout(&derived);
    println!("ns per plant step, median of {RUNS} runs of {} steps:", TRIALS * N);
    println!("one plant, trials of {N} steps (latency):");
    println!("  built-in SingleLink::step           {b:7.2}");
    println!("  expression step, derived constants  {d:7.2}  ({:.2}x built-in)", d / b);
    println!("  expression step, raw constants      {r:7.2}  ({:.2}x built-in)", r / b);
    println!("{LANES} independent plants (throughput):");
    println!("  built-in SingleLink::step           {bi:7.2}");
    println!("  expression step, derived constants  {di:7.2}  ({:.2}x built-in)", di / bi);
    println!("  step_lanes per plant, derived       {ld:7.2}  ({:.2}x built-in)", ld / bi);
    println!("  step_lanes per plant, raw           {lr:7.2}  ({:.2}x built-in)", lr / bi);
    println!("ilc_core::rollout (step + output), per step:");
    println!("  built-in SingleLink                 {rb:7.2}");
    println!("  expression plant, derived constants {rd:7.2}  ({:.2}x built-in)", rd / rb);
    println!("learn_batch, 10,000 plants, 50 trials, per plant-step (medians of 5 pairs):");
    for (what, d) in [("no noise", Disturbance::default()), ("default noise bounds", Disturbance::uniform(1e-3, 1e-4, 1e-3, 5))] {
        let (b, e, ratio) = time_batches(&builtin, &derived, d)?;
        println!("  {what:21} built-in {b:6.2}  expression {e:6.2}  ({ratio:.2}x built-in)");
    }
    Ok(())
}
