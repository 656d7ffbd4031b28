//! Plants whose step is a Python function, for models no built-in or expression plant
//! can hold. Each step calls into Python (taking the GIL), so it costs microseconds;
//! docs/performance.md has the figure.
//!
//! The core's `Plant` methods cannot fail, so a callback that raises, or returns the
//! wrong shape or a non-finite value, makes the step return NaN (the run then stops as
//! diverged) and the exception is kept: the binding raises it instead of the divergence.

use std::sync::Mutex;

use ilc_core::nalgebra::DMatrix;
use ilc_core::Plant;
use numpy::{PyArray1, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// How the Python functions define the plant.
pub enum Form {
    /// The paper's form: `f(x, k)` (p,), `B(x, k)` (p, r) and `A(k)` (m, p);
    /// x(k+1) = f + B u, y = A x.
    Affine { f: Py<PyAny>, b: Py<PyAny>, a: Py<PyAny> },
    /// python-control's: `update(t, x, u, params)` (p,) and `output(t, x, u, params)`
    /// (m,), with t = k dt. B(x, k) is then dF/du, by central differences (it is only
    /// used by the theory toolkit).
    Update { update: Py<PyAny>, output: Py<PyAny>, params: Py<PyAny>, dt: f64 },
}

pub struct CallbackPlant {
    pub dims: (usize, usize, usize),
    pub form: Form,
    /// The first exception a callback raised (or a bad value it returned).
    pub error: Mutex<Option<PyErr>>,
}

impl CallbackPlant {
    pub fn new(dims: (usize, usize, usize), form: Form) -> Self {
        CallbackPlant { dims, form, error: Mutex::new(None) }
    }

    /// Takes the kept exception, if any.
    pub fn take_error(&self) -> Option<PyErr> {
        self.error.lock().ok().and_then(|mut e| e.take())
    }

    fn keep(&self, err: PyErr) {
        if let Ok(mut slot) = self.error.lock() {
            slot.get_or_insert(err);
        }
    }

    /// Calls `f(args)` and reads `out.len()` floats from the result; on failure keeps
    /// the error (with `what` and the step in it) and fills `out` with NaN.
    fn call<'py>(&self, py: Python<'py>, what: &str, k: usize, f: &Py<PyAny>, args: impl pyo3::call::PyCallArgs<'py>, out: &mut [f64]) -> bool {
        let len = out.len();
        let sized = |shape: &[usize]| {
            if shape.iter().product::<usize>() == len {
                Ok(())
            } else {
                Err(format!("expected {len} values, got shape {shape:?}"))
            }
        };
        match call_plant_function(py, what, k, f.bind(py), args, sized) {
            Ok((values, _)) => {
                out.copy_from_slice(&values);
                true
            }
            Err(err) => {
                self.keep(err);
                out.fill(f64::NAN);
                false
            }
        }
    }
}

/// Calls one of a plant's Python functions and returns its values (row-major) and their
/// shape, once `check_shape` accepts the shape and every value is finite. The
/// function's own exception comes back with a note of where it was raised; a bad value
/// as a ValueError naming the function and the step.
pub fn call_plant_function<'py>(
    py: Python<'py>,
    what: &str,
    k: usize,
    f: &Bound<'py, PyAny>,
    args: impl pyo3::call::PyCallArgs<'py>,
    check_shape: impl FnOnce(&[usize]) -> Result<(), String>,
) -> PyResult<(Vec<f64>, Vec<usize>)> {
    let value = f.call1(args).inspect_err(|err| {
        let _ = err.value(py).call_method1("add_note", (format!("raised by the plant's {what} at step k = {k}"),));
    })?;
    let read = || -> Result<(Vec<f64>, Vec<usize>), String> {
        let array = float_array(py, &value)?;
        check_shape(array.shape())?;
        let values: Vec<f64> = array.as_array().iter().copied().collect();
        if !values.iter().all(|v| v.is_finite()) {
            return Err("returned a value that is not finite".into());
        }
        Ok((values, array.shape().to_vec()))
    };
    read().map_err(|message| PyValueError::new_err(format!("plant {what} at step k = {k}: {message}")))
}

/// A callback's value as float64 values: a float64 array is read in place, anything
/// else goes through numpy.asarray.
fn float_array<'py>(py: Python<'py>, value: &Bound<'py, PyAny>) -> Result<PyReadonlyArrayDyn<'py, f64>, String> {
    match value.extract() {
        Ok(a) => Ok(a),
        Err(_) => py
            .import("numpy")
            .and_then(|np| np.call_method1("asarray", (value, "float64")))
            .and_then(|a| a.extract())
            .map_err(|e| format!("cannot be read as float64 values ({})", e.value(py))),
    }
}

impl CallbackPlant {
    #[allow(clippy::too_many_arguments)]
    fn step_with(&self, py: Python<'_>, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64], p: usize, r: usize) {
        match &self.form {
            Form::Affine { f, b, .. } => {
                let mut bm = vec![0.0; p * r];
                let xa = vector(py, x);
                if self.call(py, "f(x, k)", k, f, (&xa, k), x_next) && self.call(py, "B(x, k)", k, b, (&xa, k), &mut bm) {
                    // B is row-major (p, r); in the order of a product B u
                    for (i, xi) in x_next.iter_mut().enumerate() {
                        for j in 0..r {
                            *xi += bm[i * r + j] * u[j];
                        }
                    }
                } else {
                    // f or B failed: the step has no value (B's failure left f's in x_next).
                    x_next.fill(f64::NAN);
                }
            }
            Form::Update { update, params, dt, .. } => {
                let t = k as f64 * dt;
                self.call(py, "update(t, x, u, params)", k, update, (t, vector(py, x), vector(py, u), params.clone_ref(py)), x_next);
            }
        }
    }
}

fn vector<'py>(py: Python<'py>, v: &[f64]) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, v)
}

impl Plant for CallbackPlant {
    fn state_dim(&self) -> usize {
        self.dims.0
    }
    fn input_dim(&self) -> usize {
        self.dims.1
    }
    fn output_dim(&self) -> usize {
        self.dims.2
    }

    fn step(&self, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) {
        let (p, r, _) = self.dims;
        Python::attach(|py| {
            // Ctrl-C: kept as the error, and the NaN stops the run (with its trials).
            if let Err(signal) = py.check_signals() {
                self.keep(signal);
                x_next.fill(f64::NAN);
                return;
            }
            self.step_with(py, k, x, u, x_next, p, r)
        })
    }


    fn output(&self, k: usize, x: &[f64], y: &mut [f64]) {
        let (_, r, m) = self.dims;
        Python::attach(|py| match &self.form {
            Form::Affine { a, .. } => {
                let (p, _, _) = self.dims;
                let mut am = vec![0.0; m * p];
                if self.call(py, "A(k)", k, a, (k,), &mut am) {
                    for (i, yi) in y.iter_mut().enumerate() {
                        *yi = (0..p).fold(0.0, |acc, j| acc + am[i * p + j] * x[j]);
                    }
                } else {
                    y.fill(f64::NAN);
                }
            }
            Form::Update { output, params, dt, .. } => {
                let t = k as f64 * dt;
                let zero = vec![0.0; r];
                self.call(py, "output(t, x, u, params)", k, output, (t, vector(py, x), vector(py, &zero), params.clone_ref(py)), y);
            }
        })
    }

    fn input_matrix(&self, k: usize, x: &[f64], out: &mut DMatrix<f64>) {
        let (p, r, _) = self.dims;
        match &self.form {
            Form::Affine { b, .. } => Python::attach(|py| {
                let mut bm = vec![0.0; p * r];
                self.call(py, "B(x, k)", k, b, (vector(py, x), k), &mut bm);
                for i in 0..p {
                    for j in 0..r {
                        out[(i, j)] = bm[i * r + j];
                    }
                }
            }),
            Form::Update { .. } => {
                // dF/du at u = 0 by central differences (exact for an input-affine F up
                // to rounding).
                let (mut plus, mut minus) = (vec![0.0; p], vec![0.0; p]);
                let mut u = vec![0.0; r];
                for j in 0..r {
                    let h = 1e-6;
                    u[j] = h;
                    self.step(k, x, &u, &mut plus);
                    u[j] = -h;
                    self.step(k, x, &u, &mut minus);
                    u[j] = 0.0;
                    for i in 0..p {
                        out[(i, j)] = (plus[i] - minus[i]) / (2.0 * h);
                    }
                }
            }
        }
    }

    fn output_matrix(&self, k: usize, out: &mut DMatrix<f64>) {
        let (p, _, m) = self.dims;
        match &self.form {
            Form::Affine { a, .. } => Python::attach(|py| {
                let mut am = vec![0.0; m * p];
                self.call(py, "A(k)", k, a, (k,), &mut am);
                for i in 0..m {
                    for j in 0..p {
                        out[(i, j)] = am[i * p + j];
                    }
                }
            }),
            Form::Update { .. } => {
                // dy/dx at x = 0 by central differences.
                let (mut plus, mut minus) = (vec![0.0; m], vec![0.0; m]);
                let mut x = vec![0.0; p];
                for j in 0..p {
                    let h = 1e-6;
                    x[j] = h;
                    self.output(k, &x, &mut plus);
                    x[j] = -h;
                    self.output(k, &x, &mut minus);
                    x[j] = 0.0;
                    for i in 0..m {
                        out[(i, j)] = (plus[i] - minus[i]) / (2.0 * h);
                    }
                }
            }
        }
    }
}
