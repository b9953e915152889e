//! The registry of units. Adding a unit: write `units/<name>.rs` with a `pub static DEF:
//! UnitDef` (variable table, constructor, `Model` impl) and list it here. Its value
//! references, XML, instantiation token and both FMI shells follow automatically.

use crate::model::UnitDef;

pub mod closed_loop;
mod common;
pub mod observer;
pub mod plant;
pub mod reference;
pub mod state_feedback;
pub mod swing_up;

/// Every unit the shared library can instantiate (selected by instantiation token / GUID).
pub static UNITS: &[&UnitDef] = &[
    &plant::DEF,
    &reference::DEF,
    &state_feedback::DEF,
    &observer::DEF,
    &swing_up::DEF,
    &closed_loop::DEF,
];
