//! A batch of N independent pendulums, each with its own parameters, state and input,
//! stepped together: explicit SIMD across pendulums (lanes, a vectorized sin/cos) and
//! threads across cores.
//!
//! The dynamics are exactly those of the scalar plant: the same generic
//! [`crate::plant::model::rk4`] over [`ModelConstants::derivatives_sc`], evaluated on lanes instead
//! of `f64` (the same sequence of IEEE operations, no FMA contraction), with integer
//! substeps and a zero-order-held input as [`crate::Plant::step`]. The only difference is
//! where each substep's first sin/cos comes from (and that of a later stage whose angle is
//! more than [`SHIFT_MAX`] from it): the fast kernels use [`sin_cos_lanes`] below (error
//! bound documented and tested there); `exact` batches call `f64::sin_cos` per lane and are
//! bit-identical to N single plants. The other stages' sin/cos are shifted from the first by
//! [`crate::plant::model::sin_cos_shifted`] in every kernel, as in the scalar plant.
//!
//! Layout: the state is stored as numpy would (`n x 4`, row-major), so it crosses into
//! Python without reshuffling; the kernel transposes each pack of `W` pendulums into lanes,
//! keeps them in registers over all steps of a run, and writes back. The model constants are
//! stored structure-of-arrays (8 values per pendulum), padded to whole packs.

use crate::plant::model::{
    out_of_range, rk4, ModelConstants, Pendulum, Real, StageTrig, StepSizes, ANGLE_MAX, RATE_MAX,
    SHIFT_MAX, STATE_BOUNDS,
};
use crate::plant::scalar::{check_dt, StepError};
use std::fmt;
use std::ops::{Add, Div, Mul, Neg, Sub};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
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
// Vectorized sin/cos.
// ---------------------------------------------------------------------------------------------

/// Arguments with |x| above this are handed to the scalar `f64::sin_cos` (so are NaN and inf):
/// below it the quadrant n = round(x 2/pi) satisfies |n| < 2^19 (8e5 2/pi = 509,296 <
/// 524,288), so n times each 33-bit piece of pi/2 has at most 52 bits and is exact.
pub const SIMD_TRIG_MAX_ARG: f64 = 8.0e5;

/// Error bound of [`sin_cos`] against the correctly rounded sin and cos, for every argument:
/// |err| <= TRIG_REL_BOUND * |f(x)| + TRIG_ABS_BOUND. The relative term is 2 ulp at 1; the
/// absolute term only matters for x within ~1e-15 of a multiple of pi/2 with |x| near
/// [`SIMD_TRIG_MAX_ARG`], where it comes from the 118-bit pi/2 of the argument reduction.
/// Checked in the tests against `f64::sin` / `f64::cos` over |x| <= 1e6 (and the fallback
/// beyond), including arguments next to multiples of pi/2.
pub const TRIG_REL_BOUND: f64 = 2.0 * f64::EPSILON;
/// See [`TRIG_REL_BOUND`].
pub const TRIG_ABS_BOUND: f64 = 1e-28;

/// The published fdlibm constants, digits as printed.
#[allow(clippy::excessive_precision)]
mod trig {
    // Cody-Waite pieces of pi/2 (fdlibm's pio2_1, pio2_2, pio2_3: 33 bits each) and the tail.
    pub const PIO2_1: f64 = 1.570_796_326_734_125_614_17e0;
    pub const PIO2_2: f64 = 6.077_100_506_303_965_976_60e-11;
    pub const PIO2_3: f64 = 2.022_266_248_711_166_455_80e-21;
    pub const PIO2_3T: f64 = 8.478_427_660_368_899_569_97e-32;
    pub const FRAC_2_PI: f64 = std::f64::consts::FRAC_2_PI;
    /// 1.5 * 2^52: adding it rounds to an integer and leaves that integer in the low mantissa bits.
    pub const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;

    // fdlibm __kernel_sin / __kernel_cos minimax coefficients on [-pi/4, pi/4].
    pub const S1: f64 = -1.666_666_666_666_663_243_48e-1;
    pub const S2: f64 = 8.333_333_333_322_489_461_24e-3;
    pub const S3: f64 = -1.984_126_982_985_794_931_34e-4;
    pub const S4: f64 = 2.755_731_370_707_006_767_89e-6;
    pub const S5: f64 = -2.505_076_025_340_686_341_95e-8;
    pub const S6: f64 = 1.589_690_995_211_550_102_21e-10;
    pub const C1: f64 = 4.166_666_666_666_660_190_37e-2;
    pub const C2: f64 = -1.388_888_888_887_410_957_49e-3;
    pub const C3: f64 = 2.480_158_728_947_672_941_78e-5;
    pub const C4: f64 = -2.755_731_435_139_066_330_35e-7;
    pub const C5: f64 = 2.087_572_321_298_174_827_90e-9;
    pub const C6: f64 = -1.135_964_755_778_819_482_65e-11;
}
use trig::*;

/// sin and cos of every lane, for any [`Lane`]. For |x| <= [`SIMD_TRIG_MAX_ARG`]:
/// round-to-nearest quadrant, three-piece Cody-Waite reduction to a double-double r + y in
/// [-pi/4, pi/4] (TwoSum keeps the rounding error of the second piece), then fdlibm's kernels
/// with the tail. Other lanes (huge, NaN, inf) are recomputed with the scalar `f64::sin_cos`.
/// Only +, -, *, / and bit operations: every lane type gives the same bits.
#[inline(always)]
pub fn sin_cos_lanes<L: Lane>(x: L) -> (L, L) {
    let splat = L::splat;
    let t = x * splat(FRAC_2_PI) + splat(ROUND_MAGIC);
    let n = t - splat(ROUND_MAGIC);
    // Exact: |n| < 2^19 and each piece has 33 bits; x - n P1 is exact by Sterbenz.
    let a = x - n * splat(PIO2_1);
    let b = -(n * splat(PIO2_2));
    let r0 = a + b;
    let bb = r0 - a;
    let err = (a - (r0 - bb)) + (b - bb);
    let tail = (err - n * splat(PIO2_3)) - n * splat(PIO2_3T);
    let r = r0 + tail;
    let y = (r0 - r) + tail;

    let z = r * r;
    // sin(r + y)
    let v = z * r;
    let ps = splat(S2) + z * (splat(S3) + z * (splat(S4) + z * (splat(S5) + z * splat(S6))));
    let s = r - ((z * (splat(0.5) * y - v * ps) - y) - v * splat(S1));
    // cos(r + y)
    let pc = z
        * (splat(C1)
            + z * (splat(C2)
                + z * (splat(C3) + z * (splat(C4) + z * (splat(C5) + z * splat(C6))))));
    let hz = splat(0.5) * z;
    let w = splat(1.0) - hz;
    let c = w + (((splat(1.0) - w) - hz) + (z * pc - r * y));

    let (mut sin, mut cos) = L::quadrant(t, s, c);
    let big = x.out_of_range(SIMD_TRIG_MAX_ARG);
    if big != 0 {
        let (mut xs, mut sa, mut ca) = ([0.0; PAD], [0.0; PAD], [0.0; PAD]);
        x.store(&mut xs);
        sin.store(&mut sa);
        cos.store(&mut ca);
        for j in 0..L::W {
            if big & (1 << j) != 0 {
                (sa[j], ca[j]) = xs[j].sin_cos();
            }
        }
        sin = L::load(&sa);
        cos = L::load(&ca);
    }
    (sin, cos)
}

/// [`sin_cos_lanes`] on `wide::f64x4`.
pub fn sin_cos(x: f64x4) -> (f64x4, f64x4) {
    sin_cos_lanes(x)
}

/// `f64::sin_cos` lane by lane: bit-identical to the scalar plant.
#[inline(always)]
fn sin_cos_libm<L: Lane>(x: L) -> (L, L) {
    let (mut xa, mut s, mut c) = ([0.0; PAD], [0.0; PAD], [0.0; PAD]);
    x.store(&mut xa);
    for j in 0..L::W {
        (s[j], c[j]) = xa[j].sin_cos();
    }
    (L::load(&s), L::load(&c))
}

/// The stage trig of the fast kernels: [`sin_cos_lanes`] where the scalar plant calls libm.
#[derive(Clone, Copy)]
struct FastTrig;
/// The stage trig of the exact kernel: libm per lane where the scalar plant calls libm.
#[derive(Clone, Copy)]
pub(crate) struct ExactTrig;

macro_rules! lane_trig {
    ($t:ty, $full:ident) => {
        impl<L: Lane> StageTrig<L> for $t {
            #[inline(always)]
            fn sin_cos(&self, a: L) -> (L, L) {
                $full(a)
            }
            #[inline(always)]
            fn shifted(&self, a: L, alpha: L, s: L, c: L) -> (L, L) {
                // The lane image of `model::Libm::shifted`: the series in every lane, the full
                // sin/cos only in the lanes (if any) whose shift is too large.
                let d = a - alpha;
                let (ss, cs) = crate::plant::model::sin_cos_shifted(s, c, d);
                let far = d.out_of_range(SHIFT_MAX);
                if far == 0 {
                    (ss, cs)
                } else {
                    let (fs, fc) = $full(a);
                    (ss.blend(fs, far), cs.blend(fc, far))
                }
            }
        }
    };
}
lane_trig!(FastTrig, sin_cos_lanes);
lane_trig!(ExactTrig, sin_cos_libm);

/// sin and cos of every value of `x` into `sin` and `cos` (the shortest length of the three)
/// by [`sin_cos_lanes`] on AVX2 lanes where the CPU has them, else on portable ones: the same
/// bits on every lane type.
/// For callers outside the kernel (the environments' observations, `crate::rl::vec_env`).
pub fn sin_cos_slice(x: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (just checked).
        return unsafe { sin_cos_slice_avx2(x, sin, cos) };
    }
    sin_cos_slice_lanes::<f64x4>(x, sin, cos)
}

/// [`sin_cos_slice_lanes`] on AVX2 lanes.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sin_cos_slice_avx2(x: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    sin_cos_slice_lanes::<Pair<avx2::Avx4>>(x, sin, cos)
}

#[inline(always)]
fn sin_cos_slice_lanes<L: Lane>(x: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    let n = x.len().min(sin.len()).min(cos.len());
    let (w, full) = (L::W, n / L::W * L::W);
    for i in (0..full).step_by(w) {
        let (s, c) = sin_cos_lanes(L::load(&x[i..]));
        s.store(&mut sin[i..]);
        c.store(&mut cos[i..]);
    }
    if full < n {
        let (mut xs, mut sa, mut ca) = ([0.0; PAD], [0.0; PAD], [0.0; PAD]);
        xs[..n - full].copy_from_slice(&x[full..n]);
        let (s, c) = sin_cos_lanes(L::load(&xs));
        s.store(&mut sa);
        c.store(&mut ca);
        sin[full..n].copy_from_slice(&sa[..n - full]);
        cos[full..n].copy_from_slice(&ca[..n - full]);
    }
}

// ---------------------------------------------------------------------------------------------
// Lanes.
// ---------------------------------------------------------------------------------------------

/// A SIMD vector of `W` (<= [`PAD`]) f64 lanes the batch kernel is written over.
pub trait Lane: Real {
    const W: usize;
    /// The first `W` values of `s`.
    fn load(s: &[f64]) -> Self;
    /// Into the first `W` values of `s`.
    fn store(self, s: &mut [f64]);
    /// From t = x 2/pi + 1.5 2^52 (quadrant k in its low mantissa bits) and sin, cos of the
    /// reduced argument: sin = [s, c, -s, -c][k], cos = [c, -s, -c, s][k].
    fn quadrant(t: Self, s: Self, c: Self) -> (Self, Self);
    /// Bit mask of the lanes with |x| > bound or NaN.
    fn out_of_range(self, bound: f64) -> u32;
    /// `other` in the lanes whose bit is set in `mask`, `self` elsewhere.
    #[inline(always)]
    fn blend(self, other: Self, mask: u32) -> Self {
        let (mut a, mut b) = ([0.0; PAD], [0.0; PAD]);
        self.store(&mut a);
        other.store(&mut b);
        for j in 0..Self::W {
            if mask & (1 << j) != 0 {
                a[j] = b[j];
            }
        }
        Self::load(&a)
    }
    /// The 4 state columns of `W` consecutive pendulums from their rows (`4 W` values).
    #[inline(always)]
    fn load_rows(rows: &[f64]) -> [Self; 4] {
        let mut buf = [[0.0f64; PAD]; 4];
        for (j, row) in rows[..4 * Self::W].chunks_exact(4).enumerate() {
            for (c, b) in buf.iter_mut().enumerate() {
                b[j] = row[c];
            }
        }
        [
            Self::load(&buf[0]),
            Self::load(&buf[1]),
            Self::load(&buf[2]),
            Self::load(&buf[3]),
        ]
    }
    /// The inverse of [`Self::load_rows`]: `W` rows of 4 values into `rows`.
    #[inline(always)]
    fn store_rows(x: &[Self; 4], rows: &mut [f64]) {
        let mut buf = [[0.0f64; PAD]; 4];
        for (c, b) in buf.iter_mut().enumerate() {
            x[c].store(b);
        }
        for (j, row) in rows[..4 * Self::W].chunks_exact_mut(4).enumerate() {
            for (c, b) in buf.iter().enumerate() {
                row[c] = b[j];
            }
        }
    }
}

macro_rules! impl_wide_lane {
    ($f:ty, $u:ty, $w:literal) => {
        impl Real for $f {
            #[inline(always)]
            fn splat(v: f64) -> Self {
                <$f>::splat(v)
            }
        }
        impl Lane for $f {
            const W: usize = $w;
            #[inline(always)]
            fn load(s: &[f64]) -> Self {
                let a: [f64; $w] = s[..$w].try_into().unwrap_or([0.0; $w]);
                <$f>::new(a)
            }
            #[inline(always)]
            fn store(self, s: &mut [f64]) {
                s[..$w].copy_from_slice(self.as_array());
            }
            #[inline(always)]
            fn quadrant(t: Self, s: Self, c: Self) -> (Self, Self) {
                let q = t.to_bits();
                let one = <$u>::splat(1);
                let two = <$u>::splat(2);
                let odd = <$f>::from_bits(<$u>::splat(0) - (q & one));
                let sin_sign = <$f>::from_bits((q & two) << 62);
                let cos_sign = <$f>::from_bits(((q + one) & two) << 62);
                (odd.select(c, s) ^ sin_sign, odd.select(s, c) ^ cos_sign)
            }
            #[inline(always)]
            fn out_of_range(self, bound: f64) -> u32 {
                (!self.abs().simd_le(<$f>::splat(bound))).to_bitmask()
            }
        }
    };
}

impl_wide_lane!(f64x4, wide::u64x4, 4);
impl_wide_lane!(f64x8, wide::u64x8, 8);

/// Two lane vectors side by side: twice the independent work per instruction stream.
#[derive(Clone, Copy)]
pub struct Pair<L>(L, L);

macro_rules! pair_op {
    ($tr:ident, $m:ident) => {
        impl<L: Lane> $tr for Pair<L> {
            type Output = Self;
            #[inline(always)]
            fn $m(self, o: Self) -> Self {
                Pair(self.0.$m(o.0), self.1.$m(o.1))
            }
        }
    };
}
pair_op!(Add, add);
pair_op!(Sub, sub);
pair_op!(Mul, mul);
pair_op!(Div, div);

impl<L: Lane> Neg for Pair<L> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        Pair(-self.0, -self.1)
    }
}

impl<L: Lane> Real for Pair<L> {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        Pair(L::splat(v), L::splat(v))
    }
}

impl<L: Lane> Lane for Pair<L> {
    const W: usize = 2 * L::W;
    #[inline(always)]
    fn load(s: &[f64]) -> Self {
        Pair(L::load(s), L::load(&s[L::W..]))
    }
    #[inline(always)]
    fn store(self, s: &mut [f64]) {
        self.0.store(s);
        self.1.store(&mut s[L::W..]);
    }
    #[inline(always)]
    fn quadrant(t: Self, s: Self, c: Self) -> (Self, Self) {
        let (s0, c0) = L::quadrant(t.0, s.0, c.0);
        let (s1, c1) = L::quadrant(t.1, s.1, c.1);
        (Pair(s0, s1), Pair(c0, c1))
    }
    #[inline(always)]
    fn out_of_range(self, bound: f64) -> u32 {
        self.0.out_of_range(bound) | (self.1.out_of_range(bound) << L::W)
    }
    #[inline(always)]
    fn blend(self, other: Self, mask: u32) -> Self {
        Pair(
            self.0.blend(other.0, mask),
            self.1.blend(other.1, mask >> L::W),
        )
    }
    #[inline(always)]
    fn load_rows(rows: &[f64]) -> [Self; 4] {
        let a = L::load_rows(rows);
        let b = L::load_rows(&rows[4 * L::W..]);
        [
            Pair(a[0], b[0]),
            Pair(a[1], b[1]),
            Pair(a[2], b[2]),
            Pair(a[3], b[3]),
        ]
    }
    #[inline(always)]
    fn store_rows(x: &[Self; 4], rows: &mut [f64]) {
        L::store_rows(&[x[0].0, x[1].0, x[2].0, x[3].0], rows);
        L::store_rows(&[x[0].1, x[1].1, x[2].1, x[3].1], &mut rows[4 * L::W..]);
    }
}

/// Three lane vectors side by side.
#[derive(Clone, Copy)]
pub struct Tri<L>(L, L, L);

macro_rules! tri_op {
    ($tr:ident, $m:ident) => {
        impl<L: Lane> $tr for Tri<L> {
            type Output = Self;
            #[inline(always)]
            fn $m(self, o: Self) -> Self {
                Tri(self.0.$m(o.0), self.1.$m(o.1), self.2.$m(o.2))
            }
        }
    };
}
tri_op!(Add, add);
tri_op!(Sub, sub);
tri_op!(Mul, mul);
tri_op!(Div, div);

impl<L: Lane> Neg for Tri<L> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        Tri(-self.0, -self.1, -self.2)
    }
}

impl<L: Lane> Real for Tri<L> {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        Tri(L::splat(v), L::splat(v), L::splat(v))
    }
}

impl<L: Lane> Lane for Tri<L> {
    const W: usize = 3 * L::W;
    #[inline(always)]
    fn load(s: &[f64]) -> Self {
        Tri(L::load(s), L::load(&s[L::W..]), L::load(&s[2 * L::W..]))
    }
    #[inline(always)]
    fn store(self, s: &mut [f64]) {
        self.0.store(s);
        self.1.store(&mut s[L::W..]);
        self.2.store(&mut s[2 * L::W..]);
    }
    #[inline(always)]
    fn quadrant(t: Self, s: Self, c: Self) -> (Self, Self) {
        let (s0, c0) = L::quadrant(t.0, s.0, c.0);
        let (s1, c1) = L::quadrant(t.1, s.1, c.1);
        let (s2, c2) = L::quadrant(t.2, s.2, c.2);
        (Tri(s0, s1, s2), Tri(c0, c1, c2))
    }
    #[inline(always)]
    fn out_of_range(self, bound: f64) -> u32 {
        self.0.out_of_range(bound)
            | (self.1.out_of_range(bound) << L::W)
            | (self.2.out_of_range(bound) << (2 * L::W))
    }
    #[inline(always)]
    fn blend(self, other: Self, mask: u32) -> Self {
        Tri(
            self.0.blend(other.0, mask),
            self.1.blend(other.1, mask >> L::W),
            self.2.blend(other.2, mask >> (2 * L::W)),
        )
    }
    #[inline(always)]
    fn load_rows(rows: &[f64]) -> [Self; 4] {
        let a = L::load_rows(rows);
        let b = L::load_rows(&rows[4 * L::W..]);
        let c = L::load_rows(&rows[8 * L::W..]);
        [
            Tri(a[0], b[0], c[0]),
            Tri(a[1], b[1], c[1]),
            Tri(a[2], b[2], c[2]),
            Tri(a[3], b[3], c[3]),
        ]
    }
    #[inline(always)]
    fn store_rows(x: &[Self; 4], rows: &mut [f64]) {
        L::store_rows(&[x[0].0, x[1].0, x[2].0, x[3].0], rows);
        L::store_rows(&[x[0].1, x[1].1, x[2].1, x[3].1], &mut rows[4 * L::W..]);
        L::store_rows(&[x[0].2, x[1].2, x[2].2, x[3].2], &mut rows[8 * L::W..]);
    }
}

/// AVX2 lanes (`__m256d`), used only after `is_x86_feature_detected!("avx2")`: the portable
/// build targets baseline x86-64 (SSE2), where `wide` can only use 128-bit registers.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{Lane, Real};
    use core::arch::x86_64::*;
    use std::ops::{Add, Div, Mul, Neg, Sub};

    /// Four f64 in a ymm register. Values exist only inside functions compiled with
    /// `#[target_feature(enable = "avx2")]` that were entered after runtime detection (the
    /// constructor is private to the batch module), which is what makes the intrinsics below
    /// sound; every method is `#[inline(always)]` so it is compiled with those features.
    #[derive(Clone, Copy)]
    pub struct Avx4(__m256d);

    macro_rules! avx_op {
        ($tr:ident, $m:ident, $intr:ident) => {
            impl $tr for Avx4 {
                type Output = Self;
                #[inline(always)]
                fn $m(self, o: Self) -> Self {
                    // SAFETY: see the type's docs (AVX2 detected at runtime).
                    Avx4(unsafe { $intr(self.0, o.0) })
                }
            }
        };
    }
    avx_op!(Add, add, _mm256_add_pd);
    avx_op!(Sub, sub, _mm256_sub_pd);
    avx_op!(Mul, mul, _mm256_mul_pd);
    avx_op!(Div, div, _mm256_div_pd);

    impl Neg for Avx4 {
        type Output = Self;
        #[inline(always)]
        fn neg(self) -> Self {
            // SAFETY: as above. Flips the sign bit, like scalar negation.
            Avx4(unsafe { _mm256_xor_pd(self.0, _mm256_set1_pd(-0.0)) })
        }
    }

    impl Real for Avx4 {
        #[inline(always)]
        fn splat(v: f64) -> Self {
            // SAFETY: as above.
            Avx4(unsafe { _mm256_set1_pd(v) })
        }
    }

    impl Lane for Avx4 {
        const W: usize = 4;
        #[inline(always)]
        fn load(s: &[f64]) -> Self {
            assert!(s.len() >= 4);
            // SAFETY: as above; 4 values are in bounds (asserted; unaligned load).
            Avx4(unsafe { _mm256_loadu_pd(s.as_ptr()) })
        }
        #[inline(always)]
        fn store(self, s: &mut [f64]) {
            assert!(s.len() >= 4);
            // SAFETY: as above; 4 values are in bounds (asserted).
            unsafe { _mm256_storeu_pd(s.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        fn quadrant(t: Self, s: Self, c: Self) -> (Self, Self) {
            // SAFETY: as above (AVX2 integer ops on the bit patterns).
            unsafe {
                let q = _mm256_castpd_si256(t.0);
                let one = _mm256_set1_epi64x(1);
                let two = _mm256_set1_epi64x(2);
                let odd = _mm256_castsi256_pd(_mm256_sub_epi64(
                    _mm256_setzero_si256(),
                    _mm256_and_si256(q, one),
                ));
                let sin_sign =
                    _mm256_castsi256_pd(_mm256_slli_epi64::<62>(_mm256_and_si256(q, two)));
                let cos_sign = _mm256_castsi256_pd(_mm256_slli_epi64::<62>(_mm256_and_si256(
                    _mm256_add_epi64(q, one),
                    two,
                )));
                let sin = _mm256_xor_pd(_mm256_blendv_pd(s.0, c.0, odd), sin_sign);
                let cos = _mm256_xor_pd(_mm256_blendv_pd(c.0, s.0, odd), cos_sign);
                (Avx4(sin), Avx4(cos))
            }
        }
        #[inline(always)]
        fn out_of_range(self, bound: f64) -> u32 {
            // SAFETY: as above. NLE_UQ: true for NaN and for |x| > bound.
            unsafe {
                let a = _mm256_andnot_pd(_mm256_set1_pd(-0.0), self.0);
                _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_NLE_UQ>(a, _mm256_set1_pd(bound))) as u32
            }
        }
        #[inline(always)]
        fn blend(self, other: Self, mask: u32) -> Self {
            // SAFETY: as above. Lane j of the blend mask: bit j of `mask` spread to all bits.
            unsafe {
                let bits = _mm256_set1_epi64x(i64::from(mask as u8));
                let sel = _mm256_and_si256(bits, _mm256_setr_epi64x(1, 2, 4, 8));
                let m = _mm256_cmpeq_epi64(sel, _mm256_setr_epi64x(1, 2, 4, 8));
                Avx4(_mm256_blendv_pd(self.0, other.0, _mm256_castsi256_pd(m)))
            }
        }
        #[inline(always)]
        fn load_rows(rows: &[f64]) -> [Self; 4] {
            assert!(rows.len() >= 16);
            // SAFETY: as above; 16 values in bounds (asserted). A 4 x 4 transpose.
            unsafe {
                let p = rows.as_ptr();
                let (r0, r1) = (_mm256_loadu_pd(p), _mm256_loadu_pd(p.add(4)));
                let (r2, r3) = (_mm256_loadu_pd(p.add(8)), _mm256_loadu_pd(p.add(12)));
                let t = transpose(r0, r1, r2, r3);
                [Avx4(t[0]), Avx4(t[1]), Avx4(t[2]), Avx4(t[3])]
            }
        }
        #[inline(always)]
        fn store_rows(x: &[Self; 4], rows: &mut [f64]) {
            assert!(rows.len() >= 16);
            // SAFETY: as above; 16 values in bounds (asserted). The transpose is an involution.
            unsafe {
                let t = transpose(x[0].0, x[1].0, x[2].0, x[3].0);
                let p = rows.as_mut_ptr();
                _mm256_storeu_pd(p, t[0]);
                _mm256_storeu_pd(p.add(4), t[1]);
                _mm256_storeu_pd(p.add(8), t[2]);
                _mm256_storeu_pd(p.add(12), t[3]);
            }
        }
    }

    /// Rows r_i = [a_i, b_i, c_i, d_i] to columns [a_0..a_3], [b_..], [c_..], [d_..].
    #[inline(always)]
    unsafe fn transpose(r0: __m256d, r1: __m256d, r2: __m256d, r3: __m256d) -> [__m256d; 4] {
        // SAFETY: the caller runs with AVX enabled (see `Avx4`).
        unsafe {
            let t0 = _mm256_unpacklo_pd(r0, r1);
            let t1 = _mm256_unpackhi_pd(r0, r1);
            let t2 = _mm256_unpacklo_pd(r2, r3);
            let t3 = _mm256_unpackhi_pd(r2, r3);
            [
                _mm256_permute2f128_pd::<0x20>(t0, t2),
                _mm256_permute2f128_pd::<0x20>(t1, t3),
                _mm256_permute2f128_pd::<0x31>(t0, t2),
                _mm256_permute2f128_pd::<0x31>(t1, t3),
            ]
        }
    }
}

/// AVX-512 lanes (`__m512d`), used only after `is_x86_feature_detected!("avx512f")`.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{Lane, Real};
    use core::arch::x86_64::*;
    use std::ops::{Add, Div, Mul, Neg, Sub};

    /// Eight f64 in a zmm register. As for `Avx4`: values exist only inside functions compiled
    /// with `#[target_feature(enable = "avx512f")]` entered after runtime detection, and
    /// every method is `#[inline(always)]`; that makes the intrinsics sound. AVX512F only
    /// (integer ops for the bit manipulation, mask registers for compares and blends).
    #[derive(Clone, Copy)]
    pub struct Avx8(__m512d);

    macro_rules! avx_op {
        ($tr:ident, $m:ident, $intr:ident) => {
            impl $tr for Avx8 {
                type Output = Self;
                #[inline(always)]
                fn $m(self, o: Self) -> Self {
                    // SAFETY: see the type's docs (AVX-512F detected at runtime).
                    Avx8(unsafe { $intr(self.0, o.0) })
                }
            }
        };
    }
    avx_op!(Add, add, _mm512_add_pd);
    avx_op!(Sub, sub, _mm512_sub_pd);
    avx_op!(Mul, mul, _mm512_mul_pd);
    avx_op!(Div, div, _mm512_div_pd);

    #[inline(always)]
    unsafe fn xor(a: __m512d, b: __m512d) -> __m512d {
        // SAFETY: AVX-512F (see `Avx8`).
        unsafe {
            _mm512_castsi512_pd(_mm512_xor_si512(
                _mm512_castpd_si512(a),
                _mm512_castpd_si512(b),
            ))
        }
    }

    impl Neg for Avx8 {
        type Output = Self;
        #[inline(always)]
        fn neg(self) -> Self {
            // SAFETY: as above. Flips the sign bit, like scalar negation.
            Avx8(unsafe { xor(self.0, _mm512_set1_pd(-0.0)) })
        }
    }

    impl Real for Avx8 {
        #[inline(always)]
        fn splat(v: f64) -> Self {
            // SAFETY: as above.
            Avx8(unsafe { _mm512_set1_pd(v) })
        }
    }

    /// Lane indices for `_mm512_permutex2var_pd` (0-7: first operand, 8-15: second).
    #[inline(always)]
    unsafe fn idx(i: [i64; 8]) -> __m512i {
        // SAFETY: AVX-512F (see `Avx8`).
        unsafe { _mm512_setr_epi64(i[0], i[1], i[2], i[3], i[4], i[5], i[6], i[7]) }
    }

    impl Lane for Avx8 {
        const W: usize = 8;
        #[inline(always)]
        fn load(s: &[f64]) -> Self {
            assert!(s.len() >= 8);
            // SAFETY: as above; 8 values are in bounds (asserted; unaligned load).
            Avx8(unsafe { _mm512_loadu_pd(s.as_ptr()) })
        }
        #[inline(always)]
        fn store(self, s: &mut [f64]) {
            assert!(s.len() >= 8);
            // SAFETY: as above; 8 values are in bounds (asserted).
            unsafe { _mm512_storeu_pd(s.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        fn quadrant(t: Self, s: Self, c: Self) -> (Self, Self) {
            // SAFETY: as above (AVX-512F integer ops on the bit patterns).
            unsafe {
                let q = _mm512_castpd_si512(t.0);
                let one = _mm512_set1_epi64(1);
                let two = _mm512_set1_epi64(2);
                let odd = _mm512_test_epi64_mask(q, one);
                let sin_sign =
                    _mm512_castsi512_pd(_mm512_slli_epi64::<62>(_mm512_and_si512(q, two)));
                let cos_sign = _mm512_castsi512_pd(_mm512_slli_epi64::<62>(_mm512_and_si512(
                    _mm512_add_epi64(q, one),
                    two,
                )));
                let sin = xor(_mm512_mask_blend_pd(odd, s.0, c.0), sin_sign);
                let cos = xor(_mm512_mask_blend_pd(odd, c.0, s.0), cos_sign);
                (Avx8(sin), Avx8(cos))
            }
        }
        #[inline(always)]
        fn out_of_range(self, bound: f64) -> u32 {
            // SAFETY: as above. NLE_UQ: true for NaN and for |x| > bound.
            unsafe {
                let a = _mm512_castsi512_pd(_mm512_and_si512(
                    _mm512_castpd_si512(self.0),
                    _mm512_set1_epi64(i64::MAX),
                ));
                u32::from(_mm512_cmp_pd_mask::<_CMP_NLE_UQ>(a, _mm512_set1_pd(bound)))
            }
        }
        #[inline(always)]
        fn blend(self, other: Self, mask: u32) -> Self {
            // SAFETY: as above.
            Avx8(unsafe { _mm512_mask_blend_pd(mask as u8, self.0, other.0) })
        }
        #[inline(always)]
        fn load_rows(rows: &[f64]) -> [Self; 4] {
            assert!(rows.len() >= 32);
            // SAFETY: as above; 32 values in bounds (asserted). An 8 x 4 transpose in two
            // rounds of two-source permutes: pendulums (0-3, 4-7) x (columns 0-1, 2-3), then
            // the halves joined.
            unsafe {
                let p = rows.as_ptr();
                let z = [
                    _mm512_loadu_pd(p),
                    _mm512_loadu_pd(p.add(8)),
                    _mm512_loadu_pd(p.add(16)),
                    _mm512_loadu_pd(p.add(24)),
                ];
                let lo01 = idx([0, 4, 8, 12, 1, 5, 9, 13]);
                let lo23 = idx([2, 6, 10, 14, 3, 7, 11, 15]);
                let w0 = _mm512_permutex2var_pd(z[0], lo01, z[1]);
                let w1 = _mm512_permutex2var_pd(z[0], lo23, z[1]);
                let x0 = _mm512_permutex2var_pd(z[2], lo01, z[3]);
                let x1 = _mm512_permutex2var_pd(z[2], lo23, z[3]);
                let first = idx([0, 1, 2, 3, 8, 9, 10, 11]);
                let second = idx([4, 5, 6, 7, 12, 13, 14, 15]);
                [
                    Avx8(_mm512_permutex2var_pd(w0, first, x0)),
                    Avx8(_mm512_permutex2var_pd(w0, second, x0)),
                    Avx8(_mm512_permutex2var_pd(w1, first, x1)),
                    Avx8(_mm512_permutex2var_pd(w1, second, x1)),
                ]
            }
        }
        #[inline(always)]
        fn store_rows(x: &[Self; 4], rows: &mut [f64]) {
            assert!(rows.len() >= 32);
            // SAFETY: as above; 32 values in bounds (asserted). The inverse of `load_rows`.
            unsafe {
                let (c0, c1, c2, c3) = (x[0].0, x[1].0, x[2].0, x[3].0);
                let lo = idx([0, 8, 1, 9, 2, 10, 3, 11]);
                let hi = idx([4, 12, 5, 13, 6, 14, 7, 15]);
                let u0 = _mm512_permutex2var_pd(c0, lo, c1);
                let v0 = _mm512_permutex2var_pd(c0, hi, c1);
                let u1 = _mm512_permutex2var_pd(c2, lo, c3);
                let v1 = _mm512_permutex2var_pd(c2, hi, c3);
                let a = idx([0, 1, 8, 9, 2, 3, 10, 11]);
                let b = idx([4, 5, 12, 13, 6, 7, 14, 15]);
                let p = rows.as_mut_ptr();
                _mm512_storeu_pd(p, _mm512_permutex2var_pd(u0, a, u1));
                _mm512_storeu_pd(p.add(8), _mm512_permutex2var_pd(u0, b, u1));
                _mm512_storeu_pd(p.add(16), _mm512_permutex2var_pd(v0, a, v1));
                _mm512_storeu_pd(p.add(24), _mm512_permutex2var_pd(v0, b, v1));
            }
        }
    }
}

/// The batch's worker threads: a job is run by the calling thread and by every worker that
/// joins it, then the call returns. Rayon's scopes cost a worker wake-up and a caller wake-up
/// per call (tens of microseconds on a VM), as long as a whole 1024-pendulum step; these
/// workers instead spin for a short while after each job, so calls in a loop (one step per
/// call from Python) reach them in well under a microsecond, and park after that.
mod pool {
    use std::cell::UnsafeCell;
    use std::fmt;
    use std::hint::spin_loop;
    use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
    use std::sync::{Arc, Mutex};
    use std::thread::{self, JoinHandle};
    use std::time::{Duration, Instant};

    /// How long an idle worker spins for the next job before it parks: long enough to bridge
    /// the gap between two calls in a loop, short enough not to keep a core busy for nothing.
    const SPIN: Duration = Duration::from_micros(200);
    /// The "job open" bit of `Shared::state`; the low bits count the workers running it.
    const OPEN: usize = 1 << (usize::BITS - 1);

    type Job = &'static (dyn Fn(usize) + Sync);

    struct Shared {
        generation: AtomicU64,
        state: AtomicUsize,
        job: UnsafeCell<Option<Job>>,
        shutdown: AtomicBool,
    }

    // SAFETY: `job` is written only by the submitting thread while no worker can hold it
    // (state == 0: closed, none active) and read only by workers that joined while it was
    // open (the Release store of OPEN after the write, the Acquire CAS of the join).
    unsafe impl Sync for Shared {}

    pub struct Pool {
        shared: Arc<Shared>,
        workers: Vec<JoinHandle<()>>,
        submit: Mutex<()>,
    }

    impl fmt::Debug for Pool {
        fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(f, "Pool({} workers)", self.workers.len())
        }
    }

    impl Pool {
        pub fn new(workers: usize) -> std::io::Result<Self> {
            let shared = Arc::new(Shared {
                generation: AtomicU64::new(0),
                state: AtomicUsize::new(0),
                job: UnsafeCell::new(None),
                shutdown: AtomicBool::new(false),
            });
            let mut pool = Pool {
                shared: shared.clone(),
                workers: Vec::with_capacity(workers),
                submit: Mutex::new(()),
            };
            for i in 0..workers {
                let s = shared.clone();
                // On failure `pool` is dropped, which stops the workers already started.
                let h = thread::Builder::new()
                    .name(format!("rotpen-batch-{i}"))
                    .spawn(move || work(&s, i + 1))?;
                pool.workers.push(h);
            }
            Ok(pool)
        }

        /// Runs `f(0)` on the calling thread and `f(i)` on each worker i (1-based) that joins
        /// in time, and returns when every run has finished. `f` may run any number of times
        /// per worker, or only here: it must claim its work (as the tile counters do). A job
        /// submitted while another is running (another thread on the same batch) runs on the
        /// calling thread alone.
        pub fn run(&self, f: &(dyn Fn(usize) + Sync)) {
            let Ok(_guard) = self.submit.try_lock() else {
                f(0);
                return;
            };
            let sh = &*self.shared;
            // SAFETY: state == 0 here (the previous job was closed and drained), so no worker
            // reads `job`; the lifetime is erased only until the drain below.
            unsafe {
                *sh.job.get() = Some(std::mem::transmute::<&(dyn Fn(usize) + Sync), Job>(f));
            }
            sh.state.store(OPEN, Ordering::Release);
            sh.generation.fetch_add(1, Ordering::Release);
            for w in &self.workers {
                w.thread().unpark();
            }
            f(0);
            // Close the job to new workers, then wait for those running it: the work is
            // claimed already, so this is the tail of at most one tile.
            sh.state.fetch_and(!OPEN, Ordering::AcqRel);
            let mut spins = 0u32;
            while sh.state.load(Ordering::Acquire) != 0 {
                // A worker preempted mid-tile: let it have the core.
                spins = spins.saturating_add(1);
                if spins < 256 {
                    spin_loop();
                } else {
                    thread::yield_now();
                }
            }
            // SAFETY: closed and drained: no worker holds the job.
            unsafe { *sh.job.get() = None };
        }
    }

    impl Drop for Pool {
        fn drop(&mut self) {
            self.shared.shutdown.store(true, Ordering::Release);
            for w in self.workers.drain(..) {
                w.thread().unpark();
                let _ = w.join();
            }
        }
    }

    fn work(sh: &Shared, id: usize) {
        let mut seen = sh.generation.load(Ordering::Acquire);
        loop {
            let idle = Instant::now();
            let mut spins = 0u32;
            loop {
                if sh.shutdown.load(Ordering::Acquire) {
                    return;
                }
                let g = sh.generation.load(Ordering::Acquire);
                if g != seen {
                    seen = g;
                    break;
                }
                spins = spins.wrapping_add(1);
                if !spins.is_multiple_of(64) {
                    spin_loop();
                } else if idle.elapsed() < SPIN {
                    // Give the core away if anything else wants it: on a busy machine the
                    // caller itself may be waiting for this core.
                    thread::yield_now();
                } else {
                    thread::park();
                }
            }
            let mut s = sh.state.load(Ordering::Acquire);
            while s & OPEN != 0 {
                match sh
                    .state
                    .compare_exchange_weak(s, s + 1, Ordering::AcqRel, Ordering::Acquire)
                {
                    Ok(_) => {
                        // SAFETY: joined while open: the job stays valid until we leave.
                        if let Some(job) = unsafe { *sh.job.get() } {
                            job(id);
                        }
                        sh.state.fetch_sub(1, Ordering::Release);
                        break;
                    }
                    Err(now) => s = now,
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Kernels.
// ---------------------------------------------------------------------------------------------

/// Number of model constants per pendulum.
const NC: usize = 8;
/// The widest lane type has at most this many lanes (sizes the lane buffers).
pub const PAD: usize = 32;
/// Per-pendulum constants are padded to a multiple of this: every lane width (4, 8, 24)
/// divides it, so a pack never reads past the rows.
const CONSTS_ALIGN: usize = 96;

/// The lanes of the AVX-512 kernel: three zmm vectors per pack (24 pendulums). One chain of
/// dependent operations per stage leaves the units idle; measured on a Sapphire Rapids core,
/// three independent chains ran 3 % faster than four (which spill) and 1.5 times one.
#[cfg(target_arch = "x86_64")]
pub type Avx512Lanes = Tri<avx512::Avx8>;
/// The lanes of the AVX2 kernel: two ymm vectors per pack (8 pendulums).
#[cfg(target_arch = "x86_64")]
pub type Avx2Lanes = Pair<avx2::Avx4>;

/// Which lanes and sin/cos the kernel uses. All fast kernels give the same bits as each other
/// (same operations lane by lane); they differ in speed only.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// Portable `wide::f64x4` lanes (SSE2 on baseline x86-64) with the vectorized sin/cos.
    X4,
    /// Portable `wide::f64x8` lanes with the vectorized sin/cos.
    X8,
    /// AVX2, two ymm vectors per pack (8 pendulums), selected at runtime.
    Avx2,
    /// AVX-512F, three zmm vectors per pack (24 pendulums), selected at runtime.
    Avx512,
    /// libm `f64::sin_cos` per lane where the scalar plant calls it: bit-identical to
    /// [`crate::Plant`] (on the widest lanes available for the rest of the arithmetic).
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

    /// The fastest fast kernel this CPU runs.
    pub fn best() -> Self {
        Self::ALL
            .into_iter()
            .find(|k| k.available())
            .unwrap_or(Self::X8)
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
    /// Workers besides the calling thread (None: the calling thread only).
    pool: Option<pool::Pool>,
    threads: usize,
    /// The next state of [`Self::step`] and [`Self::step_into`], swapped with `state` (empty
    /// until the first step).
    scratch: Vec<f64>,
}

/// Pendulum-steps below which a call runs on the calling thread alone: waking a worker costs
/// about as much as a thousand pendulum-steps.
const PARALLEL_MIN_WORK: usize = 1024;
/// Most parts the tiles of a call are split into (one per participating thread).
const MAX_PARTS: usize = 16;

/// A part's tile counter on its own cache line (two threads claiming tiles from counters
/// that share one would pass the line back and forth on every claim).
#[repr(align(128))]
struct Counter(AtomicUsize);
/// Packs per tile: a tile's states stay in registers and L1, and enough tiles remain for the
/// threads to share a 1024-pendulum step.
const TILE_PACKS: usize = 8;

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
            if m.h_max() < h_max.0 {
                h_max = (m.h_max(), i);
            }
            last = m.constants().to_array();
            fill(i, &last);
        }
        // Broadcast, and padding lanes copy the last pendulum so they stay finite.
        (n_models..npad).for_each(|i| fill(i, &last));
        let threads = threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |v| v.get()))
            .max(1);
        let pool = if threads > 1 {
            Some(
                pool::Pool::new(threads - 1).map_err(|e| BatchError::Threads {
                    threads,
                    reason: e.to_string(),
                })?,
            )
        } else {
            None
        };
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
            pool,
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
        self.threads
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
        let result = match self.kernel {
            Kernel::X4 => self.run_tiles(4, work, |p| self.tile::<f64x4, _>(p, &job, &FastTrig)),
            Kernel::X8 => self.run_tiles(8, work, |p| self.tile::<f64x8, _>(p, &job, &FastTrig)),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `new` refused Avx2 unless the CPU has AVX2.
            Kernel::Avx2 => self.run_tiles(Avx2Lanes::W, work, |p| unsafe {
                self.tile_avx2(p, &job, &FastTrig)
            }),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `new` refused Avx512 unless the CPU has AVX-512F.
            Kernel::Avx512 => self.run_tiles(Avx512Lanes::W, work, |p| unsafe {
                self.tile_avx512(p, &job, &FastTrig)
            }),
            #[cfg(target_arch = "x86_64")]
            Kernel::Exact if Kernel::Avx512.available() => {
                // SAFETY: AVX-512F detected on the line above.
                self.run_tiles(Avx512Lanes::W, work, |p| unsafe {
                    self.tile_avx512(p, &job, &ExactTrig)
                })
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Exact if Kernel::Avx2.available() => {
                // SAFETY: AVX2 detected on the line above.
                self.run_tiles(Avx2Lanes::W, work, |p| unsafe {
                    self.tile_avx2(p, &job, &ExactTrig)
                })
            }
            Kernel::Exact => {
                self.run_tiles(4, work, |p| self.tile::<f64x4, _>(p, &job, &ExactTrig))
            }
            #[cfg(not(target_arch = "x86_64"))]
            Kernel::Avx2 | Kernel::Avx512 => unreachable!("refused by new"),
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
    /// workers when the call is worth sharing (the tiles are claimed one at a time, so a
    /// busy core just takes fewer). The first divergence by (step, pendulum).
    fn run_tiles<F>(&self, w: usize, work: usize, tile: F) -> Option<(usize, usize, Fault)>
    where
        F: Fn(std::ops::Range<usize>) -> Option<(usize, usize, Fault)> + Sync,
    {
        let npacks = self.n.div_ceil(w);
        let ntiles = npacks.div_ceil(TILE_PACKS);
        let packs = |t: usize| t * TILE_PACKS..((t + 1) * TILE_PACKS).min(npacks);
        let first = match &self.pool {
            Some(pool) if work >= PARALLEL_MIN_WORK && ntiles > 1 => {
                // The tiles in one contiguous part per participant, claimed one at a time from
                // the part's counter: each thread steps the same pendulums call after call (their
                // states stay in its cache), and takes over the rest of a part whose owner is
                // late or busy.
                let parts = self.threads.min(ntiles).min(MAX_PARTS);
                let part = |k: usize| k * ntiles / parts..(k + 1) * ntiles / parts;
                let next: [Counter; MAX_PARTS] = std::array::from_fn(|k| {
                    Counter(AtomicUsize::new(if k < parts { part(k).start } else { 0 }))
                });
                let first = Mutex::new(None::<(usize, usize, Fault)>);
                let share = |me: usize| {
                    let mut mine = None;
                    for k in (0..parts).map(|k| (k + me) % parts) {
                        let end = part(k).end;
                        loop {
                            let t = next[k].0.fetch_add(1, Ordering::Relaxed);
                            if t >= end {
                                break;
                            }
                            if let Some(e) = tile(packs(t)) {
                                mine = Some(mine.map_or(e, |m: (usize, usize, Fault)| m.min(e)));
                            }
                        }
                    }
                    if let Some(e) = mine {
                        let mut f = first.lock().unwrap_or_else(|p| p.into_inner());
                        *f = Some(f.map_or(e, |m| m.min(e)));
                    }
                };
                pool.run(&share);
                first.into_inner().unwrap_or_else(|p| p.into_inner())
            }
            _ => (0..ntiles).filter_map(|t| tile(packs(t))).min(),
        };
        first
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
    use crate::rng::Rng;
    use crate::{Params, Plant, State};

    fn check_trig(x: f64, worst: &mut f64) {
        let (s, c) = sin_cos(f64x4::splat(x));
        let (s8, c8) = sin_cos_lanes(f64x8::splat(x));
        for (got, want) in [(s.to_array()[0], x.sin()), (c.to_array()[0], x.cos())] {
            let err = (got - want).abs();
            let bound = TRIG_REL_BOUND * want.abs() + TRIG_ABS_BOUND;
            assert!(
                err <= bound,
                "x = {x:e}: {got:e} vs {want:e}, err {err:e} > {bound:e}"
            );
            *worst = worst.max(err / (f64::EPSILON * want.abs().max(f64::MIN_POSITIVE)));
        }
        assert_eq!(s.to_array()[0].to_bits(), s8.to_array()[0].to_bits());
        assert_eq!(c.to_array()[0].to_bits(), c8.to_array()[0].to_bits());
    }

    #[test]
    fn simd_sin_cos_error_bound_over_a_wide_range() {
        let mut seed = Rng::new(11);
        let mut worst = 0.0f64;
        for &scale in &[
            1e-300, 1e-8, 1e-3, 0.5, 1.0, 4.0, 10.0, 100.0, 1e3, 1e4, 1e5, 7.9e5, 1e6, 1e12, 1e300,
        ] {
            for _ in 0..20_000 {
                let x = (2.0 * seed.uniform() - 1.0) * scale;
                check_trig(x, &mut worst);
            }
        }
        // Next to multiples of pi/2, where the reduction cancels.
        for k in (1..520_000i64)
            .step_by(97)
            .chain([1, 2, 3, 4, 5, 6, 7, 8, 355, 710, 1420, 103_993])
        {
            let m = k as f64 * std::f64::consts::FRAC_PI_2;
            for d in -3i64..=3 {
                let x = f64::from_bits((m.to_bits() as i64 + d) as u64);
                check_trig(x, &mut worst);
                check_trig(-x, &mut worst);
            }
        }
        for x in [
            0.0,
            -0.0,
            f64::MIN_POSITIVE,
            std::f64::consts::FRAC_PI_4,
            SIMD_TRIG_MAX_ARG,
            -SIMD_TRIG_MAX_ARG,
        ] {
            check_trig(x, &mut worst);
        }
        eprintln!("worst sin/cos error over the sweep: {worst:.3} ulp (relative to |f(x)|)");
        let (s, c) = sin_cos(f64x4::new([
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1.0,
        ]));
        assert!(s.to_array()[..3]
            .iter()
            .chain(&c.to_array()[..3])
            .all(|v| v.is_nan()));
        assert_eq!(s.to_array()[3], 1f64.sin());
    }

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
        // Same constants and the same operations: the exact kernel is bit-identical to Plant.
        let mut seed = Rng::new(5);
        let n = 37; // not a multiple of any lane width
        let ms = models(n, &mut seed);
        let x0 = states(n, &mut seed);
        let u: Vec<f64> = (0..50 * n).map(|_| 6.0 * seed.uniform() - 3.0).collect();
        for substeps in [1, 3] {
            let want = singles(&ms, &x0, &u, 2e-3, substeps);
            let mut b = BatchPlant::new(&ms, x0.clone(), substeps, Some(1), Kernel::Exact).unwrap();
            let got = b.run(&u, 2e-3).unwrap();
            assert!(got
                .iter()
                .zip(&want)
                .all(|(a, b)| a.to_bits() == b.to_bits()));
            assert_eq!(b.state, want[want.len() - 4 * n..]);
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
        // the exact kernel equals single plants bit for bit, the fast ones each other.
        let mut seed = Rng::new(13);
        for n in [1, 3, 7, 9, 23, 24, 25, 95, 97, 193, 400] {
            let ms = models(n, &mut seed);
            let x0 = states(n, &mut seed);
            let u: Vec<f64> = (0..7 * n).map(|_| 6.0 * seed.uniform() - 3.0).collect();
            let want = singles(&ms, &x0, &u, 1e-3, 1);
            let mut first: Option<Vec<f64>> = None;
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
                    if kernel == Kernel::Exact {
                        assert_eq!(got, want, "exact n {n}");
                    } else if let Some(f) = &first {
                        assert_eq!(&got, f, "{kernel:?} n {n}");
                    } else {
                        first = Some(got);
                    }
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
