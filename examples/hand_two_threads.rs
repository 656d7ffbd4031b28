//! The hand-written baseline of `ilc reproduce --batch B --trials T --no-disturbance`:
//! a dependency-free program (std only) that runs B copies of the paper's single-link
//! learning run on two threads with the standard `sin`, and prints, per trial, the
//! largest max |e| per output over the batch. docs/performance.md times the two whole
//! processes against each other.
//!
//! `cargo run --release --example hand_two_threads -- [B] [T]` (default 10000 200).

fn main() {
    let mut args = std::env::args().skip(1);
    let plants: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(10_000);
    let trials: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(200);
    let n = 60;
    // SingleLinkParams::REPRODUCTION, Euler step of eqs. (23)-(26).
    let (gear, jm, jl, bm, bl, mass, gravity, length, dt) = (10.0_f64, 0.012, 0.5, 0.2, 2.0, 2.0, 9.81, 0.25, 0.05);
    let inv_n = 1.0 / gear;
    let dt_over_j = dt / (jm + jl / (gear * gear));
    let damping = bm + bl / (gear * gear);
    let gravity_torque = mass * gravity * length / gear;
    let step = |x: [f64; 2], u: f64| [x[0] + dt * x[1], x[1] + dt_over_j * (-damping * x[1] - gravity_torque * (x[0] * inv_n).sin()) + dt_over_j * u];
    // Reference (28), made reachable as ilc's single_link_reference does: the angle, its
    // forward difference as the rate, x_d(0) = n y_d(0).
    let final_angle = std::f64::consts::FRAC_PI_2;
    let tf = n as f64 * dt;
    let angle = |k: usize| {
        let s = k as f64 * dt / tf;
        final_angle * (3.0 * s * s - 2.0 * s * s * s)
    };
    let mut reference = vec![0.0; 2 * (n + 1)];
    for k in 0..=n {
        reference[2 * k] = angle(k);
        reference[2 * k + 1] = if k < n { (angle(k + 1) - angle(k)) / dt } else { 0.0 };
    }
    let x0 = [gear * reference[0], gear * reference[1]];
    let run = |count: usize| {
        let mut batch_max = vec![0.0_f64; 2 * trials];
        let mut e = vec![0.0; 2 * (n + 1)];
        for _ in 0..count {
            let mut u = vec![0.0; n];
            for i in 0..trials {
                let mut x = x0;
                for k in 0..=n {
                    let e0 = reference[2 * k] - x[0] * inv_n;
                    let e1 = reference[2 * k + 1] - x[1] * inv_n;
                    e[2 * k] = e0;
                    e[2 * k + 1] = e1;
                    batch_max[2 * i] = batch_max[2 * i].max(e0.abs());
                    batch_max[2 * i + 1] = batch_max[2 * i + 1].max(e1.abs());
                    if k < n {
                        x = step(x, u[k]);
                    }
                }
                for k in 0..n {
                    u[k] += 2.0 * e[2 * k + 2];
                    u[k] += 2.0 * e[2 * k + 3];
                }
            }
        }
        batch_max
    };
    let half = plants / 2;
    let (a, b) = std::thread::scope(|scope| {
        let other = scope.spawn(|| run(plants - half));
        (run(half), other.join().expect("second thread"))
    });
    for i in 0..trials {
        println!("{i} {:.3e} {:.3e}", a[2 * i].max(b[2 * i]), a[2 * i + 1].max(b[2 * i + 1]));
    }
}
