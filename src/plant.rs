//! `Plant`: the stateful single pendulum, and adaptive reference integration.

use crate::{
    boolean, empty_array, finite_real, floats, integer, pendulum, real, real_array, state,
    value_error,
};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyTuple};
use rotpen_core::plant::integrate::{dopri5, Dopri5Options};
use rotpen_core::plant::scalar::check_step;
use rotpen_core::plant::DEFAULT_SUBSTEPS;
use rotpen_core::{Plant as CorePlant, State, StepError};

/// Most RK4 substeps per step a `Plant` or `BatchPlant` takes: the core's.
pub(crate) const MAX_SUBSTEPS: i64 = rotpen_core::plant::MAX_SUBSTEPS as i64;

/// A refused step as a ValueError naming the argument (`at`: the step of a run).
fn step_error(e: StepError, u: f64, dt: f64, at: Option<usize>) -> PyErr {
    match (e, at) {
        (StepError::BadInput(u), None) => value_error(format!("u must be finite, got {u:?}")),
        (StepError::BadInput(u), Some(i)) => value_error(format!("u[{i}] = {u:?} is not finite")),
        (StepError::BadStep(dt), _) => {
            value_error(format!("dt must be finite and > 0, got {dt:?}"))
        }
        (e @ StepError::TooLong { .. }, _) => value_error(format!("dt, substeps: {e}")),
        (e, None) => value_error(format!(
            "{e} (u = {u:?} V, dt = {dt:?} s); nothing was advanced"
        )),
        (e, Some(i)) => value_error(format!(
            "step {i}: {e} (u[{i}] = {u:?} V, dt = {dt:?} s); nothing was advanced"
        )),
    }
}

/// The nonlinear rotary pendulum, advanced one control step at a time by RK4 with the input
/// held over the step (zero-order hold).
///
/// The state is [theta, alpha, theta_dot, alpha_dot]: the arm angle and the pendulum angle
/// in rad (alpha = 0 upright, pi hanging), and their rates in rad/s.
///
/// Arguments:
///     params: a rotpen.Params (or its NUM_PARAMS values in table order).
///     x0: the initial state (default zeros: upright at rest); `reset()` returns to it.
///     substeps: RK4 steps per control step, 1..=10000; each covers dt / substeps.
///     saturate: clamp the input voltage to [-V_max, V_max] before it reaches the motor.
///         Off by default: the voltage is applied as given, not clamped to params.V_max.
///
/// Refused, with a ValueError naming the argument (the plant is left as it was): a state
/// outside the model's valid range (|angles| <= 1e6 rad, |rates| <= 1e4 rad/s), a
/// non-finite input or dt, and a substep dt / substeps above the model's RK4 stability limit
/// `h_max` (about 0.22 s for the paper's parameters; use more substeps). A step whose result
/// leaves the valid range has diverged and is refused too.
#[pyclass(module = "rotpen._core", name = "Plant")]
pub struct Plant {
    inner: CorePlant,
    x0: State,
    params: Py<PyAny>,
}

#[pymethods]
impl Plant {
    #[new]
    #[pyo3(signature = (params, x0 = None, substeps = None, saturate = None),
           text_signature = "(params, x0=None, substeps=2, saturate=False)")]
    fn new(
        params: Bound<'_, PyAny>,
        x0: Option<&Bound<'_, PyAny>>,
        substeps: Option<&Bound<'_, PyAny>>,
        saturate: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let model = pendulum(&params)?;
        let x0 = match x0 {
            Some(x) if !x.is_none() => state(x, "x0")?,
            _ => State::zeros(),
        };
        let substeps = match substeps {
            Some(s) => integer(s, "substeps", 1, MAX_SUBSTEPS)? as u32,
            None => DEFAULT_SUBSTEPS,
        };
        let mut inner = CorePlant::new(model, x0, substeps);
        if let Some(s) = saturate {
            inner.saturate = boolean(s, "saturate")?;
        }
        Ok(Self {
            inner,
            x0,
            params: params.unbind(),
        })
    }

    /// Holds `u` volts (clamped to +-V_max only with saturate=True) for `dt` seconds; returns
    /// the new state as a tuple (a tuple of floats is the cheapest return from a hot Python
    /// loop). On a refused step nothing changes.
    fn step(
        &mut self,
        u: &Bound<'_, PyAny>,
        dt: &Bound<'_, PyAny>,
    ) -> PyResult<(f64, f64, f64, f64)> {
        let u = real(u, "u")?;
        let dt = real(dt, "dt")?;
        match self.inner.step(u, dt) {
            Ok(x) => Ok((x[0], x[1], x[2], x[3])),
            Err(e) => Err(step_error(e, u, dt, None)),
        }
    }

    /// Applies each input u[k] (volts) for `dt` in one Rust call (GIL released); returns the
    /// (n, 4) states after each step. On a bad input or a divergence nothing is advanced.
    fn run<'py>(
        &mut self,
        py: Python<'py>,
        u: &Bound<'py, PyAny>,
        dt: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let dt = real(dt, "dt")?;
        check_step(&self.inner.model, dt, self.inner.substeps)
            .map_err(|e| step_error(e, 0.0, dt, None))?;
        // An array's length is known before it is converted: allocate the (larger) output
        // first, so an input far too long fails fast with a MemoryError, never an abort.
        // numpy's uninitialized allocation: the run writes every row before it is returned
        // (it is dropped unseen on an error), so the trajectory is not zeroed first.
        let mut out = None;
        if let Ok(a) = u.cast::<PyUntypedArray>() {
            if a.ndim() != 1 {
                return Err(value_error(format!(
                    "u must be 1-dimensional, got an array of shape {:?}",
                    a.shape()
                )));
            }
            // SAFETY: see above.
            out = Some(unsafe { empty_array(py, &[a.len(), 4])? });
        }
        let ua = real_array(u, "u")?;
        let shape = ua.shape();
        if shape.len() != 1 {
            return Err(value_error(format!(
                "u must be 1-dimensional, got shape {shape:?}"
            )));
        }
        let us = ua.as_slice();
        let out = match out {
            Some(o) => o,
            // SAFETY: see above.
            None => unsafe { empty_array(py, &[us.len(), 4])? },
        };
        // SAFETY: a fresh C-contiguous array of 4 n values that nothing else references.
        let rows = unsafe { out.as_slice_mut() }.map_err(|e| value_error(e.to_string()))?;
        let mut work = self.inner.clone();
        let result = py.detach(|| work.run_into(us, dt, rows));
        match result {
            Ok(_) => {
                self.inner = work;
                out.cast_into::<PyArray2<f64>>()
                    .map_err(|e| value_error(e.to_string()))
            }
            Err((i, e)) => Err(step_error(
                e,
                us.get(i).copied().unwrap_or(0.0),
                dt,
                Some(i),
            )),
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

    /// RK4 substeps per control step.
    #[getter]
    fn substeps(&self) -> u32 {
        self.inner.substeps
    }

    /// Whether the input is clamped to [-V_max, V_max].
    #[getter]
    fn saturate(&self) -> bool {
        self.inner.saturate
    }

    /// The largest RK4 substep dt / substeps this plant accepts, in s (its model's stability
    /// limit).
    #[getter]
    fn h_max(&self) -> f64 {
        self.inner.model.h_max()
    }

    #[getter]
    fn params(&self, py: Python<'_>) -> Py<PyAny> {
        self.params.clone_ref(py)
    }

    /// Total mechanical energy of the current state, in J.
    fn energy(&self) -> f64 {
        self.inner.model.energy(&self.inner.state)
    }

    /// Back to `x0` (which becomes the initial state) or the initial state, at t = 0.
    #[pyo3(signature = (x0 = None))]
    fn reset(&mut self, x0: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        if let Some(x) = x0.filter(|x| !x.is_none()) {
            self.x0 = state(x, "x0")?;
        }
        self.inner.reset(self.x0);
        Ok(())
    }

    /// Pickles (and deep-copies) as `Plant(params, x0, substeps, saturate)` with its state
    /// and time restored, each checked as `state` and a step would check them.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let (py, b) = (slf.py(), slf.borrow());
        let x0: Vec<f64> = b.x0.as_slice().to_vec();
        let args = PyTuple::new(
            py,
            [
                b.params.clone_ref(py).into_bound(py),
                x0.into_pyobject(py)?.into_any(),
                b.inner.substeps.into_pyobject(py)?.into_any(),
                PyBool::new(py, b.inner.saturate).to_owned().into_any(),
            ],
        )?;
        let mut state: Vec<f64> = b.inner.state.as_slice().to_vec();
        state.push(b.inner.t);
        PyTuple::new(
            py,
            [
                slf.get_type().into_any(),
                args.into_any(),
                state.into_pyobject(py)?.into_any(),
            ],
        )
    }

    /// Restores [theta, alpha, theta_dot, alpha_dot, t] (what `__reduce__` gives).
    fn __setstate__(&mut self, s: &Bound<'_, PyAny>) -> PyResult<()> {
        let v = floats(s, "state")?;
        let [a, b, c, d, t]: [f64; 5] = v.as_slice().try_into().map_err(|_| {
            value_error(format!(
                "state must have 5 entries (the state and t), got {}",
                v.len()
            ))
        })?;
        let x = [a, b, c, d];
        if let Some(i) = rotpen_core::plant::model::out_of_range(&x) {
            return Err(crate::state_range_error("state", i, x[i]));
        }
        if !(t >= 0.0 && t.is_finite()) {
            return Err(value_error(format!(
                "state[4] (the time t) must be finite and >= 0 s, got {t}"
            )));
        }
        self.inner.state = State::from(x);
        self.inner.t = t;
        Ok(())
    }

    fn __repr__(&self) -> String {
        let x = self.inner.state;
        format!(
            "Plant(t={}, state=[{}, {}, {}, {}], substeps={}, saturate={})",
            self.inner.t,
            x[0],
            x[1],
            x[2],
            x[3],
            self.inner.substeps,
            if self.inner.saturate { "True" } else { "False" }
        )
    }
}

/// Adaptive Dormand-Prince 5(4) reference: the state at each time of `t_eval` (increasing,
/// from 0) with the input `u` held constant. For accuracy checks, not for speed.
#[pyfunction]
#[pyo3(signature = (params, x0, t_eval, u = None, rtol = None, atol = None))]
fn integrate_adaptive<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyAny>,
    x0: &Bound<'py, PyAny>,
    t_eval: &Bound<'py, PyAny>,
    u: Option<&Bound<'py, PyAny>>,
    rtol: Option<&Bound<'py, PyAny>>,
    atol: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let m = pendulum(params)?;
    let x0 = state(x0, "x0")?;
    let u = u.map_or(Ok(0.0), |u| finite_real(u, "u"))?;
    let rtol = rtol.map_or(Ok(1e-10), |v| real(v, "rtol"))?;
    let atol = atol.map_or(Ok(1e-12), |v| real(v, "atol"))?;
    let ts = floats(t_eval, "t_eval")?;
    if ts.iter().any(|t| !t.is_finite() || *t < 0.0) || ts.windows(2).any(|w| w[1] < w[0]) {
        return Err(value_error(
            "t_eval must be finite, >= 0 and non-decreasing",
        ));
    }
    for (v, name) in [(rtol, "rtol"), (atol, "atol")] {
        if !(v > 0.0 && v.is_finite()) {
            return Err(value_error(format!(
                "{name} must be finite and > 0, got {v:?}"
            )));
        }
    }
    let opts = Dopri5Options {
        rtol,
        atol,
        ..Default::default()
    };
    let mut out = crate::try_zeros(4 * ts.len(), "the recorded states")?;
    let done = py.detach(|| -> Result<(), String> {
        let mut x = x0;
        let mut t = 0.0;
        for (&te, row) in ts.iter().zip(out.chunks_exact_mut(4)) {
            x = dopri5(|_, y| m.derivatives(y, u), t, &x, te, &opts)
                .map_err(|e| e.to_string())?
                .0;
            t = te;
            row.copy_from_slice(x.as_slice());
        }
        Ok(())
    });
    done.map_err(|e| value_error(format!("t_eval: {e} (x0, u: the solution blew up)")))?;
    PyArray1::from_vec(py, out).reshape([ts.len(), 4])
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Plant>()?;
    m.add_function(wrap_pyfunction!(integrate_adaptive, m)?)?;
    Ok(())
}
