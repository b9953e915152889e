//! The closed loop from a scenario's configuration (a dict read through the core schema, or a
//! `LoopConfig` parsed once), with any of its controller, estimator or plant replaced by
//! Python objects; the core's metrics of a run or of any record with the loop's columns; the
//! schema itself and the flat rows of every configuration; the balance law's voltage limit;
//! pole placement.

use crate::config::{config_error, from_dict, parse, schema_list, to_dict};
use crate::{pendulum, value_error};
use nalgebra::{Complex, SMatrix};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use rotpen_core::config::Valid;
use rotpen_core::control::place::place;
use rotpen_core::control::{
    EstimatorConfig, ReferenceConfig, SensorConfig, StateFeedbackConfig, SwingUpConfig,
};
use rotpen_core::sim::closed_loop::Native;
use rotpen_core::sim::closed_loop::{
    ControllerConfig, External, LoopConfig, LoopResult, PlantConfig, Replaced, COLUMNS, NCOL,
};
use rotpen_core::sim::metrics::{summarize_record, summarize_rows, Basis, Node};
use rotpen_core::{ClosedLoop, Mat4, Pendulum, State};

/// A metrics tree as nested dicts and lists of plain Python values (None where missing).
pub(crate) fn node_to_py<'py>(py: Python<'py>, n: &Node) -> PyResult<Bound<'py, PyAny>> {
    let none = || py.None().into_bound(py);
    Ok(match n {
        Node::Number(x) => x.map_or(Ok(none()), |x| x.into_pyobject(py).map(|o| o.into_any()))?,
        Node::Count(x) => x.map_or(Ok(none()), |x| x.into_pyobject(py).map(|o| o.into_any()))?,
        Node::Flag(b) => b.map_or(none(), |b| {
            pyo3::types::PyBool::new(py, b).to_owned().into_any()
        }),
        Node::Text(s) => s
            .as_ref()
            .map_or(Ok(none()), |s| s.into_pyobject(py).map(|o| o.into_any()))?,
        Node::List(items) => {
            let l = PyList::empty(py);
            for it in items {
                l.append(node_to_py(py, it)?)?;
            }
            l.into_any()
        }
        Node::Map(entries) => {
            let d = PyDict::new(py);
            for (k, v) in entries {
                d.set_item(*k, node_to_py(py, v)?)?;
            }
            d.into_any()
        }
    })
}

/// The plant model and the design model (the plant's, unless given).
fn models(
    params: &Bound<'_, PyAny>,
    design: Option<&Bound<'_, PyAny>>,
) -> PyResult<(Pendulum, Pendulum)> {
    let plant = pendulum(params)?;
    let design = match design {
        Some(d) if !d.is_none() => {
            pendulum(d).map_err(|e| value_error(format!("design_params: {}", e.value(d.py()))))?
        }
        _ => plant,
    };
    Ok((plant, design))
}

/// Four real numbers (a tuple, list or array) within the model's valid state range as a
/// state; two: the angles only (NaN rates). Anything else (bools, strings, Fractions, NaN,
/// values out of range) is refused, naming `what`.
fn state_of(v: &Bound<'_, PyAny>, what: &str) -> PyResult<(State, bool)> {
    let xs: Vec<f64> = crate::floats(v, what)?;
    let (x, angles_only) = match xs.as_slice() {
        [a, b, c, d] => (State::new(*a, *b, *c, *d), false),
        [a, b] => (State::new(*a, *b, f64::NAN, f64::NAN), true),
        _ => {
            return Err(value_error(format!(
                "{what} must have 4 entries (or 2: the measured angles), got {}",
                xs.len()
            )))
        }
    };
    if let Some(i) = rotpen_core::plant::model::out_of_range(&xs) {
        return Err(crate::state_range_error(what, i, xs[i]));
    }
    Ok((x, angles_only))
}

/// The alpha of the upright position nearest `alpha` (a whole number of turns, 2 pi n):
/// the alpha component of the reference a controller callable gets, so that r - x is the
/// wrapped alpha error the built-in state feedback uses (+ 0.0: never -0.0).
fn nearest_upright(alpha: f64) -> f64 {
    std::f64::consts::TAU * (alpha / std::f64::consts::TAU).round() + 0.0
}

/// Python objects standing in for loop blocks. An exception they raise is kept (and raised
/// again, with the tick it happened at, once the run has stopped).
pub(crate) struct PyBlocks<'py> {
    py: Python<'py>,
    controller: Option<Bound<'py, PyAny>>,
    estimator: Option<Bound<'py, PyAny>>,
    plant: Option<Bound<'py, PyAny>>,
    pub(crate) error: Option<PyErr>,
    /// The kept error is the binding's refusal of what a block returned (its message names
    /// the tick already), not an exception the block raised.
    refused: bool,
    /// The control period.
    dt: f64,
    /// The tick in progress (for the messages of refusals).
    tick: usize,
    /// The plant reported only its angles.
    pub(crate) angles_only: bool,
}

impl<'py> PyBlocks<'py> {
    fn keep(&mut self, e: PyErr) -> String {
        let msg = e.value(self.py).to_string();
        self.error.get_or_insert(e);
        msg
    }

    /// Keeps a ValueError refusing what a block returned at the tick in progress.
    fn refuse(&mut self, e: PyErr) -> String {
        let (tick, t) = (self.tick, self.tick as f64 * self.dt);
        let msg = format!("{}; at tick {tick} (t = {t} s)", e.value(self.py));
        if self.error.is_none() {
            self.refused = true;
        }
        self.keep(value_error(msg))
    }

    /// `obj.name` (called if callable) as a state, validated; `what` names it in errors.
    fn attr_state(
        &mut self,
        obj: &Bound<'py, PyAny>,
        name: &str,
        what: &str,
    ) -> Result<State, String> {
        let v = obj.getattr(name).map_err(|e| self.keep(e))?;
        let v = if v.is_callable() {
            v.call0().map_err(|e| self.keep(e))?
        } else {
            v
        };
        let (x, angles) = state_of(&v, what).map_err(|e| self.refuse(e))?;
        if what == "plant.state" {
            self.angles_only |= angles;
        } else if angles {
            let e = value_error(format!(
                "{what} must have 4 entries (the full state estimate), got 2"
            ));
            return Err(self.refuse(e));
        }
        Ok(x)
    }
}

impl External for PyBlocks<'_> {
    fn replaces(&self) -> Replaced {
        Replaced {
            controller: self.controller.is_some(),
            estimator: self.estimator.is_some(),
            plant: self.plant.is_some(),
        }
    }

    fn controller(&mut self, t: f64, seen: &State, r: &State) -> Result<f64, String> {
        let Some(f) = self.controller.clone() else {
            return Err("no controller".into());
        };
        let args = (
            t,
            (seen[0], seen[1], seen[2], seen[3]),
            (r[0], nearest_upright(seen[1]), r[2], r[3]),
        );
        self.tick = (t / self.dt).round() as usize;
        let v = f.call1(args).map_err(|e| self.keep(e))?;
        if let Ok(x) = v.cast::<pyo3::types::PyFloat>() {
            return Ok(x.value());
        }
        crate::real_reason(&v).map_err(|reason| {
            let shown = v.repr().map(|r| r.to_string()).unwrap_or_default();
            let e = value_error(format!(
                "the controller returned {shown}, not a number of volts (a float or an int: \
                 it {reason})"
            ));
            self.refuse(e)
        })
    }

    fn estimator_reset(&mut self) -> Result<(), String> {
        self.tick = 0;
        if let Some(e) = self.estimator.clone() {
            e.call_method0("reset").map_err(|err| self.keep(err))?;
        }
        Ok(())
    }

    fn estimator_update(&mut self, y: &[f64; 2], dt: f64) -> Result<State, String> {
        let Some(e) = self.estimator.clone() else {
            return Err("no estimator".into());
        };
        e.call_method1("update", ((y[0], y[1]), dt))
            .map_err(|err| self.keep(err))?;
        self.attr_state(&e, "estimate", "estimator.estimate")
    }

    fn estimator_input(&mut self, u: f64) -> Result<(), String> {
        if let Some(e) = self.estimator.clone() {
            e.call_method1("set_input", (u,))
                .map_err(|err| self.keep(err))?;
            self.tick += 1; // the last call of a tick
        }
        Ok(())
    }

    fn plant_reset(&mut self) -> Result<State, String> {
        let Some(p) = self.plant.clone() else {
            return Err("no plant".into());
        };
        p.call_method0("reset").map_err(|e| self.keep(e))?;
        self.tick = 0;
        self.attr_state(&p, "state", "plant.state")
    }

    fn plant_step(&mut self, u: f64, dt: f64) -> Result<State, String> {
        let Some(p) = self.plant.clone() else {
            return Err("no plant".into());
        };
        p.call_method1("step", (u, dt)).map_err(|e| self.keep(e))?;
        let x = self.attr_state(&p, "state", "plant.state");
        if self.estimator.is_none() {
            self.tick += 1; // the last call of a tick
        }
        x
    }
}

/// The gains a loop was built with: K, v_max and the linear observer's L.
fn loop_info<X: External>(
    py: Python<'_>,
    cl: &ClosedLoop<X>,
    info: &Bound<'_, PyDict>,
) -> PyResult<()> {
    info.set_item("K", cl.gain().map(|k| k.to_vec()))?;
    info.set_item("v_max", cl.v_max())?;
    let law = &cl.config.controller.law;
    let poles = match (cl.gain(), law.K) {
        (Some(_), None) => law.closed_loop_poles().ok().map(|p| p.to_vec()),
        _ => None,
    };
    info.set_item("controller_poles", poles)?;
    let l = match cl.estimator() {
        Some(rotpen_core::control::Estimator::Linear(o)) => Some(gain_list(py, &o.l)?),
        _ => None,
    };
    info.set_item("L", l)?;
    Ok(())
}

fn gain_list<'py>(py: Python<'py>, l: &SMatrix<f64, 4, 2>) -> PyResult<Bound<'py, PyList>> {
    let rows: Vec<Vec<f64>> = (0..4).map(|r| vec![l[(r, 0)], l[(r, 1)]]).collect();
    PyList::new(py, rows)
}

/// Runs a whole closed loop: `config` is a (partial) loop configuration dict (the core's
/// defaults fill the rest); `controller(t, x_seen, r) -> volts`, `estimator` (an object with
/// reset(), update(y, dt), set_input(u), estimate) and `plant` (reset(), step(u, dt), state)
/// replace those blocks. Without them the run releases the GIL. Returns (rows (steps, ncol),
/// info, metrics).
#[pyfunction]
#[pyo3(signature = (params, config, design_params = None, controller = None, estimator = None, plant = None))]
#[allow(clippy::type_complexity)]
fn run_loop<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyAny>,
    config: &Bound<'py, PyAny>,
    design_params: Option<&Bound<'py, PyAny>>,
    controller: Option<Bound<'py, PyAny>>,
    estimator: Option<Bound<'py, PyAny>>,
    plant: Option<Bound<'py, PyAny>>,
) -> PyResult<(
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyDict>,
    Bound<'py, PyAny>,
)> {
    let (model, design) = models(params, design_params)?;
    let cfg: Valid<LoopConfig> = match config.cast::<ParsedLoop>() {
        Ok(parsed) => parsed.get().0.clone(),
        Err(_) => parse(config)?,
    };
    let none_if = |o: Option<Bound<'py, PyAny>>| o.filter(|v| !v.is_none());
    let blocks = PyBlocks {
        py,
        controller: none_if(controller),
        estimator: none_if(estimator),
        plant: none_if(plant),
        error: None,
        refused: false,
        dt: cfg.dt,
        tick: 0,
        angles_only: false,
    };
    if let Some(c) = &blocks.controller {
        if !c.is_callable() {
            return Err(value_error(
                "controller must be callable as controller(t, x, r) -> volts",
            ));
        }
    }
    let replaced = blocks.replaces();
    let info = PyDict::new(py);
    let dt = cfg.dt;
    let (result, angles_only, config_used) = if replaced == Replaced::default() {
        // No Python objects inside: the loop runs without the GIL.
        let mut cl = ClosedLoop::from_valid(model, design, cfg, Native).map_err(config_error)?;
        loop_info(py, &cl, &info)?;
        let (result, config) = py.detach(move || (cl.run(), cl.config));
        (result, false, config)
    } else {
        let mut cl = ClosedLoop::from_valid(model, design, cfg, blocks).map_err(config_error)?;
        loop_info(py, &cl, &info)?;
        let result = cl.run();
        let blocks = cl.external_mut();
        if let Some(err) = blocks.error.take() {
            // The exception of the user's block, as itself, with where it happened (a refusal of
            // what the block returned already says so). A Ctrl-C lands in whichever Python code
            // runs at the time: it is the user's, not the block's.
            let tick = result.steps;
            let t = tick as f64 * dt;
            if !blocks.refused && !err.is_instance_of::<pyo3::exceptions::PyKeyboardInterrupt>(py) {
                let note =
                    format!("raised by a Python block of the loop at tick {tick} (t = {t} s)");
                let _ = err.value(py).call_method1("add_note", (note,));
            }
            return Err(err);
        }
        let angles_only = blocks.angles_only;
        (result, angles_only, cl.config)
    };
    if result.rows.is_empty() && result.error.is_some() {
        return Err(value_error(format!(
            "the loop did not run: {}",
            result.error.clone().unwrap_or_default()
        )));
    }
    let basis = if angles_only {
        Basis::MeasuredAngles
    } else {
        Basis::TrueState
    };
    let summary = summarize_rows(&config_used, basis, &result);
    info.set_item("steps", result.steps)?;
    info.set_item("error", result.error.clone())?;
    info.set_item("estimator_warnings", result.estimator_warnings)?;
    info.set_item("reference_finished", result.reference_finished)?;
    let n = result.steps;
    let rows = PyArray1::from_vec(py, result.rows).reshape([n, NCOL])?;
    Ok((rows, info, node_to_py(py, &summary.to_node())?))
}

/// The core's metrics of any record with the loop's columns (`rows`, shape (n, ncol)) run
/// under `config`: a co-simulation, a loop composed from blocks, a recorded run.
#[pyfunction]
#[pyo3(signature = (config, rows, reference_finished = false, error = None, estimator_warnings = 0, basis = "true state"))]
fn summarize<'py>(
    py: Python<'py>,
    config: &Bound<'py, PyAny>,
    rows: PyReadonlyArray2<'py, f64>,
    reference_finished: bool,
    error: Option<String>,
    estimator_warnings: u64,
    basis: &str,
) -> PyResult<Bound<'py, PyAny>> {
    let cfg: LoopConfig = from_dict(config)?;
    if rows.shape()[1] != NCOL {
        return Err(value_error(format!(
            "rows must have shape (n, {NCOL}) (the columns of LOOP_COLUMNS), got {:?}",
            rows.shape()
        )));
    }
    let basis = match basis {
        "true state" => Basis::TrueState,
        "measured angles" => Basis::MeasuredAngles,
        b => {
            return Err(value_error(format!(
                "basis must be 'true state' or 'measured angles', got {b:?}"
            )))
        }
    };
    let steps = rows.shape()[0];
    // Row-major as given (Python passes a C-contiguous array), else copied in row order.
    let copied: Vec<f64>;
    let flat = match rows.as_slice() {
        Ok(s) => s,
        Err(_) => {
            copied = rows.as_array().iter().copied().collect();
            &copied
        }
    };
    let result = LoopResult {
        rows: Vec::new(),
        steps,
        error,
        estimator_warnings,
        reference_finished,
    };
    node_to_py(py, &summarize_record(&cfg, basis, flat, &result).to_node())
}

/// Runs `$body` with `$T` the configuration type named `$name` ("loop", a whole scenario, or
/// a block's); an unknown name is a ValueError listing the known ones. The list below is the
/// one list of those names.
macro_rules! by_config_name {
    ($name:expr, $T:ident => $body:expr) => {
        by_config_name!(@match $name, $T => $body;
            "loop" LoopConfig, "plant" PlantConfig, "sensor" SensorConfig,
            "controller" StateFeedbackConfig, "estimator" EstimatorConfig,
            "reference" ReferenceConfig, "swing_up" SwingUpConfig)
    };
    (@match $name:expr, $T:ident => $body:expr; $($key:literal $ty:ty),*) => {
        match $name {
            $($key => {
                type $T = $ty;
                $body
            })*
            n => Err(value_error(format!(
                "no configuration {n:?}; known: {}",
                [$($key),*].join(", ")
            ))),
        }
    };
}

/// The schema of a configuration: "loop" (a whole scenario), or one block's ("plant",
/// "sensor", "controller", "estimator", "reference", "swing_up").
#[pyfunction]
fn schema<'py>(py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyList>> {
    by_config_name!(name, T => schema_list::<T>(py))
}

/// The gains a loop configuration is built with on these models, without running it:
/// {K, controller_poles, v_max, L}.
#[pyfunction]
#[pyo3(signature = (params, config, design_params = None))]
fn design_gains<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyAny>,
    config: &Bound<'py, PyAny>,
    design_params: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let (model, design) = models(params, design_params)?;
    let cfg: LoopConfig = from_dict(config)?;
    let cl = ClosedLoop::new(model, design, cfg).map_err(config_error)?;
    let info = PyDict::new(py);
    loop_info(py, &cl, &info)?;
    Ok(info)
}

/// A configuration as the flat scalar rows of the FMU units and SSP parameter sets: a list
/// of (name, "Real" | "Integer" | "Boolean", value), names prefixed by `prefix`.
#[pyfunction]
#[pyo3(signature = (name, config, prefix = ""))]
fn flat_config<'py>(
    py: Python<'py>,
    name: &str,
    config: &Bound<'py, PyAny>,
    prefix: &str,
) -> PyResult<Bound<'py, PyList>> {
    use rotpen_core::config::{flat_rows, FlatRow, Scalar};
    let rows: Vec<FlatRow> =
        by_config_name!(name, T => from_dict::<T>(config).map(|c| flat_rows(&c, prefix)))?;
    let out = PyList::empty(py);
    for r in rows {
        let (ty, v): (&str, Bound<'py, PyAny>) = match r.scalar {
            Scalar::Real => ("Real", r.value.into_pyobject(py)?.into_any()),
            Scalar::Integer => ("Integer", (r.value as i64).into_pyobject(py)?.into_any()),
            Scalar::Boolean => (
                "Boolean",
                pyo3::types::PyBool::new(py, r.value != 0.0)
                    .to_owned()
                    .into_any(),
            ),
        };
        out.append((r.name, ty, v))?;
    }
    Ok(out)
}

/// The state-feedback law of a loop's `controller` table with its voltage limit resolved as the
/// loop resolves it (`StateFeedbackConfig::resolved_v_max`): its own `v_max`, else the plant's
/// motor limit `motor_v_max`.
#[pyfunction]
fn balance_law<'py>(
    py: Python<'py>,
    controller: &Bound<'py, PyAny>,
    motor_v_max: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let mut law = from_dict::<ControllerConfig>(controller)?.law;
    law.v_max = Some(law.resolved_v_max(motor_v_max));
    to_dict(py, &law)
}

/// A loop configuration parsed and validated once (`parse_loop`): `run_loop` takes it as it
/// is, where a dict would be read and checked again.
#[pyclass(module = "rotpen._core", name = "LoopConfig", frozen)]
struct ParsedLoop(Valid<LoopConfig>);

#[pymethods]
impl ParsedLoop {
    /// The complete configuration as a dict (every field, the defaults filled in).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        to_dict(py, &*self.0)
    }
}

/// A (partial) loop configuration dict completed with the core's defaults, validated, as the
/// typed value `run_loop` takes.
#[pyfunction]
fn parse_loop(config: &Bound<'_, PyAny>) -> PyResult<ParsedLoop> {
    parse(config).map(ParsedLoop)
}

/// A (partial) loop configuration completed with the core's defaults and validated.
#[pyfunction]
fn loop_config<'py>(py: Python<'py>, config: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyDict>> {
    let cfg: LoopConfig = from_dict(config)?;
    to_dict(py, &cfg)
}

/// K (m x n) with eig(A - B K) = poles, by the Rust KNV placement (n = 4, m = 1 or 2).
#[pyfunction]
fn place_poles<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    b: &Bound<'py, PyAny>,
    poles: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let a: Mat4 = matrix_arg::<4, 4>(a, "a")?;
    let p = poles4(poles, "poles")?;
    let shape: Vec<usize> = py.import("numpy")?.call_method1("shape", (b,))?.extract()?;
    let m = if shape.len() == 1 {
        1
    } else {
        shape.get(1).copied().unwrap_or(0)
    };
    let rows: Vec<Vec<f64>> = match m {
        1 => {
            let b: SMatrix<f64, 4, 1> = matrix_arg::<4, 1>(b, "b")?;
            let k = place(&a, &b, &p).map_err(|e| value_error(format!("place: {e}")))?;
            check_placed(&(a - b * k), &p)?;
            vec![k.iter().copied().collect()]
        }
        2 => {
            let b: SMatrix<f64, 4, 2> = matrix_arg::<4, 2>(b, "b")?;
            let k = place(&a, &b, &p).map_err(|e| value_error(format!("place: {e}")))?;
            check_placed(&(a - b * k), &p)?;
            (0..2)
                .map(|i| (0..4).map(|j| k[(i, j)]).collect())
                .collect()
        }
        _ => {
            return Err(value_error(format!(
                "b must be 4x1 or 4x2, got shape {shape:?}"
            )))
        }
    };
    PyArray2::from_vec2(py, &rows).map_err(|e| value_error(e.to_string()))
}

fn check_placed(closed: &Mat4, poles: &[Complex<f64>; 4]) -> PyResult<()> {
    rotpen_core::control::design::check_achieved("place", closed, poles)
        .map_err(|e| value_error(e.to_string()))
}

/// An R x C matrix from nested sequences or an array (a length-R vector when C == 1).
fn matrix_arg<const R: usize, const C: usize>(
    v: &Bound<'_, PyAny>,
    name: &str,
) -> PyResult<SMatrix<f64, R, C>> {
    let np = v.py().import("numpy")?;
    let arr = np
        .call_method1("asarray", (v,))
        .map_err(|_| value_error(format!("{name} must be a numeric {R}x{C} matrix")))?;
    let kind: String = arr.getattr("dtype")?.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "f" | "i" | "u") {
        return Err(value_error(format!(
            "{name} must be a real {R}x{C} matrix, got dtype kind {kind:?}"
        )));
    }
    let arr = arr.call_method1("astype", ("float64",))?;
    let shape: Vec<usize> = arr.getattr("shape")?.extract()?;
    if shape != [R, C] && !(C == 1 && shape == [R]) {
        return Err(value_error(format!(
            "{name} must have shape ({R}, {C}), got {shape:?}"
        )));
    }
    let flat: Vec<f64> = arr.call_method0("ravel")?.extract()?;
    if flat.iter().any(|x| !x.is_finite()) {
        return Err(value_error(format!("{name} must be finite")));
    }
    Ok(SMatrix::<f64, R, C>::from_row_slice(&flat))
}

fn poles4(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<[Complex<f64>; 4]> {
    let v: Vec<Complex<f64>> = obj
        .try_iter()?
        .map(|p| p.and_then(|p| p.extract::<Complex<f64>>()))
        .collect::<PyResult<_>>()
        .map_err(|_| value_error(format!("{name} must be a sequence of 4 numbers")))?;
    let arr: [Complex<f64>; 4] = v
        .try_into()
        .map_err(|_| value_error(format!("{name} must have 4 entries")))?;
    if arr.iter().any(|p| !p.re.is_finite() || !p.im.is_finite()) {
        return Err(value_error(format!("{name} must be finite")));
    }
    Ok(arr)
}

/// Poles from time-domain specs (Eq. 28-30): the dominant pair, then the two extra poles.
#[pyfunction]
#[pyo3(signature = (overshoot, settling_time, extra, zeta_step))]
fn poles_from_specs(
    overshoot: f64,
    settling_time: f64,
    extra: &Bound<'_, PyAny>,
    zeta_step: f64,
) -> PyResult<Vec<Complex<f64>>> {
    let e: Vec<Complex<f64>> = extra
        .try_iter()?
        .map(|p| p.and_then(|p| p.extract::<Complex<f64>>()))
        .collect::<PyResult<_>>()
        .map_err(|_| value_error("extra must be a sequence of 2 numbers"))?;
    let e: [Complex<f64>; 2] = e
        .try_into()
        .map_err(|_| value_error("extra must have 2 entries (4 poles in all)"))?;
    rotpen_core::control::design::poles_from_specs(overshoot, settling_time, e, zeta_step)
        .map(|p| p.to_vec())
        .map_err(|e| value_error(e.0))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(run_loop, m)?)?;
    m.add_function(wrap_pyfunction!(summarize, m)?)?;
    m.add_function(wrap_pyfunction!(schema, m)?)?;
    m.add_function(wrap_pyfunction!(loop_config, m)?)?;
    m.add_function(wrap_pyfunction!(balance_law, m)?)?;
    m.add_function(wrap_pyfunction!(parse_loop, m)?)?;
    m.add_class::<ParsedLoop>()?;
    m.add_function(wrap_pyfunction!(design_gains, m)?)?;
    m.add_function(wrap_pyfunction!(flat_config, m)?)?;
    m.add_function(wrap_pyfunction!(place_poles, m)?)?;
    m.add_function(wrap_pyfunction!(poles_from_specs, m)?)?;
    m.add("LOOP_COLUMNS", PyList::new(m.py(), COLUMNS)?)?;
    m.add("METRICS", rotpen_core::sim::metrics::METRICS.to_vec())?;
    m.add(
        "ConfigError",
        m.py().get_type::<crate::config::ConfigError>(),
    )?;
    Ok(())
}
