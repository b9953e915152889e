//! Reinforcement learning: N environments on the batch kernel, stepped in one call.

pub mod vec_env;
