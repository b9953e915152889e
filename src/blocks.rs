//! The blocks of the loop as Python classes over the core's blocks (no second implementation):
//! each is built from the same fields as its table of a scenario file, steps one control tick,
//! resets, and exposes its evolving state (`state`, a tuple of floats) for checkpoints and
//! pickling. On the hot path they take and return plain floats and small tuples.
//!
//! The tick order of `rotpen_core::sim::closed_loop` (which a loop composed from these blocks
//! reproduces bit for bit): y = sensor.measure(x); estimator.update(y, dt); x_hat =
//! estimator.estimate; seen = ...; swing_up.update_mode(seen); r = reference.step(seen, dt);
//! v = feedback.voltage(r, seen); u = swing_up.output(seen, v) (+ pulses); plant.step(u, dt);
//! estimator.set_input(u).

use crate::config::{config_error, from_dict, to_dict, update};
use crate::{pendulum, value_error};
use numpy::PyArray2;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use rotpen_core::config::Config;
use rotpen_core::control::estimator::EstimatorKind;
use rotpen_core::control::{
    Estimator, EstimatorConfig, EstimatorError, Mode, ReferenceConfig, ReferenceGenerator,
    Sensor as CoreSensor, SensorConfig, StateFeedback as CoreFeedback, StateFeedbackConfig,
    SwingUp as CoreSwingUp, SwingUpConfig,
};
use rotpen_core::plant::model::{out_of_range, ANGLE_MAX};
use rotpen_core::rng::Rng;
use rotpen_core::{Pendulum, State};

/// The configuration from a dict and/or keyword fields (the fields win), completed with the
/// core's defaults and checked.
fn config_of<T: Config>(
    config: Option<&Bound<'_, PyAny>>,
    fields: Option<&Bound<'_, PyDict>>,
) -> PyResult<T> {
    let mut cfg = match config {
        Some(c) if !c.is_none() => from_dict::<T>(c)?,
        _ => T::default(),
    };
    if let Some(f) = fields {
        update(&mut cfg, f.as_any())?;
    }
    Ok(cfg)
}

/// A finite real number argument (never a string, bool or complex: a ValueError naming it).
fn number(x: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    crate::finite_real(x, name)
}

/// An angle argument within the model's valid range (|angle| <= ANGLE_MAX rad).
fn angle(x: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    let v = number(x, name)?;
    if v.abs() > ANGLE_MAX {
        return Err(value_error(format!(
            "{name} = {v:e} rad is outside the model's valid range (|angle| <= {ANGLE_MAX:e} rad)"
        )));
    }
    Ok(v)
}

/// A control period: finite and > 0.
fn period(x: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    let dt = number(x, name)?;
    if dt <= 0.0 {
        return Err(value_error(format!("{name} must be > 0 s, got {dt}")));
    }
    Ok(dt)
}

/// A restored state refused by the block's own check, as a ValueError naming the slot.
fn bad_state(reason: String) -> PyErr {
    value_error(format!("state{reason}"))
}

fn tuple4(x: &State) -> (f64, f64, f64, f64) {
    (x[0], x[1], x[2], x[3])
}

fn slots<const N: usize>(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<[f64; N]> {
    let v = crate::floats(obj, name)?;
    v.as_slice()
        .try_into()
        .map_err(|_| value_error(format!("{name} must have {N} entries, got {}", v.len())))
}

/// The measurement: y = [theta, alpha] quantized like an encoder, plus seeded white noise.
#[pyclass(module = "rotpen._core")]
pub struct Sensor {
    inner: CoreSensor,
}

#[pymethods]
impl Sensor {
    /// `Sensor(config=None, **fields)`: the fields of a scenario's [sensor] table
    /// (noise_std, quantization, seed).
    #[new]
    #[pyo3(signature = (config = None, **fields))]
    fn new(
        config: Option<&Bound<'_, PyAny>>,
        fields: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let cfg: SensorConfig = config_of(config, fields)?;
        Ok(Self {
            inner: CoreSensor::new(cfg).map_err(config_error)?,
        })
    }

    /// y = (theta, alpha) measured from the state x (draws the next noise samples).
    fn measure(&mut self, x: &Bound<'_, PyAny>) -> PyResult<(f64, f64)> {
        let y = self.inner.measure(&crate::state(x, "x")?);
        Ok((y[0], y[1]))
    }

    /// Back to the first sample of the seeded noise.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// The configuration (a dict of the [sensor] table's fields).
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        to_dict(py, &self.inner.config)
    }

    /// The evolving state: the noise generator, as floats.
    #[getter]
    fn get_state(&self) -> Vec<f64> {
        self.inner.rng().to_slots().to_vec()
    }

    #[setter]
    fn set_state(&mut self, s: &Bound<'_, PyAny>) -> PyResult<()> {
        let s: [f64; Rng::SLOTS] = slots(s, "state")?;
        CoreSensor::check_rng_slots(&s).map_err(bad_state)?;
        self.inner.set_rng(Rng::from_slots(&s));
        Ok(())
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let b = slf.borrow();
        let args = vec![to_dict(slf.py(), &b.inner.config)?.into_any()];
        reduce(slf.as_any(), args, Some(b.get_state()))
    }

    fn __setstate__(&mut self, s: &Bound<'_, PyAny>) -> PyResult<()> {
        self.set_state(s)
    }

    fn __repr__(&self) -> String {
        let c = &self.inner.config;
        format!(
            "Sensor(noise_std={:?}, quantization={}, seed={})",
            c.noise_std, c.quantization, c.seed
        )
    }
}

/// The reference generator: arm-angle waypoints advanced by the hold rule, theta_ref filtered
/// by a / (s + a).
#[pyclass(module = "rotpen._core", name = "ReferenceGenerator")]
pub struct Reference {
    inner: ReferenceGenerator,
}

#[pymethods]
impl Reference {
    /// `ReferenceGenerator(config=None, **fields)`: the fields of a scenario's [reference]
    /// table (waypoints in rad, or waypoints_deg through `rotpen.blocks`).
    #[new]
    #[pyo3(signature = (config = None, **fields))]
    fn new(
        config: Option<&Bound<'_, PyAny>>,
        fields: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let cfg: ReferenceConfig = config_of(config, fields)?;
        Ok(Self {
            inner: ReferenceGenerator::new(cfg).map_err(config_error)?,
        })
    }

    /// The output at this tick for the state the controller sees, then advances by dt:
    /// (theta_ref, waypoint index, the waypoint it approaches).
    fn step(&mut self, x: &Bound<'_, PyAny>, dt: &Bound<'_, PyAny>) -> PyResult<(f64, usize, f64)> {
        let x = crate::state(x, "x")?;
        let dt = period(dt, "dt")?;
        let o = self.inner.step(&x, dt);
        Ok((o.theta_ref, o.index, o.waypoint))
    }

    /// Restarts at the first waypoint with the filter output at theta_ref0.
    #[pyo3(signature = (theta_ref0 = None))]
    fn reset(&mut self, theta_ref0: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        let theta_ref0 = match theta_ref0 {
            Some(v) => angle(v, "theta_ref0")?,
            None => 0.0,
        };
        self.inner.reset(theta_ref0);
        Ok(())
    }

    /// Restarts from arm angle theta, the waypoints moved by the whole turns nearest to it
    /// (the hand-over after a swing-up).
    fn reset_near(&mut self, theta: &Bound<'_, PyAny>) -> PyResult<()> {
        self.inner.reset_near(angle(theta, "theta")?);
        Ok(())
    }

    /// The last waypoint has been held for the hold time.
    #[getter]
    fn finished(&self) -> bool {
        self.inner.output().finished
    }

    /// The output now, without advancing: (theta_ref, index, waypoint).
    #[getter]
    fn output(&self) -> (f64, usize, f64) {
        let o = self.inner.output();
        (o.theta_ref, o.index, o.waypoint)
    }

    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        to_dict(py, &self.inner.config)
    }

    /// The evolving state [index, held time, filter output, finished, turn offset].
    #[getter]
    fn get_state(&self) -> Vec<f64> {
        self.inner.save().to_vec()
    }

    #[setter]
    fn set_state(&mut self, s: &Bound<'_, PyAny>) -> PyResult<()> {
        let s: [f64; ReferenceGenerator::SLOTS] = slots(s, "state")?;
        self.inner.check_saved(&s).map_err(bad_state)?;
        self.inner.load(&s);
        Ok(())
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let b = slf.borrow();
        let args = vec![to_dict(slf.py(), &b.inner.config)?.into_any()];
        reduce(slf.as_any(), args, Some(b.get_state()))
    }

    fn __setstate__(&mut self, s: &Bound<'_, PyAny>) -> PyResult<()> {
        self.set_state(s)
    }
}

/// `(type(self), args, state)`, what pickle calls back as `type(self)(*args).__setstate__(state)`.
fn reduce<'py>(
    slf: &Bound<'py, PyAny>,
    args: Vec<Bound<'py, PyAny>>,
    state: Option<Vec<f64>>,
) -> PyResult<Bound<'py, PyTuple>> {
    let py = slf.py();
    let mut items = vec![
        slf.get_type().into_any(),
        PyTuple::new(py, args)?.into_any(),
    ];
    if let Some(s) = state {
        items.push(s.into_pyobject(py)?.into_any());
    }
    PyTuple::new(py, items)
}

/// Keeps the model's parameters object for pickling.
fn params_obj(p: &Bound<'_, PyAny>) -> Py<PyAny> {
    p.clone().unbind()
}

/// State feedback u = sat(K (r - x)) with r = [theta_ref, 0, 0, 0], alpha error wrapped; K
/// given or placed on the design model from the specs (the fields of [controller]).
#[pyclass(module = "rotpen._core")]
pub struct StateFeedback {
    inner: CoreFeedback,
    config: StateFeedbackConfig,
    params: Py<PyAny>,
}

#[pymethods]
impl StateFeedback {
    /// `StateFeedback(params, config=None, **fields)`: the controller designed on `params`
    /// (K placed at the poles unless given; v_max the motor's unless given).
    #[new]
    #[pyo3(signature = (params, config = None, **fields))]
    fn new(
        params: &Bound<'_, PyAny>,
        config: Option<&Bound<'_, PyAny>>,
        fields: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let model = pendulum(params)?;
        let cfg: StateFeedbackConfig = config_of(config, fields)?;
        let inner = CoreFeedback::new(&model, &cfg, model.params().V_max).map_err(config_error)?;
        Ok(Self {
            inner,
            config: cfg,
            params: params_obj(params),
        })
    }

    /// The saturated voltage for the reference theta_ref and the state x.
    fn voltage(&self, theta_ref: &Bound<'_, PyAny>, x: &Bound<'_, PyAny>) -> PyResult<f64> {
        Ok(self
            .inner
            .voltage(angle(theta_ref, "theta_ref")?, &crate::state(x, "x")?))
    }

    /// The voltage before saturation.
    fn raw(&self, theta_ref: &Bound<'_, PyAny>, x: &Bound<'_, PyAny>) -> PyResult<f64> {
        Ok(self
            .inner
            .raw(angle(theta_ref, "theta_ref")?, &crate::state(x, "x")?))
    }

    /// The gain row K.
    #[getter(K)]
    fn k(&self) -> (f64, f64, f64, f64) {
        let k = self.inner.k;
        (k[0], k[1], k[2], k[3])
    }

    #[getter]
    fn v_max(&self) -> f64 {
        self.inner.v_max
    }

    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        to_dict(py, &self.config)
    }

    /// Nothing to reset: the controller has no evolving state.
    fn reset(&self) {}

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let (py, b) = (slf.py(), slf.borrow());
        let args = vec![
            b.params.clone_ref(py).into_bound(py),
            to_dict(py, &b.config)?.into_any(),
        ];
        reduce(slf.as_any(), args, None)
    }

    fn __repr__(&self) -> String {
        format!(
            "StateFeedback(K={:?}, v_max={})",
            self.inner.k, self.inner.v_max
        )
    }
}

/// The energy swing-up law and its switch to the balance voltage (the fields of
/// [swing_up] besides `enabled`).
#[pyclass(module = "rotpen._core")]
pub struct SwingUp {
    inner: CoreSwingUp,
    params: Py<PyAny>,
    balance_v_max: f64,
}

#[pymethods]
impl SwingUp {
    /// `SwingUp(params, config=None, balance_v_max=None, **fields)`: the law on `params`;
    /// its voltage limit is `v_max` if given, else `balance_v_max` (default: the motor's V_max).
    #[new]
    #[pyo3(signature = (params, config = None, balance_v_max = None, **fields))]
    fn new(
        params: &Bound<'_, PyAny>,
        config: Option<&Bound<'_, PyAny>>,
        balance_v_max: Option<&Bound<'_, PyAny>>,
        fields: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let model = pendulum(params)?;
        let cfg: SwingUpConfig = config_of(config, fields)?;
        let bv = match balance_v_max.filter(|v| !v.is_none()) {
            Some(v) => number(v, "balance_v_max")?,
            None => model.params().V_max,
        };
        Ok(Self {
            inner: CoreSwingUp::new(&model, cfg, bv).map_err(config_error)?,
            params: params_obj(params),
            balance_v_max: bv,
        })
    }

    /// Decides the mode from the state the controller sees: 0 swing-up, 1 balance.
    fn update_mode(&mut self, x: &Bound<'_, PyAny>) -> PyResult<u8> {
        Ok(self.inner.update_mode(&crate::state(x, "x")?) as u8)
    }

    /// The voltage of the current mode: the energy law, or `v_balance` saturated.
    fn output(&self, x: &Bound<'_, PyAny>, v_balance: &Bound<'_, PyAny>) -> PyResult<f64> {
        Ok(self
            .inner
            .output(&crate::state(x, "x")?, number(v_balance, "v_balance")?))
    }

    /// Pendulum energy in the pivot frame (Eq. 39), J.
    fn energy(&self, x: &Bound<'_, PyAny>) -> PyResult<f64> {
        Ok(self.inner.energy(&crate::state(x, "x")?))
    }

    /// Back to swinging up (mode 0).
    fn reset(&mut self) {
        self.inner.reset();
    }

    #[getter]
    fn mode(&self) -> u8 {
        self.inner.mode() as u8
    }

    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        to_dict(py, &self.inner.config)
    }

    /// The evolving state: (mode,).
    #[getter]
    fn get_state(&self) -> Vec<f64> {
        vec![f64::from(self.inner.mode() as u8)]
    }

    #[setter]
    fn set_state(&mut self, s: &Bound<'_, PyAny>) -> PyResult<()> {
        let [m]: [f64; 1] = slots(s, "state")?;
        let mode = match m {
            0.0 => Mode::SwingUp,
            1.0 => Mode::Balance,
            m => {
                return Err(value_error(format!(
                    "state: the mode must be 0 or 1, got {m}"
                )))
            }
        };
        self.inner.set_mode(mode);
        Ok(())
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let (py, b) = (slf.py(), slf.borrow());
        let args = vec![
            b.params.clone_ref(py).into_bound(py),
            to_dict(py, &b.inner.config)?.into_any(),
            b.balance_v_max.into_pyobject(py)?.into_any(),
        ];
        reduce(slf.as_any(), args, Some(b.get_state()))
    }

    fn __setstate__(&mut self, s: &Bound<'_, PyAny>) -> PyResult<()> {
        self.set_state(s)
    }
}

/// What the three estimator classes share: the core's estimator of one kind.
struct EstimatorBlock {
    inner: Estimator,
    /// The design model (its RK4 limit bounds dt).
    model: Pendulum,
    config: EstimatorConfig,
    params: Py<PyAny>,
}

impl EstimatorBlock {
    fn new(
        kind: EstimatorKind,
        params: &Bound<'_, PyAny>,
        config: Option<&Bound<'_, PyAny>>,
        fields: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let model: Pendulum = pendulum(params)?;
        let mut cfg: EstimatorConfig = config_of(config, fields)?;
        if cfg.kind != EstimatorKind::None && cfg.kind != kind {
            return Err(value_error(format!(
                "kind: this block is the {} estimator, the configuration says {:?}",
                rotpen_core::config::Choice::name(kind),
                rotpen_core::config::Choice::name(cfg.kind)
            )));
        }
        cfg.kind = kind;
        let inner = Estimator::new(&model, &cfg)
            .map_err(config_error)?
            .ok_or_else(|| value_error("no estimator"))?;
        Ok(Self {
            inner,
            model,
            config: cfg,
            params: params_obj(params),
        })
    }

    fn update(&mut self, y: &Bound<'_, PyAny>, dt: &Bound<'_, PyAny>) -> PyResult<()> {
        let y = crate::fixed::<2>(y, "y")?;
        if let Some(i) = y.iter().position(|v| v.abs() > ANGLE_MAX) {
            return Err(value_error(format!(
                "y[{i}] = {:e} rad is outside the model's valid range (|angle| <= \
                 {ANGLE_MAX:e} rad)",
                y[i]
            )));
        }
        let dt = period(dt, "dt")?;
        if let Some(substeps) = self.rk4_substeps() {
            rotpen_core::plant::scalar::check_step(&self.model, dt, substeps)
                .map_err(|e| value_error(format!("dt, substeps: {e}")))?;
        }
        // A refused update changes nothing: the block is restored from this copy.
        let before = self.inner.clone();
        let refuse = |inner: &mut Estimator, msg: String| {
            *inner = before.clone();
            Err(value_error(format!(
                "update: {msg} (y = {y:?}, dt = {dt:?}); the estimator was left as it was"
            )))
        };
        match self.inner.update(&y, dt) {
            // The step ran with the previous gain, as in the loop: counted (by the core's
            // estimator), not raised.
            Ok(()) | Err(EstimatorError::Place(_)) => {}
            Err(e) => return refuse(&mut self.inner, e.to_string()),
        }
        let x_hat = self.inner.estimate();
        if let Some(i) = out_of_range(x_hat.as_slice()) {
            let msg = format!(
                "the estimate left the model's valid state range (x_hat[{i}] = {:e})",
                x_hat[i]
            );
            return refuse(&mut self.inner, msg);
        }
        Ok(())
    }

    /// The RK4 substeps of an estimator that integrates the model (None: the linear
    /// observer, discretized exactly).
    fn rk4_substeps(&self) -> Option<u32> {
        match &self.inner {
            Estimator::Linear(_) => None,
            Estimator::Nonlinear(o) => Some(o.substeps),
            Estimator::Ekf(o) => Some(o.substeps),
        }
    }

    fn reduce<'py>(&self, slf: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyTuple>> {
        let py = slf.py();
        let args = vec![
            self.params.clone_ref(py).into_bound(py),
            to_dict(py, &self.config)?.into_any(),
        ];
        let mut st = self.inner.save().to_vec();
        st.push(self.inner.place_failures() as f64);
        reduce(slf, args, Some(st))
    }

    fn load(&mut self, s: &Bound<'_, PyAny>) -> PyResult<()> {
        let v = crate::floats(s, "state")?;
        let n = Estimator::SLOTS;
        if v.len() != n && v.len() != n + 1 {
            return Err(value_error(format!(
                "state must have {n} entries, got {}",
                v.len()
            )));
        }
        let mut a = [0.0; Estimator::SLOTS];
        a.copy_from_slice(&v[..n]);
        self.inner.check_saved(&a).map_err(bad_state)?;
        let failures = match v.get(n) {
            // Exact in a float up to 2^53, more updates than any run makes.
            Some(&f) if (0.0..=9_007_199_254_740_992.0).contains(&f) && f.fract() == 0.0 => {
                f as u64
            }
            Some(&f) => {
                return Err(value_error(format!(
                    "state[{n}] (the placement failures) must be a whole number >= 0, got {f}"
                )))
            }
            None => self.inner.place_failures(),
        };
        self.inner.load(&a);
        self.inner.set_place_failures(failures);
        Ok(())
    }
}

macro_rules! estimator_class {
    ($name:ident, $kind:expr, $doc:literal, { $($extra:tt)* }) => {
        #[doc = $doc]
        #[pyclass(module = "rotpen._core")]
        pub struct $name(EstimatorBlock);

        #[pymethods]
        impl $name {
            /// `(params, config=None, **fields)`: the fields of a scenario's [estimator] table
            /// (poles, x0, substeps, L, ekf_q, ekf_r, ekf_p0), designed on `params`.
            #[new]
            #[pyo3(signature = (params, config = None, **fields))]
            fn new(
                params: &Bound<'_, PyAny>,
                config: Option<&Bound<'_, PyAny>>,
                fields: Option<&Bound<'_, PyDict>>,
            ) -> PyResult<Self> {
                EstimatorBlock::new($kind, params, config, fields).map(Self)
            }

            /// Moves the estimate to this tick with y = (theta, alpha) (the input of the last
            /// step held, y interpolated linearly from the last sample).
            fn update(&mut self, y: &Bound<'_, PyAny>, dt: &Bound<'_, PyAny>) -> PyResult<()> {
                self.0.update(y, dt)
            }

            /// The input held over the coming step.
            fn set_input(&mut self, u: &Bound<'_, PyAny>) -> PyResult<()> {
                self.0.inner.set_input(number(u, "u")?);
                Ok(())
            }

            /// The estimate (theta, alpha, theta_dot, alpha_dot).
            #[getter]
            fn estimate(&self) -> (f64, f64, f64, f64) {
                tuple4(&self.0.inner.estimate())
            }

            /// Back to the initial estimate x0 (or `x0` if given), nothing held.
            #[pyo3(signature = (x0 = None))]
            fn reset(&mut self, x0: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
                let x0 = match x0 {
                    Some(x) => crate::state(x, "x0")?,
                    None => self.0.config.x0,
                };
                self.0.inner.reset(x0);
                Ok(())
            }

            /// Updates at which the gain placement failed and the previous gain was kept.
            #[getter]
            fn place_failures(&self) -> u64 {
                self.0.inner.place_failures()
            }

            #[getter]
            fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
                to_dict(py, &self.0.config)
            }

            /// The evolving state as floats: the estimate, the held samples, the gain L or
            /// the covariance P, the placement failures.
            #[getter]
            fn get_state(&self) -> Vec<f64> {
                let mut s = self.0.inner.save().to_vec();
                s.push(self.0.inner.place_failures() as f64);
                s
            }

            #[setter]
            fn set_state(&mut self, s: &Bound<'_, PyAny>) -> PyResult<()> {
                self.0.load(s)
            }

            fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
                slf.borrow().0.reduce(slf.as_any())
            }

            fn __setstate__(&mut self, s: &Bound<'_, PyAny>) -> PyResult<()> {
                self.0.load(s)
            }

            $($extra)*
        }
    };
}

estimator_class!(
    LinearObserver,
    EstimatorKind::Linear,
    "The paper's linear observer (Eq. 34) on the upright linearization, discretized exactly.",
    {
        /// The gain L (4 x 2).
        #[getter(L)]
        fn l<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
            match &self.0.inner {
                Estimator::Linear(o) => matrix(py, o.l.as_slice(), 4, 2),
                _ => Err(value_error("not a linear observer")),
            }
        }
    }
);
estimator_class!(
    NonlinearObserver,
    EstimatorKind::Nonlinear,
    "The paper's nonlinear observer (Eq. 45): its gain placed on the Jacobian at every step.",
    {
        /// The gain L (4 x 2) of the last update.
        #[getter(L)]
        fn l<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
            match &self.0.inner {
                Estimator::Nonlinear(o) => matrix(py, o.gain().as_slice(), 4, 2),
                _ => Err(value_error("not a nonlinear observer")),
            }
        }
    }
);
estimator_class!(
    Ekf,
    EstimatorKind::Ekf,
    "A continuous-discrete extended Kalman filter on the same model.",
    {
        /// The error covariance P (4 x 4).
        #[getter(P)]
        fn p<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
            match &self.0.inner {
                Estimator::Ekf(o) => matrix(py, o.covariance().as_slice(), 4, 4),
                _ => Err(value_error("not an EKF")),
            }
        }
    }
);

/// A column-major nalgebra slice as a row-major (rows, cols) array.
fn matrix<'py>(
    py: Python<'py>,
    col_major: &[f64],
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let m: Vec<Vec<f64>> = (0..rows)
        .map(|r| (0..cols).map(|c| col_major[c * rows + r]).collect())
        .collect();
    PyArray2::from_vec2(py, &m).map_err(|e| value_error(e.to_string()))
}

/// Voltage pulses added to the plant input (the loop's `pulses`): a test input.
#[pyclass(module = "rotpen._core")]
pub struct Pulses {
    pulses: Vec<rotpen_core::sim::closed_loop::Pulse>,
}

#[pymethods]
impl Pulses {
    /// `Pulses(pulses)`: a list of {start, duration, amplitude} tables, as a scenario's.
    #[new]
    fn new(pulses: &Bound<'_, PyAny>) -> PyResult<Self> {
        let d = PyDict::new(pulses.py());
        d.set_item("pulses", pulses)?;
        let cfg: rotpen_core::LoopConfig = from_dict(d.as_any())?;
        Ok(Self { pulses: cfg.pulses })
    }

    /// The volts the pulses add at the tick at time t of a loop with control period dt.
    fn voltage(&self, t: &Bound<'_, PyAny>, dt: &Bound<'_, PyAny>) -> PyResult<f64> {
        Ok(rotpen_core::sim::closed_loop::pulse_voltage(
            &self.pulses,
            number(t, "t")?,
            period(dt, "dt")?,
        ))
    }

    /// The pulses as a list of {start, duration, amplitude} dicts.
    #[getter]
    fn pulses<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let items = pyo3::types::PyList::empty(py);
        for p in &self.pulses {
            items.append(to_dict(py, p)?)?;
        }
        Ok(items.into_any())
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let args = vec![slf.borrow().pulses(slf.py())?];
        reduce(slf.as_any(), args, None)
    }

    fn __repr__(&self) -> String {
        format!("Pulses({} pulses)", self.pulses.len())
    }

    fn __len__(&self) -> usize {
        self.pulses.len()
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Pulses>()?;
    m.add_class::<Sensor>()?;
    m.add_class::<Reference>()?;
    m.add_class::<StateFeedback>()?;
    m.add_class::<SwingUp>()?;
    m.add_class::<LinearObserver>()?;
    m.add_class::<NonlinearObserver>()?;
    m.add_class::<Ekf>()?;
    Ok(())
}
