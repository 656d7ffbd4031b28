//! # ilc-core
//!
//! Iterative learning control of discrete-time nonlinear systems, after D. Wang,
//! "Convergence and robustness of discrete time nonlinear systems with iterative learning
//! control", Automatica 34(11), 1998. Equation numbers below are the paper's.
//!
//! * [`Plant`]: the plant (1)-(2), `x(k+1) = f(x, k) + B(x, k) u + w`, `y = A(k) x + v`.
//!   Built in: [`plants::SingleLink`] (the paper's experiment, eqs. 21-26),
//!   [`plants::LinearTimeVarying`] and [`plants::TwoLinkArm`].
//! * [`Law`]: a learning law ([`laws`]); [`PType`] is the paper's law (3), which
//!   [`update()`] applies once.
//! * [`rollout()`]: one trial. [`learn()`]: T trials of rollout and law in one call
//!   ([`learn_general`]: the general engine that every faster path equals).
//! * [`learn_batch()`]: many realizations of any plant on all cores;
//!   [`learn_batch_stepwise()`]: a batch whose plant ([`BatchPlant`]) is evaluated
//!   elsewhere, one call per step.
//! * [`condition_rho()`]: condition (4). [`alpha_norm()`]: the paper's alpha-norm.
//!
//! Sequences are flat, time-major slices (`s[k*d..(k+1)*d]` is time k).
//!
//! ```
//! use std::sync::Arc;
//! use ilc_core::{learn, plants::{SingleLink, SingleLinkParams}, single_link_reference,
//!                LearningGain, LearningSetup, PType, RunOptions, Disturbance, nalgebra::DMatrix};
//!
//! let plant = SingleLink::new(SingleLinkParams::REPRODUCTION)?;
//! let (reference, x0) = single_link_reference(&plant, 60, std::f64::consts::FRAC_PI_2)?;
//! let setup = LearningSetup {
//!     reference,
//!     x0: x0.to_vec(),
//!     u0: vec![0.0; 60],
//!     // law (3) with L = [l2, l1] = [2, 2], in the order of y = (angle, rate)
//!     law: Arc::new(PType::new(LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0])))),
//!     disturbance: Disturbance::default(),
//!     region: None,
//! };
//! let result = learn(&plant, &setup, &RunOptions { trials: 100, keep_history: false, alpha: 1.0 })?;
//! let last_angle_error = result.max_abs_error[2 * 99];
//! assert!(last_angle_error < 1e-10);
//! # Ok::<(), ilc_core::IlcError>(())
//! ```

// Range checks are written `!(x < limit)` on purpose, so that NaN fails them too.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// `unsafe` lives in two modules only (lanes: the call into AVX2-compiled lane code;
// plants::single_link_avx2: the single link's AVX2 lane kernel), each block with its
// invariant. (ilc-expr's exec module maps and calls generated code.)
#![deny(unsafe_code)]

pub use nalgebra;

mod batch;
mod condition;
mod constants;
mod engine;
mod error;
pub mod lane_group;
#[allow(unsafe_code)]
pub mod lanes;
pub mod laws;
mod lifted;
mod noise;
mod norms;
mod plant;
pub mod plants;
mod reachability;
mod reference;
mod rollout;
mod theory;
pub mod trig;

pub use batch::{learn_batch, learn_batch_stepwise, BatchOptions, BatchPlant, BatchResult, BatchSetup};
pub use condition::{condition_rho, condition_rho_at_start, relative_degree, ConditionReport};
pub use constants::{
    condition_over_region, estimate_constants, gain_bound, plant_constants, ExactConstants, PlantConstants, RegionCondition, StateBox,
};
pub use engine::{
    known_dim, learn, learn_cancellable, learn_general, learn_until_stopped, History, LearningResult, LearningSetup, Region, RegionExit, RunOptions,
    Stopped,
};
pub use error::{check_finite, check_len, check_memory, check_positive, product, IlcError};
pub use lane_group::LaneBatch;
pub use lanes::LANES;
pub use laws::{update, Law, LawState, LearningGain, PType};
pub use lifted::{LiftedReport, LiftedSystem, Linearization};
pub use noise::{Disturbance, Noise, Signal, SplitMix64};
pub use norms::{alpha_norm, euclidean, sup_norm};
pub use plant::{finite_difference_jacobian, Builtin, Plant};
pub use reachability::{inverse_gain, invert_reference, law_fixed_point, reachable_reference, Inversion, Reachable};
pub use reference::{link_angle_reference, single_link_reference};
pub use rollout::rollout;
pub use theory::{Bounds, ProofConstants};

/// The crate's readme (rust/README.md), so that `cargo test --doc` compiles and runs its
/// example.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
