//! `rotpen._core`: the thin pyo3 layer over `rotpen_core`. It converts and validates
//! arguments (a `ValueError` naming the argument), releases the GIL for long work and
//! holds no physics of its own.

// `!(x > 0.0)` is how validation rejects NaN along with the out-of-range values.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use numpy::{
    PyArray1, PyArray2, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn,
    PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyMemoryError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{
    PyBool, PyByteArray, PyBytes, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple,
};
use rotpen_core::plant::model::{
    out_of_range, ModelConstants, ANGLE_MAX, MODEL_CONSTANT_NAMES, RATE_MAX,
};
use rotpen_core::{Pendulum, State, NUM_PARAMS, PARAM_TABLE};

fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

pub(crate) fn memory_error(what: impl std::fmt::Display, bytes: usize) -> PyErr {
    PyMemoryError::new_err(format!("cannot allocate {bytes} bytes for {what}"))
}

/// An empty vector with room for `len` items, or a MemoryError naming `what` (never an
/// abort): every allocation sized by the caller's input goes through here.
pub(crate) fn try_with_capacity<T>(len: usize, what: &str) -> PyResult<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(len)
        .map_err(|_| memory_error(what, len.saturating_mul(std::mem::size_of::<T>())))?;
    Ok(v)
}

/// A vector of `len` zeros, or a MemoryError naming `what`.
pub(crate) fn try_zeros(len: usize, what: &str) -> PyResult<Vec<f64>> {
    let mut v = try_with_capacity(len, what)?;
    v.resize(len, 0.0);
    Ok(v)
}

/// A copy of `values`, or a MemoryError naming `what`.
pub(crate) fn try_copy(values: &[f64], what: &str) -> PyResult<Vec<f64>> {
    let mut v = try_with_capacity(values.len(), what)?;
    v.extend_from_slice(values);
    Ok(v)
}

/// A fresh, uninitialized C-contiguous float64 array; a MemoryError (not a panic) when numpy
/// cannot allocate it.
///
/// # Safety
/// The caller must write every element before Python code can read the array.
pub(crate) unsafe fn empty_array<'py>(
    py: Python<'py>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    use numpy::npyffi::{self, npy_intp, PY_ARRAY_API};
    use numpy::Element;
    let mut dims: Vec<npy_intp> = shape.iter().map(|&d| d as npy_intp).collect();
    if shape.iter().any(|&d| d > isize::MAX as usize) {
        return Err(memory_error("an array", usize::MAX));
    }
    // SAFETY: the numpy C API with a valid type object, dtype (reference stolen) and dims.
    unsafe {
        let ptr = PY_ARRAY_API.PyArray_NewFromDescr(
            py,
            npyffi::get_type_object(py, npyffi::NpyTypes::PyArray_Type),
            f64::get_dtype(py).into_dtype_ptr(),
            dims.len() as std::os::raw::c_int,
            dims.as_mut_ptr(),
            std::ptr::null_mut(),
            std::ptr::null_mut(),
            0,
            std::ptr::null_mut(),
        );
        Ok(Bound::from_owned_ptr_or_err(py, ptr)?.cast_into_unchecked())
    }
}

pub(crate) fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map_or_else(|_| "?".to_string(), |n| n.to_string())
}

/// numpy's dtype kind of an ndarray or numpy scalar (b'f', b'i', b'u', b'b', b'c', ...).
fn numpy_kind(obj: &Bound<'_, PyAny>) -> Option<u8> {
    if let Ok(a) = obj.cast::<PyUntypedArray>() {
        return Some(a.dtype().kind());
    }
    let dt = obj.getattr("dtype").ok()?;
    let kind = dt.getattr("kind").ok()?.extract::<String>().ok()?;
    kind.bytes().next()
}

const REAL_KINDS: &[u8] = b"fiu";

/// Most threads a call may ask for: the core's limit.
pub(crate) const MAX_THREADS: i64 = rotpen_core::parallel::MAX_THREADS as i64;

/// A real number: an int or float (not a bool), or a numpy real scalar or 0-d array. Strings,
/// bytes, bools and complex numbers are refused, not coerced: a ValueError naming `name`.
pub(crate) fn real(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    real_reason(obj).map_err(|reason| value_error(format!("{name} {reason}")))
}

/// [`real`] with the reason of a refusal ("must be a real number, got ...") as the error, for
/// callers that name the value themselves (a configuration field).
pub(crate) fn real_reason(obj: &Bound<'_, PyAny>) -> Result<f64, String> {
    if let Ok(f) = obj.cast::<PyFloat>() {
        return Ok(f.value());
    }
    if obj.is_instance_of::<PyBool>() {
        return Err(format!("must be a real number, got a bool ({obj})"));
    }
    if obj.is_instance_of::<PyInt>() {
        return obj
            .extract::<f64>()
            .map_err(|_| format!("= {obj} is out of the range of a float"));
    }
    match numpy_kind(obj) {
        Some(k) if REAL_KINDS.contains(&k) => {
            if let Ok(a) = obj.cast::<PyUntypedArray>() {
                if a.ndim() != 0 {
                    return Err(format!(
                        "must be a real number, got an array of shape {:?}",
                        a.shape()
                    ));
                }
            }
            obj.extract::<f64>()
                .map_err(|e| format!("must be a real number: {e}"))
        }
        Some(k) => Err(format!(
            "must be a real number, got a numpy value of kind '{}' ({})",
            k as char,
            type_name(obj)
        )),
        None => Err(format!("must be a real number, got {}", type_name(obj))),
    }
}

/// A finite real number (see [`real`]).
pub(crate) fn finite_real(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    scalar(real(obj, name)?, name)
}

/// An integer in lo..=hi: an int or numpy integer (not a bool, not a float such as 2.0).
pub(crate) fn integer(obj: &Bound<'_, PyAny>, name: &str, lo: i64, hi: i64) -> PyResult<i64> {
    let out_of_range = || value_error(format!("{name} must be in {lo}..={hi}, got {obj}"));
    let is_int = !obj.is_instance_of::<PyBool>()
        && (obj.is_instance_of::<PyInt>()
            || matches!(numpy_kind(obj), Some(b'i' | b'u'))
                && obj.cast::<PyUntypedArray>().is_err());
    if !is_int {
        return Err(value_error(format!(
            "{name} must be an integer, got {} ({obj})",
            type_name(obj)
        )));
    }
    match obj.extract::<i64>() {
        Ok(v) if (lo..=hi).contains(&v) => Ok(v),
        _ => Err(out_of_range()),
    }
}

/// True or False (a Python or numpy bool; not 0, 1 or a string).
pub(crate) fn boolean(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<bool> {
    if let Ok(b) = obj.cast::<PyBool>() {
        return Ok(b.is_true());
    }
    if numpy_kind(obj) == Some(b'b') && obj.cast::<PyUntypedArray>().is_err() {
        return obj.is_truthy();
    }
    Err(value_error(format!(
        "{name} must be True or False, got {} ({obj})",
        type_name(obj)
    )))
}

/// An array argument of real numbers as C-contiguous float64: the caller's array itself when
/// it already is one, else converted once. Lists and tuples of numbers are read item by item;
/// other objects go through `numpy.asarray`. Complex, bool, string and object arrays, `str`
/// and `bytes` are refused (ValueError naming `name`); numpy's MemoryError stays one.
pub(crate) enum RealArray<'py> {
    Numpy(PyReadonlyArrayDyn<'py, f64>),
    Owned(Vec<f64>, Vec<usize>),
}

impl RealArray<'_> {
    pub(crate) fn shape(&self) -> Vec<usize> {
        match self {
            Self::Numpy(a) => a.shape().to_vec(),
            Self::Owned(_, s) => s.clone(),
        }
    }

    pub(crate) fn as_slice(&self) -> &[f64] {
        match self {
            // C-contiguous by construction.
            Self::Numpy(a) => a.as_slice().unwrap_or(&[]),
            Self::Owned(v, _) => v,
        }
    }
}

fn readonly<'py>(
    a: &Bound<'py, PyArrayDyn<f64>>,
    name: &str,
) -> PyResult<PyReadonlyArrayDyn<'py, f64>> {
    a.try_readonly()
        .map_err(|e| value_error(format!("{name} cannot be read: {e}")))
}

/// A numpy array of a real dtype as C-contiguous float64 (numpy converts; MemoryError stays).
fn numpy_real<'py>(a: &Bound<'py, PyUntypedArray>, name: &str) -> PyResult<RealArray<'py>> {
    let kind = a.dtype().kind();
    if !REAL_KINDS.contains(&kind) {
        return Err(value_error(format!(
            "{name} must be an array of real numbers, got dtype {}",
            a.dtype()
        )));
    }
    if let Ok(f) = a.cast::<PyArrayDyn<f64>>() {
        if f.is_c_contiguous() {
            return Ok(RealArray::Numpy(readonly(f, name)?));
        }
    }
    let py = a.py();
    let kw = PyDict::new(py);
    kw.set_item("dtype", "float64")?;
    let conv = py
        .import("numpy")?
        .getattr("ascontiguousarray")?
        .call((a,), Some(&kw))?;
    let conv = conv
        .cast_into::<PyArrayDyn<f64>>()
        .map_err(|_| value_error(format!("{name} must be an array of real numbers")))?;
    Ok(RealArray::Numpy(readonly(&conv, name)?))
}

pub(crate) fn real_array<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<RealArray<'py>> {
    if let Ok(a) = obj.cast::<PyUntypedArray>() {
        return numpy_real(a, name);
    }
    if obj.is_instance_of::<PyString>()
        || obj.is_instance_of::<PyBytes>()
        || obj.is_instance_of::<PyByteArray>()
    {
        return Err(value_error(format!(
            "{name} must be an array of real numbers, got {}",
            type_name(obj)
        )));
    }
    // A flat list or tuple of numbers: read in place, each item checked.
    let items = if let Ok(l) = obj.cast::<PyList>() {
        Some(l.as_sequence().clone())
    } else {
        obj.cast::<PyTuple>().ok().map(|t| t.as_sequence().clone())
    };
    if let Some(seq) = items {
        let len = seq.len()?;
        let first_nested = len > 0 && {
            let f = seq.get_item(0)?;
            f.is_instance_of::<PyList>()
                || f.is_instance_of::<PyTuple>()
                || f.cast::<PyUntypedArray>().is_ok_and(|a| a.ndim() > 0)
        };
        if !first_nested {
            let mut v = try_with_capacity(len, name)?;
            for i in 0..len {
                v.push(real(&seq.get_item(i)?, &format!("{name}[{i}]"))?);
            }
            return Ok(RealArray::Owned(v, vec![len]));
        }
    }
    let py = obj.py();
    let arr = match py.import("numpy")?.getattr("asarray")?.call1((obj,)) {
        Ok(a) => a,
        Err(e) if e.is_instance_of::<PyMemoryError>(py) => return Err(e),
        Err(e) => {
            return Err(value_error(format!(
                "{name} must be an array of real numbers: {}",
                e.value(py)
            )))
        }
    };
    let arr = arr
        .cast_into::<PyUntypedArray>()
        .map_err(|_| value_error(format!("{name} must be an array of real numbers")))?;
    numpy_real(&arr, name)
}

/// Floats from a 1-D array or sequence of real numbers, with the argument named in errors.
pub(crate) fn floats(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    let a = real_array(obj, name)?;
    let shape = a.shape();
    if shape.len() != 1 {
        return Err(value_error(format!(
            "{name} must be 1-dimensional, got shape {shape:?}"
        )));
    }
    match a {
        RealArray::Owned(v, _) => Ok(v),
        RealArray::Numpy(arr) => try_copy(arr.as_slice().unwrap_or(&[]), name),
    }
}

fn finite(values: &[f64], name: &str) -> PyResult<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(value_error(format!(
            "{name}[{i}] = {} is not finite",
            values[i]
        ))),
        None => Ok(()),
    }
}

/// A finite vector of exactly N numbers. A tuple of N Python floats (what the blocks' hot
/// path passes) is read directly, skipping the general conversion; anything else goes
/// through `floats`, with the same checks.
pub(crate) fn fixed<const N: usize>(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<[f64; N]> {
    if let Ok(t) = obj.cast::<PyTuple>() {
        if t.len() == N {
            let mut arr = [0.0; N];
            if arr
                .iter_mut()
                .zip(t.iter())
                .all(|(a, item)| item.cast::<PyFloat>().map(|f| *a = f.value()).is_ok())
            {
                finite(&arr, name)?;
                return Ok(arr);
            }
        }
    }
    let v = floats(obj, name)?;
    let arr: [f64; N] = v
        .as_slice()
        .try_into()
        .map_err(|_| value_error(format!("{name} must have {N} entries, got {}", v.len())))?;
    finite(&arr, name)?;
    Ok(arr)
}

/// The message for a state component outside the model's valid range.
pub(crate) fn state_range_error(name: &str, i: usize, v: f64) -> PyErr {
    value_error(format!(
        "{name}[{i}] = {v:?} is outside the model's valid state range (|theta|, |alpha| <= \
         {ANGLE_MAX:e} rad, |theta_dot|, |alpha_dot| <= {RATE_MAX:e} rad/s)"
    ))
}

/// A state [theta, alpha, theta_dot, alpha_dot] within the model's valid range.
pub(crate) fn state(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<State> {
    let x = fixed::<4>(obj, name)?;
    if let Some(i) = out_of_range(&x) {
        return Err(state_range_error(name, i, x[i]));
    }
    Ok(State::from(x))
}

pub(crate) fn scalar(value: f64, name: &str) -> PyResult<f64> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(value_error(format!("{name} must be finite, got {value:?}")))
    }
}

/// A validated model from a `rotpen.Params` (its `values` tuple) or a sequence in table order.
pub(crate) fn pendulum(obj: &Bound<'_, PyAny>) -> PyResult<Pendulum> {
    let source = match obj.getattr("values") {
        Ok(v) if !v.is_callable() => v,
        _ => obj.clone(),
    };
    let v = floats(&source, "params")?;
    if v.len() != NUM_PARAMS {
        return Err(value_error(format!(
            "params must have {NUM_PARAMS} values in table order, got {}",
            v.len()
        )));
    }
    Pendulum::from_values(&v).map_err(|e| value_error(e.to_string()))
}

/// The parameter table: one dict per parameter, in the order `Params.values` uses, with its
/// physical range (`min`, `max`, `min_open`: min excluded) and that range as text.
#[pyfunction]
fn param_table(py: Python<'_>) -> PyResult<Bound<'_, PyList>> {
    let rows = PyList::empty(py);
    for p in PARAM_TABLE {
        let d = PyDict::new(py);
        d.set_item("name", p.name)?;
        d.set_item("unit", p.unit)?;
        d.set_item("description", p.description)?;
        d.set_item("paper", p.paper)?;
        d.set_item("table1", p.table1)?;
        d.set_item("constraint", format!("{:?}", p.constraint).to_lowercase())?;
        d.set_item("min", p.range.min)?;
        d.set_item("max", p.range.max)?;
        d.set_item("min_open", p.range.min_open)?;
        d.set_item("range", p.range.to_string())?;
        rows.append(d)?;
    }
    Ok(rows)
}

/// Raises ValueError naming the first invalid parameter.
#[pyfunction]
fn validate_params(params: &Bound<'_, PyAny>) -> PyResult<()> {
    pendulum(params).map(|_| ())
}

/// The model constants derived from `params` (`Pendulum`'s, computed in one place), by name
/// in the order the kernels use: a1, c1, h12, h22, gt, kv, br_eff, bp.
#[pyfunction]
fn model_constants<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let k: ModelConstants = *pendulum(params)?.constants();
    let d = PyDict::new(py);
    for (name, v) in MODEL_CONSTANT_NAMES.iter().zip(k.to_array()) {
        d.set_item(name, v)?;
    }
    Ok(d)
}

/// A result that must be finite, else a ValueError blaming the input voltage (the only
/// argument still unbounded once params and the state are in range).
fn finite_result(values: &[f64], u: f64, what: &str) -> PyResult<()> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(value_error(format!(
            "u = {u:?} V is too large: {what} is not finite"
        )))
    }
}

/// x_dot = f(x, u).
#[pyfunction]
fn derivatives<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyAny>,
    x: &Bound<'py, PyAny>,
    u: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let m = pendulum(params)?;
    let x = state(x, "x")?;
    let u = finite_real(u, "u")?;
    let f = m.derivatives(&x, u);
    finite_result(f.as_slice(), u, "f(x, u)")?;
    Ok(PyArray1::from_slice(py, f.as_slice()))
}

/// (A, B) = (df/dx, df/du) at (x, u); A is 4x4 and B is 4x1.
#[pyfunction]
fn jacobians<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyAny>,
    x: &Bound<'py, PyAny>,
    u: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyTuple>> {
    let m = pendulum(params)?;
    let x = state(x, "x")?;
    let u = finite_real(u, "u")?;
    let (a, b) = m.jacobians(&x, u);
    finite_result(a.as_slice(), u, "df/dx")?;
    let a_rows: Vec<Vec<f64>> = (0..4)
        .map(|i| (0..4).map(|j| a[(i, j)]).collect())
        .collect();
    let b_rows: Vec<Vec<f64>> = (0..4).map(|i| vec![b[i]]).collect();
    let a = PyArray2::from_vec2(py, &a_rows).map_err(|e| value_error(e.to_string()))?;
    let b = PyArray2::from_vec2(py, &b_rows).map_err(|e| value_error(e.to_string()))?;
    PyTuple::new(py, [a.into_any(), b.into_any()])
}

/// Total mechanical energy of the plant at x, in J.
#[pyfunction]
fn energy(params: &Bound<'_, PyAny>, x: &Bound<'_, PyAny>) -> PyResult<f64> {
    Ok(pendulum(params)?.energy(&state(x, "x")?))
}

/// Raises a ValueError naming `what` unless the `achieved` eigenvalues are the `requested`
/// poles within `POLE_TOL` (the core's check of every placed gain).
#[pyfunction]
fn check_poles(
    what: &str,
    achieved: Vec<nalgebra::Complex<f64>>,
    requested: Vec<nalgebra::Complex<f64>>,
) -> PyResult<()> {
    rotpen_core::control::design::check_poles(what, &achieved, &requested)
        .map_err(|e| value_error(e.0))
}

/// round(duration / dt) by the core's rule (half away from zero), the control ticks of a run:
/// a ValueError unless it is at least 1 and at most `MAX_STEPS`.
#[pyfunction]
fn control_steps(duration: f64, dt: f64) -> PyResult<u64> {
    let max = rotpen_core::sim::closed_loop::MAX_STEPS as f64;
    rotpen_core::sim::closed_loop::control_steps(duration, dt, max, "ticks per run")
        .map(|s| s as u64)
        .map_err(config::config_error)
}

mod batch;
mod blocks;
mod closed_loop;
mod config;
mod envs;
mod identify;
mod plant;
mod sweep;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(param_table, m)?)?;
    m.add_function(wrap_pyfunction!(validate_params, m)?)?;
    m.add_function(wrap_pyfunction!(derivatives, m)?)?;
    m.add_function(wrap_pyfunction!(jacobians, m)?)?;
    m.add_function(wrap_pyfunction!(energy, m)?)?;
    m.add_function(wrap_pyfunction!(model_constants, m)?)?;
    m.add_function(wrap_pyfunction!(check_poles, m)?)?;
    m.add_function(wrap_pyfunction!(control_steps, m)?)?;
    plant::register(m)?;
    batch::register(m)?;
    blocks::register(m)?;
    closed_loop::register(m)?;
    sweep::register(m)?;
    envs::register(m)?;
    identify::register(m)?;
    m.add("STATE_NAMES", rotpen_core::STATE_NAMES.to_vec())?;
    // The cap on a run's ticks, for the Python runners that allocate their own records.
    m.add("MAX_STEPS", rotpen_core::sim::closed_loop::MAX_STEPS)?;
    // The cap on RK4 substeps per control step (plant, estimators, batches).
    m.add("MAX_SUBSTEPS", rotpen_core::plant::MAX_SUBSTEPS)?;
    m.add("POLE_TOL", rotpen_core::control::design::POLE_TOL)?;
    m.add("DEFAULT_SUBSTEPS", rotpen_core::plant::DEFAULT_SUBSTEPS)?;
    // The one version (Cargo.toml's [workspace.package]): `rotpen.__version__` is this.
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
