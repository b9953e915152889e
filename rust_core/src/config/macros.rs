//! The two declarations every configuration is written in: `choice!` (an enumeration stored
//! by name) and `config!` (a struct with its fields' defaults, units, checks and docs).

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
