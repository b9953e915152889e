//! The one schema of every configuration: the closed loop and each of its blocks.
//!
//! A configuration is a plain struct declared with [`config!`]: each field with its type, its
//! default, its unit, its check and its doc comment, in one place. The macro derives
//! `Default` and a [`Config::visit`] that hands every field to a [`Visitor`] together with its
//! [`Meta`]. Everything else is a visitor over that one declaration, so adding a field means
//! the struct, its doc and nothing else:
//!
//! - [`validate`]: every field against its check (finite, range, length) plus each struct's
//!   cross-field rule, with a typed [`ConfigError`] `{field, reason}`;
//! - [`schema`]: the flat list of fields (path, kind, unit, doc, default, check) that Python
//!   reads its defaults and documentation from;
//! - [`set_path`]: one field set by its dotted path (what a sweep varies);
//! - [`flat_rows`] and [`from_flat`]: a configuration as named scalars and back (the FMU
//!   variables and start values, the SSP parameter sets);
//! - in the binding, a visitor that reads a Python dict (types checked, not coerced, unknown
//!   keys refused) and one that writes it back.
//!
//! Angles are in radians and times in seconds throughout; nothing here knows Python or FMI.

#[macro_use]
mod macros;
mod check;
mod flat;
mod schema;
mod set;
mod validate;
mod visit;

#[cfg(test)]
mod tests;

pub use check::{show, Check, ConfigError};
pub use flat::{flat_len, flat_rows, from_flat, FlatRow, Scalar};
pub use schema::{schema, Entry, Kind, Value};
pub use set::set_path;
pub use validate::{validate, Valid};
pub use visit::{Choice, Config, Field, Meta, Path, Shape, Visitor};
