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
//! - in the binding, a visitor that reads a Python dict (types checked, not coerced, unknown
//!   keys refused) and one that writes it back;
//! - in the FMU crate, a visitor that generates the variable rows and start values and one that
//!   reads a configuration back from them.
//!
//! Angles are in radians and times in seconds throughout; nothing here knows Python or FMI.

use nalgebra::Complex;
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

/// Everything the schema says about one field besides its type and default.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Meta {
    /// The field's name; empty for a table flattened into its parent.
    pub name: &'static str,
    /// SI unit; for a vector, one unit or one per element separated by `|`.
    pub unit: &'static str,
    pub doc: &'static str,
    pub check: Check,
    /// Allowed lengths of a list (min, max); (0, 0) for everything else.
    pub len: (usize, usize),
}

impl Meta {
    /// The unit of element `i` of a vector field.
    pub fn unit_of(&self, i: usize) -> &'static str {
        let parts: Vec<&'static str> = self.unit.split('|').collect();
        parts.get(i).or(parts.first()).copied().unwrap_or("").trim()
    }

    /// The doc comment without its leading space and line breaks.
    pub fn doc(&self) -> String {
        self.doc
            .split('\n')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// The layout of a fixed-size numeric field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    /// A vector, elements 0..n.
    Vector,
    /// A row-major matrix.
    Matrix(usize, usize),
    /// [theta, alpha, theta_dot, alpha_dot]: elements named after the state.
    State,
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

/// A struct declared with [`config!`].
pub trait Config: Clone + Default + PartialEq + fmt::Debug {
    /// Hands every field, in declaration order, to the visitor.
    fn visit<V: Visitor>(&mut self, v: &mut V);
    /// Rules between fields (each field's own check is in its [`Meta`]).
    fn cross_check(&self) -> Result<(), ConfigError> {
        Ok(())
    }
}

/// What a visitor does with each kind of field. Every traversal (validation, the schema
/// listing, Python dicts, FMU rows) is one implementation of this.
pub trait Visitor: Sized {
    fn real(&mut self, m: &Meta, x: &mut f64);
    fn integer(&mut self, m: &Meta, x: &mut u32);
    fn flag(&mut self, m: &Meta, x: &mut bool);
    /// An enumeration: `x` indexes `names` (one line of `docs` each).
    fn choice(
        &mut self,
        m: &Meta,
        x: &mut usize,
        names: &'static [&'static str],
        docs: &'static [&'static str],
    );
    fn reals(&mut self, m: &Meta, x: &mut [f64], shape: Shape);
    /// A list of numbers with its length in `m.len`.
    fn real_list(&mut self, m: &Meta, x: &mut Vec<f64>);
    fn complexes(&mut self, m: &Meta, x: &mut [Complex<f64>]);
    /// A field that may be absent (None has the meaning the doc gives).
    fn optional<T: Field + Default + Clone>(&mut self, m: &Meta, x: &mut Option<T>);
    /// A nested configuration (`m.name` empty: flattened into this level).
    fn table<T: Config>(&mut self, m: &Meta, x: &mut T);
    /// A list of nested configurations with its length in `m.len`.
    fn list<T: Config>(&mut self, m: &Meta, x: &mut Vec<T>);
}

/// A type a configuration field may have.
pub trait Field {
    fn accept<V: Visitor>(&mut self, v: &mut V, m: &Meta);
}

impl Field for f64 {
    fn accept<V: Visitor>(&mut self, v: &mut V, m: &Meta) {
        v.real(m, self)
    }
}

impl Field for u32 {
    fn accept<V: Visitor>(&mut self, v: &mut V, m: &Meta) {
        v.integer(m, self)
    }
}

impl Field for bool {
    fn accept<V: Visitor>(&mut self, v: &mut V, m: &Meta) {
        v.flag(m, self)
    }
}

impl<const N: usize> Field for [f64; N] {
    fn accept<V: Visitor>(&mut self, v: &mut V, m: &Meta) {
        v.reals(m, self, Shape::Vector)
    }
}

impl<const R: usize, const C: usize> Field for [[f64; C]; R] {
    fn accept<V: Visitor>(&mut self, v: &mut V, m: &Meta) {
        v.reals(m, self.as_flattened_mut(), Shape::Matrix(R, C))
    }
}

impl Field for crate::plant::model::State {
    fn accept<V: Visitor>(&mut self, v: &mut V, m: &Meta) {
        v.reals(m, self.as_mut_slice(), Shape::State)
    }
}

impl Field for Vec<f64> {
    fn accept<V: Visitor>(&mut self, v: &mut V, m: &Meta) {
        v.real_list(m, self)
    }
}

impl<const N: usize> Field for [Complex<f64>; N] {
    fn accept<V: Visitor>(&mut self, v: &mut V, m: &Meta) {
        v.complexes(m, self)
    }
}

impl<T: Field + Default + Clone> Field for Option<T> {
    fn accept<V: Visitor>(&mut self, v: &mut V, m: &Meta) {
        v.optional(m, self)
    }
}

impl<T: Config> Field for Vec<T> {
    fn accept<V: Visitor>(&mut self, v: &mut V, m: &Meta) {
        v.list(m, self)
    }
}

/// An enumeration stored as one of its names.
pub trait Choice: Copy + Sized + 'static {
    const NAMES: &'static [&'static str];
    /// One line per name, for docs.
    const DOCS: &'static [&'static str];
    fn index(self) -> usize;
    fn from_index(i: usize) -> Option<Self>;
    fn name(self) -> &'static str {
        Self::NAMES[self.index()]
    }
    fn from_name(s: &str) -> Option<Self> {
        Self::NAMES
            .iter()
            .position(|n| *n == s)
            .and_then(Self::from_index)
    }
}

/// Declares an enumeration that configurations store by name (the first variant is the
/// default): `choice! { /// doc \n pub enum Feedback { TrueState = "true": "doc", ... } }`.
#[macro_export]
macro_rules! choice {
    ($(#[$attr:meta])* pub enum $name:ident { $($variant:ident = $text:literal : $doc:literal),+ $(,)? }) => {
        $(#[$attr])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
        pub enum $name {
            #[default]
            $($variant),+
        }

        impl $crate::config::Choice for $name {
            const NAMES: &'static [&'static str] = &[$($text),+];
            const DOCS: &'static [&'static str] = &[$($doc),+];
            fn index(self) -> usize {
                [$(Self::$variant),+].iter().position(|v| *v == self).unwrap_or(0)
            }
            fn from_index(i: usize) -> Option<Self> {
                [$(Self::$variant),+].get(i).copied()
            }
        }

        impl $crate::config::Field for $name {
            fn accept<V: $crate::config::Visitor>(&mut self, v: &mut V, m: &$crate::config::Meta) {
                let mut i = $crate::config::Choice::index(*self);
                v.choice(
                    m,
                    &mut i,
                    <Self as $crate::config::Choice>::NAMES,
                    <Self as $crate::config::Choice>::DOCS,
                );
                if let Some(c) = <Self as $crate::config::Choice>::from_index(i) {
                    *self = c;
                }
            }
        }
    };
}

/// Declares a configuration struct: each field with its type, default, unit and check, and
/// its doc comment (the schema's description of it).
///
/// ```ignore
/// config! {
///     /// Measurement noise.
///     pub struct SensorConfig {
///         /// Standard deviation on [theta, alpha].
///         noise_std: [f64; 2] = [0.0; 2] => "rad", NonNegative;
///         /// Up to 8 waypoints.
///         waypoints: Vec<f64> = vec![0.5] => "rad", Any, len 1..=8;
///         /// Fields of another struct at this level.
///         law: SwingUpConfig = SwingUpConfig::default() => flatten;
///     }
/// }
/// ```
/// A struct may name a cross-field rule with `#[cross_check(path)]` before `pub struct`.
#[macro_export]
macro_rules! config {
    (
        $(#[doc = $sdoc:literal])*
        $(#[cross_check($checker:path)])?
        pub struct $name:ident {
            $(
                $(#[doc = $doc:literal])+
                $field:ident : $ty:ty = $default:expr => $($unit:literal, $check:ident $(($($arg:expr),*))?)? $(flatten)? $(, len $lo:literal ..= $hi:literal)?;
            )*
        }
    ) => {
        $(#[doc = $sdoc])*
        #[allow(non_snake_case)]
        #[derive(Debug, Clone, PartialEq)]
        pub struct $name {
            $( $(#[doc = $doc])+ pub $field: $ty, )*
        }

        impl Default for $name {
            fn default() -> Self {
                Self { $( $field: $default, )* }
            }
        }

        impl $crate::config::Config for $name {
            fn visit<V: $crate::config::Visitor>(&mut self, v: &mut V) {
                $(
                    {
                        const META: $crate::config::Meta = $crate::config!(@meta
                            $field, concat!($($doc, "\n"),+), [$($unit, $check $(($($arg),*))?)?], [$($lo, $hi)?]);
                        $crate::config::Field::accept(&mut self.$field, v, &META);
                    }
                )*
            }
            $(
                fn cross_check(&self) -> Result<(), $crate::config::ConfigError> {
                    $checker(self)
                }
            )?
        }

        impl $crate::config::Field for $name {
            fn accept<V: $crate::config::Visitor>(&mut self, v: &mut V, m: &$crate::config::Meta) {
                v.table(m, self)
            }
        }
    };
    // A flattened table: no name, no unit, no check.
    (@meta $field:ident, $doc:expr, [], []) => {
        $crate::config::Meta {
            name: "",
            unit: "",
            doc: $doc,
            check: $crate::config::Check::Any,
            len: (0, 0),
        }
    };
    (@meta $field:ident, $doc:expr, [$unit:literal, $check:ident $(($($arg:expr),*))?], [$($lo:literal, $hi:literal)?]) => {
        $crate::config::Meta {
            name: stringify!($field),
            unit: $unit,
            doc: $doc,
            check: $crate::config::Check::$check $(($($arg),*))?,
            len: $crate::config!(@len $($lo, $hi)?),
        }
    };
    (@len) => { (0, 0) };
    (@len $lo:literal, $hi:literal) => { ($lo, $hi) };
}

// ---------------------------------------------------------------------------------------------
// Traversals every user of the schema needs.
// ---------------------------------------------------------------------------------------------

/// Dotted paths while visiting nested tables.
#[derive(Debug, Default, Clone)]
pub struct Path {
    parts: Vec<String>,
}

impl Path {
    /// The path of field `name` at the current level (empty name: the level itself).
    pub fn of(&self, name: &str) -> String {
        let mut parts: Vec<&str> = self.parts.iter().map(String::as_str).collect();
        if !name.is_empty() {
            parts.push(name);
        }
        parts.join(".")
    }

    /// Enters `name` (no-op for a flattened table); pair with [`Path::pop`].
    pub fn push(&mut self, name: &str) -> bool {
        if name.is_empty() {
            return false;
        }
        self.parts.push(name.to_string());
        true
    }

    pub fn pop(&mut self, pushed: bool) {
        if pushed {
            self.parts.pop();
        }
    }
}

/// round(duration / dt), the control periods of a run or an episode, checked to be at least
/// one and at most `max` (`what` names them in the message, e.g. "ticks per run").
pub fn control_steps(duration: f64, dt: f64, max: f64, what: &str) -> Result<f64, ConfigError> {
    let steps = (duration / dt).round();
    if steps < 1.0 {
        return Err(ConfigError::new(
            "duration",
            format!("must be at least one control period dt = {dt}, got {duration}"),
        ));
    }
    if steps > max {
        return Err(ConfigError::new(
            "duration",
            format!(
                "duration / dt = {steps:e} exceeds the cap of {max} {what} ({:.0} s at dt = {dt})",
                max * dt
            ),
        ));
    }
    Ok(steps)
}

/// Checks every field and every cross-field rule; the first failure, named by its path.
pub fn validate<T: Config>(config: &T) -> Result<(), ConfigError> {
    let mut v = Validator {
        path: Path::default(),
        error: None,
    };
    let mut c = config.clone();
    c.visit(&mut v);
    if let Some(e) = v.error {
        return Err(e);
    }
    c.cross_check()
}

struct Validator {
    path: Path,
    error: Option<ConfigError>,
}

impl Validator {
    fn fail(&mut self, m: &Meta, reason: String) {
        if self.error.is_none() {
            self.error = Some(ConfigError::new(self.path.of(m.name), reason));
        }
    }

    fn length(&mut self, m: &Meta, n: usize) {
        let (lo, hi) = m.len;
        if !(lo..=hi).contains(&n) {
            self.fail(m, format!("must have {lo} to {hi} entries, got {n}"));
        }
    }
}

impl Visitor for Validator {
    fn real(&mut self, m: &Meta, x: &mut f64) {
        if let Some(r) = m.check.violation(*x) {
            self.fail(m, r);
        }
    }

    fn integer(&mut self, m: &Meta, x: &mut u32) {
        if let Some(r) = m.check.violation(f64::from(*x)) {
            self.fail(m, r);
        }
    }

    fn flag(&mut self, _: &Meta, _: &mut bool) {}

    fn choice(
        &mut self,
        m: &Meta,
        x: &mut usize,
        names: &'static [&'static str],
        _: &'static [&'static str],
    ) {
        if *x >= names.len() {
            self.fail(m, format!("must be one of {names:?}"));
        }
    }

    fn reals(&mut self, m: &Meta, x: &mut [f64], _: Shape) {
        for (i, xi) in x.iter().enumerate() {
            if let Some(r) = m.check.violation_at(i, *xi) {
                self.fail(m, format!("[{i}] {r}"));
            }
        }
    }

    fn real_list(&mut self, m: &Meta, x: &mut Vec<f64>) {
        self.length(m, x.len());
        self.reals(m, x, Shape::Vector);
    }

    fn complexes(&mut self, m: &Meta, x: &mut [Complex<f64>]) {
        for (i, p) in x.iter().enumerate() {
            if !(p.re.is_finite() && p.im.is_finite()) {
                self.fail(m, format!("[{i}] must be finite, got {p}"));
            }
        }
    }

    fn optional<T: Field + Default + Clone>(&mut self, m: &Meta, x: &mut Option<T>) {
        if let Some(inner) = x {
            inner.accept(self, m);
        }
    }

    fn table<T: Config>(&mut self, m: &Meta, x: &mut T) {
        let pushed = self.path.push(m.name);
        x.visit(self);
        if self.error.is_none() {
            if let Err(e) = x.cross_check() {
                self.error = Some(e.within(&self.path.of("")));
            }
        }
        self.path.pop(pushed);
    }

    fn list<T: Config>(&mut self, m: &Meta, x: &mut Vec<T>) {
        self.length(m, x.len());
        for (i, item) in x.iter_mut().enumerate() {
            let pushed = self.path.push(&format!("{}[{i}]", m.name));
            item.visit(self);
            if self.error.is_none() {
                if let Err(e) = item.cross_check() {
                    self.error = Some(e.within(&self.path.of("")));
                }
            }
            self.path.pop(pushed);
        }
    }
}

/// The kind of a schema entry, for documentation and for the readers in other layers.
#[derive(Debug, Clone, PartialEq)]
pub enum Kind {
    Real,
    Integer,
    Flag,
    Choice(&'static [&'static str], &'static [&'static str]),
    Reals(usize, Shape),
    RealList,
    Complexes(usize),
    Table,
    List,
}

/// A default value as the schema lists it.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    None,
    Real(f64),
    Integer(u32),
    Flag(bool),
    Text(&'static str),
    Reals(Vec<f64>),
    Complexes(Vec<Complex<f64>>),
}

/// One entry of [`schema`].
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    /// Dotted path from the root (`sensor.noise_std`; a list's items as `pulses[].start`).
    pub path: String,
    pub kind: Kind,
    pub meta: Meta,
    /// The default; `Value::None` for an optional field that is absent by default.
    pub default: Value,
    /// Inside an optional field (the entry describes the value when it is given).
    pub optional: bool,
}

/// Every field of `T` with its default, depth first in declaration order (tables and lists
/// appear before their fields).
pub fn schema<T: Config>() -> Vec<Entry> {
    let mut v = Lister::default();
    T::default().visit(&mut v);
    v.out
}

#[derive(Default)]
struct Lister {
    path: Path,
    out: Vec<Entry>,
    optional: bool,
}

impl Lister {
    fn push(&mut self, m: &Meta, kind: Kind, default: Value) {
        self.out.push(Entry {
            path: self.path.of(m.name),
            kind,
            meta: *m,
            default: if self.optional { Value::None } else { default },
            optional: self.optional,
        });
    }
}

impl Visitor for Lister {
    fn real(&mut self, m: &Meta, x: &mut f64) {
        self.push(m, Kind::Real, Value::Real(*x));
    }
    fn integer(&mut self, m: &Meta, x: &mut u32) {
        self.push(m, Kind::Integer, Value::Integer(*x));
    }
    fn flag(&mut self, m: &Meta, x: &mut bool) {
        self.push(m, Kind::Flag, Value::Flag(*x));
    }
    fn choice(
        &mut self,
        m: &Meta,
        x: &mut usize,
        names: &'static [&'static str],
        docs: &'static [&'static str],
    ) {
        self.push(m, Kind::Choice(names, docs), Value::Text(names[*x]));
    }
    fn reals(&mut self, m: &Meta, x: &mut [f64], shape: Shape) {
        self.push(m, Kind::Reals(x.len(), shape), Value::Reals(x.to_vec()));
    }
    fn real_list(&mut self, m: &Meta, x: &mut Vec<f64>) {
        self.push(m, Kind::RealList, Value::Reals(x.clone()));
    }
    fn complexes(&mut self, m: &Meta, x: &mut [Complex<f64>]) {
        self.push(m, Kind::Complexes(x.len()), Value::Complexes(x.to_vec()));
    }
    fn optional<T: Field + Default + Clone>(&mut self, m: &Meta, x: &mut Option<T>) {
        let was = self.optional;
        self.optional = x.is_none();
        let mut inner = x.take().unwrap_or_default();
        inner.accept(self, m);
        self.optional = was;
    }
    fn table<T: Config>(&mut self, m: &Meta, x: &mut T) {
        if !m.name.is_empty() {
            self.push(m, Kind::Table, Value::None);
        }
        let pushed = self.path.push(m.name);
        x.visit(self);
        self.path.pop(pushed);
    }
    fn list<T: Config>(&mut self, m: &Meta, x: &mut Vec<T>) {
        self.push(m, Kind::List, Value::None);
        let pushed = self.path.push(&format!("{}[]", m.name));
        let was = self.optional;
        // Items have no default of their own: a list starts with the ones its default holds.
        self.optional = x.is_empty() || was;
        let mut item = x.first().cloned().unwrap_or_default();
        item.visit(self);
        self.optional = was;
        self.path.pop(pushed);
    }
}

/// Sets the field at `path` (dotted, e.g. `swing_up.mu`; one element of a vector as
/// `plant.x0[1]`) from numbers: one for a scalar (0/1 for a flag, an integer for an integer),
/// all elements for a vector. An optional field becomes given. Choices, complex numbers and
/// lists are not settable this way. The configuration is not validated here.
pub fn set_path<T: Config>(config: &mut T, path: &str, values: &[f64]) -> Result<(), ConfigError> {
    let (field, index) = match path.strip_suffix(']').and_then(|p| p.rsplit_once('[')) {
        Some((f, i)) => (
            f,
            Some(
                i.parse::<usize>()
                    .map_err(|_| ConfigError::new(path, "bad element index"))?,
            ),
        ),
        None => (path, None),
    };
    let mut v = Setter {
        path: Path::default(),
        target: field,
        index,
        values,
        result: None,
    };
    config.visit(&mut v);
    match v.result {
        Some(Ok(())) => Ok(()),
        Some(Err(reason)) => Err(ConfigError::new(path, reason)),
        None => Err(ConfigError::new(path, "no such field")),
    }
}

struct Setter<'a> {
    path: Path,
    target: &'a str,
    index: Option<usize>,
    values: &'a [f64],
    result: Option<Result<(), String>>,
}

impl Setter<'_> {
    /// Whether `m` is the target (and not yet set).
    fn hit(&self, m: &Meta) -> bool {
        self.result.is_none() && !m.name.is_empty() && self.path.of(m.name) == self.target
    }

    fn scalar(&mut self) -> Result<f64, String> {
        if self.index.is_some() {
            return Err("is not a vector".into());
        }
        match self.values {
            [x] => Ok(*x),
            v => Err(format!("takes one number, got {}", v.len())),
        }
    }

    fn set(&mut self, r: Result<(), String>) {
        self.result = Some(r);
    }
}

impl Visitor for Setter<'_> {
    fn real(&mut self, m: &Meta, x: &mut f64) {
        if self.hit(m) {
            let r = self.scalar().map(|v| *x = v);
            self.set(r);
        }
    }
    fn integer(&mut self, m: &Meta, x: &mut u32) {
        if self.hit(m) {
            let r = self.scalar().and_then(|v| {
                if v.fract() == 0.0 && (0.0..=f64::from(u32::MAX)).contains(&v) {
                    *x = v as u32;
                    Ok(())
                } else {
                    Err(format!("must be a non-negative integer, got {v}"))
                }
            });
            self.set(r);
        }
    }
    fn flag(&mut self, m: &Meta, x: &mut bool) {
        if self.hit(m) {
            let r = self.scalar().and_then(|v| {
                if v == 0.0 || v == 1.0 {
                    *x = v == 1.0;
                    Ok(())
                } else {
                    Err(format!("must be true or false (1 or 0), got {v}"))
                }
            });
            self.set(r);
        }
    }
    fn choice(
        &mut self,
        m: &Meta,
        _: &mut usize,
        _: &'static [&'static str],
        _: &'static [&'static str],
    ) {
        if self.hit(m) {
            self.set(Err("is a choice: give its name".into()));
        }
    }
    fn reals(&mut self, m: &Meta, x: &mut [f64], _: Shape) {
        if self.hit(m) {
            let r = match (self.index, self.values) {
                (Some(i), [v]) if i < x.len() => {
                    x[i] = *v;
                    Ok(())
                }
                (Some(i), [_]) => Err(format!("index {i} is out of range (length {})", x.len())),
                (Some(_), v) => Err(format!("an element takes one number, got {}", v.len())),
                (None, v) if v.len() == x.len() => {
                    x.copy_from_slice(v);
                    Ok(())
                }
                (None, v) => Err(format!("takes {} numbers, got {}", x.len(), v.len())),
            };
            self.set(r);
        }
    }
    fn real_list(&mut self, m: &Meta, x: &mut Vec<f64>) {
        if self.hit(m) {
            let r = match (self.index, self.values) {
                (Some(i), [v]) if i < x.len() => {
                    x[i] = *v;
                    Ok(())
                }
                (Some(i), _) => Err(format!("index {i} is out of range (length {})", x.len())),
                (None, v) => {
                    *x = v.to_vec();
                    Ok(())
                }
            };
            self.set(r);
        }
    }
    fn complexes(&mut self, m: &Meta, _: &mut [Complex<f64>]) {
        if self.hit(m) {
            self.set(Err(
                "holds complex numbers: give them in a configuration".into()
            ));
        }
    }
    fn optional<U: Field + Default + Clone>(&mut self, m: &Meta, x: &mut Option<U>) {
        if self.hit(m) {
            let mut inner = x.take().unwrap_or_default();
            inner.accept(self, m);
            *x = Some(inner);
        }
    }
    fn table<U: Config>(&mut self, m: &Meta, x: &mut U) {
        if self.result.is_some() {
            return;
        }
        let pushed = self.path.push(m.name);
        x.visit(self);
        self.path.pop(pushed);
    }
    fn list<U: Config>(&mut self, m: &Meta, _: &mut Vec<U>) {
        if self.hit(m) {
            self.set(Err("is a list of tables: give it in a configuration".into()));
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Flat rows: a configuration as named scalars (the FMU variables, the SSP parameter sets).
// ---------------------------------------------------------------------------------------------

/// The scalar type of a flat row (FMI: Real/Float64, Integer/Int32, Boolean).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scalar {
    Real,
    Integer,
    Boolean,
}

/// One scalar of a configuration laid out flat. The layout depends only on the type (lists
/// have their maximum length of rows and a count), so a configuration reads back from the
/// rows of any value of its type.
#[derive(Debug, Clone, PartialEq)]
pub struct FlatRow {
    /// Dotted name: vectors as `name[1]` (1-based), states as `name.theta`, matrices as
    /// `name[1,2]`, complex numbers as `name[1].re` / `name[1].im`, a list's length as
    /// `name.n`, an optional field's presence as `name.given`.
    pub name: String,
    pub scalar: Scalar,
    pub value: f64,
    pub unit: &'static str,
    pub doc: String,
    /// The smallest and largest accepted values, as inclusive bounds (FMI min/max): a `> 0`
    /// check declares the smallest positive normal number, except in rows that may hold a
    /// placeholder (inside an optional field or a list), which keep min 0.
    pub min: Option<f64>,
    pub max: Option<f64>,
}

/// The flat rows of a configuration, names prefixed by `prefix`.
pub fn flat_rows<T: Config>(config: &T, prefix: &str) -> Vec<FlatRow> {
    let mut v = Flattener {
        path: Path::default(),
        prefix: prefix.to_string(),
        out: Vec::new(),
        ignorable: 0,
    };
    config.clone().visit(&mut v);
    v.out
}

struct Flattener {
    path: Path,
    prefix: String,
    out: Vec<FlatRow>,
    /// Inside an optional field or a list: the rows may be ignored (not given, beyond the
    /// length) and then hold a placeholder, so they keep the check's plain bounds (`> 0` as
    /// min 0); every other row declares the smallest value it accepts.
    ignorable: usize,
}

impl Flattener {
    fn name(&self, m: &Meta, suffix: &str) -> String {
        format!("{}{}{suffix}", self.prefix, self.path.of(m.name))
    }

    fn row(
        &mut self,
        name: String,
        scalar: Scalar,
        value: f64,
        m: &Meta,
        unit: &'static str,
        doc: String,
    ) {
        let (min, max) = match scalar {
            Scalar::Boolean => (None, None),
            _ if self.ignorable > 0 => m.check.bounds(),
            _ => m.check.inclusive_bounds(),
        };
        self.out.push(FlatRow {
            name,
            scalar,
            value,
            unit,
            doc,
            min,
            max,
        });
    }

    fn count(&mut self, m: &Meta, n: usize) {
        let name = self.name(m, ".n");
        let doc = format!(
            "Entries of {} used ({} to {})",
            self.path.of(m.name),
            m.len.0,
            m.len.1
        );
        self.out.push(FlatRow {
            name,
            scalar: Scalar::Integer,
            value: n as f64,
            unit: "",
            doc,
            min: Some(m.len.0 as f64),
            max: Some(m.len.1 as f64),
        });
    }
}

impl Visitor for Flattener {
    fn real(&mut self, m: &Meta, x: &mut f64) {
        self.row(self.name(m, ""), Scalar::Real, *x, m, m.unit, m.doc());
    }
    fn integer(&mut self, m: &Meta, x: &mut u32) {
        self.row(
            self.name(m, ""),
            Scalar::Integer,
            f64::from(*x),
            m,
            m.unit,
            m.doc(),
        );
    }
    fn flag(&mut self, m: &Meta, x: &mut bool) {
        self.row(
            self.name(m, ""),
            Scalar::Boolean,
            f64::from(u8::from(*x)),
            m,
            "",
            m.doc(),
        );
    }
    fn choice(
        &mut self,
        m: &Meta,
        x: &mut usize,
        names: &'static [&'static str],
        docs: &'static [&'static str],
    ) {
        let codes: Vec<String> = names
            .iter()
            .zip(docs)
            .enumerate()
            .map(|(i, (n, d))| format!("{i} {n}: {d}"))
            .collect();
        let doc = format!("{} ({})", m.doc(), codes.join("; "));
        let name = self.name(m, "");
        self.out.push(FlatRow {
            name,
            scalar: Scalar::Integer,
            value: *x as f64,
            unit: "",
            doc,
            min: Some(0.0),
            max: Some((names.len() - 1) as f64),
        });
    }
    fn reals(&mut self, m: &Meta, x: &mut [f64], shape: Shape) {
        for (i, xi) in x.iter().enumerate() {
            let (suffix, unit) = match shape {
                Shape::Vector => (format!("[{}]", i + 1), m.unit_of(i)),
                Shape::State => (
                    format!(".{}", crate::plant::model::STATE_NAMES[i]),
                    m.unit_of(i),
                ),
                Shape::Matrix(_, c) => (format!("[{},{}]", i / c + 1, i % c + 1), m.unit_of(i / c)),
            };
            self.row(self.name(m, &suffix), Scalar::Real, *xi, m, unit, m.doc());
        }
    }
    fn real_list(&mut self, m: &Meta, x: &mut Vec<f64>) {
        self.count(m, x.len());
        self.ignorable += 1;
        for i in 0..m.len.1 {
            let v = x.get(i).copied().unwrap_or(0.0);
            self.row(
                self.name(m, &format!("[{}]", i + 1)),
                Scalar::Real,
                v,
                m,
                m.unit,
                m.doc(),
            );
        }
        self.ignorable -= 1;
    }
    fn complexes(&mut self, m: &Meta, x: &mut [Complex<f64>]) {
        for (i, p) in x.iter().enumerate() {
            let doc = m.doc();
            self.row(
                self.name(m, &format!("[{}].re", i + 1)),
                Scalar::Real,
                p.re,
                m,
                m.unit,
                format!("{doc} (real part)"),
            );
            self.row(
                self.name(m, &format!("[{}].im", i + 1)),
                Scalar::Real,
                p.im,
                m,
                m.unit,
                format!("{doc} (imaginary part)"),
            );
        }
    }
    fn optional<T: Field + Default + Clone>(&mut self, m: &Meta, x: &mut Option<T>) {
        let name = self.name(m, ".given");
        let doc = format!(
            "Whether {} is given (false: {})",
            self.path.of(m.name),
            m.doc()
        );
        self.out.push(FlatRow {
            name,
            scalar: Scalar::Boolean,
            value: f64::from(u8::from(x.is_some())),
            unit: "",
            doc,
            min: None,
            max: None,
        });
        let mut inner = x.clone().unwrap_or_default();
        self.ignorable += 1;
        inner.accept(self, m);
        self.ignorable -= 1;
    }
    fn table<T: Config>(&mut self, m: &Meta, x: &mut T) {
        let pushed = self.path.push(m.name);
        x.visit(self);
        self.path.pop(pushed);
    }
    fn list<T: Config>(&mut self, m: &Meta, x: &mut Vec<T>) {
        self.count(m, x.len());
        for i in 0..m.len.1 {
            let mut item = x.get(i).cloned().unwrap_or_default();
            let pushed = self.path.push(&format!("{}[{}]", m.name, i + 1));
            self.ignorable += 1;
            item.visit(self);
            self.ignorable -= 1;
            self.path.pop(pushed);
        }
    }
}

/// Reads a configuration back from the values of its flat rows (in [`flat_rows`] order), and
/// validates it; the error names the row.
pub fn from_flat<T: Config>(values: &[f64], prefix: &str) -> Result<T, ConfigError> {
    let rows = flat_rows(&T::default(), prefix);
    if values.len() < rows.len() {
        return Err(ConfigError::new(
            prefix,
            format!("needs {} values, got {}", rows.len(), values.len()),
        ));
    }
    let mut cfg = T::default();
    let mut v = Unflattener {
        values,
        at: 0,
        names: &rows,
        error: None,
    };
    cfg.visit(&mut v);
    if let Some(e) = v.error {
        return Err(e);
    }
    validate(&cfg).map_err(|e| ConfigError::new(format!("{prefix}{}", e.field), e.reason))?;
    Ok(cfg)
}

/// Number of flat rows of `T`.
pub fn flat_len<T: Config>() -> usize {
    flat_rows(&T::default(), "").len()
}

struct Unflattener<'a> {
    values: &'a [f64],
    at: usize,
    names: &'a [FlatRow],
    error: Option<ConfigError>,
}

impl Unflattener<'_> {
    fn next(&mut self) -> f64 {
        let v = self.values.get(self.at).copied().unwrap_or(f64::NAN);
        self.at += 1;
        v
    }

    fn fail(&mut self, reason: String) {
        if self.error.is_none() {
            let name = self
                .names
                .get(self.at.saturating_sub(1))
                .map_or("", |r| r.name.as_str());
            self.error = Some(ConfigError::new(name, reason));
        }
    }

    fn integer_of(&mut self, v: f64, hi: f64) -> Option<u32> {
        if v.fract() == 0.0 && (0.0..=hi).contains(&v) {
            Some(v as u32)
        } else {
            self.fail(format!("must be an integer in [0, {hi}], got {v}"));
            None
        }
    }

    fn flag_of(&mut self, v: f64) -> bool {
        if v != 0.0 && v != 1.0 {
            self.fail(format!("must be 0 or 1, got {v}"));
        }
        v != 0.0
    }
}

impl Visitor for Unflattener<'_> {
    fn real(&mut self, _: &Meta, x: &mut f64) {
        *x = self.next();
    }
    fn integer(&mut self, _: &Meta, x: &mut u32) {
        let v = self.next();
        if let Some(n) = self.integer_of(v, f64::from(u32::MAX)) {
            *x = n;
        }
    }
    fn flag(&mut self, _: &Meta, x: &mut bool) {
        let v = self.next();
        *x = self.flag_of(v);
    }
    fn choice(
        &mut self,
        _: &Meta,
        x: &mut usize,
        names: &'static [&'static str],
        _: &'static [&'static str],
    ) {
        let v = self.next();
        if let Some(n) = self.integer_of(v, (names.len() - 1) as f64) {
            *x = n as usize;
        }
    }
    fn reals(&mut self, _: &Meta, x: &mut [f64], _: Shape) {
        for xi in x.iter_mut() {
            *xi = self.next();
        }
    }
    fn real_list(&mut self, m: &Meta, x: &mut Vec<f64>) {
        let v = self.next();
        let n = self.integer_of(v, m.len.1 as f64).unwrap_or(0) as usize;
        let all: Vec<f64> = (0..m.len.1).map(|_| self.next()).collect();
        *x = all[..n.min(all.len())].to_vec();
    }
    fn complexes(&mut self, _: &Meta, x: &mut [Complex<f64>]) {
        for p in x.iter_mut() {
            let re = self.next();
            let im = self.next();
            *p = Complex::new(re, im);
        }
    }
    fn optional<T: Field + Default + Clone>(&mut self, m: &Meta, x: &mut Option<T>) {
        let v = self.next();
        let given = self.flag_of(v);
        let mut inner = T::default();
        inner.accept(self, m);
        *x = given.then_some(inner);
    }
    fn table<T: Config>(&mut self, _: &Meta, x: &mut T) {
        x.visit(self);
    }
    fn list<T: Config>(&mut self, m: &Meta, x: &mut Vec<T>) {
        let v = self.next();
        let n = self.integer_of(v, m.len.1 as f64).unwrap_or(0) as usize;
        let mut items = Vec::with_capacity(m.len.1);
        for _ in 0..m.len.1 {
            let mut item = T::default();
            item.visit(self);
            items.push(item);
        }
        items.truncate(n);
        *x = items;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    choice! {
        /// A test choice.
        pub enum Colour { Red = "red": "warm", Blue = "blue": "cold" }
    }

    config! {
        /// Inner.
        pub struct Inner {
            /// A gain.
            gain: f64 = 2.0 => "V", Positive;
        }
    }

    fn inner_check(c: &Outer) -> Result<(), ConfigError> {
        if c.n > 5 && c.flag {
            Err(ConfigError::new("n", "must be <= 5 when flag is set"))
        } else {
            Ok(())
        }
    }

    config! {
        /// Outer.
        #[cross_check(inner_check)]
        pub struct Outer {
            /// A count.
            n: u32 = 3 => "", Range(1.0, 10.0);
            /// On or off.
            flag: bool = true => "", Any;
            /// Colour.
            colour: Colour = Colour::Blue => "", Any;
            /// Some numbers,
            /// over two lines.
            xs: Vec<f64> = vec![1.0] => "rad", Any, len 1..=3;
            /// Maybe.
            maybe: Option<f64> = None => "s", NonNegative;
            /// Nested.
            inner: Inner = Inner::default() => "", Any;
            /// Flattened.
            flat: Inner = Inner { gain: 3.0 } => flatten;
        }
    }

    #[test]
    fn defaults_validation_and_paths() {
        let mut c = Outer::default();
        assert_eq!(c.colour, Colour::Blue);
        validate(&c).unwrap();
        c.inner.gain = -1.0;
        let e = validate(&c).unwrap_err();
        assert_eq!(e.field, "inner.gain");
        c.inner.gain = 1.0;
        c.xs = vec![];
        assert_eq!(validate(&c).unwrap_err().field, "xs");
        c.xs = vec![f64::NAN];
        assert!(validate(&c).unwrap_err().reason.contains("finite"));
        c.xs = vec![0.0];
        c.n = 7;
        assert_eq!(validate(&c).unwrap_err().field, "n");
        c.n = 11;
        assert!(validate(&c).unwrap_err().reason.contains("[1, 10]"));
        c.n = 2;
        c.maybe = Some(-1.0);
        assert_eq!(validate(&c).unwrap_err().field, "maybe");
        c.maybe = None;
        c.flat.gain = 0.0;
        assert_eq!(validate(&c).unwrap_err().field, "gain");
    }

    #[test]
    fn the_schema_lists_every_field_with_its_default() {
        let s = schema::<Outer>();
        let paths: Vec<&str> = s.iter().map(|e| e.path.as_str()).collect();
        assert_eq!(
            paths,
            [
                "n",
                "flag",
                "colour",
                "xs",
                "maybe",
                "inner",
                "inner.gain",
                "gain"
            ]
        );
        assert_eq!(s[2].default, Value::Text("blue"));
        assert_eq!(s[3].meta.doc(), "Some numbers, over two lines.");
        assert!(s[4].optional && s[4].default == Value::None);
        assert_eq!(s[7].default, Value::Real(3.0));
        assert_eq!(Colour::from_name("red"), Some(Colour::Red));
    }

    #[test]
    fn flat_rows_round_trip_and_name_every_scalar() {
        let mut c = Outer {
            maybe: Some(4.0),
            xs: vec![1.0, 2.0],
            ..Outer::default()
        };
        c.inner.gain = 7.0;
        let rows = flat_rows(&c, "u.");
        let names: Vec<&str> = rows.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "u.n",
                "u.flag",
                "u.colour",
                "u.xs.n",
                "u.xs[1]",
                "u.xs[2]",
                "u.xs[3]",
                "u.maybe.given",
                "u.maybe",
                "u.inner.gain",
                "u.gain"
            ]
        );
        let values: Vec<f64> = rows.iter().map(|r| r.value).collect();
        assert_eq!(from_flat::<Outer>(&values, "u.").unwrap(), c);
        let mut bad = values.clone();
        bad[1] = 0.5;
        assert_eq!(from_flat::<Outer>(&bad, "u.").unwrap_err().field, "u.flag");
        bad = values.clone();
        bad[9] = -1.0;
        assert_eq!(
            from_flat::<Outer>(&bad, "u.").unwrap_err().field,
            "u.inner.gain"
        );
    }

    #[test]
    fn fields_are_set_by_path() {
        let mut c = Outer::default();
        set_path(&mut c, "inner.gain", &[5.0]).unwrap();
        set_path(&mut c, "xs[0]", &[7.0]).unwrap();
        set_path(&mut c, "maybe", &[2.0]).unwrap();
        set_path(&mut c, "gain", &[9.0]).unwrap();
        set_path(&mut c, "flag", &[0.0]).unwrap();
        assert_eq!(
            (c.inner.gain, c.xs[0], c.maybe, c.flat.gain, c.flag),
            (5.0, 7.0, Some(2.0), 9.0, false)
        );
        assert!(set_path(&mut c, "n", &[1.5]).is_err());
        assert!(set_path(&mut c, "xs[3]", &[1.0]).is_err());
        assert_eq!(
            set_path(&mut c, "nope", &[1.0]).unwrap_err().reason,
            "no such field"
        );
        assert!(set_path(&mut c, "colour", &[1.0]).is_err());
    }
}
