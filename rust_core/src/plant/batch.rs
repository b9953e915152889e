//! A batch of N independent pendulums, each with its own parameters, state and input,
//! stepped together: explicit SIMD across pendulums (the lanes of [`crate::simd`]) and
//! threads across cores (the tiles of pendulums shared over [`crate::parallel`]'s pool).
//! The kernel is picked at run time ([`Kernel`]): AVX-512, AVX2, portable or exact.
//!
//! The dynamics are exactly those of the scalar plant: the same generic
//! [`crate::plant::model::rk4`] over [`ModelConstants::derivatives_sc`], evaluated on lanes instead
//! of `f64` (the same sequence of IEEE operations, no FMA contraction), with integer
//! substeps and a zero-order-held input as [`crate::Plant::step`]. The only difference is
//! and the sin/cos too: the scalar plant's trig is [`crate::simd::sin_cos_lanes`] on `f64`
//! ([`Trig`]), so every kernel is bit-identical to N single plants (tested on every kernel
//! this CPU runs). The kernels differ in speed only.
//!
//! Layout: the state is stored as numpy would (`n x 4`, row-major), so it crosses into
//! Python without reshuffling; the kernel transposes each pack of `W` pendulums into lanes,
//! keeps them in registers over all steps of a run, and writes back. The model constants are
//! stored structure-of-arrays (8 values per pendulum), padded to whole packs.

use crate::parallel::Threads;
use crate::plant::model::{
    out_of_range, rk4, ModelConstants, Pendulum, StepSizes, ANGLE_MAX, RATE_MAX, STATE_BOUNDS,
};
use crate::plant::scalar::{check_dt, StepError};
use crate::simd::real::StageTrig;
#[cfg(target_arch = "x86_64")]
use crate::simd::{avx2::Avx2Lanes, avx512::Avx512Lanes};
use crate::simd::{Lane, Trig, PAD};
use std::fmt;
use std::sync::atomic::{AtomicUsize, Ordering};
use wide::{f64x4, f64x8};

/// Why a batch was not built, or a step or run refused; the batch is unchanged when this is
/// returned.
#[derive(Debug, Clone, PartialEq)]
pub enum BatchError {
    /// dt must be finite and > 0.
    BadStep(f64),
    /// An input is not finite: flat index into the inputs (`step * n + pendulum`) and value.
    BadInput { index: usize, value: f64 },
    /// An initial state is outside the model's valid range (or not finite): flat index into
    /// x0 (`4 * pendulum + component`) and value.
    BadState { index: usize, value: f64 },
    /// The inputs or the output buffer do not have the size the call needs.
    BadLength {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// A pendulum's state left the model's valid range at a step (the first such step over
    /// the batch): it diverged.
    Diverged { step: usize, pendulum: usize },
    /// dt / substeps exceeds RK4's stability limit of a pendulum's model (the pendulum with
    /// the smallest limit is named).
    TooLong { h: f64, h_max: f64, pendulum: usize },
    /// The kernel needs an instruction set this CPU lacks.
    UnsupportedKernel(Kernel),
    /// A buffer sized by the caller's arguments could not be allocated.
    OutOfMemory { what: &'static str, bytes: usize },
    /// The worker threads could not be started.
    Threads { threads: usize, reason: String },
    /// A model could not be built (from [`BatchPlant::try_from_models`]): its index and why.
    BadModel { index: usize, reason: String },
}

impl fmt::Display for BatchError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadStep(dt) => write!(f, "dt must be finite and > 0, got {dt:?}"),
            Self::BadInput { index, value } => {
                write!(f, "input [{index}] = {value:?} is not finite")
            }
            Self::BadState { index, value } => write!(
                f,
                "x0[{}, {}] = {value:?} is outside the model's valid range (|angles| <= \
                 {ANGLE_MAX:e} rad, |rates| <= {RATE_MAX:e} rad/s)",
                index / 4,
                index % 4
            ),
            Self::BadLength {
                what,
                expected,
                got,
            } => {
                write!(f, "{what} must have {expected} values, got {got}")
            }
            Self::Diverged { step, pendulum } => write!(
                f,
                "step {step}: pendulum {pendulum}: {}",
                StepError::Diverged
            ),
            Self::TooLong { h, h_max, pendulum } => write!(
                f,
                "pendulum {pendulum}: {}",
                StepError::TooLong {
                    h: *h,
                    h_max: *h_max
                }
            ),
            Self::UnsupportedKernel(k) => write!(
                f,
                "kernel {:?} needs {}, which this CPU does not have",
                k.name(),
                k.requires()
            ),
            Self::OutOfMemory { what, bytes } => {
                write!(f, "cannot allocate {bytes} bytes for {what}")
            }
            Self::Threads { threads, reason } => {
                write!(f, "cannot start {threads} worker threads: {reason}")
            }
            Self::BadModel { index, reason } => write!(f, "params[{index}]: {reason}"),
        }
    }
}

impl std::error::Error for BatchError {}

impl From<StepError> for BatchError {
    fn from(e: StepError) -> Self {
        match e {
            StepError::BadStep(dt) => Self::BadStep(dt),
            StepError::BadInput(value) => Self::BadInput { index: 0, value },
            StepError::Diverged => Self::Diverged {
                step: 0,
                pendulum: 0,
            },
            StepError::TooLong { h, h_max } => Self::TooLong {
                h,
                h_max,
                pendulum: 0,
            },
        }
    }
}

/// A zeroed vector of `len` values, or `OutOfMemory` naming `what`.
pub fn try_zeros(len: usize, what: &'static str) -> Result<Vec<f64>, BatchError> {
    let mut v = Vec::new();
    let oom = BatchError::OutOfMemory {
        what,
        bytes: len.saturating_mul(8),
    };
    v.try_reserve_exact(len).map_err(|_| oom)?;
    v.resize(len, 0.0);
    Ok(v)
}

/// The first index whose |value| exceeds its bound (`bounds` repeated: value i has bound
/// `bounds[i % K]`; NaN fails): a branch-free, vectorizable pass per chunk while all pass
/// (the common case), the search only in a failing chunk.
#[inline]
fn first_beyond<const K: usize>(v: &[f64], bounds: &[f64; K]) -> Option<usize> {
    const CHUNK: usize = 256;
    let beyond = |x: f64, b: f64| !(x.abs() <= b);
    for (c, chunk) in v.chunks(CHUNK * K).enumerate() {
        let mut any = false;
        let rows = chunk.chunks_exact(K);
        let tail = rows.remainder();
        for row in rows {
            for k in 0..K {
                any |= beyond(row[k], bounds[k]);
            }
        }
        for (k, &x) in tail.iter().enumerate() {
            any |= beyond(x, bounds[k]);
        }
        if any {
            let j = chunk
                .iter()
                .enumerate()
                .position(|(j, &x)| beyond(x, bounds[j % K]))?;
            return Some(c * CHUNK * K + j);
        }
    }
    None
}

// ---------------------------------------------------------------------------------------------
// Kernels.
// ---------------------------------------------------------------------------------------------

/// Number of model constants per pendulum.
const NC: usize = 8;
/// Per-pendulum constants are padded to a multiple of this: every lane width (4, 8, 24)
/// divides it, so a pack never reads past the rows.
const CONSTS_ALIGN: usize = 96;

/// Which lanes the kernel runs on. All give the same bits as the scalar plant (the same
/// operations lane by lane); they differ in speed only.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// Portable `wide::f64x4` lanes (SSE2 on baseline x86-64).
    X4,
    /// Portable `wide::f64x8` lanes.
    X8,
    /// AVX2, two ymm vectors per pack (8 pendulums), selected at runtime.
    Avx2,
    /// AVX-512F, three zmm vectors per pack (24 pendulums), selected at runtime.
    Avx512,
    /// Bit-identical to [`crate::Plant`]: the widest kernel this CPU runs ([`Self::best`]).
    /// Once the kernel that called libm's sin/cos per lane; every kernel now gives the scalar
    /// plant's bits, so the name stays for the callers that ask for that promise.
    Exact,
}

impl Kernel {
    /// Every kernel, fastest first.
    pub const ALL: [Kernel; 5] = [
        Kernel::Avx512,
        Kernel::Avx2,
        Kernel::X8,
        Kernel::X4,
        Kernel::Exact,
    ];

    /// The fastest kernel this CPU runs.
    pub fn best() -> Self {
        Self::ALL
            .into_iter()
            .find(|k| k.available())
            .unwrap_or(Self::X8)
    }

    /// The lanes the kernel runs on here: [`Self::Exact`] is [`Self::best`], others themselves.
    pub fn lanes(self) -> Self {
        if self == Self::Exact {
            Self::best()
        } else {
            self
        }
    }

    /// The kernel's name as users pass and see it: "avx512", "avx2", "x8", "x4", "exact".
    pub fn name(self) -> &'static str {
        match self {
            Self::X4 => "x4",
            Self::X8 => "x8",
            Self::Avx2 => "avx2",
            Self::Avx512 => "avx512",
            Self::Exact => "exact",
        }
    }

    /// The kernel of a name (see [`Self::name`]).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The instruction set it needs ("" for the portable kernels).
    pub fn requires(self) -> &'static str {
        match self {
            Self::Avx2 => "AVX2",
            Self::Avx512 => "AVX-512F",
            _ => "",
        }
    }

    /// Whether this CPU can run the kernel.
    pub fn available(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => std::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => std::is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            Self::Avx2 | Self::Avx512 => false,
            _ => true,
        }
    }
}

/// Where a run writes: every step (`steps x n x 4`) or only the final state (`n x 4`), and
/// optionally the final state a second time (`mirror`, `n x 4`; null for none).
#[derive(Clone, Copy)]
struct OutPtr {
    ptr: *mut f64,
    record: bool,
    mirror: *mut f64,
}

// SAFETY: the pointers are only written through by tile workers at disjoint pendulum indices
// (see `tile`), while the `&mut [f64]`s they came from are borrowed for the whole run.
unsafe impl Send for OutPtr {}
unsafe impl Sync for OutPtr {}

impl OutPtr {
    /// The rows of pendulums `first .. first + count` in slot `slot` (`slot * n + first ..`).
    ///
    /// # Safety
    /// `(slot * n + first + count) * 4` values must lie within the buffer behind `ptr` (or
    /// `mirror`), and no other live reference may cover those rows.
    #[inline(always)]
    unsafe fn rows<'a>(
        ptr: *mut f64,
        n: usize,
        slot: usize,
        first: usize,
        count: usize,
    ) -> &'a mut [f64] {
        // SAFETY: see the function's contract.
        unsafe { std::slice::from_raw_parts_mut(ptr.add((slot * n + first) * 4), count * 4) }
    }
}

/// Why a tile stopped: a non-finite input, or a state that left the valid range. The first
/// by (step, pendulum) over the batch is reported.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Fault {
    Input,
    Diverged,
}

/// The arguments of one run, shared by its tiles.
#[derive(Clone, Copy)]
struct Job<'a> {
    inputs: &'a [f64],
    steps: usize,
    dt: f64,
    out: OutPtr,
    stop: &'a AtomicUsize,
}

/// N pendulums stepped together. See the module docs.
#[derive(Debug)]
pub struct BatchPlant {
    n: usize,
    /// Constants, `NC` rows of `npad` (n rounded up to `CONSTS_ALIGN`), row-major:
    /// consts[c * npad + i]; one pack (npad = PAD) when all pendulums share one model
    /// (`shared`).
    consts: Vec<f64>,
    npad: usize,
    shared: bool,
    /// The smallest RK4 stability limit over the models, and the first pendulum with it.
    h_max: (f64, usize),
    /// n x 4 row-major: [theta, alpha, theta_dot, alpha_dot] per pendulum.
    pub state: Vec<f64>,
    pub t: f64,
    substeps: u32,
    kernel: Kernel,
    /// The threads a call runs on (the calling thread and workers of the crate's pool).
    threads: Threads,
    /// The next state of [`Self::step`] and [`Self::step_into`], swapped with `state` (empty
    /// until the first step).
    scratch: Vec<f64>,
}

/// Pendulum-steps below which a call runs on the calling thread alone: waking a worker costs
/// about as much as a thousand pendulum-steps.
const PARALLEL_MIN_WORK: usize = 1024;
/// Packs per tile: a tile's states stay in registers and L1, and enough tiles remain for the
/// threads to share a 1024-pendulum step.
const TILE_PACKS: usize = 8;

/// The kernels integrate the frictionless model only: a model with Coulomb friction is
/// refused (`BadModel`, naming Fc_r or Fc_p), never silently simulated without it.
fn refuse_friction(m: &Pendulum, index: usize) -> Result<(), BatchError> {
    m.require_frictionless("the batch kernels")
        .map_err(|e| BatchError::BadModel {
            index,
            reason: e.to_string(),
        })
}

impl BatchPlant {
    /// A batch from one model per pendulum (`models.len() == 1` broadcasts) and the stacked
    /// initial states (`x0.len() == 4 n`). `threads`: worker threads (None: one per core;
    /// 1: the calling thread only). Results do not depend on the thread count.
    pub fn new(
        models: &[Pendulum],
        x0: Vec<f64>,
        substeps: u32,
        threads: Option<usize>,
        kernel: Kernel,
    ) -> Result<Self, BatchError> {
        Self::from_models(models.len(), |i| models[i], x0, substeps, threads, kernel)
    }

    /// As [`Self::new`], the `n_models` models (1: broadcast, or one per pendulum) produced
    /// by `model(i)` in order, so no intermediate list of models is held. Every buffer is
    /// allocated fallibly (`OutOfMemory`, never an abort).
    pub fn from_models(
        n_models: usize,
        mut model: impl FnMut(usize) -> Pendulum,
        x0: Vec<f64>,
        substeps: u32,
        threads: Option<usize>,
        kernel: Kernel,
    ) -> Result<Self, BatchError> {
        Self::try_from_models(
            n_models,
            |i| Ok::<_, String>(model(i)),
            x0,
            substeps,
            threads,
            kernel,
        )
    }

    /// As [`Self::from_models`] with models that may fail to build (say, validated from raw
    /// parameter rows as they stream in): the first failure is `BadModel` with its index.
    pub fn try_from_models<E: fmt::Display>(
        n_models: usize,
        mut model: impl FnMut(usize) -> Result<Pendulum, E>,
        x0: Vec<f64>,
        substeps: u32,
        threads: Option<usize>,
        kernel: Kernel,
    ) -> Result<Self, BatchError> {
        if !x0.len().is_multiple_of(4) {
            return Err(BatchError::BadLength {
                what: "x0",
                expected: 4 * (x0.len() / 4 + 1),
                got: x0.len(),
            });
        }
        let n = x0.len() / 4;
        if !kernel.available() {
            return Err(BatchError::UnsupportedKernel(kernel));
        }
        if n_models != 1 && n_models != n {
            return Err(BatchError::BadLength {
                what: "models",
                expected: n,
                got: n_models,
            });
        }
        check_states(&x0)?;
        let npad = if n_models == 1 {
            PAD
        } else {
            n.div_ceil(CONSTS_ALIGN).max(1) * CONSTS_ALIGN
        };
        let mut consts = try_zeros(NC * npad, "the model constants")?;
        let mut fill = |i: usize, c: &[f64; NC]| {
            for (j, v) in c.iter().enumerate() {
                consts[j * npad + i] = *v;
            }
        };
        let mut last = [0.0; NC];
        let mut h_max = (f64::INFINITY, 0);
        for i in 0..n_models {
            let m = model(i).map_err(|e| BatchError::BadModel {
                index: i,
                reason: e.to_string(),
            })?;
            refuse_friction(&m, i)?;
            if m.h_max() < h_max.0 {
                h_max = (m.h_max(), i);
            }
            last = m.constants().to_array();
            fill(i, &last);
        }
        // Broadcast, and padding lanes copy the last pendulum so they stay finite.
        (n_models..npad).for_each(|i| fill(i, &last));
        let threads = Threads::new(threads).map_err(|e| BatchError::Threads {
            threads: e.threads,
            reason: e.reason,
        })?;
        Ok(Self {
            n,
            consts,
            npad,
            shared: n_models == 1,
            h_max,
            state: x0,
            t: 0.0,
            substeps: substeps.max(1),
            kernel,
            threads,
            scratch: Vec::new(),
        })
    }

    pub fn n(&self) -> usize {
        self.n
    }

    pub fn substeps(&self) -> u32 {
        self.substeps
    }

    pub fn threads(&self) -> usize {
        self.threads.get()
    }

    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// The smallest RK4 stability limit over the batch's models, in s.
    pub fn h_max(&self) -> f64 {
        self.h_max.0
    }

    /// Bytes held for the model constants (8 per pendulum, padded).
    pub fn constants_bytes(&self) -> usize {
        self.consts.len() * std::mem::size_of::<f64>()
    }

    /// Replaces pendulum `i`'s model (its constants, by the same expressions as `new`), e.g.
    /// new parameters at an episode reset (`crate::rl::vec_env`). The batch must hold one model
    /// per pendulum, or be a single pendulum; the other pendulums are untouched.
    pub fn set_model(&mut self, i: usize, model: &Pendulum) -> Result<(), BatchError> {
        if i >= self.n || (self.shared && self.n != 1) {
            return Err(BatchError::BadLength {
                what: "set_model (an index of a batch with one model per pendulum)",
                expected: self.n,
                got: i,
            });
        }
        refuse_friction(model, i)?;
        let npad = self.npad;
        // Lane i; the padding lanes copy the last pendulum (all lanes for a single one).
        let lanes = if i + 1 == self.n { i..npad } else { i..i + 1 };
        for (c, v) in model.constants().to_array().iter().enumerate() {
            self.consts[c * npad + lanes.start..c * npad + lanes.end].fill(*v);
        }
        // The step limit is the smallest over the models: lower it, or find it again when the
        // pendulum that set it got a model with a larger one.
        let h = model.h_max();
        if h < self.h_max.0 {
            self.h_max = (h, i);
        } else if self.h_max.1 == i {
            self.h_max = (0..self.n)
                .map(|j| (self.constants_at(j).h_max(), j))
                .fold((f64::INFINITY, 0), |a, b| if b.0 < a.0 { b } else { a });
        }
        Ok(())
    }

    /// The model constants of pendulum `i` as stored.
    fn constants_at(&self, i: usize) -> ModelConstants<f64> {
        let at = |c: usize| self.consts[c * self.npad + if self.shared { 0 } else { i }];
        ModelConstants {
            a1: at(0),
            c1: at(1),
            h12: at(2),
            h22: at(3),
            gt: at(4),
            kv: at(5),
            br_eff: at(6),
            bp: at(7),
        }
    }

    /// Sets the state (4 n values) and t = 0.
    pub fn reset(&mut self, x0: &[f64]) -> Result<(), BatchError> {
        if x0.len() != self.state.len() {
            return Err(BatchError::BadLength {
                what: "x0",
                expected: self.state.len(),
                got: x0.len(),
            });
        }
        check_states(x0)?;
        self.state.copy_from_slice(x0);
        self.t = 0.0;
        Ok(())
    }

    /// Checks a run's arguments: dt (finite, > 0, and a substep within every model's
    /// stability limit), the input count and every input finite.
    pub fn check(&self, inputs: &[f64], dt: f64) -> Result<usize, BatchError> {
        let steps = self.check_args(inputs.len(), dt)?;
        if let Some(i) = first_beyond(inputs, &[f64::MAX]) {
            return Err(BatchError::BadInput {
                index: i,
                value: inputs[i],
            });
        }
        Ok(steps)
    }

    /// [`Self::check`] without looking at the input values (the kernel checks each as it
    /// loads it): dt and the input count.
    fn check_args(&self, len: usize, dt: f64) -> Result<usize, BatchError> {
        check_dt(dt)?;
        let h = dt / f64::from(self.substeps);
        if !(h <= self.h_max.0) {
            return Err(BatchError::TooLong {
                h,
                h_max: self.h_max.0,
                pendulum: self.h_max.1,
            });
        }
        if self.n == 0 {
            return Ok(0);
        }
        if !len.is_multiple_of(self.n) {
            return Err(BatchError::BadLength {
                what: "inputs",
                expected: self.n * (len / self.n + 1),
                got: len,
            });
        }
        Ok(len / self.n)
    }

    /// Advances from the current state through `inputs` (`steps x n`, row-major: the input
    /// of every pendulum at step 0, then step 1, ...) without changing `self`. With `record`,
    /// `out` receives every state (`steps x n x 4`), otherwise only the final one (`n x 4`).
    /// Returns the step count. Call [`Self::commit`] with the final state to apply it.
    /// The inputs are checked as the kernel reads them (no separate pass): the error is the
    /// first non-finite input or divergence by (step, pendulum). [`Self::check`] checks every
    /// input up front.
    pub fn advance_into(
        &self,
        inputs: &[f64],
        dt: f64,
        record: bool,
        out: &mut [f64],
    ) -> Result<usize, BatchError> {
        self.advance(inputs, dt, record, out, None)
    }

    /// [`Self::advance_into`], also writing the final state into `mirror` (`n x 4`) if given.
    fn advance(
        &self,
        inputs: &[f64],
        dt: f64,
        record: bool,
        out: &mut [f64],
        mirror: Option<&mut [f64]>,
    ) -> Result<usize, BatchError> {
        let steps = self.check_args(inputs.len(), dt)?;
        let need = if record {
            steps * self.n * 4
        } else {
            self.n * 4
        };
        if out.len() != need {
            return Err(BatchError::BadLength {
                what: "out",
                expected: need,
                got: out.len(),
            });
        }
        if mirror.as_ref().is_some_and(|m| m.len() != self.n * 4) {
            return Err(BatchError::BadLength {
                what: "mirror",
                expected: self.n * 4,
                got: mirror.as_ref().map_or(0, |m| m.len()),
            });
        }
        if steps == 0 || self.n == 0 {
            if !record {
                out.copy_from_slice(&self.state);
            }
            if let Some(m) = mirror {
                m.copy_from_slice(&self.state);
            }
            return Ok(steps);
        }
        let out = OutPtr {
            ptr: out.as_mut_ptr(),
            record,
            mirror: mirror.map_or(std::ptr::null_mut(), |m| m.as_mut_ptr()),
        };
        let stop = AtomicUsize::new(usize::MAX);
        let job = Job {
            inputs,
            steps,
            dt,
            out,
            stop: &stop,
        };
        let work = self.n * steps * self.substeps as usize;
        let result = match self.kernel.lanes() {
            Kernel::X4 => self.run_tiles(4, work, |p| self.tile::<f64x4, _>(p, &job, &Trig)),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `new` refused Avx2 unless the CPU has AVX2.
            Kernel::Avx2 => self.run_tiles(Avx2Lanes::W, work, |p| unsafe {
                self.tile_avx2(p, &job, &Trig)
            }),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `new` refused Avx512 unless the CPU has AVX-512F.
            Kernel::Avx512 => self.run_tiles(Avx512Lanes::W, work, |p| unsafe {
                self.tile_avx512(p, &job, &Trig)
            }),
            // X8, and the kernels `lanes` never returns.
            _ => self.run_tiles(8, work, |p| self.tile::<f64x8, _>(p, &job, &Trig)),
        };
        match result {
            None => Ok(steps),
            Some((step, pendulum, Fault::Input)) => {
                let index = step * self.n + pendulum;
                Err(BatchError::BadInput {
                    index,
                    value: inputs[index],
                })
            }
            Some((step, pendulum, Fault::Diverged)) => Err(BatchError::Diverged { step, pendulum }),
        }
    }

    /// Applies the result of [`Self::advance_into`]: `final_state` (4 n values) after `steps`.
    pub fn commit(&mut self, final_state: &[f64], steps: usize, dt: f64) {
        self.state.copy_from_slice(final_state);
        self.t += steps as f64 * dt;
    }

    /// One step of every pendulum (`u.len() == n`); on error nothing changes. Allocates only
    /// on the first call (the next state is built in a buffer swapped with the state).
    pub fn step(&mut self, u: &[f64], dt: f64) -> Result<&[f64], BatchError> {
        let mut next = self.take_scratch()?;
        let r = self.advance(u, dt, false, &mut next, None);
        self.finish_step(next, r, dt)?;
        Ok(&self.state)
    }

    /// One step of every pendulum, the new state (`n x 4`) also written into `out`: the
    /// kernel stores it twice, so no copy follows. On error nothing changes (`out` may have
    /// been written).
    pub fn step_into(&mut self, u: &[f64], dt: f64, out: &mut [f64]) -> Result<(), BatchError> {
        let mut next = self.take_scratch()?;
        let r = self.advance(u, dt, false, out, Some(&mut next));
        self.finish_step(next, r, dt)
    }

    fn take_scratch(&mut self) -> Result<Vec<f64>, BatchError> {
        let next = std::mem::take(&mut self.scratch);
        if next.len() == self.state.len() {
            Ok(next)
        } else {
            try_zeros(self.state.len(), "the next state")
        }
    }

    fn finish_step(
        &mut self,
        next: Vec<f64>,
        r: Result<usize, BatchError>,
        dt: f64,
    ) -> Result<(), BatchError> {
        match r {
            Ok(_) => {
                self.scratch = std::mem::replace(&mut self.state, next);
                self.t += dt;
                Ok(())
            }
            Err(e) => {
                self.scratch = next;
                Err(e)
            }
        }
    }

    /// Runs `inputs.len() / n` steps, returning all states (`steps x n x 4`); on error nothing
    /// changes.
    pub fn run(&mut self, inputs: &[f64], dt: f64) -> Result<Vec<f64>, BatchError> {
        let steps = self.check(inputs, dt)?;
        let mut out = try_zeros(steps * self.n * 4, "the recorded states")?;
        self.advance_into(inputs, dt, true, &mut out)?;
        if steps > 0 {
            let (n4, state) = (self.n * 4, &mut self.state);
            state.copy_from_slice(&out[(steps - 1) * n4..]);
            self.t += steps as f64 * dt;
        }
        Ok(out)
    }

    /// Runs `tile` over every tile of `w`-pendulum packs: on the calling thread, and on the
    /// crate's pool when the call is worth sharing ([`Threads::run`]: a busy core just takes
    /// fewer tiles). The first divergence by (step, pendulum).
    fn run_tiles<F>(&self, w: usize, work: usize, tile: F) -> Option<(usize, usize, Fault)>
    where
        F: Fn(std::ops::Range<usize>) -> Option<(usize, usize, Fault)> + Sync,
    {
        let npacks = self.n.div_ceil(w);
        let ntiles = npacks.div_ceil(TILE_PACKS);
        let packs = |t: usize| t * TILE_PACKS..((t + 1) * TILE_PACKS).min(npacks);
        let threads = if work >= PARALLEL_MIN_WORK {
            self.threads
        } else {
            Threads::ONE
        };
        let first = |a: Option<_>, b: Option<_>| match (a, b) {
            (Some(x), Some(y)) => Some(std::cmp::min(x, y)),
            (x, y) => x.or(y),
        };
        threads
            .run(ntiles, || (), |_, t| tile(packs(t)), first)
            .flatten()
    }

    /// [`Self::tile`] on AVX2 lanes, compiled with AVX2 enabled.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn tile_avx2<G: StageTrig<Avx2Lanes>>(
        &self,
        packs: std::ops::Range<usize>,
        job: &Job<'_>,
        trig: &G,
    ) -> Option<(usize, usize, Fault)> {
        self.tile::<Avx2Lanes, G>(packs, job, trig)
    }

    /// [`Self::tile`] on AVX-512 lanes, compiled with AVX-512F enabled.
    ///
    /// # Safety
    /// The CPU must support AVX-512F.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn tile_avx512<G: StageTrig<Avx512Lanes>>(
        &self,
        packs: std::ops::Range<usize>,
        job: &Job<'_>,
        trig: &G,
    ) -> Option<(usize, usize, Fault)> {
        self.tile::<Avx512Lanes, G>(packs, job, trig)
    }

    /// Pack `p`'s model constants as lanes (pack 0 for a shared model).
    #[inline(always)]
    fn pack_consts<L: Lane>(&self, p: usize) -> ModelConstants<L> {
        // No closure: it would not inherit the caller's target features (see `tile`).
        let (off, np, k) = (p * L::W, self.npad, &self.consts);
        ModelConstants {
            a1: L::load(&k[off..]),
            c1: L::load(&k[np + off..]),
            h12: L::load(&k[2 * np + off..]),
            h22: L::load(&k[3 * np + off..]),
            gt: L::load(&k[4 * np + off..]),
            kv: L::load(&k[5 * np + off..]),
            br_eff: L::load(&k[6 * np + off..]),
            bp: L::load(&k[7 * np + off..]),
        }
    }

    /// One step of pack `p` (`v` valid lanes) from `x` with its inputs in `urow`: the next
    /// state, or the first pendulum whose input is not finite or whose state left the range.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn pack_step<L: Lane, G: StageTrig<L>>(
        &self,
        x: [L; 4],
        urow: &[f64],
        p: usize,
        v: usize,
        k: &ModelConstants<L>,
        h: &StepSizes<L>,
        trig: &G,
    ) -> Result<[L; 4], (usize, Fault)> {
        let w = L::W;
        let u = if v == w {
            L::load(&urow[p * w..])
        } else {
            // The last, partial pack: padding lanes get 0 V.
            let mut ubuf = [0.0f64; PAD];
            ubuf[..v].copy_from_slice(&urow[p * w..p * w + v]);
            L::load(&ubuf)
        };
        let lanes = ((1u64 << v) - 1) as u32;
        let bad_u = u.out_of_range(f64::MAX) & lanes;
        if bad_u != 0 {
            return Err((p * w + bad_u.trailing_zeros() as usize, Fault::Input));
        }
        let next = rk4(k, x, u, h, self.substeps, trig);
        let mut bad = 0u32;
        for (c, bound) in STATE_BOUNDS.iter().enumerate() {
            bad |= next[c].out_of_range(*bound);
        }
        bad &= lanes;
        if bad == 0 {
            Ok(next)
        } else {
            Err((p * w + bad.trailing_zeros() as usize, Fault::Diverged))
        }
    }

    /// All steps of a tile of at most [`TILE_PACKS`] packs (pendulums `packs.start * W ..`):
    /// steps outer, packs inner, so each step reads one contiguous stretch of an input row
    /// and writes one of an output row, and the tile's states stay in registers and L1.
    /// Allocates nothing. Returns the first (step, pendulum) with a non-finite input or a state
    /// that left the valid range; then this tile stops, and every tile stops after that step.
    #[inline(always)]
    fn tile<L: Lane, G: StageTrig<L>>(
        &self,
        packs: std::ops::Range<usize>,
        job: &Job<'_>,
        trig: &G,
    ) -> Option<(usize, usize, Fault)> {
        let Job {
            inputs,
            steps,
            dt,
            out,
            stop,
        } = *job;
        let (n, w) = (self.n, L::W);
        let h = StepSizes::<L>::new(dt, self.substeps);
        let np = packs.len().min(TILE_PACKS);
        let shared = self.pack_consts::<L>(0);
        // No closures below: they would not inherit the caller's target features, so the
        // lane intrinsics inside them could not be inlined.
        if steps == 1 {
            // One step (`BatchPlant::step`): each pack straight from the state to the outputs.
            for p in packs {
                let v = w.min(n - p * w);
                let x = load_pack::<L>(&self.state[4 * p * w..], v);
                let k = if self.shared {
                    shared
                } else {
                    self.pack_consts::<L>(p)
                };
                match self.pack_step(x, inputs, p, v, &k, &h, trig) {
                    Ok(next) => {
                        // SAFETY: see `store_pack`; `advance` checked the buffer sizes.
                        unsafe { store_pack(out.ptr, &next, n, 0, p, v) };
                        if !out.mirror.is_null() {
                            unsafe { store_pack(out.mirror, &next, n, 0, p, v) };
                        }
                    }
                    Err((pendulum, fault)) => {
                        stop.fetch_min(0, Ordering::Relaxed);
                        return Some((0, pendulum, fault));
                    }
                }
            }
            return None;
        }
        let mut xs = [[L::splat(0.0); 4]; TILE_PACKS];
        // Each pack's constants, loaded once per tile: reloading them from the strided rows
        // at every step cost the AVX-512 kernel a quarter of its speed.
        let mut ks = [shared; TILE_PACKS];
        for ((x, k), p) in xs[..np].iter_mut().zip(ks.iter_mut()).zip(packs.clone()) {
            *x = load_pack::<L>(&self.state[4 * p * w..], w.min(n - p * w));
            if !self.shared {
                *k = self.pack_consts::<L>(p);
            }
        }
        for s in 0..steps {
            if s > stop.load(Ordering::Relaxed) {
                return None;
            }
            let urow = &inputs[s * n..(s + 1) * n];
            for ((x, k), p) in xs[..np].iter_mut().zip(&ks).zip(packs.clone()) {
                let v = w.min(n - p * w);
                match self.pack_step(*x, urow, p, v, k, &h, trig) {
                    Ok(next) => *x = next,
                    Err((pendulum, fault)) => {
                        stop.fetch_min(s, Ordering::Relaxed);
                        return Some((s, pendulum, fault));
                    }
                }
                if out.record {
                    // SAFETY: see `store_pack`; `advance` checked out.len() = steps n 4.
                    unsafe { store_pack(out.ptr, x, n, s, p, v) };
                }
            }
        }
        for (x, p) in xs[..np].iter().zip(packs) {
            // SAFETY: see `store_pack`; `advance` checked that out (without record) and
            // mirror hold n 4 values.
            let v = w.min(n - p * w);
            if !out.record {
                unsafe { store_pack(out.ptr, x, n, 0, p, v) };
            }
            if !out.mirror.is_null() {
                unsafe { store_pack(out.mirror, x, n, 0, p, v) };
            }
        }
        None
    }
}

/// The state columns of pack rows (`4 v` values, `v <= W` pendulums; padding lanes zero).
#[inline(always)]
fn load_pack<L: Lane>(rows: &[f64], v: usize) -> [L; 4] {
    if v == L::W {
        L::load_rows(rows)
    } else {
        let mut buf = [0.0f64; 4 * PAD];
        buf[..4 * v].copy_from_slice(&rows[..4 * v]);
        L::load_rows(&buf)
    }
}

/// Writes the `v` valid pendulums of pack `p` into slot `slot` of the `n`-pendulum buffer.
///
/// # Safety
/// `ptr` must hold at least `(slot + 1) n 4` values, and pendulums `p W .. p W + v` of that
/// slot must be written by this caller alone while the buffer is borrowed for the run.
#[inline(always)]
unsafe fn store_pack<L: Lane>(
    ptr: *mut f64,
    x: &[L; 4],
    n: usize,
    slot: usize,
    p: usize,
    v: usize,
) {
    // SAFETY: the function's contract.
    let rows = unsafe { OutPtr::rows(ptr, n, slot, p * L::W, v) };
    if v == L::W {
        L::store_rows(x, rows);
    } else {
        let mut buf = [0.0f64; 4 * PAD];
        L::store_rows(x, &mut buf);
        rows.copy_from_slice(&buf[..4 * v]);
    }
}

/// x0 within the model's valid range (finite included), or the first value outside it.
fn check_states(x0: &[f64]) -> Result<(), BatchError> {
    match first_beyond(x0, &STATE_BOUNDS) {
        Some(i) => Err(BatchError::BadState {
            index: i,
            value: x0[i],
        }),
        None => {
            debug_assert!(out_of_range(x0).is_none());
            Ok(())
        }
    }
}
#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Params, Plant, State};
    use crate::rng::Rng;

    fn models(n: usize, seed: &mut Rng) -> Vec<Pendulum> {
        (0..n)
            .map(|_| {
                let p = Params::paper();
                let p = p.with("m_p", p.m_p * (0.5 + seed.uniform())).unwrap();
                let p = p.with("L_r", p.L_r * (0.5 + seed.uniform())).unwrap();
                let p = p.with("B_p", p.B_p * 2.0 * seed.uniform()).unwrap();
                Pendulum::new(p).unwrap()
            })
            .collect()
    }

    fn states(n: usize, seed: &mut Rng) -> Vec<f64> {
        (0..4 * n).map(|_| 2.0 * seed.uniform() - 1.0).collect()
    }

    fn singles(ms: &[Pendulum], x0: &[f64], u: &[f64], dt: f64, substeps: u32) -> Vec<f64> {
        let n = ms.len();
        let steps = u.len() / n;
        let mut out = vec![0.0; steps * n * 4];
        for (i, m) in ms.iter().enumerate() {
            let mut p = Plant::new(
                *m,
                State::from_column_slice(&x0[4 * i..4 * i + 4]),
                substeps,
            );
            for s in 0..steps {
                let x = p.step(u[s * n + i], dt).unwrap();
                out[(s * n + i) * 4..(s * n + i) * 4 + 4].copy_from_slice(x.as_slice());
            }
        }
        out
    }

    #[test]
    fn consts_match_pendulum_derivatives() {
        // Same constants and the same operations (the trig included): every kernel is
        // bit-identical to Plant.
        let mut seed = Rng::new(5);
        let n = 37; // not a multiple of any lane width
        let ms = models(n, &mut seed);
        let x0 = states(n, &mut seed);
        let u: Vec<f64> = (0..50 * n).map(|_| 6.0 * seed.uniform() - 3.0).collect();
        for substeps in [1, 3] {
            let want = singles(&ms, &x0, &u, 2e-3, substeps);
            for kernel in Kernel::ALL.into_iter().filter(|k| k.available()) {
                let mut b = BatchPlant::new(&ms, x0.clone(), substeps, Some(1), kernel).unwrap();
                let got = b.run(&u, 2e-3).unwrap();
                assert!(
                    got.iter()
                        .zip(&want)
                        .all(|(a, b)| a.to_bits() == b.to_bits()),
                    "{kernel:?}"
                );
                assert_eq!(b.state, want[want.len() - 4 * n..]);
            }
        }
    }

    #[test]
    fn fast_kernels_track_single_plants() {
        let mut seed = Rng::new(9);
        let n = 29;
        let ms = models(n, &mut seed);
        let x0 = states(n, &mut seed);
        let u: Vec<f64> = (0..200 * n).map(|_| 6.0 * seed.uniform() - 3.0).collect();
        let want = singles(&ms, &x0, &u, 1e-3, 2);
        let first = BatchPlant::new(&ms, x0.clone(), 2, Some(1), Kernel::X4)
            .unwrap()
            .run(&u, 1e-3)
            .unwrap();
        for kernel in [
            Kernel::X4,
            Kernel::X8,
            Kernel::Avx2,
            Kernel::Avx512,
            Kernel::best(),
        ] {
            if !kernel.available() {
                continue;
            }
            let got = BatchPlant::new(&ms, x0.clone(), 2, Some(1), kernel)
                .unwrap()
                .run(&u, 1e-3)
                .unwrap();
            let err = got
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(err < 1e-12, "{kernel:?}: {err:e}");
            // Every fast kernel performs the same operations: the same bits.
            assert!(
                got.iter()
                    .zip(&first)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{kernel:?}"
            );
        }
    }

    #[test]
    fn every_kernel_at_pack_and_tile_edges() {
        // Sizes around each lane width (4, 8, 24) and tile (8 packs), per-pendulum models:
        // every kernel equals single plants bit for bit.
        let mut seed = Rng::new(13);
        for n in [1, 3, 7, 9, 23, 24, 25, 95, 97, 193, 400] {
            let ms = models(n, &mut seed);
            let x0 = states(n, &mut seed);
            let u: Vec<f64> = (0..7 * n).map(|_| 6.0 * seed.uniform() - 3.0).collect();
            let want = singles(&ms, &x0, &u, 1e-3, 1);
            for kernel in Kernel::ALL.into_iter().filter(|k| k.available()) {
                for threads in [1, 2] {
                    let mut b = BatchPlant::new(&ms, x0.clone(), 1, Some(threads), kernel).unwrap();
                    let got = b.run(&u, 1e-3).unwrap();
                    // Stepping one call at a time (into out) gives the same states.
                    let mut c = BatchPlant::new(&ms, x0.clone(), 1, Some(threads), kernel).unwrap();
                    let mut out = vec![0.0; 4 * n];
                    for s in 0..7 {
                        c.step_into(&u[s * n..(s + 1) * n], 1e-3, &mut out).unwrap();
                        assert_eq!(out, got[s * 4 * n..(s + 1) * 4 * n], "{kernel:?} n {n}");
                    }
                    assert_eq!(c.state, b.state);
                    assert_eq!(got, want, "{kernel:?} n {n}");
                }
            }
        }
    }

    #[test]
    fn the_first_fault_is_reported_whichever_thread_finds_it() {
        let mut seed = Rng::new(19);
        let n = 5000;
        let ms = models(n, &mut seed);
        let x0 = states(n, &mut seed);
        for threads in [1, 2] {
            let mut b = BatchPlant::new(&ms, x0.clone(), 1, Some(threads), Kernel::best()).unwrap();
            let mut u = vec![0.0; 3 * n];
            u[2 * n + 4000] = f64::NAN; // step 2, late in the batch
            u[n + 4500] = 1e300; // diverges at step 1
            u[2 * n + 10] = f64::INFINITY;
            assert_eq!(
                b.run(&u, 1e-3),
                Err(BatchError::BadInput {
                    index: 2 * n + 10,
                    value: f64::INFINITY
                })
            );
            let mut out = vec![0.0; 4 * n];
            assert_eq!(
                b.advance_into(&u, 1e-3, false, &mut out),
                Err(BatchError::Diverged {
                    step: 1,
                    pendulum: 4500
                })
            );
            assert_eq!(
                b.step_into(&u[2 * n..], 1e-3, &mut out),
                Err(BatchError::BadInput {
                    index: 10,
                    value: f64::INFINITY
                })
            );
            assert_eq!(b.state, x0);
            assert_eq!(b.t, 0.0);
        }
    }

    #[test]
    fn threads_and_record_modes_agree() {
        let mut seed = Rng::new(21);
        let n = 3001;
        let ms = models(n, &mut seed);
        let x0 = states(n, &mut seed);
        let u: Vec<f64> = (0..20 * n).map(|_| 2.0 * seed.uniform() - 1.0).collect();
        let mut a = BatchPlant::new(&ms, x0.clone(), 1, Some(1), Kernel::best()).unwrap();
        let mut b = BatchPlant::new(&ms, x0.clone(), 1, Some(2), Kernel::best()).unwrap();
        assert_eq!(a.run(&u, 1e-3).unwrap(), b.run(&u, 1e-3).unwrap());
        let c = BatchPlant::new(&ms, x0, 1, Some(2), Kernel::best()).unwrap();
        let mut fin = vec![0.0; 4 * n];
        assert_eq!(c.advance_into(&u, 1e-3, false, &mut fin), Ok(20));
        assert_eq!(fin, a.state);
        assert_eq!(b.state, a.state);
        assert!((a.t - 0.02).abs() < 1e-15);
    }

    #[test]
    fn broadcast_model_and_errors_leave_the_batch_untouched() {
        let m = Pendulum::paper();
        let mut b = BatchPlant::new(
            &[m],
            vec![0.0, 0.1, 0.0, 0.0, 0.0, -0.1, 0.0, 0.0],
            1,
            Some(1),
            Kernel::X4,
        )
        .unwrap();
        assert_eq!(b.n(), 2);
        let before = b.state.clone();
        assert_eq!(b.step(&[0.0, 0.0], 0.0), Err(BatchError::BadStep(0.0)));
        assert!(matches!(
            b.step(&[0.0, f64::NAN], 1e-3),
            Err(BatchError::BadInput { index: 1, .. })
        ));
        assert!(matches!(
            b.step(&[0.0], 1e-3),
            Err(BatchError::BadLength { .. })
        ));
        // A huge input diverges pendulum 1 only: refused, nothing advanced.
        assert_eq!(
            b.run(&[0.0, 1e308, 0.0, 0.0], 0.1),
            Err(BatchError::Diverged {
                step: 0,
                pendulum: 1
            })
        );
        assert_eq!(b.state, before);
        assert_eq!(b.t, 0.0);
        b.step(&[1.0, -1.0], 1e-3).unwrap();
        // Symmetric inputs and states: mirrored trajectories.
        assert_eq!(b.state[1], -b.state[5]);
        assert!(BatchPlant::new(&[m, m, m], vec![0.0; 8], 1, None, Kernel::X4).is_err());
        assert!(BatchPlant::new(&[m], vec![0.0; 7], 1, None, Kernel::X4).is_err());
        assert!(BatchPlant::new(&[m], vec![f64::NAN; 4], 1, None, Kernel::X4).is_err());
    }
}
