//! A linear time-varying plant, x(k+1) = A_k x(k) + B_k u(k), y(k) = C_k x(k).
//!
//! Naming: this module uses the state-space names A_k, B_k, C_k. In the paper's
//! notation f(x, k) = A_k x, B(x, k) = B_k, and the paper's output matrix A(k) is C_k.

use nalgebra::{DMatrix, DVectorView, DVectorViewMut};

use crate::error::{check_finite, IlcError};
use crate::plant::Plant;

/// A matrix that is either the same at every step or given per step k = 0, 1, ...
#[derive(Debug, Clone, PartialEq)]
pub enum MatrixSequence {
    /// The same matrix at every step.
    Constant(DMatrix<f64>),
    /// One matrix per step; all of the same shape.
    PerStep(Vec<DMatrix<f64>>),
}

impl MatrixSequence {
    fn at(&self, k: usize) -> &DMatrix<f64> {
        match self {
            MatrixSequence::Constant(m) => m,
            // k < len is guaranteed by the horizon check of the rollout (max_horizon).
            MatrixSequence::PerStep(ms) => &ms[k],
        }
    }

    fn shape(&self) -> (usize, usize) {
        self.at(0).shape()
    }

    fn steps(&self) -> Option<usize> {
        match self {
            MatrixSequence::Constant(_) => None,
            MatrixSequence::PerStep(ms) => Some(ms.len()),
        }
    }

    fn validate(&self, what: &'static str, rows: usize, cols: usize) -> Result<(), IlcError> {
        let mats: &[DMatrix<f64>] = match self {
            MatrixSequence::Constant(m) => std::slice::from_ref(m),
            MatrixSequence::PerStep(ms) => ms,
        };
        for (k, m) in mats.iter().enumerate() {
            if m.shape() != (rows, cols) {
                return Err(IlcError::DimensionMismatch {
                    what,
                    expected: format!("{rows} x {cols} at every step"),
                    got: format!("{} x {} at step {k}", m.nrows(), m.ncols()),
                });
            }
            check_finite(what, m.as_slice())?;
        }
        Ok(())
    }
}

/// x(k+1) = A_k x(k) + B_k u(k), y(k) = C_k x(k).
#[derive(Debug, Clone, PartialEq)]
pub struct LinearTimeVarying {
    a: MatrixSequence,
    b: MatrixSequence,
    c: MatrixSequence,
    p: usize,
    r: usize,
    m: usize,
}

impl LinearTimeVarying {
    /// Checks that A_k is p x p, B_k is p x r, C_k is m x p at every step, all finite.
    pub fn new(a: MatrixSequence, b: MatrixSequence, c: MatrixSequence) -> Result<Self, IlcError> {
        for (what, s) in [("A", &a), ("B", &b), ("C", &c)] {
            if s.steps() == Some(0) {
                return Err(IlcError::InvalidParameter { what, message: "the sequence is empty".into() });
            }
        }
        let (p, pa) = a.shape();
        if p != pa || p == 0 {
            return Err(IlcError::DimensionMismatch { what: "A", expected: "a square p x p matrix with p >= 1".into(), got: format!("{p} x {pa}") });
        }
        let r = b.shape().1;
        let m = c.shape().0;
        if r == 0 || m == 0 {
            return Err(IlcError::DimensionMismatch {
                what: if r == 0 { "B" } else { "C" },
                expected: "at least one column of B and one row of C".into(),
                got: format!("B {} x {r}, C {m} x {}", b.shape().0, c.shape().1),
            });
        }
        a.validate("A", p, p)?;
        b.validate("B", p, r)?;
        c.validate("C", m, p)?;
        Ok(LinearTimeVarying { a, b, c, p, r, m })
    }
}

impl Plant for LinearTimeVarying {
    fn is_linear(&self) -> bool {
        true
    }
    fn builtin(&self) -> Option<crate::plant::Builtin<'_>> {
        Some(crate::plant::Builtin::LinearTimeVarying(self))
    }
    /// The longest horizon n the sequences cover: A_k, B_k for k < n, C_k for k <= n.
    /// `None` when all three are constant.
    fn max_horizon(&self) -> Option<usize> {
        [self.a.steps(), self.b.steps(), self.c.steps().map(|s| s.saturating_sub(1))].into_iter().flatten().min()
    }

    fn state_dim(&self) -> usize {
        self.p
    }
    fn input_dim(&self) -> usize {
        self.r
    }
    fn output_dim(&self) -> usize {
        self.m
    }

    fn step(&self, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) {
        let mut xn = DVectorViewMut::from_slice(x_next, self.p);
        xn.gemv(1.0, self.a.at(k), &DVectorView::from_slice(x, self.p), 0.0);
        xn.gemv(1.0, self.b.at(k), &DVectorView::from_slice(u, self.r), 1.0);
    }

    fn output(&self, k: usize, x: &[f64], y: &mut [f64]) {
        let mut yv = DVectorViewMut::from_slice(y, self.m);
        yv.gemv(1.0, self.c.at(k), &DVectorView::from_slice(x, self.p), 0.0);
    }

    fn input_matrix(&self, k: usize, _x: &[f64], out: &mut DMatrix<f64>) {
        out.copy_from(self.b.at(k));
    }

    fn output_matrix(&self, k: usize, out: &mut DMatrix<f64>) {
        out.copy_from(self.c.at(k));
    }

    fn input_matrix_depends_on_state(&self) -> bool {
        false
    }

    fn matrices_time_invariant(&self) -> bool {
        matches!((&self.b, &self.c), (MatrixSequence::Constant(_), MatrixSequence::Constant(_)))
    }

    fn state_jacobian(&self, k: usize, _x: &[f64], _u: &[f64], out: &mut DMatrix<f64>) {
        out.copy_from(self.a.at(k));
    }
}
