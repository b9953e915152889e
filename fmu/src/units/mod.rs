//! The registry of units. Adding a unit: write `units/<name>.rs` with a `pub static DEF:
//! UnitDef` (variable table, constructor, `Model` impl) and list it here. Its value
//! references, XML, instantiation token and both FMI shells follow automatically.

use crate::model::UnitDef;

pub mod plant;

/// Every unit the shared library can instantiate (selected by instantiation token / GUID).
pub static UNITS: &[&UnitDef] = &[&plant::DEF];
