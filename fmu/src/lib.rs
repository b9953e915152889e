//! rotpen FMUs: the rotpen_core blocks as FMI 2.0 and FMI 3.0 units (Model Exchange and
//! Co-Simulation) from one source, in the style of the Modelica Reference FMUs: one generic
//! model interface ([`model::Model`] + [`model::UnitDef`]), thin FMI 2 and FMI 3 shells
//! ([`fmi2`], [`fmi3`]) and modelDescription.xml generated from the same tables ([`xml`]).
//!
//! One shared library exports every `fmi2*` and `fmi3*` function; the GUID /
//! instantiationToken passed to instantiate selects (and checks) the unit. The library is
//! copied into each `.fmu` as `binaries/<platform>/<modelIdentifier>.so`.
//!
//! Every instance owns its data, so any number of instances can run at once in any threads;
//! one instance refuses a second concurrent call (a per-instance try-lock) instead of racing.
//! The process-wide mutable data is the registry of live FMU states ([`component::states`])
//! and the counter that gives each instance its id (a state's owner), an atomic.

pub mod checks;
pub mod component;
pub mod fmi2;
pub mod fmi3;
pub mod instance;
pub mod model;
pub mod spec;
pub mod units;
pub mod xml;

pub use model::{
    Causality, Initial, Model, StepError, UnitDef, Values, Var, VarType, Variability,
    DEFAULT_EXPERIMENT,
};
pub use spec::{by_name, by_token, specs, Spec};
pub use xml::{model_description, FmiVersion};
