//! Flat rows: a configuration as named scalars (the FMU variables and start values, the SSP
//! parameter sets), and a configuration read back from them.

use super::{validate, Config, ConfigError, Field, Meta, Path, Shape, Visitor};
use nalgebra::Complex;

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
    fn list<T: Config>(&mut self, m: &Meta, x: &mut Vec<T>) {
        self.count(m, x.len());
        self.ignorable += 1;
        for i in 0..m.len.1 {
            let mut item = x.get(i).cloned().unwrap_or_default();
            self.within(&format!("{}[{}]", m.name, i + 1), |v| item.visit(v));
        }
        self.ignorable -= 1;
    }
    fn path(&mut self) -> Option<&mut Path> {
        Some(&mut self.path)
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
