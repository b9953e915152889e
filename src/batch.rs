//! `BatchPlant`: N pendulums (own parameters, state and input each) stepped together by the
//! SIMD + rayon kernel of `rotpen_core::batch`. Arrays cross without copies when they are
//! C-contiguous float64 already; the GIL is released while the kernel runs.

use crate::{pendulum, value_error};
use numpy::{
    PyArray2, PyArray3, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use rotpen_core::batch::{BatchError, BatchPlant as CoreBatch, Kernel};
use rotpen_core::{Params, Pendulum, NUM_PARAMS};

/// `obj` as a C-contiguous float64 array: itself when it already is one (no copy), else
/// `numpy.ascontiguousarray(obj, dtype=float64)`.
fn f64_array<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<PyReadonlyArrayDyn<'py, f64>> {
    if let Ok(a) = obj.cast::<PyArrayDyn<f64>>() {
        if a.is_c_contiguous() {
            return Ok(a.readonly());
        }
    }
    let py = obj.py();
    let kw = PyDict::new(py);
    kw.set_item("dtype", "float64")?;
    let arr = py
        .import("numpy")?
        .getattr("ascontiguousarray")?
        .call((obj,), Some(&kw))
        .map_err(|e| value_error(format!("{name} must be an array of numbers: {e}")))?;
    let arr = arr
        .cast_into::<PyArrayDyn<f64>>()
        .map_err(|_| value_error(format!("{name} must be an array of numbers")))?;
    Ok(arr.readonly())
}

/// The array's shape must equal `want` (None: any extent).
fn check_shape(
    a: &PyReadonlyArrayDyn<'_, f64>,
    want: &[Option<usize>],
    name: &str,
    spec: &str,
) -> PyResult<()> {
    let shape = a.shape();
    let ok = shape.len() == want.len()
        && shape
            .iter()
            .zip(want)
            .all(|(s, w)| w.is_none_or(|w| *s == w));
    if ok {
        Ok(())
    } else {
        Err(value_error(format!(
            "{name} must have shape {spec}, got shape {shape:?}"
        )))
    }
}

fn first_nonfinite(v: &[f64]) -> Option<usize> {
    v.iter().position(|x| !x.is_finite())
}

fn check_dt(dt: f64) -> PyResult<()> {
    if dt.is_finite() && dt > 0.0 {
        Ok(())
    } else {
        Err(value_error(format!("dt must be finite and > 0, got {dt}")))
    }
}

/// A run's error as a ValueError naming the argument (u is `steps x n`, or `n` for a step).
fn batch_error(e: BatchError, n: usize, one_step: bool) -> PyErr {
    match e {
        BatchError::BadStep(dt) => value_error(format!("dt must be finite and > 0, got {dt}")),
        BatchError::BadInput { index, value } if one_step => value_error(format!("u[{index}] = {value} is not finite")),
        BatchError::BadInput { index, value } => {
            value_error(format!("u[{}, {}] = {value} is not finite", index / n.max(1), index % n.max(1)))
        }
        BatchError::Diverged { step, pendulum } => value_error(format!(
            "step {step}: pendulum {pendulum}: the step made the state non-finite; nothing was advanced"
        )),
        e => value_error(e.to_string()),
    }
}

/// A validated model from one row of a (N, 16) parameter array.
fn model_row(row: &[f64], i: usize) -> PyResult<Pendulum> {
    let arr: [f64; NUM_PARAMS] = row
        .try_into()
        .map_err(|_| value_error("params rows must have 16 values"))?;
    Params::from_array(&arr)
        .and_then(Pendulum::new)
        .map_err(|e| value_error(format!("params[{i}]: {e}")))
}

/// The models: one `rotpen.Params` (or 16 numbers) for all, a sequence of N of them, or a
/// (N, 16) array in table order. Returned as (count, rows of 16 values) to be streamed.
enum Models<'py> {
    One(Pendulum),
    List(Vec<Pendulum>),
    Rows(PyReadonlyArrayDyn<'py, f64>),
}

fn models<'py>(obj: &Bound<'py, PyAny>, n: usize) -> PyResult<Models<'py>> {
    if matches!(obj.getattr("values"), Ok(v) if !v.is_callable()) {
        return Ok(Models::One(pendulum(obj)?));
    }
    if let Ok(a) = obj.cast::<numpy::PyUntypedArray>() {
        if a.ndim() == 2 {
            let arr = f64_array(obj, "params")?;
            check_shape(
                &arr,
                &[Some(n), Some(NUM_PARAMS)],
                "params",
                &format!("({n}, {NUM_PARAMS})"),
            )?;
            let rows = arr.as_slice().map_err(|e| value_error(e.to_string()))?;
            for (i, row) in rows.chunks_exact(NUM_PARAMS).enumerate() {
                model_row(row, i)?;
            }
            return Ok(Models::Rows(arr));
        }
        return Ok(Models::One(pendulum(obj)?));
    }
    let seq: Vec<Bound<'_, PyAny>> = if let Ok(l) = obj.cast::<PyList>() {
        l.iter().collect()
    } else if let Ok(t) = obj.cast::<PyTuple>() {
        t.iter().collect()
    } else {
        return Ok(Models::One(pendulum(obj)?));
    };
    // A flat sequence of numbers is one parameter set in table order.
    if seq.first().is_some_and(|x| x.extract::<f64>().is_ok()) {
        return Ok(Models::One(pendulum(obj)?));
    }
    if seq.len() != n {
        return Err(value_error(format!(
            "params must be one rotpen.Params or a list of N = {n} (one per row of x0), got a list of {}",
            seq.len()
        )));
    }
    let list = seq
        .iter()
        .enumerate()
        .map(|(i, p)| {
            pendulum(p).map_err(|e| value_error(format!("params[{i}]: {}", e.value(obj.py()))))
        })
        .collect::<PyResult<Vec<_>>>()?;
    Ok(Models::List(list))
}

/// N rotary pendulums, each with its own parameters, state and input, integrated exactly as
/// `Plant` does (RK4, integer substeps, input held over each step), vectorized across
/// pendulums (SIMD lanes, a vectorized sin/cos) and across cores (`threads`).
#[pyclass(module = "rotpen._core", name = "BatchPlant")]
pub struct BatchPlant {
    inner: CoreBatch,
    x0: Vec<f64>,
}

#[pymethods]
impl BatchPlant {
    #[new]
    #[pyo3(signature = (params, x0, substeps = 1, threads = None, exact = false))]
    fn new(
        py: Python<'_>,
        params: &Bound<'_, PyAny>,
        x0: &Bound<'_, PyAny>,
        substeps: i64,
        threads: Option<i64>,
        exact: bool,
    ) -> PyResult<Self> {
        let x = f64_array(x0, "x0")?;
        check_shape(&x, &[None, Some(4)], "x0", "(N, 4)")?;
        let x0v = x
            .as_slice()
            .map_err(|e| value_error(e.to_string()))?
            .to_vec();
        if let Some(i) = first_nonfinite(&x0v) {
            return Err(value_error(format!(
                "x0[{}, {}] = {} is not finite",
                i / 4,
                i % 4,
                x0v[i]
            )));
        }
        let n = x0v.len() / 4;
        if !(1..=10_000).contains(&substeps) {
            return Err(value_error(format!(
                "substeps must be in 1..=10000, got {substeps}"
            )));
        }
        let threads = match threads {
            None => None,
            Some(t) if (1..=1024).contains(&t) => Some(t as usize),
            Some(t) => {
                return Err(value_error(format!(
                    "threads must be None or in 1..=1024, got {t}"
                )))
            }
        };
        let kernel = if exact { Kernel::Exact } else { Kernel::best() };
        let ms = models(params, n)?;
        let x0c = x0v.clone();
        let (one, list, rows) = match &ms {
            Models::One(m) => (Some(*m), None, None),
            Models::List(l) => (None, Some(l.as_slice()), None),
            Models::Rows(r) => (
                None,
                None,
                Some(r.as_slice().map_err(|e| value_error(e.to_string()))?),
            ),
        };
        let built = py.detach(move || match (one, list, rows) {
            (Some(m), _, _) => {
                CoreBatch::from_models(1, |_| m, x0c, substeps as u32, threads, kernel)
            }
            (_, Some(l), _) => CoreBatch::new(l, x0c, substeps as u32, threads, kernel),
            (_, _, r) => {
                let r = r.unwrap_or_default();
                CoreBatch::from_models(
                    n,
                    // Validated in `models`.
                    |i| {
                        model_row(&r[i * NUM_PARAMS..(i + 1) * NUM_PARAMS], i)
                            .unwrap_or_else(|_| Pendulum::paper())
                    },
                    x0c,
                    substeps as u32,
                    threads,
                    kernel,
                )
            }
        });
        let inner = built.map_err(|e| value_error(e.to_string()))?;
        Ok(Self { inner, x0: x0v })
    }

    /// Holds u[i] volts on pendulum i for dt seconds (u of shape (N,)); returns the new (N, 4)
    /// state (a fresh array). On bad input or divergence nothing is advanced.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        u: &Bound<'py, PyAny>,
        dt: f64,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let n = self.inner.n();
        let ua = f64_array(u, "u")?;
        check_shape(&ua, &[Some(n)], "u", &format!("({n},)"))?;
        check_dt(dt)?;
        let us = ua.as_slice().map_err(|e| value_error(e.to_string()))?;
        // SAFETY: a fresh, C-contiguous array: no other reference to its memory exists, and the
        // kernel writes all of it before it is returned (it is dropped on error).
        let out = unsafe { PyArray2::<f64>::new(py, [n, 4], false) };
        let slice = unsafe { out.as_slice_mut() }.map_err(|e| value_error(e.to_string()))?;
        let inner = &self.inner;
        py.detach(|| inner.advance_into(us, dt, false, slice))
            .map_err(|e| batch_error(e, n, true))?;
        self.inner.commit(slice, 1, dt);
        Ok(out)
    }

    /// Applies u[k, i] on pendulum i over step k for each of the steps rows of u (shape
    /// (steps, N)) in one call with the GIL released. Returns every state, shape
    /// (steps, N, 4), or with record=False only the final state (N, 4) (faster, less memory).
    /// On bad input or divergence nothing is advanced.
    #[pyo3(signature = (u, dt, record = true))]
    fn run<'py>(
        &mut self,
        py: Python<'py>,
        u: &Bound<'py, PyAny>,
        dt: f64,
        record: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let n = self.inner.n();
        let ua = f64_array(u, "u")?;
        check_shape(&ua, &[None, Some(n)], "u", &format!("(steps, {n})"))?;
        check_dt(dt)?;
        let steps = ua.shape()[0];
        let us = ua.as_slice().map_err(|e| value_error(e.to_string()))?;
        let inner = &self.inner;
        if record {
            // numpy.empty, so that a recording too large for memory is a MemoryError.
            let out = py
                .import("numpy")?
                .call_method1("empty", ((steps, n, 4),))?
                .cast_into::<PyArray3<f64>>()
                .map_err(|e| value_error(e.to_string()))?;
            let slice = unsafe { out.as_slice_mut() }.map_err(|e| value_error(e.to_string()))?;
            py.detach(|| inner.advance_into(us, dt, true, slice))
                .map_err(|e| batch_error(e, n, false))?;
            if steps > 0 {
                self.inner.commit(&slice[(steps - 1) * n * 4..], steps, dt);
            }
            Ok(out.into_any())
        } else {
            // SAFETY: as in `step`.
            let out = unsafe { PyArray2::<f64>::new(py, [n, 4], false) };
            let slice = unsafe { out.as_slice_mut() }.map_err(|e| value_error(e.to_string()))?;
            py.detach(|| inner.advance_into(us, dt, false, slice))
                .map_err(|e| batch_error(e, n, false))?;
            self.inner.commit(slice, steps, dt);
            Ok(out.into_any())
        }
    }

    /// Current states, shape (N, 4) (a copy).
    #[getter]
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        numpy::PyArray1::from_slice(py, &self.inner.state).reshape([self.inner.n(), 4])
    }

    /// Back to `x0` (shape (N, 4); default: the initial states) at t = 0.
    #[pyo3(signature = (x0 = None))]
    fn reset(&mut self, x0: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        if let Some(x) = x0 {
            let n = self.inner.n();
            let a = f64_array(x, "x0")?;
            check_shape(&a, &[Some(n), Some(4)], "x0", &format!("({n}, 4)"))?;
            let v = a.as_slice().map_err(|e| value_error(e.to_string()))?;
            if let Some(i) = first_nonfinite(v) {
                return Err(value_error(format!(
                    "x0[{}, {}] = {} is not finite",
                    i / 4,
                    i % 4,
                    v[i]
                )));
            }
            self.x0.copy_from_slice(v);
        }
        self.inner
            .reset(&self.x0)
            .map_err(|e| value_error(e.to_string()))
    }

    /// Number of pendulums.
    #[getter]
    fn n(&self) -> usize {
        self.inner.n()
    }

    fn __len__(&self) -> usize {
        self.inner.n()
    }

    /// Simulated time in s.
    #[getter]
    fn t(&self) -> f64 {
        self.inner.t
    }

    #[getter]
    fn substeps(&self) -> u32 {
        self.inner.substeps()
    }

    /// Worker threads (1: the calling thread only).
    #[getter]
    fn threads(&self) -> usize {
        self.inner.threads()
    }

    /// The kernel in use: "avx2", "x8", "x4" (vectorized sin/cos) or "exact" (libm sin/cos,
    /// bit-identical to Plant).
    #[getter]
    fn kernel(&self) -> String {
        format!("{:?}", self.inner.kernel()).to_lowercase()
    }

    fn __repr__(&self) -> String {
        format!(
            "BatchPlant(n={}, t={}, substeps={}, threads={}, kernel={})",
            self.inner.n(),
            self.inner.t,
            self.inner.substeps(),
            self.inner.threads(),
            self.kernel()
        )
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<BatchPlant>()
}
