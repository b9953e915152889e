//! The closed-loop simulation: the paper's diagrams stepped in Rust, the one score of a run,
//! the loop of a pack of cases in SIMD lanes and their scores in lanes, and the sweeps of many
//! cases.

pub mod closed_loop;
pub mod lane_metrics;
pub mod lanes;
pub mod metrics;
pub mod sweep;

pub use closed_loop::{ClosedLoop, LoopConfig, LoopResult};
