//! A batch of N independent pendulums, each with its own parameters, state and input,
//! stepped together: explicit SIMD across pendulums (`wide` lanes, a vectorized sin/cos)
//! and rayon across cores.
//!
//! The dynamics are exactly those of [`Pendulum::derivatives`], evaluated with the same
//! precomputed constants and the same sequence of IEEE operations (no FMA contraction), and
//! the integrator is the same RK4 with integer substeps and a zero-order-held input as
//! [`crate::Plant::step`]. The only difference is sin/cos: the fast path uses [`sin_cos`]
//! below (error bound documented and tested there); `exact` batches call `f64::sin_cos` per
//! lane and are bit-identical to N single plants.
//!
//! Layout: the state is stored as numpy would (`n x 4`, row-major), so it crosses into
//! Python without reshuffling; the kernel transposes each pack of `W` pendulums into lanes,
//! keeps them in registers over all steps of a run, and writes back. The model constants are
//! stored structure-of-arrays (8 values per pendulum), padded to whole packs.

use crate::model::Pendulum;
use crate::plant::{check_dt, StepError};
use rayon::prelude::*;
use std::fmt;
use std::ops::{Add, Div, Mul, Neg, Sub};
use std::sync::atomic::{AtomicUsize, Ordering};
use wide::{f64x4, f64x8};

/// Why a batch step or run was refused; the batch is unchanged when this is returned.
#[derive(Debug, Clone, PartialEq)]
pub enum BatchError {
    /// dt must be finite and > 0.
    BadStep(f64),
    /// An input is not finite: flat index into the inputs (`step * n + pendulum`) and value.
    BadInput { index: usize, value: f64 },
    /// The inputs or the output buffer do not have the size the call needs.
    BadLength {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// A pendulum's state became non-finite at a step (the first such step over the batch).
    Diverged { step: usize, pendulum: usize },
}

impl fmt::Display for BatchError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadStep(dt) => write!(f, "dt must be finite and > 0, got {dt}"),
            Self::BadInput { index, value } => write!(f, "input [{index}] = {value} is not finite"),
            Self::BadLength {
                what,
                expected,
                got,
            } => {
                write!(f, "{what} must have {expected} values, got {got}")
            }
            Self::Diverged { step, pendulum } => {
                write!(
                    f,
                    "step {step}: pendulum {pendulum}: the step made the state non-finite"
                )
            }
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
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Vectorized sin/cos.
// ---------------------------------------------------------------------------------------------

/// Arguments with |x| above this are handed to the scalar `f64::sin_cos` (so are NaN and inf):
/// below it the quadrant n = round(x 2/pi) satisfies |n| < 2^19 and n times each 33-bit piece
/// of pi/2 is exact.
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
    // Exact: |n| < 2^20 and each piece has 33 bits; x - n P1 is exact by Sterbenz.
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

/// sin and cos of every value of `x` into `sin` and `cos` (the shortest length of the three)
/// by [`sin_cos_lanes`] on the widest lanes this CPU runs: the same bits on every lane type.
/// For callers outside the kernel (the environments' observations, `crate::vec_env`).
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

/// A SIMD vector of `W` (<= 8) f64 lanes the batch kernel is written over.
pub trait Lane:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    const W: usize;
    fn splat(v: f64) -> Self;
    /// The first `W` values of `s`.
    fn load(s: &[f64]) -> Self;
    /// Into the first `W` values of `s`.
    fn store(self, s: &mut [f64]);
    /// From t = x 2/pi + 1.5 2^52 (quadrant k in its low mantissa bits) and sin, cos of the
    /// reduced argument: sin = [s, c, -s, -c][k], cos = [c, -s, -c, s][k].
    fn quadrant(t: Self, s: Self, c: Self) -> (Self, Self);
    /// Bit mask of the lanes with |x| > bound or NaN.
    fn out_of_range(self, bound: f64) -> u32;
    /// Bit mask of the non-finite lanes.
    fn nonfinite_mask(self) -> u32;
    #[inline(always)]
    fn sin_cos_fast(self) -> (Self, Self) {
        sin_cos_lanes(self)
    }
    /// `f64::sin_cos` lane by lane: bit-identical to the scalar plant.
    #[inline(always)]
    fn sin_cos_exact(self) -> (Self, Self) {
        let (mut x, mut s, mut c) = ([0.0; PAD], [0.0; PAD], [0.0; PAD]);
        self.store(&mut x);
        for j in 0..Self::W {
            (s[j], c[j]) = x[j].sin_cos();
        }
        (Self::load(&s), Self::load(&c))
    }
}

macro_rules! impl_wide_lane {
    ($f:ty, $u:ty, $w:literal) => {
        impl Lane for $f {
            const W: usize = $w;
            #[inline(always)]
            fn splat(v: f64) -> Self {
                <$f>::splat(v)
            }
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
            #[inline(always)]
            fn nonfinite_mask(self) -> u32 {
                !self.is_finite().to_bitmask() & ((1u32 << $w) - 1)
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

impl<L: Lane> Lane for Pair<L> {
    const W: usize = 2 * L::W;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        Pair(L::splat(v), L::splat(v))
    }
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
    fn nonfinite_mask(self) -> u32 {
        self.0.nonfinite_mask() | (self.1.nonfinite_mask() << L::W)
    }
}

/// AVX2 lanes (`__m256d`), used only after `is_x86_feature_detected!("avx2")`: the portable
/// build targets baseline x86-64 (SSE2), where `wide` can only use 128-bit registers.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Lane;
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

    impl Lane for Avx4 {
        const W: usize = 4;
        #[inline(always)]
        fn splat(v: f64) -> Self {
            // SAFETY: as above.
            Avx4(unsafe { _mm256_set1_pd(v) })
        }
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
        fn nonfinite_mask(self) -> u32 {
            // SAFETY: as above. x - x is 0 for finite x and NaN otherwise.
            unsafe {
                let d = _mm256_sub_pd(self.0, self.0);
                _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_NEQ_UQ>(d, _mm256_setzero_pd())) as u32
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Model constants, structure-of-arrays.
// ---------------------------------------------------------------------------------------------

/// Number of model constants per pendulum.
const NC: usize = 8;
/// Packs are padded to this many pendulums (the widest lane type).
const PAD: usize = 8;

/// The constants of [`Pendulum`] for one pendulum, computed by the same expressions (so the
/// same bits) as `Pendulum::new`; `consts_match_pendulum_derivatives` checks that.
fn constants(m: &Pendulum) -> [f64; NC] {
    let p = m.params();
    let kv = p.eta() * p.K_g * p.k_t / p.R_m;
    [
        p.J_r + p.m_p * p.L_r * p.L_r,        // a1
        0.25 * p.m_p * p.L_p * p.L_p,         // c1
        0.5 * p.m_p * p.L_p * p.L_r,          // h12
        p.J_p + 0.25 * p.m_p * p.L_p * p.L_p, // h22
        0.5 * p.m_p * p.g * p.L_p,            // gt
        kv,                                   // kv
        kv * p.K_g * p.k_m + p.B_r,           // br_eff
        p.B_p,                                // bp
    ]
}

/// A pack's constants as lanes.
#[derive(Clone, Copy)]
struct PackConsts<L> {
    a1: L,
    c1: L,
    h12: L,
    h22: L,
    gt: L,
    kv: L,
    br_eff: L,
    bp: L,
}

/// x_dot for a pack: the statement-for-statement vector image of `Pendulum::derivatives`.
#[inline(always)]
fn derivatives<L: Lane, const EXACT: bool>(k: &PackConsts<L>, x: &[L; 4], u: L) -> [L; 4] {
    let (s, c) = if EXACT {
        x[1].sin_cos_exact()
    } else {
        x[1].sin_cos_fast()
    };
    let (td, ad) = (x[2], x[3]);
    let s2 = L::splat(2.0) * s * c;
    let r1 = k.kv * u - k.br_eff * td - k.c1 * s2 * ad * td - k.h12 * s * ad * ad;
    let r2 = L::splat(0.5) * k.c1 * s2 * td * td - k.bp * ad + k.gt * s;
    let h11 = k.a1 + k.c1 * s * s;
    let h12 = -k.h12 * c;
    let inv_det = L::splat(1.0) / (h11 * k.h22 - h12 * h12);
    [
        td,
        ad,
        (k.h22 * r1 - h12 * r2) * inv_det,
        (h11 * r2 - h12 * r1) * inv_det,
    ]
}

#[inline(always)]
fn axpy<L: Lane>(x: &[L; 4], k: &[L; 4], h: L) -> [L; 4] {
    [
        x[0] + k[0] * h,
        x[1] + k[1] * h,
        x[2] + k[2] * h,
        x[3] + k[3] * h,
    ]
}

/// `substeps` RK4 steps of size h with u held: the image of `integrate::rk4`.
#[inline(always)]
fn rk4<L: Lane, const EXACT: bool>(
    k: &PackConsts<L>,
    x: [L; 4],
    u: L,
    h: &StepSizes<L>,
    substeps: u32,
) -> [L; 4] {
    let mut y = x;
    for _ in 0..substeps {
        let k1 = derivatives::<L, EXACT>(k, &y, u);
        let k2 = derivatives::<L, EXACT>(k, &axpy(&y, &k1, h.half), u);
        let k3 = derivatives::<L, EXACT>(k, &axpy(&y, &k2, h.half), u);
        let k4 = derivatives::<L, EXACT>(k, &axpy(&y, &k3, h.full), u);
        let two = L::splat(2.0);
        y = [
            y[0] + (k1[0] + (k2[0] + k3[0]) * two + k4[0]) * h.sixth,
            y[1] + (k1[1] + (k2[1] + k3[1]) * two + k4[1]) * h.sixth,
            y[2] + (k1[2] + (k2[2] + k3[2]) * two + k4[2]) * h.sixth,
            y[3] + (k1[3] + (k2[3] + k3[3]) * two + k4[3]) * h.sixth,
        ];
    }
    y
}

#[derive(Clone, Copy)]
struct StepSizes<L> {
    full: L,
    half: L,
    sixth: L,
}

impl<L: Lane> StepSizes<L> {
    /// The same scalars as `integrate::rk4`: h = dt / substeps, 0.5 h and h / 6.
    fn new(dt: f64, substeps: u32) -> Self {
        let h = dt / f64::from(substeps.max(1));
        Self {
            full: L::splat(h),
            half: L::splat(0.5 * h),
            sixth: L::splat(h / 6.0),
        }
    }
}

/// Where a run writes: every step (`steps x n x 4`) or only the final state (`n x 4`).
#[derive(Clone, Copy)]
struct OutPtr {
    ptr: *mut f64,
    record: bool,
}

// SAFETY: the pointer is only written through by pack workers at disjoint pendulum indices
// (see `run_packs`), while the `&mut [f64]` it came from is borrowed for the whole run.
unsafe impl Send for OutPtr {}
unsafe impl Sync for OutPtr {}

/// The arguments of one run, shared by its tiles.
#[derive(Clone, Copy)]
struct Job<'a> {
    inputs: &'a [f64],
    steps: usize,
    dt: f64,
    out: OutPtr,
    stop: &'a AtomicUsize,
}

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
    /// f64x4 lanes with scalar `f64::sin_cos`: bit-identical to [`crate::Plant`].
    Exact,
}

impl Kernel {
    /// The fastest fast kernel this CPU runs.
    pub fn best() -> Self {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            return Self::Avx2;
        }
        Self::X8
    }

    /// Whether this CPU can run the kernel.
    pub fn available(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => std::is_x86_feature_detected!("avx2"),
            #[cfg(not(target_arch = "x86_64"))]
            Self::Avx2 => false,
            _ => true,
        }
    }
}

/// N pendulums stepped together. See the module docs.
#[derive(Debug)]
pub struct BatchPlant {
    n: usize,
    /// Constants, `NC` rows of `n` rounded up to `PAD`, row-major: consts[c * npad + i]; one
    /// pack (npad = PAD) when all pendulums share one model (`shared`).
    consts: Vec<f64>,
    shared: bool,
    /// n x 4 row-major: [theta, alpha, theta_dot, alpha_dot] per pendulum.
    pub state: Vec<f64>,
    pub t: f64,
    substeps: u32,
    kernel: Kernel,
    pool: Option<rayon::ThreadPool>,
    threads: usize,
}

/// Pendulum-steps below which a call runs on the calling thread (a rayon fork costs ~10 us).
const PARALLEL_MIN_WORK: usize = 4096;
/// Pendulums per tile: one tile's states, constants and input row fit in L1.
const TILE: usize = 128;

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
    /// by `model(i)` in order, so no intermediate list of models is held.
    pub fn from_models(
        n_models: usize,
        mut model: impl FnMut(usize) -> Pendulum,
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
            return Err(BatchError::BadLength {
                what: "kernel (not supported by this CPU)",
                expected: 0,
                got: 1,
            });
        }
        if n_models != 1 && n_models != n {
            return Err(BatchError::BadLength {
                what: "models",
                expected: n,
                got: n_models,
            });
        }
        if let Some(i) = x0.iter().position(|v| !v.is_finite()) {
            return Err(BatchError::BadInput {
                index: i,
                value: x0[i],
            });
        }
        let npad = if n_models == 1 {
            PAD
        } else {
            n.div_ceil(PAD).max(1) * PAD
        };
        let mut consts = vec![0.0; NC * npad];
        let mut fill = |i: usize, c: &[f64; NC]| {
            for (j, v) in c.iter().enumerate() {
                consts[j * npad + i] = *v;
            }
        };
        let mut last = [0.0; NC];
        for i in 0..n_models {
            last = constants(&model(i));
            fill(i, &last);
        }
        // Broadcast, and padding lanes copy the last pendulum so they stay finite.
        (n_models..npad).for_each(|i| fill(i, &last));
        let threads = threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |v| v.get()))
            .max(1);
        let pool = if threads > 1 {
            Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .map_err(|_| BatchError::BadLength {
                        what: "threads",
                        expected: 1,
                        got: threads,
                    })?,
            )
        } else {
            None
        };
        Ok(Self {
            n,
            consts,
            shared: n_models == 1,
            state: x0,
            t: 0.0,
            substeps: substeps.max(1),
            kernel,
            pool,
            threads,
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

    /// Bytes held for the model constants (8 per pendulum, padded).
    pub fn constants_bytes(&self) -> usize {
        self.consts.len() * std::mem::size_of::<f64>()
    }

    /// Replaces pendulum `i`'s model (its constants, by the same expressions as `new`), e.g.
    /// new parameters at an episode reset (`crate::vec_env`). The batch must hold one model
    /// per pendulum, or be a single pendulum; the other pendulums are untouched.
    pub fn set_model(&mut self, i: usize, model: &Pendulum) -> Result<(), BatchError> {
        if i >= self.n || (self.shared && self.n != 1) {
            return Err(BatchError::BadLength {
                what: "set_model (an index of a batch with one model per pendulum)",
                expected: self.n,
                got: i,
            });
        }
        let npad = self.consts.len() / NC;
        // Lane i; the padding lanes copy the last pendulum (all lanes for a single one).
        let lanes = if i + 1 == self.n { i..npad } else { i..i + 1 };
        for (c, v) in constants(model).iter().enumerate() {
            self.consts[c * npad + lanes.start..c * npad + lanes.end].fill(*v);
        }
        Ok(())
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
        if let Some(i) = x0.iter().position(|v| !v.is_finite()) {
            return Err(BatchError::BadInput {
                index: i,
                value: x0[i],
            });
        }
        self.state.copy_from_slice(x0);
        self.t = 0.0;
        Ok(())
    }

    /// Checks a run's arguments: dt, the input count and every input finite.
    pub fn check(&self, inputs: &[f64], dt: f64) -> Result<usize, BatchError> {
        check_dt(dt)?;
        if self.n == 0 {
            return Ok(0);
        }
        if !inputs.len().is_multiple_of(self.n) {
            return Err(BatchError::BadLength {
                what: "inputs",
                expected: self.n * (inputs.len() / self.n + 1),
                got: inputs.len(),
            });
        }
        if let Some(i) = inputs.iter().position(|v| !v.is_finite()) {
            return Err(BatchError::BadInput {
                index: i,
                value: inputs[i],
            });
        }
        Ok(inputs.len() / self.n)
    }

    /// Advances from the current state through `inputs` (`steps x n`, row-major: the input
    /// of every pendulum at step 0, then step 1, ...) without changing `self`. With `record`,
    /// `out` receives every state (`steps x n x 4`), otherwise only the final one (`n x 4`).
    /// Returns the step count. Call [`Self::commit`] with the final state to apply it.
    pub fn advance_into(
        &self,
        inputs: &[f64],
        dt: f64,
        record: bool,
        out: &mut [f64],
    ) -> Result<usize, BatchError> {
        let steps = self.check(inputs, dt)?;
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
        if steps == 0 || self.n == 0 {
            if !record {
                out.copy_from_slice(&self.state);
            }
            return Ok(steps);
        }
        let out = OutPtr {
            ptr: out.as_mut_ptr(),
            record,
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
        match self.kernel {
            Kernel::X4 => self.run_tiles(4, work, |p| self.tile::<f64x4, false>(p, &job)),
            Kernel::X8 => self.run_tiles(8, work, |p| self.tile::<f64x8, false>(p, &job)),
            Kernel::Exact => self.run_tiles(4, work, |p| self.tile::<f64x4, true>(p, &job)),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `new` refused Avx2 unless the CPU has AVX2.
            Kernel::Avx2 => self.run_tiles(8, work, |p| unsafe { self.tile_avx2(p, &job) }),
            #[cfg(not(target_arch = "x86_64"))]
            Kernel::Avx2 => unreachable!("refused by new"),
        }
        .map(|_| steps)
    }

    /// Applies the result of [`Self::advance_into`]: `final_state` (4 n values) after `steps`.
    pub fn commit(&mut self, final_state: &[f64], steps: usize, dt: f64) {
        self.state.copy_from_slice(final_state);
        self.t += steps as f64 * dt;
    }

    /// One step of every pendulum (`u.len() == n`); on error nothing changes.
    pub fn step(&mut self, u: &[f64], dt: f64) -> Result<&[f64], BatchError> {
        let mut next = vec![0.0; self.state.len()];
        self.advance_into(u, dt, false, &mut next)?;
        self.commit(&next, 1, dt);
        Ok(&self.state)
    }

    /// Runs `inputs.len() / n` steps, returning all states (`steps x n x 4`); on error nothing
    /// changes.
    pub fn run(&mut self, inputs: &[f64], dt: f64) -> Result<Vec<f64>, BatchError> {
        let steps = self.check(inputs, dt)?;
        let mut out = vec![0.0; steps * self.n * 4];
        self.advance_into(inputs, dt, true, &mut out)?;
        if steps > 0 {
            let last = out[(steps - 1) * self.n * 4..].to_vec();
            self.commit(&last, steps, dt);
        }
        Ok(out)
    }

    /// Runs `tile` over every tile of `w`-pendulum packs, in parallel when worth it; the
    /// first divergence by (step, pendulum).
    fn run_tiles<F>(&self, w: usize, work: usize, tile: F) -> Result<(), BatchError>
    where
        F: Fn(std::ops::Range<usize>) -> Option<(usize, usize)> + Sync,
    {
        let npacks = self.n.div_ceil(w);
        let tile_packs = (TILE / w).max(1);
        let ntiles = npacks.div_ceil(tile_packs);
        let packs = |t: usize| t * tile_packs..((t + 1) * tile_packs).min(npacks);
        let first = match &self.pool {
            Some(pool) if work >= PARALLEL_MIN_WORK && ntiles > 1 => pool.install(|| {
                (0..ntiles)
                    .into_par_iter()
                    .filter_map(|t| tile(packs(t)))
                    .min()
            }),
            _ => (0..ntiles).filter_map(|t| tile(packs(t))).min(),
        };
        match first {
            Some((step, pendulum)) => Err(BatchError::Diverged { step, pendulum }),
            None => Ok(()),
        }
    }

    /// [`Self::tile`] on AVX2 lanes, compiled with AVX2 enabled.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn tile_avx2(
        &self,
        packs: std::ops::Range<usize>,
        job: &Job<'_>,
    ) -> Option<(usize, usize)> {
        self.tile::<Pair<avx2::Avx4>, false>(packs, job)
    }

    /// All steps of a tile of packs (pendulums `packs.start * W ..`): steps outer, packs inner,
    /// so each step reads one contiguous stretch of an input row and writes one of an output
    /// row, and the tile's states and constants stay in L1. Returns the first (step, pendulum)
    /// that became non-finite; then this tile stops, and every tile stops after that step.
    #[inline(always)]
    fn tile<L: Lane, const EXACT: bool>(
        &self,
        packs: std::ops::Range<usize>,
        job: &Job<'_>,
    ) -> Option<(usize, usize)> {
        let Job {
            inputs,
            steps,
            dt,
            out,
            stop,
        } = *job;
        let (n, w) = (self.n, L::W);
        let npad = self.consts.len() / NC;
        let h = StepSizes::<L>::new(dt, self.substeps);
        let valid = |p: usize| w.min(n - p * w);
        let consts: Vec<PackConsts<L>> = packs
            .clone()
            .map(|p| {
                let off = if self.shared { 0 } else { p * w };
                let row = |c: usize| L::load(&self.consts[c * npad + off..]);
                PackConsts {
                    a1: row(0),
                    c1: row(1),
                    h12: row(2),
                    h22: row(3),
                    gt: row(4),
                    kv: row(5),
                    br_eff: row(6),
                    bp: row(7),
                }
            })
            .collect();
        // Transpose each pack's rows of the n x 4 state into 4 lanes (padding lanes: zeros).
        let mut xs: Vec<[L; 4]> = packs
            .clone()
            .map(|p| {
                let mut buf = [[0.0f64; PAD]; 4];
                for j in 0..valid(p) {
                    for (c, b) in buf.iter_mut().enumerate() {
                        b[j] = self.state[4 * (p * w + j) + c];
                    }
                }
                [
                    L::load(&buf[0]),
                    L::load(&buf[1]),
                    L::load(&buf[2]),
                    L::load(&buf[3]),
                ]
            })
            .collect();
        let store = |x: &[L; 4], slot: usize, p: usize| {
            let mut b = [[0.0f64; PAD]; 4];
            for (c, bc) in b.iter_mut().enumerate() {
                x[c].store(bc);
            }
            let base = (slot * n + p * w) * 4;
            for j in 0..valid(p) {
                for (c, bc) in b.iter().enumerate() {
                    // SAFETY: base + 4 j + c < (slot + 1) n 4 <= out.len() (checked by the
                    // caller), and pendulums p w .. p w + valid belong to this tile alone.
                    unsafe { *out.ptr.add(base + 4 * j + c) = bc[j] };
                }
            }
        };
        let mut ubuf = [0.0f64; PAD];
        for s in 0..steps {
            if s > stop.load(Ordering::Relaxed) {
                return None;
            }
            let urow = &inputs[s * n..(s + 1) * n];
            for ((p, x), k) in packs.clone().zip(xs.iter_mut()).zip(&consts) {
                let v = valid(p);
                let u = if v == w {
                    L::load(&urow[p * w..])
                } else {
                    ubuf[..v].copy_from_slice(&urow[p * w..]);
                    L::load(&ubuf)
                };
                let next = rk4::<L, EXACT>(k, *x, u, &h, self.substeps);
                let bad = next.iter().fold(0u32, |m, v| m | v.nonfinite_mask()) & ((1u32 << v) - 1);
                if bad != 0 {
                    stop.fetch_min(s, Ordering::Relaxed);
                    return Some((s, p * w + bad.trailing_zeros() as usize));
                }
                *x = next;
                if out.record {
                    store(x, s, p);
                }
            }
        }
        if !out.record {
            for (p, x) in packs.zip(&xs) {
                store(x, 0, p);
            }
        }
        None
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
        for kernel in [Kernel::X4, Kernel::X8, Kernel::Avx2, Kernel::best()] {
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
            b.run(&[0.0, 1e308, 0.0, 0.0], 1.0),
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
