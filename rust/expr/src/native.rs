//! Native code for the step programs, through Cranelift.
//!
//! A [`Program`](super::program::Program)'s instructions are translated one for one
//! into machine code: the same operations in the same order, each rounded once (no
//! fused multiply-add), so native code and the interpreter give the same bits (the
//! tests compare them). Two functions per program:
//!
//! - one plant: registers become machine registers, `sin` and the other functions
//!   call the interpreter's own definitions ([`Un::apply`], [`Bin::apply`]);
//! - [`LANES`] plants: a loop over pairs of lanes in 128-bit vectors; `sin` and `cos`
//!   are [`ilc_core::trig::sin_lanes`]'s branch-free kernel written in vector
//!   instructions (the same operations, so the same bits), without calls; the function
//!   says whether any argument was outside the kernel's range (other than +-0, whose
//!   values are fixed), and then the interpreter evaluates the group again (as
//!   `sin_lanes` does: the C library for those lanes).
//!   Other functions are called lane by lane.
//!
//! The code reads the constants from memory, so it does not depend on parameter values
//! and is compiled once per program (lazily, on the first evaluation, and shared by
//! clones). It has no relocations: functions are called through their addresses, and
//! the code is copied into a fresh executable mapping (exec.rs, which also calls it) that
//! lives as long as the program.
//! Where Cranelift has no backend for the machine, or compilation or mapping fails, the
//! interpreter runs instead.

use cranelift_codegen::control::ControlPlane;
use cranelift_codegen::ir::condcodes::{FloatCC, IntCC};
use cranelift_codegen::ir::{self, types, AbiParam, BlockArg, Endianness, InstBuilder, MemFlagsData, Signature, Type, UserFuncName, Value};
use cranelift_codegen::isa::{CallConv, OwnedTargetIsa};
use cranelift_codegen::settings::{self, Configurable};
use cranelift_frontend::{FunctionBuilder, FunctionBuilderContext};

use super::graph::{Bin, Un};
use super::ins::Ins;
use ilc_core::lanes::LANES;
use ilc_core::trig::{cos_kernel_with, reduce_with, sin_kernel_with, value, Arith, SIN_LIMIT, SIN_TINY};

/// Where a program's registers come from: `[constants | x | u | k | t | temporaries]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Layout {
    pub consts: usize,
    pub p: usize,
    pub r: usize,
    /// Whether x and u are read (callers may pass empty slices for what is not).
    pub reads_x: bool,
    pub reads_u: bool,
}

impl Layout {
    /// Whether slices of these lengths hold everything the code reads and writes.
    pub(super) fn fits(&self, consts: usize, x: usize, u: usize, out: usize, outputs: usize) -> bool {
        consts >= self.consts && (!self.reads_x || x >= self.p) && (!self.reads_u || u >= self.r) && out >= outputs
    }
}

/// The machine's ISA at the optimisation level "speed".
pub(super) fn isa() -> Option<OwnedTargetIsa> {
    let mut flags = settings::builder();
    flags.set("opt_level", "speed").ok()?;
    let builder = cranelift_native::builder().ok()?;
    builder.finish(settings::Flags::new(flags)).ok()
}

// The functions native code calls: exactly the interpreter's operations.
extern "C" fn call_sin(a: f64) -> f64 {
    Un::Sin.apply(a)
}
extern "C" fn call_cos(a: f64) -> f64 {
    Un::Cos.apply(a)
}
extern "C" fn call_tan(a: f64) -> f64 {
    Un::Tan.apply(a)
}
extern "C" fn call_exp(a: f64) -> f64 {
    Un::Exp.apply(a)
}
extern "C" fn call_log(a: f64) -> f64 {
    Un::Log.apply(a)
}
extern "C" fn call_tanh(a: f64) -> f64 {
    Un::Tanh.apply(a)
}
extern "C" fn call_sign(a: f64) -> f64 {
    Un::Sign.apply(a)
}
pub(crate) extern "C" fn call_pow(a: f64, b: f64) -> f64 {
    Bin::Pow.apply(a, b)
}
pub(crate) extern "C" fn call_atan2(a: f64, b: f64) -> f64 {
    Bin::Atan2.apply(a, b)
}

pub(crate) fn unary_fn(op: Un) -> Option<extern "C" fn(f64) -> f64> {
    match op {
        Un::Sin => Some(call_sin),
        Un::Cos => Some(call_cos),
        Un::Tan => Some(call_tan),
        Un::Exp => Some(call_exp),
        Un::Log => Some(call_log),
        Un::Tanh => Some(call_tanh),
        Un::Sign => Some(call_sign),
        Un::Neg | Un::Sqrt | Un::Abs => None,
    }
}

/// Builds one function and returns its machine code.
pub(super) fn function(
    isa: &dyn cranelift_codegen::isa::TargetIsa,
    code: &[Ins],
    outputs: &[u16],
    layout: Layout,
    lanes: bool,
) -> Result<Vec<u8>, String> {
    let call_conv = isa.default_call_conv();
    let ptr = isa.pointer_type();
    let mut sig = Signature::new(call_conv);
    for _ in 0..3 {
        sig.params.push(AbiParam::new(ptr));
    }
    sig.params.push(AbiParam::new(types::F64));
    sig.params.push(AbiParam::new(types::F64));
    sig.params.push(AbiParam::new(ptr));
    if lanes {
        sig.returns.push(AbiParam::new(types::I8));
    }
    let mut func = ir::Function::with_name_signature(UserFuncName::default(), sig);
    let mut fctx = FunctionBuilderContext::new();
    {
        let mut b = FunctionBuilder::new(&mut func, &mut fctx);
        let entry = b.create_block();
        b.append_block_params_for_function_params(entry);
        b.switch_to_block(entry);
        let params = b.block_params(entry).to_vec();
        let [consts, x, u, k, t, out] = params[..] else {
            return Err("internal: parameters".into());
        };
        let mut e = Emitter { b, ptr, call_conv, lanes, layout, consts, x, u, k, t, out, off: None, outside: None, regs: Vec::new() };
        if lanes {
            e.k = e.b.ins().splat(types::F64X2, k);
            e.t = e.b.ins().splat(types::F64X2, t);
            // for off in (0..LANES * 8).step_by(16): one pair of lanes per iteration
            // ... with the lanes outside sin's kernel range so far, as a mask
            let body = e.b.create_block();
            let off = e.b.append_block_param(body, ptr);
            let outside = e.b.append_block_param(body, types::I64X2);
            let zero = e.b.ins().iconst(ptr, 0);
            let none = e.int_constant(0);
            e.b.ins().jump(body, &[BlockArg::Value(zero), BlockArg::Value(none)]);
            e.b.switch_to_block(body);
            e.off = Some(off);
            e.outside = Some(outside);
            e.program(code, outputs)?;
            let step = e.b.ins().iconst(ptr, 16);
            let next = e.b.ins().iadd(off, step);
            let end = e.b.ins().iconst(ptr, (LANES * 8) as i64);
            let more = e.b.ins().icmp(IntCC::UnsignedLessThan, next, end);
            let exit = e.b.create_block();
            let outside = e.outside.unwrap_or(none);
            e.b.ins().brif(more, body, &[BlockArg::Value(next), BlockArg::Value(outside)], exit, &[]);
            e.b.switch_to_block(exit);
            let any = e.b.ins().vany_true(outside);
            let ok = e.b.ins().bxor_imm_u(any, 1);
            e.b.ins().return_(&[ok]);
        } else {
            e.program(code, outputs)?;
            e.b.ins().return_(&[]);
        }
        e.b.seal_all_blocks();
        e.b.finalize(isa.frontend_config());
    }
    let mut ctx = cranelift_codegen::Context::for_function(func);
    let compiled = ctx.compile(isa, &mut ControlPlane::default()).map_err(|e| format!("{:?}", e.inner))?;
    if !compiled.buffer.relocs().is_empty() {
        return Err("internal: code with relocations".into());
    }
    Ok(compiled.code_buffer().to_vec())
}

struct Emitter<'a> {
    b: FunctionBuilder<'a>,
    ptr: Type,
    call_conv: CallConv,
    /// Pairs of lanes in F64X2 vectors, or one plant in F64.
    lanes: bool,
    layout: Layout,
    consts: Value,
    x: Value,
    u: Value,
    k: Value,
    t: Value,
    out: Value,
    /// The byte offset of the current pair within a lane row.
    off: Option<Value>,
    /// Lanes (all ones) with a `sin`/`cos` argument outside the kernel's range so far.
    outside: Option<Value>,
    /// The current value of each register (read registers are loaded once).
    regs: Vec<Option<Value>>,
}

impl Emitter<'_> {
    fn ty(&self) -> Type {
        if self.lanes {
            types::F64X2
        } else {
            types::F64
        }
    }

    /// Loads from or stores to row `i` of `base`.
    fn address(&mut self, base: Value, i: usize) -> Result<(Value, i32), String> {
        let row = if self.lanes { i * LANES * 8 } else { i * 8 };
        let row = i32::try_from(row).map_err(|_| "the program is too large for native code".to_string())?;
        Ok(match self.off {
            Some(off) => (self.b.ins().iadd(base, off), row),
            None => (base, row),
        })
    }

    fn flags() -> MemFlagsData {
        // Lane rows are 8-byte aligned only: vector accesses are unaligned.
        MemFlagsData::new().with_notrap()
    }

    fn read(&mut self, reg: u16) -> Result<Value, String> {
        let i = reg as usize;
        if let Some(Some(v)) = self.regs.get(i) {
            return Ok(*v);
        }
        let Layout { consts, p, r, .. } = self.layout;
        let (base, row) = if i < consts {
            (self.consts, i)
        } else if i < consts + p {
            (self.x, i - consts)
        } else if i < consts + p + r {
            (self.u, i - consts - p)
        } else if i == consts + p + r {
            return Ok(self.k);
        } else if i == consts + p + r + 1 {
            return Ok(self.t);
        } else {
            return Err(format!("internal: register {i} read before it is written"));
        };
        let (addr, offset) = self.address(base, row)?;
        let ty = self.ty();
        let v = self.b.ins().load(ty, Self::flags(), addr, offset);
        self.write(reg, v);
        Ok(v)
    }

    fn write(&mut self, reg: u16, v: Value) {
        let i = reg as usize;
        if self.regs.len() <= i {
            self.regs.resize(i + 1, None);
        }
        self.regs[i] = Some(v);
    }

    fn constant(&mut self, c: f64) -> Value {
        let v = self.b.ins().f64const(c);
        if self.lanes {
            self.b.ins().splat(types::F64X2, v)
        } else {
            v
        }
    }

    fn int_constant(&mut self, c: i64) -> Value {
        let v = self.b.ins().iconst(types::I64, c);
        self.b.ins().splat(types::I64X2, v)
    }

    /// `if a < b { p } else { q }`, as [`super::graph::select`].
    fn select_less(&mut self, a: Value, b: Value, p: Value, q: Value) -> Value {
        let less = self.b.ins().fcmp(FloatCC::LessThan, a, b);
        if self.lanes {
            let mask = self.b.ins().bitcast(types::F64X2, MemFlagsData::new().with_endianness(Endianness::Little), less);
            self.b.ins().bitselect(mask, p, q)
        } else {
            self.b.ins().select(less, p, q)
        }
    }

    /// A call of `f` on each lane (or on the value).
    fn call(&mut self, f: usize, args: &[Value]) -> Value {
        let mut sig = Signature::new(self.call_conv);
        for _ in args {
            sig.params.push(AbiParam::new(types::F64));
        }
        sig.returns.push(AbiParam::new(types::F64));
        let sig = self.b.import_signature(sig);
        let callee = self.b.ins().iconst(self.ptr, f as i64);
        if !self.lanes {
            let call = self.b.ins().call_indirect(sig, callee, args);
            return self.b.inst_results(call)[0];
        }
        let lane = |e: &mut Self, i: u8| {
            let scalars: Vec<Value> = args.iter().map(|&a| e.b.ins().extractlane(a, i)).collect();
            let call = e.b.ins().call_indirect(sig, callee, &scalars);
            e.b.inst_results(call)[0]
        };
        let (v0, v1) = (lane(self, 0), lane(self, 1));
        let pair = self.b.ins().splat(types::F64X2, v0);
        self.b.ins().insertlane(pair, v1, 1)
    }

    fn program(&mut self, code: &[Ins], outputs: &[u16]) -> Result<(), String> {
        for &ins in code {
            self.instruction(ins)?;
        }
        for (i, &o) in outputs.iter().enumerate() {
            let v = self.read(o)?;
            let (addr, offset) = self.address(self.out, i)?;
            self.b.ins().store(Self::flags(), v, addr, offset);
        }
        Ok(())
    }

    fn instruction(&mut self, ins: Ins) -> Result<(), String> {
        let (d, v) = match ins {
            Ins::Add(d, a, b) => {
                let (a, b) = (self.read(a)?, self.read(b)?);
                (d, self.b.ins().fadd(a, b))
            }
            Ins::Sub(d, a, b) => {
                let (a, b) = (self.read(a)?, self.read(b)?);
                (d, self.b.ins().fsub(a, b))
            }
            Ins::Mul(d, a, b) => {
                let (a, b) = (self.read(a)?, self.read(b)?);
                (d, self.b.ins().fmul(a, b))
            }
            Ins::Div(d, a, b) => {
                let (a, b) = (self.read(a)?, self.read(b)?);
                (d, self.b.ins().fdiv(a, b))
            }
            Ins::Pow(d, a, b) => {
                let (a, b) = (self.read(a)?, self.read(b)?);
                (d, self.call(call_pow as extern "C" fn(f64, f64) -> f64 as usize, &[a, b]))
            }
            Ins::Atan2(d, a, b) => {
                let (a, b) = (self.read(a)?, self.read(b)?);
                (d, self.call(call_atan2 as extern "C" fn(f64, f64) -> f64 as usize, &[a, b]))
            }
            // min: b < a ? b : a; max: a < b ? b : a (super::graph::min, max)
            Ins::Min(d, a, b) => {
                let (a, b) = (self.read(a)?, self.read(b)?);
                (d, self.select_less(b, a, b, a))
            }
            Ins::Max(d, a, b) => {
                let (a, b) = (self.read(a)?, self.read(b)?);
                (d, self.select_less(a, b, b, a))
            }
            Ins::Select(d, a, b, p, q) => {
                let (a, b, p, q) = (self.read(a)?, self.read(b)?, self.read(p)?, self.read(q)?);
                (d, self.select_less(a, b, p, q))
            }
            Ins::MulAdd(d, a, b, c) => {
                let (a, b, c) = (self.read(a)?, self.read(b)?, self.read(c)?);
                let m = self.b.ins().fmul(a, b);
                (d, self.b.ins().fadd(m, c))
            }
            Ins::MulSub(d, a, b, c) => {
                let (a, b, c) = (self.read(a)?, self.read(b)?, self.read(c)?);
                let m = self.b.ins().fmul(a, b);
                (d, self.b.ins().fsub(m, c))
            }
            Ins::SubMul(d, a, b, c) => {
                let (a, b, c) = (self.read(a)?, self.read(b)?, self.read(c)?);
                let m = self.b.ins().fmul(b, c);
                (d, self.b.ins().fsub(a, m))
            }
            Ins::Neg(d, a) => {
                let a = self.read(a)?;
                (d, self.b.ins().fneg(a))
            }
            Ins::Abs(d, a) => {
                let a = self.read(a)?;
                (d, self.b.ins().fabs(a))
            }
            Ins::Sqrt(d, a) => {
                let a = self.read(a)?;
                (d, self.b.ins().sqrt(a))
            }
            Ins::Sin(d, a) | Ins::Cos(d, a) if self.lanes => {
                let a = self.read(a)?;
                let shift = if matches!(ins, Ins::Sin(..)) { 0 } else { 1 };
                (d, self.sin_lanes(a, shift))
            }
            Ins::Sin(d, a) => (d, self.unary(Un::Sin, a)?),
            Ins::Cos(d, a) => (d, self.unary(Un::Cos, a)?),
            Ins::Tan(d, a) => (d, self.unary(Un::Tan, a)?),
            Ins::Exp(d, a) => (d, self.unary(Un::Exp, a)?),
            Ins::Log(d, a) => (d, self.unary(Un::Log, a)?),
            Ins::Tanh(d, a) => (d, self.unary(Un::Tanh, a)?),
            Ins::Sign(d, a) => (d, self.unary(Un::Sign, a)?),
        };
        self.write(d, v);
        Ok(())
    }

    fn unary(&mut self, op: Un, a: u16) -> Result<Value, String> {
        let a = self.read(a)?;
        let f = unary_fn(op).ok_or_else(|| format!("internal: {op:?} is not a call"))?;
        Ok(self.call(f as usize, &[a]))
    }

    /// [`ilc_core::trig`]'s `lanes` for a pair: both kernels, selected by the quadrant
    /// (`shift` 1 for cos); arguments outside the kernel's range are noted in
    /// `outside`.
    fn sin_lanes(&mut self, x: Value, shift: i64) -> Value {
        let f64x2 = types::F64X2;
        let little = MemFlagsData::new().with_endianness(Endianness::Little);
        let (shifted, r) = value(reduce_with(self, x));
        let bits = self.b.ins().bitcast(types::I64X2, little, shifted);
        let sh = self.int_constant(shift);
        let q = self.b.ins().iadd(bits, sh);
        let z = self.b.ins().fmul(r, r);
        let s = value(sin_kernel_with(self, r, z));
        let c = value(cos_kernel_with(self, z));
        // v = q & 1 == 0 ? s : c; q & 2 == 0 ? v : -v
        let zero_i = self.int_constant(0);
        let bit1 = self.int_constant(1);
        let bit2 = self.int_constant(2);
        let q1 = self.b.ins().band(q, bit1);
        let even = self.b.ins().icmp(IntCC::Equal, q1, zero_i);
        let even = self.b.ins().bitcast(f64x2, little, even);
        let v = self.b.ins().bitselect(even, s, c);
        let q2 = self.b.ins().band(q, bit2);
        let positive = self.b.ins().icmp(IntCC::Equal, q2, zero_i);
        let positive = self.b.ins().bitcast(f64x2, little, positive);
        let neg = self.b.ins().fneg(v);
        let v = self.b.ins().bitselect(positive, v, neg);
        // Outside in_kernel_range (SIN_TINY <= |x| < SIN_LIMIT) the C library decides,
        // except at +-0, where every C library gives sin = x and cos = 1 (C99 F.9.1):
        // a state at rest does not send its group to the interpreter.
        let a = self.b.ins().fabs(x);
        let tiny = self.constant(SIN_TINY);
        let limit = self.constant(SIN_LIMIT);
        let zero = self.constant(0.0);
        let is_zero = self.b.ins().fcmp(FloatCC::Equal, x, zero);
        let below = self.b.ins().fcmp(FloatCC::LessThan, a, tiny);
        let below = self.b.ins().band_not(below, is_zero);
        let above = self.b.ins().fcmp(FloatCC::UnorderedOrGreaterThanOrEqual, a, limit);
        let out = self.b.ins().bor(below, above);
        if let Some(prev) = self.outside {
            self.outside = Some(self.b.ins().bor(prev, out));
        }
        let at_zero = if shift == 0 { x } else { self.constant(1.0) };
        let is_zero = self.b.ins().bitcast(f64x2, little, is_zero);
        self.b.ins().bitselect(is_zero, at_zero, v)
    }
}

/// The sin/cos kernels of [`ilc_core::trig`], emitted as Cranelift instructions.
impl Arith for Emitter<'_> {
    type V = Value;
    type Error = std::convert::Infallible;
    fn constant(&mut self, c: f64) -> Result<Value, Self::Error> {
        Ok(Emitter::constant(self, c))
    }
    fn add(&mut self, a: Value, b: Value) -> Value {
        self.b.ins().fadd(a, b)
    }
    fn sub(&mut self, a: Value, b: Value) -> Value {
        self.b.ins().fsub(a, b)
    }
    fn mul(&mut self, a: Value, b: Value) -> Value {
        self.b.ins().fmul(a, b)
    }
}
