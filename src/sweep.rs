//! The batch closed loop of `rotpen.sweep`: many cases in one call, built and run in parallel
//! with the GIL released, each scored by the core's metrics while it runs. Cases come either
//! in bulk (one base configuration, a (N, NUM_PARAMS) parameter array and per-field arrays of values:
//! nothing per case crosses from Python) or one configuration dict each. The result is
//! columnar: one list per metric, the metric names flattened (`waypoints[0].overshoot`).

use crate::batch::available_kernel;
use crate::config::{config_error, from_dict};
use crate::MAX_THREADS;
use crate::{pendulum, value_error};
use numpy::{PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString, PyTuple};
use rotpen_core::config::{set_path, validate};
use rotpen_core::parallel::Threads;
use rotpen_core::sim::closed_loop::LoopConfig;
use rotpen_core::sim::metrics::{Leaf, Summary};
use rotpen_core::sim::sweep::{run_each, Case, Engine};
use rotpen_core::{Pendulum, NUM_PARAMS};

/// Summaries as columns: ({name: values}, {name: "number" | "flag" | "text"}), numbers as a
/// float64 array (NaN where missing), flags and texts as lists (None where missing), in the
/// order names first appear. A column's kind does not depend on which cases it holds.
fn columns<'py>(py: Python<'py>, summaries: &[Summary]) -> PyResult<Bound<'py, PyTuple>> {
    let flat: Vec<Vec<(String, Leaf)>> = summaries.iter().map(|s| s.to_node().flatten()).collect();
    let mut order: Vec<(String, &'static str)> = Vec::new();
    let mut index = std::collections::HashMap::new();
    for row in &flat {
        for (k, leaf) in row {
            if !index.contains_key(k) {
                index.insert(k.clone(), order.len());
                order.push((k.clone(), leaf.kind()));
            }
        }
    }
    let n = summaries.len();
    let mut numbers: Vec<Option<Vec<f64>>> = order
        .iter()
        .map(|(_, k)| (*k == "number").then(|| vec![f64::NAN; n]))
        .collect();
    let objects: Vec<Option<Bound<'py, PyList>>> = order
        .iter()
        .map(|(_, k)| {
            if *k == "number" {
                Ok(None)
            } else {
                PyList::new(py, (0..n).map(|_| py.None())).map(Some)
            }
        })
        .collect::<PyResult<_>>()?;
    for (i, row) in flat.iter().enumerate() {
        for (k, leaf) in row {
            let c = index[k];
            match leaf {
                Leaf::Number(Some(x)) => {
                    if let Some(col) = numbers[c].as_mut() {
                        col[i] = *x;
                    }
                }
                Leaf::Flag(Some(b)) => {
                    if let Some(col) = &objects[c] {
                        col.set_item(i, *b)?;
                    }
                }
                Leaf::Text(Some(s)) => {
                    if let Some(col) = &objects[c] {
                        col.set_item(i, PyString::new(py, s))?;
                    }
                }
                _ => {}
            }
        }
    }
    let cols = PyDict::new(py);
    let kinds = PyDict::new(py);
    for (c, (name, kind)) in order.iter().enumerate() {
        match numbers[c].take() {
            Some(v) => cols.set_item(name, numpy::PyArray1::from_vec(py, v))?,
            None => cols.set_item(name, &objects[c])?,
        }
        kinds.set_item(name, *kind)?;
    }
    PyTuple::new(py, [cols.into_any(), kinds.into_any()])
}

/// The threads of a call: `threads` (0: one per core) on the core's one pool, whose workers
/// stay up between calls (a sweep calls the core once per chunk).
fn threads_arg(threads: usize) -> PyResult<Threads> {
    if threads > MAX_THREADS as usize {
        return Err(value_error(format!(
            "threads must be at most {MAX_THREADS} (0 = all cores), got {threads}"
        )));
    }
    Threads::new((threads != 0).then_some(threads))
        .map_err(|e| value_error(format!("threads: {e}")))
}

/// The engine of `kernel=`: None (the lanes of the fastest kernel this CPU runs), "scalar"
/// (one case at a time: the reference loop), or a lane kernel by name.
fn engine_arg(kernel: Option<&str>) -> PyResult<Engine> {
    let Some(name) = kernel else {
        return Ok(Engine::default());
    };
    if name == "scalar" {
        return Ok(Engine::Scalar);
    }
    Ok(Engine::Lanes(available_kernel(name, "None, \"scalar\"")?))
}

/// A model from one row of NUM_PARAMS parameters (the reason why not, as a case's `invalid`).
fn model_of(row: &[f64], what: &str) -> Result<Pendulum, String> {
    Pendulum::from_values(row)
        .map_err(|e| format!("{what}.{}: {} (got {})", e.name, e.reason, e.value))
}

fn params_rows<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<PyReadonlyArray2<'py, f64>> {
    let np = obj.py().import("numpy")?;
    let arr = np
        .call_method1("ascontiguousarray", (obj, "float64"))
        .map_err(|e| {
            value_error(format!(
                "{name} must be an (N, {NUM_PARAMS}) array of numbers: {e}"
            ))
        })?;
    let arr = if arr.getattr("ndim")?.extract::<usize>()? == 1 {
        arr.call_method1("reshape", ((1, NUM_PARAMS as i64),))?
    } else {
        arr
    };
    let a = arr
        .extract::<PyReadonlyArray2<'py, f64>>()
        .map_err(|_| value_error(format!("{name} must be an (N, {NUM_PARAMS}) array")))?;
    if a.shape()[1] != NUM_PARAMS {
        return Err(value_error(format!(
            "{name} must have {NUM_PARAMS} columns (table order), got shape {:?}",
            a.shape()
        )));
    }
    Ok(a)
}

/// Runs N cases of one base configuration in parallel, built in Rust. `params`: (N, NUM_PARAMS)
/// plant parameters in table order (a row that fails validation makes that case invalid);
/// `design_params`: None (each case designs on its own plant), one row (every case designs on
/// it: the nominal design), or (N, NUM_PARAMS); `overrides`: {field path: values}, values of shape
/// (N,) or (N, k) for a vector field (paths as `set_path`: `swing_up.mu`, `plant.x0[1]`).
/// `kernel`: the lanes the cases run in (see `engine_arg`; the metrics do not depend on it).
/// Returns the metrics as columns.
#[pyfunction]
#[pyo3(signature = (base, params, design_params = None, overrides = None, threads = 0, kernel = None))]
fn run_sweep<'py>(
    py: Python<'py>,
    base: &Bound<'py, PyAny>,
    params: &Bound<'py, PyAny>,
    design_params: Option<&Bound<'py, PyAny>>,
    overrides: Option<&Bound<'py, PyDict>>,
    threads: usize,
    kernel: Option<&str>,
) -> PyResult<Bound<'py, PyTuple>> {
    let engine = engine_arg(kernel)?;
    let base: LoopConfig = from_dict(base)?;
    let p = params_rows(params, "params")?;
    let n = p.shape()[0];
    let prow = p.as_slice().map_err(|e| value_error(e.to_string()))?;
    let d = match design_params {
        Some(d) if !d.is_none() => Some(params_rows(d, "design_params")?),
        _ => None,
    };
    let drows = match &d {
        Some(a) if a.shape()[0] == 1 || a.shape()[0] == n => Some((
            a.as_slice().map_err(|e| value_error(e.to_string()))?,
            a.shape()[0],
        )),
        Some(a) => {
            return Err(value_error(format!(
                "design_params must have 1 or N = {n} rows, got {}",
                a.shape()[0]
            )))
        }
        None => None,
    };
    // Each override as (path, values row-major, values per case).
    let mut ov: Vec<(String, Vec<f64>, usize)> = Vec::new();
    if let Some(o) = overrides {
        for (k, v) in o.iter() {
            let path: String = k
                .extract()
                .map_err(|_| value_error("overrides keys must be field paths (strings)"))?;
            let np = py.import("numpy")?;
            let arr = np
                .call_method1("ascontiguousarray", (&v, "float64"))
                .map_err(|e| value_error(format!("overrides[{path:?}] must be numbers: {e}")))?;
            let shape: Vec<usize> = arr.getattr("shape")?.extract()?;
            let per = match shape.as_slice() {
                [m] if *m == n => 1,
                [m, k] if *m == n => *k,
                s => {
                    return Err(value_error(format!(
                        "overrides[{path:?}] must have shape ({n},) or ({n}, k), got {s:?}"
                    )))
                }
            };
            let flat: Vec<f64> = arr.call_method0("ravel")?.extract()?;
            // Refuse a path the base cannot take before anything runs.
            let mut probe = base.clone();
            set_path(&mut probe, &path, &flat[..per.min(flat.len())]).map_err(config_error)?;
            ov.push((path, flat, per));
        }
    }
    let threads = threads_arg(threads)?;
    let summaries: Vec<Summary> = py.detach(|| {
        run_each(
            threads,
            n,
            |i| build_case(&base, prow, drows, &ov, i),
            engine,
        )
    });
    columns(py, &summaries)
}

fn build_case(
    base: &LoopConfig,
    prow: &[f64],
    drows: Option<(&[f64], usize)>,
    ov: &[(String, Vec<f64>, usize)],
    i: usize,
) -> Case {
    let plant = model_of(&prow[i * NUM_PARAMS..(i + 1) * NUM_PARAMS], "params")?;
    let design = match drows {
        None => plant,
        Some((rows, m)) => {
            let j = if m == 1 { 0 } else { i };
            model_of(&rows[j * NUM_PARAMS..(j + 1) * NUM_PARAMS], "design_params")?
        }
    };
    let mut cfg = base.clone();
    for (path, vals, per) in ov {
        set_path(&mut cfg, path, &vals[i * per..(i + 1) * per]).map_err(|e| e.to_string())?;
    }
    validate(&cfg).map_err(|e| e.to_string())?;
    Ok((plant, design, cfg))
}

fn case_of(item: &Bound<'_, PyAny>) -> PyResult<Case> {
    if let Ok(s) = item.cast::<PyString>() {
        return Ok(Err(s.to_cow()?.into_owned()));
    }
    let t = item.cast::<PyTuple>().map_err(|_| {
        value_error(
            "each case must be a (params, design_params, config dict) tuple or a reason string",
        )
    })?;
    if t.len() != 3 {
        return Err(value_error(
            "each case must be a (params, design_params, config dict) tuple",
        ));
    }
    let py = item.py();
    let plant = match pendulum(&t.get_item(0)?) {
        Ok(m) => m,
        Err(e) => return Ok(Err(format!("params: {}", e.value(py)))),
    };
    let d = t.get_item(1)?;
    let design = if d.is_none() {
        plant
    } else {
        match pendulum(&d) {
            Ok(m) => m,
            Err(e) => return Ok(Err(format!("design_params: {}", e.value(py)))),
        }
    };
    Ok(match from_dict::<LoopConfig>(&t.get_item(2)?) {
        Ok(cfg) => Ok((plant, design, cfg)),
        Err(e) => Err(e.value(py).to_string()),
    })
}

/// Runs cases given one configuration each: a list of (params, design_params or None,
/// config dict) tuples, or of strings (a case already known to be invalid, with its reason).
/// A case whose parameters or configuration are refused has only its `invalid` reason; the
/// others never fail the call. Returns the metrics as columns. `threads`: 0 = all cores;
/// `kernel`: as for `run_sweep`.
#[pyfunction]
#[pyo3(signature = (cases, threads = 0, kernel = None))]
fn run_cases<'py>(
    py: Python<'py>,
    cases: &Bound<'py, PyAny>,
    threads: usize,
    kernel: Option<&str>,
) -> PyResult<Bound<'py, PyTuple>> {
    let engine = engine_arg(kernel)?;
    let cases: Vec<Case> = cases
        .try_iter()?
        .map(|item| case_of(&item?))
        .collect::<PyResult<_>>()?;
    let threads = threads_arg(threads)?;
    let summaries: Vec<Summary> =
        py.detach(|| run_each(threads, cases.len(), |i| &cases[i], engine));
    columns(py, &summaries)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(run_sweep, m)?)?;
    m.add_function(wrap_pyfunction!(run_cases, m)?)?;
    Ok(())
}
