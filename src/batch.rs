//! `BatchPlant`: N pendulums (own parameters, state and input each) stepped together by the
//! SIMD + thread kernel of `rotpen_core::plant::batch`. Arrays cross without copies when they are
//! C-contiguous float64 already; the GIL is released while the kernel runs (when the call is
//! long enough for that to pay).

use crate::plant::MAX_SUBSTEPS;
use crate::{
    boolean, empty_array, integer, memory_error, pendulum, real, real_array, value_error, RealArray,
};
use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyList, PyString, PyTuple};
use rotpen_core::plant::batch::{BatchError, BatchPlant as CoreBatch, Kernel};
use rotpen_core::{Pendulum, NUM_PARAMS};

/// Pendulum-substeps below which a call keeps the GIL: releasing and taking it back costs
/// more than the work.
const DETACH_MIN_WORK: usize = 256;

/// The array's shape must equal `want` (None: any extent).
fn check_shape(shape: &[usize], want: &[Option<usize>], name: &str, spec: &str) -> PyResult<()> {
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

/// An error of the core as a ValueError naming the argument (u is `steps x n`, or `n` for a
/// step), or a MemoryError.
fn batch_error(e: BatchError, n: usize, one_step: bool) -> PyErr {
    let n = n.max(1);
    match e {
        BatchError::BadStep(dt) => value_error(format!("dt must be finite and > 0, got {dt:?}")),
        BatchError::BadInput { index, value } if one_step => {
            value_error(format!("u[{index}] = {value:?} is not finite"))
        }
        BatchError::BadInput { index, value } => value_error(format!(
            "u[{}, {}] = {value:?} is not finite",
            index / n,
            index % n
        )),
        e @ BatchError::Diverged { .. } => {
            value_error(format!("{e} (u, dt); nothing was advanced"))
        }
        e @ BatchError::TooLong { .. } => value_error(format!("dt, substeps: {e}")),
        BatchError::OutOfMemory { what, bytes } => memory_error(what, bytes),
        e @ BatchError::UnsupportedKernel(_) => value_error(format!("kernel: {e}")),
        e @ BatchError::Threads { .. } => value_error(format!("threads: {e}")),
        e => value_error(e.to_string()),
    }
}

/// A validated model from one row of a (N, NUM_PARAMS) parameter array.
fn model_row(row: &[f64]) -> Result<Pendulum, String> {
    Pendulum::from_values(row).map_err(|e| e.to_string())
}

/// The models: one `rotpen.Params` (or NUM_PARAMS numbers) for all, a sequence of N of them, or a
/// (N, NUM_PARAMS) array in table order (streamed from the array, each row validated as the batch is
/// built).
enum Models<'py> {
    One(Pendulum),
    List(Vec<Pendulum>),
    Rows(RealArray<'py>),
}

fn models<'py>(obj: &Bound<'py, PyAny>, n: usize) -> PyResult<Models<'py>> {
    if matches!(obj.getattr("values"), Ok(v) if !v.is_callable()) {
        return Ok(Models::One(pendulum(obj)?));
    }
    if let Ok(a) = obj.cast::<PyUntypedArray>() {
        if a.ndim() == 2 {
            let arr = real_array(obj, "params")?;
            check_shape(
                &arr.shape(),
                &[Some(n), Some(NUM_PARAMS)],
                "params",
                &format!("({n}, {NUM_PARAMS})"),
            )?;
            // Validated row by row as the batch is built.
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
    if seq.first().is_some_and(|x| real(x, "params").is_ok()) {
        return Ok(Models::One(pendulum(obj)?));
    }
    if seq.len() != n {
        return Err(value_error(format!(
            "params must be one rotpen.Params or a list of N = {n} (one per row of x0), got a list of {}",
            seq.len()
        )));
    }
    let mut list = crate::try_with_capacity::<Pendulum>(n, "the models")?;
    for (i, p) in seq.iter().enumerate() {
        list.push(
            pendulum(p).map_err(|e| value_error(format!("params[{i}]: {}", e.value(obj.py()))))?,
        );
    }
    Ok(Models::List(list))
}

/// The names of every kernel, quoted, for messages.
fn kernel_names() -> String {
    Kernel::ALL
        .iter()
        .map(|k| format!("{:?}", k.name()))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The kernel named `name`, which this CPU must run; else a ValueError that lists
/// `choices` (what else the argument takes, e.g. `None`) and every kernel name.
pub(crate) fn available_kernel(name: &str, choices: &str) -> PyResult<Kernel> {
    let k = Kernel::from_name(name).ok_or_else(|| {
        value_error(format!(
            "kernel must be {choices} or one of {}, got {name:?}",
            kernel_names()
        ))
    })?;
    if !k.available() {
        return Err(batch_error(BatchError::UnsupportedKernel(k), 0, false));
    }
    Ok(k)
}

/// The kernel from `kernel=` (a name) and `exact=`.
fn kernel_arg(kernel: Option<&Bound<'_, PyAny>>, exact: bool) -> PyResult<Kernel> {
    let Some(k) = kernel.filter(|k| !k.is_none()) else {
        return Ok(if exact { Kernel::Exact } else { Kernel::best() });
    };
    let name = k.cast::<PyString>().map_err(|_| {
        value_error(format!(
            "kernel must be None or one of {}, got {k}",
            kernel_names()
        ))
    })?;
    let name = name.to_cow()?;
    if exact && Kernel::from_name(&name).is_some_and(|k| k != Kernel::Exact) {
        return Err(value_error(format!(
            "kernel = {name:?} contradicts exact=True (which is kernel=\"exact\")"
        )));
    }
    available_kernel(&name, "None")
}

/// An `out=` argument: a writable C-contiguous float64 array of the given shape.
fn out_arg<'py>(out: &Bound<'py, PyAny>, shape: &[usize]) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let spec = format!("{shape:?}");
    let a = out.cast::<PyArrayDyn<f64>>().map_err(|_| {
        value_error(format!(
            "out must be a float64 numpy array of shape {spec}, got {}",
            out.get_type().name().map_or("?".into(), |n| n.to_string())
        ))
    })?;
    check_shape(
        a.shape(),
        &shape.iter().map(|&s| Some(s)).collect::<Vec<_>>(),
        "out",
        &spec,
    )?;
    if !a.is_c_contiguous() {
        return Err(value_error("out must be C-contiguous"));
    }
    Ok(a.clone())
}

/// N rotary pendulums, each with its own parameters, state and input, integrated exactly as
/// `Plant` does (RK4, integer substeps, input held over each step), vectorized across
/// pendulums (SIMD lanes, with the plant's own sin/cos) and across cores (`threads`): every
/// kernel is bit-identical to N `Plant`s.
///
/// Arguments:
///     params: one rotpen.Params for all, a list of N, or an (N, NUM_PARAMS) array in table order.
///     x0: (N, 4) initial states [theta, alpha, theta_dot, alpha_dot] (rad, rad/s).
///     substeps: RK4 steps per step, 1..=10000.
///     threads: worker threads (None: one per core; 1: the calling thread only). Results do
///         not depend on it.
///     exact: the same as kernel="exact" (kept: every kernel is now bit-identical to N `Plant`s).
///     kernel: force a kernel: "avx512", "avx2", "x8", "x4" (all give the same bits) or
///         "exact" (the fastest this CPU runs); None picks the fastest. A kernel the CPU lacks
///         is a ValueError.
///
/// Inputs are volts, applied as given (not clamped to V_max). Bad input (a ValueError naming
/// the argument), a substep beyond a model's RK4 stability limit, or a divergence (a state
/// leaving the valid range) advance nothing.
#[pyclass(module = "rotpen._core", name = "BatchPlant")]
pub struct BatchPlant {
    inner: CoreBatch,
    x0: Vec<f64>,
}

#[pymethods]
impl BatchPlant {
    #[new]
    #[pyo3(signature = (params, x0, substeps = None, threads = None, exact = None, kernel = None),
           text_signature = "(params, x0, substeps=2, threads=None, exact=False, kernel=None)")]
    fn new(
        py: Python<'_>,
        params: &Bound<'_, PyAny>,
        x0: &Bound<'_, PyAny>,
        substeps: Option<&Bound<'_, PyAny>>,
        threads: Option<&Bound<'_, PyAny>>,
        exact: Option<&Bound<'_, PyAny>>,
        kernel: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let substeps = match substeps {
            Some(s) => integer(s, "substeps", 1, MAX_SUBSTEPS)? as u32,
            None => rotpen_core::plant::DEFAULT_SUBSTEPS,
        };
        let threads = match threads.filter(|t| !t.is_none()) {
            None => None,
            Some(t) => Some(integer(t, "threads", 1, crate::MAX_THREADS)? as usize),
        };
        let exact = exact.map_or(Ok(false), |e| boolean(e, "exact"))?;
        let kernel = kernel_arg(kernel, exact)?;
        let x = real_array(x0, "x0")?;
        check_shape(&x.shape(), &[None, Some(4)], "x0", "(N, 4)")?;
        let n = x.shape()[0];
        let ms = models(params, n)?;
        // Two copies: the batch's state, and the initial state kept for reset().
        let state = crate::try_copy(x.as_slice(), "the batch state")?;
        let x0v = crate::try_copy(x.as_slice(), "the initial state")?;
        drop(x);
        let (one, list, rows) = match &ms {
            Models::One(m) => (Some(*m), None, None),
            Models::List(l) => (None, Some(l.as_slice()), None),
            Models::Rows(r) => (None, None, Some(r.as_slice())),
        };
        let built = py.detach(move || match (one, list, rows) {
            (Some(m), _, _) => CoreBatch::from_models(1, |_| m, state, substeps, threads, kernel),
            (_, Some(l), _) => CoreBatch::new(l, state, substeps, threads, kernel),
            (_, _, r) => {
                let r = r.unwrap_or_default();
                CoreBatch::try_from_models(
                    n,
                    |i| model_row(&r[i * NUM_PARAMS..(i + 1) * NUM_PARAMS]),
                    state,
                    substeps,
                    threads,
                    kernel,
                )
            }
        });
        let inner = built.map_err(|e| match e {
            BatchError::BadState { .. } => value_error(e.to_string()),
            e => batch_error(e, n, false),
        })?;
        Ok(Self { inner, x0: x0v })
    }

    /// Holds u[i] volts on pendulum i for dt seconds (u of shape (N,)); returns the new (N, 4)
    /// state: a fresh array, or `out` (a C-contiguous float64 (N, 4) array, written in place,
    /// no allocation). On bad input or divergence nothing is advanced.
    #[pyo3(signature = (u, dt, out = None))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        u: &Bound<'py, PyAny>,
        dt: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let n = self.inner.n();
        let dt = real(dt, "dt")?;
        let out = out.filter(|o| !o.is_none());
        if let Some(r) = self.step_fast(py, u, dt, out) {
            return r;
        }
        let ua = real_array(u, "u")?;
        check_shape(&ua.shape(), &[Some(n)], "u", &format!("({n},)"))?;
        let target = match out {
            Some(o) => out_arg(o, &[n, 4])?,
            // SAFETY: the kernel writes every element before the array is returned; on error
            // it is dropped unseen.
            None => unsafe { empty_array(py, &[n, 4])? },
        };
        let mut rw = target.try_readwrite().map_err(|e| {
            value_error(format!(
                "out must be writable and not share memory with u: {e}"
            ))
        })?;
        let slice = rw
            .as_slice_mut()
            .map_err(|e| value_error(format!("out: {e}")))?;
        self.step_slices(py, ua.as_slice(), dt, slice)?;
        drop(rw);
        Ok(target.into_any())
    }

    /// Applies u[k, i] on pendulum i over step k for each of the steps rows of u (shape
    /// (steps, N)) in one call with the GIL released. Returns every state, shape
    /// (steps, N, 4), or with record=False only the final state (N, 4) (faster, less memory).
    /// On bad input or divergence nothing is advanced.
    #[pyo3(signature = (u, dt, record = None), text_signature = "($self, u, dt, record=True)")]
    fn run<'py>(
        &mut self,
        py: Python<'py>,
        u: &Bound<'py, PyAny>,
        dt: &Bound<'py, PyAny>,
        record: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let n = self.inner.n();
        let dt = real(dt, "dt")?;
        let record = record.map_or(Ok(true), |r| boolean(r, "record"))?;
        let ua = real_array(u, "u")?;
        check_shape(&ua.shape(), &[None, Some(n)], "u", &format!("(steps, {n})"))?;
        let steps = ua.shape()[0];
        let us = ua.as_slice();
        self.inner
            .check(us, dt)
            .map_err(|e| batch_error(e, n, false))?;
        let shape: &[usize] = if record { &[steps, n, 4] } else { &[n, 4] };
        // SAFETY: as in `step`.
        let out = unsafe { empty_array(py, shape)? };
        let mut rw = out
            .try_readwrite()
            .map_err(|e| value_error(e.to_string()))?;
        let slice = rw.as_slice_mut().map_err(|e| value_error(e.to_string()))?;
        let inner = &self.inner;
        py.detach(|| inner.advance_into(us, dt, record, slice))
            .map_err(|e| batch_error(e, n, false))?;
        if steps > 0 {
            let last = if record {
                &slice[(steps - 1) * n * 4..]
            } else {
                &slice[..]
            };
            self.inner.commit(last, steps, dt);
        }
        drop(rw);
        Ok(out.into_any())
    }

    /// Current states, shape (N, 4) (a copy).
    #[getter]
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        // SAFETY: filled below before it is returned.
        let out = unsafe { empty_array(py, &[self.inner.n(), 4])? };
        out.try_readwrite()
            .map_err(|e| value_error(e.to_string()))?
            .as_slice_mut()
            .map_err(|e| value_error(e.to_string()))?
            .copy_from_slice(&self.inner.state);
        Ok(out.into_any())
    }

    /// Back to `x0` (shape (N, 4); default: the initial states) at t = 0.
    #[pyo3(signature = (x0 = None))]
    fn reset(&mut self, x0: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        if let Some(x) = x0.filter(|x| !x.is_none()) {
            let n = self.inner.n();
            let a = real_array(x, "x0")?;
            check_shape(&a.shape(), &[Some(n), Some(4)], "x0", &format!("({n}, 4)"))?;
            // Checked by the core (range included) before anything is kept.
            self.inner
                .reset(a.as_slice())
                .map_err(|e| value_error(e.to_string()))?;
            self.x0.copy_from_slice(a.as_slice());
            return Ok(());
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

    /// The largest RK4 substep dt / substeps accepted (the smallest stability limit of the
    /// models), in s.
    #[getter]
    fn h_max(&self) -> f64 {
        self.inner.h_max()
    }

    /// The kernel in use: "avx512", "avx2", "x8", "x4" or "exact" (the fastest this CPU runs;
    /// all are bit-identical to Plant).
    #[getter]
    fn kernel(&self) -> &'static str {
        self.inner.kernel().name()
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

impl BatchPlant {
    /// The kernel on checked slices, without the GIL when the work is worth it.
    fn step_slices(
        &mut self,
        py: Python<'_>,
        us: &[f64],
        dt: f64,
        out: &mut [f64],
    ) -> PyResult<()> {
        let n = self.inner.n();
        let inner = &mut self.inner;
        let r = if n * inner.substeps() as usize >= DETACH_MIN_WORK {
            py.detach(|| inner.step_into(us, dt, out))
        } else {
            inner.step_into(us, dt, out)
        };
        r.map_err(|e| batch_error(e, n, true))
    }

    /// `step` for the loop case (u a C-contiguous float64 (N,) array; out None or a writable
    /// C-contiguous float64 (N, 4) array that does not overlap u), without numpy's borrow
    /// bookkeeping, which costs as much as stepping a few dozen pendulums. None: not that case.
    fn step_fast<'py>(
        &mut self,
        py: Python<'py>,
        u: &Bound<'py, PyAny>,
        dt: f64,
        out: Option<&Bound<'py, PyAny>>,
    ) -> Option<PyResult<Bound<'py, PyAny>>> {
        let n = self.inner.n();
        let ua = u.cast::<PyArrayDyn<f64>>().ok()?;
        if !(ua.is_c_contiguous() && ua.shape() == [n]) {
            return None;
        }
        let target = match out {
            Some(o) => {
                let a = o.cast::<PyArrayDyn<f64>>().ok()?;
                // SAFETY: reading the flags of a live array object.
                let writeable = unsafe {
                    (*numpy::npyffi::objects::_PyArray_GET_ITEM_DATA(a.as_array_ptr())).flags
                        & numpy::npyffi::NPY_ARRAY_WRITEABLE
                        != 0
                };
                if !(a.is_c_contiguous() && a.shape() == [n, 4] && writeable) {
                    return None;
                }
                a.clone()
            }
            // SAFETY: as in `step`.
            None => match unsafe { empty_array(py, &[n, 4]) } {
                Ok(a) => a,
                Err(e) => return Some(Err(e)),
            },
        };
        let (up, op) = (ua.data() as usize, target.data() as usize);
        if up < op + 32 * n && op < up + 8 * n {
            return None; // overlapping: the general path refuses it
        }
        // SAFETY: both are C-contiguous float64 arrays of the checked sizes, distinct memory
        // (checked above), kept alive by the caller's references for the whole call; `out` is
        // writable. As with numpy's own C loops, Python code in another thread writing these
        // arrays while the GIL is released would race: the borrow registry does not prevent
        // that either.
        let (us, slice) = unsafe {
            (
                std::slice::from_raw_parts(ua.data(), n),
                std::slice::from_raw_parts_mut(target.data(), 4 * n),
            )
        };
        Some(
            self.step_slices(py, us, dt, slice)
                .map(|_| target.into_any()),
        )
    }
}

/// The kernels this CPU runs, fastest first (the first is what `BatchPlant` picks).
#[pyfunction]
fn batch_kernels() -> Vec<&'static str> {
    Kernel::ALL
        .iter()
        .filter(|k| k.available())
        .map(|k| k.name())
        .collect()
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<BatchPlant>()?;
    m.add_function(wrap_pyfunction!(batch_kernels, m)?)?;
    Ok(())
}
