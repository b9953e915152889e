//! `Plant`: the stateful single pendulum, and adaptive reference integration.

use crate::{pendulum, scalar, state, value_error};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1};
use pyo3::prelude::*;
use rotpen_core::integrate::{dopri5, Dopri5Options};
use rotpen_core::{Plant as CorePlant, State, StepError};

/// Inputs as a contiguous f64 slice, copied only when the caller's array is not one.
fn inputs(obj: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
    let v = if let Ok(arr) = obj.extract::<PyReadonlyArray1<'_, f64>>() {
        arr.as_array().to_vec()
    } else {
        crate::floats(obj, "u")?
    };
    Ok(v)
}

/// A refused step as a ValueError naming the argument (`at`: the step of a run).
fn step_error(e: StepError, at: Option<usize>) -> PyErr {
    match (e, at) {
        (StepError::BadInput(u), None) => value_error(format!("u must be finite, got {u}")),
        (StepError::BadInput(u), Some(i)) => value_error(format!("u[{i}] = {u} is not finite")),
        (StepError::BadStep(dt), _) => value_error(format!("dt must be finite and > 0, got {dt}")),
        (e, None) => value_error(e.to_string()),
        (e, Some(i)) => value_error(format!("step {i}: {e}")),
    }
}

/// The nonlinear plant, advanced one control step at a time by RK4 with the input held.
#[pyclass(module = "rotpen._core", name = "Plant")]
pub struct Plant {
    inner: CorePlant,
    x0: State,
    params: Py<PyAny>,
}

#[pymethods]
impl Plant {
    #[new]
    #[pyo3(signature = (params, x0 = None, substeps = 1))]
    fn new(
        params: Bound<'_, PyAny>,
        x0: Option<&Bound<'_, PyAny>>,
        substeps: i64,
    ) -> PyResult<Self> {
        let model = pendulum(&params)?;
        let x0 = match x0 {
            Some(x) => state(x, "x0")?,
            None => State::zeros(),
        };
        if !(1..=10_000).contains(&substeps) {
            return Err(value_error(format!(
                "substeps must be in 1..=10000, got {substeps}"
            )));
        }
        Ok(Self {
            inner: CorePlant::new(model, x0, substeps as u32),
            x0,
            params: params.unbind(),
        })
    }

    /// Holds `u` volts for `dt` seconds; returns the new state as a tuple
    /// (a tuple of floats is the cheapest return from a hot Python loop).
    fn step(&mut self, u: f64, dt: f64) -> PyResult<(f64, f64, f64, f64)> {
        match self.inner.step(u, dt) {
            Ok(x) => Ok((x[0], x[1], x[2], x[3])),
            Err(e) => Err(step_error(e, None)),
        }
    }

    /// Applies each input for `dt` in one Rust call (GIL released); returns the (n, 4) states
    /// after each step. On a bad input nothing is advanced.
    fn run<'py>(
        &mut self,
        py: Python<'py>,
        u: &Bound<'py, PyAny>,
        dt: f64,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        // A contiguous float64 array is read in place; anything else is converted once.
        let ro = u.extract::<PyReadonlyArray1<'_, f64>>().ok();
        let owned;
        let us: &[f64] = match ro.as_ref().and_then(|a| a.as_slice().ok()) {
            Some(s) => s,
            None => {
                owned = inputs(u)?;
                &owned
            }
        };
        // Reserved fallibly: an output too large for memory is a MemoryError, not an abort.
        let mut out: Vec<f64> = Vec::new();
        if out.try_reserve_exact(4 * us.len()).is_err() {
            return Err(pyo3::exceptions::PyMemoryError::new_err(format!(
                "cannot allocate the ({}, 4) trajectory",
                us.len()
            )));
        }
        out.resize(4 * us.len(), 0.0);
        let mut work = self.inner.clone();
        let result = py.detach(|| work.run_into(us, dt, &mut out));
        match result {
            Ok(_) => {
                self.inner = work;
                PyArray1::from_vec(py, out).reshape([us.len(), 4])
            }
            Err((i, e)) => Err(step_error(e, Some(i))),
        }
    }

    /// Current state [theta, alpha, theta_dot, alpha_dot] (a copy).
    #[getter]
    fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.state.as_slice())
    }

    #[setter(state)]
    fn set_state(&mut self, x: &Bound<'_, PyAny>) -> PyResult<()> {
        self.inner.state = state(x, "state")?;
        Ok(())
    }

    /// Simulated time in s.
    #[getter]
    fn t(&self) -> f64 {
        self.inner.t
    }

    #[getter]
    fn substeps(&self) -> u32 {
        self.inner.substeps
    }

    #[getter]
    fn params(&self, py: Python<'_>) -> Py<PyAny> {
        self.params.clone_ref(py)
    }

    /// Total mechanical energy of the current state, in J.
    fn energy(&self) -> f64 {
        self.inner.model.energy(&self.inner.state)
    }

    /// Back to `x0` (or the initial state) at t = 0.
    #[pyo3(signature = (x0 = None))]
    fn reset(&mut self, x0: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        if let Some(x) = x0 {
            self.x0 = state(x, "x0")?;
        }
        self.inner.reset(self.x0);
        Ok(())
    }

    fn __repr__(&self) -> String {
        let x = self.inner.state;
        format!(
            "Plant(t={}, state=[{}, {}, {}, {}], substeps={})",
            self.inner.t, x[0], x[1], x[2], x[3], self.inner.substeps
        )
    }
}

/// Adaptive Dormand-Prince 5(4) reference: the state at each time of `t_eval` (increasing,
/// from 0) with the input `u` held constant. For accuracy checks, not for speed.
#[pyfunction]
#[pyo3(signature = (params, x0, t_eval, u = 0.0, rtol = 1e-10, atol = 1e-12))]
fn integrate_adaptive<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyAny>,
    x0: &Bound<'py, PyAny>,
    t_eval: &Bound<'py, PyAny>,
    u: f64,
    rtol: f64,
    atol: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let m = pendulum(params)?;
    let x0 = state(x0, "x0")?;
    let u = scalar(u, "u")?;
    let ts = crate::floats(t_eval, "t_eval")?;
    if ts.iter().any(|t| !t.is_finite() || *t < 0.0) || ts.windows(2).any(|w| w[1] < w[0]) {
        return Err(value_error(
            "t_eval must be finite, >= 0 and non-decreasing",
        ));
    }
    if !(rtol > 0.0 && atol > 0.0) {
        return Err(value_error("rtol and atol must be > 0"));
    }
    let opts = Dopri5Options {
        rtol,
        atol,
        ..Default::default()
    };
    let out = py.detach(|| -> Result<Vec<f64>, String> {
        let mut x = x0;
        let mut t = 0.0;
        let mut out = Vec::with_capacity(4 * ts.len());
        for &te in &ts {
            x = dopri5(|_, y| m.derivatives(y, u), t, &x, te, &opts)
                .map_err(|e| e.to_string())?
                .0;
            t = te;
            out.extend_from_slice(x.as_slice());
        }
        Ok(out)
    });
    let out = out.map_err(value_error)?;
    PyArray1::from_vec(py, out).reshape([ts.len(), 4])
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Plant>()?;
    m.add_function(wrap_pyfunction!(integrate_adaptive, m)?)?;
    Ok(())
}
