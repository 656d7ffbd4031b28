//! The `sin` and `cos` of the plants' steps: Cody-Waite reduction by pi/2 in three parts
//! (exact products for |x| < 2^20 pi/2) and fdlibm's minimax kernels for sin and cos on
//! [-pi/4, pi/4], within about an ulp of the C library's `sin` (the worst of 320,000
//! draws in tests/core_batch.rs: 1.04 ulp), which is used outside
//! [`in_kernel_range`]: |x| >= 1e5, NaN and inf, and |x| < 2^-26, where sin x = x (the
//! kernel would lose the sign of -0).
//!
//! One definition for every evaluator: the reduction and the kernels are written once,
//! over [`Arith`] (`reduce_with`, `sin_kernel_with`, `cos_kernel_with`), and the scalar
//! [`sin`] (single runs), [`sin_lanes`] (lane kernels, branch-free so that it
//! vectorises, compiled for AVX2 too) and the expression plants' generated code
//! (Cranelift and the AVX2 encoder, which instantiate them as emitters) perform the
//! same operations in the same order, so a single run and any realization of a batch
//! agree bit for bit. The scalar form is inlined: no call into the C library in a
//! single-link step.

/// Arguments at or beyond this magnitude go to the C library's `sin`.
pub const SIN_LIMIT: f64 = 1e5;
/// Arguments below this magnitude (2^-26) go to the C library's `sin`, which returns x.
pub const SIN_TINY: f64 = 1.0 / 67_108_864.0;

/// Whether the kernels here evaluate `x` (else the C library does).
#[inline(always)]
pub fn in_kernel_range(x: f64) -> bool {
    let a = x.abs();
    (SIN_TINY..SIN_LIMIT).contains(&a)
}

/// fdlibm's constants, as printed there.
#[allow(clippy::approx_constant, clippy::excessive_precision)]
pub mod consts {
    pub const FRAC_2_PI: f64 = 6.36619772367581382433e-01;
    /// 1.5 * 2^52: adding it rounds to an integer, whose low bits are the quadrant.
    pub const SHIFT: f64 = 6755399441055744.0;
    /// pi/2 = P1 + P2 + P3: the first 33 bits, the next 33, the rest.
    pub const P1: f64 = 1.57079632673412561417e+00;
    pub const P2: f64 = 6.07710050630396597660e-11;
    pub const P3: f64 = 2.02226624871116645580e-21;
    /// sin r = r + r^3 (S1 + z (S2 + ... )), z = r^2.
    pub const S: [f64; 6] = [
        -1.66666666666666324348e-01,
        8.33333333332248946124e-03,
        -1.98412698298579493134e-04,
        2.75573137070700676789e-06,
        -2.50507602534068634195e-08,
        1.58969099521155010221e-10,
    ];
    /// cos r = 1 - z/2 + z^2 (C1 + z (C2 + ...)).
    pub const C: [f64; 6] = [
        4.16666666666666019037e-02,
        -1.38888888888741095749e-03,
        2.48015872894767294178e-05,
        -2.75573143513906633035e-07,
        2.08757232129817482790e-09,
        -1.13596475577881948265e-11,
    ];
}
use consts::*;

/// The arithmetic the kernels are written in, so that they are written once: evaluated
/// here on f64 ([`F64`]; the lane forms run it lane by lane, in loops that vectorise),
/// and emitted as code by the expression plants' Cranelift translation
/// (ilc-expr's native.rs) and AVX2 encoder (ilc-expr's avx2.rs), with the same operations in the
/// same order, hence the same bits. Only a constant can fail (the encoder's pool).
pub trait Arith {
    type V: Copy;
    type Error;
    fn constant(&mut self, c: f64) -> Result<Self::V, Self::Error>;
    fn add(&mut self, a: Self::V, b: Self::V) -> Self::V;
    fn sub(&mut self, a: Self::V, b: Self::V) -> Self::V;
    fn mul(&mut self, a: Self::V, b: Self::V) -> Self::V;
}

/// [`Arith`] evaluated on f64.
pub struct F64;

impl Arith for F64 {
    type V = f64;
    type Error = std::convert::Infallible;
    #[inline(always)]
    fn constant(&mut self, c: f64) -> Result<f64, Self::Error> {
        Ok(c)
    }
    #[inline(always)]
    fn add(&mut self, a: f64, b: f64) -> f64 {
        a + b
    }
    #[inline(always)]
    fn sub(&mut self, a: f64, b: f64) -> f64 {
        a - b
    }
    #[inline(always)]
    fn mul(&mut self, a: f64, b: f64) -> f64 {
        a * b
    }
}

/// The value of an infallible [`Arith`] computation.
#[inline(always)]
pub fn value<T>(v: Result<T, std::convert::Infallible>) -> T {
    match v {
        Ok(v) => v,
        Err(never) => match never {},
    }
}

/// Cody-Waite reduction: (x 2/pi + SHIFT, whose low bits are the quadrant k mod 4, and
/// r = x - k pi/2).
#[inline(always)]
pub fn reduce_with<A: Arith>(a: &mut A, x: A::V) -> Result<(A::V, A::V), A::Error> {
    let (frac, shifter) = (a.constant(FRAC_2_PI)?, a.constant(SHIFT)?);
    let scaled = a.mul(x, frac);
    let shifted = a.add(scaled, shifter);
    let k = a.sub(shifted, shifter);
    let mut r = x;
    for part in [P1, P2, P3] {
        let c = a.constant(part)?;
        let m = a.mul(k, c);
        r = a.sub(r, m);
    }
    Ok((shifted, r))
}

/// c[0] + z c[1] + ... + z^5 c[5] in Estrin's form: half the latency of Horner's (one
/// plant's step is a chain through sin), the same accuracy for these small terms.
#[inline(always)]
pub fn poly_with<A: Arith>(a: &mut A, z: A::V, c: &[f64; 6]) -> Result<A::V, A::Error> {
    let z2 = a.mul(z, z);
    let pair = |a: &mut A, lo: f64, hi: f64| -> Result<A::V, A::Error> {
        let (lo, hi) = (a.constant(lo)?, a.constant(hi)?);
        let m = a.mul(z, hi);
        Ok(a.add(lo, m))
    };
    let low = pair(a, c[0], c[1])?;
    let mid = pair(a, c[2], c[3])?;
    let high = pair(a, c[4], c[5])?;
    let m = a.mul(z2, high);
    let inner = a.add(mid, m);
    let m = a.mul(z2, inner);
    Ok(a.add(low, m))
}

/// sin r = r + (z r) poly(z, S), z = r^2.
#[inline(always)]
pub fn sin_kernel_with<A: Arith>(a: &mut A, r: A::V, z: A::V) -> Result<A::V, A::Error> {
    let p = poly_with(a, z, &S)?;
    let zr = a.mul(z, r);
    let t = a.mul(zr, p);
    Ok(a.add(r, t))
}

/// cos r = w + (((1 - w) - z/2) + z (z poly(z, C))), w = 1 - z/2.
#[inline(always)]
pub fn cos_kernel_with<A: Arith>(a: &mut A, z: A::V) -> Result<A::V, A::Error> {
    let (half, one) = (a.constant(0.5)?, a.constant(1.0)?);
    let hz = a.mul(half, z);
    let w = a.sub(one, hz);
    let one_w = a.sub(one, w);
    let lo = a.sub(one_w, hz);
    let p = poly_with(a, z, &C)?;
    let zp = a.mul(z, p);
    let zzp = a.mul(z, zp);
    let tail = a.add(lo, zzp);
    Ok(a.add(w, tail))
}

/// The reduced argument r = x - k pi/2 and the quadrant k mod 4.
#[inline(always)]
fn reduce(x: f64) -> (f64, u64) {
    let (shifted, r) = value(reduce_with(&mut F64, x));
    (r, shifted.to_bits())
}

#[inline(always)]
fn sin_kernel(r: f64, z: f64) -> f64 {
    value(sin_kernel_with(&mut F64, r, z))
}

#[inline(always)]
fn cos_kernel(z: f64) -> f64 {
    value(cos_kernel_with(&mut F64, z))
}

/// The value in quadrant `q` of the reduced argument r (z = r^2).
#[inline(always)]
fn quadrant_value(r: f64, z: f64, q: u64) -> f64 {
    let v = if q & 1 == 0 { sin_kernel(r, z) } else { cos_kernel(z) };
    if q & 2 == 0 {
        v
    } else {
        -v
    }
}

/// sin x, within about an ulp of the C library's.
#[inline(always)]
pub fn sin(x: f64) -> f64 {
    if !in_kernel_range(x) {
        return x.sin();
    }
    // Two shortcuts, for the latency of one plant's step (a chain through sin): where
    // the quadrant k is sure to be 0 or +-1 (|x| 2/pi at least 0.003 from a half), the
    // general reduction's steps with that k give these exact values.
    let a = x.abs();
    if a < 0.78 {
        return sin_kernel(x, x * x);
    }
    if a > 0.79 && a < 2.35 {
        let r = ((a - P1) - P2) - P3;
        let v = cos_kernel(r * r);
        return if x < 0.0 { -v } else { v };
    }
    let (r, q) = reduce(x);
    quadrant_value(r, r * r, q)
}

/// cos x = sin(x + pi/2): the quadrant after x's, as close to the C library's.
#[inline(always)]
pub fn cos(x: f64) -> f64 {
    if !in_kernel_range(x) {
        return x.cos();
    }
    let (r, q) = reduce(x);
    quadrant_value(r, r * r, q.wrapping_add(1))
}

/// [`sin`] of each of N lanes, branch-free (both kernels, then a select) so that the
/// loop vectorises; the same bits as [`sin`] lane by lane.
#[inline(always)]
pub fn sin_lanes<const N: usize>(x: &[f64; N], out: &mut [f64; N]) {
    lanes(x, out, 0)
}

/// [`cos`] of each of N lanes, as [`sin_lanes`].
#[inline(always)]
pub fn cos_lanes<const N: usize>(x: &[f64; N], out: &mut [f64; N]) {
    lanes(x, out, 1)
}

#[inline(always)]
fn lanes<const N: usize>(x: &[f64; N], out: &mut [f64; N], shift: u64) {
    let mut outside = false;
    for l in 0..N {
        let (r, q) = reduce(x[l]);
        let q = q.wrapping_add(shift);
        let z = r * r;
        let (s, c) = (sin_kernel(r, z), cos_kernel(z));
        let v = if q & 1 == 0 { s } else { c };
        out[l] = if q & 2 == 0 { v } else { -v };
        outside |= !in_kernel_range(x[l]);
    }
    if outside {
        for l in 0..N {
            if !in_kernel_range(x[l]) {
                out[l] = if shift == 0 { x[l].sin() } else { x[l].cos() };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The scalar and lane forms agree bit for bit, and cos is as close to the C
    /// library's as sin (whose accuracy tests/core_batch.rs measures): quadrant
    /// boundaries, signed zeros, large and non-finite arguments included.
    #[test]
    fn scalar_and_lanes_agree_and_cos_is_close_to_libm() {
        let mut xs: Vec<f64> = vec![
            0.0,
            -0.0,
            1e-300,
            -1e-300,
            f64::MIN_POSITIVE,
            0.5,
            1.0,
            3.0,
            -7.5,
            99_999.9,
            1e5,
            1e6,
            -3e7,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ];
        for j in -40..=40 {
            let b = j as f64 * std::f64::consts::FRAC_PI_4;
            xs.extend([b, f64::from_bits(b.to_bits() + 1), f64::from_bits(b.to_bits().wrapping_sub(1))]);
        }
        let mut s = 0x9E37_79B9_7F4A_7C15_u64;
        for i in 0..40_000 {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            // half within the shortcuts' range of sin
            xs.push(((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * if i % 2 == 0 { 8.0 } else { 2e4 });
        }
        for chunk in xs.chunks(16) {
            let mut x = [0.0; 16];
            x[..chunk.len()].copy_from_slice(chunk);
            let (mut ls, mut lc) = ([0.0; 16], [0.0; 16]);
            sin_lanes(&x, &mut ls);
            cos_lanes(&x, &mut lc);
            for l in 0..16 {
                let (sv, cv) = (sin(x[l]), cos(x[l]));
                assert_eq!(ls[l].to_bits(), sv.to_bits(), "sin lanes vs scalar at {}", x[l]);
                assert_eq!(lc[l].to_bits(), cv.to_bits(), "cos lanes vs scalar at {}", x[l]);
                let libm = x[l].cos();
                if libm.is_nan() {
                    assert!(cv.is_nan(), "x = {}", x[l]);
                } else {
                    let ulp = f64::EPSILON * libm.abs();
                    assert!((cv - libm).abs() <= 2.2e-16_f64.max(2.0 * ulp) + 1e-16 * (x[l].abs() / 1e4), "x = {}: {cv} vs {libm}", x[l]);
                }
            }
            assert_eq!(sin(-0.0).to_bits(), (-0.0_f64).to_bits());
        }
    }

    /// The lane forms as the lane kernels run them, compiled for AVX2 (lanes::run), give
    /// the scalar form's bits: signed zeros, subnormals, both ends of the kernel's range,
    /// quadrant boundaries out to 1e5, large arguments, inf and NaN, and 400,000 draws
    /// spread over magnitudes from 1e-12 to 1e7.
    #[test]
    fn lanes_compiled_for_avx2_equal_the_scalar_form() {
        use crate::lanes::{Kernel, LANES};
        struct Both<'a>(&'a [f64; LANES], &'a mut [f64; LANES], &'a mut [f64; LANES]);
        impl Kernel for Both<'_> {
            type Output = ();
            #[inline(always)]
            fn run_portable(self) {
                sin_lanes(self.0, self.1);
                cos_lanes(self.0, self.2);
            }
        }
        if !crate::lanes::avx2() {
            eprintln!("skipped: lanes_compiled_for_avx2_equal_the_scalar_form (no AVX2, or ILC_PORTABLE=1)");
            return;
        }
        let up = |x: f64| f64::from_bits(x.to_bits() + 1);
        let down = |x: f64| f64::from_bits(x.to_bits() - 1);
        let mut xs =
            vec![0.0, -0.0, 5e-324, -5e-324, f64::MIN_POSITIVE, SIN_TINY, down(SIN_TINY), up(SIN_TINY), SIN_LIMIT, down(SIN_LIMIT), 1e300, f64::MAX];
        xs.extend([f64::INFINITY, f64::NEG_INFINITY, f64::NAN, -f64::NAN, f64::from_bits(0x7ff0_0000_0000_0001)]);
        for j in 0..130_000 {
            let b = j as f64 * std::f64::consts::FRAC_PI_4 * if j % 2 == 0 { 1.0 } else { -1.0 };
            if j < 2_000 || j % 97 == 0 {
                xs.extend([b, up(b.abs()).copysign(b), down(b.abs().max(1.0)).copysign(b)]);
            }
        }
        let mut s = 0x2545_F491_4F6C_DD1D_u64;
        for _ in 0..400_000 {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let unit = (s >> 11) as f64 / (1u64 << 53) as f64;
            let magnitude = 10f64.powf(-12.0 + 19.0 * unit);
            xs.push(if s & 1 == 0 { magnitude } else { -magnitude });
        }
        let mut checked = 0;
        for chunk in xs.chunks(LANES) {
            let mut x = [0.5; LANES];
            x[..chunk.len()].copy_from_slice(chunk);
            let (mut ls, mut lc) = ([0.0; LANES], [0.0; LANES]);
            crate::lanes::run(Both(&x, &mut ls, &mut lc));
            for l in 0..LANES {
                assert_eq!(ls[l].to_bits(), sin(x[l]).to_bits(), "sin at {:e} ({:#x})", x[l], x[l].to_bits());
                assert_eq!(lc[l].to_bits(), cos(x[l]).to_bits(), "cos at {:e} ({:#x})", x[l], x[l].to_bits());
                checked += 1;
            }
        }
        assert!(checked > 400_000);
    }
}
