//! The single link's lane kernel for 4 lanes in AVX2 registers, hand-written with
//! `std::arch`: the same operations, in the same order, as the portable kernel
//! (single_link_lanes.rs) and trig's `sin_lanes` (no FMA), so the results are identical
//! (the test there compares them). Kept because it is measured 2.3x faster than the
//! portable loop compiled for AVX2 (8.4 against 19.6 ms for the criterion group
//! `batch_1000x50`): it interleaves four chains of four lanes in registers. The
//! portable kernel runs where AVX2 is not allowed (crate::lanes::avx2).
//!
//! The crate denies `unsafe` elsewhere; this module is allowed it (plants/mod.rs).

use super::single_link_lanes::LaneTrial;
use crate::lanes::{Kernel, LANES};
use crate::trig::in_kernel_range;
use crate::trig::{SIN_LIMIT, SIN_TINY};

/// One trial of the lane kernel in AVX2 code where [`crate::lanes::avx2`] allows it
/// (else the portable loop).
pub(super) fn trial(trial: LaneTrial<'_>) -> Option<(usize, usize)> {
    if !crate::lanes::avx2() {
        return trial.run_portable();
    }
    // SAFETY: `trial_avx2` only requires the CPU to support AVX2, which lanes::avx2()
    // checked (is_x86_feature_detected); every access in it is to the slices passed in,
    // within the lengths it reads them at (u.len() steps, LANES lanes per row).
    unsafe { trial_avx2(trial) }
}

#[target_feature(enable = "avx2")]
unsafe fn trial_avx2(trial: LaneTrial<'_>) -> Option<(usize, usize)> {
    // SAFETY: AVX2 is available (the caller checked).
    unsafe { avx2::trial_quads(trial) }
}

mod avx2 {
    //! The lane kernel for 4 lanes in AVX2 registers: the same operations, in the same
    //! order, as `trial_lanes` and `sin_lanes` (no FMA), so the results are identical.
    use super::*;
    use crate::trig::consts::*;
    use std::arch::x86_64::*;

    #[inline(always)]
    unsafe fn ld(p: &[f64; LANES], o: usize) -> __m256d {
        unsafe { _mm256_loadu_pd(p.as_ptr().add(o)) }
    }

    #[target_feature(enable = "avx2")]
    unsafe fn sin4(x: __m256d) -> __m256d {
        let c = |v: f64| _mm256_set1_pd(v);
        let shifted = _mm256_add_pd(_mm256_mul_pd(x, c(FRAC_2_PI)), c(SHIFT));
        let q = _mm256_castpd_si256(shifted);
        let k = _mm256_sub_pd(shifted, c(SHIFT));
        let r = _mm256_sub_pd(_mm256_sub_pd(_mm256_sub_pd(x, _mm256_mul_pd(k, c(P1))), _mm256_mul_pd(k, c(P2))), _mm256_mul_pd(k, c(P3)));
        let z = _mm256_mul_pd(r, r);
        // trig::poly: (c0 + z c1) + z^2 ((c2 + z c3) + z^2 (c4 + z c5))
        let z2 = _mm256_mul_pd(z, z);
        let poly = |k: &[f64; 6]| {
            let pair = |a: f64, b: f64| _mm256_add_pd(c(a), _mm256_mul_pd(z, c(b)));
            let tail = _mm256_add_pd(pair(k[2], k[3]), _mm256_mul_pd(z2, pair(k[4], k[5])));
            _mm256_add_pd(pair(k[0], k[1]), _mm256_mul_pd(z2, tail))
        };
        let sp = poly(&S);
        let sin_r = _mm256_add_pd(r, _mm256_mul_pd(_mm256_mul_pd(z, r), sp));
        let cp = poly(&C);
        let hz = _mm256_mul_pd(c(0.5), z);
        let w = _mm256_sub_pd(c(1.0), hz);
        let tail = _mm256_add_pd(_mm256_sub_pd(_mm256_sub_pd(c(1.0), w), hz), _mm256_mul_pd(z, _mm256_mul_pd(z, cp)));
        let cos_r = _mm256_add_pd(w, tail);
        let one = _mm256_set1_epi64x(1);
        let odd = _mm256_castsi256_pd(_mm256_cmpeq_epi64(_mm256_and_si256(q, one), one));
        let v = _mm256_blendv_pd(sin_r, cos_r, odd);
        let neg = _mm256_castsi256_pd(_mm256_slli_epi64(_mm256_and_si256(q, _mm256_set1_epi64x(2)), 62));
        _mm256_xor_pd(v, neg)
    }

    const Q: usize = LANES / 4;

    /// All LANES lanes as Q groups of 4, interleaved at every step so that the Q
    /// dependency chains (x1 -> sin -> x2) overlap in the pipeline.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn trial_quads(trial: LaneTrial<'_>) -> Option<(usize, usize)> {
        let LaneTrial { c, reference, gains, u, x1: x1s, x2: x2s, noisy, w, v, metrics } = trial;
        unsafe {
            let n = u.len();
            let abs_mask = _mm256_castsi256_pd(_mm256_set1_epi64x(i64::MAX));
            let zero = _mm256_setzero_pd();
            let (limit, tiny) = (_mm256_set1_pd(SIN_LIMIT), _mm256_set1_pd(SIN_TINY));
            let neg_zero = _mm256_set1_pd(-0.0);
            let mut x1: [__m256d; Q] = std::array::from_fn(|q| ld(x1s, 4 * q));
            let mut x2: [__m256d; Q] = std::array::from_fn(|q| ld(x2s, 4 * q));
            let mut max1 = [zero; Q];
            let mut max2 = [zero; Q];
            // the first k with a non-finite error (e * 0 is NaN for NaN and inf), or inf
            let mut bad_k = [_mm256_set1_pd(f64::INFINITY); Q];
            for k in 0..=n {
                let (r1, r2) = (_mm256_set1_pd(reference[2 * k]), _mm256_set1_pd(reference[2 * k + 1]));
                let kf = _mm256_set1_pd(k as f64);
                let mut arg = [zero; Q];
                let mut e1 = [zero; Q];
                let mut e2 = [zero; Q];
                for q in 0..Q {
                    let o = 4 * q;
                    let inv_n = ld(&c.inv_n, o);
                    arg[q] = _mm256_mul_pd(x1[q], inv_n);
                    let mut y1 = arg[q];
                    let mut y2 = _mm256_mul_pd(x2[q], inv_n);
                    if noisy {
                        y1 = _mm256_add_pd(y1, ld(&v[k][0], o));
                        y2 = _mm256_add_pd(y2, ld(&v[k][1], o));
                    }
                    e1[q] = _mm256_sub_pd(r1, y1);
                    e2[q] = _mm256_sub_pd(r2, y2);
                    max1[q] = _mm256_max_pd(_mm256_and_pd(e1[q], abs_mask), max1[q]);
                    max2[q] = _mm256_max_pd(_mm256_and_pd(e2[q], abs_mask), max2[q]);
                    let probe = _mm256_add_pd(_mm256_mul_pd(e1[q], zero), _mm256_mul_pd(e2[q], zero));
                    let is_bad = _mm256_cmp_pd::<_CMP_UNORD_Q>(probe, probe);
                    bad_k[q] = _mm256_blendv_pd(bad_k[q], _mm256_min_pd(bad_k[q], kf), is_bad);
                }
                if k > 0 {
                    let g = gains[k - 1];
                    let (g0, g1) = (_mm256_set1_pd(g[0]), _mm256_set1_pd(g[1]));
                    for q in 0..Q {
                        let p = u[k - 1].as_mut_ptr().add(4 * q);
                        let un = _mm256_add_pd(_mm256_add_pd(_mm256_loadu_pd(p), _mm256_mul_pd(g0, e1[q])), _mm256_mul_pd(g1, e2[q]));
                        _mm256_storeu_pd(p, un);
                    }
                }
                if k == n {
                    break;
                }
                let mut all_in_range = true;
                let mut s = [zero; Q];
                for q in 0..Q {
                    s[q] = sin4(arg[q]);
                    let a = _mm256_and_pd(arg[q], abs_mask);
                    let in_range = _mm256_and_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(a, limit), _mm256_cmp_pd::<_CMP_GE_OQ>(a, tiny));
                    all_in_range &= _mm256_movemask_pd(in_range) == 0b1111;
                }
                if !all_in_range {
                    for q in 0..Q {
                        let mut a = [0.0; 4];
                        let mut sv = [0.0; 4];
                        _mm256_storeu_pd(a.as_mut_ptr(), arg[q]);
                        _mm256_storeu_pd(sv.as_mut_ptr(), s[q]);
                        for l in 0..4 {
                            if !in_kernel_range(a[l]) {
                                sv[l] = a[l].sin();
                            }
                        }
                        s[q] = _mm256_loadu_pd(sv.as_ptr());
                    }
                }
                for q in 0..Q {
                    let o = 4 * q;
                    let (dt, dtj, damp, gt) = (ld(&c.dt, o), ld(&c.dt_over_j, o), ld(&c.damping, o), ld(&c.gravity_torque, o));
                    let uk = _mm256_loadu_pd(u[k].as_ptr().add(o));
                    let (a, b) = (x1[q], x2[q]);
                    x1[q] = _mm256_add_pd(a, _mm256_mul_pd(dt, b));
                    let inner = _mm256_sub_pd(_mm256_mul_pd(_mm256_xor_pd(damp, neg_zero), b), _mm256_mul_pd(gt, s[q]));
                    x2[q] = _mm256_add_pd(_mm256_add_pd(b, _mm256_mul_pd(dtj, inner)), _mm256_mul_pd(dtj, uk));
                    if noisy {
                        x1[q] = _mm256_add_pd(x1[q], ld(&w[k][0], o));
                        x2[q] = _mm256_add_pd(x2[q], ld(&w[k][1], o));
                    }
                }
            }
            let mut bk = [0.0; LANES];
            for q in 0..Q {
                let o = 4 * q;
                _mm256_storeu_pd(x1s.as_mut_ptr().add(o), x1[q]);
                _mm256_storeu_pd(x2s.as_mut_ptr().add(o), x2[q]);
                _mm256_storeu_pd(metrics.as_mut_ptr().add(o), max1[q]);
                _mm256_storeu_pd(metrics.as_mut_ptr().add(LANES + o), max2[q]);
                _mm256_storeu_pd(bk.as_mut_ptr().add(o), bad_k[q]);
            }
            (0..LANES).find(|&l| bk[l].is_finite()).map(|l| (l, bk[l] as usize))
        }
    }
}
