//! The registry of units. Adding a unit: write `units/<name>.rs` with a `pub static DEF:
//! UnitDef` (its variable table built with `common::Table`, parameter rows generated from a
//! core configuration, a constructor and a `Model` impl) and list it here. Its value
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

#[cfg(test)]
mod tests {
    #[test]
    fn every_unit_steps_at_the_cores_default_period() {
        let dt = rotpen_core::LoopConfig::default().dt;
        for u in super::UNITS {
            assert_eq!(u.default_experiment.2, dt, "{}", u.name);
        }
    }
}
