//! The `ilc._core` extension module: conversion between numpy arrays and the core's
//! flat time-major slices, error mapping, and GIL release. No maths lives here.
//!
//! Arrays cross this boundary time-major: a signal is (time, dim), a history is
//! (trial, time, dim). The Python package turns them into its (dim, time) convention and
//! checks shapes first, so that its messages speak of the user's arguments; the core
//! checks lengths again.

mod callback;
mod vectorized;

use callback::{CallbackPlant, Form};
use ilc_core::laws;
use ilc_core::nalgebra::DMatrix;
use ilc_core::plants::{
    BuiltinPlant, KnownInputs, LinearTimeVarying, MatrixSequence, Saturated, SingleLink, SingleLinkParams, TwoLinkArm, TwoLinkArmParams,
};
use ilc_core::{
    BatchOptions, BatchResult, BatchSetup, Builtin, Disturbance, IlcError, Law, LearningGain, LearningResult, LearningSetup, Noise, PType, Plant,
    ProofConstants, Region, RunOptions, StateBox,
};
use ilc_expr::{ExpressionPlant, ExpressionPlantSpec};
use numpy::{IntoPyArray, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::Arc;
use std::sync::Mutex;
use std::time::Duration;

/// Maps a core error to the exception class of `ilc.errors` with the same meaning.
fn to_py_err(py: Python<'_>, err: IlcError) -> PyErr {
    let message = err.to_string();
    let (class, args): (&str, Vec<Py<PyAny>>) = match &err {
        IlcError::DimensionMismatch { .. } => ("DimensionError", vec![]),
        IlcError::Divergence { trial, step, completed, .. } => (
            "DivergenceError",
            vec![
                trial.into_pyobject(py).map(|v| v.into_any().unbind()).unwrap_or_else(|_| py.None()),
                step.into_pyobject(py).map(|v| v.into_any().unbind()).unwrap_or_else(|_| py.None()),
                completed.into_pyobject(py).map(|v| v.into_any().unbind()).unwrap_or_else(|_| py.None()),
            ],
        ),
        IlcError::RealizationDivergence { realization, trial, step, completed, .. } => (
            "DivergenceError",
            vec![
                trial.into_pyobject(py).map(|v| v.into_any().unbind()).unwrap_or_else(|_| py.None()),
                step.into_pyobject(py).map(|v| v.into_any().unbind()).unwrap_or_else(|_| py.None()),
                completed.into_pyobject(py).map(|v| v.into_any().unbind()).unwrap_or_else(|_| py.None()),
                realization.into_pyobject(py).map(|v| v.into_any().unbind()).unwrap_or_else(|_| py.None()),
            ],
        ),
        IlcError::Infeasible { trial, step, .. } => (
            "InfeasibleError",
            vec![
                trial.into_pyobject(py).map(|v| v.into_any().unbind()).unwrap_or_else(|_| py.None()),
                step.into_pyobject(py).map(|v| v.into_any().unbind()).unwrap_or_else(|_| py.None()),
            ],
        ),
        IlcError::SolverFailure { trial, .. } => {
            ("SolverError", vec![trial.into_pyobject(py).map(|v| v.into_any().unbind()).unwrap_or_else(|_| py.None())])
        }
        IlcError::Interrupted { .. } => ("IlcError", vec![]),
        _ => ("ParameterError", vec![]),
    };
    ilc_error(py, class, message, args)
}

/// The exception `ilc.errors.<class>(message, *args)`.
pub(crate) fn ilc_error(py: Python<'_>, class: &str, message: String, args: Vec<Py<PyAny>>) -> PyErr {
    let build = || -> PyResult<PyErr> {
        let cls = py.import("ilc.errors")?.getattr(class)?;
        let mut all: Vec<Py<PyAny>> = vec![message.into_pyobject(py)?.into_any().unbind()];
        all.extend(args);
        let tuple = pyo3::types::PyTuple::new(py, all)?;
        Ok(PyErr::from_value(cls.call1(tuple)?))
    };
    build().unwrap_or_else(|e| e)
}

fn core<T>(py: Python<'_>, r: Result<T, IlcError>) -> PyResult<T> {
    r.map_err(|e| to_py_err(py, e))
}

/// Work below this many plant-step operations (a few milliseconds) runs on the calling
/// thread: starting a thread costs ~50 us, more than a short learning run.
const INLINE_WORK: f64 = 1e7;

/// An estimate of a run's operations: trials x steps x the matrix products of a step.
fn work_estimate(plant: &PyPlant, runs: usize, trials: usize, steps: usize) -> f64 {
    if plant.plant.calls_python() {
        // On this (the main) thread: a worker thread would create a Python thread state
        // at every callback (~20 us a step). The callbacks check for Ctrl-C themselves.
        return 0.0;
    }
    let (p, r, m) = plant.dims();
    (runs as f64) * (trials as f64) * (steps as f64) * ((p * (p + r) + m * (p + r) + 16) as f64)
}

/// How an interruptible call ended: the work's own outcome, or a signal (Ctrl-C) that
/// cancelled it, with what the cancelled work returned.
enum Outcome<T> {
    Done(T),
    Signalled(PyErr, T),
}

/// Runs `work` with the GIL released and Ctrl-C honoured. Short work (`estimate` below
/// [`INLINE_WORK`]) runs on this thread and ends before a signal needs an answer. Longer
/// work runs on a worker thread while this one checks for Ctrl-C every 20 ms: on a
/// signal, the work is cancelled (it stops at its next trial) and its outcome comes
/// back with the signal's exception (KeyboardInterrupt). The result arrives by a
/// channel, so the call returns as soon as the work is done.
fn interruptible<T: Send>(py: Python<'_>, estimate: f64, work: impl FnOnce(&AtomicBool) -> T + Send) -> PyResult<Outcome<T>> {
    let cancel = AtomicBool::new(false);
    if estimate < INLINE_WORK {
        // A panic (a bug) must not reach Python as a PanicException (a BaseException).
        return match py.detach(|| std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| work(&cancel)))) {
            Ok(result) => Ok(Outcome::Done(result)),
            Err(_) => Err(pyo3::exceptions::PyRuntimeError::new_err("the computation panicked (a bug in ilc)")),
        };
    }
    std::thread::scope(|scope| {
        let (sender, receiver) = mpsc::channel();
        let cancel = &cancel;
        let handle = scope.spawn(move || {
            // The receiver lives until the result is taken or the thread is joined.
            let _ = sender.send(work(cancel));
        });
        let mut receiver = receiver;
        let mut signal = None;
        loop {
            // The receiver is Send but not Sync: move it into the GIL-free closure and back.
            let (back, received) = py.detach(move || {
                let received = receiver.recv_timeout(Duration::from_millis(20));
                (receiver, received)
            });
            receiver = back;
            match received {
                Ok(result) => {
                    let _ = handle.join();
                    return Ok(match signal {
                        None => Outcome::Done(result),
                        Some(err) => Outcome::Signalled(err, result),
                    });
                }
                Err(RecvTimeoutError::Timeout) => {
                    if signal.is_none() {
                        if let Err(err) = py.check_signals() {
                            cancel.store(true, Ordering::Relaxed);
                            signal = Some(err);
                        }
                    }
                }
                Err(RecvTimeoutError::Disconnected) => {
                    let _ = handle.join();
                    return Err(pyo3::exceptions::PyRuntimeError::new_err("the computation panicked (a bug in ilc)"));
                }
            }
        }
    })
}

/// The result of a learning run as a dict of arrays (time-major).
fn learning_dict<'py>(py: Python<'py>, result: LearningResult, (p, r, m): (usize, usize, usize)) -> PyResult<Bound<'py, PyDict>> {
    let (t, n) = (result.trials, result.horizon);
    let out = PyDict::new(py);
    out.set_item(intern!(py, "max_abs_error"), array(py, result.max_abs_error, &[t, m])?)?;
    out.set_item(intern!(py, "sup_norm_error"), array(py, result.sup_norm_error, &[t])?)?;
    out.set_item(intern!(py, "alpha_norm_error"), array(py, result.alpha_norm_error, &[t])?)?;
    out.set_item(intern!(py, "error_norm"), array(py, result.error_norm, &[t])?)?;
    out.set_item(intern!(py, "experiments"), result.experiments)?;
    out.set_item(intern!(py, "next_input"), array(py, result.next_input, &[n, r])?)?;
    let saturated: Vec<i64> = result.saturated.iter().map(|&c| c as i64).collect();
    out.set_item(intern!(py, "saturated"), numpy::PyArray1::from_vec(py, saturated))?;
    if let Some(h) = result.history {
        out.set_item(intern!(py, "u"), array(py, h.u, &[t, n, r])?)?;
        out.set_item(intern!(py, "x"), array(py, h.x, &[t, n + 1, p])?)?;
        out.set_item(intern!(py, "y"), array(py, h.y, &[t, n + 1, m])?)?;
        out.set_item(intern!(py, "e"), array(py, h.e, &[t, n + 1, m])?)?;
    }
    if let Some(exit) = result.left_region {
        out.set_item(intern!(py, "left_region"), (exit.trial, exit.step, exit.state, exit.value, exit.lower, exit.upper))?;
    }
    Ok(out)
}

/// `err` with the trials a stopped run completed as its `partial` attribute (a dict
/// like the result of `learn`).
fn with_partial(py: Python<'_>, err: PyErr, completed: Option<Box<LearningResult>>, dims: (usize, usize, usize)) -> PyErr {
    if let Some(result) = completed {
        let attach = || -> PyResult<()> { err.value(py).setattr("partial", learning_dict(py, *result, dims)?) };
        if let Err(e) = attach() {
            return e;
        }
    }
    err
}

/// The array's values in C (row-major) order, as the core takes them.
fn to_vec(a: &PyReadonlyArrayDyn<'_, f64>) -> Vec<f64> {
    let v = a.as_array();
    if let Some(values) = v.as_slice() {
        return values.to_vec();
    }
    // A Fortran-ordered matrix, such as the `.T` of a signal that Python passes as time-major:
    // its memory holds the transpose row by row, so the copy is a transpose, where the
    // generic iterator costs about 100 instructions an element (12,700 a run's y_d).
    if let (2, Some(columns)) = (v.ndim(), v.t().as_slice()) {
        let (rows, cols) = (v.shape()[0], v.shape()[1]);
        let mut out = Vec::with_capacity(rows * cols);
        for i in 0..rows {
            out.extend((0..cols).map(|j| columns[j * rows + i]));
        }
        return out;
    }
    v.iter().copied().collect()
}

fn matrix(a: &PyReadonlyArrayDyn<'_, f64>, what: &str) -> PyResult<DMatrix<f64>> {
    let v = a.as_array();
    if v.ndim() != 2 {
        return Err(PyTypeError::new_err(format!("{what}: expected a 2-D array, got {}-D", v.ndim())));
    }
    let (rows, cols) = (v.shape()[0], v.shape()[1]);
    Ok(DMatrix::from_fn(rows, cols, |i, j| v[[i, j]]))
}

/// A 2-D array is one matrix; a 3-D array (steps, rows, cols) is one per step.
fn matrices(a: &PyReadonlyArrayDyn<'_, f64>, what: &str) -> PyResult<(Vec<DMatrix<f64>>, bool)> {
    let v = a.as_array();
    match v.ndim() {
        2 => Ok((vec![matrix(a, what)?], false)),
        3 => {
            let (s, rows, cols) = (v.shape()[0], v.shape()[1], v.shape()[2]);
            Ok(((0..s).map(|k| DMatrix::from_fn(rows, cols, |i, j| v[[k, i, j]])).collect(), true))
        }
        d => Err(PyTypeError::new_err(format!("{what}: expected a 2-D or 3-D array, got {d}-D"))),
    }
}

fn sequence(a: &PyReadonlyArrayDyn<'_, f64>, what: &str) -> PyResult<MatrixSequence> {
    let (mut ms, per_step) = matrices(a, what)?;
    Ok(if per_step { MatrixSequence::PerStep(ms) } else { MatrixSequence::Constant(ms.remove(0)) })
}

fn gain(a: &PyReadonlyArrayDyn<'_, f64>) -> PyResult<LearningGain> {
    let (mut ms, per_step) = matrices(a, "learning_gain")?;
    Ok(if per_step { LearningGain::TimeVarying(ms) } else { LearningGain::Constant(ms.remove(0)) })
}

/// None: zero; a number: uniform in the ball of that radius; an array: given values
/// (2-D: the same each trial; 3-D or (trials, p) for x0_error: one block per trial).
fn noise(value: Option<&Bound<'_, PyAny>>, per_trial_ndim: usize) -> PyResult<Noise> {
    let Some(value) = value else { return Ok(Noise::Zero) };
    if value.is_none() {
        return Ok(Noise::Zero);
    }
    if value.is_instance_of::<PyFloat>() || value.is_instance_of::<PyInt>() {
        return Ok(Noise::UniformBall { bound: value.extract()? });
    }
    let a: PyReadonlyArrayDyn<'_, f64> = value.extract()?;
    Ok(Noise::Given { per_trial: a.ndim() == per_trial_ndim, values: to_vec(&a) })
}

/// Whether every value of a float64 array is finite: the boundary's check of each
/// argument, in a fraction of the time of numpy's isfinite + all on small arrays.
#[pyfunction]
fn all_finite(a: &Bound<'_, PyArrayDyn<f64>>) -> PyResult<bool> {
    // A small contiguous array is read from a copy: a borrow of the array (numpy's
    // borrow tracking) costs more than copying a few hundred values.
    if a.len() <= 1024 {
        if let Ok(values) = a.to_vec() {
            return Ok(values.iter().all(|v| v.is_finite()));
        }
    }
    let a = a.try_readonly()?;
    Ok(match a.as_slice() {
        Ok(values) => values.iter().all(|v| v.is_finite()),
        Err(_) => a.as_array().iter().all(|v| v.is_finite()),
    })
}

/// Two arrays returned together.
type ArrayPair<'py> = (Bound<'py, PyArrayDyn<f64>>, Bound<'py, PyArrayDyn<f64>>);

fn array<'py>(py: Python<'py>, v: Vec<f64>, shape: &[usize]) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    // Built in its shape (one array object, the Vec's memory, no copy).
    numpy::ndarray::ArrayD::from_shape_vec(shape, v)
        .map(|a| a.into_pyarray(py))
        .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(format!("result of shape {shape:?}: {e} (a bug in ilc)")))
}

/// A plant of the core, or one whose step calls Python.
enum NativePlant {
    Builtin(BuiltinPlant),
    Expression(Box<ExpressionPlant>),
    Callback(CallbackPlant),
    /// A plant with known inputs (`inner` is the plant it wraps).
    Known {
        plant: KnownInputs,
        inner: Arc<NativePlant>,
    },
    /// A plant with input limits (`inner` is the plant it wraps).
    Saturated {
        plant: Saturated,
        inner: Arc<NativePlant>,
    },
}

impl NativePlant {
    /// Whether the plant, or the plant it wraps, calls Python.
    fn calls_python(&self) -> bool {
        match self {
            NativePlant::Builtin(_) | NativePlant::Expression(_) => false,
            NativePlant::Callback(_) => true,
            NativePlant::Known { inner, .. } | NativePlant::Saturated { inner, .. } => inner.calls_python(),
        }
    }

    /// The exception a Python callback raised during the last call, if any.
    fn callback_error(&self) -> Option<PyErr> {
        match self {
            NativePlant::Builtin(_) | NativePlant::Expression(_) => None,
            NativePlant::Callback(c) => c.take_error(),
            NativePlant::Known { inner, .. } | NativePlant::Saturated { inner, .. } => inner.callback_error(),
        }
    }
}

macro_rules! native {
    ($self:expr, $p:ident => $e:expr) => {
        match $self {
            NativePlant::Builtin($p) => $e,
            NativePlant::Expression($p) => $e,
            NativePlant::Callback($p) => $e,
            NativePlant::Known { plant: $p, .. } => $e,
            NativePlant::Saturated { plant: $p, .. } => $e,
        }
    };
}

impl Plant for NativePlant {
    fn state_dim(&self) -> usize {
        native!(self, p => p.state_dim())
    }
    fn input_dim(&self) -> usize {
        native!(self, p => p.input_dim())
    }
    fn output_dim(&self) -> usize {
        native!(self, p => p.output_dim())
    }
    fn step(&self, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) {
        native!(self, p => p.step(k, x, u, x_next))
    }
    fn output(&self, k: usize, x: &[f64], y: &mut [f64]) {
        native!(self, p => p.output(k, x, y))
    }
    fn input_matrix(&self, k: usize, x: &[f64], out: &mut DMatrix<f64>) {
        native!(self, p => p.input_matrix(k, x, out))
    }
    fn output_matrix(&self, k: usize, out: &mut DMatrix<f64>) {
        native!(self, p => p.output_matrix(k, out))
    }
    fn input_matrix_depends_on_state(&self) -> bool {
        native!(self, p => p.input_matrix_depends_on_state())
    }
    fn matrices_time_invariant(&self) -> bool {
        native!(self, p => p.matrices_time_invariant())
    }
    fn max_horizon(&self) -> Option<usize> {
        native!(self, p => p.max_horizon())
    }
    fn state_jacobian(&self, k: usize, x: &[f64], u: &[f64], out: &mut DMatrix<f64>) {
        native!(self, p => p.state_jacobian(k, x, u, out))
    }
    fn is_linear(&self) -> bool {
        native!(self, p => p.is_linear())
    }
    fn builtin(&self) -> Option<Builtin<'_>> {
        native!(self, p => p.builtin())
    }
    fn lane_batch(&self) -> Option<&dyn ilc_core::LaneBatch> {
        native!(self, p => p.lane_batch())
    }
    fn input_limits(&self) -> Option<&ilc_core::plants::InputLimits> {
        native!(self, p => p.input_limits())
    }
}

/// A plant of the core. Build it through the `ilc` package's plant classes.
#[pyclass(frozen, module = "ilc._core", name = "Plant")]
struct PyPlant {
    plant: Arc<NativePlant>,
}

impl PyPlant {
    fn builtin(plant: BuiltinPlant) -> Self {
        PyPlant { plant: Arc::new(NativePlant::Builtin(plant)) }
    }

    /// The exception a Python callback raised during the last call, if any: it replaces
    /// the divergence its NaN caused.
    fn callback_error(&self) -> Option<PyErr> {
        self.plant.callback_error()
    }

    /// `core(py, r)`, unless a Python callback raised meanwhile: then its exception.
    fn checked<T>(&self, py: Python<'_>, r: Result<T, IlcError>) -> PyResult<T> {
        match self.callback_error() {
            Some(err) => Err(err),
            None => core(py, r),
        }
    }

    /// The plant of a batch realization: any plant that does not call Python (the batch
    /// runs on all cores).
    fn batch_plant(&self, py: Python<'_>, what: &'static str) -> PyResult<&NativePlant> {
        if self.plant.calls_python() {
            return Err(to_py_err(
                py,
                IlcError::InvalidParameter {
                    what,
                    message: "a plant defined by Python functions runs single runs and the theory toolkit; batches need a \
                          built-in or expression plant, or Python functions of the whole batch (ilc.VectorizedPlant)"
                        .into(),
                },
            ));
        }
        Ok(&self.plant)
    }
}

#[pymethods]
impl PyPlant {
    #[staticmethod]
    #[allow(clippy::too_many_arguments)]
    fn single_link(py: Python<'_>, n: f64, jm: f64, jl: f64, bm: f64, bl: f64, mass: f64, gravity: f64, length: f64, dt: f64) -> PyResult<Self> {
        let p = SingleLinkParams { n, jm, jl, bm, bl, mass, gravity, length, dt };
        Ok(PyPlant::builtin(BuiltinPlant::SingleLink(core(py, SingleLink::new(p))?)))
    }

    #[staticmethod]
    fn linear_time_varying(
        py: Python<'_>,
        a: PyReadonlyArrayDyn<'_, f64>,
        b: PyReadonlyArrayDyn<'_, f64>,
        c: PyReadonlyArrayDyn<'_, f64>,
    ) -> PyResult<Self> {
        let plant = LinearTimeVarying::new(sequence(&a, "A")?, sequence(&b, "B")?, sequence(&c, "C")?);
        Ok(PyPlant::builtin(BuiltinPlant::LinearTimeVarying(core(py, plant)?)))
    }

    #[staticmethod]
    #[allow(clippy::too_many_arguments)]
    fn two_link_arm(
        py: Python<'_>,
        m1: f64,
        m2: f64,
        l1: f64,
        lc1: f64,
        lc2: f64,
        inertia1: f64,
        inertia2: f64,
        damping1: f64,
        damping2: f64,
        gravity: f64,
        dt: f64,
    ) -> PyResult<Self> {
        let p = TwoLinkArmParams { m1, m2, l1, lc1, lc2, inertia1, inertia2, damping1, damping2, gravity, dt };
        Ok(PyPlant::builtin(BuiltinPlant::TwoLinkArm(core(py, TwoLinkArm::new(p))?)))
    }

    /// A plant of expressions (see the `ilc_expr` crate): f (p strings), b (p x r), a (m x p)
    /// over the named states, parameters, k and t.
    #[staticmethod]
    #[allow(clippy::too_many_arguments)]
    fn expression(
        py: Python<'_>,
        states: Vec<String>,
        inputs: Vec<String>,
        parameters: Vec<(String, f64)>,
        dt: f64,
        f: Vec<String>,
        b: Vec<Vec<String>>,
        a: Vec<Vec<String>>,
    ) -> PyResult<Self> {
        let spec = ExpressionPlantSpec { states, inputs, parameters, dt, f, b, a };
        Ok(PyPlant { plant: Arc::new(NativePlant::Expression(Box::new(core(py, ExpressionPlant::new(&spec))?))) })
    }

    /// A plant of Python functions: `f(x, k)` (p,), `b(x, k)` (p, r), `a(k)` (m, p).
    /// With `columns`, a VectorizedPlant's functions for a batch of one: `f(x, k)` (p, 1),
    /// `b(x, k)` (p, r, 1) or (p, r), `a(k)` (m, p), with x (p, 1).
    #[staticmethod]
    #[pyo3(signature = (f, b, a, dims, columns=false))]
    fn callable(f: Py<PyAny>, b: Py<PyAny>, a: Py<PyAny>, dims: (usize, usize, usize), columns: bool) -> Self {
        PyPlant { plant: Arc::new(NativePlant::Callback(CallbackPlant::new(dims, Form::Affine { f, b, a, columns }))) }
    }

    /// A plant of python-control's functions `update(t, x, u, params)` and
    /// `output(t, x, u, params)`, sampled every `dt`.
    #[staticmethod]
    fn control_update(update: Py<PyAny>, output: Py<PyAny>, params: Py<PyAny>, dt: f64, dims: (usize, usize, usize)) -> Self {
        PyPlant { plant: Arc::new(NativePlant::Callback(CallbackPlant::new(dims, Form::Update { update, output, params, dt }))) }
    }

    /// `plant` with known inputs (n, r_plant) and the learned input added to the inputs
    /// `learned`.
    #[staticmethod]
    fn known_inputs(py: Python<'_>, plant: &PyPlant, known: PyReadonlyArrayDyn<'_, f64>, learned: Vec<usize>) -> PyResult<Self> {
        let wrapped = core(py, KnownInputs::new(plant.plant.clone(), to_vec(&known), learned))?;
        Ok(PyPlant { plant: Arc::new(NativePlant::Known { plant: wrapped, inner: plant.plant.clone() }) })
    }

    /// `plant` behind actuators with the limits `u_min <= u <= u_max` (r values each).
    #[staticmethod]
    fn saturated(py: Python<'_>, plant: &PyPlant, u_min: Vec<f64>, u_max: Vec<f64>) -> PyResult<Self> {
        let wrapped = core(py, Saturated::new(plant.plant.clone(), u_min, u_max))?;
        Ok(PyPlant { plant: Arc::new(NativePlant::Saturated { plant: wrapped, inner: plant.plant.clone() }) })
    }

    /// (p, r, m): state, input and output dimensions.
    #[getter]
    fn dims(&self) -> (usize, usize, usize) {
        (self.plant.state_dim(), self.plant.input_dim(), self.plant.output_dim())
    }

    #[getter]
    fn max_horizon(&self) -> Option<usize> {
        self.plant.max_horizon()
    }

    #[getter]
    fn input_matrix_depends_on_state(&self) -> bool {
        self.plant.input_matrix_depends_on_state()
    }

    /// B(x, k), p x r. `x` has length p (checked by the caller).
    fn input_matrix<'py>(&self, py: Python<'py>, k: usize, x: PyReadonlyArrayDyn<'_, f64>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let (p, r, _) = self.dims();
        core(py, ilc_core::check_memory("plant", ilc_core::product(&[p, r])))?;
        let mut b = DMatrix::zeros(p, r);
        self.plant.input_matrix(k, &to_vec(&x), &mut b);
        self.checked(py, Ok(()))?;
        array(py, b.transpose().as_slice().to_vec(), &[p, r])
    }

    /// A(k), m x p.
    fn output_matrix<'py>(&self, py: Python<'py>, k: usize) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let (p, _, m) = self.dims();
        core(py, ilc_core::check_memory("plant", ilc_core::product(&[m, p])))?;
        let mut a = DMatrix::zeros(m, p);
        self.plant.output_matrix(k, &mut a);
        self.checked(py, Ok(()))?;
        array(py, a.transpose().as_slice().to_vec(), &[m, p])
    }
}

/// A learning law of the core. Build it through the `ilc` package's law classes.
#[pyclass(frozen, module = "ilc._core", name = "Law")]
struct PyLaw {
    law: Arc<dyn Law>,
    /// The plant a model-based law uses as its model, if it was given: its Python
    /// callbacks' errors are reported like the plant's.
    model: Option<Arc<NativePlant>>,
}

impl PyLaw {
    fn new(law: impl Law + 'static) -> Self {
        PyLaw { law: Arc::new(law), model: None }
    }

    /// The exception a Python callback of the law's model raised, if any.
    fn callback_error(&self) -> Option<PyErr> {
        match self.model.as_deref() {
            Some(NativePlant::Callback(c)) => c.take_error(),
            _ => None,
        }
    }
}

/// The model of a model-based law: a plant and its initial state, or the default (the
/// plant that runs the trials).
fn law_model(model: Option<&PyPlant>, model_x0: Option<PyReadonlyArrayDyn<'_, f64>>) -> (laws::Model, Option<Arc<NativePlant>>) {
    match model {
        Some(plant) => (laws::Model::new(plant.plant.clone(), model_x0.as_ref().map(to_vec)), Some(plant.plant.clone())),
        None => (laws::Model::default(), None),
    }
}

/// A weight: a number (times the identity) or a matrix.
fn weight(value: &Bound<'_, PyAny>, what: &str) -> PyResult<laws::Weight> {
    if value.is_instance_of::<PyFloat>() || value.is_instance_of::<PyInt>() {
        return Ok(laws::Weight::Scalar(value.extract()?));
    }
    let a: PyReadonlyArrayDyn<'_, f64> = value.extract()?;
    Ok(laws::Weight::Matrix(matrix(&a, what)?))
}

#[pymethods]
impl PyLaw {
    /// Law (3) with gain L: (r, m), or (n, r, m) for L(k); relative degree d.
    #[staticmethod]
    #[pyo3(signature = (learning_gain, relative_degree=1))]
    fn p_type(learning_gain: PyReadonlyArrayDyn<'_, f64>, relative_degree: usize) -> PyResult<Self> {
        Ok(PyLaw::new(PType::new(gain(&learning_gain)?).with_relative_degree(relative_degree)))
    }

    /// The PD law with gains Γp and Γd (each (r, m) or (n, r, m)).
    #[staticmethod]
    #[pyo3(signature = (gain_p, gain_d, relative_degree=1))]
    fn pd(gain_p: PyReadonlyArrayDyn<'_, f64>, gain_d: PyReadonlyArrayDyn<'_, f64>, relative_degree: usize) -> PyResult<Self> {
        Ok(PyLaw::new(laws::PD::new(gain(&gain_p)?, gain(&gain_d)?).with_relative_degree(relative_degree)))
    }

    /// The filtered law Q[u + L e]. L: `learning_gain` (r, m) with `lead`, after the filter
    /// `l_b`/`l_a` when given; or `inverse_gamma` times the inverse of `model` (or of the
    /// plant). Q: `q_b`/`q_a`, or none. `edge`: "zero" or "pad". `baseline`: filter u - it.
    #[staticmethod]
    #[pyo3(signature = (learning_gain=None, lead=1, l_b=None, l_a=None, inverse_gamma=None, model=None, model_x0=None, q_b=None, q_a=None, edge="zero", baseline=None))]
    #[allow(clippy::too_many_arguments)]
    fn filtered(
        py: Python<'_>,
        learning_gain: Option<PyReadonlyArrayDyn<'_, f64>>,
        lead: usize,
        l_b: Option<PyReadonlyArrayDyn<'_, f64>>,
        l_a: Option<PyReadonlyArrayDyn<'_, f64>>,
        inverse_gamma: Option<f64>,
        model: Option<PyRef<'_, PyPlant>>,
        model_x0: Option<PyReadonlyArrayDyn<'_, f64>>,
        q_b: Option<PyReadonlyArrayDyn<'_, f64>>,
        q_a: Option<PyReadonlyArrayDyn<'_, f64>>,
        edge: &str,
        baseline: Option<PyReadonlyArrayDyn<'_, f64>>,
    ) -> PyResult<Self> {
        let (model, native) = law_model(model.as_deref(), model_x0);
        let learning = match (inverse_gamma, learning_gain) {
            (Some(gamma), None) => laws::LearningFilter::Inverse { gamma, model },
            (None, Some(g)) => {
                let gain = matrix(&g, "learning_gain")?;
                match (l_b, l_a) {
                    (Some(b), Some(a)) => {
                        laws::LearningFilter::Filter { gain, filter: core(py, laws::IirFilter::new("l filter", &to_vec(&b), &to_vec(&a)))?, lead }
                    }
                    (None, None) => laws::LearningFilter::Lead { gain, lead },
                    _ => {
                        return Err(to_py_err(
                            py,
                            IlcError::InvalidParameter {
                                what: "l_b, l_a",
                                message: "give both of the learning filter's coefficients, or neither".into(),
                            },
                        ))
                    }
                }
            }
            _ => {
                return Err(to_py_err(
                    py,
                    IlcError::InvalidParameter {
                        what: "learning_gain",
                        message: "give either a learning gain or inverse_gamma (the inverse of a model)".into(),
                    },
                ))
            }
        };
        let q = match (q_b, q_a) {
            (Some(b), Some(a)) => Some(core(py, laws::IirFilter::new("q filter", &to_vec(&b), &to_vec(&a)))?),
            (None, None) => None,
            _ => {
                return Err(to_py_err(
                    py,
                    IlcError::InvalidParameter { what: "q_b, q_a", message: "give both of the Q filter's coefficients, or neither".into() },
                ))
            }
        };
        let edge = match edge {
            "zero" => laws::Edge::Zero,
            "pad" => laws::Edge::Pad,
            other => {
                return Err(to_py_err(
                    py,
                    IlcError::InvalidParameter { what: "edge", message: format!("expected \"zero\" or \"pad\", got {other:?}") },
                ))
            }
        };
        let mut law = laws::Filtered::new(learning, q, edge);
        if let Some(b) = baseline {
            law = law.with_baseline(to_vec(&b));
        }
        Ok(PyLaw { law: Arc::new(law), model: native })
    }

    /// The inverse-model law with gain gamma.
    #[staticmethod]
    #[pyo3(signature = (gamma, model=None, model_x0=None))]
    fn inverse(gamma: f64, model: Option<PyRef<'_, PyPlant>>, model_x0: Option<PyReadonlyArrayDyn<'_, f64>>) -> Self {
        let (model, native) = law_model(model.as_deref(), model_x0);
        PyLaw { law: Arc::new(laws::InverseModel::new(gamma, model)), model: native }
    }

    /// The gradient law with step beta (None: 1/||Q^(1/2) T||^2) and weight Q.
    #[staticmethod]
    #[pyo3(signature = (beta, q_weight, model=None, model_x0=None))]
    fn gradient(
        beta: Option<f64>,
        q_weight: &Bound<'_, PyAny>,
        model: Option<PyRef<'_, PyPlant>>,
        model_x0: Option<PyReadonlyArrayDyn<'_, f64>>,
    ) -> PyResult<Self> {
        let (model, native) = law_model(model.as_deref(), model_x0);
        Ok(PyLaw { law: Arc::new(laws::Gradient::new(beta, weight(q_weight, "q_weight")?, model)), model: native })
    }

    /// The norm-optimal law with weights Q and R.
    #[staticmethod]
    #[pyo3(signature = (q_weight, r_weight, model=None, model_x0=None))]
    fn norm_optimal(
        q_weight: &Bound<'_, PyAny>,
        r_weight: &Bound<'_, PyAny>,
        model: Option<PyRef<'_, PyPlant>>,
        model_x0: Option<PyReadonlyArrayDyn<'_, f64>>,
    ) -> PyResult<Self> {
        let (model, native) = law_model(model.as_deref(), model_x0);
        Ok(PyLaw { law: Arc::new(laws::NormOptimal::new(weight(q_weight, "q_weight")?, weight(r_weight, "r_weight")?, model)), model: native })
    }

    /// Norrlöf's optimization law with rho and lam.
    #[staticmethod]
    #[pyo3(signature = (rho, lam, model=None, model_x0=None))]
    fn optimization(rho: f64, lam: f64, model: Option<PyRef<'_, PyPlant>>, model_x0: Option<PyReadonlyArrayDyn<'_, f64>>) -> Self {
        let (model, native) = law_model(model.as_deref(), model_x0);
        PyLaw { law: Arc::new(laws::Optimization::new(rho, lam, model)), model: native }
    }

    /// The constrained law: weights Q, R (input change), S (input), step gamma, optional
    /// bounds (flat, per channel or per step and channel) and the model.
    #[staticmethod]
    #[pyo3(signature = (q_weight, r_weight, s_weight, step, u_min=None, u_max=None, du_max=None, y_min=None, y_max=None, model=None, model_x0=None, iterations=1))]
    #[allow(clippy::too_many_arguments)]
    fn constrained(
        q_weight: &Bound<'_, PyAny>,
        r_weight: &Bound<'_, PyAny>,
        s_weight: &Bound<'_, PyAny>,
        step: f64,
        u_min: Option<PyReadonlyArrayDyn<'_, f64>>,
        u_max: Option<PyReadonlyArrayDyn<'_, f64>>,
        du_max: Option<PyReadonlyArrayDyn<'_, f64>>,
        y_min: Option<PyReadonlyArrayDyn<'_, f64>>,
        y_max: Option<PyReadonlyArrayDyn<'_, f64>>,
        model: Option<PyRef<'_, PyPlant>>,
        model_x0: Option<PyReadonlyArrayDyn<'_, f64>>,
        iterations: usize,
    ) -> PyResult<Self> {
        let (model, native) = law_model(model.as_deref(), model_x0);
        let bound = |b: &Option<PyReadonlyArrayDyn<'_, f64>>| b.as_ref().map(to_vec);
        let limits = laws::Limits { u_min: bound(&u_min), u_max: bound(&u_max), du_max: bound(&du_max), y_min: bound(&y_min), y_max: bound(&y_max) };
        let law =
            laws::Constrained::new(weight(q_weight, "q_weight")?, weight(r_weight, "r_weight")?, weight(s_weight, "s_weight")?, step, limits, model)
                .with_iterations(iterations);
        Ok(PyLaw { law: Arc::new(law), model: native })
    }

    /// The model-free gradient law with perturbation alpha and step beta.
    #[staticmethod]
    fn model_free(alpha: f64, beta: f64) -> Self {
        PyLaw::new(laws::ModelFree::new(alpha, beta))
    }

    /// The law's name, as in a configuration's `[law] type`.
    #[getter]
    fn kind(&self) -> &'static str {
        self.law.kind()
    }

    /// Experiments per trial (more than 1 for the model-free law).
    #[getter]
    fn experiments_per_trial(&self) -> usize {
        self.law.experiments_per_trial()
    }
}

/// One learning run of a law on a real machine (no plant in the core): the law's state
/// between the experiments that Python records.
#[pyclass(module = "ilc._core", name = "LawRun")]
struct PyLawRun {
    model: Option<Arc<NativePlant>>,
    state: std::sync::Mutex<Box<dyn ilc_core::LawState>>,
    dims: (usize, usize, usize),
    reference: Vec<f64>,
    x0: Vec<f64>,
    u0: Vec<f64>,
    /// The machine's actuator limits, if given: every input handed out is projected onto them.
    limits: Option<ilc_core::plants::InputLimits>,
}

#[pymethods]
impl PyLawRun {
    /// A run of `law` towards `reference` (n+1, m) from `u0` (n, r); `x0` is the state
    /// the model-based laws start their model from (p values, p = `states`); `limits`
    /// the actuator's (u_min, u_max), r values each.
    #[new]
    #[pyo3(signature = (law, reference, u0, x0, limits=None))]
    fn new(
        py: Python<'_>,
        law: &PyLaw,
        reference: PyReadonlyArrayDyn<'_, f64>,
        u0: PyReadonlyArrayDyn<'_, f64>,
        x0: PyReadonlyArrayDyn<'_, f64>,
        limits: Option<(Vec<f64>, Vec<f64>)>,
    ) -> PyResult<Self> {
        // (n+1, m) and (n, r), checked by the Python layer
        let (rs, us) = (reference.shape().to_vec(), u0.shape().to_vec());
        if rs.len() != 2 || us.len() != 2 || rs[0] != us[0] + 1 || us[0] == 0 {
            return Err(to_py_err(
                py,
                IlcError::DimensionMismatch {
                    what: "reference, u0",
                    expected: "(n+1, m) and (n, r), n >= 1".into(),
                    got: format!("{rs:?} and {us:?}"),
                },
            ));
        }
        let (n, r, m) = (us[0], us[1], rs[1]);
        let (reference, u0, x0) = (to_vec(&reference), to_vec(&u0), to_vec(&x0));
        let dims = (x0.len(), r, m);
        let limits = limits.map(|(lo, hi)| core(py, ilc_core::plants::InputLimits::new(lo, hi, r))).transpose()?;
        let problem = laws::Problem { dims, horizon: n, reference: &reference, x0: &x0, u0: &u0, plant: None, input_limits: limits.as_ref() };
        core(py, law.law.check(&problem))?;
        let state = core(py, law.law.start(&problem))?;
        Ok(PyLawRun { model: law.model.clone(), state: std::sync::Mutex::new(state), dims, reference, x0, u0, limits })
    }

    /// `u` (n, r) projected onto the actuator's limits (unchanged without limits).
    fn project<'py>(&self, py: Python<'py>, u: PyReadonlyArrayDyn<'_, f64>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let shape = u.shape().to_vec();
        let mut u = to_vec(&u);
        if let Some(limits) = &self.limits {
            limits.project(&mut u);
        }
        array(py, u, &shape)
    }

    /// How many samples of `u` (n, r) are at an actuator limit (0 without limits).
    fn at_limits(&self, u: PyReadonlyArrayDyn<'_, f64>) -> usize {
        self.limits.as_ref().map_or(0, |l| l.at_limits(&to_vec(&u)))
    }

    /// From experiment `experiment` (0: the trial itself) of trial `index`, with its
    /// input (n, r), outputs and errors (n+1, m): the next input (n, r) and whether it is
    /// the next trial's ("trial") or an extra experiment's ("experiment").
    fn next<'py>(
        &self,
        py: Python<'py>,
        index: usize,
        experiment: usize,
        input: PyReadonlyArrayDyn<'_, f64>,
        output: PyReadonlyArrayDyn<'_, f64>,
        error: PyReadonlyArrayDyn<'_, f64>,
    ) -> PyResult<(Bound<'py, PyArrayDyn<f64>>, &'static str)> {
        let (input, output, error) = (to_vec(&input), to_vec(&output), to_vec(&error));
        let n = self.u0.len() / self.dims.1;
        for (what, got, want) in
            [("input", input.len(), self.u0.len()), ("output", output.len(), self.reference.len()), ("error", error.len(), self.reference.len())]
        {
            if got != want {
                return Err(to_py_err(
                    py,
                    IlcError::DimensionMismatch { what: "trial", expected: format!("{what} of {want} values"), got: format!("{got}") },
                ));
            }
        }
        let problem = laws::Problem {
            dims: self.dims,
            horizon: n,
            reference: &self.reference,
            x0: &self.x0,
            u0: &self.u0,
            plant: None,
            input_limits: self.limits.as_ref(),
        };
        let mut next = input.clone();
        let trial = laws::Trial { index, experiment, input: &input, output: &output, error: &error };
        // With the GIL held: a model of Python functions needs it, and a law's step on
        // one trial is short.
        let mut state = self.state.lock().map_err(|_| pyo3::exceptions::PyRuntimeError::new_err("a law's run panicked before (a bug in ilc)"))?;
        let kind = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| state.next_input(&problem, &trial, &mut next)))
            .map_err(|_| pyo3::exceptions::PyRuntimeError::new_err("the computation panicked (a bug in ilc)"))?;
        if let Some(NativePlant::Callback(c)) = self.model.as_deref() {
            if let Some(err) = c.take_error() {
                return Err(err);
            }
        }
        let kind = core(py, kind)?;
        if let Some(limits) = &self.limits {
            limits.project(&mut next);
        }
        let kind = if kind == laws::Next::Trial { "trial" } else { "experiment" };
        Ok((array(py, next, &[n, self.dims.1])?, kind))
    }
}

/// The Markov parameters M_d(k) = A(k+d) F_{k+d-1}..F_{k+1} B(x(k), k), k = 0..n-d,
/// along states (n+1, p) and inputs (n, r): returns (n-d+1, m, r).
#[pyfunction]
fn markov<'py>(
    py: Python<'py>,
    plant: &PyPlant,
    states: PyReadonlyArrayDyn<'_, f64>,
    inputs: PyReadonlyArrayDyn<'_, f64>,
    d: usize,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let (_, r, m) = plant.dims();
    let lin = plant.checked(py, ilc_core::Linearization::new(&*plant.plant, &to_vec(&states), &to_vec(&inputs)))?;
    if d == 0 || d > lin.horizon() {
        return Err(to_py_err(
            py,
            IlcError::InvalidParameter { what: "relative_degree", message: format!("must be in 1..={}, got {d}", lin.horizon()) },
        ));
    }
    let mut flat = Vec::new();
    for mk in lin.markov(d) {
        for i in 0..m {
            for j in 0..r {
                flat.push(mk[(i, j)]);
            }
        }
    }
    array(py, flat, &[lin.horizon() + 1 - d, m, r])
}

/// The relative degree along the trial from x0 (p,) with inputs (n, r), or None.
#[pyfunction]
fn relative_degree(py: Python<'_>, plant: &PyPlant, x0: PyReadonlyArrayDyn<'_, f64>, inputs: PyReadonlyArrayDyn<'_, f64>) -> PyResult<Option<usize>> {
    plant.checked(py, ilc_core::relative_degree(&*plant.plant, &to_vec(&x0), &to_vec(&inputs)))
}

/// A digital Butterworth low-pass of `order` with cutoff `cutoff` Hz at sampling interval
/// `dt`: returns (b, a).
#[pyfunction]
fn butterworth<'py>(py: Python<'py>, order: usize, cutoff: f64, dt: f64) -> PyResult<ArrayPair<'py>> {
    let filter = core(py, laws::butterworth(order, cutoff, dt))?;
    let (b, a) = filter.coefficients();
    Ok((array(py, b.to_vec(), &[b.len()])?, array(py, a.to_vec(), &[a.len()])?))
}

/// One trial. Returns (x, y), time-major: (n+1, p) and (n+1, m).
#[pyfunction]
#[pyo3(signature = (plant, x0, u, w=None, v=None))]
fn rollout<'py>(
    py: Python<'py>,
    plant: &PyPlant,
    x0: PyReadonlyArrayDyn<'_, f64>,
    u: PyReadonlyArrayDyn<'_, f64>,
    w: Option<PyReadonlyArrayDyn<'_, f64>>,
    v: Option<PyReadonlyArrayDyn<'_, f64>>,
) -> PyResult<ArrayPair<'py>> {
    let (p, r, m) = plant.dims();
    let (x0, u) = (to_vec(&x0), to_vec(&u));
    let (w, v) = (w.as_ref().map(to_vec), v.as_ref().map(to_vec));
    let n = u.len() / r.max(1);
    core(py, ilc_core::check_memory("u", ilc_core::product(&[n + 1, p + m])))?;
    let mut x = vec![0.0; (n + 1) * p];
    let mut y = vec![0.0; (n + 1) * m];
    let res = py.detach(|| ilc_core::rollout(&*plant.plant, &x0, &u, w.as_deref(), v.as_deref(), &mut x, &mut y));
    plant.checked(py, res)?;
    Ok((array(py, x, &[n + 1, p])?, array(py, y, &[n + 1, m])?))
}

/// Law (3): returns u + L(k) e(k+1); u is (n, r), e is (n+1, m), time-major.
#[pyfunction]
fn update<'py>(
    py: Python<'py>,
    learning_gain: PyReadonlyArrayDyn<'_, f64>,
    u: PyReadonlyArrayDyn<'_, f64>,
    e: PyReadonlyArrayDyn<'_, f64>,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let shape = u.shape().to_vec();
    let gain = gain(&learning_gain)?;
    let mut u = to_vec(&u);
    core(py, ilc_core::update(&gain, &mut u, &to_vec(&e)))?;
    array(py, u, &shape)
}

/// What a single run takes besides the plant, converted once: the law, y_d, x_d(0), u_0,
/// T, whether the history is kept, alpha, the disturbance (w, v, x0 error: None, a
/// bound, or arrays; seed; first trial) and the region. `ilc.LearningRun` builds one
/// per run (and per group of trials of a logged run).
#[pyclass(frozen, module = "ilc._core", name = "RunSpec")]
struct PyRunSpec {
    law: Py<PyLaw>,
    setup: LearningSetup,
    options: RunOptions,
}

/// What `RunSpec.for_p_type` returns: the spec, its law, u0 and condition (4)'s rho.
type CheckedRun<'py> = (PyRunSpec, Py<PyLaw>, Bound<'py, PyAny>, f64);

#[pymethods]
impl PyRunSpec {
    #[new]
    #[pyo3(signature = (law, reference, x0, u0, trials, keep_history, alpha, w=None, v=None, x0_error=None, seed=0, first_trial=0, region=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        law: Bound<'_, PyLaw>,
        reference: PyReadonlyArrayDyn<'_, f64>,
        x0: PyReadonlyArrayDyn<'_, f64>,
        u0: PyReadonlyArrayDyn<'_, f64>,
        trials: usize,
        keep_history: bool,
        alpha: f64,
        w: Option<&Bound<'_, PyAny>>,
        v: Option<&Bound<'_, PyAny>>,
        x0_error: Option<&Bound<'_, PyAny>>,
        seed: u64,
        first_trial: u64,
        region: Option<(PyReadonlyArrayDyn<'_, f64>, PyReadonlyArrayDyn<'_, f64>)>,
    ) -> PyResult<Self> {
        let setup = LearningSetup {
            reference: to_vec(&reference),
            x0: to_vec(&x0),
            u0: to_vec(&u0),
            law: law.get().law.clone(),
            disturbance: Disturbance { w: noise(w, 3)?, v: noise(v, 3)?, x0: noise(x0_error, 2)?, seed, first_trial },
            region: region.map(|(lower, upper)| Region { lower: to_vec(&lower), upper: to_vec(&upper) }),
        };
        Ok(PyRunSpec { law: law.unbind(), setup, options: RunOptions { trials, keep_history, alpha } })
    }

    /// A run of law (3) with gain L and relative degree 1, without disturbance or region,
    /// checked and converted in one call (a short run's checks one by one in Python cost
    /// more than its trials). Returns (spec, the law, u0, condition (4)'s rho at x0) when
    /// `reference` y_d (m, n+1) with n >= 1, `x0` (p,) and `u0` (r, n) (None: zeros) are
    /// numpy arrays (not a subclass) of float64 in C or Fortran order of those shapes with
    /// finite values, L is (r, m) or (n, r, m),
    /// `trials` (>= 1) and `first_trial` are ints, `alpha` a finite float >= 1 and
    /// `keep_history` a bool (those types exactly: what the checks in Python return
    /// unchanged), the plant calls no Python, and A(k+1) B(x0, k) != 0 at every k
    /// (relative degree 1 at x0). Otherwise None: `ilc.LearningRun` then checks the
    /// arguments one by one, with messages that name them, and builds the spec with `new`.
    #[staticmethod]
    #[allow(clippy::too_many_arguments)]
    fn for_p_type<'py>(
        py: Python<'py>,
        plant: &PyPlant,
        learning_gain: &Bound<'py, PyArrayDyn<f64>>,
        reference: &Bound<'py, PyAny>,
        x0: &Bound<'py, PyAny>,
        u0: &Bound<'py, PyAny>,
        trials: &Bound<'py, PyAny>,
        keep_history: &Bound<'py, PyAny>,
        alpha: &Bound<'py, PyAny>,
        first_trial: &Bound<'py, PyAny>,
    ) -> PyResult<Option<CheckedRun<'py>>> {
        // The values of a float64 array in C or Fortran order (what the checks in Python
        // accept as it is) of a shape that `fits`, if finite; 2-D ones time-major (their
        // transpose). Copied without a borrow of the array (a short run's other cost).
        fn plain(a: &Bound<'_, PyAny>, fits: impl Fn(&[usize]) -> bool) -> Option<Vec<f64>> {
            if !a.get_type().is(a.py().get_type::<PyUntypedArray>()) {
                return None; // (a subclass of ndarray, such as np.matrix, is converted in Python)
            }
            let a = a.cast::<PyArrayDyn<f64>>().ok().filter(|a| fits(a.shape()))?;
            let values = a.to_vec().ok().filter(|v| v.iter().all(|x| x.is_finite()))?;
            Some(match a.shape() {
                // (a one-row or one-column matrix is in both orders)
                &[rows, cols] if rows > 1 && cols > 1 && a.is_c_contiguous() => {
                    let mut out = Vec::with_capacity(values.len());
                    for j in 0..cols {
                        out.extend((0..rows).map(|i| values[i * cols + j]));
                    }
                    out
                }
                _ => values,
            })
        }
        // The scalars as the checks in Python return them unchanged: an int (not a bool)
        // in range, a finite float >= 1, a bool.
        let exact = trials.is_exact_instance_of::<PyInt>()
            && first_trial.is_exact_instance_of::<PyInt>()
            && alpha.is_exact_instance_of::<PyFloat>()
            && keep_history.is_exact_instance_of::<PyBool>();
        let scalars = || Some((trials.extract::<usize>().ok()?, first_trial.extract::<u64>().ok()?, alpha.extract::<f64>().ok()?));
        let Some((trials, first_trial, alpha)) = scalars().filter(|&(t, _, a)| exact && t >= 1 && (1.0..=f64::MAX).contains(&a)) else {
            return Ok(None);
        };
        let keep_history = keep_history.is_truthy()?;
        if plant.plant.calls_python() {
            return Ok(None);
        }
        let (p, r, m) = plant.dims();
        let Some(n) = reference.cast::<PyArrayDyn<f64>>().ok().and_then(|a| match a.shape() {
            &[_, steps] if steps >= 2 => Some(steps - 1),
            _ => None,
        }) else {
            return Ok(None);
        };
        let (Some(reference_values), Some(x0)) = (plain(reference, |s| s == [m, n + 1]), plain(x0, |s| s == [p])) else {
            return Ok(None);
        };
        let (u0_values, u0) = if u0.is_none() {
            (vec![0.0; n * r], numpy::PyArray2::<f64>::zeros(py, [r, n], false).into_any())
        } else {
            let Some(given) = plain(u0, |s| s == [r, n]) else { return Ok(None) };
            (given, u0.clone())
        };
        let fits = match *learning_gain.shape() {
            [rows, cols] => (rows, cols) == (r, m),
            [steps, rows, cols] => (steps, rows, cols) == (n, r, m),
            _ => false,
        };
        if !fits {
            return Ok(None);
        }
        let gain = gain(&learning_gain.try_readonly()?)?;
        let rho = match ilc_core::condition_rho_at_start(&*plant.plant, &gain, &x0, n) {
            Ok(report) if report.zero_step.is_none() => report.rho,
            _ => return Ok(None),
        };
        let law = Py::new(py, PyLaw::new(PType::new(gain)))?;
        let setup = LearningSetup {
            reference: reference_values,
            x0,
            u0: u0_values,
            law: law.get().law.clone(),
            disturbance: Disturbance { w: Noise::Zero, v: Noise::Zero, x0: Noise::Zero, seed: 0, first_trial },
            region: None,
        };
        let spec = PyRunSpec { law: law.clone_ref(py), setup, options: RunOptions { trials, keep_history, alpha } };
        Ok(Some((spec, law, u0, rho)))
    }
}

/// T trials of rollout and the law of `spec` on `plant`. Returns a dict of arrays
/// (time-major).
#[pyfunction]
fn learn<'py>(py: Python<'py>, plant: &PyPlant, spec: &PyRunSpec) -> PyResult<Bound<'py, PyDict>> {
    let (p, r, m) = plant.dims();
    let (law, setup, options) = (spec.law.get(), &spec.setup, &spec.options);
    let dims = (p, r, m);
    // A model of Python functions is called on this thread, like such a plant.
    let callback_model = matches!(law.model.as_deref(), Some(NativePlant::Callback(_)));
    let estimate = if callback_model { 0.0 } else { work_estimate(plant, 1, options.trials, setup.u0.len() / r.max(1)) };
    // An expression plant runs as itself, so that the engine calls its steps directly.
    let run = |cancel: &AtomicBool| match &*plant.plant {
        NativePlant::Expression(e) => ilc_core::learn_until_stopped(&**e, setup, options, cancel),
        other => ilc_core::learn_until_stopped(other, setup, options, cancel),
    };
    match interruptible(py, estimate, run)? {
        // A kept callback error always wins: a run must not succeed past a failed call.
        Outcome::Done(Ok(result)) => match plant.callback_error().or_else(|| law.callback_error()) {
            Some(err) => Err(err),
            None => learning_dict(py, result, dims),
        },
        Outcome::Done(Err(stopped)) => {
            // A callback's own exception explains the divergence its NaN caused.
            let err = plant.callback_error().or_else(|| law.callback_error()).unwrap_or_else(|| to_py_err(py, stopped.error));
            Err(with_partial(py, err, stopped.completed, dims))
        }
        Outcome::Signalled(signal, Ok(result)) => Err(with_partial(py, signal, Some(Box::new(result)), dims)),
        Outcome::Signalled(signal, Err(stopped)) => Err(with_partial(py, signal, stopped.completed, dims)),
    }
}

/// sup_k ||z(k)|| alpha^-k for z of shape (time, dim).
#[pyfunction]
fn alpha_norm(py: Python<'_>, z: PyReadonlyArrayDyn<'_, f64>, alpha: f64) -> PyResult<f64> {
    let dim = if z.ndim() == 2 { z.shape()[1] } else { 1 };
    core(py, ilc_core::alpha_norm(&to_vec(&z), dim, alpha))
}

/// Condition (4) along states (time, p). Returns a dict.
#[pyfunction]
fn condition_rho<'py>(
    py: Python<'py>,
    plant: &PyPlant,
    learning_gain: PyReadonlyArrayDyn<'_, f64>,
    states: PyReadonlyArrayDyn<'_, f64>,
    horizon: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let report = plant.checked(py, ilc_core::condition_rho(&*plant.plant, &gain(&learning_gain)?, &to_vec(&states), horizon))?;
    condition_dict(py, report)
}

/// Condition (4) with x(k) = x0 (p,) at every k, as a run checks it before its first
/// trial. Returns the dict of `condition_rho`.
#[pyfunction]
fn condition_rho_at_start<'py>(
    py: Python<'py>,
    plant: &PyPlant,
    learning_gain: PyReadonlyArrayDyn<'_, f64>,
    x0: PyReadonlyArrayDyn<'_, f64>,
    horizon: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let report = plant.checked(py, ilc_core::condition_rho_at_start(&*plant.plant, &gain(&learning_gain)?, &to_vec(&x0), horizon))?;
    condition_dict(py, report)
}

fn condition_dict(py: Python<'_>, report: ilc_core::ConditionReport) -> PyResult<Bound<'_, PyDict>> {
    let out = PyDict::new(py);
    out.set_item(intern!(py, "rho"), report.rho)?;
    out.set_item(intern!(py, "worst_step"), report.worst_step)?;
    out.set_item(intern!(py, "exact"), report.exact)?;
    out.set_item(intern!(py, "min_singular_value"), report.min_singular_value)?;
    out.set_item(intern!(py, "zero_step"), report.zero_step)?;
    Ok(out)
}

/// The reachable reference of the paper's experiment for a single-link plant:
/// returns (reference (n+1, 2), x_d(0) (2,)).
#[pyfunction]
fn single_link_reference<'py>(py: Python<'py>, plant: &PyPlant, horizon: usize, final_angle: f64) -> PyResult<ArrayPair<'py>> {
    let NativePlant::Builtin(BuiltinPlant::SingleLink(link)) = &*plant.plant else {
        return Err(PyTypeError::new_err("plant: expected a SingleLink plant"));
    };
    let (y, x0) = core(py, ilc_core::single_link_reference(link, horizon, final_angle))?;
    Ok((array(py, y, &[horizon + 1, 2])?, array(py, x0.to_vec(), &[2])?))
}

fn region(lo: Option<PyReadonlyArrayDyn<'_, f64>>, hi: Option<PyReadonlyArrayDyn<'_, f64>>, samples: usize, seed: u64) -> Option<StateBox> {
    match (lo, hi) {
        (Some(lo), Some(hi)) => Some(StateBox { lo: to_vec(&lo), hi: to_vec(&hi), samples, seed }),
        _ => None,
    }
}

/// b_A, b_B, c_f, c_B of the plant over a horizon (closed forms, or estimates over the
/// box lo..hi), and b_L of the gain.
#[pyfunction]
#[pyo3(signature = (plant, learning_gain, horizon, lo=None, hi=None, samples=256, seed=0))]
#[allow(clippy::too_many_arguments)]
fn plant_constants<'py>(
    py: Python<'py>,
    plant: &PyPlant,
    learning_gain: PyReadonlyArrayDyn<'_, f64>,
    horizon: usize,
    lo: Option<PyReadonlyArrayDyn<'_, f64>>,
    hi: Option<PyReadonlyArrayDyn<'_, f64>>,
    samples: usize,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let gain = gain(&learning_gain)?;
    let (_, r, m) = plant.dims();
    core(py, gain.validate(r, m, horizon))?;
    let boxed = region(lo, hi, samples, seed);
    let c = py.detach(|| match &*plant.plant {
        NativePlant::Builtin(p) => ilc_core::plant_constants(p, horizon, boxed.as_ref()),
        NativePlant::Expression(_) | NativePlant::Callback(_) | NativePlant::Known { .. } | NativePlant::Saturated { .. } => match boxed.as_ref() {
            Some(region) => ilc_core::estimate_constants(&*plant.plant, horizon, region),
            None => Err(IlcError::InvalidParameter {
                what: "region",
                message: "this plant has no closed-form constants: c_f, b_B and c_B are estimated over a region of states; give one".into(),
            }),
        },
    });
    if let Some(err) = plant.callback_error() {
        return Err(err);
    }
    let c = core(py, c)?;
    let out = PyDict::new(py);
    out.set_item("b_L", core(py, ilc_core::gain_bound(&gain, horizon))?)?;
    out.set_item("b_A", c.b_a)?;
    out.set_item("b_B", c.b_b)?;
    out.set_item("c_f", c.c_f)?;
    out.set_item("c_B", c.c_b)?;
    out.set_item("exact", c.exact)?;
    Ok(out)
}

/// Condition (4) sampled over the box lo..hi for all k < horizon.
#[pyfunction]
#[pyo3(signature = (plant, learning_gain, horizon, lo, hi, samples=256, seed=0))]
#[allow(clippy::too_many_arguments)]
fn condition_over_region<'py>(
    py: Python<'py>,
    plant: &PyPlant,
    learning_gain: PyReadonlyArrayDyn<'_, f64>,
    horizon: usize,
    lo: PyReadonlyArrayDyn<'_, f64>,
    hi: PyReadonlyArrayDyn<'_, f64>,
    samples: usize,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let gain = gain(&learning_gain)?;
    let boxed = StateBox { lo: to_vec(&lo), hi: to_vec(&hi), samples, seed };
    let rep = py.detach(|| ilc_core::condition_over_region(&*plant.plant, &gain, horizon, &boxed));
    let rep = plant.checked(py, rep)?;
    let out = PyDict::new(py);
    let p = rep.worst_state.len();
    out.set_item("rho", rep.rho)?;
    out.set_item("worst_step", rep.worst_step)?;
    out.set_item("worst_state", array(py, rep.worst_state, &[p])?)?;
    out.set_item("min_singular_value", rep.min_singular_value)?;
    Ok(out)
}

fn inversion_dict<'py>(py: Python<'py>, inv: ilc_core::Inversion, dims: (usize, usize, usize)) -> PyResult<Bound<'py, PyDict>> {
    let (p, r, m) = dims;
    let n = inv.u.len() / r;
    let out = PyDict::new(py);
    out.set_item("u", array(py, inv.u, &[n, r])?)?;
    out.set_item("x", array(py, inv.x, &[n + 1, p])?)?;
    out.set_item("residual", array(py, inv.residual, &[n + 1, m])?)?;
    out.set_item("max_residual", inv.max_residual)?;
    out.set_item("amplification", inv.amplification)?;
    out.set_item("worst_step", inv.worst_step)?;
    Ok(out)
}

/// u_d, x_d from y_d (reference (n+1, m)) by least-squares inversion; with a gain, the
/// rest point of law (3) instead.
#[pyfunction]
#[pyo3(signature = (plant, reference, x0, learning_gain=None))]
fn invert_reference<'py>(
    py: Python<'py>,
    plant: &PyPlant,
    reference: PyReadonlyArrayDyn<'_, f64>,
    x0: PyReadonlyArrayDyn<'_, f64>,
    learning_gain: Option<PyReadonlyArrayDyn<'_, f64>>,
) -> PyResult<Bound<'py, PyDict>> {
    let (reference, x0) = (to_vec(&reference), to_vec(&x0));
    let inv = match learning_gain {
        None => py.detach(|| ilc_core::invert_reference(&*plant.plant, &reference, &x0)),
        Some(g) => {
            let g = gain(&g)?;
            py.detach(|| ilc_core::law_fixed_point(&*plant.plant, &reference, &x0, &g))
        }
    };
    inversion_dict(py, plant.checked(py, inv)?, plant.dims())
}

/// A reachable reference from `desired` ((n+1, q)) of the outputs `outputs` from x0:
/// (u (n, r), x (n+1, p), y (n+1, m), residual (n+1, q), max residual, relative degree).
#[pyfunction]
fn reachable_reference<'py>(
    plant: &PyPlant,
    desired: PyReadonlyArrayDyn<'py, f64>,
    outputs: Vec<usize>,
    x0: PyReadonlyArrayDyn<'_, f64>,
) -> PyResult<Bound<'py, pyo3::types::PyTuple>> {
    let py = desired.py();
    let (desired, x0) = (to_vec(&desired), to_vec(&x0));
    let q = outputs.len();
    let res = py.detach(|| ilc_core::reachable_reference(&*plant.plant, &desired, &outputs, &x0));
    let out = plant.checked(py, res)?;
    let (p, r, m) = plant.dims();
    let n = out.u.len() / r.max(1);
    (
        array(py, out.u, &[n, r])?,
        array(py, out.x, &[n + 1, p])?,
        array(py, out.y, &[n + 1, m])?,
        array(py, out.residual, &[n + 1, q])?,
        out.max_residual,
        out.relative_degree,
    )
        .into_pyobject(py)
}

fn proof_constants_from(c: &Bound<'_, PyDict>) -> PyResult<ProofConstants> {
    let get = |k: &str| -> PyResult<f64> { c.get_item(k)?.ok_or_else(|| PyTypeError::new_err(format!("constants: missing {k}")))?.extract() };
    let horizon: usize = c.get_item("n")?.ok_or_else(|| PyTypeError::new_err("constants: missing n"))?.extract()?;
    Ok(ProofConstants {
        rho: get("rho")?,
        b_l: get("b_L")?,
        b_a: get("b_A")?,
        b_b: get("b_B")?,
        c_f: get("c_f")?,
        c_b: get("c_B")?,
        b_ud: get("b_ud")?,
        b_w: get("b_w")?,
        b_v: get("b_v")?,
        b_x0: get("b_x0")?,
        horizon,
    })
}

/// h1, h2, b1, the smallest and the best alpha, and the bounds (13)-(20) at `alpha`
/// (None: the best alpha). `constants` is a dict with rho, b_L, b_A, b_B, c_f, c_B,
/// b_ud, b_w, b_v, b_x0 and n.
#[pyfunction]
#[pyo3(signature = (constants, alpha=None))]
fn theory_bounds<'py>(py: Python<'py>, constants: &Bound<'py, PyDict>, alpha: Option<f64>) -> PyResult<Bound<'py, PyDict>> {
    let c = proof_constants_from(constants)?;
    core(py, c.validate())?;
    let out = PyDict::new(py);
    out.set_item("h1", c.h1())?;
    out.set_item("h2", c.h2())?;
    out.set_item("b1", c.b1())?;
    out.set_item("alpha_floor", c.alpha_floor())?;
    out.set_item("alpha_min", c.smallest_alpha())?;
    out.set_item("alpha_best", c.best_alpha())?;
    let alpha = alpha.or(c.best_alpha());
    if let Some(alpha) = alpha {
        let b = core(py, c.bounds(alpha))?;
        out.set_item("alpha", b.alpha)?;
        out.set_item("s", b.s)?;
        out.set_item("rho_hat", b.rho_hat)?;
        out.set_item("eps", b.eps)?;
        out.set_item("bound_du_alpha", b.du_alpha)?;
        out.set_item("bound_dx_alpha", b.dx_alpha)?;
        out.set_item("bound_dy_alpha", b.dy_alpha)?;
        out.set_item("bound_du_sup", b.du_sup)?;
        out.set_item("bound_dx_sup", b.dx_sup)?;
        out.set_item("bound_dy_sup", b.dy_sup)?;
    }
    Ok(out)
}

/// The errors per trial and the rest point's (max residual, worst step), if used.
type PredictedTransient<'py> = (Bound<'py, PyArrayDyn<f64>>, Option<(f64, usize)>);

/// The predicted learning transient of law (3) (relative degree d): (max_k |e_j(k)| for
/// j = 0..trials-1, and when it was linearised along law (3)'s rest point rather than the
/// first trial from x0 with inputs (n, r), that point's (max residual, worst step)).
#[pyfunction]
fn predicted_transient<'py>(
    plant: &PyPlant,
    x0: PyReadonlyArrayDyn<'_, f64>,
    inputs: PyReadonlyArrayDyn<'_, f64>,
    reference: PyReadonlyArrayDyn<'py, f64>,
    learning_gain: PyReadonlyArrayDyn<'_, f64>,
    relative_degree: usize,
    trials: usize,
) -> PyResult<PredictedTransient<'py>> {
    let py = reference.py();
    let gain = gain(&learning_gain)?;
    let (x0, u, reference) = (to_vec(&x0), to_vec(&inputs), to_vec(&reference));
    let res = py.detach(|| ilc_core::LiftedSystem::predicted_transient(&*plant.plant, &x0, &u, &reference, &gain, relative_degree, trials));
    let (errors, rest) = plant.checked(py, res)?;
    let j = errors.len();
    Ok((array(py, errors, &[j])?, rest.map(|r| (r.max_residual, r.worst_step))))
}

/// The lifted analysis of law (3) along (states (n+1, p), inputs (n, r)); with
/// `initial_error` (n, r), also ||M^j du_0|| for j = 0..=max_power.
#[pyfunction]
#[pyo3(signature = (plant, states, inputs, learning_gain, max_power, iterations, seed=0, initial_error=None))]
#[allow(clippy::too_many_arguments)]
fn lifted_analysis<'py>(
    py: Python<'py>,
    plant: &PyPlant,
    states: PyReadonlyArrayDyn<'_, f64>,
    inputs: PyReadonlyArrayDyn<'_, f64>,
    learning_gain: PyReadonlyArrayDyn<'_, f64>,
    max_power: usize,
    iterations: usize,
    seed: u64,
    initial_error: Option<PyReadonlyArrayDyn<'_, f64>>,
) -> PyResult<Bound<'py, PyDict>> {
    let gain = gain(&learning_gain)?;
    let (x, u) = (to_vec(&states), to_vec(&inputs));
    let du0 = initial_error.as_ref().map(to_vec);
    let res = py.detach(|| -> Result<_, IlcError> {
        let sys = ilc_core::LiftedSystem::new(&*plant.plant, &x, &u, &gain)?;
        let report = sys.analyze(max_power, iterations, seed)?;
        let predicted = du0.map(|v| sys.input_error_norms(&v, max_power)).transpose()?;
        Ok((report, predicted))
    });
    let (report, predicted) = plant.checked(py, res)?;
    let out = PyDict::new(py);
    out.set_item("sigma_max", report.sigma_max)?;
    out.set_item("spectral_radius", report.spectral_radius)?;
    let j = report.power_norms.len();
    out.set_item("power_norms", array(py, report.power_norms, &[j])?)?;
    out.set_item("peak_norm", report.peak_norm)?;
    out.set_item("peak_power", report.peak_power)?;
    out.set_item("refined_powers", report.refined_powers)?;
    if let Some(p) = predicted {
        let j = p.len();
        out.set_item("predicted_input_error", array(py, p, &[j])?)?;
    }
    Ok(out)
}

/// Products with the lifted P, P^T and M = I - L P (for checks against a dense matrix):
/// `which` is "P", "PT", "M" or "MT"; v is time-major.
#[pyfunction]
fn lifted_apply<'py>(
    py: Python<'py>,
    plant: &PyPlant,
    states: PyReadonlyArrayDyn<'_, f64>,
    inputs: PyReadonlyArrayDyn<'_, f64>,
    learning_gain: PyReadonlyArrayDyn<'_, f64>,
    which: &str,
    v: PyReadonlyArrayDyn<'_, f64>,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let gain = gain(&learning_gain)?;
    let sys = plant.checked(py, ilc_core::LiftedSystem::new(&*plant.plant, &to_vec(&states), &to_vec(&inputs), &gain))?;
    let (_, r, m) = plant.dims();
    let n = sys.dim() / r;
    let v = to_vec(&v);
    let (in_len, out_len) = match which {
        "P" => (n * r, n * m),
        "PT" => (n * m, n * r),
        "M" | "MT" => (n * r, n * r),
        _ => return Err(PyTypeError::new_err(format!("which: expected P, PT, M or MT, got {which:?}"))),
    };
    if v.len() != in_len {
        return Err(to_py_err(py, IlcError::DimensionMismatch { what: "v", expected: format!("{in_len} values"), got: format!("{}", v.len()) }));
    }
    let mut out = vec![0.0; out_len];
    let mut scratch = vec![0.0; n * m];
    match which {
        "P" => sys.apply_p(&v, &mut out),
        "PT" => sys.apply_pt(&v, &mut out),
        "M" => sys.apply_m(&v, &mut out, &mut scratch),
        _ => sys.apply_mt(&v, &mut out, &mut scratch),
    }
    array(py, out, &[out_len])
}

/// L(k) = gamma (A(k+1) B(x(k), k))^+ along states (n+1, p): returns (n, r, m).
#[pyfunction]
fn inverse_gain<'py>(
    py: Python<'py>,
    plant: &PyPlant,
    states: PyReadonlyArrayDyn<'_, f64>,
    horizon: usize,
    gamma: f64,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let (_, r, m) = plant.dims();
    let g = plant.checked(py, ilc_core::inverse_gain(&*plant.plant, &to_vec(&states), horizon, gamma))?;
    let mut flat = Vec::with_capacity(horizon * r * m);
    for k in 0..horizon {
        let l = g.at(k);
        for i in 0..r {
            for j in 0..m {
                flat.push(l[(i, j)]);
            }
        }
    }
    array(py, flat, &[horizon, r, m])
}

/// What both batch entries take besides the plant, converted once: the law, B and the
/// first realization's number, y_d, x_d(0), u_0, T, whether per-realization metrics are
/// kept, and the disturbance (bounds, seed, first trial). `ilc.BatchRun` builds one per
/// run.
#[pyclass(frozen, module = "ilc._core", name = "BatchSpec")]
struct PyBatchSpec {
    setup: BatchSetup,
    options: BatchOptions,
}

#[pymethods]
impl PyBatchSpec {
    #[new]
    #[pyo3(signature = (law, realizations, first_realization, reference, x0, u0, trials, per_realization, b_w, b_v, b_x0, seed, first_trial=0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        law: &PyLaw,
        realizations: usize,
        first_realization: u64,
        reference: PyReadonlyArrayDyn<'_, f64>,
        x0: PyReadonlyArrayDyn<'_, f64>,
        u0: PyReadonlyArrayDyn<'_, f64>,
        trials: usize,
        per_realization: bool,
        b_w: f64,
        b_v: f64,
        b_x0: f64,
        seed: u64,
        first_trial: u64,
    ) -> Self {
        let setup = BatchSetup {
            realizations,
            first_realization,
            reference: to_vec(&reference),
            x0: to_vec(&x0),
            u0: to_vec(&u0),
            law: law.law.clone(),
            disturbance: Disturbance { first_trial, ..Disturbance::uniform(b_w, b_v, b_x0, seed) },
        };
        PyBatchSpec { setup, options: BatchOptions { trials, per_realization } }
    }
}

impl PyBatchSpec {
    /// n, the horizon, for a plant of m outputs.
    fn horizon(&self, m: usize) -> usize {
        (self.setup.reference.len() / m.max(1)).saturating_sub(1)
    }
}

/// B realizations of `spec` in parallel. Returns a dict: batch_max_abs_error (T, m),
/// max_abs_error (B, T, m) or None, next_input (B, n, r), vectorized, saturated.
#[pyfunction]
fn learn_batch<'py>(py: Python<'py>, plants: Vec<PyRef<'py, PyPlant>>, spec: &PyBatchSpec) -> PyResult<Bound<'py, PyDict>> {
    if plants.is_empty() {
        return Err(to_py_err(py, IlcError::InvalidParameter { what: "plants", message: "at least one plant is needed".into() }));
    }
    let (_, r, m) = plants[0].dims();
    let natives: Vec<&NativePlant> = plants.iter().map(|p| p.batch_plant(py, "plants")).collect::<PyResult<_>>()?;
    let (setup, options, n) = (&spec.setup, &spec.options, spec.horizon(m));
    let res = match interruptible(py, work_estimate(&plants[0], setup.realizations, options.trials, n), |cancel| {
        on_own_pool(|| ilc_core::learn_batch(&natives, setup, options, cancel)).and_then(|r| r)
    })? {
        Outcome::Done(result) => core(py, result)?,
        // A batch completes its trials for all realizations at the end only.
        Outcome::Signalled(signal, _) => return Err(signal),
    };
    batch_dict(py, res, (setup.realizations, options.trials, n, r, m))
}

/// The process that started rayon's global pool (0: none yet). A process forked from it
/// (multiprocessing's "fork" start method, say a ProcessPoolExecutor's worker) inherits
/// the pool without its threads, and work sent there would wait for ever: such a process
/// runs batches on a pool of its own, [`FORKED_POOL`].
static POOL_OWNER: AtomicU32 = AtomicU32::new(0);
static FORKED_POOL: Mutex<Option<(u32, Arc<rayon::ThreadPool>)>> = Mutex::new(None);

/// `work` on a rayon pool whose threads run in this process.
fn on_own_pool<T: Send>(work: impl FnOnce() -> T + Send) -> Result<T, IlcError> {
    let pid = std::process::id();
    match POOL_OWNER.compare_exchange(0, pid, Ordering::SeqCst, Ordering::SeqCst) {
        Ok(_) => return Ok(work()),
        Err(owner) if owner == pid => return Ok(work()),
        Err(_) => {}
    }
    let unavailable = |message: String| IlcError::InvalidParameter { what: "threads", message };
    let pool = {
        let mut slot = FORKED_POOL.lock().map_err(|_| unavailable("the thread pool of this forked process panicked before (a bug in ilc)".into()))?;
        match slot.as_ref() {
            Some((owner, pool)) if *owner == pid => pool.clone(),
            _ => {
                let pool = rayon::ThreadPoolBuilder::new()
                    .build()
                    .map_err(|e| unavailable(format!("cannot start a thread pool in this forked process: {e}")))?;
                let pool = Arc::new(pool);
                // A pool inherited from a forked parent has no threads here: not dropped
                // (that would signal them), only forgotten.
                if let Some(stale) = slot.replace((pid, pool.clone())) {
                    std::mem::forget(stale);
                }
                pool
            }
        }
    };
    Ok(pool.install(work))
}

/// The batch of `learn_batch` with a plant of vectorised Python functions (see
/// vectorized.rs), on this thread with the GIL held; Ctrl-C stops it between steps.
#[pyfunction]
fn learn_batch_vectorized<'py>(
    py: Python<'py>,
    f: Bound<'py, PyAny>,
    b: Bound<'py, PyAny>,
    a: Bound<'py, PyAny>,
    dims: (usize, usize, usize),
    spec: &PyBatchSpec,
) -> PyResult<Bound<'py, PyDict>> {
    let (_, r, m) = dims;
    let (setup, options, n) = (&spec.setup, &spec.options, spec.horizon(m));
    let realizations = setup.realizations;
    let mut plant = vectorized::VectorizedCallback { py, f, b, a, dims, realizations, error: None };
    let result = ilc_core::learn_batch_stepwise(&mut plant, setup, options, &AtomicBool::new(false));
    if let Some(err) = plant.error.take() {
        return Err(err);
    }
    batch_dict(py, core(py, result)?, (realizations, options.trials, n, r, m))
}

/// A batch's result as the dict `ilc.BatchRun` reads.
fn batch_dict<'py>(
    py: Python<'py>,
    res: BatchResult,
    (realizations, trials, n, r, m): (usize, usize, usize, usize, usize),
) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    out.set_item("batch_max_abs_error", array(py, res.batch_max_abs_error, &[trials, m])?)?;
    match res.max_abs_error {
        Some(per) => out.set_item("max_abs_error", array(py, per, &[realizations, trials, m])?)?,
        None => out.set_item("max_abs_error", py.None())?,
    }
    out.set_item("next_input", array(py, res.next_input, &[realizations, n, r])?)?;
    out.set_item("vectorized", res.vectorized)?;
    let saturated: Vec<i64> = res.saturated.iter().map(|&c| c as i64).collect();
    out.set_item("saturated", numpy::PyArray1::from_vec(py, saturated))?;
    Ok(out)
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<PyPlant>()?;
    m.add_class::<PyLaw>()?;
    m.add_class::<PyLawRun>()?;
    m.add_class::<PyRunSpec>()?;
    m.add_class::<PyBatchSpec>()?;
    m.add_function(wrap_pyfunction!(all_finite, m)?)?;
    m.add_function(wrap_pyfunction!(butterworth, m)?)?;
    m.add_function(wrap_pyfunction!(markov, m)?)?;
    m.add_function(wrap_pyfunction!(relative_degree, m)?)?;
    m.add_function(wrap_pyfunction!(rollout, m)?)?;
    m.add_function(wrap_pyfunction!(update, m)?)?;
    m.add_function(wrap_pyfunction!(learn, m)?)?;
    m.add_function(wrap_pyfunction!(alpha_norm, m)?)?;
    m.add_function(wrap_pyfunction!(condition_rho, m)?)?;
    m.add_function(wrap_pyfunction!(condition_rho_at_start, m)?)?;
    m.add_function(wrap_pyfunction!(single_link_reference, m)?)?;
    m.add_function(wrap_pyfunction!(plant_constants, m)?)?;
    m.add_function(wrap_pyfunction!(condition_over_region, m)?)?;
    m.add_function(wrap_pyfunction!(invert_reference, m)?)?;
    m.add_function(wrap_pyfunction!(theory_bounds, m)?)?;
    m.add_function(wrap_pyfunction!(lifted_analysis, m)?)?;
    m.add_function(wrap_pyfunction!(predicted_transient, m)?)?;
    m.add_function(wrap_pyfunction!(reachable_reference, m)?)?;
    m.add_function(wrap_pyfunction!(lifted_apply, m)?)?;
    m.add_function(wrap_pyfunction!(inverse_gain, m)?)?;
    m.add_function(wrap_pyfunction!(learn_batch, m)?)?;
    m.add_function(wrap_pyfunction!(learn_batch_vectorized, m)?)?;
    Ok(())
}
