//! Physical parameters of the rotary pendulum: the one table every other layer
//! (Python API, FMU model descriptions, the parameter reference in docs/) is generated from.

use std::fmt;

/// What a parameter must satisfy besides being finite (derived from its [`Range`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Constraint {
    /// Strictly positive (masses, lengths, inertias, resistance, gear ratio, efficiencies).
    Positive,
    /// Zero or positive (damping, back-EMF and Coulomb friction, which 0 switches off).
    NonNegative,
}

/// The physical range of a parameter: `min <= v <= max`, or `min < v <= max` when
/// `min_open`. Wide enough for any bench-top or toy rig, narrow enough that every derived
/// constant of the model and every derivative at a valid state is finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    pub min: f64,
    pub max: f64,
    pub min_open: bool,
}

/// The smallest value an inclusive bound (FMI `min`) can declare for "greater than `min`": the
/// smallest positive normal number above 0 (a subnormal bound underflows in some XML readers'
/// `strtod`), else the next double above `min`.
pub fn smallest_above(min: f64) -> f64 {
    if min == 0.0 {
        f64::MIN_POSITIVE
    } else {
        min.next_up()
    }
}

impl Range {
    /// The smallest accepted value, as an inclusive bound: `min`, or for an open lower end
    /// [`smallest_above`] it.
    pub fn smallest_accepted(&self) -> f64 {
        if self.min_open {
            smallest_above(self.min)
        } else {
            self.min
        }
    }

    pub fn contains(&self, v: f64) -> bool {
        (if self.min_open {
            v > self.min
        } else {
            v >= self.min
        }) && v <= self.max
    }
}

impl fmt::Display for Range {
    /// Interval notation, e.g. `[1e-06, 1000]` or `(0, 1]`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let open = if self.min_open { '(' } else { '[' };
        write!(f, "{open}{:?}, {:?}]", self.min, self.max)
    }
}

/// One row of the parameter table.
#[derive(Debug, Clone, Copy)]
pub struct ParamInfo {
    pub name: &'static str,
    pub unit: &'static str,
    pub description: &'static str,
    /// Value of the `paper` preset (reproduces the printed matrices).
    pub paper: f64,
    /// Value of the `table1` preset (Table I exactly as printed).
    pub table1: f64,
    pub constraint: Constraint,
    pub range: Range,
}

/// A parameter that failed validation, named as in the table.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamError {
    pub name: String,
    pub value: f64,
    pub reason: String,
}

impl fmt::Display for ParamError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "parameter {} = {:?} is invalid: {}",
            self.name, self.value, self.reason
        )
    }
}

impl std::error::Error for ParamError {}

/// min <= v <= max.
const fn closed(min: f64, max: f64) -> Range {
    Range {
        min,
        max,
        min_open: false,
    }
}

/// min < v <= max.
const fn above(min: f64, max: f64) -> Range {
    Range {
        min,
        max,
        min_open: true,
    }
}

const fn constraint_of(r: Range) -> Constraint {
    if r.min > 0.0 || r.min_open {
        Constraint::Positive
    } else {
        Constraint::NonNegative
    }
}

macro_rules! param_table {
    ($( $field:ident : $unit:literal, $desc:literal, $paper:expr, $table1:expr,
        $kind:ident($min:expr, $max:expr); )*) => {
        /// Physical constants of the Quanser SRV02 rotary pendulum, SI units.
        #[allow(non_snake_case)]
        #[derive(Debug, Clone, Copy, PartialEq)]
        pub struct Params { $( #[doc = $desc] pub $field: f64, )* }

        /// The parameter table, in the order of [`Params::to_array`].
        pub const PARAM_TABLE: &[ParamInfo] = &[
            $( ParamInfo { name: stringify!($field), unit: $unit, description: $desc,
                           paper: $paper, table1: $table1,
                           constraint: constraint_of($kind($min, $max)),
                           range: $kind($min, $max) }, )*
        ];

        impl Params {
            /// Values in table order.
            pub fn to_array(&self) -> [f64; NUM_PARAMS] { [ $( self.$field, )* ] }

            /// Builds from values in table order, validating every entry.
            pub fn from_array(v: &[f64; NUM_PARAMS]) -> Result<Self, ParamError> {
                let p = Self::unvalidated(v);
                p.validate()?;
                Ok(p)
            }

            /// The values in table order as they are, for a caller that validates next
            /// (`Pendulum::new` does).
            pub(crate) fn unvalidated(v: &[f64; NUM_PARAMS]) -> Self {
                let mut it = v.iter().copied();
                // The macro expands one `next()` per field, in table order.
                Params { $( $field: it.next().unwrap_or(f64::NAN), )* }
            }

            fn preset(paper: bool) -> Self {
                Params { $( $field: if paper { $paper } else { $table1 }, )* }
            }
        }
    };
}

// name: unit, description, paper, table1, physical range (closed: [min, max]; above: (min, max]).
param_table! {
    m_r:   "kg",      "Mass of the rotary arm (Table I; the model takes the arm through J_r)", 0.257, 0.257, closed(1e-6, 1e3);
    m_p:   "kg",      "Mass of the pendulum",                            0.127,  0.127,  closed(1e-6, 1e3);
    L_r:   "m",       "Length of the rotary arm (pivot to pendulum axis)", 0.085, 0.085, closed(1e-4, 1e2);
    L_p:   "m",       "Length of the pendulum",                          0.129,  0.129,  closed(1e-4, 1e2);
    J_r:   "kg m^2",  "Moment of inertia of the arm about its pivot",     0.0020, 0.0020, closed(1e-12, 1e4);
    J_p:   "kg m^2",  "Moment of inertia of the pendulum about its centre of mass", 0.0012, 0.0012, closed(1e-12, 1e4);
    k_t:   "N m/A",   "Motor current-torque constant",                   7.68e-3, 0.042, closed(1e-6, 1e2);
    k_m:   "V s/rad", "Motor back-EMF constant (0 switches back-EMF off)", 7.68e-3, 0.042, closed(0.0, 1e2);
    K_g:   "1",       "Gearbox ratio",                                   70.0,   70.0,   closed(1e-3, 1e4);
    eta_m: "1",       "Motor efficiency",                                0.69,   0.69,   above(0.0, 1.0);
    eta_g: "1",       "Gearbox efficiency",                              0.90,   0.90,   above(0.0, 1.0);
    R_m:   "Ohm",     "Motor armature resistance",                       8.40,   8.40,   closed(1e-6, 1e6);
    B_r:   "N m s/rad", "Viscous damping of the arm",                    0.0015, 0.0015, closed(0.0, 1e3);
    B_p:   "N m s/rad", "Viscous damping of the pendulum",               0.0005, 0.0005, closed(0.0, 1e3);
    g:     "m/s^2",   "Gravitational acceleration",                      9.81,   9.81,   closed(1e-3, 1e3);
    V_max: "V",       "Motor input voltage limit",                       6.0,    6.0,    closed(1e-3, 1e4);
    Fc_r:  "N m",     "Coulomb friction of the arm: torque -Fc_r tanh(theta_dot / omega_s), omega_s = 0.01 rad/s (0 switches it off)", 0.0, 0.0, closed(0.0, 1e3);
    Fc_p:  "N m",     "Coulomb friction of the pendulum: torque -Fc_p tanh(alpha_dot / omega_s), omega_s = 0.01 rad/s (0 switches it off)", 0.0, 0.0, closed(0.0, 1e3);
}

/// Number of physical parameters.
pub const NUM_PARAMS: usize = 18;

/// The largest motor voltage limit the table allows (V_max's upper bound): a bound on any
/// voltage a configuration gives directly (an input pulse's amplitude).
pub const V_MAX_LIMIT: f64 = PARAM_TABLE[param_index("V_max")].range.max;

/// The row of parameter `name` in [`PARAM_TABLE`] (at compile time; a wrong name fails the
/// build).
const fn param_index(name: &str) -> usize {
    let want = name.as_bytes();
    let mut i = 0;
    'rows: while i < PARAM_TABLE.len() {
        let have = PARAM_TABLE[i].name.as_bytes();
        if have.len() == want.len() {
            let mut j = 0;
            while j < want.len() {
                if have[j] != want[j] {
                    i += 1;
                    continue 'rows;
                }
                j += 1;
            }
            return i;
        }
        i += 1;
    }
    panic!("no such parameter")
}
const _: () = assert!(PARAM_TABLE.len() == NUM_PARAMS);

impl Default for Params {
    fn default() -> Self {
        Self::paper()
    }
}

impl Params {
    /// The set that reproduces the paper's printed A and B (k_t = k_m = 7.68e-3).
    pub fn paper() -> Self {
        Self::preset(true)
    }

    /// Table I exactly as printed (k_t = k_m = 0.042); does not reproduce the printed matrices.
    pub fn table1() -> Self {
        Self::preset(false)
    }

    /// Checks every value against its table range; the error names the first bad field.
    /// (The constants derived from them are checked by [`crate::plant::model::ModelConstants::new`].)
    pub fn validate(&self) -> Result<(), ParamError> {
        for (info, value) in PARAM_TABLE.iter().zip(self.to_array()) {
            let reason = if !value.is_finite() {
                "must be finite".to_string()
            } else if !info.range.contains(value) {
                match info.unit {
                    "1" => format!("must be in {}", info.range),
                    unit => format!("must be in {} {unit}", info.range),
                }
            } else {
                continue;
            };
            return Err(ParamError {
                name: info.name.to_string(),
                value,
                reason,
            });
        }
        Ok(())
    }

    /// Index of a parameter in table order, by its paper name.
    pub fn index_of(name: &str) -> Option<usize> {
        PARAM_TABLE.iter().position(|p| p.name == name)
    }

    /// Value by paper name.
    pub fn get(&self, name: &str) -> Option<f64> {
        Self::index_of(name).map(|i| self.to_array()[i])
    }

    /// Returns a validated copy with one value changed.
    pub fn with(&self, name: &str, value: f64) -> Result<Self, ParamError> {
        let i = Self::index_of(name).ok_or_else(|| ParamError {
            name: name.to_string(),
            value,
            reason: "unknown parameter".to_string(),
        })?;
        let mut v = self.to_array();
        v[i] = value;
        Self::from_array(&v)
    }

    /// Combined motor and gearbox efficiency eta = eta_m * eta_g.
    pub fn eta(&self) -> f64 {
        self.eta_m * self.eta_g
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_differ_only_in_motor_constants() {
        let (p, t) = (Params::paper(), Params::table1());
        p.validate().unwrap();
        t.validate().unwrap();
        for (i, info) in PARAM_TABLE.iter().enumerate() {
            let differ = p.to_array()[i] != t.to_array()[i];
            assert_eq!(
                differ,
                info.name == "k_t" || info.name == "k_m",
                "{}",
                info.name
            );
        }
        assert_eq!(t.k_t, 0.042);
        assert!((p.eta() - 0.621).abs() < 1e-12);
    }

    #[test]
    fn validation_names_the_field() {
        let e = Params::paper().with("m_p", -0.1).unwrap_err();
        assert_eq!(e.name, "m_p");
        let e = Params::paper().with("B_r", f64::NAN).unwrap_err();
        assert_eq!(e.name, "B_r");
        assert!(Params::paper().with("B_p", 0.0).is_ok());
        assert!(Params::paper().with("K_g", 0.0).is_err());
        assert_eq!(
            Params::paper().with("nope", 1.0).unwrap_err().reason,
            "unknown parameter"
        );
    }

    #[test]
    fn ranges_hold_the_presets_and_refuse_what_breaks_the_model() {
        for info in PARAM_TABLE {
            assert!(info.range.contains(info.paper) && info.range.contains(info.table1));
            assert!(info.range.contains(info.range.max));
            assert_eq!(info.range.contains(info.range.min), !info.range.min_open);
            assert_eq!(
                info.constraint == Constraint::Positive,
                info.range.min > 0.0 || info.range.min_open,
                "{}",
                info.name
            );
        }
        for (name, v) in [
            ("m_p", 1e300),
            ("L_p", 1e200),
            ("K_g", 1e300),
            ("R_m", 1e-320),
            ("eta_m", 5.0),
            ("eta_g", 0.0),
        ] {
            let e = Params::paper().with(name, v).unwrap_err();
            assert_eq!(e.name, name);
            assert!(e.reason.starts_with("must be in"), "{e}");
        }
        assert!(Params::paper().with("eta_m", 1.0).is_ok());
        let e = Params::paper().with("R_m", 1e-320).unwrap_err();
        assert_eq!(
            e.to_string(),
            "parameter R_m = 1e-320 is invalid: must be in [1e-6, 1000000.0] Ohm"
        );
    }

    #[test]
    fn array_round_trip() {
        let p = Params::paper();
        assert_eq!(Params::from_array(&p.to_array()).unwrap(), p);
        assert_eq!(p.get("L_p"), Some(0.129));
    }
}
