//! The traits a configuration is made of: [`Config`] (a struct declared with `config!`),
//! [`Field`] (a type a field may have), [`Choice`] (an enumeration stored by name) and
//! [`Visitor`] (what a traversal does with each kind of field), with the [`Meta`] of a field
//! and the dotted [`Path`] a traversal keeps.

use super::{Check, ConfigError};
use nalgebra::Complex;
use std::fmt;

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
/// listing, setting by path, flat rows, Python dicts) is one implementation of this.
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
    /// A nested configuration (`m.name` empty: flattened into this level). By default its
    /// fields are visited one level down.
    fn table<T: Config>(&mut self, m: &Meta, x: &mut T) {
        self.within(m.name, |v| x.visit(v));
    }
    /// A list of nested configurations with its length in `m.len`.
    fn list<T: Config>(&mut self, m: &Meta, x: &mut Vec<T>);

    /// The dotted path this visitor keeps, if it names fields by one (default: none).
    fn path(&mut self) -> Option<&mut Path> {
        None
    }

    /// Runs `f` one level down, inside `name` (empty: at this level, as for a flattened
    /// table), with [`path`](Self::path) following: the walk of every nested table and every
    /// item of a list.
    fn within<R>(&mut self, name: &str, f: impl FnOnce(&mut Self) -> R) -> R {
        let pushed = self.path().is_some_and(|p| p.push(name));
        let r = f(self);
        if let Some(p) = self.path() {
            p.pop(pushed);
        }
        r
    }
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

    /// Enters `name` (no-op for a flattened table); pair with [`Path::pop`] (or use
    /// [`Visitor::within`], which does both).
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
