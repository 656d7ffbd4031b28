//! Whole trials of an expression plant's lane group as AVX2 machine code (x86-64).
//!
//! The batch's per-step path calls the step and output programs once per step and
//! does the error, its maximum and law (3) in Rust between the calls. Here all of it
//! (x(k+1) = f + B u (+ w), y = A x (+ v), e = y_d - y, max |e|, the first step with a
//! non-finite error or next input, u_{i+1}(k) = u_i(k) + L(k) e(k+1)) is one function
//! per plant structure, written in 256-bit instructions: four lanes per instruction,
//! two of the group's four quads of lanes interleaved op by op (independent chains
//! the CPU overlaps; four at once would spill), the state and the maxima in memory
//! between steps.
//!
//! The instructions are the programs' own, in their order, each rounded once (no
//! fused multiply-add), with `sin` and `cos` as [`ilc_core::trig`]'s branch-free kernel,
//! exactly as [`super::native`] writes them, and the other functions (tan, exp, log,
//! tanh, sign, pow, atan2) called lane by lane, the same functions native code calls:
//! so the bits are the per-step path's (the tests compare them). A trial in which a
//! `sin`/`cos` argument falls outside the kernel's range is left to the per-step path
//! (the function says so; the trial's inputs are untouched, as the next input goes to
//! a second buffer).
//!
//! The code is built by a small assembler of its own (Cranelift's x86-64 backend has
//! 128-bit vectors only) with a local register allocator over each step's straight-line
//! code: 15 `ymm` registers, the furthest next use evicted first, spills to the stack.
//! It follows the System V calling convention, in which it also calls the functions:
//! so the module is compiled on Unix only (Windows' x64 convention differs).

use super::graph::Un;
use super::ins::{Ins, ProgramParts, Reg};
use ilc_core::lanes::Lane;
use ilc_core::lanes::LANES;
use ilc_core::trig::{cos_kernel_with, reduce_with, sin_kernel_with, Arith, SIN_LIMIT, SIN_TINY};

// ------------------------------------------------------------------ the assembler

/// A general-purpose register (its hardware number).
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
struct Gpr(u8);

const RAX: Gpr = Gpr(0);
const RCX: Gpr = Gpr(1);
const RDX: Gpr = Gpr(2);
const RBX: Gpr = Gpr(3);
const RSP: Gpr = Gpr(4);
const RBP: Gpr = Gpr(5);
const RSI: Gpr = Gpr(6);
const RDI: Gpr = Gpr(7);
const R8: Gpr = Gpr(8);
const R9: Gpr = Gpr(9);
const R10: Gpr = Gpr(10);
const R11: Gpr = Gpr(11);
const R12: Gpr = Gpr(12);
const R13: Gpr = Gpr(13);
const R14: Gpr = Gpr(14);
const R15: Gpr = Gpr(15);

/// `[base + index + disp]`.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
struct Mem {
    base: Gpr,
    index: Option<Gpr>,
    disp: i32,
}

/// A `ymm` register or memory.
#[derive(Clone, Copy, Debug)]
enum Rm {
    Reg(u8),
    Mem(Mem),
}

/// Opcode maps of the VEX prefix.
const MAP_0F: u8 = 1;
const MAP_0F38: u8 = 2;
const MAP_0F3A: u8 = 3;
/// The 66 prefix (packed double).
const PP_66: u8 = 1;

/// `vcmppd` predicates.
const CMP_EQ_OQ: u8 = 0;
const CMP_LT_OS: u8 = 1;
const CMP_UNORD_Q: u8 = 3;
const CMP_NLT_UQ: u8 = 5;

#[derive(Default)]
struct Asm {
    buf: Vec<u8>,
}

impl Asm {
    fn byte(&mut self, b: u8) {
        self.buf.push(b);
    }

    fn dword(&mut self, v: i32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// ModRM, SIB and disp32 for a memory operand (always the SIB form with a 32-bit
    /// displacement: valid for every base, rsp and r13 included).
    fn mem(&mut self, reg: u8, m: Mem) {
        self.byte(0b10_000_100 | ((reg & 7) << 3));
        let index = m.index.map_or(4, |g| g.0 & 7);
        self.byte((index << 3) | (m.base.0 & 7));
        self.dword(m.disp);
    }

    /// A 256-bit VEX instruction with the 66 prefix and W0 (all the kernel uses):
    /// `reg` (destination or source), `vvvv` (first source, 0 when unused) and `rm`.
    fn vex(&mut self, map: u8, op: u8, reg: u8, vvvv: u8, rm: Rm, imm: Option<u8>) {
        let (x, b) = match rm {
            Rm::Reg(r) => (0, r >> 3),
            Rm::Mem(m) => (m.index.map_or(0, |g| g.0 >> 3), m.base.0 >> 3),
        };
        self.byte(0xC4);
        self.byte(((!reg >> 3) & 1) << 7 | ((!x & 1) << 6) | ((!b & 1) << 5) | map);
        // W0, 256-bit, 66
        self.byte(((!vvvv & 0xF) << 3) | (1 << 2) | PP_66);
        self.byte(op);
        match rm {
            Rm::Reg(r) => self.byte(0xC0 | ((reg & 7) << 3) | (r & 7)),
            Rm::Mem(m) => self.mem(reg, m),
        }
        if let Some(i) = imm {
            self.byte(i);
        }
    }

    fn rex_w(&mut self, reg: u8, m: Option<Mem>, rm_reg: u8) {
        let (x, b) = match m {
            Some(m) => (m.index.map_or(0, |g| g.0 >> 3), m.base.0 >> 3),
            None => (0, rm_reg >> 3),
        };
        self.byte(0x48 | ((reg >> 3) << 2) | (x << 1) | b);
    }

    fn load_gpr(&mut self, dst: Gpr, m: Mem) {
        self.rex_w(dst.0, Some(m), 0);
        self.byte(0x8B);
        self.mem(dst.0, m);
    }

    fn store_gpr(&mut self, m: Mem, src: Gpr) {
        self.rex_w(src.0, Some(m), 0);
        self.byte(0x89);
        self.mem(src.0, m);
    }

    fn mov_imm64(&mut self, dst: Gpr, v: u64) {
        self.rex_w(0, None, dst.0);
        self.byte(0xB8 + (dst.0 & 7));
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// SSE `movsd xmm, m64` (xmm0 or xmm1: the arguments of a call).
    fn movsd_load(&mut self, xmm: u8, m: Mem) {
        self.movsd(0x10, xmm, m);
    }

    fn movsd_store(&mut self, m: Mem, xmm: u8) {
        self.movsd(0x11, xmm, m);
    }

    fn movsd(&mut self, op: u8, xmm: u8, m: Mem) {
        self.byte(0xF2);
        let (x, b) = (m.index.map_or(0, |g| g.0 >> 3), m.base.0 >> 3);
        if x | b != 0 {
            self.byte(0x40 | (x << 1) | b);
        }
        self.byte(0x0F);
        self.byte(op);
        self.mem(xmm, m);
    }

    fn mov_gpr(&mut self, dst: Gpr, src: Gpr) {
        self.rex_w(src.0, None, dst.0);
        self.byte(0x89);
        self.byte(0xC0 | ((src.0 & 7) << 3) | (dst.0 & 7));
    }

    /// `op r64, imm32` for the 0x81 group (`ext` 0 add, 5 sub, 7 cmp).
    fn alu_imm(&mut self, ext: u8, r: Gpr, imm: i32) {
        self.rex_w(0, None, r.0);
        self.byte(0x81);
        self.byte(0xC0 | (ext << 3) | (r.0 & 7));
        self.dword(imm);
    }

    /// `op qword [m], imm32` for the 0x81 group.
    fn alu_mem_imm(&mut self, ext: u8, m: Mem, imm: i32) {
        self.rex_w(0, Some(m), 0);
        self.byte(0x81);
        self.mem(ext, m);
        self.dword(imm);
    }

    fn dec_mem(&mut self, m: Mem) {
        self.rex_w(0, Some(m), 0);
        self.byte(0xFF);
        self.mem(1, m);
    }

    fn zero_gpr(&mut self, r: Gpr) {
        if r.0 >= 8 {
            self.byte(0x45);
        }
        self.byte(0x31);
        self.byte(0xC0 | ((r.0 & 7) << 3) | (r.0 & 7));
    }

    fn xchg(&mut self, a: Gpr, b: Gpr) {
        self.rex_w(b.0, None, a.0);
        self.byte(0x87);
        self.byte(0xC0 | ((b.0 & 7) << 3) | (a.0 & 7));
    }

    fn push(&mut self, r: Gpr) {
        if r.0 >= 8 {
            self.byte(0x41);
        }
        self.byte(0x50 + (r.0 & 7));
    }

    fn pop(&mut self, r: Gpr) {
        if r.0 >= 8 {
            self.byte(0x41);
        }
        self.byte(0x58 + (r.0 & 7));
    }

    /// A `jcc rel32` (`cc` the second opcode byte: 0x82 below, 0x84 equal, 0x85 not
    /// equal) to an earlier position.
    fn jcc_back(&mut self, cc: u8, target: usize) -> Result<(), String> {
        self.byte(0x0F);
        self.byte(cc);
        let rel = i32::try_from(target as i64 - (self.buf.len() as i64 + 4)).map_err(|_| "code too large")?;
        self.dword(rel);
        Ok(())
    }

    /// A `jcc rel32` forward: returns where to patch the displacement.
    fn jcc_forward(&mut self, cc: u8) -> usize {
        self.byte(0x0F);
        self.byte(cc);
        self.dword(0);
        self.buf.len() - 4
    }

    fn patch_here(&mut self, at: usize) -> Result<(), String> {
        let rel = i32::try_from(self.buf.len() - (at + 4)).map_err(|_| "code too large")?;
        self.buf[at..at + 4].copy_from_slice(&rel.to_le_bytes());
        Ok(())
    }
}

// ------------------------------------------------------------------ vector code

/// A value of the straight-line code of one quad-step (its defining op's index).
type V = u32;

/// A two-operand machine instruction, `dst = a op b`, named as the machine names it.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum VBin {
    Add,
    Sub,
    Mul,
    Div,
    /// `a < b ? a : b`
    MinPd,
    /// `a > b ? a : b`
    MaxPd,
    And,
    /// `!a & b`
    AndNot,
    Or,
    Xor,
    /// 64-bit integer lanes.
    AddQ,
    AndQ,
    EqQ,
    Cmp(u8),
}

impl VBin {
    fn commutes(self) -> bool {
        matches!(self, VBin::Add | VBin::Mul | VBin::And | VBin::Or | VBin::Xor | VBin::AddQ | VBin::AndQ | VBin::EqQ)
    }

    /// (map, opcode, imm).
    fn encoding(self) -> (u8, u8, Option<u8>) {
        match self {
            VBin::Add => (MAP_0F, 0x58, None),
            VBin::Mul => (MAP_0F, 0x59, None),
            VBin::Sub => (MAP_0F, 0x5C, None),
            VBin::MinPd => (MAP_0F, 0x5D, None),
            VBin::Div => (MAP_0F, 0x5E, None),
            VBin::MaxPd => (MAP_0F, 0x5F, None),
            VBin::And => (MAP_0F, 0x54, None),
            VBin::AndNot => (MAP_0F, 0x55, None),
            VBin::Or => (MAP_0F, 0x56, None),
            VBin::Xor => (MAP_0F, 0x57, None),
            VBin::AddQ => (MAP_0F, 0xD4, None),
            VBin::AndQ => (MAP_0F, 0xDB, None),
            VBin::EqQ => (MAP_0F38, 0x29, None),
            VBin::Cmp(p) => (MAP_0F, 0xC2, Some(p)),
        }
    }
}

#[derive(Clone, Copy, Debug)]
enum Op {
    /// Four lanes in memory, loaded when needed.
    Load(Mem),
    /// One f64 in memory for all four lanes.
    Broadcast(Mem),
    Bin(VBin, V, V),
    Sqrt(V),
    /// `mask ? t : f` per lane.
    Blend {
        f: V,
        t: V,
        mask: V,
    },
    Store(Mem, V),
    /// Lanes (all ones) with a sin/cos argument outside the kernel's range, or-ed
    /// into the register that collects them over the trial.
    Outside(V),
    /// `f(a)` or `f(a, b)` (`args` 1 or 2) per lane: an `extern "C"` function.
    Call {
        f: usize,
        args: u8,
        a: V,
        b: V,
    },
}

impl Op {
    fn operands(&self) -> Vec<V> {
        match *self {
            Op::Load(_) | Op::Broadcast(_) => vec![],
            Op::Bin(_, a, b) => vec![a, b],
            Op::Sqrt(a) | Op::Store(_, a) | Op::Outside(a) => vec![a],
            Op::Blend { f, t, mask } => vec![f, t, mask],
            Op::Call { args: 1, a, .. } => vec![a],
            Op::Call { a, b, .. } => vec![a, b],
        }
    }
}

/// Vector constants, 32 bytes each, read through `rsi`.
#[derive(Default)]
struct Pool {
    rows: Vec<[f64; 4]>,
}

impl Pool {
    fn mem(&mut self, bits: u64) -> Result<Mem, String> {
        let v = f64::from_bits(bits);
        let i = match self.rows.iter().position(|r| r[0].to_bits() == bits) {
            Some(i) => i,
            None => {
                self.rows.push([v; 4]);
                self.rows.len() - 1
            }
        };
        Ok(Mem { base: RSI, index: None, disp: disp(i * 32)? })
    }
}

fn disp(bytes: usize) -> Result<i32, String> {
    i32::try_from(bytes).map_err(|_| "the plant is too large for the trial kernel".to_string())
}

/// Row `i` of a lane array at `base`, this quad (`r12` is the quad's byte offset).
fn row(base: Gpr, i: usize) -> Result<Mem, String> {
    Ok(Mem { base, index: Some(R12), disp: disp(i * LANES * 8)? })
}

fn scalar(base: Gpr, i: usize) -> Result<Mem, String> {
    Ok(Mem { base, index: None, disp: disp(i * 8)? })
}

/// The straight-line code of one quad-step.
#[derive(Default)]
struct Body {
    ops: Vec<Op>,
}

impl Body {
    fn push(&mut self, op: Op) -> V {
        self.ops.push(op);
        (self.ops.len() - 1) as V
    }

    fn bin(&mut self, op: VBin, a: V, b: V) -> V {
        self.push(Op::Bin(op, a, b))
    }

    fn constant(&mut self, pool: &mut Pool, c: f64) -> Result<V, String> {
        Ok(self.push(Op::Load(pool.mem(c.to_bits())?)))
    }

    fn int_constant(&mut self, pool: &mut Pool, c: u64) -> Result<V, String> {
        Ok(self.push(Op::Load(pool.mem(c)?)))
    }

    /// `if a < b { p } else { q }` (super::graph::select).
    fn select_less(&mut self, a: V, b: V, p: V, q: V) -> V {
        let mask = self.bin(VBin::Cmp(CMP_LT_OS), a, b);
        self.push(Op::Blend { f: q, t: p, mask })
    }

    /// [`ilc_core::trig`]'s lane sin (`shift` 0) or cos (1), operation for operation as
    /// native.rs's `sin_lanes`.
    fn sin(&mut self, pool: &mut Pool, x: V, shift: u64) -> Result<V, String> {
        let (shifted, r) = reduce_with(&mut Emit { body: self, pool }, x)?;
        let sh = self.int_constant(pool, shift)?;
        let q = self.bin(VBin::AddQ, shifted, sh);
        let z = self.bin(VBin::Mul, r, r);
        let s = sin_kernel_with(&mut Emit { body: self, pool }, r, z)?;
        let c = cos_kernel_with(&mut Emit { body: self, pool }, z)?;
        let zero_i = self.int_constant(pool, 0)?;
        let (bit1, bit2) = (self.int_constant(pool, 1)?, self.int_constant(pool, 2)?);
        let q1 = self.bin(VBin::AndQ, q, bit1);
        let even = self.bin(VBin::EqQ, q1, zero_i);
        let v = self.push(Op::Blend { f: c, t: s, mask: even });
        let q2 = self.bin(VBin::AndQ, q, bit2);
        let positive = self.bin(VBin::EqQ, q2, zero_i);
        let sign = self.constant(pool, -0.0)?;
        let neg = self.bin(VBin::Xor, v, sign);
        let v = self.push(Op::Blend { f: neg, t: v, mask: positive });
        let abs_mask = self.int_constant(pool, i64::MAX as u64)?;
        let a = self.bin(VBin::And, x, abs_mask);
        let tiny = self.constant(pool, SIN_TINY)?;
        let limit = self.constant(pool, SIN_LIMIT)?;
        let zero = self.constant(pool, 0.0)?;
        let is_zero = self.bin(VBin::Cmp(CMP_EQ_OQ), x, zero);
        let below = self.bin(VBin::Cmp(CMP_LT_OS), a, tiny);
        let below = self.bin(VBin::AndNot, is_zero, below);
        let above = self.bin(VBin::Cmp(CMP_NLT_UQ), a, limit);
        let out = self.bin(VBin::Or, below, above);
        self.push(Op::Outside(out));
        let at_zero = if shift == 0 { x } else { self.constant(pool, 1.0)? };
        Ok(self.push(Op::Blend { f: v, t: at_zero, mask: is_zero }))
    }

    /// Appends a program's instructions; `input(reg)` gives the value of a constant, x,
    /// u, k or t register. Returns the outputs' values.
    fn program(
        &mut self,
        pool: &mut Pool,
        code: &[Ins],
        outputs: &[Reg],
        input: &mut dyn FnMut(&mut Body, usize) -> Result<V, String>,
    ) -> Result<Vec<V>, String> {
        let mut regs: Vec<Option<V>> = Vec::new();
        let mut read = |b: &mut Body, regs: &mut Vec<Option<V>>, r: Reg| -> Result<V, String> {
            let i = r as usize;
            if let Some(Some(v)) = regs.get(i) {
                return Ok(*v);
            }
            let v = input(b, i)?;
            set(regs, i, v);
            Ok(v)
        };
        fn set(regs: &mut Vec<Option<V>>, i: usize, v: V) {
            if regs.len() <= i {
                regs.resize(i + 1, None);
            }
            regs[i] = Some(v);
        }
        for &ins in code {
            let (d, v) = match ins {
                Ins::Add(d, a, b) | Ins::Sub(d, a, b) | Ins::Mul(d, a, b) | Ins::Div(d, a, b) | Ins::Min(d, a, b) | Ins::Max(d, a, b) => {
                    let (a, b) = (read(self, &mut regs, a)?, read(self, &mut regs, b)?);
                    let v = match ins {
                        Ins::Add(..) => self.bin(VBin::Add, a, b),
                        Ins::Sub(..) => self.bin(VBin::Sub, a, b),
                        Ins::Mul(..) => self.bin(VBin::Mul, a, b),
                        Ins::Div(..) => self.bin(VBin::Div, a, b),
                        // min: b < a ? b : a; max: a < b ? b : a (super::graph::min, max)
                        Ins::Min(..) => self.bin(VBin::MinPd, b, a),
                        _ => self.bin(VBin::MaxPd, b, a),
                    };
                    (d, v)
                }
                Ins::Select(d, a, b, p, q) => {
                    let (a, b) = (read(self, &mut regs, a)?, read(self, &mut regs, b)?);
                    let (p, q) = (read(self, &mut regs, p)?, read(self, &mut regs, q)?);
                    (d, self.select_less(a, b, p, q))
                }
                Ins::MulAdd(d, a, b, c) | Ins::MulSub(d, a, b, c) => {
                    let (a, b, c) = (read(self, &mut regs, a)?, read(self, &mut regs, b)?, read(self, &mut regs, c)?);
                    let m = self.bin(VBin::Mul, a, b);
                    let op = if matches!(ins, Ins::MulAdd(..)) { VBin::Add } else { VBin::Sub };
                    (d, self.bin(op, m, c))
                }
                Ins::SubMul(d, a, b, c) => {
                    let (a, b, c) = (read(self, &mut regs, a)?, read(self, &mut regs, b)?, read(self, &mut regs, c)?);
                    let m = self.bin(VBin::Mul, b, c);
                    (d, self.bin(VBin::Sub, a, m))
                }
                Ins::Neg(d, a) => {
                    let a = read(self, &mut regs, a)?;
                    let sign = self.constant(pool, -0.0)?;
                    (d, self.bin(VBin::Xor, a, sign))
                }
                Ins::Abs(d, a) => {
                    let a = read(self, &mut regs, a)?;
                    let mask = self.int_constant(pool, i64::MAX as u64)?;
                    (d, self.bin(VBin::And, a, mask))
                }
                Ins::Sqrt(d, a) => {
                    let a = read(self, &mut regs, a)?;
                    (d, self.push(Op::Sqrt(a)))
                }
                Ins::Sin(d, a) | Ins::Cos(d, a) => {
                    let a = read(self, &mut regs, a)?;
                    (d, self.sin(pool, a, u64::from(matches!(ins, Ins::Cos(..))))?)
                }
                Ins::Pow(d, a, b) | Ins::Atan2(d, a, b) => {
                    let (a, b) = (read(self, &mut regs, a)?, read(self, &mut regs, b)?);
                    let f = if matches!(ins, Ins::Pow(..)) { super::native::call_pow } else { super::native::call_atan2 };
                    (d, self.push(Op::Call { f: f as extern "C" fn(f64, f64) -> f64 as usize, args: 2, a, b }))
                }
                Ins::Tan(d, a) | Ins::Exp(d, a) | Ins::Log(d, a) | Ins::Tanh(d, a) | Ins::Sign(d, a) => {
                    let op = match ins {
                        Ins::Tan(..) => Un::Tan,
                        Ins::Exp(..) => Un::Exp,
                        Ins::Log(..) => Un::Log,
                        Ins::Tanh(..) => Un::Tanh,
                        _ => Un::Sign,
                    };
                    let f = super::native::unary_fn(op).ok_or("internal: not a call")?;
                    let a = read(self, &mut regs, a)?;
                    (d, self.push(Op::Call { f: f as usize, args: 1, a, b: a }))
                }
            };
            set(&mut regs, d as usize, v);
        }
        outputs.iter().map(|&o| read(self, &mut regs, o)).collect()
    }
}

// ------------------------------------------------------------------ registers

/// Allocatable `ymm` registers; ymm15 collects the out-of-range lanes.
const YMM: usize = 15;
const OUTSIDE: u8 = 15;

/// Register allocation of one body, emitting as it goes.
struct Alloc<'a> {
    asm: &'a mut Asm,
    ops: &'a [Op],
    /// Per value, the (live) ops that read it, in order, and how many are done.
    uses: Vec<Vec<u32>>,
    next: Vec<usize>,
    reg_of: Vec<Option<u8>>,
    slot_of: Vec<Option<u32>>,
    holder: [Option<V>; YMM],
    free_slots: Vec<u32>,
    slots: u32,
}

/// The frame: ymm15 and the caller-saved base registers kept over calls, then the
/// spill slots (32 bytes each).
const FRAME_OUTSIDE: i32 = 0;
const FRAME_GPRS: i32 = 32;
const FRAME_SLOTS: i32 = 128;
/// The base registers a call may overwrite.
const CALLER_SAVED: [Gpr; 9] = [RAX, RCX, RDX, RSI, RDI, R8, R9, R10, R11];

fn slot_mem(s: u32) -> Mem {
    Mem { base: RSP, index: None, disp: FRAME_SLOTS + (s * 32) as i32 }
}

fn frame(disp: i32) -> Mem {
    Mem { base: RSP, index: None, disp }
}

impl Alloc<'_> {
    /// Where a value can be read as a whole vector from memory.
    fn home(&self, v: V) -> Option<Mem> {
        match self.ops[v as usize] {
            Op::Load(m) => Some(m),
            _ => self.slot_of[v as usize].map(slot_mem),
        }
    }

    fn next_use(&self, v: V) -> u32 {
        self.uses[v as usize].get(self.next[v as usize]).copied().unwrap_or(u32::MAX)
    }

    fn dying(&self, v: V) -> bool {
        self.next[v as usize] >= self.uses[v as usize].len()
    }

    /// A free register, else the one whose value is read furthest ahead (spilled unless
    /// it is in memory already or a broadcast, which is redone).
    fn alloc(&mut self, pinned: &[u8]) -> Result<u8, String> {
        if let Some(r) = (0..YMM as u8).find(|&r| self.holder[r as usize].is_none() && !pinned.contains(&r)) {
            return Ok(r);
        }
        let victim = (0..YMM as u8)
            .filter(|r| !pinned.contains(r))
            .max_by_key(|&r| self.holder[r as usize].map_or(u32::MAX, |v| self.next_use(v)))
            .ok_or("internal: no register to evict")?;
        if let Some(v) = self.holder[victim as usize].take() {
            self.reg_of[v as usize] = None;
            if !matches!(self.ops[v as usize], Op::Broadcast(_)) && self.home(v).is_none() {
                let s = self.slot();
                self.slot_of[v as usize] = Some(s);
                self.asm.vex(MAP_0F, 0x11, victim, 0, Rm::Mem(slot_mem(s)), None);
            }
        }
        Ok(victim)
    }

    fn in_reg(&mut self, v: V, pinned: &mut Vec<u8>) -> Result<u8, String> {
        if let Some(r) = self.reg_of[v as usize] {
            pinned.push(r);
            return Ok(r);
        }
        let r = self.alloc(pinned)?;
        match self.ops[v as usize] {
            Op::Broadcast(m) => self.asm.vex(MAP_0F38, 0x19, r, 0, Rm::Mem(m), None),
            _ => {
                let m = self.home(v).ok_or("internal: a value neither in a register nor in memory")?;
                self.asm.vex(MAP_0F, 0x10, r, 0, Rm::Mem(m), None);
            }
        }
        self.holder[r as usize] = Some(v);
        self.reg_of[v as usize] = Some(r);
        pinned.push(r);
        Ok(r)
    }

    fn reg_or_mem(&mut self, v: V, pinned: &mut Vec<u8>) -> Result<Rm, String> {
        if let Some(r) = self.reg_of[v as usize] {
            pinned.push(r);
            return Ok(Rm::Reg(r));
        }
        match self.home(v) {
            Some(m) => Ok(Rm::Mem(m)),
            None => Ok(Rm::Reg(self.in_reg(v, pinned)?)),
        }
    }

    /// A new spill slot.
    fn slot(&mut self) -> u32 {
        match self.free_slots.pop() {
            Some(s) => s,
            None => {
                self.slots += 1;
                self.slots - 1
            }
        }
    }

    /// Where `v` is in memory: its home, else a new slot written from its register (a
    /// broadcast is loaded into one first).
    fn in_memory(&mut self, v: V, pinned: &mut Vec<u8>) -> Result<Mem, String> {
        if let Some(m) = self.home(v) {
            return Ok(m);
        }
        let r = self.in_reg(v, pinned)?;
        let s = self.slot();
        self.slot_of[v as usize] = Some(s);
        self.asm.vex(MAP_0F, 0x11, r, 0, Rm::Mem(slot_mem(s)), None);
        Ok(slot_mem(s))
    }

    /// `f` on each lane of the operands (in memory), the result into a slot. Every
    /// register is the callee's to overwrite: values still needed go to memory first,
    /// and ymm15 and the base registers are kept in the frame.
    fn call(&mut self, f: usize, operands: &[V], result: V) -> Result<(), String> {
        let mut pinned = Vec::new();
        let args: Vec<Mem> = operands.iter().map(|&a| self.in_memory(a, &mut pinned)).collect::<Result<_, _>>()?;
        for r in 0..YMM {
            if let Some(v) = self.holder[r] {
                if !self.dying(v) && !matches!(self.ops[v as usize], Op::Broadcast(_)) {
                    self.in_memory(v, &mut pinned)?;
                }
                self.holder[r] = None;
                self.reg_of[v as usize] = None;
            }
        }
        let s = self.slot();
        self.slot_of[result as usize] = Some(s);
        let out = slot_mem(s);
        let a = &mut *self.asm;
        a.vex(MAP_0F, 0x11, OUTSIDE, 0, Rm::Mem(frame(FRAME_OUTSIDE)), None);
        for (i, &g) in CALLER_SAVED.iter().enumerate() {
            a.store_gpr(frame(FRAME_GPRS + 8 * i as i32), g);
        }
        // no AVX state into SSE code
        a.buf.extend_from_slice(&[0xC5, 0xF8, 0x77]);
        for lane in 0..4 {
            let at = |m: Mem| Mem { disp: m.disp + 8 * lane, ..m };
            for (xmm, &m) in args.iter().enumerate() {
                a.movsd_load(xmm as u8, at(m));
            }
            a.mov_imm64(RAX, f as u64);
            a.buf.extend_from_slice(&[0xFF, 0xD0]); // call rax
            a.movsd_store(at(out), 0);
            for (i, &g) in CALLER_SAVED.iter().enumerate() {
                a.load_gpr(g, frame(FRAME_GPRS + 8 * i as i32));
            }
        }
        a.vex(MAP_0F, 0x10, OUTSIDE, 0, Rm::Mem(frame(FRAME_OUTSIDE)), None);
        Ok(())
    }

    /// The destination: the register of an operand read for the last time, else any.
    fn dst(&mut self, operands: &[V], pinned: &[u8]) -> Result<u8, String> {
        for &a in operands {
            if self.dying(a) {
                if let Some(r) = self.reg_of[a as usize] {
                    return Ok(r);
                }
            }
        }
        self.alloc(pinned)
    }
}

/// Emits one body with its registers allocated; returns the spill slots it needed.
fn emit_body(asm: &mut Asm, body: &Body) -> Result<u32, String> {
    let ops = &body.ops[..];
    let n = ops.len();
    // Live ops: stores, the out-of-range mask, and what they read, transitively.
    let mut live = vec![false; n];
    for i in (0..n).rev() {
        if matches!(ops[i], Op::Store(..) | Op::Outside(_)) {
            live[i] = true;
        }
        if live[i] {
            for a in ops[i].operands() {
                live[a as usize] = true;
            }
        }
    }
    let mut uses: Vec<Vec<u32>> = vec![Vec::new(); n];
    for (i, op) in ops.iter().enumerate().filter(|(i, _)| live[*i]) {
        for a in op.operands() {
            uses[a as usize].push(i as u32);
        }
    }
    let mut al = Alloc {
        asm,
        ops,
        uses,
        next: vec![0; n],
        reg_of: vec![None; n],
        slot_of: vec![None; n],
        holder: [None; YMM],
        free_slots: Vec::new(),
        slots: 0,
    };
    for (i, op) in ops.iter().copied().enumerate() {
        // loads and broadcasts are read where they are used
        if !live[i] || matches!(op, Op::Load(_) | Op::Broadcast(_)) {
            continue;
        }
        let operands = op.operands();
        // Operands already in registers stay there for this instruction.
        let mut pinned: Vec<u8> = operands.iter().filter_map(|&a| al.reg_of[a as usize]).collect();
        for &a in &operands {
            let u = &al.uses[a as usize];
            while al.next[a as usize] < u.len() && u[al.next[a as usize]] <= i as u32 {
                al.next[a as usize] += 1;
            }
        }
        let result = match op {
            Op::Bin(b, x, y) => {
                let (mut x, mut y) = (x, y);
                if b.commutes() && al.reg_of[x as usize].is_none() && al.reg_of[y as usize].is_some() {
                    std::mem::swap(&mut x, &mut y);
                }
                let rx = al.in_reg(x, &mut pinned)?;
                let ry = al.reg_or_mem(y, &mut pinned)?;
                let d = al.dst(&operands, &pinned)?;
                let (map, opcode, imm) = b.encoding();
                al.asm.vex(map, opcode, d, rx, ry, imm);
                Some(d)
            }
            Op::Sqrt(a) => {
                let ra = al.reg_or_mem(a, &mut pinned)?;
                let d = al.dst(&operands, &pinned)?;
                al.asm.vex(MAP_0F, 0x51, d, 0, ra, None);
                Some(d)
            }
            Op::Blend { f, t, mask } => {
                let rm = al.in_reg(mask, &mut pinned)?;
                let rf = al.in_reg(f, &mut pinned)?;
                let rt = al.reg_or_mem(t, &mut pinned)?;
                let d = al.dst(&operands, &pinned)?;
                al.asm.vex(MAP_0F3A, 0x4B, d, rf, rt, Some(rm << 4));
                Some(d)
            }
            Op::Store(m, v) => {
                let r = al.in_reg(v, &mut pinned)?;
                al.asm.vex(MAP_0F, 0x11, r, 0, Rm::Mem(m), None);
                None
            }
            Op::Outside(v) => {
                let rv = al.reg_or_mem(v, &mut pinned)?;
                al.asm.vex(MAP_0F, 0x56, OUTSIDE, OUTSIDE, rv, None);
                None
            }
            Op::Call { f, .. } => {
                al.call(f, &operands, i as V)?;
                None
            }
            Op::Load(_) | Op::Broadcast(_) => None,
        };
        // Operands read for the last time leave their registers and slots.
        for &a in &operands {
            if al.dying(a) {
                if let Some(r) = al.reg_of[a as usize].take() {
                    al.holder[r as usize] = None;
                }
                if let Some(s) = al.slot_of[a as usize].take() {
                    al.free_slots.push(s);
                }
            }
        }
        if let Some(d) = result {
            if let Some(old) = al.holder[d as usize] {
                return Err(format!("internal: ymm{d} still holds value {old}"));
            }
            al.holder[d as usize] = Some(i as V);
            al.reg_of[i] = Some(d);
        }
    }
    Ok(al.slots)
}

/// The sin/cos kernels of [`ilc_core::trig`], emitted into a body (constants from the pool).
struct Emit<'a> {
    body: &'a mut Body,
    pool: &'a mut Pool,
}

impl Arith for Emit<'_> {
    type V = V;
    type Error = String;
    fn constant(&mut self, c: f64) -> Result<V, String> {
        self.body.constant(self.pool, c)
    }
    fn add(&mut self, a: V, b: V) -> V {
        self.body.bin(VBin::Add, a, b)
    }
    fn sub(&mut self, a: V, b: V) -> V {
        self.body.bin(VBin::Sub, a, b)
    }
    fn mul(&mut self, a: V, b: V) -> V {
        self.body.bin(VBin::Mul, a, b)
    }
}

// ------------------------------------------------------------------ the trial

/// What the function reads and writes; laid out for the code (offsets below).
#[repr(C)]
pub(super) struct Args {
    pub(super) x: *mut Lane,
    pub(super) x_next: *mut Lane,
    pub(super) step_consts: *const Lane,
    pub(super) output_consts: *const Lane,
    pub(super) u: *const Lane,
    pub(super) u_next: *mut Lane,
    pub(super) w: *const Lane,
    pub(super) v: *const Lane,
    pub(super) reference: *const f64,
    pub(super) gains: *const f64,
    pub(super) kt: *const f64,
    pub(super) marks: *mut Lane,
    pub(super) pool: *const [f64; 4],
    pub(super) steps: u64,
}

/// Byte offset of field `i` of [`Args`] (all 8 bytes).
fn arg(i: i32) -> Mem {
    Mem { base: R15, index: None, disp: 8 * i }
}

/// The dimensions and noise of the trials a kernel runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Shape {
    pub p: usize,
    pub r: usize,
    pub m: usize,
    pub has_w: bool,
    pub has_v: bool,
}

/// The machine code of a trial for these programs (System V `extern "C" fn(*mut Args)
/// -> u32`, position independent) and the constant pool it reads, or `None` where there
/// is none (a function call in a program, a plant too large for 32-bit offsets).
pub(super) fn assemble_trial(step: &ProgramParts, output: &ProgramParts, shape: Shape) -> Option<(Vec<u8>, Vec<[f64; 4]>)> {
    if output.reads_u || step.outputs.len() != shape.p || output.outputs.len() != shape.m {
        return None;
    }
    let mut pool = Pool::default();
    let code = assemble(step, output, shape, &mut pool).ok()?;
    Some((code, pool.rows))
}

/// The whole function: prologue, the k = 0 body (output only) for each quad, the
/// k = 1..n loop of full bodies, epilogue.
fn assemble(step: &ProgramParts, output: &ProgramParts, shape: Shape, pool: &mut Pool) -> Result<Vec<u8>, String> {
    let Shape { p, r, m, has_w, has_v } = shape;
    let body0 = interleave(body(step, output, shape, pool, false)?);
    let body1 = interleave(body(step, output, shape, pool, true)?);
    let mut a = Asm::default();
    for g in [RBX, RBP, R12, R13, R14, R15] {
        a.push(g);
    }
    // sub rsp, frame (patched when the bodies' spill slots are known)
    a.alu_imm(5, RSP, 0);
    let frame_at = a.buf.len() - 4;
    a.mov_gpr(R15, RDI);
    for (g, i) in [(RBX, 0), (R9, 1), (RBP, 2), (R13, 3), (R14, 4), (RDI, 5), (R11, 6), (R10, 7), (RCX, 8), (RDX, 9), (RAX, 10), (R8, 11), (RSI, 12)]
    {
        a.load_gpr(g, arg(i));
    }
    a.vex(MAP_0F, 0x57, OUTSIDE, OUTSIDE, Rm::Reg(OUTSIDE), None);
    let quads = |a: &mut Asm, b: &Body| -> Result<u32, String> {
        a.zero_gpr(R12);
        let top = a.buf.len();
        let slots = emit_body(a, b)?;
        a.alu_imm(0, R12, 32 * INTERLEAVE as i32);
        a.alu_imm(7, R12, disp(LANES * 8)?);
        a.jcc_back(0x82, top)?;
        Ok(slots)
    };
    let s0 = quads(&mut a, &body0)?;
    // to k = 1: reference and v rows
    a.alu_imm(0, RCX, disp(m * 8)?);
    if has_v {
        a.alu_imm(0, R10, disp(m * LANES * 8)?);
    }
    a.alu_mem_imm(7, arg(13), 0);
    let skip = a.jcc_forward(0x84);
    let top = a.buf.len();
    let s1 = quads(&mut a, &body1)?;
    a.alu_imm(0, R14, disp(r * LANES * 8)?);
    a.alu_imm(0, RDI, disp(r * LANES * 8)?);
    if has_w {
        a.alu_imm(0, R11, disp(p * LANES * 8)?);
    }
    if has_v {
        a.alu_imm(0, R10, disp(m * LANES * 8)?);
    }
    a.alu_imm(0, RCX, disp(m * 8)?);
    a.alu_imm(0, RDX, disp(r * m * 8)?);
    a.alu_imm(0, RAX, 16);
    a.xchg(RBX, R9);
    a.dec_mem(arg(13));
    a.jcc_back(0x85, top)?;
    a.patch_here(skip)?;
    // vmovmskpd eax, ymm15; vzeroupper
    a.vex(MAP_0F, 0x50, 0, 0, Rm::Reg(OUTSIDE), None);
    a.buf.extend_from_slice(&[0xC5, 0xF8, 0x77]);
    // 8 more: rsp 16-byte aligned at calls (the six pushes leave it at 8 mod 16)
    let frame = disp(FRAME_SLOTS as usize + s0.max(s1) as usize * 32 + 8)?;
    a.buf[frame_at..frame_at + 4].copy_from_slice(&frame.to_le_bytes());
    a.alu_imm(0, RSP, frame);
    for g in [R15, R14, R13, R12, RBP, RBX] {
        a.pop(g);
    }
    a.byte(0xC3);
    Ok(a.buf)
}

/// What a program's input register holds: `[constants | x | u | k | t]`.
enum Register {
    Const(usize),
    X(usize),
    U(usize),
    K,
    T,
}

fn register(i: usize, consts: usize, p: usize, r: usize) -> Result<Register, String> {
    Ok(match i.checked_sub(consts) {
        None => Register::Const(i),
        Some(j) if j < p => Register::X(j),
        Some(j) if j < p + r => Register::U(j - p),
        Some(j) if j == p + r => Register::K,
        Some(j) if j == p + r + 1 => Register::T,
        Some(_) => return Err(format!("internal: register {i} read before it is written")),
    })
}

/// Quads a body covers, interleaved op by op.
const INTERLEAVE: u32 = 2;

/// [`INTERLEAVE`] copies of a quad's body, for this quad and the next ones, op by op:
/// independent chains side by side for the CPU to overlap.
fn interleave(b: Body) -> Body {
    let id = |v: V, copy: u32| INTERLEAVE * v + copy;
    let mut out = Body::default();
    for op in &b.ops {
        for copy in 0..INTERLEAVE {
            let shift = |m: Mem| if m.index == Some(R12) { Mem { disp: m.disp + 32 * copy as i32, ..m } } else { m };
            out.ops.push(match *op {
                Op::Load(m) => Op::Load(shift(m)),
                Op::Broadcast(m) => Op::Broadcast(m),
                Op::Bin(o, a, c) => Op::Bin(o, id(a, copy), id(c, copy)),
                Op::Sqrt(a) => Op::Sqrt(id(a, copy)),
                Op::Blend { f, t, mask } => Op::Blend { f: id(f, copy), t: id(t, copy), mask: id(mask, copy) },
                Op::Store(m, v) => Op::Store(shift(m), id(v, copy)),
                Op::Outside(v) => Op::Outside(id(v, copy)),
                Op::Call { f, args, a, b } => Op::Call { f, args, a: id(a, copy), b: id(b, copy) },
            });
        }
    }
    out
}

/// One quad-step: with `stepping`, x(k) = f(x(k-1)) + B u(k-1) (+ w) first, then the
/// output, error and maximum at k, the next input u(k-1) and the marks; without, the
/// output part at k = 0.
///
/// Registers: rbx x(k-1) (x(0) without `stepping`), r9 where x(k) goes, rbp step
/// constants, r13 output constants, r14 u(k-1), rdi u_next(k-1), r11 w(k-1), r10 v(k),
/// rcx y_d(k), rdx L(k-1), rax the (k, t) pair of k-1 (of 0 without `stepping`), r8
/// the marks (max |e| rows, then the first-bad-step row), rsi the pool, r12 the quad.
fn body(step: &ProgramParts, output: &ProgramParts, shape: Shape, pool: &mut Pool, stepping: bool) -> Result<Body, String> {
    let Shape { p, r, m, has_w, has_v } = shape;
    let mut b = Body::default();
    let x: Vec<V> = if stepping {
        let mut input = |b: &mut Body, i: usize| -> Result<V, String> {
            Ok(match register(i, step.consts, p, r)? {
                Register::Const(c) => b.push(Op::Load(row(RBP, c)?)),
                Register::X(j) => b.push(Op::Load(row(RBX, j)?)),
                Register::U(j) => b.push(Op::Load(row(R14, j)?)),
                Register::K => b.push(Op::Broadcast(scalar(RAX, 0)?)),
                Register::T => b.push(Op::Broadcast(scalar(RAX, 1)?)),
            })
        };
        let mut next = b.program(pool, step.code, step.outputs, &mut input)?;
        if has_w {
            for (j, xj) in next.iter_mut().enumerate() {
                let w = b.push(Op::Load(row(R11, j)?));
                *xj = b.bin(VBin::Add, *xj, w);
            }
        }
        next
    } else {
        (0..p).map(|j| Ok(b.push(Op::Load(row(RBX, j)?)))).collect::<Result<_, String>>()?
    };
    // (k, t) of this step's output: the pair after k-1's, or pair 0 at k = 0
    let at = if stepping { 2 } else { 0 };
    let mut input = |b: &mut Body, i: usize| -> Result<V, String> {
        Ok(match register(i, output.consts, p, r)? {
            Register::Const(c) => b.push(Op::Load(row(R13, c)?)),
            Register::X(j) => x[j],
            Register::U(_) => return Err("internal: the output reads u".into()),
            Register::K => b.push(Op::Broadcast(scalar(RAX, at)?)),
            Register::T => b.push(Op::Broadcast(scalar(RAX, at + 1)?)),
        })
    };
    let mut y = b.program(pool, output.code, output.outputs, &mut input)?;
    if has_v {
        for (j, yj) in y.iter_mut().enumerate() {
            let v = b.push(Op::Load(row(R10, j)?));
            *yj = b.bin(VBin::Add, *yj, v);
        }
    }
    // e = y_d - y; max |e| ("a > max ? a : max"); e * 0 is NaN for a non-finite e
    let abs_mask = pool.mem(i64::MAX as u64)?;
    let zero = b.constant(pool, 0.0)?;
    let mut e = Vec::with_capacity(m);
    let mut probe: Option<V> = None;
    for (j, &yj) in y.iter().enumerate() {
        let target = b.push(Op::Broadcast(scalar(RCX, j)?));
        let ej = b.bin(VBin::Sub, target, yj);
        let mask = b.push(Op::Load(abs_mask));
        let a = b.bin(VBin::And, ej, mask);
        let old = b.push(Op::Load(row(R8, j)?));
        let mx = b.bin(VBin::MaxPd, a, old);
        b.push(Op::Store(row(R8, j)?, mx));
        let z = b.bin(VBin::Mul, ej, zero);
        probe = Some(match probe {
            Some(s) => b.bin(VBin::Add, s, z),
            None => z,
        });
        e.push(ej);
    }
    let bad_e = probe.map(|s| b.bin(VBin::Cmp(CMP_UNORD_Q), s, s));
    let inf = b.constant(pool, f64::INFINITY)?;
    let mut cand = inf;
    if stepping {
        // u_{i+1}(k-1) = u_i(k-1) + L(k-1) e(k), summed over the outputs in order
        let mut probe: Option<V> = None;
        for i in 0..r {
            let mut acc = b.push(Op::Load(row(R14, i)?));
            for (j, &ej) in e.iter().enumerate() {
                let g = b.push(Op::Broadcast(scalar(RDX, i + j * r)?));
                let ge = b.bin(VBin::Mul, g, ej);
                acc = b.bin(VBin::Add, acc, ge);
            }
            b.push(Op::Store(row(RDI, i)?, acc));
            let z = b.bin(VBin::Mul, acc, zero);
            probe = Some(match probe {
                Some(s) => b.bin(VBin::Add, s, z),
                None => z,
            });
        }
        if let Some(s) = probe {
            let bad_u = b.bin(VBin::Cmp(CMP_UNORD_Q), s, s);
            let k_before = b.push(Op::Broadcast(scalar(RAX, 0)?));
            cand = b.push(Op::Blend { f: cand, t: k_before, mask: bad_u });
        }
    }
    if let Some(mask) = bad_e {
        let k_now = b.push(Op::Broadcast(scalar(RAX, at)?));
        cand = b.push(Op::Blend { f: cand, t: k_now, mask });
    }
    let old = b.push(Op::Load(row(R8, m)?));
    let marks = b.bin(VBin::MinPd, old, cand);
    b.push(Op::Store(row(R8, m)?, marks));
    if stepping {
        // into the other buffer: x(k-1) may still be read (a state that is its own
        // next value is a load of it), and the buffers swap after the step
        for (j, &xj) in x.iter().enumerate() {
            b.push(Op::Store(row(R9, j)?, xj));
        }
    }
    Ok(b)
}
