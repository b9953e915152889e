//! rotpen core: the rotary (Furuta) pendulum of "Control methods for Inverted Rotary
//! Pendulum" as a nonlinear plant, its Jacobians, integrators, pole placement and the
//! control blocks of the paper's diagrams. Pure Rust: no Python, no FFI.
//!
//! - [`config`]: the one schema of every configuration (fields, defaults, checks);
//! - [`plant`]: parameters, model, integrators, one plant and a batch of plants;
//! - [`control`]: the blocks (sensor, estimators, feedback, reference, swing-up) and the
//!   gain design;
//! - [`sim`]: the closed loop, its metrics and sweeps;
//! - [`rl`]: the vector environments;
//! - [`simd`]: the SIMD lane types and sin/cos on lanes;
//! - [`parallel`]: the one thread pool, and how work is shared over it;
//! - [`linalg`], [`rng`]: small numerical helpers.

// `!(x > 0.0)` is how validation rejects NaN along with the out-of-range values.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

#[macro_use]
pub mod config;
pub mod control;
pub mod linalg;
pub mod parallel;
pub mod plant;
pub mod rl;
pub mod rng;
pub mod sim;
pub mod simd;

pub use config::{Config, ConfigError};
pub use plant::{
    wrap_angle, Constraint, Mat4, ParamError, ParamInfo, Params, Pendulum, Plant, State, StepError,
    NUM_PARAMS, PARAM_TABLE, STATE_NAMES,
};
pub use sim::{ClosedLoop, LoopConfig, LoopResult};
