//! Batches of expression plants in lane groups ([`ilc_core::lane_group`]): [`LANES`]
//! realizations per lane program call, or per fused AVX2 trial where there is one.

use std::sync::atomic::Ordering;

use ilc_core::lane_group::{mark_non_finite, GroupOutput, LaneBatch, LaneGroup};
use ilc_core::lanes::LANES;
use ilc_core::{by_shape, known_dim, IlcError, Plant, Signal};

use crate::{ExpressionPlant, FusedTrial};

/// `plant` as an expression plant: every [`LaneBatch`] the core hands to this crate's
/// kernel is one (checked by [`LaneBatch::shares_lanes_with`]).
fn expression(plant: &dyn LaneBatch) -> Option<&ExpressionPlant> {
    (plant as &dyn std::any::Any).downcast_ref::<ExpressionPlant>()
}

impl LaneBatch for ExpressionPlant {
    /// The same expressions, names and dt (parameter values may differ): the same
    /// programs.
    fn shares_lanes_with(&self, other: &dyn LaneBatch) -> bool {
        let Some(other) = expression(other) else { return false };
        let (a, b) = (self.spec(), other.spec());
        (&a.states, &a.inputs, &a.f, &a.b, &a.a) == (&b.states, &b.inputs, &b.f, &b.b, &b.a)
            && a.dt == b.dt
            && a.parameters.iter().map(|p| &p.0).eq(b.parameters.iter().map(|p| &p.0))
    }

    fn learn_group(&self, lanes: &[&dyn LaneBatch; LANES], group: &LaneGroup<'_>) -> Result<GroupOutput, IlcError> {
        let mut of_lanes = [self; LANES];
        for (slot, lane) in of_lanes.iter_mut().zip(lanes) {
            *slot = expression(*lane).ok_or_else(|| IlcError::InvalidParameter {
                what: "plants",
                message: "a lane group of expression plants was given another plant (a bug in the caller's LaneBatch)".into(),
            })?;
        }
        by_shape!((self.state_dim(), self.input_dim(), self.output_dim()), expression_group(self, &of_lanes, group, true))
    }
}

/// [`LANES`] realizations of an expression plant side by side: the same operations, in
/// the same order, as the engine's per-step form of law (3) on one realization (the
/// programs' lanes give the scalar bits), so the numbers are those of single runs. With
/// `fused`, a trial runs as one AVX2 function of `kernel_of`'s (a plant with the same
/// expressions) where there is one ([`FusedTrial`]), else step by step.
fn expression_group<const P_: usize, const R_: usize, const M_: usize>(
    kernel_of: &ExpressionPlant,
    lanes_of: &[&ExpressionPlant; LANES],
    group: &LaneGroup<'_>,
    fused: bool,
) -> Result<GroupOutput, IlcError> {
    let LaneGroup { reference, x0, disturbance: d, count, trials: t, horizon: n, cancel, .. } = *group;
    let first = lanes_of[0];
    // P_, R_, M_: the dimensions of a `by_shape` copy.
    let (p, r, m) = (known_dim(P_, first.state_dim()), known_dim(R_, first.input_dim()), known_dim(M_, first.output_dim()));
    let values: Vec<[f64; LANES]> = (0..first.spec().parameters.len()).map(|i| std::array::from_fn(|l| lanes_of[l].spec().parameters[i].1)).collect();
    let lanes = first.lanes(&values)?;
    let seeds: Vec<u64> = (0..LANES).map(|l| group.seed(l)).collect();
    // u(k), time-major, r rows of lanes per step
    let mut u: Vec<[f64; LANES]> = (0..n * r).map(|i| std::array::from_fn(|l| group.first_input(l, n * r)[i])).collect();
    let (mut x, mut next, mut y) = (vec![[0.0; LANES]; p], vec![[0.0; LANES]; p], vec![[0.0; LANES]; m]);
    let (mut w, mut v, mut e0) = (vec![0.0; n * p], vec![0.0; (n + 1) * m], vec![0.0; p]);
    let mut wl = vec![[0.0; LANES]; n * p];
    let mut vl = vec![[0.0; LANES]; (n + 1) * m];
    let (mut has_w, mut has_v) = (false, false);
    let mut metrics = group.metrics(m);
    let mut fused = fused.then(|| FusedTrial::new(group.gains.to_vec(), first.dt(), n, p, r, m));
    // Nothing to draw: the noise streams are not run (their fills would say "none").
    let quiet = d.is_zero();
    let mut max_abs = vec![[0.0_f64; LANES]; m];
    for i in 0..t {
        if cancel.load(Ordering::Relaxed) {
            return Err(IlcError::Interrupted { completed: i });
        }
        for (j, xj) in x.iter_mut().enumerate() {
            *xj = [x0[j]; LANES];
        }
        for l in (0..LANES).filter(|_| !quiet) {
            if let Some(err) = d.fill(Signal::InitialState, seeds[l], i, p, &mut e0) {
                for (xj, ej) in x.iter_mut().zip(err) {
                    xj[l] += ej;
                }
            }
            has_w = d.fill(Signal::State, seeds[l], i, p, &mut w).is_some();
            has_v = d.fill(Signal::Output, seeds[l], i, m, &mut v).is_some();
            if has_w {
                for (slot, value) in wl.iter_mut().zip(&w) {
                    slot[l] = *value;
                }
            }
            if has_v {
                for (slot, value) in vl.iter_mut().zip(&v) {
                    slot[l] = *value;
                }
            }
        }
        max_abs.fill([0.0; LANES]);
        // The first step of each lane with a non-finite error or next input.
        let mut bad: [Option<usize>; LANES] = [None; LANES];
        // The batch's first plant's kernel serves every group: the expressions, hence
        // the programs, are the same (shares_lanes_with), and a kernel is compiled once
        // per plant object, so a batch of distinct objects compiles one.
        let done =
            fused.as_mut().is_some_and(|f| f.run(kernel_of, &lanes, (has_w, has_v), &x, &mut u, (&wl, &vl), reference, &mut max_abs, &mut bad));
        for k in (0..=n).filter(|_| !done) {
            if k > 0 {
                lanes.step_lanes(k - 1, &x, &u[(k - 1) * r..k * r], &mut next);
                if has_w {
                    for (xj, wj) in next.iter_mut().zip(&wl[(k - 1) * p..k * p]) {
                        for l in 0..LANES {
                            xj[l] += wj[l];
                        }
                    }
                }
                std::mem::swap(&mut x, &mut next);
            }
            lanes.output_lanes(k, &x, &mut y);
            if has_v {
                for (yj, vj) in y.iter_mut().zip(&vl[k * m..(k + 1) * m]) {
                    for l in 0..LANES {
                        yj[l] += vj[l];
                    }
                }
            }
            // e(k) = y_d(k) - y(k) into y, its max per output; then law (3) for u(k-1).
            // Lanes are checked together, one by one only when one failed.
            let mut finite = true;
            for (j, yj) in y.iter_mut().enumerate() {
                let target = reference[k * m + j];
                for l in 0..LANES {
                    let e = target - yj[l];
                    yj[l] = e;
                    finite &= e.is_finite();
                    // `a > m`: f64::max's value for everything but NaN, which fails the check
                    let a = e.abs();
                    max_abs[j][l] = if a > max_abs[j][l] { a } else { max_abs[j][l] };
                }
            }
            if !finite {
                mark_non_finite(&mut bad, &y, k);
            }
            if k > 0 {
                let gain = group.gain(k - 1, r * m);
                let uk = &mut u[(k - 1) * r..k * r];
                let mut finite = true;
                for (j, ej) in y.iter().enumerate() {
                    for (ii, ui) in uk.iter_mut().enumerate() {
                        for l in 0..LANES {
                            ui[l] += gain[ii + j * r] * ej[l];
                            finite &= ui[l].is_finite();
                        }
                    }
                }
                if !finite {
                    mark_non_finite(&mut bad, uk, k - 1);
                }
            }
        }
        if let Some((l, step)) = (0..count).find_map(|l| bad[l].map(|step| (l, step))) {
            return Err(group.divergence(l, i, step, "the output or the next input"));
        }
        for (j, lanes_of_output) in max_abs.iter().enumerate() {
            metrics.record(i, j, lanes_of_output);
        }
    }
    Ok(metrics.finish(&u))
}

// The comparison of the fused trials with the step-by-step path: only where the
// fused trials exist.
#[cfg(all(test, feature = "avx2-trials", target_arch = "x86_64", unix))]
mod tests {
    use super::*;
    use ilc_core::SplitMix64;
    use std::sync::atomic::AtomicBool;

    /// Random expressions over `vars`, of every operation and function.
    fn expression(rng: &mut SplitMix64, vars: &[String], depth: usize) -> String {
        let mut pick = |n: usize| (rng.next_u64() % n as u64) as usize;
        if depth == 0 || pick(4) == 0 {
            let literals = ["0.5", "-1.5", "0", "3", "a", "b", "k", "t"];
            let i = pick(vars.len() + literals.len());
            return if i < vars.len() { vars[i].clone() } else { literals[i - vars.len()].to_string() };
        }
        let kind = pick(7);
        let f = ["sin", "cos", "sqrt", "abs", "sin", "cos", "exp", "log", "tan", "tanh"][pick(10)];
        let g = ["min", "max", "atan2", "pow"][pick(4)];
        let op = ["+", "-", "*", "/", "*", "**"][pick(6)];
        let a = expression(rng, vars, depth - 1);
        let b = expression(rng, vars, depth - 1);
        match kind {
            0 => format!("-{a}"),
            1 | 2 => format!("{f}({a})"),
            3 => format!("{g}({a}, {b})"),
            _ => format!("({a} {op} {b})"),
        }
    }

    /// The fused AVX2 trials give the step-by-step path's bits: next inputs, metrics
    /// and the errors of diverging lanes, on random plants (1 to 3 states, 1 to 2 inputs
    /// and outputs, and 40 with 4 to 6 states and deeper expressions, which spill;
    /// per-lane parameters, every noise combination, constant and
    /// time-varying gains), and on a plant whose sin arguments leave the kernel's range
    /// (those trials run step by step).
    #[test]
    fn fused_trials_equal_the_step_by_step_path_bit_for_bit() {
        use crate::ExpressionPlantSpec;
        use ilc_core::{Disturbance, LearningGain};
        if !ilc_core::lanes::avx2() {
            eprintln!("skipped: fused_trials_equal_the_step_by_step_path_bit_for_bit (no AVX2, or ILC_PORTABLE=1)");
            return;
        }
        let mut rng = SplitMix64::new(11);
        let (mut fused, mut diverged, mut cases) = (0, 0, 0);
        for case in 0..240 {
            let mut pick = |n: usize| (rng.next_u64() % n as u64) as usize;
            // the last 40: larger plants, whose bodies spill registers to the stack
            let large = case >= 200;
            let (p, r, m) = if large { (4 + pick(3), 1 + pick(3), 1 + pick(3)) } else { (1 + pick(3), 1 + pick(2), 1 + pick(2)) };
            let noise = pick(4);
            let time_varying = pick(2) == 0;
            let states: Vec<String> = (0..p).map(|j| format!("x{j}")).collect();
            let inputs: Vec<String> = (0..r).map(|j| format!("u{j}")).collect();
            let mut f: Vec<String> = (0..p).map(|j| format!("x{j} + 0.1*{}", expression(&mut rng, &states, if large { 5 } else { 3 }))).collect();
            let mut b: Vec<Vec<String>> = (0..p).map(|_| (0..r).map(|_| expression(&mut rng, &states, 1)).collect()).collect();
            let a: Vec<Vec<String>> = (0..m).map(|_| (0..p).map(|_| expression(&mut rng, &[], 1)).collect()).collect();
            if case == 0 {
                // sin arguments of 1e5 and more: outside the lane kernel's range
                f[0] = "x0 + 0.01*sin(1e6*x0 + 2e5)".into();
                b[0][0] = "1".into();
            }
            let spec = ExpressionPlantSpec::new(0.05)
                .states(states.clone())
                .inputs(inputs)
                .parameter("a", 0.7)
                .parameter("b", -1.3)
                .f(f.clone())
                .b(b.clone())
                .a(a.clone());
            let plant = ExpressionPlant::new(&spec).unwrap_or_else(|e| panic!("case {case}: {e}"));
            let plants: Vec<ExpressionPlant> = (0..19)
                .map(|l| {
                    let mut one = plant.clone();
                    one.set_parameters(&[0.7 + 0.01 * l as f64, -1.3 - 0.02 * l as f64]).expect("finite");
                    one
                })
                .collect();
            let n = 9;
            let mut value = |scale: f64| (rng.next_f64() - 0.5) * scale;
            // case 1: gains so large that a finite error makes the next input infinite
            let scale = if case == 1 { 1e306 } else { 1.0 };
            let gain = |value: &mut dyn FnMut(f64) -> f64| ilc_core::nalgebra::DMatrix::from_fn(r, m, |_, _| value(1.0) * scale);
            // drawn in this order: reference, x0, u0, gain
            let reference: Vec<f64> = (0..(n + 1) * m).map(|_| value(2.0)).collect();
            let x0: Vec<f64> = (0..p).map(|_| value(1.0)).collect();
            let u0: Vec<f64> = (0..19 * n * r).map(|_| value(0.5)).collect();
            let gain = if time_varying {
                LearningGain::TimeVarying((0..n).map(|_| gain(&mut value)).collect())
            } else {
                LearningGain::Constant(gain(&mut value))
            };
            let disturbance = Disturbance::uniform(if noise & 1 == 1 { 1e-2 } else { 0.0 }, if noise & 2 == 2 { 1e-2 } else { 0.0 }, 1e-2, case);
            let gains: Vec<f64> = (0..n).flat_map(|k| gain.at(k).as_slice().to_vec()).collect();
            assert!(plants.iter().all(|other| plants[0].shares_lanes_with(other)));
            cases += 1;
            if plant.trial_kernel(noise & 1 == 1, noise & 2 == 2).is_some() {
                fused += 1;
            }
            let cancel = AtomicBool::new(false);
            for start in [0, 16] {
                let count = LANES.min(19 - start);
                let group = LaneGroup {
                    reference: &reference,
                    x0: &x0,
                    u0: &u0,
                    disturbance: &disturbance,
                    first_realization: 4,
                    gains: &gains,
                    start,
                    count,
                    trials: 6,
                    horizon: n,
                    per_realization: true,
                    cancel: &cancel,
                };
                let lanes: [&ExpressionPlant; LANES] = std::array::from_fn(|l| &plants[group.realization(l)]);
                let by_steps = expression_group::<0, 0, 0>(&plants[0], &lanes, &group, false);
                let at_once = expression_group::<0, 0, 0>(&plants[0], &lanes, &group, true);
                let what = format!("case {case}: f {f:?}, B {b:?}, A {a:?}, noise {noise}, group at {start}");
                match (by_steps, at_once) {
                    (Ok(s), Ok(o)) => {
                        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                        assert_eq!(bits(&s.inputs), bits(&o.inputs), "{what}: next inputs");
                        assert_eq!(bits(&s.per), bits(&o.per), "{what}: max |e|");
                        assert_eq!(bits(&s.max), bits(&o.max), "{what}: group max |e|");
                    }
                    (Err(s), Err(o)) => {
                        assert_eq!(s, o, "{what}");
                        diverged += 1;
                    }
                    (s, o) => panic!("{what}: step by step {:?}, fused {:?}", s.err(), o.err()),
                }
            }
        }
        eprintln!("{cases} plants, {fused} with a fused trial, {diverged} diverging groups");
        // a comparison of two paths, not of one with itself; and diverging lanes seen
        assert!(cases >= 200 && fused == cases && diverged >= 10, "{cases} {fused} {diverged}");
    }
}
