//! The one module of the expression plants that maps generated machine code and calls
//! it: every `unsafe` operation of expressions is here, each with the invariant that
//! makes it sound. The code comes from the two generators, Cranelift's translation of a
//! program (native.rs) and the AVX2 trial assembler (avx2.rs); this module maps their
//! bytes executable, casts them to the signature they were generated for, and calls them
//! only after checking that every slice is as long as the code reads or writes.
//! (The crate denies `unsafe` elsewhere; this module is allowed it in lib.rs.)
#[cfg(all(feature = "avx2-trials", target_arch = "x86_64", unix))]
use super::avx2::{self, Shape};
use super::ins::Ins;
#[cfg(all(feature = "avx2-trials", target_arch = "x86_64", unix))]
use super::ins::ProgramParts;
use super::native::{self, Layout};
use ilc_core::lanes::Lane;

/// `f(consts, x, u, k, t, out)` for one plant: `consts[i]`, `x[i]`, `u[i]` and
/// `out[i]` are f64.
type ScalarFn = unsafe extern "C" fn(*const f64, *const f64, *const f64, f64, f64, *mut f64);
/// The same for [`LANES`](ilc_core::lanes::LANES) plants: every pointer is to rows of [`Lane`]s. Returns 0 if
/// a `sin` or `cos` argument was outside the kernel's range (`out` is then not right).
type LaneFn = unsafe extern "C" fn(*const Lane, *const Lane, *const Lane, f64, f64, *mut Lane) -> i8;

/// A program compiled to machine code.
pub(crate) struct Native {
    /// Keeps the code mapped; the function pointers point into it.
    _code: memmap2::Mmap,
    scalar: ScalarFn,
    lanes: LaneFn,
    layout: Layout,
    outputs: usize,
}

impl std::fmt::Debug for Native {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Native").field("layout", &self.layout).field("outputs", &self.outputs).finish()
    }
}

impl Native {
    /// Compiles `code` (register operands, no [`super::ins::ACC`]) whose results
    /// are the registers `outputs`; `None` where native code is not available.
    pub(crate) fn compile(code: &[Ins], outputs: &[u16], layout: Layout) -> Option<Native> {
        if ilc_core::lanes::portable() {
            return None;
        }
        let isa = native::isa()?;
        let scalar = native::function(&*isa, code, outputs, layout, false).ok()?;
        let lanes = native::function(&*isa, code, outputs, layout, true).ok()?;
        // Both functions in one mapping, the second at a 64-byte boundary.
        let offset = scalar.len().next_multiple_of(64);
        let mut both = scalar;
        both.resize(offset, 0);
        both.extend_from_slice(&lanes);
        let map = executable(&both)?;
        let base = map.as_ptr();
        // SAFETY: each range holds a complete function that Cranelift compiled just
        // above (native::function) for this machine's ISA with the signature it is
        // cast to (the calling convention is the ISA's default, which is `extern "C"`'s);
        // it needs no relocation, and the mapping outlives the pointers (both live in
        // `Native`, which never hands them out). `offset` is inside the mapping (the
        // lane function follows it).
        let (scalar, lanes) =
            unsafe { (std::mem::transmute::<*const u8, ScalarFn>(base), std::mem::transmute::<*const u8, LaneFn>(base.add(offset))) };
        Some(Native { _code: map, scalar, lanes, layout, outputs: outputs.len() })
    }

    /// Evaluates one plant into `out`; `false` (nothing written) unless every slice is
    /// as long as the program reads or writes.
    #[inline]
    pub(crate) fn eval(&self, consts: &[f64], x: &[f64], u: &[f64], k: f64, t: f64, out: &mut [f64]) -> bool {
        if !self.layout.fits(consts.len(), x.len(), u.len(), out.len(), self.outputs) {
            return false;
        }
        // SAFETY: the function native::function translated for `self.layout` loads only
        // consts[..consts], x[..p] (if it reads x) and u[..r] (if it reads u) and stores
        // only out[..outputs]: all in bounds (checked above), in slices borrowed for the
        // whole call; it calls only the `extern "C"` functions of native.rs.
        unsafe { (self.scalar)(consts.as_ptr(), x.as_ptr(), u.as_ptr(), k, t, out.as_mut_ptr()) };
        true
    }

    /// Evaluates [`LANES`](ilc_core::lanes::LANES) plants, as [`Native::eval`]; also `false` (with `out`
    /// overwritten) when an argument of `sin` or `cos` is outside the kernel's range.
    #[inline]
    pub(crate) fn eval_lanes(&self, consts: &[Lane], x: &[Lane], u: &[Lane], k: f64, t: f64, out: &mut [Lane]) -> bool {
        if !self.layout.fits(consts.len(), x.len(), u.len(), out.len(), self.outputs) {
            return false;
        }
        // SAFETY: as in `eval`, with whole rows of lanes ([f64; LANES] each).
        unsafe { (self.lanes)(consts.as_ptr(), x.as_ptr(), u.as_ptr(), k, t, out.as_mut_ptr()) != 0 }
    }
}

#[cfg(all(feature = "avx2-trials", target_arch = "x86_64", unix))]
type TrialFn = unsafe extern "C" fn(*mut avx2::Args) -> u32;

/// One trial of a lane group's [`LANES`](ilc_core::lanes::LANES) plants, as machine code.
#[cfg(all(feature = "avx2-trials", target_arch = "x86_64", unix))]
pub(crate) struct TrialKernel {
    _code: memmap2::Mmap,
    f: TrialFn,
    pool: Vec<[f64; 4]>,
    shape: Shape,
    step_consts: usize,
    output_consts: usize,
}

#[cfg(all(feature = "avx2-trials", target_arch = "x86_64", unix))]
impl std::fmt::Debug for TrialKernel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrialKernel").field("shape", &self.shape).finish()
    }
}

#[cfg(all(feature = "avx2-trials", target_arch = "x86_64", unix))]
/// One trial's data, lane rows time-major (as the per-step path keeps them).
pub(crate) struct TrialData<'a> {
    /// p rows: x(0) in; then x(k) alternately here and in `x_next`.
    pub x: &'a mut [Lane],
    /// p rows.
    pub x_next: &'a mut [Lane],
    pub step_consts: &'a [Lane],
    pub output_consts: &'a [Lane],
    /// n r rows: u_i.
    pub u: &'a [Lane],
    /// n r rows: u_{i+1}.
    pub u_next: &'a mut [Lane],
    /// n p rows (read if the kernel has w).
    pub w: &'a [Lane],
    /// (n + 1) m rows (read if the kernel has v).
    pub v: &'a [Lane],
    /// (n + 1) m.
    pub reference: &'a [f64],
    /// n (r m): L(k) column-major per step.
    pub gains: &'a [f64],
    /// (n + 1) pairs (k, t).
    pub kt: &'a [f64],
    /// m + 1 rows: max |e| per output (in: 0 or the maxima so far), then per lane
    /// the first step with a non-finite error (at that step) or next input (its step)
    /// (in: +inf).
    pub marks: &'a mut [Lane],
}

#[cfg(all(feature = "avx2-trials", target_arch = "x86_64", unix))]
impl TrialKernel {
    /// The kernel for these programs, or `None` where there is none (no AVX2, a
    /// function call in a program, a plant too large for 32-bit offsets).
    pub(crate) fn compile(step: ProgramParts, output: ProgramParts, shape: Shape) -> Option<TrialKernel> {
        if !ilc_core::lanes::avx2() {
            return None;
        }
        let (code, pool) = avx2::assemble_trial(&step, &output, shape)?;
        let map = executable(&code)?;
        // SAFETY: the mapping holds the complete function avx2::assemble_trial built just
        // above, with the System V signature of `TrialFn` (rdi in, eax out, callee-saved
        // registers restored), position independent, using only AVX2 and baseline
        // instructions (the CPU has AVX2: checked above); it lives as long as the pointer
        // (both in `TrialKernel`, which never hands the pointer out).
        let f = unsafe { std::mem::transmute::<*const u8, TrialFn>(map.as_ptr()) };
        Some(TrialKernel { _code: map, f, pool, shape, step_consts: step.consts, output_consts: output.consts })
    }

    /// Runs one trial of n = `data.kt.len() / 2 - 1` steps. `false` (the data then
    /// partly overwritten, `u` untouched) when a slice is shorter than the trial
    /// needs or a sin/cos argument was outside the lane kernel's range.
    pub(crate) fn run(&self, data: TrialData) -> bool {
        let Shape { p, r, m, has_w, has_v } = self.shape;
        let Some(n) = (data.kt.len() / 2).checked_sub(1) else { return false };
        let fits = data.x.len() >= p
            && data.x_next.len() >= p
            && data.step_consts.len() >= self.step_consts
            && data.output_consts.len() >= self.output_consts
            && data.u.len() >= n * r
            && data.u_next.len() >= n * r
            && (!has_w || data.w.len() >= n * p)
            && (!has_v || data.v.len() >= (n + 1) * m)
            && data.reference.len() >= (n + 1) * m
            && data.gains.len() >= n * r * m
            && data.marks.len() > m;
        if !fits {
            return false;
        }
        let mut args = avx2::Args {
            x: data.x.as_mut_ptr(),
            x_next: data.x_next.as_mut_ptr(),
            step_consts: data.step_consts.as_ptr(),
            output_consts: data.output_consts.as_ptr(),
            u: data.u.as_ptr(),
            u_next: data.u_next.as_mut_ptr(),
            w: data.w.as_ptr(),
            v: data.v.as_ptr(),
            reference: data.reference.as_ptr(),
            gains: data.gains.as_ptr(),
            kt: data.kt.as_ptr(),
            marks: data.marks.as_mut_ptr(),
            pool: self.pool.as_ptr(),
            steps: n as u64,
        };
        // SAFETY: the code reads and writes exactly the rows the lengths checked above
        // guarantee (x, x_next: p rows; constants: as many as the programs have; u,
        // u_next: n r; w: n p; v, reference: (n + 1) m; gains n r m; kt 2 (n + 1); marks
        // m + 1; the pool it was built with), each lane row whole (16 f64).
        unsafe { (self.f)(&mut args) == 0 }
    }
}

/// `code` in a fresh mapping made executable (and no longer writable).
fn executable(code: &[u8]) -> Option<memmap2::Mmap> {
    let mut map = memmap2::MmapMut::map_anon(code.len()).ok()?;
    map.copy_from_slice(code);
    map.make_exec().ok()
}
