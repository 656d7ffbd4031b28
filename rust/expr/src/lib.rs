//! # ilc-expr
//!
//! Expression plants for [`ilc_core`]: a nonlinear plant (1)-(2) given as strings,
//! compiled once into straight-line register programs and evaluated at native speed.
//! A crate of its own so that the core builds without a code generator.
//!
//! Features (both on by default; the Python wheel enables both):
//! * `native`: the step and output programs as machine code (Cranelift) where it has a
//!   backend (x86-64, aarch64). Without it, the interpreter runs them, with the same
//!   bits, and Cranelift is not compiled.
//! * `avx2-trials` (implies `native`): in a batch on x86-64 with AVX2 (Unix), a lane
//!   group's whole trial as one function of AVX2 code from the crate's own encoder
//!   (`avx2.rs`). Without it, lane groups run step by step, with the same bits.
//!
//! ```text
//! x(k+1) = f(x, k) + B(x, k) u(k)        (1)
//! y(k)   = A(k) x(k)                     (2)
//! ```
//!
//! An [`ExpressionPlantSpec`] names the p states, the r inputs and the parameters (with
//! their values), gives dt, and gives f (p strings), B (p x r strings) and A (m x p
//! strings). [`ExpressionPlant::new`] parses, simplifies, differentiates and compiles
//! them; the result implements [`Plant`] and also evaluates [`LANES`] plants at a time
//! ([`ExpressionPlant::step_lanes`], [`ExpressionPlant::lanes`] for per-lane parameters).
//!
//! ```
//! use ilc_expr::{ExpressionPlant, ExpressionPlantSpec};
//! use ilc_core::Plant;
//!
//! // A damped pendulum driven by a torque, Euler-discretised.
//! let spec = ExpressionPlantSpec::new(0.01)
//!     .states(["theta", "omega"])
//!     .inputs(["tau"])
//!     .parameter("g_over_l", 9.81)
//!     .parameter("c", 0.1)
//!     .f(["theta + dt*omega", "omega - dt*(g_over_l*sin(theta) + c*omega)"])
//!     .b([["0"], ["dt"]])
//!     .a([["1", "0"]]);
//! let plant = ExpressionPlant::new(&spec)?;
//! let mut next = [0.0; 2];
//! plant.step(0, &[0.1, 0.0], &[1.0], &mut next);
//! assert_eq!(next[0], 0.1);
//! assert!(!plant.input_matrix_depends_on_state());
//! # Ok::<(), ilc_core::IlcError>(())
//! ```
//!
//! # Grammar
//!
//! Python's expression syntax, restricted to real arithmetic:
//!
//! ```text
//! expr   := term  (('+' | '-') term)*            left-associative
//! term   := unary (('*' | '/') unary)*           left-associative
//! unary  := ('+' | '-') unary | power
//! power  := atom ['**' unary]                    right-associative
//! atom   := number | name | name '(' expr (',' expr)* ')' | '(' expr ')'
//! number := digits ['.' [digits]] [exponent] | '.' digits [exponent]
//! exponent := ('e' | 'E') ['+' | '-'] digits
//! ```
//!
//! Precedence, loosest first: `+ -`, then `* /`, then unary `+ -`, then `**`. As in
//! Python, `**` binds tighter than a unary minus on its left and looser than one on its
//! right: `-2**2 == -4`, `2**-1 == 0.5`, `2**3**2 == 512`, `-x**2 == -(x**2)`.
//! Whitespace between tokens (space, tab, form feed, line breaks) is ignored; a line
//! break may come anywhere, as inside Python's parentheses (the one place where a string
//! Python's `eval` would refuse is accepted). Other characters, Unicode spaces such as
//! U+00A0 included, are refused, as Python refuses them. Positions in error messages
//! are 0-based character indices.
//!
//! Names:
//!
//! * the user's states (in f and B; not in A) and parameters;
//! * `k` (the step index, as f64), `t` (= k dt), `dt` (the plant's time step), `pi` and
//!   `e` (the constants): reserved, no state, input or parameter may take these names;
//! * functions, reserved as names: `sin cos tan exp log sqrt abs tanh` (one argument),
//!   `atan2(y, x)`, `min(a, b)`, `max(a, b)`, `pow(a, b)` (two). `log` is the natural
//!   logarithm; `min(a, b)` is Python's `b if b < a else a`, `max(a, b)` is
//!   `b if b > a else a`; `pow(a, b)` is `a**b`.
//!
//! Inputs do not appear in expressions: they enter through B. A may not mention states.
//! Out-of-domain arguments give NaN or infinities (IEEE), not errors; the rollout
//! reports a non-finite state as a divergence. Anything else that is not in the grammar
//! (unknown names, wrong argument counts, `^`, `%`, `//`, unbalanced parentheses,
//! trailing tokens, empty strings, nesting deeper than 200 levels, any non-ASCII
//! character) is an [`IlcError::InvalidParameter`] with
//! `what = "expression"` and a message like `f[1]: unknown name 'omegax' at position 12`
//! (expressions are named `f[i]`, `B[i][j]`, `A[i][j]`). No input string can panic.
//!
//! # Evaluation
//!
//! All numbers are f64 (where Python's integers are exact, `2**60 + 1 - 2**60` is 0
//! here). `sin` and `cos` are the core's ([`ilc_core::trig`], as in the built-in single
//! link, within about an ulp of libm's), every other operation the Rust `f64` method
//! (`f64::powf`, `f64::exp`, ..., which call the platform's libm, as CPython's `math`
//! module does), evaluated in the order
//! written, with no fused multiply-add. Compilation only does what cannot change a bit:
//! it folds literal-only subexpressions with those same functions, computes everything
//! that depends only on literals and parameters once (not per step; again after
//! [`ExpressionPlant::set_parameters`]), shares common subexpressions, and drops `a*1`,
//! `1*a`, `a/1`, `a - (+0)`, `a + (-0)`, `a**1`, `--a`, and `a**0` (= 1). Two deliberate
//! exceptions: `a**2` is computed as `a*a` (correctly rounded; `pow` is within 1 ulp of
//! it), and a B or A entry that is the literal `0` contributes nothing (not `0*u`, which
//! would be NaN for an infinite u). So
//! `x_next[i] = f[i] + B[i][0] u[0] + B[i][1] u[1] + ...`, summed left to right, and
//! `y[i] = A[i][0] x[0] + A[i][1] x[1] + ...`. The lane evaluators run the same program
//! with the same functions, so each lane gives the same bits as the scalar step.
//!
//! # Derivatives
//!
//! [`Plant::state_jacobian`] and [`ExpressionPlant::input_matrix_jacobian`] are exact:
//! symbolic derivatives, compiled like the plant (for p^2 (1 + r) up to
//! [`MAX_DERIVATIVE_ENTRIES`]; above, central differences). At the kinks of the non-smooth
//! functions they use the usual subgradients: `d|a| = sign(a) a'` with `sign(0) = 0`;
//! `d min(a, b)` is `b'` if `b < a` else `a'`, and `d max(a, b)` is `b'` if `b > a`
//! else `a'` (at a tie the first argument's, the one the function returns).
//!
//! # Speed
//!
//! With the `native` feature, the step and output programs run as machine code where
//! Cranelift has a backend (x86-64, aarch64): compiled on their first evaluation,
//! instruction for instruction, so with the interpreter's bits (see `native.rs`;
//! [`ExpressionPlant::runs_native_code`] says which runs). With `avx2-trials`, in a batch
//! on x86-64 with AVX2, a lane group's whole trial (step, output, error, law (3)) runs as
//! one function of 256-bit code (`avx2.rs`), with the same bits. The rest of this section is about the interpreter, which runs
//! elsewhere, for the other programs (derivatives, B, A) and for lane groups with a
//! `sin` argument of magnitude 1e5 or more.
//!
//! Scalar programs run from a register file on the stack (a thread-local buffer above
//! 255 registers), lane programs from a thread-local buffer, so a step does not allocate
//! (after a thread's first lane call) and a plant is `Send + Sync`. Products read once
//! by a sum are fused into it (`c + a*b`, still two roundings), and instructions are
//! ordered so that the longest dependency chain runs in consecutive instructions, whose
//! results the scalar interpreter passes in a CPU register. When A depends on neither k
//! nor t, [`Plant::output`] skips the interpreter and computes `y = A x` directly, over
//! the same entries in the same order (the same bits).
//! `cargo run --release -p ilc-expr --example expr_speed` compares with the built-in
//! [`ilc_core::plants::SingleLink`].

// `unsafe` lives in one module only (exec: mapping and calling generated code), each
// block with its invariant.
#![deny(unsafe_code)]

#[cfg(all(feature = "avx2-trials", target_arch = "x86_64", unix))]
pub(crate) mod avx2;
#[cfg(all(feature = "native", any(target_arch = "x86_64", target_arch = "aarch64")))]
#[allow(unsafe_code)]
mod exec;
mod graph;
mod ins;
mod lane_batch;
#[cfg(all(feature = "native", any(target_arch = "x86_64", target_arch = "aarch64")))]
mod native;
mod parse;
mod program;

use std::collections::HashMap;
use std::fmt;

use ilc_core::nalgebra::DMatrix;

use self::graph::{Bin, Graph, Id, Node, Var};
use self::parse::{Context, Symbol, FUNCTIONS};
use self::program::Program;
use ilc_core::lanes::{Lane, LANES};
use ilc_core::Plant;
use ilc_core::{check_positive, IlcError};

/// The strings and values that define an [`ExpressionPlant`].
///
/// Fill the fields directly or chain the builder methods:
/// `ExpressionPlantSpec::new(dt).states([...]).inputs([...]).parameter(name, value)
/// .f([...]).b([[...], ...]).a([[...], ...])`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ExpressionPlantSpec {
    /// State names, p >= 1 (`x[0]`, `x[1]`, ... in this order).
    pub states: Vec<String>,
    /// Input names, r >= 1. They only fix r and the order of u: inputs enter through B.
    pub inputs: Vec<String>,
    /// Parameter names and values (finite).
    pub parameters: Vec<(String, f64)>,
    /// The sampling interval (> 0); `t = k dt`, and `dt` is a name in expressions.
    pub dt: f64,
    /// f: p expressions over states, parameters, k, t.
    pub f: Vec<String>,
    /// B: p rows of r expressions over states, parameters, k, t.
    pub b: Vec<Vec<String>>,
    /// A: m >= 1 rows of p expressions over parameters, k, t.
    pub a: Vec<Vec<String>>,
}

impl ExpressionPlantSpec {
    /// An empty spec with sampling interval `dt`.
    #[must_use]
    pub fn new(dt: f64) -> Self {
        ExpressionPlantSpec { dt, ..Default::default() }
    }

    /// Sets the state names.
    #[must_use]
    pub fn states<I: IntoIterator<Item = S>, S: Into<String>>(mut self, names: I) -> Self {
        self.states = names.into_iter().map(Into::into).collect();
        self
    }

    /// Sets the input names.
    #[must_use]
    pub fn inputs<I: IntoIterator<Item = S>, S: Into<String>>(mut self, names: I) -> Self {
        self.inputs = names.into_iter().map(Into::into).collect();
        self
    }

    /// Adds a parameter.
    #[must_use]
    pub fn parameter(mut self, name: impl Into<String>, value: f64) -> Self {
        self.parameters.push((name.into(), value));
        self
    }

    /// Sets f.
    #[must_use]
    pub fn f<I: IntoIterator<Item = S>, S: Into<String>>(mut self, exprs: I) -> Self {
        self.f = exprs.into_iter().map(Into::into).collect();
        self
    }

    /// Sets B (rows of expressions).
    #[must_use]
    pub fn b<R: IntoIterator<Item = I>, I: IntoIterator<Item = S>, S: Into<String>>(mut self, rows: R) -> Self {
        self.b = rows.into_iter().map(|row| row.into_iter().map(Into::into).collect()).collect();
        self
    }

    /// Sets A (rows of expressions).
    #[must_use]
    pub fn a<R: IntoIterator<Item = I>, I: IntoIterator<Item = S>, S: Into<String>>(mut self, rows: R) -> Self {
        self.a = rows.into_iter().map(|row| row.into_iter().map(Into::into).collect()).collect();
        self
    }

    /// The built-in single link (eqs. 23-26) written as expressions over the constants
    /// its step uses, so that an [`ExpressionPlant`] of it computes the same arithmetic
    /// bit for bit.
    pub fn single_link(link: &ilc_core::plants::SingleLink) -> Self {
        let (inv_n, dt, dt_over_j, damping, gravity_torque) = link.step_constants();
        ExpressionPlantSpec::new(dt)
            .states(["x1", "x2"])
            .inputs(["u"])
            .parameter("inv_n", inv_n)
            .parameter("dt_over_j", dt_over_j)
            .parameter("damping", damping)
            .parameter("gravity_torque", gravity_torque)
            .f(["x1 + dt*x2", "x2 + dt_over_j*(-damping*x2 - gravity_torque*sin(x1*inv_n))"])
            .b([["0"], ["dt_over_j"]])
            .a([["inv_n", "0"], ["0", "inv_n"]])
    }
}

/// Sizes of a compiled program, for diagnostics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProgramSize {
    /// Instructions run per evaluation.
    pub instructions: usize,
    /// Registers (constants, inputs, temporaries).
    pub registers: usize,
    /// Constants precomputed from literals and parameters.
    pub constants: usize,
}

/// A plant (1)-(2) compiled from an [`ExpressionPlantSpec`]. See the
/// [module documentation](self) for the grammar and the evaluation rules.
///
/// `Clone`, `Send + Sync`; two plants are equal when their specs (including parameter
/// values) are.
#[derive(Clone)]
pub struct ExpressionPlant {
    spec: ExpressionPlantSpec,
    p: usize,
    r: usize,
    m: usize,
    params: Vec<f64>,
    b_depends_on_state: bool,
    /// When A does not depend on k or t: y = A x as a sparse product over the entries
    /// that are not the literal 0, in the program's order (so the same bits), without
    /// the interpreter.
    constant_output: Option<ConstantOutput>,
    step: Program,
    output: Program,
    input_matrix: Program,
    output_matrix: Program,
    /// `None` above [`MAX_DERIVATIVE_ENTRIES`] (finite differences then).
    jacobian: Option<Program>,
    input_jacobian: Option<Program>,
    /// Batch trials as AVX2 code, one per (w, v) noise combination: compiled on first
    /// use, shared by clones (they do not depend on parameter values).
    #[cfg(all(feature = "avx2-trials", target_arch = "x86_64", unix))]
    trial_kernels: std::sync::Arc<[std::sync::OnceLock<Option<exec::TrialKernel>>; 4]>,
}

/// Largest p^2 (1 + r) for which the derivatives are compiled symbolically: beyond it
/// (about 1000 states with one input) the programs would be large enough to matter,
/// and [`Plant::state_jacobian`] and [`ExpressionPlant::input_matrix_jacobian`] use
/// central differences instead.
pub const MAX_DERIVATIVE_ENTRIES: usize = 1 << 20;

/// A constant A: per row, the (column, value) of each entry that is not the literal 0.
#[derive(Debug, Clone, PartialEq)]
struct ConstantOutput {
    rows: Vec<Vec<(usize, f64)>>,
    /// Per row, the columns of the entries that are not the literal 0.
    columns: Vec<Vec<usize>>,
}

impl ConstantOutput {
    /// Reads the entry values from the output-matrix program (constant in k).
    fn refresh(&mut self, output_matrix: &Program, m: usize) {
        let mut values = vec![0.0; output_matrix.n_outputs()];
        output_matrix.eval(0, 0.0, &[], &[], |i, v| {
            if let Some(slot) = values.get_mut(i) {
                *slot = v;
            }
        });
        self.rows = self
            .columns
            .iter()
            .enumerate()
            .map(|(i, cols)| cols.iter().map(|&j| (j, values.get(j * m + i).copied().unwrap_or(f64::NAN))).collect())
            .collect();
    }
}

fn invalid(what: &'static str, message: String) -> IlcError {
    IlcError::InvalidParameter { what, message }
}

fn is_identifier(name: &str) -> bool {
    let mut chars = name.chars();
    chars.next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_') && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// The names every expression has, which no state, input or parameter may take: one
/// rule for all, so that a name never means two things (a parameter `dt` would change
/// the expressions' dt but not the plant's time step).
const RESERVED: [(&str, &str); 5] = [
    ("k", "k is the time step"),
    ("t", "t = k dt"),
    ("dt", "the plant's time step"),
    ("pi", "the constant 3.14159..."),
    ("e", "the constant 2.71828..."),
];

/// The symbol table: functions, k, t, user names, then the constants.
fn symbols(spec: &ExpressionPlantSpec) -> Result<HashMap<String, Symbol>, IlcError> {
    let mut names: HashMap<String, Symbol> = HashMap::new();
    for (name, f) in FUNCTIONS {
        names.insert(name.to_string(), Symbol::Func(f));
    }
    names.insert("k".into(), Symbol::Var(Var::K));
    names.insert("t".into(), Symbol::Var(Var::T));
    let mut kinds: HashMap<&str, &str> = HashMap::new();
    let groups: [(&'static str, &str, Vec<&String>); 3] = [
        ("states", "state", spec.states.iter().collect()),
        ("inputs", "input", spec.inputs.iter().collect()),
        ("parameters", "parameter", spec.parameters.iter().map(|(n, _)| n).collect()),
    ];
    for (what, kind, list) in groups {
        for (i, name) in list.into_iter().enumerate() {
            if !is_identifier(name) {
                return Err(invalid(what, format!("{kind} name {name:?} is not an identifier (a letter or '_', then letters, digits, '_')")));
            }
            match name.as_str() {
                n if RESERVED.iter().any(|(r, _)| *r == n) => {
                    let meaning = RESERVED.iter().find(|(r, _)| *r == n).map_or("", |(_, m)| *m);
                    return Err(invalid(what, format!("{kind} name '{n}' is reserved ({meaning}); choose another")));
                }
                n if FUNCTIONS.iter().any(|(f, _)| *f == n) => {
                    return Err(invalid(what, format!("{kind} name '{n}' collides with the function {n}()")))
                }
                _ => {}
            }
            if let Some(other) = kinds.insert(name.as_str(), kind) {
                return Err(invalid(what, format!("name '{name}' is used twice ({other} and {kind})")));
            }
            let i = i as u32;
            let var = match kind {
                "state" => Var::State(i),
                "input" => Var::Input(i),
                _ => Var::Param(i),
            };
            names.insert(name.clone(), Symbol::Var(var));
        }
    }
    for (name, value) in [("dt", spec.dt), ("pi", std::f64::consts::PI), ("e", std::f64::consts::E)] {
        names.insert(name.to_string(), Symbol::Const(value));
    }
    Ok(names)
}

/// Column-major flattening of a rows x cols matrix of ids.
fn column_major(rows: &[Vec<Id>], n_rows: usize, n_cols: usize) -> Vec<Id> {
    let mut out = Vec::with_capacity(n_rows * n_cols);
    for j in 0..n_cols {
        for row in rows.iter().take(n_rows) {
            out.push(row[j]);
        }
    }
    out
}

impl ExpressionPlant {
    /// Parses, checks, differentiates and compiles the spec.
    ///
    /// # Errors
    ///
    /// [`IlcError::DimensionMismatch`] when f, B or A do not have the shapes the
    /// names imply; [`IlcError::InvalidParameter`] for dt <= 0 or not finite, a
    /// non-finite parameter, a name that is not an identifier, is reserved (`k`, `t`, `dt`, `pi`, `e`, a
    /// function) or used twice, and for any expression that does not parse (with
    /// `what = "expression"` and the expression's name and position in the message).
    pub fn new(spec: &ExpressionPlantSpec) -> Result<Self, IlcError> {
        check_positive("dt", spec.dt)?;
        let (p, r, m) = (spec.states.len(), spec.inputs.len(), spec.a.len());
        if p == 0 {
            return Err(invalid("states", "at least one state is needed".into()));
        }
        if r == 0 {
            return Err(invalid("inputs", "at least one input is needed".into()));
        }
        if m == 0 {
            return Err(invalid("A", "at least one output row is needed".into()));
        }
        let shape = |what: &'static str, expected: String, got: String| IlcError::DimensionMismatch { what, expected, got };
        if spec.f.len() != p {
            return Err(shape("f", format!("{p} expressions (one per state)"), format!("{}", spec.f.len())));
        }
        if spec.b.len() != p {
            return Err(shape("B", format!("{p} rows (one per state)"), format!("{} rows", spec.b.len())));
        }
        for (i, row) in spec.b.iter().enumerate() {
            if row.len() != r {
                return Err(shape("B", format!("{r} entries per row (one per input)"), format!("{} in row {i}", row.len())));
            }
        }
        for (i, row) in spec.a.iter().enumerate() {
            if row.len() != p {
                return Err(shape("A", format!("{p} entries per row (one per state)"), format!("{} in row {i}", row.len())));
            }
        }
        for (name, value) in &spec.parameters {
            if !value.is_finite() {
                return Err(invalid("parameters", format!("parameter '{name}' must be finite, got {value}")));
            }
        }
        let names = symbols(spec)?;

        let mut g = Graph::default();
        let parse = |g: &mut Graph, src: &str, label: String, ctx: Context| {
            parse::parse(src, g, &names, ctx, &spec.states, &spec.inputs)
                .map_err(|e| invalid("expression", format!("{label}: {} at position {}", e.message, e.position)))
        };
        let mut f = Vec::with_capacity(p);
        for (i, s) in spec.f.iter().enumerate() {
            f.push(parse(&mut g, s, format!("f[{i}]"), Context::StateDependent)?);
        }
        let mut b = Vec::with_capacity(p);
        for (i, row) in spec.b.iter().enumerate() {
            let mut ids = Vec::with_capacity(r);
            for (j, s) in row.iter().enumerate() {
                ids.push(parse(&mut g, s, format!("B[{i}][{j}]"), Context::StateDependent)?);
            }
            b.push(ids);
        }
        let mut a = Vec::with_capacity(m);
        for (i, row) in spec.a.iter().enumerate() {
            let mut ids = Vec::with_capacity(p);
            for (j, s) in row.iter().enumerate() {
                ids.push(parse(&mut g, s, format!("A[{i}][{j}]"), Context::OutputMatrix)?);
            }
            a.push(ids);
        }

        // x_next[i] = f[i] + B[i][0] u[0] + ..., literal-zero entries dropped.
        let mut next = Vec::with_capacity(p);
        for i in 0..p {
            let mut acc = f[i];
            for (j, &bij) in b[i].iter().enumerate() {
                if g.is_zero(bij) {
                    continue;
                }
                let uj = g.var(Var::Input(j as u32));
                let term = g.bin(Bin::Mul, bij, uj);
                acc = g.bin(Bin::Add, acc, term);
            }
            next.push(acc);
        }
        // y[i] = A[i][0] x[0] + ..., literal-zero entries dropped.
        let mut y = Vec::with_capacity(m);
        for row in &a {
            let mut acc: Option<Id> = None;
            for (j, &aij) in row.iter().enumerate() {
                if g.is_zero(aij) {
                    continue;
                }
                let xj = g.var(Var::State(j as u32));
                let term = g.bin(Bin::Mul, aij, xj);
                acc = Some(match acc {
                    None => term,
                    Some(s) => g.bin(Bin::Add, s, term),
                });
            }
            y.push(acc.unwrap_or_else(|| g.konst(0.0)));
        }
        let b_flat = column_major(&b, p, r);
        let a_flat = column_major(&a, m, p);
        // Jacobian column j = d x_next / d x_j; stored column-major like nalgebra.
        let symbolic = p.checked_mul(p).and_then(|pp| pp.checked_mul(1 + r)).is_some_and(|n| n <= MAX_DERIVATIVE_ENTRIES);
        let (mut jac, mut djb) = (Vec::new(), Vec::new());
        if symbolic {
            for j in 0..p {
                jac.extend(g.derivative(&next, Var::State(j as u32)));
            }
            for l in 0..p {
                djb.extend(g.derivative(&b_flat, Var::State(l as u32)));
            }
        }

        let constant = g.closure(|n| match n {
            Node::Const(_) | Node::Var(Var::Param(_)) => Some(true),
            Node::Var(_) => Some(false),
            _ => None,
        });
        let mentions_state = g.mentions(|v| matches!(v, Var::State(_)));
        let a_constant = a_flat.iter().all(|&id| constant[id as usize]);
        let columns: Vec<Vec<usize>> =
            a.iter().map(|row| row.iter().enumerate().filter(|(_, &id)| !g.is_zero(id)).map(|(j, _)| j).collect()).collect();
        let b_depends_on_state = b_flat.iter().any(|&id| mentions_state[id as usize]);

        let params: Vec<f64> = spec.parameters.iter().map(|(_, v)| *v).collect();
        let compile = |roots: &[Id]| {
            Program::compile(&g, roots, &constant, p, r, &params).map_err(|e| invalid("expression", format!("program too large: {e}")))
        };
        let output_matrix = compile(&a_flat)?;
        let constant_output = a_constant.then(|| {
            let mut out = ConstantOutput { rows: Vec::new(), columns };
            out.refresh(&output_matrix, m);
            out
        });
        Ok(ExpressionPlant {
            spec: spec.clone(),
            p,
            r,
            m,
            b_depends_on_state,
            constant_output,
            step: compile(&next)?.hot(),
            output: compile(&y)?.hot(),
            input_matrix: compile(&b_flat)?,
            output_matrix,
            jacobian: if symbolic { Some(compile(&jac)?) } else { None },
            input_jacobian: if symbolic { Some(compile(&djb)?) } else { None },
            params,
            #[cfg(all(feature = "avx2-trials", target_arch = "x86_64", unix))]
            trial_kernels: Default::default(),
        })
    }

    /// The spec the plant was compiled from (with the current parameter values).
    pub fn spec(&self) -> &ExpressionPlantSpec {
        &self.spec
    }

    /// The sampling interval.
    pub fn dt(&self) -> f64 {
        self.spec.dt
    }

    /// The current value of a parameter, `None` if there is no such parameter.
    pub fn parameter(&self, name: &str) -> Option<f64> {
        self.spec.parameters.iter().find(|(n, _)| n == name).map(|(_, v)| *v)
    }

    /// Changes one parameter without recompiling (only the precomputed constants are
    /// recomputed).
    ///
    /// # Errors
    ///
    /// [`IlcError::InvalidParameter`] for an unknown name or a non-finite value.
    pub fn set_parameter(&mut self, name: &str, value: f64) -> Result<(), IlcError> {
        let Some(i) = self.spec.parameters.iter().position(|(n, _)| n == name) else {
            return Err(invalid("parameters", format!("unknown parameter '{name}'")));
        };
        let mut values = self.params.clone();
        values[i] = value;
        self.set_parameters(&values)
    }

    /// Changes all parameters (in the order of the spec) without recompiling.
    ///
    /// # Errors
    ///
    /// [`IlcError::DimensionMismatch`] for the wrong number of values,
    /// [`IlcError::InvalidParameter`] for a non-finite one.
    pub fn set_parameters(&mut self, values: &[f64]) -> Result<(), IlcError> {
        ilc_core::check_len("parameters", values.len(), self.params.len())?;
        ilc_core::check_finite("parameters", values)?;
        self.params.copy_from_slice(values);
        for ((_, v), &nv) in self.spec.parameters.iter_mut().zip(values) {
            *v = nv;
        }
        for prog in self.programs_mut() {
            prog.set_params(values);
        }
        if let Some(out) = self.constant_output.as_mut() {
            out.refresh(&self.output_matrix, self.m);
        }
        Ok(())
    }

    fn programs_mut(&mut self) -> impl Iterator<Item = &mut Program> {
        [&mut self.step, &mut self.output, &mut self.input_matrix, &mut self.output_matrix]
            .into_iter()
            .chain(self.jacobian.as_mut())
            .chain(self.input_jacobian.as_mut())
    }

    /// Whether the step and output run as native code (compiled on their first
    /// evaluation, here if not yet): true with the `native` feature where Cranelift has a backend (x86-64,
    /// aarch64), false where the interpreter runs them. Both give the same bits.
    pub fn runs_native_code(&self) -> bool {
        self.step.is_native() && self.output.is_native()
    }

    /// The AVX2 trial kernel for a lane group with or without state noise w and output
    /// noise v (compiled now if this is the first call); `None` where there is none.
    #[cfg(all(feature = "avx2-trials", target_arch = "x86_64", unix))]
    pub(crate) fn trial_kernel(&self, has_w: bool, has_v: bool) -> Option<&exec::TrialKernel> {
        let shape = avx2::Shape { p: self.p, r: self.r, m: self.m, has_w, has_v };
        self.trial_kernels[usize::from(has_w) * 2 + usize::from(has_v)]
            .get_or_init(|| exec::TrialKernel::compile(self.step.kernel_parts(), self.output.kernel_parts(), shape))
            .as_ref()
    }

    /// Sizes of the step program (x_next from x, u, k).
    pub fn step_program_size(&self) -> ProgramSize {
        ProgramSize { instructions: self.step.instructions(), registers: self.step.registers(), constants: self.step.n_consts() }
    }

    #[inline]
    fn time(&self, k: usize) -> f64 {
        k as f64 * self.spec.dt
    }

    /// dB/dx: writes `dB(x, k)/dx_l` (p x r) into `out[l]` for l = 0..p. Exact (symbolic);
    /// all zero when [`Plant::input_matrix_depends_on_state`] is false. Matrices must be
    /// p x r; extra matrices or entries are left alone.
    pub fn input_matrix_jacobian(&self, k: usize, x: &[f64], out: &mut [DMatrix<f64>]) {
        let pr = self.p * self.r;
        let Some(program) = &self.input_jacobian else {
            self.input_matrix_differences(k, x, out);
            return;
        };
        program.eval(k, self.time(k), x, &[], |i, v| {
            if let Some(slot) = out.get_mut(i / pr).and_then(|mat| mat.as_mut_slice().get_mut(i % pr)) {
                *slot = v;
            }
        });
    }

    /// dB/dx by central differences (above [`MAX_DERIVATIVE_ENTRIES`]).
    fn input_matrix_differences(&self, k: usize, x: &[f64], out: &mut [DMatrix<f64>]) {
        let mut xp = x.to_vec();
        let mut plus = DMatrix::zeros(self.p, self.r);
        let mut minus = DMatrix::zeros(self.p, self.r);
        for (l, mat) in out.iter_mut().enumerate().take(self.p.min(x.len())) {
            let h = 1e-6 * x[l].abs().max(1.0);
            xp[l] = x[l] + h;
            self.input_matrix(k, &xp, &mut plus);
            xp[l] = x[l] - h;
            self.input_matrix(k, &xp, &mut minus);
            xp[l] = x[l];
            for (o, (a, b)) in mat.as_mut_slice().iter_mut().zip(plus.iter().zip(minus.iter())) {
                *o = (a - b) / (2.0 * h);
            }
        }
    }

    /// [`Plant::step`] for [`LANES`] plants at once, all with this plant's parameters:
    /// `x[i][l]` is state i of lane l, `u[j][l]` input j of lane l. Gives the same bits
    /// as [`Plant::step`] lane by lane. `x`, `u`, `x_next` should have p, r, p rows;
    /// missing rows read as 0, extra rows are ignored.
    pub fn step_lanes(&self, k: usize, x: &[[f64; LANES]], u: &[[f64; LANES]], x_next: &mut [[f64; LANES]]) {
        self.step.eval_lanes_into(None, k, self.time(k), x, u, x_next);
    }

    /// [`Plant::output`] for [`LANES`] plants at once (layout as in
    /// [`ExpressionPlant::step_lanes`]).
    pub fn output_lanes(&self, k: usize, x: &[[f64; LANES]], y: &mut [[f64; LANES]]) {
        self.output.eval_lanes_into(None, k, self.time(k), x, &[], y);
    }

    /// [`LANES`] copies of this plant with their own parameter values: `values[i][l]` is
    /// parameter i (in the order of the spec) of lane l. The constants are computed
    /// here, once per lane, so the lane steps cost the same as
    /// [`ExpressionPlant::step_lanes`].
    ///
    /// # Errors
    ///
    /// [`IlcError::DimensionMismatch`] unless there is one row per parameter,
    /// [`IlcError::InvalidParameter`] for a non-finite value.
    pub fn lanes(&self, values: &[[f64; LANES]]) -> Result<LanePlants<'_>, IlcError> {
        ilc_core::check_len("parameters", values.len(), self.params.len())?;
        for (i, row) in values.iter().enumerate() {
            if let Some(l) = row.iter().position(|v| !v.is_finite()) {
                return Err(invalid("parameters", format!("parameter '{}' of lane {l} must be finite, got {}", self.spec.parameters[i].0, row[l])));
            }
        }
        let per_lane = |prog: &Program| {
            let mut out = vec![[0.0; LANES]; prog.n_consts()];
            let mut lane_params = vec![0.0; values.len()];
            for l in 0..LANES {
                for (lp, row) in lane_params.iter_mut().zip(values) {
                    *lp = row[l];
                }
                for (slot, c) in out.iter_mut().zip(prog.consts_for(&lane_params)) {
                    slot[l] = c;
                }
            }
            out
        };
        Ok(LanePlants { plant: self, step: per_lane(&self.step), output: per_lane(&self.output) })
    }
}

/// [`LANES`] instances of one [`ExpressionPlant`] with per-lane parameter values, from
/// [`ExpressionPlant::lanes`]. Lane l gives the same bits as a plant with lane l's
/// parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct LanePlants<'a> {
    plant: &'a ExpressionPlant,
    step: Vec<[f64; LANES]>,
    output: Vec<[f64; LANES]>,
}

impl LanePlants<'_> {
    /// `x_next = f(x, k) + B(x, k) u` per lane (layout as in
    /// [`ExpressionPlant::step_lanes`]).
    pub fn step_lanes(&self, k: usize, x: &[[f64; LANES]], u: &[[f64; LANES]], x_next: &mut [[f64; LANES]]) {
        self.plant.step.eval_lanes_into(Some(&self.step), k, self.plant.time(k), x, u, x_next);
    }

    /// `y = A(k) x` per lane.
    pub fn output_lanes(&self, k: usize, x: &[[f64; LANES]], y: &mut [[f64; LANES]]) {
        self.plant.output.eval_lanes_into(Some(&self.output), k, self.plant.time(k), x, &[], y);
    }
}

/// The tables and buffers of a lane group's fused trials: a trial of [`LANES`] plants
/// (step, output, error, law (3)) as one function of AVX2 code (`avx2.rs`), where there
/// is one. Owned here so that the batch does not reach into the encoder.
#[derive(Debug)]
#[cfg_attr(not(all(feature = "avx2-trials", target_arch = "x86_64", unix)), allow(dead_code))]
pub(crate) struct FusedTrial {
    /// L(k), column-major, for k = 0..n.
    gains: Vec<f64>,
    /// (k, t) for k = 0..=n.
    kt: Vec<f64>,
    x: Vec<Lane>,
    x_next: Vec<Lane>,
    u_next: Vec<Lane>,
    marks: Vec<Lane>,
}

impl FusedTrial {
    /// For trials of n steps of a p-state, r-input, m-output plant with time step `dt`,
    /// under law (3) with `gains` (L(k) column-major, k = 0..n).
    pub(crate) fn new(gains: Vec<f64>, dt: f64, n: usize, p: usize, r: usize, m: usize) -> FusedTrial {
        FusedTrial {
            gains,
            // t as ExpressionPlant::time computes it
            kt: (0..=n).flat_map(|k| [k as f64, k as f64 * dt]).collect(),
            x: vec![[0.0; LANES]; p],
            x_next: vec![[0.0; LANES]; p],
            u_next: vec![[0.0; LANES]; n * r],
            marks: vec![[0.0; LANES]; m + 1],
        }
    }

    /// One trial of `lanes` from x(0) = `x0`, by the kernel of `kernel_of` (a plant with
    /// the same expressions) for noise `(has_w, has_v)` (`wv`: the draws). `true` with
    /// `u` the next input and the metrics written, or `false` with nothing changed
    /// (no kernel here, or a sin argument outside the lane kernel's range: then the
    /// trial runs step by step).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn run(
        &mut self,
        kernel_of: &ExpressionPlant,
        lanes: &LanePlants,
        (has_w, has_v): (bool, bool),
        x0: &[Lane],
        u: &mut Vec<Lane>,
        wv: (&[Lane], &[Lane]),
        reference: &[f64],
        max_abs: &mut [Lane],
        bad: &mut [Option<usize>; LANES],
    ) -> bool {
        #[cfg(all(feature = "avx2-trials", target_arch = "x86_64", unix))]
        {
            let Some(kernel) = kernel_of.trial_kernel(has_w, has_v) else { return false };
            let m = max_abs.len();
            self.x.copy_from_slice(x0);
            self.marks[..m].fill([0.0; LANES]);
            self.marks[m] = [f64::INFINITY; LANES];
            let data = exec::TrialData {
                x: &mut self.x,
                x_next: &mut self.x_next,
                step_consts: &lanes.step,
                output_consts: &lanes.output,
                u,
                u_next: &mut self.u_next,
                w: wv.0,
                v: wv.1,
                reference,
                gains: &self.gains,
                kt: &self.kt,
                marks: &mut self.marks,
            };
            if !kernel.run(data) {
                return false;
            }
            std::mem::swap(u, &mut self.u_next);
            max_abs.copy_from_slice(&self.marks[..m]);
            for (b, &k) in bad.iter_mut().zip(&self.marks[m]) {
                *b = (k != f64::INFINITY).then_some(k as usize);
            }
            true
        }
        #[cfg(not(all(feature = "avx2-trials", target_arch = "x86_64", unix)))]
        {
            let _ = (kernel_of, lanes, has_w, has_v, x0, u, wv, reference, max_abs, bad);
            false
        }
    }
}

impl PartialEq for ExpressionPlant {
    fn eq(&self, other: &Self) -> bool {
        self.spec == other.spec
    }
}

impl fmt::Debug for ExpressionPlant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ExpressionPlant")
            .field("spec", &self.spec)
            .field("step_program", &self.step_program_size())
            .field("input_matrix_depends_on_state", &self.b_depends_on_state)
            .finish()
    }
}

impl Plant for ExpressionPlant {
    fn state_dim(&self) -> usize {
        self.p
    }
    fn input_dim(&self) -> usize {
        self.r
    }
    fn output_dim(&self) -> usize {
        self.m
    }

    #[inline]
    fn step(&self, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) {
        self.step.eval_into(k, self.time(k), x, u, x_next);
    }

    #[inline]
    fn output(&self, k: usize, x: &[f64], y: &mut [f64]) {
        if let Some(out) = &self.constant_output {
            for (yi, row) in y.iter_mut().zip(&out.rows) {
                // The program's sum: first term, then left to right; 0 for no terms.
                let mut terms = row.iter().map(|&(j, a)| a * x.get(j).copied().unwrap_or(0.0));
                *yi = match terms.next() {
                    Some(first) => terms.fold(first, |acc, t| acc + t),
                    None => 0.0,
                };
            }
            return;
        }
        self.output.eval_into(k, self.time(k), x, &[], y);
    }

    fn input_matrix(&self, k: usize, x: &[f64], out: &mut DMatrix<f64>) {
        let out = out.as_mut_slice();
        self.input_matrix.eval(k, self.time(k), x, &[], |i, v| {
            if let Some(o) = out.get_mut(i) {
                *o = v;
            }
        });
    }

    fn output_matrix(&self, k: usize, out: &mut DMatrix<f64>) {
        let out = out.as_mut_slice();
        self.output_matrix.eval(k, self.time(k), &[], &[], |i, v| {
            if let Some(o) = out.get_mut(i) {
                *o = v;
            }
        });
    }

    fn input_matrix_depends_on_state(&self) -> bool {
        self.b_depends_on_state
    }

    /// Batches get lane kernels of law (3) (lane_batch.rs).
    fn lane_batch(&self) -> Option<&dyn ilc_core::LaneBatch> {
        Some(self)
    }

    fn state_jacobian(&self, k: usize, x: &[f64], u: &[f64], out: &mut DMatrix<f64>) {
        let Some(program) = &self.jacobian else {
            ilc_core::finite_difference_jacobian(self, k, x, u, out);
            return;
        };
        let out = out.as_mut_slice();
        program.eval(k, self.time(k), x, u, |i, v| {
            if let Some(o) = out.get_mut(i) {
                *o = v;
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_send_sync<T: Send + Sync>() {}

    #[test]
    fn expr_plant_is_send_sync() {
        assert_send_sync::<ExpressionPlant>();
        assert_send_sync::<LanePlants<'static>>();
    }

    #[test]
    fn expr_registers_are_reused() {
        // A long chain needs few registers thanks to liveness.
        let f = (0..200).map(|i| format!("sin(x + {i})")).collect::<Vec<_>>().join(" + ");
        let spec = ExpressionPlantSpec::new(0.1).states(["x"]).inputs(["u"]).f([f]).b([["1"]]).a([["1"]]);
        let plant = ExpressionPlant::new(&spec).unwrap();
        let size = plant.step_program_size();
        let temporaries = size.registers - size.constants - (1 + 1 + 2);
        assert!(temporaries <= 4, "{size:?}");
    }

    /// A small generator of valid expressions over x1, x2, k, t and a parameter.
    struct Gen(u64);

    impl Gen {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
        fn pick<'a>(&mut self, items: &[&'a str]) -> &'a str {
            items[(self.next() % items.len() as u64) as usize]
        }
        fn expr(&mut self, depth: usize) -> String {
            let leaves = ["x1", "x2", "w", "k", "t", "0.5", "-1.5", "0", "3"];
            if depth == 0 || self.next().is_multiple_of(4) {
                return self.pick(&leaves).to_string();
            }
            let a = self.expr(depth - 1);
            let b = self.expr(depth - 1);
            match self.next() % 6 {
                0 => format!("-{a}"),
                1 => format!("{}({a})", self.pick(&["sin", "cos", "tan", "exp", "log", "sqrt", "abs", "tanh"])),
                2 => format!("{}({a}, {b})", self.pick(&["atan2", "min", "max", "pow"])),
                _ => format!("{a} {} {b}", self.pick(&["+", "-", "*", "/", "**"])),
            }
        }
    }

    /// Native code and the interpreter give the same bits, for one plant and for lanes,
    /// on random programs and on inputs with signed zeros, infinities, NaN and sin
    /// arguments outside the lane kernel's range (which send a group back to the
    /// interpreter). The Jacobians (never native in use) are compiled here too, for
    /// their selects and sign functions.
    #[test]
    fn native_code_equals_the_interpreter_bit_for_bit() {
        let specials = [0.0, -0.0, 1.0, -2.5, std::f64::consts::FRAC_PI_4, 1e-300, 1e5, -3e7, f64::INFINITY, f64::NEG_INFINITY, f64::NAN];
        let same = |a: f64, b: f64| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan());
        let mut g = Gen(0x2545_F491_4F6C_DD1D);
        let mut native = 0;
        for case in 0..600 {
            let (f1, f2, b) = (g.expr(4), g.expr(4), g.expr(2));
            let spec = ExpressionPlantSpec::new(0.1)
                .states(["x1", "x2"])
                .inputs(["u"])
                .parameter("w", 1.25)
                .f([f1.as_str(), f2.as_str()])
                .b([["1"], [b.as_str()]])
                .a([["w", "0"], ["1", "sin(k)"]]);
            let plant = match ExpressionPlant::new(&spec) {
                Ok(p) => p,
                Err(e) => panic!("{f1:?}, {f2:?}, {b:?}: {e}"),
            };
            if plant.runs_native_code() {
                native += 1;
            }
            let value = |g: &mut Gen| {
                let r = g.next();
                if r.is_multiple_of(5) {
                    specials[(r / 5 % specials.len() as u64) as usize]
                } else {
                    ((r >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 8.0
                }
            };
            for k in [0usize, 3, 17] {
                let t = k as f64 * 0.1;
                let mut xl = [[0.0; LANES]; 2];
                let mut ul = [[0.0; LANES]; 1];
                for row in xl.iter_mut().chain(ul.iter_mut()) {
                    for v in row.iter_mut() {
                        *v = value(&mut g);
                    }
                }
                let jacobian = plant.jacobian.clone().map(Program::hot);
                let programs = [Some(&plant.step), Some(&plant.output), jacobian.as_ref()];
                for (program, inputs) in programs.into_iter().flatten().zip([1, 0, 1]) {
                    let n_out = program.n_outputs();
                    let mut lanes_native = vec![[0.0; LANES]; n_out];
                    program.eval_lanes_into(None, k, t, &xl, &ul[..inputs], &mut lanes_native);
                    let mut lanes_interp = vec![[0.0; LANES]; n_out];
                    program.eval_lanes(None, k, t, &xl, &ul[..inputs], |i, v| lanes_interp[i] = *v);
                    for l in 0..LANES {
                        let (x, u) = ([xl[0][l], xl[1][l]], [ul[0][l]]);
                        let mut one_native = vec![0.0; n_out];
                        program.eval_into(k, t, &x, &u[..inputs], &mut one_native);
                        let mut one_interp = vec![0.0; n_out];
                        program.eval(k, t, &x, &u[..inputs], |i, v| one_interp[i] = v);
                        for i in 0..n_out {
                            let what = format!("case {case} ({f1:?}, {f2:?}, {b:?}) k {k} lane {l} output {i} at x {x:?} u {u:?}");
                            assert!(same(one_native[i], one_interp[i]), "{what}: native {} vs {}", one_native[i], one_interp[i]);
                            assert!(same(lanes_native[i][l], one_interp[i]), "{what}: native lanes {} vs {}", lanes_native[i][l], one_interp[i]);
                            assert!(same(lanes_interp[i][l], one_interp[i]), "{what}: lanes {}", lanes_interp[i][l]);
                        }
                    }
                }
            }
        }
        // Not a comparison of the interpreter with itself: on these machines every
        // program was native code (unless the portable switch turned it off).
        #[cfg(not(all(feature = "native", any(target_arch = "x86_64", target_arch = "aarch64"))))]
        {
            assert_eq!(native, 0, "native code ran without the native feature");
            eprintln!("skipped: the native-code half of the comparison (built without native code: the interpreter only)");
        }
        #[cfg(all(feature = "native", any(target_arch = "x86_64", target_arch = "aarch64")))]
        if ilc_core::lanes::portable() {
            assert_eq!(native, 0, "ILC_PORTABLE=1 but native code ran");
            eprintln!("skipped: the native-code half of the comparison (ILC_PORTABLE=1: the interpreter only)");
        } else {
            assert_eq!(native, 600);
        }
    }
}

/// The crate's readme (README.md), so that `cargo test --doc` compiles and runs its
/// example.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
