//! Lanes: [`LANES`] plants or realizations evaluated side by side (structure of arrays,
//! the lane innermost), and the choice of instruction set for lane code.
//!
//! A leaf module: the batch, the plants' lane kernels and ilc-expr's programs all use
//! it, and it uses none of them. It is one of the two modules allowed `unsafe` (with
//! plants/single_link_avx2.rs): the call into code compiled for AVX2.

/// Realizations per lane group of the vectorised kernels.
pub const LANES: usize = 16;

/// One lane group's value of a quantity.
pub type Lane = [f64; LANES];

/// Whether lane code may use AVX2: the CPU has it and the portable switch
/// (`ILC_PORTABLE=1`, see [`portable`]) is off. Read once.
#[inline]
pub fn avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static AVX2: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *AVX2.get_or_init(|| !portable() && std::is_x86_feature_detected!("avx2"))
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Whether `ILC_PORTABLE=1` (read once, at the first call): the paths of machines without
/// AVX2 and without native code (no AVX2 lane code, no generated code: the interpreter),
/// so that they are tested on any machine. The numbers are the same bits either way.
pub fn portable() -> bool {
    static PORTABLE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *PORTABLE.get_or_init(|| std::env::var_os("ILC_PORTABLE").is_some_and(|v| v == "1"))
}

/// Lane code to compile twice, for the baseline target and for AVX2 ([`run`] picks one).
/// `run_portable` must be `#[inline(always)]`, so that it is compiled again inside
/// [`run`]'s AVX2 copy (a callee without target features inlines into one with them).
pub trait Kernel {
    type Output;
    fn run_portable(self) -> Self::Output;
}

/// Runs `kernel` compiled for AVX2 where [`avx2`] allows, else for the baseline target.
/// The same operations either way (Rust does not contract to FMA), so the same bits.
#[inline(always)]
pub fn run<K: Kernel>(kernel: K) -> K::Output {
    #[cfg(target_arch = "x86_64")]
    if avx2() {
        // SAFETY: `run_avx2` only requires the CPU to support AVX2, which `avx2()`
        // checked (is_x86_feature_detected).
        return unsafe { run_avx2(kernel) };
    }
    kernel.run_portable()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn run_avx2<K: Kernel>(kernel: K) -> K::Output {
    kernel.run_portable()
}
