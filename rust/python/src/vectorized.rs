//! A batch whose plant is vectorised Python functions, called once per time step for
//! every realization at once: `f(X, k)` (p, B), `B(X, k)` (p, r, B) or (p, r) and
//! `A(k)` (m, p), with X (p, B) the states as columns. The core's stepwise batch does
//! the rest, on the calling thread (the functions are where the time goes).

use ilc_core::{BatchPlant, IlcError};
use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::prelude::*;

use crate::callback::Want;

pub struct VectorizedCallback<'py> {
    pub py: Python<'py>,
    pub f: Bound<'py, PyAny>,
    pub b: Bound<'py, PyAny>,
    pub a: Bound<'py, PyAny>,
    pub dims: (usize, usize, usize),
    pub realizations: usize,
    /// The exception that stopped the batch (a callback's, a bad value, Ctrl-C).
    pub error: Option<PyErr>,
}

/// What the core is told when a callback fails; the binding raises the kept exception.
fn failed(what: &'static str) -> IlcError {
    IlcError::InvalidParameter { what, message: "the Python function failed".into() }
}

impl<'py> VectorizedCallback<'py> {
    /// Calls `func(args)` and returns its values (row-major) and which of `shapes` they
    /// have; otherwise keeps the error.
    fn call(
        &mut self,
        what: &'static str,
        k: usize,
        func: &Bound<'py, PyAny>,
        args: impl pyo3::call::PyCallArgs<'py>,
        shapes: Vec<Vec<usize>>,
    ) -> Result<(Vec<f64>, usize), IlcError> {
        crate::callback::call_plant_function(self.py, what, k, func, args, &Want::Shapes(shapes)).map_err(|err| {
            self.error = Some(err);
            failed(what)
        })
    }

    /// The states as a (p, B) array.
    fn states(&self, x: &[f64]) -> Result<Bound<'py, PyAny>, IlcError> {
        let (p, big_b) = (self.dims.0, self.realizations);
        let columns: Vec<f64> = (0..p).flat_map(|i| (0..big_b).map(move |b| x[b * p + i])).collect();
        columns.into_pyarray(self.py).reshape([p, big_b]).map(|a| a.into_any()).map_err(|_| failed("x"))
    }
}

impl BatchPlant for VectorizedCallback<'_> {
    fn dims(&self) -> (usize, usize, usize) {
        self.dims
    }

    fn step(&mut self, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) -> Result<(), IlcError> {
        if let Err(signal) = self.py.check_signals() {
            self.error = Some(signal);
            return Err(IlcError::Interrupted { completed: 0 });
        }
        let ((p, r, _), big_b) = (self.dims, self.realizations);
        let xs = self.states(x)?;
        let (f, b) = (self.f.clone(), self.b.clone());
        let (fv, _) = self.call("f(x, k)", k, &f, (&xs, k), vec![vec![p, big_b]])?;
        let (bv, shared) = self.call("B(x, k)", k, &b, (&xs, k), vec![vec![p, r, big_b], vec![p, r]])?;
        // As a single plant's step: f, then B u in the order of a product.
        for bb in 0..big_b {
            for i in 0..p {
                let mut xi = fv[i * big_b + bb];
                for j in 0..r {
                    let bij = if shared == 1 { bv[i * r + j] } else { bv[(i * r + j) * big_b + bb] };
                    xi += bij * u[bb * r + j];
                }
                x_next[bb * p + i] = xi;
            }
        }
        Ok(())
    }

    fn output(&mut self, k: usize, x: &[f64], y: &mut [f64]) -> Result<(), IlcError> {
        let (p, _, m) = self.dims;
        let a = self.a.clone();
        let (am, _) = self.call("A(k)", k, &a, (k,), vec![vec![m, p]])?;
        for (xb, yb) in x.chunks_exact(p).zip(y.chunks_exact_mut(m)) {
            for (i, yi) in yb.iter_mut().enumerate() {
                *yi = (0..p).fold(0.0, |acc, j| acc + am[i * p + j] * xb[j]);
            }
        }
        Ok(())
    }
}
