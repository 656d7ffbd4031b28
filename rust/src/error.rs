//! The one error type of the core. Every check on user data returns one of these;
//! nothing a caller passes can make the core panic.

/// Errors of the core. Variants carry what the check was about, so the binding layer
/// can turn them into messages that name the argument.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum IlcError {
    /// An argument has the wrong length or shape.
    #[error("{what}: expected {expected}, got {got}")]
    DimensionMismatch { what: &'static str, expected: String, got: String },
    /// An argument is outside its allowed range, or not finite.
    #[error("{what}: {message}")]
    InvalidParameter { what: &'static str, message: String },
    /// A trial produced a non-finite state or output.
    #[error("trial {trial} diverged at step k = {step}: {what} is not finite ({completed} trials completed)")]
    Divergence { trial: usize, step: usize, what: &'static str, completed: usize },
    /// A trial of one realization of a batch produced a non-finite state, output or
    /// input.
    #[error("realization {realization}: trial {trial} diverged at step k = {step}: {what} is not finite ({completed} trials completed)")]
    RealizationDivergence { realization: u64, trial: usize, step: usize, what: &'static str, completed: usize },
    /// No input of the next trial meets the constrained law's constraints (with the
    /// model linearised along trial `trial`): `constraint` at step `step` cannot be met
    /// together with the constraints before that step.
    #[error("trial {trial}: no next input meets the constraints: {constraint} cannot be met at k = {step} together with the constraints before it")]
    Infeasible { trial: usize, step: usize, constraint: String },
    /// The QP solver stopped without a solution (an iteration limit, a numerical
    /// failure) when the next input was computed from trial `trial`.
    #[error("trial {trial}: the QP solver stopped without a solution: {status}")]
    SolverFailure { trial: usize, status: String },
    /// The run was cancelled (Ctrl-C) before it finished.
    #[error("interrupted after {completed} completed trials")]
    Interrupted { completed: usize },
}

/// `Ok` when `what` has `expected` values, else [`IlcError::DimensionMismatch`].
pub fn check_len(what: &'static str, got: usize, expected: usize) -> Result<(), IlcError> {
    if got == expected {
        Ok(())
    } else {
        Err(IlcError::DimensionMismatch { what, expected: format!("length {expected}"), got: format!("length {got}") })
    }
}

/// `Ok` when every value is finite, else [`IlcError::InvalidParameter`] naming the first.
pub fn check_finite(what: &'static str, values: &[f64]) -> Result<(), IlcError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(IlcError::InvalidParameter { what, message: format!("must be finite, element {i} is {}", values[i]) }),
    }
}

/// As [`check_finite`], for values a plant gave at step k.
pub(crate) fn check_finite_at(what: &'static str, k: usize, values: &[f64]) -> Result<(), IlcError> {
    match values.iter().find(|v| !v.is_finite()) {
        None => Ok(()),
        Some(v) => Err(IlcError::InvalidParameter { what, message: format!("not finite at k = {k} (a value is {v})") }),
    }
}

/// `Ok` when `value` is finite and > 0, else [`IlcError::InvalidParameter`].
pub fn check_positive(what: &'static str, value: f64) -> Result<(), IlcError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(IlcError::InvalidParameter { what, message: format!("must be finite and > 0, got {value}") })
    }
}

pub(crate) fn check_nonnegative(what: &'static str, value: f64) -> Result<(), IlcError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(IlcError::InvalidParameter { what, message: format!("must be finite and >= 0, got {value}") })
    }
}

/// Refuses work whose buffers would hold `values` f64 (`None`: more than a `usize`)
/// before anything is allocated: an allocation that fails aborts the process, so the
/// memory is asked for (and given back untouched) first. The message gives the size in
/// numbers and bytes.
pub fn check_memory(what: &'static str, values: Option<usize>) -> Result<(), IlcError> {
    let refuse = |needed: String| IlcError::InvalidParameter {
        what,
        message: format!("too large: the run would need {needed} of memory, more than can be allocated"),
    };
    let values = values.ok_or_else(|| refuse("more than 2^64 numbers".into()))?;
    if values <= SMALL {
        return Ok(()); // not worth a probe (and a hot path need not allocate)
    }
    let mut probe: Vec<f64> = Vec::new();
    probe.try_reserve_exact(values).map_err(|_| refuse(format!("{values} numbers ({})", bytes_text(values as f64 * 8.0))))
}

/// Sizes (in f64) that [`check_memory`] does not probe: 512 kB.
const SMALL: usize = 1 << 16;

/// A size in bytes for messages: "160 GB".
fn bytes_text(bytes: f64) -> String {
    for (unit, scale) in [("EB", 1e18), ("PB", 1e15), ("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)] {
        if bytes >= scale {
            let v = bytes / scale;
            let digits = if v >= 100.0 {
                0
            } else if v >= 10.0 {
                1
            } else {
                2
            };
            return format!("{v:.digits$} {unit}");
        }
    }
    format!("{bytes} bytes")
}

/// `a * b * ...`, or `None` when it overflows.
pub fn product(factors: &[usize]) -> Option<usize> {
    factors.iter().try_fold(1usize, |acc, &f| acc.checked_mul(f))
}
