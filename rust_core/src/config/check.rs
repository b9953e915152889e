//! What a configured value must satisfy ([`Check`]), and the error that names a field that
//! does not ([`ConfigError`]).

use std::fmt;

/// What a number must satisfy besides being finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Check {
    /// Any finite value.
    Any,
    /// > 0.
    Positive,
    /// >= 0.
    NonNegative,
    /// lo <= x <= hi.
    Range(f64, f64),
    /// A state [theta, alpha, theta_dot, alpha_dot] within the model's valid range
    /// ([`crate::plant::model::STATE_BOUNDS`]: |angles| <= ANGLE_MAX, |rates| <= RATE_MAX), element
    /// by element: what the plant and every block accept.
    State,
}

/// A number as a message shows it: plainly, or in exponent form when plain would be long
/// (1e300 is not three hundred digits).
pub fn show(x: f64) -> String {
    if x == 0.0 || !x.is_finite() || (1e-4..1e16).contains(&x.abs()) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

impl Check {
    /// Why `x` fails this check, if it does.
    pub fn violation(self, x: f64) -> Option<String> {
        if !x.is_finite() {
            return Some(format!("must be finite, got {x}"));
        }
        match self {
            Check::Any | Check::State => None,
            Check::Positive if x <= 0.0 => Some(format!("must be > 0, got {}", show(x))),
            Check::NonNegative if x < 0.0 => Some(format!("must be >= 0, got {}", show(x))),
            Check::Range(lo, hi) if !(lo..=hi).contains(&x) => {
                Some(format!("must be in [{lo}, {hi}], got {}", show(x)))
            }
            _ => None,
        }
    }

    /// Why element `i` of a vector field, `x`, fails this check, if it does (a state's
    /// bound depends on the element: angle or rate).
    pub fn violation_at(self, i: usize, x: f64) -> Option<String> {
        match self {
            Check::State => {
                let bound = crate::plant::model::STATE_BOUNDS[i % 4];
                let what = if i % 4 < 2 { "an angle" } else { "a rate" };
                if !x.is_finite() {
                    Some(format!("must be finite, got {x}"))
                } else if x.abs() > bound {
                    Some(format!(
                        "= {x:e} is outside the model's valid state range: {what} must be \
                         within +-{bound:e}"
                    ))
                } else {
                    None
                }
            }
            c => c.violation(x),
        }
    }

    /// The smallest and largest allowed values (None: unbounded), e.g. for FMI min/max.
    pub fn bounds(self) -> (Option<f64>, Option<f64>) {
        match self {
            // Per element (see `violation_at`); the FMU variables keep their own checks.
            Check::Any | Check::State => (None, None),
            Check::Positive | Check::NonNegative => (Some(0.0), None),
            Check::Range(lo, hi) => (Some(lo), Some(hi)),
        }
    }

    /// [`bounds`](Self::bounds) as inclusive limits of the values accepted, for formats with no
    /// exclusive bounds (FMI min/max): `> 0` starts at the smallest positive normal number.
    pub fn inclusive_bounds(self) -> (Option<f64>, Option<f64>) {
        match self {
            Check::Positive => (Some(crate::plant::params::smallest_above(0.0)), None),
            c => c.bounds(),
        }
    }

    /// A short description for docs ("> 0", "in [1, 10000]").
    pub fn describe(self) -> String {
        match self {
            Check::Any => String::new(),
            Check::Positive => "> 0".into(),
            Check::NonNegative => ">= 0".into(),
            Check::Range(lo, hi) => format!("in [{lo}, {hi}]"),
            Check::State => format!(
                "angles within +-{:e} rad, rates within +-{:e} rad/s",
                crate::plant::model::ANGLE_MAX,
                crate::plant::model::RATE_MAX
            ),
        }
    }
}

/// A configuration field that failed its check, named by its dotted path.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError {
    pub field: String,
    pub reason: String,
}

impl ConfigError {
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// The same error for a field inside `parent`.
    pub fn within(self, parent: &str) -> Self {
        let field = match (parent.is_empty(), self.field.is_empty()) {
            (true, _) => self.field,
            (false, true) => parent.to_string(),
            (false, false) => format!("{parent}.{}", self.field),
        };
        Self { field, ..self }
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.field.is_empty() {
            f.write_str(&self.reason)
        } else {
            write!(f, "{}: {}", self.field, self.reason)
        }
    }
}

impl std::error::Error for ConfigError {}
