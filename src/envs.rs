//! `VecEnv`: the reinforcement-learning environments of `rotpen_core::rl::vec_env` (N pendulums
//! with rewards, terminations, sensors and autoresets in one call). The Python package
//! `rotpen.envs` wraps it as gymnasium environments; this layer converts and checks arguments
//! and releases the GIL while the envs step. Output arrays are passed in by the caller, so a
//! step allocates nothing here either.

use crate::config::{config_error, schema_list, to_dict, update};
use crate::{integer, pendulum, real_array, value_error, MAX_THREADS};
use numpy::{
    PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyReadwriteArrayDyn, PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use rotpen_core::rl::{EnvConfig, EnvError, StepOut, VecEnv as CoreVecEnv};
use rotpen_core::{Pendulum, NUM_PARAMS};

fn env_error(e: EnvError) -> PyErr {
    match e {
        EnvError::Config(c) => config_error(c),
        e => value_error(e.to_string()),
    }
}

fn task_config(task: &str) -> PyResult<EnvConfig> {
    EnvConfig::for_task(task).ok_or_else(|| {
        value_error(format!(
            "task must be 'swing_up' or 'balance', got {task:?}"
        ))
    })
}

/// The task's configuration with the dict's fields over its defaults, checked.
fn read_config(task: &str, config: Option<&Bound<'_, PyAny>>) -> PyResult<EnvConfig> {
    let mut cfg = task_config(task)?;
    if let Some(c) = config {
        update(&mut cfg, c)?;
    }
    Ok(cfg)
}

/// An output array: exactly this dtype, C-contiguous, `len` elements in the given shape.
fn out_array<'py, T: numpy::Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    shape: &[usize],
    dtype: &str,
) -> PyResult<PyReadwriteArrayDyn<'py, T>> {
    let a = obj.cast::<PyArrayDyn<T>>().map_err(|_| {
        value_error(format!(
            "{name} must be a numpy {dtype} array of shape {shape:?}"
        ))
    })?;
    if a.shape() != shape || !a.is_c_contiguous() {
        return Err(value_error(format!(
            "{name} must be a C-contiguous {dtype} array of shape {shape:?}, got shape {:?}",
            a.shape()
        )));
    }
    a.try_readwrite()
        .map_err(|_| value_error(format!("{name} is borrowed elsewhere")))
}

/// N rotary-pendulum environments stepped together in Rust: the state, rewards, termination,
/// sensor noise and autoresets of all of them in one call with the GIL released. See
/// `rotpen_core::rl::vec_env` for the step's formulas; `rotpen.envs` is the gymnasium API.
#[pyclass(module = "rotpen._core", name = "VecEnv")]
pub struct VecEnv {
    inner: CoreVecEnv,
    /// The actions as f64 (reused).
    actions: Vec<f64>,
    /// Outputs of `step1` (reused).
    one: Option<OneBufs>,
}

struct OneBufs {
    obs: Vec<f32>,
    final_obs: Vec<f32>,
    flags: [bool; 4],
    reward: [f64; 1],
}

#[pymethods]
impl VecEnv {
    /// `task`: "swing_up" or "balance" (its defaults under `config`, a dict of the schema's
    /// fields); `params`: a `rotpen.Params` for every env; `per_env`: give each env its own
    /// model so that `set_pending` can change it at a reset; `threads`: None, one per core.
    #[new]
    #[pyo3(signature = (task, config, params, num_envs, per_env = false, threads = None))]
    fn new(
        py: Python<'_>,
        task: &str,
        config: Option<&Bound<'_, PyAny>>,
        params: &Bound<'_, PyAny>,
        num_envs: &Bound<'_, PyAny>,
        per_env: bool,
        threads: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let cfg = read_config(task, config)?;
        let model = pendulum(params)?;
        let num_envs = integer(num_envs, "num_envs", 1, 1 << 24)?;
        let threads = match threads {
            Some(t) if !t.is_none() => Some(integer(t, "threads", 1, MAX_THREADS)? as usize),
            _ => None,
        };
        let n = num_envs as usize;
        let inner = py
            .detach(|| CoreVecEnv::new(cfg, &[model], n, per_env, threads))
            .map_err(env_error)?;
        let od = inner.obs_dim();
        Ok(Self {
            one: (n == 1).then(|| OneBufs {
                obs: vec![0.0; od],
                final_obs: vec![0.0; od],
                flags: [false; 4],
                reward: [0.0],
            }),
            actions: vec![0.0; n],
            inner,
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.inner.n()
    }

    fn __len__(&self) -> usize {
        self.inner.n()
    }

    #[getter]
    fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }

    #[getter]
    fn threads(&self) -> usize {
        self.inner.threads()
    }

    #[getter]
    fn per_env(&self) -> bool {
        self.inner.per_env()
    }

    /// Steps per episode (None: never truncated).
    #[getter]
    fn max_episode_steps(&self) -> Option<u32> {
        self.inner.config().max_episode_steps
    }

    /// The complete configuration as a dict.
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        to_dict(py, self.inner.config())
    }

    /// Restarts the episode streams of the envs `indices` from `seeds` (64-bit integers).
    fn seed(&mut self, indices: Vec<i64>, seeds: Vec<u64>) -> PyResult<()> {
        if indices.len() != seeds.len() {
            return Err(value_error(format!(
                "seeds must have one entry per index ({}), got {}",
                indices.len(),
                seeds.len()
            )));
        }
        let idx = self.indices(&indices, "indices")?;
        for (i, s) in idx.into_iter().zip(seeds) {
            self.inner.seed(i, s).map_err(env_error)?;
        }
        Ok(())
    }

    /// Parameters for the next episode of the envs `indices`: `rows` (K, NUM_PARAMS) in table order,
    /// each validated (every derived constant is recomputed by `Pendulum::new`).
    fn set_pending(&mut self, indices: Vec<i64>, rows: &Bound<'_, PyAny>) -> PyResult<()> {
        let idx = self.indices(&indices, "indices")?;
        let a = real_array(rows, "rows")?;
        if a.shape() != [idx.len(), NUM_PARAMS] {
            return Err(value_error(format!(
                "rows must have shape ({}, {NUM_PARAMS}), got {:?}",
                idx.len(),
                a.shape()
            )));
        }
        let v = a.as_slice();
        let models = v
            .chunks_exact(NUM_PARAMS)
            .zip(&idx)
            .map(|(row, i)| {
                Pendulum::from_values(row).map_err(|e| value_error(format!("rows (env {i}): {e}")))
            })
            .collect::<PyResult<Vec<_>>>()?;
        for (i, m) in idx.into_iter().zip(models) {
            self.inner.set_pending(i, m).map_err(env_error)?;
        }
        Ok(())
    }

    /// Resets the envs of `mask` ((N,) bool; None: all), writing their first observations
    /// into their rows of `obs` ((N, obs_dim) float32). `states` ((N, 4)): initial states
    /// instead of the drawn ones.
    #[pyo3(signature = (obs, mask = None, states = None))]
    fn reset(
        &mut self,
        py: Python<'_>,
        obs: &Bound<'_, PyAny>,
        mask: Option<&Bound<'_, PyAny>>,
        states: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        let (n, od) = (self.inner.n(), self.inner.obs_dim());
        let mut o = out_array::<f32>(obs, "obs", &[n, od], "float32")?;
        let m = match mask {
            Some(m) => Some(
                m.cast::<PyArrayDyn<bool>>()
                    .ok()
                    .filter(|a| a.shape() == [n])
                    .ok_or_else(|| {
                        value_error(format!("mask must be a bool array of shape ({n},)"))
                    })?
                    .to_vec()
                    .map_err(|e| value_error(e.to_string()))?,
            ),
            None => None,
        };
        let s = match states {
            Some(s) => {
                let a = real_array(s, "states")?;
                if a.shape() != [n, 4] {
                    return Err(value_error(format!(
                        "states must have shape ({n}, 4), got {:?}",
                        a.shape()
                    )));
                }
                Some(a.as_slice().to_vec())
            }
            None => None,
        };
        let o = o.as_slice_mut().map_err(|e| value_error(e.to_string()))?;
        let inner = &mut self.inner;
        py.detach(|| inner.reset(m.as_deref(), s.as_deref(), o))
            .map_err(env_error)
    }

    /// One step of every env: `actions` (N,) or (N, 1) volts; the outputs are written into
    /// `obs` (N, obs_dim) float32, `reward` (N,) float64, `terminated`, `truncated` and
    /// `reset` (N,) bool (the envs reset within this step) and, for same-step autoreset,
    /// `final_obs` (N, obs_dim) float32 (the rows of the envs whose episode ended). Returns
    /// how many envs were reset. A non-finite action is refused before anything changes.
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        py: Python<'_>,
        actions: &Bound<'_, PyAny>,
        obs: &Bound<'_, PyAny>,
        reward: &Bound<'_, PyAny>,
        terminated: &Bound<'_, PyAny>,
        truncated: &Bound<'_, PyAny>,
        reset: &Bound<'_, PyAny>,
        final_obs: &Bound<'_, PyAny>,
    ) -> PyResult<usize> {
        let (n, od) = (self.inner.n(), self.inner.obs_dim());
        let shape_ok = |s: &[usize]| s == [n] || s == [n, 1];
        let bad_shape = |s: &[usize]| {
            value_error(format!(
                "actions must have shape ({n},) or ({n}, 1), got {s:?}"
            ))
        };
        // float32 (gymnasium's action dtype) is read as it is, without a numpy conversion.
        match actions.cast::<PyArrayDyn<f32>>() {
            Ok(a) if a.is_c_contiguous() => {
                if !shape_ok(a.shape()) {
                    return Err(bad_shape(a.shape()));
                }
                let a = a.readonly();
                let v = a.as_slice().map_err(|e| value_error(e.to_string()))?;
                for (d, s) in self.actions.iter_mut().zip(v) {
                    *d = f64::from(*s);
                }
            }
            _ => {
                let a = real_array(actions, "actions")?;
                if !shape_ok(&a.shape()) {
                    return Err(bad_shape(&a.shape()));
                }
                self.actions.copy_from_slice(a.as_slice());
            }
        }
        let mut o = out_array::<f32>(obs, "obs", &[n, od], "float32")?;
        let mut f = out_array::<f32>(final_obs, "final_obs", &[n, od], "float32")?;
        let mut r = out_array::<f64>(reward, "reward", &[n], "float64")?;
        let mut te = out_array::<bool>(terminated, "terminated", &[n], "bool")?;
        let mut tr = out_array::<bool>(truncated, "truncated", &[n], "bool")?;
        let mut re = out_array::<bool>(reset, "reset", &[n], "bool")?;
        let slice = |e: numpy::AsSliceError| value_error(e.to_string());
        let out = StepOut {
            obs: o.as_slice_mut().map_err(slice)?,
            reward: r.as_slice_mut().map_err(slice)?,
            terminated: te.as_slice_mut().map_err(slice)?,
            truncated: tr.as_slice_mut().map_err(slice)?,
            reset: re.as_slice_mut().map_err(slice)?,
            final_obs: f.as_slice_mut().map_err(slice)?,
        };
        let (inner, acts) = (&mut self.inner, &self.actions);
        py.detach(|| inner.step(acts, out)).map_err(env_error)
    }

    /// One step of a single env (N = 1): (obs, reward, terminated, truncated, success,
    /// catch_time, max_abs_alpha_after_catch) with obs a new float32 array and the last three
    /// the episode's so far (catch_time in s, NaN if not caught). The same step as `step`,
    /// without its buffers.
    fn step1<'py>(&mut self, py: Python<'py>, action: f64) -> PyResult<Bound<'py, PyTuple>> {
        let b = self
            .one
            .as_mut()
            .ok_or_else(|| value_error("step1 is for a single env (num_envs = 1); use step"))?;
        let [te, tr, re, _] = &mut b.flags;
        let out = StepOut {
            obs: &mut b.obs,
            reward: &mut b.reward,
            terminated: std::slice::from_mut(te),
            truncated: std::slice::from_mut(tr),
            reset: std::slice::from_mut(re),
            final_obs: &mut b.final_obs,
        };
        self.inner.step(&[action], out).map_err(env_error)?;
        let obs = PyArray1::from_slice(py, &b.obs);
        let st = self.inner.episode_stats(0).map_err(env_error)?;
        let dt = self.inner.config().dt;
        let catch_time = st.catch_step.map_or(f64::NAN, |k| f64::from(k) * dt);
        (
            obs,
            b.reward[0],
            b.flags[0],
            b.flags[1],
            st.success,
            catch_time,
            st.max_abs_alpha_after_catch,
        )
            .into_pyobject(py)
    }

    /// Every env's episode statistics written into `success` (N,) bool, `catch_time` (N,)
    /// float64 (s, NaN if not caught) and `max_abs_alpha_after_catch` (N,) float64 (rad, NaN
    /// if not caught): of the episodes so far, or with `last` of each env's last episode that
    /// ended (what a step that ended it reports).
    #[pyo3(signature = (success, catch_time, max_abs_alpha_after_catch, last = false))]
    fn stats(
        &self,
        success: &Bound<'_, PyAny>,
        catch_time: &Bound<'_, PyAny>,
        max_abs_alpha_after_catch: &Bound<'_, PyAny>,
        last: bool,
    ) -> PyResult<()> {
        let n = self.inner.n();
        let mut s = out_array::<bool>(success, "success", &[n], "bool")?;
        let mut c = out_array::<f64>(catch_time, "catch_time", &[n], "float64")?;
        let mut m = out_array::<f64>(
            max_abs_alpha_after_catch,
            "max_abs_alpha_after_catch",
            &[n],
            "float64",
        )?;
        let slice = |e: numpy::AsSliceError| value_error(e.to_string());
        let (s, c, m) = (
            s.as_slice_mut().map_err(slice)?,
            c.as_slice_mut().map_err(slice)?,
            m.as_slice_mut().map_err(slice)?,
        );
        let dt = self.inner.config().dt;
        for i in 0..n {
            let st = if last {
                self.inner.final_stats(i)
            } else {
                self.inner.episode_stats(i)
            }
            .map_err(env_error)?;
            s[i] = st.success;
            c[i] = st.catch_step.map_or(f64::NAN, |k| f64::from(k) * dt);
            m[i] = st.max_abs_alpha_after_catch;
        }
        Ok(())
    }

    /// The voltage each env applied over its last step, shape (N,) (0 after a reset).
    #[getter]
    fn last_u<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let v = (0..self.inner.n())
            .map(|i| self.inner.last_u(i))
            .collect::<Result<Vec<_>, _>>()
            .map_err(env_error)?;
        Ok(PyArray1::from_vec(py, v))
    }

    /// Everything that decides the envs' future as a float64 array (see `restore`).
    fn snapshot<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_vec(py, self.inner.snapshot())
    }

    /// Restores a `snapshot` of a vector with the same configuration and size, every value
    /// checked (refused: a ValueError, nothing changes).
    fn restore(&mut self, snapshot: &Bound<'_, PyAny>) -> PyResult<()> {
        let a = real_array(snapshot, "snapshot")?;
        self.inner.restore(a.as_slice()).map_err(env_error)
    }

    /// The states [theta, alpha, theta_dot, alpha_dot], shape (N, 4) (a copy).    /// The states [theta, alpha, theta_dot, alpha_dot], shape (N, 4) (a copy).
    #[getter]
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let n = self.inner.n();
        let mut v = Vec::with_capacity(4 * n);
        for i in 0..n {
            v.extend(self.inner.state(i).map_err(env_error)?);
        }
        PyArray1::from_vec(py, v).reshape([n, 4])
    }

    /// Steps taken in each env's current episode, shape (N,).
    #[getter]
    fn episode_steps<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<u32>>> {
        let v = (0..self.inner.n())
            .map(|i| self.inner.episode_steps(i))
            .collect::<Result<Vec<_>, _>>()
            .map_err(env_error)?;
        Ok(PyArray1::from_vec(py, v))
    }

    /// Env i's current parameters, NUM_PARAMS values in table order.
    fn params(&self, i: i64) -> PyResult<Vec<f64>> {
        let i = self.indices(&[i], "i")?[0];
        Ok(self
            .inner
            .model(i)
            .map_err(env_error)?
            .params()
            .to_array()
            .to_vec())
    }

    fn __repr__(&self) -> String {
        format!(
            "VecEnv(num_envs={}, obs_dim={}, threads={})",
            self.inner.n(),
            self.inner.obs_dim(),
            self.inner.threads()
        )
    }
}

impl VecEnv {
    fn indices(&self, idx: &[i64], name: &str) -> PyResult<Vec<usize>> {
        let n = self.inner.n();
        idx.iter()
            .map(|&i| {
                if (0..n as i64).contains(&i) {
                    Ok(i as usize)
                } else {
                    Err(value_error(format!(
                        "{name}: env index {i} out of range 0..{n}"
                    )))
                }
            })
            .collect()
    }
}

/// The complete configuration of a task ("swing_up" or "balance") with the dict's fields
/// over its defaults, checked (a ConfigError naming the field).
#[pyfunction]
#[pyo3(signature = (task, config = None))]
fn env_config<'py>(
    py: Python<'py>,
    task: &str,
    config: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    to_dict(py, &read_config(task, config)?)
}

/// The environments' configuration schema: one dict per field (path, kind, unit, doc, ...),
/// with the defaults of the swing-up task.
#[pyfunction]
fn env_schema(py: Python<'_>) -> PyResult<Bound<'_, pyo3::types::PyList>> {
    schema_list::<EnvConfig>(py)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<VecEnv>()?;
    m.add_function(wrap_pyfunction!(env_config, m)?)?;
    m.add_function(wrap_pyfunction!(env_schema, m)?)?;
    Ok(())
}
