//! System identification's native parts: df/dp, dk/dp and a simulation with forward
//! sensitivities (`rotpen_core::plant::sensitivity`), converted and checked here, run without the GIL.

use crate::{finite_real, fixed, floats, pendulum, state, try_zeros, value_error};
use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString, PyTuple};
use rotpen_core::plant::sensitivity::{
    self, Directions, SensitivityError, CONSTANT_NAMES, NUM_CONSTANTS,
};
use rotpen_core::{Params, NUM_PARAMS};

fn matrix<'py, const R: usize, const C: usize>(
    py: Python<'py>,
    m: &nalgebra::SMatrix<f64, R, C>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let rows: Vec<Vec<f64>> = (0..R)
        .map(|i| (0..C).map(|j| m[(i, j)]).collect())
        .collect();
    PyArray2::from_vec2(py, &rows).map_err(|e| value_error(e.to_string()))
}

/// df/dp at (x, u): 4 x NUM_PARAMS, one column per parameter in table order.
#[pyfunction]
fn param_jacobian<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyAny>,
    x: &Bound<'py, PyAny>,
    u: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let m = pendulum(params)?;
    let x = state(x, "x")?;
    let u = finite_real(u, "u")?;
    let j = m.param_jacobian(&x, u);
    if j.iter().any(|v| !v.is_finite()) {
        return Err(value_error(format!(
            "u = {u:?} V is too large: df/dp is not finite"
        )));
    }
    matrix(py, &j)
}

/// dk/dp: NUM_CONSTANTS x NUM_PARAMS, the constants the dynamics read (a1, c1, h12, h22, gt,
/// kv, br_eff, bp, fc_r, fc_p: `identifiable_constants`) by the parameters.
#[pyfunction]
fn constants_jacobian<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let m = pendulum(params)?;
    matrix(py, &sensitivity::constants_jacobian(m.params()))
}

/// The constants the dynamics read (the identifiable combinations of the parameters), by
/// name in the order of the rows of `constants_jacobian`.
#[pyfunction]
fn identifiable_constants<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let m = pendulum(params)?;
    let d = PyDict::new(py);
    for (name, v) in CONSTANT_NAMES.iter().zip(sensitivity::constants_of(&m)) {
        d.set_item(name, v)?;
    }
    Ok(d)
}

/// Names (parameters, or constants with `constants=True`) as indices, each checked.
fn directions(names: &Bound<'_, PyAny>, constants: bool) -> PyResult<Vec<usize>> {
    if names.is_instance_of::<PyString>() {
        return Err(value_error("free must be a list of names, not a string"));
    }
    let items: Vec<Bound<'_, PyAny>> = if let Ok(l) = names.cast::<PyList>() {
        l.iter().collect()
    } else if let Ok(t) = names.cast::<PyTuple>() {
        t.iter().collect()
    } else {
        return Err(value_error("free must be a list of names"));
    };
    let mut out = Vec::with_capacity(items.len());
    for item in items {
        let name: String = item
            .extract()
            .map_err(|_| value_error(format!("free: {item} is not a name")))?;
        let idx = if constants {
            CONSTANT_NAMES.iter().position(|n| *n == name)
        } else {
            Params::index_of(&name)
        };
        let Some(i) = idx else {
            let what = if constants {
                "model constant"
            } else {
                "parameter"
            };
            return Err(value_error(format!("free: {name:?} is not a {what}")));
        };
        if out.contains(&i) {
            return Err(value_error(format!("free: {name:?} is named twice")));
        }
        out.push(i);
    }
    Ok(out)
}

/// Simulates from x0 over the time stamps t with u[i] held on [t_i, t_{i+1}) (RK4, substeps
/// no longer than max_step) and returns (states (n, 4), sensitivities (n, 4, 4 + m)):
/// d x(t_i) / d [x0, free], `free` naming parameters (or the constants of
/// `identifiable_constants`, `constants=True`).
#[pyfunction]
#[pyo3(signature = (params, free, x0, t, u, max_step, constants = false))]
#[allow(clippy::too_many_arguments)]
fn simulate_sensitivities<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyAny>,
    free: &Bound<'py, PyAny>,
    x0: &Bound<'py, PyAny>,
    t: &Bound<'py, PyAny>,
    u: &Bound<'py, PyAny>,
    max_step: &Bound<'py, PyAny>,
    constants: bool,
) -> PyResult<Bound<'py, PyTuple>> {
    let m = pendulum(params)?;
    let idx = directions(free, constants)?;
    let x0 = fixed::<4>(x0, "x0")?;
    let t = floats(t, "t")?;
    let u = floats(u, "u")?;
    let max_step = finite_real(max_step, "max_step")?;
    let n = t.len();
    let ncol = 4 + idx.len();
    debug_assert!(ncol <= 4 + NUM_PARAMS.max(NUM_CONSTANTS));
    let mut states = try_zeros(n.saturating_mul(4), "the states")?;
    let mut sens = try_zeros(n.saturating_mul(4 * ncol), "the sensitivities")?;
    let dirs_owned = idx.clone();
    let result = py.detach(|| {
        let dirs = if constants {
            Directions::Constants(&dirs_owned)
        } else {
            Directions::Params(&dirs_owned)
        };
        sensitivity::simulate(&m, dirs, x0, &t, &u, max_step, &mut states, &mut sens)
    });
    match result {
        Ok(()) => {}
        Err(SensitivityError::Argument(msg)) => return Err(value_error(msg)),
        Err(e @ SensitivityError::Diverged { .. }) => return Err(value_error(e.to_string())),
    }
    let states = PyArray1::from_vec(py, states).reshape([n, 4])?;
    let sens = PyArray1::from_vec(py, sens).reshape([n, 4, ncol])?;
    PyTuple::new(py, [states.into_any(), sens.into_any()])
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(param_jacobian, m)?)?;
    m.add_function(wrap_pyfunction!(constants_jacobian, m)?)?;
    m.add_function(wrap_pyfunction!(identifiable_constants, m)?)?;
    m.add_function(wrap_pyfunction!(simulate_sensitivities, m)?)?;
    Ok(())
}
