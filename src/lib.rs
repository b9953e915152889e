//! `rotpen._core`: the thin pyo3 layer over `rotpen_core`. It converts and validates
//! arguments (a `ValueError` naming the argument), releases the GIL for long work and
//! holds no physics of its own.

// `!(x > 0.0)` is how validation rejects NaN along with the out-of-range values.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use rotpen_core::{Params, Pendulum, State, NUM_PARAMS, PARAM_TABLE};

fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

/// Floats from a 1-D numpy array or any sequence, with the argument named in errors.
pub(crate) fn floats(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    if let Ok(arr) = obj.cast::<PyArray1<f64>>() {
        return Ok(arr.readonly().as_array().to_vec());
    }
    if let Ok(arr) = obj.cast::<numpy::PyUntypedArray>() {
        if arr.ndim() != 1 {
            return Err(value_error(format!(
                "{name} must be 1-dimensional, got an array of shape {:?}",
                arr.shape()
            )));
        }
    }
    obj.extract::<Vec<f64>>()
        .map_err(|_| value_error(format!("{name} must be a 1-D sequence of numbers")))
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

/// A finite vector of exactly N numbers.
pub(crate) fn fixed<const N: usize>(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<[f64; N]> {
    let v = floats(obj, name)?;
    let arr: [f64; N] = v
        .as_slice()
        .try_into()
        .map_err(|_| value_error(format!("{name} must have {N} entries, got {}", v.len())))?;
    finite(&arr, name)?;
    Ok(arr)
}

pub(crate) fn state(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<State> {
    Ok(State::from(fixed::<4>(obj, name)?))
}

pub(crate) fn scalar(value: f64, name: &str) -> PyResult<f64> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(value_error(format!("{name} must be finite, got {value}")))
    }
}

/// A validated model from a `rotpen.Params` (its `values` tuple) or a sequence in table order.
pub(crate) fn pendulum(obj: &Bound<'_, PyAny>) -> PyResult<Pendulum> {
    let source = match obj.getattr("values") {
        Ok(v) if !v.is_callable() => v,
        _ => obj.clone(),
    };
    let v = floats(&source, "params")?;
    let arr: [f64; NUM_PARAMS] = v.as_slice().try_into().map_err(|_| {
        value_error(format!(
            "params must have {NUM_PARAMS} values in table order, got {}",
            v.len()
        ))
    })?;
    let p = Params::from_array(&arr).map_err(|e| value_error(e.to_string()))?;
    Pendulum::new(p).map_err(|e| value_error(e.to_string()))
}

/// The parameter table: one dict per parameter, in the order `Params.values` uses.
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
        rows.append(d)?;
    }
    Ok(rows)
}

/// Raises ValueError naming the first invalid parameter.
#[pyfunction]
fn validate_params(params: &Bound<'_, PyAny>) -> PyResult<()> {
    pendulum(params).map(|_| ())
}

#[pyfunction]
fn derivatives<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyAny>,
    x: &Bound<'py, PyAny>,
    u: f64,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let m = pendulum(params)?;
    let f = m.derivatives(&state(x, "x")?, scalar(u, "u")?);
    Ok(PyArray1::from_slice(py, f.as_slice()))
}

/// (A, B) = (df/dx, df/du) at (x, u); A is 4x4 and B is 4x1.
#[pyfunction]
fn jacobians<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyAny>,
    x: &Bound<'py, PyAny>,
    u: f64,
) -> PyResult<Bound<'py, PyTuple>> {
    let m = pendulum(params)?;
    let (a, b) = m.jacobians(&state(x, "x")?, scalar(u, "u")?);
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

mod batch;
mod closed_loop;
mod config;
mod envs;
mod plant;
mod sweep;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(param_table, m)?)?;
    m.add_function(wrap_pyfunction!(validate_params, m)?)?;
    m.add_function(wrap_pyfunction!(derivatives, m)?)?;
    m.add_function(wrap_pyfunction!(jacobians, m)?)?;
    m.add_function(wrap_pyfunction!(energy, m)?)?;
    plant::register(m)?;
    batch::register(m)?;
    closed_loop::register(m)?;
    sweep::register(m)?;
    envs::register(m)?;
    m.add("STATE_NAMES", rotpen_core::STATE_NAMES.to_vec())?;
    Ok(())
}
