//! The instruction set of the register programs (program.rs), which the
//! interpreters, the Cranelift translation (native.rs) and the AVX2 encoder (avx2.rs)
//! read: a leaf, so that none of them depends on another for it.

/// Register index.
pub(crate) type Reg = u16;

/// Operand code for "the previous instruction's result". Scalar register files never
/// write their last slot, so reading it does not wait for a store.
pub(crate) const ACC: Reg = Reg::MAX;

/// One instruction: destination first, then operands.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Ins {
    Add(Reg, Reg, Reg),
    Sub(Reg, Reg, Reg),
    Mul(Reg, Reg, Reg),
    Div(Reg, Reg, Reg),
    Pow(Reg, Reg, Reg),
    Atan2(Reg, Reg, Reg),
    Min(Reg, Reg, Reg),
    Max(Reg, Reg, Reg),
    Neg(Reg, Reg),
    Sin(Reg, Reg),
    Cos(Reg, Reg),
    Tan(Reg, Reg),
    Exp(Reg, Reg),
    Log(Reg, Reg),
    Sqrt(Reg, Reg),
    Abs(Reg, Reg),
    Tanh(Reg, Reg),
    Sign(Reg, Reg),
    /// `d = if a < b { p } else { q }`.
    Select(Reg, Reg, Reg, Reg, Reg),
    /// `d = a*b + c` (two roundings, as written).
    MulAdd(Reg, Reg, Reg, Reg),
    /// `d = a*b - c`.
    MulSub(Reg, Reg, Reg, Reg),
    /// `d = a - b*c`.
    SubMul(Reg, Reg, Reg, Reg),
}

/// A program's parts as the kernel needs them.
#[cfg(all(feature = "avx2-trials", target_arch = "x86_64", unix))]
pub(crate) struct ProgramParts<'a> {
    pub code: &'a [Ins],
    pub outputs: &'a [Reg],
    pub consts: usize,
    pub reads_u: bool,
}
