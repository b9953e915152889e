//! The plant: the parameter table, the nonlinear model with its Jacobians, the integrators,
//! one stateful plant, a batch of plants in SIMD lanes, and the parameter sensitivities.

pub mod batch;
pub mod integrate;
pub mod model;
pub mod params;
pub mod scalar;
pub mod sensitivity;

pub use integrate::MAX_SUBSTEPS;
pub use model::{wrap_angle, Mat4, Pendulum, State, STATE_NAMES};
pub use params::{Constraint, ParamError, ParamInfo, Params, NUM_PARAMS, PARAM_TABLE};
pub use scalar::{Plant, StepError, DEFAULT_SUBSTEPS};
