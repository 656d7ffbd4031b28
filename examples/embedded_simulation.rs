//! Embedding the core in a larger simulation: a factory cell whose single-link arm
//! (the paper's plant, eqs. 21-26) repeats one pick-and-place move every shift.
//!
//! The simulator owns the loop. Each shift it
//! 1. builds that shift's disturbances: a slowly growing load torque from gripper wear
//!    (the same along the move every shift, so learning can cancel it), plus fresh
//!    random state and sensor noise from its own `SplitMix64` stream;
//! 2. runs one trial with `ilc_core::rollout`;
//! 3. books its own state: energy sum(u^2) dt, a first-order motor temperature, and
//!    whether the part is placed within tolerance;
//! 4. applies law (3) with `ilc_core::update` for the next shift.
//!
//! Run: `cargo run --release --example embedded_simulation`. Exits non-zero if learning
//! did not bring the placement error within tolerance.

use std::f64::consts::PI;
use std::process::ExitCode;

use ilc_core::nalgebra::DMatrix;
use ilc_core::plants::{SingleLink, SingleLinkParams};
use ilc_core::{condition_rho, rollout, single_link_reference, update, IlcError, LearningGain, SplitMix64};

const STEPS: usize = 60; // 3 s move at 50 ms
const SHIFTS: usize = 40;
const TOLERANCE_DEG: f64 = 0.25; // placement tolerance on the link angle
const AMBIENT_C: f64 = 25.0;

/// The cell's own state, beyond the arm.
struct Cell {
    rng: SplitMix64,
    motor_temp_c: f64,
    peak_temp_c: f64,
    total_energy: f64,
    good_parts: usize,
}

impl Cell {
    /// Gripper wear: an extra load torque at the link that grows over the shifts
    /// (N m at the motor side after the gear).
    fn load_torque(shift: usize) -> f64 {
        0.05 * (1.0 - (-(shift as f64) / 8.0).exp())
    }

    /// One shift's disturbances w ((n) x 2) and v ((n+1) x 2).
    fn disturbances(&mut self, shift: usize, plant: &SingleLink, reference: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let p = plant.params();
        let dt_over_j = p.dt / plant.inertia();
        let mut w = vec![0.0; 2 * STEPS];
        let mut v = vec![0.0; 2 * (STEPS + 1)];
        for k in 0..STEPS {
            self.rng.fill_ball(2e-4, &mut w[2 * k..2 * k + 2]);
            // The load acts against gravity's direction along the planned path.
            w[2 * k + 1] -= dt_over_j * Self::load_torque(shift) * reference[2 * k].sin();
        }
        for k in 0..=STEPS {
            self.rng.fill_ball(1e-4, &mut v[2 * k..2 * k + 2]);
        }
        (w, v)
    }

    /// First-order thermal model of the motor, one step per shift: heated by the copper
    /// losses (proportional to the torque squared, i.e. to `energy`), cooling towards
    /// ambient between shifts.
    fn heat(&mut self, energy: f64) {
        const RETAINED: f64 = 0.8; // share of the excess temperature left after a shift
        const HEATING: f64 = 1.0; // deg C per N^2 m^2 s
        self.motor_temp_c = AMBIENT_C + RETAINED * (self.motor_temp_c - AMBIENT_C) + HEATING * energy;
    }
}

fn run() -> Result<ExitCode, IlcError> {
    let plant = SingleLink::new(SingleLinkParams::REPRODUCTION)?;
    let dt = plant.params().dt;
    let (reference, x0) = single_link_reference(&plant, STEPS, PI / 2.0)?;
    let gain = LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0]));
    let report = condition_rho(&plant, &gain, &vec![0.0; 2 * STEPS], STEPS)?;
    println!("cell: single link, {STEPS} steps of {dt} s, L = [2, 2], rho = {:.4} (exact: {})", report.rho, report.exact);

    let mut cell = Cell { rng: SplitMix64::new(2024), motor_temp_c: AMBIENT_C, peak_temp_c: AMBIENT_C, total_energy: 0.0, good_parts: 0 };
    let mut u = vec![0.0; STEPS];
    let mut x = vec![0.0; 2 * (STEPS + 1)];
    let mut y = vec![0.0; 2 * (STEPS + 1)];
    let mut e = vec![0.0; 2 * (STEPS + 1)];
    let mut errors_deg = Vec::with_capacity(SHIFTS);

    println!("shift  load[Nm]  max|angle err|[deg]  energy[N^2 m^2 s]  motor[C]  part");
    for shift in 0..SHIFTS {
        let (w, v) = cell.disturbances(shift, &plant, &reference);
        rollout(&plant, &x0, &u, Some(&w), Some(&v), &mut x, &mut y)?;
        for (ek, (yd, yk)) in e.iter_mut().zip(reference.iter().zip(&y)) {
            *ek = yd - yk;
        }
        let max_angle_deg = e.iter().step_by(2).map(|a| a.abs()).fold(0.0, f64::max).to_degrees();
        let energy: f64 = u.iter().map(|uk| uk * uk * dt).sum();
        cell.total_energy += energy;
        cell.heat(energy);
        cell.peak_temp_c = cell.peak_temp_c.max(cell.motor_temp_c);
        let good = max_angle_deg < TOLERANCE_DEG;
        cell.good_parts += usize::from(good);
        errors_deg.push(max_angle_deg);
        println!(
            "{shift:5}  {:8.4}  {max_angle_deg:19.5}  {energy:17.4}  {:8.2}  {}",
            Cell::load_torque(shift),
            cell.motor_temp_c,
            if good { "ok" } else { "reject" }
        );
        update(&gain, &mut u, &e)?;
    }

    let first = errors_deg[0];
    let last_five = errors_deg[SHIFTS - 5..].iter().copied().fold(0.0, f64::max);
    println!(
        "summary: {} of {SHIFTS} parts within {TOLERANCE_DEG} deg; energy {:.3} N^2 m^2 s; peak motor {:.1} C; \
         error {first:.3} deg -> {last_five:.5} deg (worst of the last 5 shifts)",
        cell.good_parts, cell.total_energy, cell.peak_temp_c
    );
    if last_five < TOLERANCE_DEG && last_five < first / 100.0 {
        Ok(ExitCode::SUCCESS)
    } else {
        eprintln!("FAILED: learning did not bring the placement error within tolerance");
        Ok(ExitCode::FAILURE)
    }
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(err) => {
            eprintln!("FAILED: {err}");
            ExitCode::FAILURE
        }
    }
}
