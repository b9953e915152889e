//! What the units share: a table builder that names every row's value reference as it is
//! added, parameter rows generated from the core's configuration schema (so a unit's
//! parameters, names, units, ranges and start values are the core's, never a copy), and the
//! readers back from the values.

use crate::model::{Values, Var, Variability};
use rotpen_core::config::{flat_rows, from_flat, Config, FlatRow, Scalar};
use rotpen_core::{Params, Pendulum, State, NUM_PARAMS, PARAM_TABLE};

/// (name, unit, description) of the four state components.
pub const STATE_ROWS: [(&str, &str, &str); 4] = [
    ("theta", "rad", "arm angle"),
    ("alpha", "rad", "pendulum angle, 0 upright"),
    ("theta_dot", "rad/s", "arm angular velocity"),
    ("alpha_dot", "rad/s", "pendulum angular velocity"),
];

/// A unit's variable table as it is built: every `push` returns the row's value reference
/// (row 0 is `time`, added by the generic layer), so no unit counts rows by hand.
#[derive(Default)]
pub struct Table {
    pub vars: Vec<Var>,
}

/// Where a configuration's rows are: the value reference of the first, and how many.
#[derive(Debug, Clone, Copy)]
pub struct Block {
    pub at: usize,
    pub len: usize,
}

impl Table {
    /// Appends a row; its value reference.
    pub fn push(&mut self, v: Var) -> usize {
        self.vars.push(v);
        self.vars.len()
    }

    /// The value reference the next row will have.
    pub fn next(&self) -> usize {
        self.vars.len() + 1
    }

    /// Four inputs `{prefix}.theta` ... `{prefix}.alpha_dot`; the first's value reference.
    pub fn state_inputs(&mut self, prefix: &str, what: &str) -> usize {
        let at = self.next();
        for (name, unit, desc) in STATE_ROWS {
            self.push(
                Var::input(&format!("{prefix}.{name}"), &format!("{what}: {desc}"), 0.0).unit(unit),
            );
        }
        at
    }

    /// One parameter row per scalar of `value`'s configuration (names prefixed), start values
    /// from `value`; rows whose name is in `skip` are left out (the unit has no use for them).
    pub fn config<T: Config>(&mut self, prefix: &str, value: &T, skip: &[&str]) -> Block {
        let at = self.next();
        let rows: Vec<FlatRow> = flat_rows(value, prefix)
            .into_iter()
            .filter(|r| !skip.iter().any(|s| r.name == *s))
            .collect();
        let len = rows.len();
        for r in rows {
            self.push(parameter(r));
        }
        Block { at, len }
    }

    /// Makes the parameter rows of `block` tunable (settable between steps; the unit rebuilds
    /// its cache from them and uses them from the next step on), except those `fixed` names
    /// and a list's length (`.n`: it sizes the unit's state).
    pub fn tunable(&mut self, block: Block, fixed: impl Fn(&str) -> bool) {
        for v in &mut self.vars[block.at - 1..block.at - 1 + block.len] {
            if !fixed(&v.name) && !v.name.ends_with(".n") {
                v.variability = Variability::Tunable;
            }
        }
    }

    /// The physical parameters in `PARAM_TABLE` order, start = the `paper` preset, min and max
    /// the table's physical range (FMI has no exclusive bounds: an open lower end declares the
    /// smallest value accepted, e.g. `eta_m` > 0 as 2.2e-308).
    pub fn physical_parameters(&mut self) -> usize {
        let at = self.next();
        for (info, start) in PARAM_TABLE.iter().zip(Params::paper().to_array()) {
            self.push(
                Var::parameter(info.name, info.description, start)
                    .unit(info.unit)
                    .min(info.range.smallest_accepted())
                    .max(info.range.max),
            );
        }
        at
    }
}

fn parameter(r: FlatRow) -> Var {
    let mut v = Var::parameter(&r.name, &r.doc, r.value);
    if !r.unit.is_empty() && r.unit != "1" {
        v = v.unit(r.unit);
    }
    v = match r.scalar {
        Scalar::Real => v,
        Scalar::Integer => v.integer(),
        Scalar::Boolean => v.boolean(),
    };
    if let Some(lo) = r.min {
        v = v.min(lo);
    }
    if let Some(hi) = r.max {
        v = v.max(hi);
    }
    v
}

/// A configuration from its rows (`skip`ped rows keep the type's default), validated; the
/// error names the FMU variable.
pub fn read<T: Config>(v: &Values, block: Block, prefix: &str, skip: &[&str]) -> Result<T, String> {
    let all = flat_rows(&T::default(), prefix);
    let mut given = v.var[block.at..block.at + block.len].iter();
    let mut vals = Vec::with_capacity(all.len());
    for r in &all {
        let skipped = skip.iter().any(|s| r.name == *s);
        vals.push(if skipped {
            r.value
        } else {
            given.next().copied().unwrap_or(f64::NAN)
        });
    }
    from_flat::<T>(&vals, prefix).map_err(|e| e.to_string())
}

/// The pendulum model from the `NUM_PARAMS` rows starting at `at`.
pub fn pendulum(v: &Values, at: usize) -> Result<Pendulum, String> {
    Pendulum::from_values(&v.var[at..at + NUM_PARAMS]).map_err(|e| e.to_string())
}

pub fn state(v: &Values, at: usize) -> State {
    State::from_fn(|i, _| v.var[at + i])
}

pub fn slots<const N: usize>(v: &Values, at: usize) -> [f64; N] {
    std::array::from_fn(|i| v.internal[at + i])
}

pub fn store(v: &mut Values, at: usize, s: &[f64]) {
    v.internal[at..at + s.len()].copy_from_slice(s);
}
