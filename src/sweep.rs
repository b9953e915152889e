//! The batch closed loop of `rotpen.sweep`: many cases in one call, run in parallel with the
//! GIL released, each returned as a dict shaped like `rotpen.metrics.compute` (without the
//! requirements, which Python derives).

use crate::closed_loop::loop_config;
use crate::pendulum;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString, PyTuple};
use rotpen_core::sweep::{run_cases, Case, Summary};

const STATES: [&str; 4] = ["theta", "alpha", "theta_dot", "alpha_dot"];

fn case_of(item: &Bound<'_, PyAny>) -> PyResult<Case> {
    if let Ok(s) = item.cast::<PyString>() {
        return Ok(Err(s.to_str()?.to_string()));
    }
    let t = item.cast::<PyTuple>().map_err(|_| {
        crate::value_error(
            "each case must be a (params, loop config dict) tuple or a reason string",
        )
    })?;
    if t.len() != 2 {
        return Err(crate::value_error(
            "each case must be a (params, loop config dict) tuple",
        ));
    }
    let model = match pendulum(&t.get_item(0)?) {
        Ok(m) => m,
        Err(e) => return Ok(Err(format!("params: {}", e.value(item.py())))),
    };
    let d = t.get_item(1)?;
    let d = d
        .cast::<PyDict>()
        .map_err(|_| crate::value_error("a case's loop config must be a dict"))?;
    Ok(match loop_config(d) {
        Ok(cfg) => Ok((model, cfg)),
        Err(e) => Err(e.value(item.py()).to_string()),
    })
}

fn summary_dict<'py>(py: Python<'py>, s: &Summary) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("invalid", s.invalid.clone())?;
    if s.invalid.is_some() {
        return Ok(d);
    }
    d.set_item("steps", s.steps)?;
    d.set_item("error", s.error.clone())?;
    d.set_item("reference_finished", s.reference_finished)?;
    d.set_item("max_abs_u", s.max_abs_u)?;
    if let Some(caught) = s.caught {
        d.set_item("caught", caught)?;
        d.set_item("catch_time", s.catch_time)?;
        d.set_item("lost_after_catch", s.lost_after_catch)?;
        if let Some(c) = s.catches {
            d.set_item("catches", c)?;
        }
    }
    d.set_item("max_abs_alpha_deg", s.max_abs_alpha_deg)?;
    d.set_item("max_abs_u_balance", s.max_abs_u_balance)?;
    d.set_item("upright_throughout", s.upright_throughout)?;
    if s.has_controller {
        let wps = PyList::empty(py);
        for (i, w) in s.waypoints.iter().enumerate() {
            let wd = PyDict::new(py);
            wd.set_item("index", i)?;
            wd.set_item("waypoint_deg", w.waypoint_deg)?;
            wd.set_item("started", w.started)?;
            wd.set_item("reached", w.reached)?;
            if w.started.is_some() {
                wd.set_item("step_deg", w.step_deg)?;
                wd.set_item("overshoot", w.overshoot)?;
                wd.set_item("settling_time", w.settling_time)?;
            }
            wps.append(wd)?;
        }
        let reached =
            s.waypoints.iter().filter(|w| w.reached).count() + usize::from(s.reference_finished);
        d.set_item("waypoints", wps)?;
        d.set_item("waypoints_reached", reached)?;
    }
    if let Some(rms) = s.estimator_rms_after_1s {
        let r = PyDict::new(py);
        for (n, v) in STATES.iter().zip(rms) {
            r.set_item(*n, v)?;
        }
        d.set_item("estimator_rms_after_1s", r)?;
        d.set_item("estimator_converged_1e-3_at", s.estimator_converged_at)?;
        d.set_item("estimator_warnings", s.estimator_warnings)?;
    }
    d.set_item("final_state", s.final_state.to_vec())?;
    Ok(d)
}

/// Runs many closed-loop cases in parallel in Rust (GIL released), each reduced to its
/// metrics while it runs. `cases`: a list of (params, loop config dict) tuples, or of strings
/// (a case already known to be invalid, with its reason). A case whose parameters or
/// configuration are rejected becomes {"invalid": reason}; the others never fail the call.
/// `threads`: 0 = all cores.
#[pyfunction]
#[pyo3(signature = (cases, threads = 0))]
fn run_sweep_batch<'py>(
    py: Python<'py>,
    cases: &Bound<'py, PyAny>,
    threads: usize,
) -> PyResult<Bound<'py, PyList>> {
    let cases: Vec<Case> = cases
        .try_iter()?
        .map(|item| case_of(&item?))
        .collect::<PyResult<_>>()?;
    let summaries = py
        .detach(move || run_cases(&cases, threads))
        .map_err(crate::value_error)?;
    let out = PyList::empty(py);
    for s in &summaries {
        out.append(summary_dict(py, s)?)?;
    }
    Ok(out)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(run_sweep_batch, m)?)?;
    Ok(())
}
