//! The expression graph: a hash-consed DAG (so common subexpressions of f, B, A and of
//! the derivatives are shared for free), the operations' semantics (one definition, used
//! by constant folding, the setup program, the scalar and the lane interpreter, so that
//! all of them agree bit for bit), simplifying constructors and symbolic differentiation.

use std::collections::HashMap;

/// Index of a node in a [`Graph`]. Children always have smaller ids than their parents,
/// so increasing id order is a topological order.
pub(crate) type Id = u32;

/// A leaf that is not a literal.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Var {
    State(u32),
    Input(u32),
    Param(u32),
    /// The time step index k, as f64.
    K,
    /// t = k dt.
    T,
}

/// Unary operations. `Sign` is internal (the derivative of `abs`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Un {
    Neg,
    Sin,
    Cos,
    Tan,
    Exp,
    Log,
    Sqrt,
    Abs,
    Tanh,
    Sign,
}

/// Binary operations.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Bin {
    Add,
    Sub,
    Mul,
    Div,
    Pow,
    Atan2,
    Min,
    Max,
}

/// A node. Literals are keyed by their bits, so 0.0 and -0.0 are different nodes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Node {
    Const(u64),
    Var(Var),
    Un(Un, Id),
    Bin(Bin, Id, Id),
    /// `if a < b { p } else { q }` (internal: derivatives of min and max).
    Select(Id, Id, Id, Id),
}

impl Un {
    /// The operation's value. Every evaluator calls this, so all agree bit for bit.
    #[inline(always)]
    pub(crate) fn apply(self, a: f64) -> f64 {
        match self {
            Un::Neg => -a,
            Un::Sin => ilc_core::trig::sin(a),
            Un::Cos => ilc_core::trig::cos(a),
            Un::Tan => a.tan(),
            Un::Exp => a.exp(),
            Un::Log => a.ln(),
            Un::Sqrt => a.sqrt(),
            Un::Abs => a.abs(),
            Un::Tanh => a.tanh(),
            Un::Sign => sign(a),
        }
    }
}

impl Bin {
    /// The operation's value. Every evaluator calls this, so all agree bit for bit.
    #[inline(always)]
    pub(crate) fn apply(self, a: f64, b: f64) -> f64 {
        match self {
            Bin::Add => a + b,
            Bin::Sub => a - b,
            Bin::Mul => a * b,
            Bin::Div => a / b,
            Bin::Pow => a.powf(b),
            Bin::Atan2 => a.atan2(b),
            Bin::Min => min(a, b),
            Bin::Max => max(a, b),
        }
    }
}

/// sign(a) with sign(0) = 0 (the subgradient of |a| at 0 that the derivative uses) and
/// sign(NaN) = NaN.
#[inline(always)]
pub(crate) fn sign(a: f64) -> f64 {
    if a > 0.0 {
        1.0
    } else if a < 0.0 {
        -1.0
    } else if a == 0.0 {
        0.0
    } else {
        f64::NAN
    }
}

/// Python's `min(a, b)`: `b if b < a else a`. Written out rather than `f64::min` so that
/// the result for signed zeros and NaN is fixed (and documented) on every target.
#[inline(always)]
pub(crate) fn min(a: f64, b: f64) -> f64 {
    if b < a {
        b
    } else {
        a
    }
}

/// Python's `max(a, b)`: `b if b > a else a`.
#[inline(always)]
pub(crate) fn max(a: f64, b: f64) -> f64 {
    if a < b {
        b
    } else {
        a
    }
}

/// `if a < b { p } else { q }`.
#[inline(always)]
pub(crate) fn select(a: f64, b: f64, p: f64, q: f64) -> f64 {
    if a < b {
        p
    } else {
        q
    }
}

/// The hash-consed DAG.
#[derive(Debug, Clone, Default)]
pub(crate) struct Graph {
    nodes: Vec<Node>,
    index: HashMap<Node, Id>,
}

impl Graph {
    pub(crate) fn len(&self) -> usize {
        self.nodes.len()
    }

    pub(crate) fn node(&self, id: Id) -> Node {
        self.nodes[id as usize]
    }

    fn intern(&mut self, n: Node) -> Id {
        if let Some(&id) = self.index.get(&n) {
            return id;
        }
        let id = self.nodes.len() as Id;
        self.nodes.push(n);
        self.index.insert(n, id);
        id
    }

    pub(crate) fn konst(&mut self, v: f64) -> Id {
        self.intern(Node::Const(v.to_bits()))
    }

    pub(crate) fn var(&mut self, v: Var) -> Id {
        self.intern(Node::Var(v))
    }

    pub(crate) fn as_const(&self, id: Id) -> Option<f64> {
        match self.node(id) {
            Node::Const(bits) => Some(f64::from_bits(bits)),
            _ => None,
        }
    }

    fn is_value(&self, id: Id, v: f64) -> bool {
        self.as_const(id) == Some(v)
    }

    /// Whether the node is a literal +0 or -0.
    pub(crate) fn is_zero(&self, id: Id) -> bool {
        self.is_value(id, 0.0)
    }

    /// Unary node with the exact (IEEE-preserving) simplifications: constant folding and
    /// `--a = a`.
    pub(crate) fn un(&mut self, op: Un, a: Id) -> Id {
        if let Some(va) = self.as_const(a) {
            return self.konst(op.apply(va));
        }
        if let (Un::Neg, Node::Un(Un::Neg, inner)) = (op, self.node(a)) {
            return inner;
        }
        self.intern(Node::Un(op, a))
    }

    /// Binary node with the simplifications that give the same bits for every operand
    /// value: constant folding, `a*1`, `1*a`, `a/1`, `a - (+0)`, `a + (-0)`, `a**1`,
    /// `a**0 = 1`; and `a**2 -> a*a` (correctly rounded, where `pow` is within 1 ulp).
    pub(crate) fn bin(&mut self, op: Bin, a: Id, b: Id) -> Id {
        // Before folding, so that a literal square folds to the same bits as a runtime one.
        if op == Bin::Pow && self.is_value(b, 2.0) {
            return self.bin(Bin::Mul, a, a);
        }
        if let (Some(va), Some(vb)) = (self.as_const(a), self.as_const(b)) {
            return self.konst(op.apply(va, vb));
        }
        let neg_zero = |g: &Graph, id: Id| g.as_const(id).is_some_and(|v| v == 0.0 && v.is_sign_negative());
        let pos_zero = |g: &Graph, id: Id| g.as_const(id).is_some_and(|v| v == 0.0 && v.is_sign_positive());
        match op {
            Bin::Mul if self.is_value(b, 1.0) => return a,
            Bin::Mul if self.is_value(a, 1.0) => return b,
            Bin::Div if self.is_value(b, 1.0) => return a,
            Bin::Sub if pos_zero(self, b) => return a,
            Bin::Add if neg_zero(self, b) => return a,
            Bin::Add if neg_zero(self, a) => return b,
            Bin::Pow if self.is_value(b, 1.0) => return a,
            Bin::Pow if self.is_zero(b) => return self.konst(1.0),
            _ => {}
        }
        self.intern(Node::Bin(op, a, b))
    }

    /// `if a < b { p } else { q }`, folded when it can be decided.
    pub(crate) fn select(&mut self, a: Id, b: Id, p: Id, q: Id) -> Id {
        if p == q {
            return p;
        }
        if let (Some(va), Some(vb)) = (self.as_const(a), self.as_const(b)) {
            return if va < vb { p } else { q };
        }
        self.intern(Node::Select(a, b, p, q))
    }

    // Constructors for derivative terms. A literal zero here is a structural zero (the
    // derivative of something that does not depend on the variable), so 0*a = 0 and
    // 0 + a = a are applied: mathematically exact, only inf/NaN propagation differs.

    fn d_add(&mut self, a: Id, b: Id) -> Id {
        if self.is_zero(a) {
            b
        } else if self.is_zero(b) {
            a
        } else {
            self.bin(Bin::Add, a, b)
        }
    }

    fn d_sub(&mut self, a: Id, b: Id) -> Id {
        if self.is_zero(b) {
            a
        } else if self.is_zero(a) {
            self.d_neg(b)
        } else {
            self.bin(Bin::Sub, a, b)
        }
    }

    fn d_neg(&mut self, a: Id) -> Id {
        if self.is_zero(a) {
            self.konst(0.0)
        } else {
            self.un(Un::Neg, a)
        }
    }

    fn d_mul(&mut self, a: Id, b: Id) -> Id {
        if self.is_zero(a) || self.is_zero(b) {
            self.konst(0.0)
        } else {
            self.bin(Bin::Mul, a, b)
        }
    }

    fn d_div(&mut self, a: Id, b: Id) -> Id {
        if self.is_zero(a) {
            self.konst(0.0)
        } else {
            self.bin(Bin::Div, a, b)
        }
    }

    /// Ids reachable from `roots` (including them), in increasing (topological) order.
    pub(crate) fn reachable(&self, roots: &[Id], stop: impl Fn(Id) -> bool) -> Vec<Id> {
        let mut seen = vec![false; self.len()];
        let mut stack: Vec<Id> = roots.to_vec();
        let mut out = Vec::new();
        while let Some(id) = stack.pop() {
            if std::mem::replace(&mut seen[id as usize], true) {
                continue;
            }
            out.push(id);
            if stop(id) {
                continue;
            }
            match self.node(id) {
                Node::Const(_) | Node::Var(_) => {}
                Node::Un(_, a) => stack.push(a),
                Node::Bin(_, a, b) => stack.extend([a, b]),
                Node::Select(a, b, p, q) => stack.extend([a, b, p, q]),
            }
        }
        out.sort_unstable();
        out
    }

    /// For every node, whether it satisfies `leaf` or all its leaves do (one pass: ids
    /// are topological).
    pub(crate) fn closure(&self, leaf: impl Fn(Node) -> Option<bool>) -> Vec<bool> {
        let mut out: Vec<bool> = Vec::with_capacity(self.len());
        for &n in &self.nodes {
            let v = match leaf(n) {
                Some(v) => v,
                None => match n {
                    Node::Un(_, a) => out[a as usize],
                    Node::Bin(_, a, b) => out[a as usize] && out[b as usize],
                    Node::Select(a, b, p, q) => out[a as usize] && out[b as usize] && out[p as usize] && out[q as usize],
                    Node::Const(_) | Node::Var(_) => true,
                },
            };
            out.push(v);
        }
        out
    }

    /// Whether some leaf below each node satisfies `pred` (one pass).
    pub(crate) fn mentions(&self, pred: impl Fn(Var) -> bool) -> Vec<bool> {
        let all_not = self.closure(|n| match n {
            Node::Var(v) => Some(!pred(v)),
            Node::Const(_) => Some(true),
            _ => None,
        });
        all_not.into_iter().map(|b| !b).collect()
    }

    /// The derivatives of `roots` with respect to `wrt`. Derivatives of the
    /// non-differentiable functions use these subgradients: d|a| = sign(a) a' with
    /// sign(0) = 0; d min(a, b) = (b < a ? b' : a'), d max(a, b) = (a < b ? b' : a'),
    /// i.e. at a tie the first argument's derivative, matching which argument the
    /// function returns.
    pub(crate) fn derivative(&mut self, roots: &[Id], wrt: Var) -> Vec<Id> {
        let order = self.reachable(roots, |_| false);
        let mut d: HashMap<Id, Id> = HashMap::with_capacity(order.len());
        let zero = self.konst(0.0);
        let one = self.konst(1.0);
        for &id in &order {
            let dv = match self.node(id) {
                Node::Const(_) => zero,
                Node::Var(v) => {
                    if v == wrt {
                        one
                    } else {
                        zero
                    }
                }
                Node::Un(op, a) => {
                    let da = d[&a];
                    if self.is_zero(da) {
                        zero
                    } else {
                        let inner = match op {
                            Un::Neg => {
                                d.insert(id, self.d_neg(da));
                                continue;
                            }
                            Un::Sin => self.un(Un::Cos, a),
                            Un::Cos => {
                                let s = self.un(Un::Sin, a);
                                self.un(Un::Neg, s)
                            }
                            Un::Tan => {
                                // 1 + tan^2 reuses the tan node.
                                let sq = self.bin(Bin::Mul, id, id);
                                self.bin(Bin::Add, one, sq)
                            }
                            Un::Exp => id,
                            Un::Log => {
                                d.insert(id, self.d_div(da, a));
                                continue;
                            }
                            Un::Sqrt => {
                                let two = self.konst(2.0);
                                let den = self.bin(Bin::Mul, two, id);
                                d.insert(id, self.d_div(da, den));
                                continue;
                            }
                            Un::Abs => self.un(Un::Sign, a),
                            Un::Tanh => {
                                let sq = self.bin(Bin::Mul, id, id);
                                self.bin(Bin::Sub, one, sq)
                            }
                            Un::Sign => zero,
                        };
                        self.d_mul(inner, da)
                    }
                }
                Node::Bin(op, a, b) => {
                    let (da, db) = (d[&a], d[&b]);
                    self.bin_derivative(id, op, a, b, da, db)
                }
                Node::Select(a, b, p, q) => {
                    let (dp, dq) = (d[&p], d[&q]);
                    self.select(a, b, dp, dq)
                }
            };
            d.insert(id, dv);
        }
        roots.iter().map(|r| d[r]).collect()
    }

    fn bin_derivative(&mut self, id: Id, op: Bin, a: Id, b: Id, da: Id, db: Id) -> Id {
        match op {
            Bin::Add => self.d_add(da, db),
            Bin::Sub => self.d_sub(da, db),
            Bin::Mul => {
                let l = self.d_mul(da, b);
                let r = self.d_mul(a, db);
                self.d_add(l, r)
            }
            Bin::Div => {
                // (a/b)' = (a' - (a/b) b') / b: reuses the quotient.
                let q = self.d_mul(id, db);
                let num = self.d_sub(da, q);
                self.d_div(num, b)
            }
            Bin::Pow => {
                if self.is_zero(da) && self.is_zero(db) {
                    self.konst(0.0)
                } else if self.is_zero(db) {
                    // b does not depend on the variable: b a^(b-1) a'.
                    let one = self.konst(1.0);
                    let bm1 = self.bin(Bin::Sub, b, one);
                    let pw = self.bin(Bin::Pow, a, bm1);
                    let c = self.bin(Bin::Mul, b, pw);
                    self.d_mul(c, da)
                } else if self.is_zero(da) {
                    // a^b log(a) b'.
                    let la = self.un(Un::Log, a);
                    let c = self.bin(Bin::Mul, id, la);
                    self.d_mul(c, db)
                } else {
                    // a^b (b' log a + b a' / a).
                    let la = self.un(Un::Log, a);
                    let t1 = self.d_mul(db, la);
                    let ba = self.d_mul(b, da);
                    let t2 = self.d_div(ba, a);
                    let s = self.d_add(t1, t2);
                    self.d_mul(id, s)
                }
            }
            Bin::Atan2 => {
                // atan2(y, x)' = (x y' - y x') / (x^2 + y^2).
                let l = self.d_mul(b, da);
                let r = self.d_mul(a, db);
                let num = self.d_sub(l, r);
                let xx = self.bin(Bin::Mul, b, b);
                let yy = self.bin(Bin::Mul, a, a);
                let den = self.bin(Bin::Add, xx, yy);
                self.d_div(num, den)
            }
            // min(a, b) = (b < a ? b : a); max(a, b) = (a < b ? b : a).
            Bin::Min => self.select(b, a, db, da),
            Bin::Max => self.select(a, b, db, da),
        }
    }
}
