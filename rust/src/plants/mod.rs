//! The built-in plants.

mod known_inputs;
mod linear;
mod saturated;
mod single_link;
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod single_link_avx2;
mod single_link_fused;
mod single_link_lanes;
mod two_link;

pub(crate) use single_link_fused::learn_single_link;
pub(crate) use single_link_lanes::{LaneTrial, LinkLanes};

pub use known_inputs::KnownInputs;
pub use linear::{LinearTimeVarying, MatrixSequence};
pub use saturated::{InputLimits, Saturated};
pub use single_link::{SingleLink, SingleLinkParams};
pub use two_link::{TwoLinkArm, TwoLinkArmParams};

use nalgebra::DMatrix;

use crate::plant::{Builtin, Plant};

/// Any of the built-in plants, dispatched by `match` (no virtual call per step).
#[derive(Debug, Clone, PartialEq)]
pub enum BuiltinPlant {
    /// [`SingleLink`].
    SingleLink(SingleLink),
    /// [`LinearTimeVarying`].
    LinearTimeVarying(LinearTimeVarying),
    /// [`TwoLinkArm`].
    TwoLinkArm(TwoLinkArm),
}

macro_rules! dispatch {
    ($self:ident, $p:ident => $e:expr) => {
        match $self {
            BuiltinPlant::SingleLink($p) => $e,
            BuiltinPlant::LinearTimeVarying($p) => $e,
            BuiltinPlant::TwoLinkArm($p) => $e,
        }
    };
}

impl Plant for BuiltinPlant {
    fn state_dim(&self) -> usize {
        dispatch!(self, p => p.state_dim())
    }
    fn input_dim(&self) -> usize {
        dispatch!(self, p => p.input_dim())
    }
    fn output_dim(&self) -> usize {
        dispatch!(self, p => p.output_dim())
    }
    #[inline]
    fn step(&self, k: usize, x: &[f64], u: &[f64], x_next: &mut [f64]) {
        dispatch!(self, p => p.step(k, x, u, x_next))
    }
    #[inline]
    fn output(&self, k: usize, x: &[f64], y: &mut [f64]) {
        dispatch!(self, p => p.output(k, x, y))
    }
    fn input_matrix(&self, k: usize, x: &[f64], out: &mut DMatrix<f64>) {
        dispatch!(self, p => p.input_matrix(k, x, out))
    }
    fn output_matrix(&self, k: usize, out: &mut DMatrix<f64>) {
        dispatch!(self, p => p.output_matrix(k, out))
    }
    fn input_matrix_depends_on_state(&self) -> bool {
        dispatch!(self, p => p.input_matrix_depends_on_state())
    }
    fn matrices_time_invariant(&self) -> bool {
        dispatch!(self, p => p.matrices_time_invariant())
    }
    fn max_horizon(&self) -> Option<usize> {
        dispatch!(self, p => p.max_horizon())
    }
    fn state_jacobian(&self, k: usize, x: &[f64], u: &[f64], out: &mut DMatrix<f64>) {
        dispatch!(self, p => p.state_jacobian(k, x, u, out))
    }
    fn is_linear(&self) -> bool {
        dispatch!(self, p => p.is_linear())
    }
    fn builtin(&self) -> Option<Builtin<'_>> {
        dispatch!(self, p => p.builtin())
    }
}
