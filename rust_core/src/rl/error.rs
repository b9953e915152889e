//! Why a vector environment refused a call or failed ([`EnvError`]).

use crate::config::ConfigError;
use crate::plant::batch::BatchError;
use crate::plant::model::{ANGLE_MAX, RATE_MAX};
use std::fmt;

/// Why a call was refused (nothing changed) or failed.
#[derive(Debug, Clone, PartialEq)]
pub enum EnvError {
    Config(ConfigError),
    /// An action is not finite.
    BadAction {
        index: usize,
        value: f64,
    },
    /// A buffer or argument does not have the size the call needs.
    BadLength {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// An env index out of range.
    BadIndex {
        what: &'static str,
        index: usize,
    },
    /// A reset state outside the model's valid range (NaN included).
    BadState {
        index: usize,
        value: f64,
    },
    /// Pending parameters need a vector built with one model per env.
    SharedModel,
    /// An env's state left the model's valid range: the vector is left part-stepped and
    /// must be reset.
    Diverged {
        env: usize,
    },
    /// A step after a divergence, before a full reset.
    NeedsReset,
    /// The batch refused (the arguments and every model's RK4 step are checked before, so
    /// only a state or an allocation can end here), or the worker threads could not be
    /// started.
    Batch(BatchError),
    /// dt / substeps is beyond an env model's RK4 stability limit (`Pendulum::h_max`).
    TooLong {
        env: usize,
        h: f64,
        h_max: f64,
    },
}

impl fmt::Display for EnvError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Config(e) => write!(f, "{e}"),
            Self::BadAction { index, value } => {
                write!(f, "actions[{index}] = {value} is not finite")
            }
            Self::BadLength {
                what,
                expected,
                got,
            } => write!(f, "{what} must have {expected} values, got {got}"),
            Self::BadIndex { what, index } => write!(f, "{what}: env index {index} out of range"),
            Self::BadState { index, value } => write!(
                f,
                "state[{}, {}] = {value:?} is not finite or outside the model's valid range \
                 (|angles| <= {ANGLE_MAX:e} rad, |rates| <= {RATE_MAX:e} rad/s)",
                index / 4,
                index % 4
            ),
            Self::SharedModel => write!(
                f,
                "this vector shares one model across its envs; build it with one model per env \
                 to give envs their own parameters"
            ),
            Self::Diverged { env } => write!(
                f,
                "env {env}: the state became non-finite or left the model's valid range (use \
                 more substeps or a smaller dt); reset the environment"
            ),
            Self::TooLong { env, h, h_max } => write!(
                f,
                "env {env}: dt / substeps = {h:?} s is beyond RK4's stability limit for its \
                 parameters ({h_max:.3e} s): use at least {} substeps",
                (h / h_max).ceil()
            ),
            Self::NeedsReset => write!(f, "an earlier step diverged: reset every env first"),
            Self::Batch(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for EnvError {}

impl From<ConfigError> for EnvError {
    fn from(e: ConfigError) -> Self {
        Self::Config(e)
    }
}
