//! Reinforcement learning: N environments on the batch kernel, stepped in one call
//! ([`vec_env`]), their configuration ([`config`]) and errors ([`error`]).

pub mod config;
pub mod error;
pub mod vec_env;

pub use config::{ActionKind, Autoreset, EnvConfig, ObsKind, RewardConfig, MAX_DELAY};
pub use error::EnvError;
pub use vec_env::{EpisodeStats, StepOut, VecEnv, CHUNK};
