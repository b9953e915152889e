//! Configurations across the binding: a Python dict read into a core configuration through
//! the core's schema (types checked, not coerced; unknown keys refused; absent keys keep the
//! core's defaults), a configuration written back as a dict, and the schema itself as a list
//! of dicts (Python reads every default and unit from it). No field is named here: the core's
//! `config!` declarations are the only list.

use crate::type_name;
use nalgebra::Complex;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyComplex, PyDict, PyList, PyString};
use rotpen_core::config::{
    self, Config, ConfigError as CoreConfigError, Entry, Field, Kind, Meta, Path, Shape, Valid,
    Value, Visitor,
};

pyo3::create_exception!(
    rotpen._core,
    ConfigError,
    PyValueError,
    "A configuration field that failed its check; `field` is its dotted path, `reason` why."
);

/// The core error as a Python `ConfigError` (a ValueError) with `field` and `reason`.
pub(crate) fn config_error(e: CoreConfigError) -> PyErr {
    Python::attach(|py| {
        let err = ConfigError::new_err(e.to_string());
        let v = err.value(py);
        let _ = v.setattr("field", e.field.clone());
        let _ = v.setattr("reason", e.reason.clone());
        err
    })
}

/// Reads a configuration of type `T` from a (possibly partial) dict and validates it: the
/// typed value to pass on, parsed once.
pub(crate) fn parse<T: Config>(obj: &Bound<'_, PyAny>) -> PyResult<Valid<T>> {
    let mut cfg = T::default();
    read(&mut cfg, obj)?;
    Valid::new(cfg).map_err(config_error)
}

/// Reads a configuration of type `T` from a (possibly partial) dict, validated.
pub(crate) fn from_dict<T: Config>(obj: &Bound<'_, PyAny>) -> PyResult<T> {
    parse(obj).map(Valid::into_inner)
}

/// Overwrites the fields of `cfg` that the dict gives, then validates the whole.
pub(crate) fn update<T: Config>(cfg: &mut T, obj: &Bound<'_, PyAny>) -> PyResult<()> {
    read(cfg, obj)?;
    config::validate(cfg).map_err(config_error)
}

/// Overwrites the fields of `cfg` that the dict gives (types checked, unknown keys refused).
fn read<T: Config>(cfg: &mut T, obj: &Bound<'_, PyAny>) -> PyResult<()> {
    let dict = obj.cast::<PyDict>().map_err(|_| {
        config_error(CoreConfigError::new(
            "",
            format!("a configuration must be a dict, got {}", type_name(obj)),
        ))
    })?;
    let mut r = Reader {
        levels: vec![Level::new(dict.clone())],
        path: Path::default(),
        error: None,
    };
    r.fields_of(cfg);
    match r.error {
        Some(e) => Err(config_error(e)),
        None => Ok(()),
    }
}

struct Level<'py> {
    dict: Bound<'py, PyDict>,
    seen: Vec<String>,
    /// An item of a list of tables: every field is required.
    item: bool,
    /// The fields such an item left out (refused once its unknown keys are checked).
    missing: Vec<String>,
}

impl<'py> Level<'py> {
    fn new(dict: Bound<'py, PyDict>) -> Self {
        Self {
            dict,
            seen: Vec::new(),
            item: false,
            missing: Vec::new(),
        }
    }

    fn item(dict: Bound<'py, PyDict>) -> Self {
        Self {
            item: true,
            ..Self::new(dict)
        }
    }
}

/// A value in degrees (a number or a list of numbers) as radians: x * (pi / 180), the
/// conversion a scenario file's `NAME_deg` fields get.
fn degrees_to_radians<'py>(v: &Bound<'py, PyAny>) -> Result<Bound<'py, PyAny>, String> {
    let py = v.py();
    let one = |x: &Bound<'py, PyAny>| -> Result<f64, String> {
        number(x)
            .map(|d| d * (std::f64::consts::PI / 180.0))
            .map_err(|e| format!("{e} (a number of degrees)"))
    };
    let scalar = one(v);
    let items = match (scalar, sequence(v)) {
        (Ok(d), _) => {
            return d
                .into_pyobject(py)
                .map(|o| o.into_any())
                .map_err(|e| e.to_string())
        }
        (Err(e), Err(_)) => return Err(e),
        (Err(_), Ok(items)) => items,
    };
    let rad = items
        .iter()
        .enumerate()
        .map(|(i, x)| one(x).map_err(|e| format!("[{i}] {e}")))
        .collect::<Result<Vec<f64>, String>>()?;
    PyList::new(py, rad)
        .map(|l| l.into_any())
        .map_err(|e| e.to_string())
}

struct Reader<'py> {
    levels: Vec<Level<'py>>,
    path: Path,
    error: Option<CoreConfigError>,
}

/// numpy's dtype kind of a value ("b", "i", "f", "c", ...), if it has one.
fn dtype_kind(v: &Bound<'_, PyAny>) -> Option<String> {
    v.getattr("dtype")
        .and_then(|d| d.getattr("kind"))
        .and_then(|k| k.extract::<String>())
        .ok()
}

/// A Python bool (or numpy bool): what a flag takes.
fn is_boolean(v: &Bound<'_, PyAny>) -> bool {
    v.is_instance_of::<PyBool>() || dtype_kind(v).as_deref() == Some("b")
}

/// A real number, as the binding reads one everywhere (`crate::real`): never a bool, a
/// string, a complex or a sequence (types are checked, not coerced).
fn number(v: &Bound<'_, PyAny>) -> Result<f64, String> {
    crate::real_reason(v)
}

fn sequence<'py>(v: &Bound<'py, PyAny>) -> Result<Vec<Bound<'py, PyAny>>, String> {
    if v.is_instance_of::<PyString>() || v.is_instance_of::<PyDict>() {
        return Err(format!("must be a list, got {} ({v})", type_name(v)));
    }
    // numpy arrays: their elements as Python objects, row by row.
    let v = if v.hasattr("tolist").unwrap_or(false) && v.hasattr("shape").unwrap_or(false) {
        v.call_method0("tolist").map_err(|e| e.to_string())?
    } else {
        v.clone()
    };
    let it = v
        .try_iter()
        .map_err(|_| format!("must be a list, got {} ({v})", type_name(&v)))?;
    it.collect::<PyResult<Vec<_>>>().map_err(|e| e.to_string())
}

fn complex(v: &Bound<'_, PyAny>) -> Result<Complex<f64>, String> {
    if let Ok(c) = v.cast::<PyComplex>() {
        return Ok(Complex::new(c.real(), c.imag()));
    }
    if dtype_kind(v).as_deref() == Some("c") {
        let c = v.extract::<Complex<f64>>().map_err(|e| e.to_string())?;
        return Ok(c);
    }
    if let Ok(x) = number(v) {
        return Ok(Complex::new(x, 0.0));
    }
    // [re, im], as JSON records store complex numbers.
    let parts = sequence(v).map_err(|_| format!("must be a (complex) number, got {v}"))?;
    match parts.as_slice() {
        [re, im] => Ok(Complex::new(number(re)?, number(im)?)),
        _ => Err(format!("must be a number or [re, im], got {v}")),
    }
}

impl<'py> Reader<'py> {
    fn fail(&mut self, m: &Meta, reason: impl Into<String>) {
        if self.error.is_none() {
            self.error = Some(CoreConfigError::new(self.path.of(m.name), reason));
        }
    }

    /// The value the current level gives for `m` (None: absent, keep the default). A field in
    /// rad may be given in degrees as `NAME_deg` instead (as in a scenario file); a list
    /// item must give every field (an item has no default of its own).
    fn get(&mut self, m: &Meta) -> Option<Bound<'py, PyAny>> {
        if self.error.is_some() {
            return None;
        }
        let level = self.levels.last_mut()?;
        level.seen.push(m.name.to_string());
        let direct = level.dict.get_item(m.name).ok().flatten();
        let deg_name = format!("{}_deg", m.name);
        let in_degrees = if m.unit == "rad" {
            level.dict.get_item(&deg_name).ok().flatten()
        } else {
            None
        };
        let item = level.item;
        if in_degrees.is_some() {
            level.seen.push(deg_name.clone());
        }
        match (direct, in_degrees) {
            (Some(_), Some(_)) => {
                let reason = format!("give {} or {deg_name}, not both", m.name);
                self.fail(m, reason);
                None
            }
            (None, Some(d)) => match degrees_to_radians(&d) {
                Ok(v) => Some(v),
                Err(reason) => {
                    let path = self.path.of(&deg_name);
                    self.error = Some(CoreConfigError::new(path, reason));
                    None
                }
            },
            (None, None) if item => {
                level.missing.push(m.name.to_string());
                None
            }
            (direct, None) => direct,
        }
    }

    /// A non-None value, or a failure for a field that is not optional.
    fn required(&mut self, m: &Meta) -> Option<Bound<'py, PyAny>> {
        let v = self.get(m)?;
        if v.is_none() {
            self.fail(
                m,
                "must not be None (leave it out to keep the default)".to_string(),
            );
            return None;
        }
        Some(v)
    }

    /// Refuses keys of the current level that no field visited.
    fn close_level(&mut self) {
        let Some(level) = self.levels.last() else {
            return;
        };
        for k in level.dict.keys() {
            let key = k.extract::<String>().unwrap_or_else(|_| k.to_string());
            if !level.seen.contains(&key) {
                let mut known = level.seen.clone();
                known.sort();
                self.error = Some(CoreConfigError::new(
                    self.path.of(&key),
                    format!("unknown field; known here: {}", known.join(", ")),
                ));
                return;
            }
        }
        if let Some(first) = level.missing.first() {
            let fields: Vec<&str> = level.seen.iter().map(String::as_str).collect();
            self.error = Some(CoreConfigError::new(
                self.path.of(first),
                format!(
                    "missing: an item of this list has no defaults; give every field ({})",
                    fields.join(", ")
                ),
            ));
        }
    }

    /// Reads `x`'s fields from the current level, then refuses the keys no field took.
    fn fields_of<T: Config>(&mut self, x: &mut T) {
        x.visit(self);
        if self.error.is_none() {
            self.close_level();
        }
    }

    fn with<T>(&mut self, m: &Meta, r: Result<T, String>, set: impl FnOnce(T)) {
        match r {
            Ok(x) => set(x),
            Err(e) => self.fail(m, e),
        }
    }

    fn reals_from(
        &mut self,
        m: &Meta,
        v: &Bound<'py, PyAny>,
        n: usize,
        shape: Shape,
    ) -> Result<Vec<f64>, String> {
        let rows = sequence(v)?;
        let flat: Vec<Bound<'py, PyAny>> = match shape {
            Shape::Matrix(r, c) => {
                if rows.len() != r {
                    return Err(format!(
                        "must be a {r} x {c} matrix, got {} rows",
                        rows.len()
                    ));
                }
                let mut out = Vec::with_capacity(r * c);
                for row in &rows {
                    let row = sequence(row)?;
                    if row.len() != c {
                        return Err(format!(
                            "must be a {r} x {c} matrix, got a row of {}",
                            row.len()
                        ));
                    }
                    out.extend(row);
                }
                out
            }
            _ => rows,
        };
        if n != usize::MAX && flat.len() != n {
            return Err(format!("must have {n} entries, got {}", flat.len()));
        }
        let _ = m;
        flat.iter()
            .enumerate()
            .map(|(i, x)| number(x).map_err(|e| format!("[{i}] {e}")))
            .collect()
    }
}

impl<'py> Visitor for Reader<'py> {
    fn real(&mut self, m: &Meta, x: &mut f64) {
        if let Some(v) = self.required(m) {
            let r = number(&v);
            self.with(m, r, |n| *x = n);
        }
    }

    fn integer(&mut self, m: &Meta, x: &mut u32) {
        if let Some(v) = self.required(m) {
            let r = number(&v).and_then(|n| {
                if n.fract() != 0.0 {
                    Err(format!("must be an integer, got {n}"))
                } else if !(0.0..=f64::from(u32::MAX)).contains(&n) {
                    Err(format!("must be an integer in [0, {}], got {n}", u32::MAX))
                } else {
                    Ok(n as u32)
                }
            });
            self.with(m, r, |n| *x = n);
        }
    }

    fn flag(&mut self, m: &Meta, x: &mut bool) {
        if let Some(v) = self.required(m) {
            let r = if is_boolean(&v) {
                v.is_truthy().map_err(|e| e.to_string())
            } else {
                Err(format!(
                    "must be true or false, got {} ({v})",
                    type_name(&v)
                ))
            };
            self.with(m, r, |b| *x = b);
        }
    }

    fn choice(
        &mut self,
        m: &Meta,
        x: &mut usize,
        names: &'static [&'static str],
        _: &'static [&'static str],
    ) {
        if let Some(v) = self.required(m) {
            let r = v
                .extract::<String>()
                .ok()
                .filter(|_| v.is_instance_of::<PyString>())
                .and_then(|s| names.iter().position(|n| *n == s))
                .ok_or_else(|| format!("must be one of {names:?}, got {v:?}", v = v.to_string()));
            self.with(m, r, |i| *x = i);
        }
    }

    fn reals(&mut self, m: &Meta, x: &mut [f64], shape: Shape) {
        if let Some(v) = self.required(m) {
            let r = self.reals_from(m, &v, x.len(), shape);
            self.with(m, r, |vals| x.copy_from_slice(&vals));
        }
    }

    fn real_list(&mut self, m: &Meta, x: &mut Vec<f64>) {
        if let Some(v) = self.required(m) {
            let r = self.reals_from(m, &v, usize::MAX, Shape::Vector);
            self.with(m, r, |vals| *x = vals);
        }
    }

    fn complexes(&mut self, m: &Meta, x: &mut [Complex<f64>]) {
        if let Some(v) = self.required(m) {
            let r = sequence(&v).and_then(|items| {
                if items.len() != x.len() {
                    return Err(format!(
                        "must have {} entries, got {}",
                        x.len(),
                        items.len()
                    ));
                }
                items
                    .iter()
                    .enumerate()
                    .map(|(i, p)| complex(p).map_err(|e| format!("[{i}] {e}")))
                    .collect::<Result<Vec<_>, _>>()
            });
            self.with(m, r, |vals| x.copy_from_slice(&vals));
        }
    }

    fn optional<T: Field + Default + Clone>(&mut self, m: &Meta, x: &mut Option<T>) {
        let Some(level) = self.levels.last() else {
            return;
        };
        let value = level.dict.get_item(m.name).ok().flatten();
        match value {
            None => {
                // Absent: keep the default; mark the key as known.
                if let Some(l) = self.levels.last_mut() {
                    l.seen.push(m.name.to_string());
                }
            }
            Some(v) if v.is_none() => {
                if let Some(l) = self.levels.last_mut() {
                    l.seen.push(m.name.to_string());
                }
                *x = None;
            }
            Some(_) => {
                let mut inner = x.take().unwrap_or_default();
                inner.accept(self, m);
                *x = Some(inner);
            }
        }
    }

    fn table<T: Config>(&mut self, m: &Meta, x: &mut T) {
        if m.name.is_empty() {
            x.visit(self);
            return;
        }
        let Some(v) = self.required(m) else {
            return;
        };
        let Ok(d) = v.cast::<PyDict>() else {
            self.fail(
                m,
                format!("must be a table (dict), got {} ({v})", type_name(&v)),
            );
            return;
        };
        self.levels.push(Level::new(d.clone()));
        self.within(m.name, |r| r.fields_of(x));
        self.levels.pop();
    }

    fn list<T: Config>(&mut self, m: &Meta, x: &mut Vec<T>) {
        let Some(v) = self.required(m) else {
            return;
        };
        let items = match sequence(&v) {
            Ok(items) => items,
            Err(e) => return self.fail(m, e),
        };
        let mut out = Vec::with_capacity(items.len().min(1024));
        for (i, item) in items.iter().enumerate() {
            let name = format!("{}[{i}]", m.name);
            let Ok(d) = item.cast::<PyDict>() else {
                let reason = format!("must be a table (dict), got {} ({item})", type_name(item));
                if self.error.is_none() {
                    self.error = Some(CoreConfigError::new(self.path.of(&name), reason));
                }
                return;
            };
            let mut t = T::default();
            self.levels.push(Level::item(d.clone()));
            self.within(&name, |r| r.fields_of(&mut t));
            self.levels.pop();
            out.push(t);
        }
        *x = out;
    }

    fn path(&mut self) -> Option<&mut Path> {
        Some(&mut self.path)
    }
}

/// A configuration as a nested dict of plain Python values.
pub(crate) fn to_dict<'py, T: Config>(py: Python<'py>, cfg: &T) -> PyResult<Bound<'py, PyDict>> {
    let root = PyDict::new(py);
    let mut w = Writer {
        py,
        levels: vec![root.clone()],
        error: None,
    };
    cfg.clone().visit(&mut w);
    match w.error {
        Some(e) => Err(e),
        None => Ok(root),
    }
}

struct Writer<'py> {
    py: Python<'py>,
    levels: Vec<Bound<'py, PyDict>>,
    error: Option<PyErr>,
}

impl<'py> Writer<'py> {
    fn put(&mut self, m: &Meta, v: impl IntoPyObject<'py>) {
        if let Some(d) = self.levels.last() {
            if let Err(e) = d.set_item(m.name, v) {
                self.error.get_or_insert(e);
            }
        }
    }
}

fn shaped<'py>(py: Python<'py>, x: &[f64], shape: Shape) -> PyResult<Bound<'py, PyAny>> {
    match shape {
        Shape::Matrix(_, c) => {
            let rows: Vec<Vec<f64>> = x.chunks(c).map(<[f64]>::to_vec).collect();
            Ok(PyList::new(py, rows)?.into_any())
        }
        _ => Ok(PyList::new(py, x)?.into_any()),
    }
}

impl<'py> Visitor for Writer<'py> {
    fn real(&mut self, m: &Meta, x: &mut f64) {
        self.put(m, *x);
    }
    fn integer(&mut self, m: &Meta, x: &mut u32) {
        self.put(m, *x);
    }
    fn flag(&mut self, m: &Meta, x: &mut bool) {
        self.put(m, *x);
    }
    fn choice(
        &mut self,
        m: &Meta,
        x: &mut usize,
        names: &'static [&'static str],
        _: &'static [&'static str],
    ) {
        self.put(m, names[*x]);
    }
    fn reals(&mut self, m: &Meta, x: &mut [f64], shape: Shape) {
        match shaped(self.py, x, shape) {
            Ok(v) => self.put(m, v),
            Err(e) => {
                self.error.get_or_insert(e);
            }
        }
    }
    fn real_list(&mut self, m: &Meta, x: &mut Vec<f64>) {
        self.reals(m, x, Shape::Vector);
    }
    fn complexes(&mut self, m: &Meta, x: &mut [Complex<f64>]) {
        let items: Vec<Bound<'py, PyComplex>> = x
            .iter()
            .map(|c| PyComplex::from_doubles(self.py, c.re, c.im))
            .collect();
        match PyList::new(self.py, items) {
            Ok(l) => self.put(m, l),
            Err(e) => {
                self.error.get_or_insert(e);
            }
        }
    }
    fn optional<T: Field + Default + Clone>(&mut self, m: &Meta, x: &mut Option<T>) {
        match x {
            Some(inner) => inner.accept(self, m),
            None => self.put(m, self.py.None()),
        }
    }
    fn table<T: Config>(&mut self, m: &Meta, x: &mut T) {
        if m.name.is_empty() {
            x.visit(self);
            return;
        }
        let d = PyDict::new(self.py);
        self.levels.push(d.clone());
        x.visit(self);
        self.levels.pop();
        self.put(m, d);
    }
    fn list<T: Config>(&mut self, m: &Meta, x: &mut Vec<T>) {
        let out = PyList::empty(self.py);
        for item in x.iter_mut() {
            let d = PyDict::new(self.py);
            self.levels.push(d.clone());
            item.visit(self);
            self.levels.pop();
            if let Err(e) = out.append(d) {
                self.error.get_or_insert(e);
            }
        }
        self.put(m, out);
    }
}

fn value_to_py<'py>(
    py: Python<'py>,
    v: &Value,
    shape: Option<Shape>,
) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        Value::None => py.None().into_bound(py),
        Value::Real(x) => x.into_pyobject(py)?.into_any(),
        Value::Integer(x) => x.into_pyobject(py)?.into_any(),
        Value::Flag(b) => PyBool::new(py, *b).to_owned().into_any(),
        Value::Text(s) => PyString::new(py, s).into_any(),
        Value::Reals(xs) => shaped(py, xs, shape.unwrap_or(Shape::Vector))?,
        Value::Complexes(cs) => PyList::new(
            py,
            cs.iter().map(|c| PyComplex::from_doubles(py, c.re, c.im)),
        )?
        .into_any(),
    })
}

/// The schema of `T` as dicts: path, kind, unit (per element for vectors), doc, default,
/// check ("> 0", "in [lo, hi]"), bounds, length limits, optional, choices.
pub(crate) fn schema_list<'py, T: Config>(py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
    let out = PyList::empty(py);
    for e in config::schema::<T>() {
        out.append(entry_dict(py, &e)?)?;
    }
    Ok(out)
}

fn entry_dict<'py>(py: Python<'py>, e: &Entry) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let (kind, shape) = match &e.kind {
        Kind::Real => ("real", None),
        Kind::Integer => ("integer", None),
        Kind::Flag => ("flag", None),
        Kind::Choice(names, docs) => {
            d.set_item("choices", names.to_vec())?;
            d.set_item("choice_docs", docs.to_vec())?;
            ("choice", None)
        }
        Kind::Reals(n, shape) => {
            d.set_item("size", *n)?;
            let s = match shape {
                Shape::Vector => "vector".to_string(),
                Shape::State => "state".to_string(),
                Shape::Matrix(r, c) => {
                    d.set_item("rows", *r)?;
                    d.set_item("cols", *c)?;
                    "matrix".to_string()
                }
            };
            d.set_item("shape", s)?;
            ("reals", Some(*shape))
        }
        Kind::RealList => ("list", None),
        Kind::Complexes(n) => {
            d.set_item("size", *n)?;
            ("complexes", None)
        }
        Kind::Table => ("table", None),
        Kind::List => ("tables", None),
    };
    d.set_item("path", &e.path)?;
    d.set_item("kind", kind)?;
    d.set_item("unit", e.meta.unit)?;
    d.set_item("doc", e.meta.doc())?;
    d.set_item("default", value_to_py(py, &e.default, shape)?)?;
    d.set_item("optional", e.optional)?;
    d.set_item("check", e.meta.check.describe())?;
    let (lo, hi) = e.meta.check.bounds();
    d.set_item("min", lo)?;
    d.set_item("max", hi)?;
    if e.meta.len != (0, 0) {
        d.set_item("len", (e.meta.len.0, e.meta.len.1))?;
    }
    Ok(d)
}
