//! The single link's lane kernel: one trial of law (3) for [`LANES`] realizations side
//! by side, which the batch runs for groups of single links. The arithmetic is that of
//! [`SingleLink`]'s step and output and of law (3), in the same order, lane by lane, and
//! its `sin` is [`crate::trig`]'s, so each lane is the single run of its plant and draws,
//! bit for bit. The loops vectorise across lanes; where AVX2 is allowed the
//! hand-written AVX2 form of the same kernel runs instead (single_link_avx2.rs).

use super::single_link::euler_step;
use super::SingleLink;
use crate::lanes::{Kernel, LANES};
use crate::trig::sin_lanes;

/// Per-lane constants of the single link, in the order its step uses them.
pub(crate) struct LinkLanes {
    pub(super) inv_n: [f64; LANES],
    pub(super) dt: [f64; LANES],
    pub(super) dt_over_j: [f64; LANES],
    pub(super) damping: [f64; LANES],
    pub(super) gravity_torque: [f64; LANES],
}

impl LinkLanes {
    /// The constants of `link(l)` in lane l.
    pub(crate) fn new<'a>(link: impl Fn(usize) -> &'a SingleLink) -> LinkLanes {
        let c: [(f64, f64, f64, f64, f64); LANES] = std::array::from_fn(|l| link(l).step_constants());
        LinkLanes { inv_n: c.map(|c| c.0), dt: c.map(|c| c.1), dt_over_j: c.map(|c| c.2), damping: c.map(|c| c.3), gravity_torque: c.map(|c| c.4) }
    }
}

/// One trial of a lane group: the plants' constants, y_d, L(k) = [l1, l2] per step, the
/// inputs (updated in place to u_{i+1}), x(0) (left at x(n)), the draws w, v (read if
/// `noisy`), and `metrics` (2 x LANES: max |e| per output, then lane).
pub(crate) struct LaneTrial<'a> {
    pub c: &'a LinkLanes,
    pub reference: &'a [f64],
    pub gains: &'a [[f64; 2]],
    pub u: &'a mut [[f64; LANES]],
    pub x1: &'a mut [f64; LANES],
    pub x2: &'a mut [f64; LANES],
    pub noisy: bool,
    pub w: &'a [[[f64; LANES]; 2]],
    pub v: &'a [[[f64; LANES]; 2]],
    pub metrics: &'a mut [f64],
}

impl LaneTrial<'_> {
    /// Runs the trial on the best instruction set available: the hand-written AVX2
    /// kernel where AVX2 is allowed, else the portable loop. Returns the first
    /// (lane, k) with a non-finite error, if any.
    pub(crate) fn run(self) -> Option<(usize, usize)> {
        #[cfg(target_arch = "x86_64")]
        if crate::lanes::avx2() {
            return super::single_link_avx2::trial(self);
        }
        trial_lanes(self)
    }
}

impl Kernel for LaneTrial<'_> {
    type Output = Option<(usize, usize)>;

    #[inline(always)]
    fn run_portable(self) -> Option<(usize, usize)> {
        trial_lanes(self)
    }
}

/// One trial for LANES realizations, fused: output, error and law (3) for u(k-1) at
/// each k, then the step. The arithmetic is that of `SingleLink::step`, `output` and
/// `update`, in the same order, lane by lane. Returns the first (lane, k) with a
/// non-finite error, if any.
#[inline(always)]
fn trial_lanes(trial: LaneTrial<'_>) -> Option<(usize, usize)> {
    let LaneTrial { c, reference, gains, u, x1, x2, noisy, w, v, metrics } = trial;
    let n = u.len();
    let mut max1 = [0.0_f64; LANES];
    let mut max2 = [0.0_f64; LANES];
    let mut bad_k = [usize::MAX; LANES];
    let mut s = [0.0; LANES];
    let mut arg = [0.0; LANES];
    for k in 0..=n {
        let (r1, r2) = (reference[2 * k], reference[2 * k + 1]);
        let mut e1 = [0.0; LANES];
        let mut e2 = [0.0; LANES];
        for l in 0..LANES {
            arg[l] = x1[l] * c.inv_n[l];
            let mut y1 = arg[l];
            let mut y2 = x2[l] * c.inv_n[l];
            if noisy {
                y1 += v[k][0][l];
                y2 += v[k][1][l];
            }
            e1[l] = r1 - y1;
            e2[l] = r2 - y2;
            max1[l] = max1[l].max(e1[l].abs());
            max2[l] = max2[l].max(e2[l].abs());
            if !(e1[l].is_finite() && e2[l].is_finite()) && bad_k[l] == usize::MAX {
                bad_k[l] = k;
            }
        }
        if k > 0 {
            let g = gains[k - 1];
            let uk = &mut u[k - 1];
            for l in 0..LANES {
                uk[l] = (uk[l] + g[0] * e1[l]) + g[1] * e2[l];
            }
        }
        if k == n {
            break;
        }
        sin_lanes(&arg, &mut s);
        let uk = &u[k];
        for l in 0..LANES {
            [x1[l], x2[l]] = euler_step((c.dt[l], c.dt_over_j[l], c.damping[l], c.gravity_torque[l]), [x1[l], x2[l]], s[l], uk[l]);
            if noisy {
                x1[l] += w[k][0][l];
                x2[l] += w[k][1][l];
            }
        }
    }
    metrics[..LANES].copy_from_slice(&max1);
    metrics[LANES..2 * LANES].copy_from_slice(&max2);
    (0..LANES).find(|&l| bad_k[l] != usize::MAX).map(|l| (l, bad_k[l]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::SplitMix64;

    /// The AVX2 kernel and the portable one give the same bits.
    #[test]
    fn avx2_kernel_equals_portable_kernel() {
        if !crate::lanes::avx2() {
            eprintln!("skipped: avx2_kernel_equals_portable_kernel (no AVX2, or ILC_PORTABLE=1)");
            return;
        }
        let mut rng = SplitMix64::new(3);
        let mut f = |scale: f64| (rng.next_f64() - 0.5) * scale;
        for noisy in [false, true] {
            let lanes = LinkLanes {
                inv_n: std::array::from_fn(|_| 1.0 / (5.0 + f(4.0))),
                dt: std::array::from_fn(|_| 0.05 + f(0.02)),
                dt_over_j: std::array::from_fn(|_| 3.0 + f(1.0)),
                damping: std::array::from_fn(|_| 0.2 + f(0.1)),
                gravity_torque: std::array::from_fn(|_| 0.5 + f(0.5)),
            };
            let n = 40;
            let reference: Vec<f64> = (0..2 * (n + 1)).map(|_| f(3.0)).collect();
            let gains: Vec<[f64; 2]> = (0..n).map(|_| [f(4.0), f(4.0)]).collect();
            let u0: Vec<[f64; LANES]> = (0..n).map(|_| std::array::from_fn(|_| f(2.0))).collect();
            let w: Vec<[[f64; LANES]; 2]> = (0..n).map(|_| [std::array::from_fn(|_| f(1e-2)), std::array::from_fn(|_| f(1e-2))]).collect();
            let v: Vec<[[f64; LANES]; 2]> = (0..=n).map(|_| [std::array::from_fn(|_| f(1e-2)), std::array::from_fn(|_| f(1e-2))]).collect();
            let x1: [f64; LANES] = std::array::from_fn(|_| f(20.0));
            let x2: [f64; LANES] = std::array::from_fn(|_| f(2.0));
            let (mut ua, mut ub) = (u0.clone(), u0);
            let (mut x1a, mut x2a, mut x1b, mut x2b) = (x1, x2, x1, x2);
            let (mut ma, mut mb) = (vec![0.0; 2 * LANES], vec![0.0; 2 * LANES]);
            for _ in 0..5 {
                let (c, reference, gains, w, v) = (&lanes, &reference[..], &gains[..], &w[..], &v[..]);
                let ra = LaneTrial { c, reference, gains, u: &mut ua, x1: &mut x1a, x2: &mut x2a, noisy, w, v, metrics: &mut ma }.run_portable();
                let rb = LaneTrial { c, reference, gains, u: &mut ub, x1: &mut x1b, x2: &mut x2b, noisy, w, v, metrics: &mut mb }.run();
                assert_eq!(ra, rb);
                assert_eq!(ma, mb);
                assert_eq!(ua, ub);
                assert_eq!((x1a, x2a), (x1b, x2b));
            }
        }
    }
}
