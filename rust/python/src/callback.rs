//! Plants whose step is a Python function, for models no built-in or expression plant
//! can hold. Each step calls into Python (taking the GIL), so it costs microseconds;
//! docs/performance.md has the figure.
//!
//! The core's `Plant` methods cannot fail, so a callback that raises, or returns a value
//! of the wrong type or shape or a non-finite one, makes the step return NaN (the run
//! then stops as diverged) and the exception is kept: the binding raises it instead of
//! the divergence.

use std::sync::Mutex;

use ilc_core::nalgebra::DMatrix;
use ilc_core::Plant;
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;

/// How the Python functions define the plant.
pub enum Form {
    /// The paper's form: `f(x, k)` (p,), `B(x, k)` (p, r) and `A(k)` (m, p);
    /// x(k+1) = f + B u, y = A x. With `columns`, a VectorizedPlant's functions for a
    /// batch of one: x is (p, 1), f returns (p, 1), B (p, r, 1) or (p, r), A (m, p).
    Affine { f: Py<PyAny>, b: Py<PyAny>, a: Py<PyAny>, columns: bool },
    /// python-control's: `update(t, x, u, params)` (p,) and `output(t, x, u, params)`
    /// (m,), with t = k dt. B(x, k) is then dF/du, by central differences (it is only
    /// used by the theory toolkit).
    Update { update: Py<PyAny>, output: Py<PyAny>, params: Py<PyAny>, dt: f64 },
}

/// What one of a plant's functions must return.
pub enum Want {
    /// This many values, in any shape (the functions of a CallablePlant and a ControlPlant).
    Values(usize),
    /// One of these shapes (a VectorizedPlant's): nothing else, so that no axis is ignored.
    Shapes(Vec<Vec<usize>>),
}

impl Want {
    /// Which of the shapes `shape` is (0 for `Values`), if any.
    fn matches(&self, shape: &[usize]) -> Option<usize> {
        match self {
            Want::Values(n) => (shape.iter().product::<usize>() == *n).then_some(0),
            Want::Shapes(shapes) => shapes.iter().position(|s| s.as_slice() == shape),
        }
    }

    fn describe(&self) -> String {
        match self {
            Want::Values(n) => format!("{n} values"),
            Want::Shapes(shapes) => format!("shape {}", shapes.iter().map(|s| shape_text(s)).collect::<Vec<_>>().join(" or ")),
        }
    }
}

/// Why a returned value was refused, as the class of `ilc.errors` that says it.
enum Refusal {
    Shape(String),
    Type(String),
    NotFinite(String),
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
    #[allow(clippy::too_many_arguments)]
    fn call<'py>(
        &self,
        py: Python<'py>,
        what: &str,
        k: usize,
        f: &Py<PyAny>,
        args: impl pyo3::call::PyCallArgs<'py>,
        want: &Want,
        out: &mut [f64],
    ) -> bool {
        match call_plant_function(py, what, k, f.bind(py), args, want) {
            Ok((values, _)) if values.len() == out.len() => {
                out.copy_from_slice(&values);
                true
            }
            Ok(_) => {
                // Every shape `want` names has out.len() values: a bug here if not.
                self.keep(crate::ilc_error(py, "DimensionError", format!("plant {what} at step k = {k}: expected {} values", out.len()), vec![]));
                out.fill(f64::NAN);
                false
            }
            Err(err) => {
                self.keep(err);
                out.fill(f64::NAN);
                false
            }
        }
    }

    /// What f, B and A must return (the state has p values, the input r, the output m).
    fn wants(&self) -> (Want, Want, Want) {
        let (p, r, m) = self.dims;
        match self.form {
            Form::Affine { columns: true, .. } => {
                (Want::Shapes(vec![vec![p, 1]]), Want::Shapes(vec![vec![p, r, 1], vec![p, r]]), Want::Shapes(vec![vec![m, p]]))
            }
            _ => (Want::Values(p), Want::Values(p * r), Want::Values(m * p)),
        }
    }

    /// The state as f and B take it: (p,), or (p, 1) for a VectorizedPlant's.
    fn state<'py>(&self, py: Python<'py>, x: &[f64]) -> PyResult<Bound<'py, PyAny>> {
        let v = PyArray1::from_slice(py, x);
        match self.form {
            Form::Affine { columns: true, .. } => Ok(v.reshape([x.len(), 1])?.into_any()),
            _ => Ok(v.into_any()),
        }
    }
}

/// Calls one of a plant's Python functions and returns its values (row-major) and which
/// of `want`'s shapes they have, once they are real numbers of such a shape and all
/// finite. The function's own exception comes back with a note of where it was raised;
/// a value that fails these checks as an IlcError naming the function, the step and
/// what was expected: DimensionError (a shape), ArgumentTypeError (None, a string,
/// complex numbers, ...) or ParameterError (NaN or inf).
pub fn call_plant_function<'py>(
    py: Python<'py>,
    what: &str,
    k: usize,
    f: &Bound<'py, PyAny>,
    args: impl pyo3::call::PyCallArgs<'py>,
    want: &Want,
) -> PyResult<(Vec<f64>, usize)> {
    let value = f.call1(args).inspect_err(|err| {
        let _ = err.value(py).call_method1("add_note", (format!("raised by the plant's {what} at step k = {k}"),));
    })?;
    let read = || -> Result<(Vec<f64>, usize), Refusal> {
        let array = float_array(py, &value, want)?;
        let shape = array.shape();
        let which = want.matches(shape).ok_or_else(|| Refusal::Shape(format!("expected {}, got shape {}", want.describe(), shape_text(shape))))?;
        let values: Vec<f64> = array.as_array().iter().copied().collect();
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            // As Python writes it: nan, inf, -inf.
            let v = if values[i].is_nan() { "nan".to_string() } else { format!("{}", values[i]).to_lowercase() };
            return Err(Refusal::NotFinite(format!("expected finite values, got {v} at index {}", shape_text(&unravel(i, shape)))));
        }
        Ok((values, which))
    };
    read().map_err(|refusal| {
        let (class, message) = match refusal {
            Refusal::Shape(m) => ("DimensionError", m),
            Refusal::Type(m) => ("ArgumentTypeError", m),
            Refusal::NotFinite(m) => ("ParameterError", m),
        };
        crate::ilc_error(py, class, format!("plant {what} at step k = {k}: {message}"), vec![])
    })
}

/// A shape or an index as Python writes a tuple: (), (2,), (2, 1).
fn shape_text(s: &[usize]) -> String {
    let items: Vec<String> = s.iter().map(|v| v.to_string()).collect();
    if items.len() == 1 {
        format!("({},)", items[0])
    } else {
        format!("({})", items.join(", "))
    }
}

/// The index in an array of `shape` of its `i`-th value in row-major order.
fn unravel(mut i: usize, shape: &[usize]) -> Vec<usize> {
    let mut index = vec![0; shape.len()];
    for (slot, &size) in index.iter_mut().zip(shape).rev() {
        *slot = i % size.max(1);
        i /= size.max(1);
    }
    index
}

/// A callback's value as float64 values: a float64 array is read in place; anything
/// else goes through numpy.asarray and is refused unless its dtype holds real numbers
/// (bool, integer or float, as `ilc._validate.array` takes them).
fn float_array<'py>(py: Python<'py>, value: &Bound<'py, PyAny>, want: &Want) -> Result<PyReadonlyArrayDyn<'py, f64>, Refusal> {
    if let Ok(a) = value.extract::<PyReadonlyArrayDyn<'py, f64>>() {
        return Ok(a);
    }
    let type_name = value.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "an object".into());
    let refuse = |got: String| Refusal::Type(format!("expected real numbers ({}), got {got}", want.describe()));
    if value.is_none() {
        return Err(refuse("None".into()));
    }
    let numpy = py.import("numpy").map_err(|e| refuse(format!("{type_name} (numpy cannot be imported: {})", e.value(py))))?;
    let array =
        numpy.call_method1("asarray", (value,)).map_err(|e| refuse(format!("{type_name}, which cannot be read as an array ({})", e.value(py))))?;
    let dtype = array.getattr("dtype").map(|d| d.to_string()).unwrap_or_default();
    let kind: String = array.getattr("dtype").and_then(|d| d.getattr("kind")).and_then(|k| k.extract()).unwrap_or_default();
    let ndim: usize = array.getattr("ndim").and_then(|n| n.extract()).unwrap_or(0);
    match kind.as_str() {
        "b" | "i" | "u" | "f" => {}
        "c" => return Err(refuse(format!("complex values (dtype {dtype})"))),
        _ if ndim == 0 => return Err(refuse(type_name)),
        _ => return Err(refuse(format!("{type_name} of dtype {dtype}"))),
    }
    numpy
        .call_method1("ascontiguousarray", (array, "float64"))
        .and_then(|a| a.extract::<PyReadonlyArrayDyn<'py, f64>>())
        .map_err(|e| refuse(format!("{type_name} that cannot be read as float64 ({})", e.value(py))))
}

impl CallbackPlant {
    #[allow(clippy::too_many_arguments)]
    fn step_with(&self, py: Python<'_>, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64], p: usize, r: usize) {
        match &self.form {
            Form::Affine { f, b, .. } => {
                let (want_f, want_b, _) = self.wants();
                let mut bm = vec![0.0; p * r];
                let xa = match self.state(py, x) {
                    Ok(xa) => xa,
                    Err(err) => {
                        self.keep(err);
                        x_next.fill(f64::NAN);
                        return;
                    }
                };
                if self.call(py, "f(x, k)", k, f, (&xa, k), &want_f, x_next) && self.call(py, "B(x, k)", k, b, (&xa, k), &want_b, &mut bm) {
                    // B is row-major (p, r) (or (p, r, 1)); in the order of a product B u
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
                self.call(
                    py,
                    "update(t, x, u, params)",
                    k,
                    update,
                    (t, vector(py, x), vector(py, u), params.clone_ref(py)),
                    &Want::Values(p),
                    x_next,
                );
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
                if self.call(py, "A(k)", k, a, (k,), &self.wants().2, &mut am) {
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
                self.call(py, "output(t, x, u, params)", k, output, (t, vector(py, x), vector(py, &zero), params.clone_ref(py)), &Want::Values(m), y);
            }
        })
    }

    fn input_matrix(&self, k: usize, x: &[f64], out: &mut DMatrix<f64>) {
        let (p, r, _) = self.dims;
        match &self.form {
            Form::Affine { b, .. } => Python::attach(|py| {
                let mut bm = vec![0.0; p * r];
                match self.state(py, x) {
                    Ok(xa) => {
                        self.call(py, "B(x, k)", k, b, (xa, k), &self.wants().1, &mut bm);
                    }
                    Err(err) => {
                        self.keep(err);
                        bm.fill(f64::NAN);
                    }
                }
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
                self.call(py, "A(k)", k, a, (k,), &self.wants().2, &mut am);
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
