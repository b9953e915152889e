//! Setting one field by its dotted path from numbers (what a sweep varies).

use super::{Config, ConfigError, Field, Meta, Path, Shape, Visitor};
use nalgebra::Complex;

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
        if self.result.is_none() {
            self.within(m.name, |v| x.visit(v));
        }
    }
    fn list<U: Config>(&mut self, m: &Meta, _: &mut Vec<U>) {
        if self.hit(m) {
            self.set(Err("is a list of tables: give it in a configuration".into()));
        }
    }
    fn path(&mut self) -> Option<&mut Path> {
        Some(&mut self.path)
    }
}
