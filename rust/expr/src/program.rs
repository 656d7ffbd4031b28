//! Straight-line register programs and their interpreters.
//!
//! A [`Program`] computes a list of outputs from the registers
//! `[constants | x (p) | u (r) | k | t | temporaries]`. Everything that depends only on
//! literals and parameters is a *constant*: computed once by a setup program (again when
//! parameters change, or per lane for per-lane parameters), never per step. Temporaries
//! are allocated by liveness (a register is reused after its last read), which keeps
//! register files small enough to live on the stack.
//!
//! Register files: for the scalar interpreter a power-of-two stack array chosen by size
//! (indices are masked with `N - 1`, which the compiler proves in range, so there are no
//! bounds checks, and no unchecked access either), and above [`STACK_REGS`] a thread-local buffer; for
//! the lane interpreter always a thread-local buffer (measured faster than zeroing a
//! stack array of 128-byte registers per call). Thread-local buffers grow on a thread's
//! first call and are reused after that, so evaluation does not allocate, and no
//! register file is shared between threads: programs are `Send + Sync`.

use std::cell::RefCell;
#[cfg(all(feature = "native", any(target_arch = "x86_64", target_arch = "aarch64")))]
use std::sync::{Arc, OnceLock};

use super::graph::{max, min, select, Bin, Graph, Id, Node, Un, Var};
#[cfg(all(feature = "avx2-trials", target_arch = "x86_64", unix))]
pub(crate) use super::ins::ProgramParts;
pub(crate) use super::ins::{Ins, Reg, ACC};
pub(crate) use ilc_core::lanes::Lane;
use ilc_core::lanes::LANES;

/// Largest scalar register file kept on the stack (2 KB).
pub(crate) const STACK_REGS: usize = 256;

fn un_ins(op: Un, d: Reg, a: Reg) -> Ins {
    match op {
        Un::Neg => Ins::Neg(d, a),
        Un::Sin => Ins::Sin(d, a),
        Un::Cos => Ins::Cos(d, a),
        Un::Tan => Ins::Tan(d, a),
        Un::Exp => Ins::Exp(d, a),
        Un::Log => Ins::Log(d, a),
        Un::Sqrt => Ins::Sqrt(d, a),
        Un::Abs => Ins::Abs(d, a),
        Un::Tanh => Ins::Tanh(d, a),
        Un::Sign => Ins::Sign(d, a),
    }
}

fn bin_ins(op: Bin, d: Reg, a: Reg, b: Reg) -> Ins {
    match op {
        Bin::Add => Ins::Add(d, a, b),
        Bin::Sub => Ins::Sub(d, a, b),
        Bin::Mul => Ins::Mul(d, a, b),
        Bin::Div => Ins::Div(d, a, b),
        Bin::Pow => Ins::Pow(d, a, b),
        Bin::Atan2 => Ins::Atan2(d, a, b),
        Bin::Min => Ins::Min(d, a, b),
        Bin::Max => Ins::Max(d, a, b),
    }
}

/// What an instruction computes, before registers are assigned.
#[derive(Clone, Copy, Debug)]
enum Kind {
    Un(Un),
    Bin(Bin),
    Select,
    MulAdd,
    MulSub,
    SubMul,
}

/// An instruction over node ids.
#[derive(Clone, Copy, Debug)]
struct Item {
    id: Id,
    kind: Kind,
    args: [Id; 4],
    n: usize,
}

/// Straight-line code with its register layout.
#[derive(Clone, Debug, PartialEq)]
struct Code {
    /// Operands are registers (the lane interpreter).
    code: Vec<Ins>,
    /// The same with [`ACC`] for an operand that the previous instruction computed (the
    /// scalar interpreter keeps it in a CPU register).
    scalar_code: Vec<Ins>,
    nregs: usize,
    /// Register of each output.
    outputs: Vec<Reg>,
    /// The leaf nodes in registers `0..leaves.len()`.
    leaves: Vec<Id>,
    /// Which fixed variables are read.
    uses: [bool; 4],
}

const USES_X: usize = 0;
const USES_U: usize = 1;
const USES_K: usize = 2;
const USES_T: usize = 3;

/// Emits code for `roots`. Nodes with `is_leaf` go to registers `0..L` in id order;
/// variables to `L + fixed(var)`; operations to temporaries from `L + n_fixed`.
fn emit(graph: &Graph, roots: &[Id], is_leaf: &dyn Fn(Id) -> bool, fixed: &dyn Fn(Var) -> Option<usize>, n_fixed: usize) -> Result<Code, String> {
    let too_large = || format!("the compiled program needs more than {} registers", ACC);
    let order = graph.reachable(roots, is_leaf);
    const NONE: u32 = u32::MAX;
    let mut reg_of = vec![NONE; graph.len()];
    let mut leaves = Vec::new();
    let mut ops = Vec::new();
    let mut uses = [false; 4];
    for &id in &order {
        if is_leaf(id) {
            leaves.push(id);
        } else if let Node::Var(v) = graph.node(id) {
            match v {
                Var::State(_) => uses[USES_X] = true,
                Var::Input(_) => uses[USES_U] = true,
                Var::K => uses[USES_K] = true,
                Var::T => uses[USES_T] = true,
                Var::Param(_) => {}
            }
            let Some(f) = fixed(v) else {
                return Err(format!("internal: variable {v:?} has no register"));
            };
            reg_of[id as usize] = u32::try_from(f).map_err(|_| too_large())?;
        } else {
            ops.push(id);
        }
    }
    let nl = leaves.len();
    for (i, &id) in leaves.iter().enumerate() {
        reg_of[id as usize] = i as u32;
    }
    for &id in &order {
        if !is_leaf(id) && matches!(graph.node(id), Node::Var(_)) {
            reg_of[id as usize] += nl as u32;
        }
    }
    let base = nl + n_fixed;
    // Registers must stay below ACC, which is an operand code.
    if base >= ACC as usize {
        return Err(too_large());
    }

    let mut is_op = vec![false; graph.len()];
    for &id in &ops {
        is_op[id as usize] = true;
    }
    let children = |n: Node| -> ([Id; 4], usize) {
        match n {
            Node::Un(_, a) => ([a, 0, 0, 0], 1),
            Node::Bin(_, a, b) => ([a, b, 0, 0], 2),
            Node::Select(a, b, p, q) => ([a, b, p, q], 4),
            Node::Const(_) | Node::Var(_) => ([0; 4], 0),
        }
    };

    // Fusion: a product read only by one sum or difference is computed inside it
    // (`c + a*b` and friends; still two roundings, so the same bits, but one dispatch
    // and one trip through the register file fewer on the critical path).
    let mut readers = vec![0u32; graph.len()];
    for &id in &ops {
        let (ch, n) = children(graph.node(id));
        for &c in &ch[..n] {
            readers[c as usize] = readers[c as usize].saturating_add(1);
        }
    }
    for &r in roots {
        readers[r as usize] = u32::MAX;
    }
    let product = |c: Id| -> Option<(Id, Id)> {
        match graph.node(c) {
            Node::Bin(Bin::Mul, x, y) if is_op[c as usize] && readers[c as usize] == 1 => Some((x, y)),
            _ => None,
        }
    };
    let mut fused = vec![false; graph.len()];
    let mut items: Vec<Item> = Vec::with_capacity(ops.len());
    for &id in &ops {
        let node = graph.node(id);
        let item = match node {
            Node::Bin(op @ (Bin::Add | Bin::Sub), a, b) => match (op, product(a), product(b)) {
                (Bin::Add, _, Some((x, y))) => Some((b, Item { id, kind: Kind::MulAdd, args: [x, y, a, 0], n: 3 })),
                (Bin::Add, Some((x, y)), None) => Some((a, Item { id, kind: Kind::MulAdd, args: [x, y, b, 0], n: 3 })),
                (Bin::Sub, _, Some((x, y))) => Some((b, Item { id, kind: Kind::SubMul, args: [a, x, y, 0], n: 3 })),
                (Bin::Sub, Some((x, y)), None) => Some((a, Item { id, kind: Kind::MulSub, args: [x, y, b, 0], n: 3 })),
                _ => None,
            },
            _ => None,
        };
        let item = match item {
            Some((m, item)) => {
                fused[m as usize] = true;
                item
            }
            None => {
                let (args, n) = children(node);
                let kind = match node {
                    Node::Un(op, _) => Kind::Un(op),
                    Node::Bin(op, _, _) => Kind::Bin(op),
                    Node::Select(..) => Kind::Select,
                    Node::Const(_) | Node::Var(_) => return Err("internal: leaf emitted as operation".into()),
                };
                Item { id, kind, args, n }
            }
        };
        items.push(item);
    }
    // A fused product's item was pushed before its reader decided to absorb it.
    items.retain(|it| !fused[it.id as usize]);
    let items = schedule(items, roots, graph.len());

    // Liveness: the index of the last instruction reading each temporary.
    let mut last_use = vec![0usize; graph.len()];
    for (i, it) in items.iter().enumerate() {
        for &c in &it.args[..it.n] {
            last_use[c as usize] = i;
        }
    }
    for &r in roots {
        last_use[r as usize] = usize::MAX;
    }

    let mut free: Vec<u32> = Vec::new();
    let mut next = base;
    let mut code = Vec::with_capacity(items.len());
    let mut scalar_code = Vec::with_capacity(items.len());
    for (i, it) in items.iter().enumerate() {
        let args = &it.args[..it.n];
        let mut regs = [0 as Reg; 4];
        let mut acc_regs = [0 as Reg; 4];
        let previous = i.checked_sub(1).map(|j| items[j].id);
        for ((slot, acc_slot), &c) in regs.iter_mut().zip(acc_regs.iter_mut()).zip(args) {
            let r = reg_of[c as usize];
            if r == NONE {
                return Err("internal: operand without register".into());
            }
            *slot = r as Reg;
            *acc_slot = if previous == Some(c) { ACC } else { r as Reg };
        }
        // Free operands read for the last time here; the destination may reuse one
        // (interpreters read all operands before writing).
        for (j, &c) in args.iter().enumerate() {
            if is_op[c as usize] && last_use[c as usize] == i && !args[..j].contains(&c) {
                free.push(reg_of[c as usize]);
            }
        }
        let d = match free.pop() {
            Some(d) => d,
            None => {
                if next >= ACC as usize {
                    return Err(too_large());
                }
                next += 1;
                (next - 1) as u32
            }
        };
        reg_of[it.id as usize] = d;
        let d = d as Reg;
        let ins = |[r0, r1, r2, r3]: [Reg; 4]| match it.kind {
            Kind::Un(op) => un_ins(op, d, r0),
            Kind::Bin(op) => bin_ins(op, d, r0, r1),
            Kind::Select => Ins::Select(d, r0, r1, r2, r3),
            Kind::MulAdd => Ins::MulAdd(d, r0, r1, r2),
            Kind::MulSub => Ins::MulSub(d, r0, r1, r2),
            Kind::SubMul => Ins::SubMul(d, r0, r1, r2),
        };
        code.push(ins(regs));
        scalar_code.push(ins(acc_regs));
    }
    let mut outputs = Vec::with_capacity(roots.len());
    for &r in roots {
        let reg = reg_of[r as usize];
        if reg == NONE {
            return Err("internal: output without register".into());
        }
        outputs.push(reg as Reg);
    }
    Ok(Code { code, scalar_code, nregs: next, outputs, leaves, uses })
}

/// A rough latency of each kind of instruction, in cycles: only the ordering matters.
fn latency(kind: Kind) -> u32 {
    match kind {
        Kind::Un(Un::Neg | Un::Abs | Un::Sign) | Kind::Select | Kind::Bin(Bin::Min | Bin::Max) => 1,
        Kind::Bin(Bin::Add | Bin::Sub | Bin::Mul) => 4,
        Kind::MulAdd | Kind::MulSub | Kind::SubMul => 8,
        Kind::Bin(Bin::Div) | Kind::Un(Un::Sqrt) => 15,
        Kind::Un(_) | Kind::Bin(Bin::Pow | Bin::Atan2) => 40,
    }
}

/// Orders the instructions depth-first from the roots. Operands that need more
/// registers go first (Sethi-Ullman, which keeps long chains of sums in a few
/// registers); among equals, the one with the longest chain below it goes last, so
/// that the critical path runs in consecutive instructions (each reads the previous
/// one's result from a CPU register). Iterative: graphs can be deeper than the stack.
fn schedule(items: Vec<Item>, roots: &[Id], n_nodes: usize) -> Vec<Item> {
    const NONE: u32 = u32::MAX;
    let mut item_of = vec![NONE; n_nodes];
    for (i, it) in items.iter().enumerate() {
        item_of[it.id as usize] = i as u32;
    }
    let operands = |it: &Item| -> Vec<u32> {
        let mut v: Vec<u32> = it.args[..it.n].iter().map(|&c| item_of[c as usize]).filter(|&k| k != NONE).collect();
        v.dedup();
        v
    };
    // Items are in increasing id order, so operands come first.
    let mut depth = vec![0u32; items.len()];
    let mut need = vec![1u32; items.len()];
    for (i, it) in items.iter().enumerate() {
        let ops = operands(it);
        let below = ops.iter().map(|&k| depth[k as usize]).max().unwrap_or(0);
        depth[i] = below.saturating_add(latency(it.kind));
        let mut needs: Vec<u32> = ops.iter().map(|&k| need[k as usize]).collect();
        needs.sort_unstable_by(|a, b| b.cmp(a));
        need[i] = needs.iter().enumerate().map(|(j, &c)| c.saturating_add(j as u32)).max().unwrap_or(1).max(1);
    }
    let mut placed = vec![false; items.len()];
    let mut order = Vec::with_capacity(items.len());
    let mut stack: Vec<(u32, bool)> = Vec::new();
    for &root in roots.iter().rev() {
        if item_of[root as usize] != NONE {
            stack.push((item_of[root as usize], false));
        }
    }
    while let Some((i, expanded)) = stack.pop() {
        let iu = i as usize;
        if placed[iu] {
            continue;
        }
        if expanded {
            placed[iu] = true;
            order.push(iu);
            continue;
        }
        stack.push((i, true));
        let mut kids: Vec<u32> = operands(&items[iu]).into_iter().filter(|&k| !placed[k as usize]).collect();
        // Evaluation order: most registers first, then shallowest first.
        kids.sort_by_key(|&k| (std::cmp::Reverse(need[k as usize]), depth[k as usize]));
        // The stack pops the last pushed first.
        stack.extend(kids.into_iter().rev().map(|k| (k, false)));
    }
    order.into_iter().map(|i| items[i]).collect()
}

/// The setup program: constants from parameters. Registers `[literals | params | temps]`.
#[derive(Clone, Debug, PartialEq)]
struct Setup {
    code: Code,
    literals: Vec<f64>,
    n_params: usize,
}

impl Setup {
    fn run(&self, params: &[f64]) -> Vec<f64> {
        let mut regs = vec![0.0; self.code.nregs.max(self.literals.len() + self.n_params)];
        regs[..self.literals.len()].copy_from_slice(&self.literals);
        for (r, &v) in regs[self.literals.len()..].iter_mut().zip(params.iter().take(self.n_params)) {
            *r = v;
        }
        exec(&self.code.scalar_code, regs.as_mut_slice());
        self.code.outputs.iter().map(|&o| regs[o as usize]).collect()
    }
}

/// A compiled program: outputs as functions of (x, u, k, t), constants precomputed.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Program {
    /// For the lane interpreter.
    code: Vec<Ins>,
    /// For the scalar interpreter (with [`ACC`] operands).
    scalar_code: Vec<Ins>,
    nregs: usize,
    outputs: Vec<Reg>,
    uses: [bool; 4],
    p: usize,
    r: usize,
    setup: Setup,
    /// Constant registers for the current parameter values.
    consts: Vec<f64>,
    /// The scalar register file before a step: the constants, then zeros, as long as
    /// the stack file it is copied into (one fixed-size copy instead of zeroing the file
    /// and copying the constants in a loop).
    init: Vec<f64>,
    /// The constants broadcast to lanes (for lane evaluation without per-lane ones).
    lane_consts: Vec<Lane>,
    native: NativeCode,
}

/// A program's native code: compiled on the first evaluation of a program marked
/// [`Program::hot`], shared by its clones. Not part of equality (it is a function of
/// the instructions).
#[derive(Clone, Default)]
struct NativeCode {
    hot: bool,
    #[cfg(all(feature = "native", any(target_arch = "x86_64", target_arch = "aarch64")))]
    code: Arc<OnceLock<Option<super::exec::Native>>>,
}

impl PartialEq for NativeCode {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl std::fmt::Debug for NativeCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NativeCode").field("hot", &self.hot).finish()
    }
}

/// Largest program compiled to native code (compilation time grows with size; a
/// program this long already spends its time in arithmetic, not dispatch).
#[cfg(all(feature = "native", any(target_arch = "x86_64", target_arch = "aarch64")))]
const NATIVE_MAX_INSTRUCTIONS: usize = 20_000;

/// Length of the scalar register file for `nregs` registers: a power of two with the
/// last slot unwritten (see [`ACC`]), or exactly `nregs` above [`STACK_REGS`].
fn file_len(nregs: usize) -> usize {
    if nregs < STACK_REGS {
        (nregs + 1).next_power_of_two().max(16)
    } else {
        nregs
    }
}

fn init_file(consts: &[f64], nregs: usize) -> Vec<f64> {
    let mut init = vec![0.0; file_len(nregs).max(consts.len())];
    init[..consts.len()].copy_from_slice(consts);
    init
}

impl Program {
    /// Compiles `roots`. `constant[id]` says whether a node depends only on literals and
    /// parameters.
    pub(crate) fn compile(graph: &Graph, roots: &[Id], constant: &[bool], p: usize, r: usize, params: &[f64]) -> Result<Program, String> {
        let is_const = |id: Id| constant[id as usize];
        let fixed = move |v: Var| match v {
            Var::State(i) => Some(i as usize),
            Var::Input(i) => Some(p + i as usize),
            Var::K => Some(p + r),
            Var::T => Some(p + r + 1),
            Var::Param(_) => None,
        };
        let step = emit(graph, roots, &is_const, &fixed, p + r + 2)?;
        let is_literal = |id: Id| matches!(graph.node(id), Node::Const(_));
        let param = |v: Var| match v {
            Var::Param(i) => Some(i as usize),
            _ => None,
        };
        let setup_code = emit(graph, &step.leaves, &is_literal, &param, params.len())?;
        let literals = setup_code.leaves.iter().map(|&id| graph.as_const(id).unwrap_or(f64::NAN)).collect();
        let setup = Setup { code: setup_code, literals, n_params: params.len() };
        let mut program = Program {
            code: step.code,
            scalar_code: step.scalar_code,
            nregs: step.nregs,
            outputs: step.outputs,
            uses: step.uses,
            p,
            r,
            setup,
            consts: Vec::new(),
            init: Vec::new(),
            lane_consts: Vec::new(),
            native: NativeCode::default(),
        };
        program.set_params(params);
        Ok(program)
    }

    /// Marks the program as evaluated at every step: it is compiled to native code on
    /// its first evaluation.
    pub(crate) fn hot(mut self) -> Self {
        self.native.hot = true;
        self
    }

    /// The native code, compiled now if this is the first call.
    #[cfg(all(feature = "native", any(target_arch = "x86_64", target_arch = "aarch64")))]
    #[inline]
    fn native(&self) -> Option<&super::exec::Native> {
        if !self.native.hot {
            return None;
        }
        self.native
            .code
            .get_or_init(|| {
                if self.code.len() > NATIVE_MAX_INSTRUCTIONS {
                    return None;
                }
                let layout =
                    super::native::Layout { consts: self.consts.len(), p: self.p, r: self.r, reads_x: self.uses[USES_X], reads_u: self.uses[USES_U] };
                super::exec::Native::compile(&self.code, &self.outputs, layout)
            })
            .as_ref()
    }

    /// Whether evaluations run native code (compiling it now if needed).
    pub(crate) fn is_native(&self) -> bool {
        #[cfg(all(feature = "native", any(target_arch = "x86_64", target_arch = "aarch64")))]
        return self.native().is_some();
        #[cfg(not(all(feature = "native", any(target_arch = "x86_64", target_arch = "aarch64"))))]
        return false;
    }

    /// Recomputes the constants for new parameter values.
    pub(crate) fn set_params(&mut self, params: &[f64]) {
        self.consts = self.setup.run(params);
        self.init = init_file(&self.consts, self.nregs);
        self.lane_consts = self.consts.iter().map(|&c| [c; LANES]).collect();
    }

    /// The constants for the given parameter values (one lane's worth).
    pub(crate) fn consts_for(&self, params: &[f64]) -> Vec<f64> {
        self.setup.run(params)
    }

    /// What the AVX2 trial kernel compiles.
    #[cfg(all(feature = "avx2-trials", target_arch = "x86_64", unix))]
    pub(crate) fn kernel_parts(&self) -> ProgramParts<'_> {
        ProgramParts { code: &self.code, outputs: &self.outputs, consts: self.consts.len(), reads_u: self.uses[USES_U] }
    }

    pub(crate) fn instructions(&self) -> usize {
        self.code.len()
    }

    pub(crate) fn registers(&self) -> usize {
        self.nregs
    }

    pub(crate) fn n_consts(&self) -> usize {
        self.consts.len()
    }

    pub(crate) fn n_outputs(&self) -> usize {
        self.outputs.len()
    }

    /// Evaluates at (k, t, x, u) into `out` (output i into `out[i]`; outputs beyond
    /// `out` are dropped): native code where there is some and `out` holds every
    /// output, else the interpreter.
    #[inline]
    pub(crate) fn eval_into(&self, k: usize, t: f64, x: &[f64], u: &[f64], out: &mut [f64]) {
        #[cfg(all(feature = "native", any(target_arch = "x86_64", target_arch = "aarch64")))]
        if let Some(native) = self.native() {
            if native.eval(&self.consts, x, u, k as f64, t, out) {
                return;
            }
        }
        self.eval(k, t, x, u, |i, v| {
            if let Some(o) = out.get_mut(i) {
                *o = v;
            }
        })
    }

    /// Evaluates at (k, t, x, u) by the interpreter and calls `emit(i, value)` for
    /// every output i.
    #[inline]
    pub(crate) fn eval(&self, k: usize, t: f64, x: &[f64], u: &[f64], emit: impl FnMut(usize, f64)) {
        // `<`, not `<=`: the last slot stays unwritten (see ACC).
        let n = self.nregs;
        if n < 16 {
            self.eval_in(&mut self.file::<16>(), false, k, t, x, u, emit)
        } else if n < 32 {
            self.eval_in(&mut self.file::<32>(), false, k, t, x, u, emit)
        } else if n < 64 {
            self.eval_in(&mut self.file::<64>(), false, k, t, x, u, emit)
        } else if n < 128 {
            self.eval_in(&mut self.file::<128>(), false, k, t, x, u, emit)
        } else if n < STACK_REGS {
            self.eval_in(&mut self.file::<STACK_REGS>(), false, k, t, x, u, emit)
        } else {
            let mut emit = emit;
            with_scratch(&SCRATCH, n, 0.0, |regs| self.eval_in(regs, true, k, t, x, u, &mut emit))
        }
    }

    /// A stack register file holding the constants.
    #[inline(always)]
    fn file<const N: usize>(&self) -> [f64; N] {
        match self.init.get(..N).map(<[f64; N]>::try_from) {
            Some(Ok(file)) => file,
            // Unreachable (init is as long as the file), but zeros then constants is
            // still right.
            _ => {
                let mut file = [0.0; N];
                for (f, &c) in file.iter_mut().zip(&self.consts) {
                    *f = c;
                }
                file
            }
        }
    }

    /// Runs on `regs`, which holds the constants unless `load_consts`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn eval_in<R: Regs + ?Sized>(&self, regs: &mut R, load_consts: bool, k: usize, t: f64, x: &[f64], u: &[f64], mut emit: impl FnMut(usize, f64)) {
        let nc = self.consts.len();
        if load_consts {
            for (i, &c) in self.consts.iter().enumerate() {
                regs.set(i, c);
            }
        }
        if self.uses[USES_X] {
            for (i, &v) in x.iter().take(self.p).enumerate() {
                regs.set(nc + i, v);
            }
        }
        if self.uses[USES_U] {
            for (i, &v) in u.iter().take(self.r).enumerate() {
                regs.set(nc + self.p + i, v);
            }
        }
        if self.uses[USES_K] {
            regs.set(nc + self.p + self.r, k as f64);
        }
        if self.uses[USES_T] {
            regs.set(nc + self.p + self.r + 1, t);
        }
        exec(&self.scalar_code, regs);
        for (i, &o) in self.outputs.iter().enumerate() {
            emit(i, regs.get(o as usize));
        }
    }

    /// Evaluates [`LANES`] instances at once. `consts` are per-lane constants (from
    /// [`Program::consts_for`]) or `None` for this program's own, broadcast.
    #[inline]
    pub(crate) fn eval_lanes_into(&self, consts: Option<&[Lane]>, k: usize, t: f64, x: &[Lane], u: &[Lane], out: &mut [Lane]) {
        #[cfg(all(feature = "native", any(target_arch = "x86_64", target_arch = "aarch64")))]
        if let Some(native) = self.native() {
            // `false` also for a sin argument outside the lane kernel's range.
            if native.eval_lanes(consts.unwrap_or(&self.lane_consts), x, u, k as f64, t, out) {
                return;
            }
        }
        self.eval_lanes(consts, k, t, x, u, |i, v| {
            if let Some(o) = out.get_mut(i) {
                *o = *v;
            }
        })
    }

    /// [`Program::eval_lanes_into`] by the interpreter, calling `emit(i, lanes)` for
    /// every output i.
    #[inline]
    pub(crate) fn eval_lanes(&self, consts: Option<&[Lane]>, k: usize, t: f64, x: &[Lane], u: &[Lane], emit: impl FnMut(usize, &Lane)) {
        let consts = consts.unwrap_or(&self.lane_consts);
        // A thread-local register file: measured faster than a stack array here,
        // which would have to be zeroed (128 bytes per register) on every call.
        let mut emit = emit;
        with_scratch(&LANE_SCRATCH, self.nregs, [0.0; LANES], |regs| {
            // Compiled for AVX2 too (4 lanes per instruction instead of 2); the same
            // operations without FMA, so the same bits.
            ilc_core::lanes::run(LaneEval { program: self, regs, consts, k, t, x, u, emit: &mut emit })
        })
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn eval_lanes_in<R: LaneRegs + ?Sized>(
        &self,
        regs: &mut R,
        consts: &[Lane],
        k: usize,
        t: f64,
        x: &[Lane],
        u: &[Lane],
        mut emit: impl FnMut(usize, &Lane),
    ) {
        let nc = self.consts.len();
        for (i, v) in consts.iter().take(nc).enumerate() {
            regs.set(i, *v);
        }
        if self.uses[USES_X] {
            for (i, v) in x.iter().take(self.p).enumerate() {
                regs.set(nc + i, *v);
            }
        }
        if self.uses[USES_U] {
            for (i, v) in u.iter().take(self.r).enumerate() {
                regs.set(nc + self.p + i, *v);
            }
        }
        if self.uses[USES_K] {
            regs.set(nc + self.p + self.r, [k as f64; LANES]);
        }
        if self.uses[USES_T] {
            regs.set(nc + self.p + self.r + 1, [t; LANES]);
        }
        exec_lanes(&self.code, regs);
        for (i, &o) in self.outputs.iter().enumerate() {
            emit(i, &regs.get(o as usize));
        }
    }
}

/// One lane evaluation, as a [`ilc_core::lanes::Kernel`].
struct LaneEval<'a, F> {
    program: &'a Program,
    regs: &'a mut [Lane],
    consts: &'a [Lane],
    k: usize,
    t: f64,
    x: &'a [Lane],
    u: &'a [Lane],
    emit: &'a mut F,
}

impl<F: FnMut(usize, &Lane)> ilc_core::lanes::Kernel for LaneEval<'_, F> {
    type Output = ();
    #[inline(always)]
    fn run_portable(self) {
        let LaneEval { program, regs, consts, k, t, x, u, emit } = self;
        program.eval_lanes_in(regs, consts, k, t, x, u, emit)
    }
}

thread_local! {
    static SCRATCH: RefCell<Vec<f64>> = const { RefCell::new(Vec::new()) };
    static LANE_SCRATCH: RefCell<Vec<Lane>> = const { RefCell::new(Vec::new()) };
}

/// Runs `f` on a thread-local buffer of at least `n` registers (grown once, then reused;
/// a fresh buffer if the thread-local one is unavailable, which cannot happen in normal
/// use but must not panic).
fn with_scratch<T: Copy + 'static, O>(
    key: &'static std::thread::LocalKey<RefCell<Vec<T>>>,
    n: usize,
    zero: T,
    mut f: impl FnMut(&mut [T]) -> O,
) -> O {
    let done = key.try_with(|cell| {
        let mut buf = cell.try_borrow_mut().ok()?;
        if buf.len() < n {
            buf.resize(n, zero);
        }
        Some(f(&mut buf[..n]))
    });
    match done {
        Ok(Some(out)) => out,
        _ => f(&mut vec![zero; n]),
    }
}

/// A scalar register file.
pub(crate) trait Regs {
    fn get(&self, i: usize) -> f64;
    fn set(&mut self, i: usize, v: f64);
    /// Operand `i`: a register, or `acc` for [`ACC`].
    fn operand(&self, i: Reg, acc: f64) -> f64;
}

impl<const N: usize> Regs for [f64; N] {
    #[inline(always)]
    fn get(&self, i: usize) -> f64 {
        const { assert!(N.is_power_of_two()) };
        self[i & (N - 1)]
    }
    #[inline(always)]
    fn operand(&self, i: Reg, acc: f64) -> f64 {
        // ACC masks to slot N - 1, which is never written: the load does not wait for
        // a store, and the select can be a cmov.
        let v = self[i as usize & (N - 1)];
        if i == ACC {
            acc
        } else {
            v
        }
    }
    #[inline(always)]
    fn set(&mut self, i: usize, v: f64) {
        self[i & (N - 1)] = v;
    }
}

impl Regs for [f64] {
    #[inline(always)]
    fn get(&self, i: usize) -> f64 {
        self[i]
    }
    #[inline(always)]
    fn operand(&self, i: Reg, acc: f64) -> f64 {
        if i == ACC {
            acc
        } else {
            self[i as usize]
        }
    }
    #[inline(always)]
    fn set(&mut self, i: usize, v: f64) {
        self[i] = v;
    }
}

/// A lane register file.
pub(crate) trait LaneRegs {
    fn get(&self, i: usize) -> Lane;
    fn set(&mut self, i: usize, v: Lane);
}

impl LaneRegs for [Lane] {
    #[inline(always)]
    fn get(&self, i: usize) -> Lane {
        self[i]
    }
    #[inline(always)]
    fn set(&mut self, i: usize, v: Lane) {
        self[i] = v;
    }
}

#[inline(always)]
fn exec<R: Regs + ?Sized>(code: &[Ins], r: &mut R) {
    let mut acc = 0.0;
    macro_rules! o {
        ($i:ident) => {
            r.operand($i, acc)
        };
    }
    for &ins in code {
        let (d, v) = match ins {
            Ins::Add(d, a, b) => (d, Bin::Add.apply(o!(a), o!(b))),
            Ins::Sub(d, a, b) => (d, Bin::Sub.apply(o!(a), o!(b))),
            Ins::Mul(d, a, b) => (d, Bin::Mul.apply(o!(a), o!(b))),
            Ins::Div(d, a, b) => (d, Bin::Div.apply(o!(a), o!(b))),
            Ins::Pow(d, a, b) => (d, Bin::Pow.apply(o!(a), o!(b))),
            Ins::Atan2(d, a, b) => (d, Bin::Atan2.apply(o!(a), o!(b))),
            Ins::Min(d, a, b) => (d, min(o!(a), o!(b))),
            Ins::Max(d, a, b) => (d, max(o!(a), o!(b))),
            Ins::Neg(d, a) => (d, Un::Neg.apply(o!(a))),
            Ins::Sin(d, a) => (d, Un::Sin.apply(o!(a))),
            Ins::Cos(d, a) => (d, Un::Cos.apply(o!(a))),
            Ins::Tan(d, a) => (d, Un::Tan.apply(o!(a))),
            Ins::Exp(d, a) => (d, Un::Exp.apply(o!(a))),
            Ins::Log(d, a) => (d, Un::Log.apply(o!(a))),
            Ins::Sqrt(d, a) => (d, Un::Sqrt.apply(o!(a))),
            Ins::Abs(d, a) => (d, Un::Abs.apply(o!(a))),
            Ins::Tanh(d, a) => (d, Un::Tanh.apply(o!(a))),
            Ins::Sign(d, a) => (d, Un::Sign.apply(o!(a))),
            Ins::Select(d, a, b, p, q) => (d, select(o!(a), o!(b), o!(p), o!(q))),
            Ins::MulAdd(d, a, b, c) => (d, Bin::Add.apply(Bin::Mul.apply(o!(a), o!(b)), o!(c))),
            Ins::MulSub(d, a, b, c) => (d, Bin::Sub.apply(Bin::Mul.apply(o!(a), o!(b)), o!(c))),
            Ins::SubMul(d, a, b, c) => (d, Bin::Sub.apply(o!(a), Bin::Mul.apply(o!(b), o!(c)))),
        };
        r.set(d as usize, v);
        acc = v;
    }
}

#[inline(always)]
fn exec_lanes<R: LaneRegs + ?Sized>(code: &[Ins], r: &mut R) {
    macro_rules! b {
        ($f:expr, $d:ident, $a:ident, $b:ident) => {{
            let (x, y) = (r.get($a as usize), r.get($b as usize));
            let mut o = [0.0; LANES];
            for l in 0..LANES {
                o[l] = $f(x[l], y[l]);
            }
            r.set($d as usize, o)
        }};
    }
    macro_rules! u {
        ($op:expr, $d:ident, $a:ident) => {{
            let x = r.get($a as usize);
            let mut o = [0.0; LANES];
            for l in 0..LANES {
                o[l] = $op.apply(x[l]);
            }
            r.set($d as usize, o)
        }};
    }
    macro_rules! t {
        ($f:expr, $d:ident, $a:ident, $b:ident, $c:ident) => {{
            let (x, y, z) = (r.get($a as usize), r.get($b as usize), r.get($c as usize));
            let mut o = [0.0; LANES];
            for l in 0..LANES {
                o[l] = $f(x[l], y[l], z[l]);
            }
            r.set($d as usize, o)
        }};
    }
    for &ins in code {
        match ins {
            Ins::Add(d, a, c) => b!(|x, y| Bin::Add.apply(x, y), d, a, c),
            Ins::Sub(d, a, c) => b!(|x, y| Bin::Sub.apply(x, y), d, a, c),
            Ins::Mul(d, a, c) => b!(|x, y| Bin::Mul.apply(x, y), d, a, c),
            Ins::Div(d, a, c) => b!(|x, y| Bin::Div.apply(x, y), d, a, c),
            Ins::Pow(d, a, c) => b!(|x, y| Bin::Pow.apply(x, y), d, a, c),
            Ins::Atan2(d, a, c) => b!(|x, y| Bin::Atan2.apply(x, y), d, a, c),
            Ins::Min(d, a, c) => b!(min, d, a, c),
            Ins::Max(d, a, c) => b!(max, d, a, c),
            Ins::Neg(d, a) => u!(Un::Neg, d, a),
            // Branch-free, so that these vectorise (the same bits as Un::apply).
            Ins::Sin(d, a) => {
                let mut o = [0.0; LANES];
                ilc_core::trig::sin_lanes(&r.get(a as usize), &mut o);
                r.set(d as usize, o)
            }
            Ins::Cos(d, a) => {
                let mut o = [0.0; LANES];
                ilc_core::trig::cos_lanes(&r.get(a as usize), &mut o);
                r.set(d as usize, o)
            }
            Ins::Tan(d, a) => u!(Un::Tan, d, a),
            Ins::Exp(d, a) => u!(Un::Exp, d, a),
            Ins::Log(d, a) => u!(Un::Log, d, a),
            Ins::Sqrt(d, a) => u!(Un::Sqrt, d, a),
            Ins::Abs(d, a) => u!(Un::Abs, d, a),
            Ins::Tanh(d, a) => u!(Un::Tanh, d, a),
            Ins::Sign(d, a) => u!(Un::Sign, d, a),
            Ins::Select(d, a, c, p, q) => {
                let (x, y, pv, qv) = (r.get(a as usize), r.get(c as usize), r.get(p as usize), r.get(q as usize));
                let mut o = [0.0; LANES];
                for l in 0..LANES {
                    o[l] = select(x[l], y[l], pv[l], qv[l]);
                }
                r.set(d as usize, o)
            }
            Ins::MulAdd(d, a, b, c) => t!(|x, y, z| Bin::Add.apply(Bin::Mul.apply(x, y), z), d, a, b, c),
            Ins::MulSub(d, a, b, c) => t!(|x, y, z| Bin::Sub.apply(Bin::Mul.apply(x, y), z), d, a, b, c),
            Ins::SubMul(d, a, b, c) => t!(|x, y, z| Bin::Sub.apply(x, Bin::Mul.apply(y, z)), d, a, b, c),
        }
    }
}
