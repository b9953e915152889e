//! The schema listing: every field of a configuration with its kind and default, what Python
//! reads its defaults and documentation from.

use super::{Config, Field, Meta, Path, Shape, Visitor};
use nalgebra::Complex;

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
        self.within(m.name, |v| x.visit(v));
    }
    fn list<T: Config>(&mut self, m: &Meta, x: &mut Vec<T>) {
        self.push(m, Kind::List, Value::None);
        let was = self.optional;
        // Items have no default of their own: a list starts with the ones its default holds.
        self.optional = x.is_empty() || was;
        let mut item = x.first().cloned().unwrap_or_default();
        self.within(&format!("{}[]", m.name), |v| item.visit(v));
        self.optional = was;
    }
    fn path(&mut self) -> Option<&mut Path> {
        Some(&mut self.path)
    }
}
