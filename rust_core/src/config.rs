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
}

impl Check {
    /// Why `x` fails this check, if it does.
    pub fn violation(self, x: f64) -> Option<String> {
        if !x.is_finite() {
            return Some(format!("must be finite, got {x}"));
        }
        match self {
            Check::Any => None,
            Check::Positive if x <= 0.0 => Some(format!("must be > 0, got {x}")),
            Check::NonNegative if x < 0.0 => Some(format!("must be >= 0, got {x}")),
            Check::Range(lo, hi) if !(lo..=hi).contains(&x) => {
                Some(format!("must be in [{lo}, {hi}], got {x}"))
            }
            _ => None,
        }
    }

    /// The smallest and largest allowed values (None: unbounded), e.g. for FMI min/max.
    pub fn bounds(self) -> (Option<f64>, Option<f64>) {
        match self {
            Check::Any => (None, None),
            Check::Positive | Check::NonNegative => (Some(0.0), None),
            Check::Range(lo, hi) => (Some(lo), Some(hi)),
        }
    }

    /// A short description for docs ("> 0", "in [1, 10000]").
    pub fn describe(self) -> String {
        match self {
            Check::Any => String::new(),
            Check::Positive => "> 0".into(),
            Check::NonNegative => ">= 0".into(),
            Check::Range(lo, hi) => format!("in [{lo}, {hi}]"),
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
    fn optional<T: Field + Default>(&mut self, m: &Meta, x: &mut Option<T>);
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

impl Field for crate::model::State {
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

impl<T: Field + Default> Field for Option<T> {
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
            if let Some(r) = m.check.violation(*xi) {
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

    fn optional<T: Field + Default>(&mut self, m: &Meta, x: &mut Option<T>) {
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
    fn optional<T: Field + Default>(&mut self, m: &Meta, x: &mut Option<T>) {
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
}
