//! Validation: every field against its check plus each struct's cross-field rule.

use super::{Config, ConfigError, Field, Meta, Path, Shape, Visitor};
use nalgebra::Complex;

/// A configuration that passed [`validate`]: the typed value a boundary parses and checks once
/// and passes on (a constructor that takes one does not check it again).
#[derive(Debug, Clone, PartialEq)]
pub struct Valid<T>(T);

impl<T: Config> Valid<T> {
    /// `config` if it passes [`validate`].
    pub fn new(config: T) -> Result<Self, ConfigError> {
        validate(&config)?;
        Ok(Self(config))
    }

    pub fn into_inner(self) -> T {
        self.0
    }
}

impl<T> std::ops::Deref for Valid<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.0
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

    /// `x`'s fields, then its cross-field rule (named by the current path).
    fn fields_and_rule<T: Config>(&mut self, x: &mut T) {
        x.visit(self);
        if self.error.is_none() {
            if let Err(e) = x.cross_check() {
                self.error = Some(e.within(&self.path.of("")));
            }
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
        self.within(m.name, |v| v.fields_and_rule(x));
    }

    fn list<T: Config>(&mut self, m: &Meta, x: &mut Vec<T>) {
        self.length(m, x.len());
        for (i, item) in x.iter_mut().enumerate() {
            self.within(&format!("{}[{i}]", m.name), |v| v.fields_and_rule(item));
        }
    }

    fn path(&mut self) -> Option<&mut Path> {
        Some(&mut self.path)
    }
}
