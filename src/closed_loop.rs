//! The closed loop from a plain dict (what `rotpen.scenario` builds from a TOML file), and the
//! Rust pole placement.

use crate::{fixed, pendulum, value_error};
use nalgebra::{Complex, SMatrix};
use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use rotpen_core::blocks::{EkfConfig, SensorConfig, StateFeedback, SwingUpConfig};
use rotpen_core::closed_loop::{EstimatorConfig, Feedback, LoopConfig, Pulse, COLUMNS, NCOL};
use rotpen_core::place::place;
use rotpen_core::{ClosedLoop, Mat4, State};

const KEYS: &[&str] = &[
    "dt",
    "steps",
    "plant_substeps",
    "x0",
    "noise_std",
    "quantization",
    "seed",
    "estimator",
    "estimator_x0",
    "estimator_substeps",
    "A",
    "B",
    "L",
    "observer_poles",
    "ekf_q",
    "ekf_r",
    "ekf_p0",
    "feedback",
    "K",
    "v_max",
    "swing_up",
    "reference",
    "pulses",
];

struct Cfg<'py> {
    d: Bound<'py, PyDict>,
    prefix: &'static str,
}

impl<'py> Cfg<'py> {
    fn get(&self, key: &str) -> PyResult<Option<Bound<'py, PyAny>>> {
        match self.d.get_item(key)? {
            Some(v) if !v.is_none() => Ok(Some(v)),
            _ => Ok(None),
        }
    }

    fn name(&self, key: &str) -> String {
        format!("{}{key}", self.prefix)
    }

    fn f64_or(&self, key: &str, default: f64) -> PyResult<f64> {
        match self.get(key)? {
            Some(v) => {
                let x: f64 = v
                    .extract()
                    .map_err(|_| value_error(format!("{} must be a number", self.name(key))))?;
                if x.is_nan() {
                    return Err(value_error(format!("{} must not be NaN", self.name(key))));
                }
                Ok(x)
            }
            None => Ok(default),
        }
    }

    fn vec_or<const N: usize>(&self, key: &str, default: [f64; N]) -> PyResult<[f64; N]> {
        match self.get(key)? {
            Some(v) => fixed::<N>(&v, &self.name(key)),
            None => Ok(default),
        }
    }

    fn str_or(&self, key: &str, default: &str) -> PyResult<String> {
        match self.get(key)? {
            Some(v) => v
                .extract()
                .map_err(|_| value_error(format!("{} must be a string", self.name(key)))),
            None => Ok(default.to_string()),
        }
    }

    /// An R x C matrix from nested sequences or an array (a length-R vector when C == 1).
    fn matrix<const R: usize, const C: usize>(&self, key: &str) -> PyResult<SMatrix<f64, R, C>> {
        let name = self.name(key);
        let v = self
            .get(key)?
            .ok_or_else(|| value_error(format!("{name} is required")))?;
        matrix_arg(&v, &name)
    }
}

/// An R x C matrix from nested sequences or an array (a length-R vector when C == 1).
fn matrix_arg<const R: usize, const C: usize>(
    v: &Bound<'_, PyAny>,
    name: &str,
) -> PyResult<SMatrix<f64, R, C>> {
    let np = v.py().import("numpy")?;
    let arr = np
        .call_method1("asarray", (v, "float64"))
        .map_err(|_| value_error(format!("{name} must be a numeric {R}x{C} matrix")))?;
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

fn check_keys(d: &Bound<'_, PyDict>, allowed: &[&str], what: &str) -> PyResult<()> {
    for k in d.keys() {
        let k: String = k.extract()?;
        if !allowed.contains(&k.as_str()) {
            return Err(value_error(format!(
                "unknown {what} key {k:?}; known: {allowed:?}"
            )));
        }
    }
    Ok(())
}

fn sub<'py>(
    c: &Cfg<'py>,
    key: &str,
    prefix: &'static str,
    allowed: &[&str],
) -> PyResult<Option<Cfg<'py>>> {
    match c.get(key)? {
        None => Ok(None),
        Some(v) => {
            let d = v
                .cast::<PyDict>()
                .map_err(|_| value_error(format!("{key} must be a table/dict")))?
                .clone();
            check_keys(&d, allowed, key)?;
            Ok(Some(Cfg { d, prefix }))
        }
    }
}

pub(crate) fn loop_config(d: &Bound<'_, PyDict>) -> PyResult<LoopConfig> {
    check_keys(d, KEYS, "loop")?;
    let c = Cfg {
        d: d.clone(),
        prefix: "",
    };
    let dt = c.f64_or("dt", 1e-3)?;
    let steps = c.f64_or("steps", 1000.0)?;
    if !((1.0..=1e9).contains(&steps) && steps.fract() == 0.0) {
        return Err(value_error(format!(
            "steps must be a positive integer, got {steps}"
        )));
    }
    let mut cfg = LoopConfig::tracking([0.0; 4], 0.0);
    cfg.dt = dt;
    cfg.steps = steps as usize;
    cfg.plant_substeps = c.f64_or("plant_substeps", 2.0)? as u32;
    cfg.estimator_substeps = c.f64_or("estimator_substeps", 1.0)? as u32;
    cfg.x0 = State::from(c.vec_or::<4>("x0", [0.0; 4])?);
    cfg.estimator_x0 = State::from(c.vec_or::<4>("estimator_x0", [0.0; 4])?);
    let seed = c.f64_or("seed", 0.0)?;
    if !(seed >= 0.0 && seed.fract() == 0.0 && seed < 1.8e19) {
        return Err(value_error(format!(
            "seed must be a non-negative integer, got {seed}"
        )));
    }
    cfg.sensor = SensorConfig {
        noise_std: c.vec_or::<2>("noise_std", [0.0; 2])?,
        quantization: c.f64_or("quantization", 0.0)?,
        seed: seed as u64,
    };
    let v_max = c.f64_or("v_max", 6.0)?;
    cfg.controller = match c.get("K")? {
        Some(k) => Some(StateFeedback::new(fixed::<4>(&k, "K")?, v_max).map_err(value_error)?),
        None => None,
    };
    cfg.feedback = match c.str_or("feedback", "true")?.as_str() {
        "true" | "state" => Feedback::TrueState,
        "measured" => Feedback::Measured,
        "estimate" => Feedback::Estimate,
        other => {
            return Err(value_error(format!(
                "feedback must be 'true', 'measured' or 'estimate', got {other:?}"
            )))
        }
    };
    cfg.estimator = match c.str_or("estimator", "none")?.as_str() {
        "none" => None,
        "linear" => Some(EstimatorConfig::Linear {
            a: c.matrix::<4, 4>("A")?,
            b: State::from(c.vec_or::<4>("B", [f64::NAN; 4])?),
            l: c.matrix::<4, 2>("L")?,
        }),
        "nonlinear" => {
            let p = c
                .get("observer_poles")?
                .ok_or_else(|| value_error("observer_poles is required"))?;
            Some(EstimatorConfig::Nonlinear {
                poles: poles4(&p, "observer_poles")?,
            })
        }
        "ekf" => {
            let dflt = EkfConfig::default();
            Some(EstimatorConfig::Ekf(EkfConfig {
                q: c.vec_or::<4>("ekf_q", dflt.q)?,
                r: c.vec_or::<2>("ekf_r", dflt.r)?,
                p0: c.vec_or::<4>("ekf_p0", dflt.p0)?,
            }))
        }
        other => {
            return Err(value_error(format!(
                "estimator must be none, linear, nonlinear or ekf, got {other:?}"
            )))
        }
    };
    if let Some(EstimatorConfig::Linear { b, .. }) = &cfg.estimator {
        if b.iter().any(|v| !v.is_finite()) {
            return Err(value_error(
                "B is required (4 finite values) for the linear observer",
            ));
        }
    }
    const SW: &[&str] = &[
        "mu",
        "u_max",
        "v_max",
        "catch_angle",
        "catch_energy_tol",
        "catch_max_arm_speed",
        "release_angle",
    ];
    if let Some(s) = sub(&c, "swing_up", "swing_up.", SW)? {
        let d = SwingUpConfig::default();
        let cfg_s = SwingUpConfig {
            mu: s.f64_or("mu", d.mu)?,
            u_max: s.f64_or("u_max", d.u_max)?,
            v_max: s.f64_or("v_max", v_max)?,
            catch_angle: s.f64_or("catch_angle", d.catch_angle)?,
            catch_energy_tol: s.f64_or("catch_energy_tol", d.catch_energy_tol)?,
            catch_max_arm_speed: s.f64_or("catch_max_arm_speed", d.catch_max_arm_speed)?,
            release_angle: s.f64_or("release_angle", d.release_angle)?,
        };
        cfg_s.validate().map_err(value_error)?;
        cfg.swing_up = Some(cfg_s);
    }
    const RF: &[&str] = &[
        "waypoints",
        "position_tol",
        "alpha_tol",
        "speed_tol",
        "hold_time",
        "filter_bandwidth",
    ];
    if let Some(r) = sub(&c, "reference", "reference.", RF)? {
        let d = &mut cfg.reference;
        if let Some(w) = r.get("waypoints")? {
            d.waypoints = crate::floats(&w, "reference.waypoints")?;
        }
        d.position_tol = r.f64_or("position_tol", d.position_tol)?;
        d.alpha_tol = r.f64_or("alpha_tol", d.alpha_tol)?;
        d.speed_tol = r.f64_or("speed_tol", d.speed_tol)?;
        d.hold_time = r.f64_or("hold_time", d.hold_time)?;
        d.filter_bandwidth = r.f64_or("filter_bandwidth", d.filter_bandwidth)?;
        d.validate().map_err(value_error)?;
    }
    if let Some(p) = c.get("pulses")? {
        for (i, item) in p.try_iter()?.enumerate() {
            let v = fixed::<3>(&item?, &format!("pulses[{i}]"))?;
            cfg.pulses.push(Pulse {
                start: v[0],
                duration: v[1],
                amplitude: v[2],
            });
        }
    }
    Ok(cfg)
}

/// Runs a whole closed loop in Rust (GIL released). Returns (rows (steps, ncol), info dict).
#[pyfunction]
fn run_loop<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyAny>,
    config: &Bound<'py, PyDict>,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyDict>)> {
    let model = pendulum(params)?;
    let cfg = loop_config(config)?;
    let mut cl = ClosedLoop::new(model, cfg).map_err(value_error)?;
    let result = py.detach(move || cl.run());
    let info = PyDict::new(py);
    info.set_item("steps", result.steps)?;
    info.set_item("error", result.error.clone())?;
    info.set_item("estimator_warnings", result.estimator_warnings)?;
    info.set_item("reference_finished", result.reference_finished)?;
    let n = result.steps;
    let rows = PyArray1::from_vec(py, result.rows).reshape([n, NCOL])?;
    Ok((rows, info))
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
            vec![k.iter().copied().collect()]
        }
        2 => {
            let b: SMatrix<f64, 4, 2> = matrix_arg::<4, 2>(b, "b")?;
            let k = place(&a, &b, &p).map_err(|e| value_error(format!("place: {e}")))?;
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

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(run_loop, m)?)?;
    m.add_function(wrap_pyfunction!(place_poles, m)?)?;
    m.add("LOOP_COLUMNS", PyList::new(m.py(), COLUMNS)?)?;
    Ok(())
}
