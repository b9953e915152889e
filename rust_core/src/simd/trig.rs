//! sin and cos of the plant, on lanes and on `f64` alike: [`sin_cos_lanes`] (fdlibm's kernels
//! after a Cody-Waite reduction, only +, -, *, / and bit operations, so every lane type, `f64`
//! included, gives the same bits) with its error bound against the correctly rounded values
//! ([`TRIG_REL_BOUND`], [`TRIG_ABS_BOUND`]; checked in the tests), [`sin_cos`] on one value,
//! the same over a slice ([`sin_cos_slice`], for callers outside the kernel), and the stage
//! trig of the RK4 ([`Trig`]) that the scalar plant, every batch kernel and the closed loop in
//! lanes share. The platform's libm is not used for the plant: its bits differ between systems
//! and a per-lane call would keep the lanes scalar.

use crate::simd::lanes::{Lane, PAD};
use crate::simd::real::{sin_cos_shifted, StageTrig, SHIFT_MAX};
use wide::f64x4;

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
mod fdlibm {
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
use fdlibm::*;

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

/// sin and cos of one value: [`sin_cos_lanes`] on `f64`, the same bits as in any lane.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    sin_cos_lanes(x)
}

/// The stage trig of the plant's RK4, on `f64` and on every lane type: [`sin_cos_lanes`] for
/// a substep's first stage, and the later stages shifted from it by [`sin_cos_shifted`] (the
/// full sin/cos only in the lanes, if any, whose shift exceeds [`SHIFT_MAX`] or is NaN).
#[derive(Debug, Clone, Copy, Default)]
pub struct Trig;

impl<L: Lane> StageTrig<L> for Trig {
    #[inline(always)]
    fn sin_cos(&self, a: L) -> (L, L) {
        sin_cos_lanes(a)
    }
    #[inline(always)]
    fn shifted(&self, a: L, alpha: L, s: L, c: L) -> (L, L) {
        let d = a - alpha;
        let (ss, cs) = sin_cos_shifted(s, c, d);
        let far = d.out_of_range(SHIFT_MAX);
        if far == 0 {
            (ss, cs)
        } else {
            let (fs, fc) = sin_cos_lanes(a);
            (ss.blend(fs, far), cs.blend(fc, far))
        }
    }
}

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
    sin_cos_slice_lanes::<crate::simd::avx2::Avx2Lanes>(x, sin, cos)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use wide::f64x8;

    fn check_trig(x: f64, worst: &mut f64) {
        let (s, c) = sin_cos_lanes(f64x4::splat(x));
        let (s8, c8) = sin_cos_lanes(f64x8::splat(x));
        let (s1, c1) = sin_cos(x);
        assert_eq!(
            (s1.to_bits(), c1.to_bits()),
            (s8.to_array()[3].to_bits(), c8.to_array()[3].to_bits())
        );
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
        let (s, c) = sin_cos_lanes(f64x4::new([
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

    #[test]
    fn sin_cos_slice_is_the_kernels_sin_cos() {
        let mut rng = Rng::new(3);
        for n in [0, 1, 3, 7, 8, 9, 31, 257] {
            let x: Vec<f64> = (0..n).map(|_| 40.0 * rng.uniform() - 20.0).collect();
            let (mut s, mut c) = (vec![0.0; n], vec![0.0; n]);
            sin_cos_slice(&x, &mut s, &mut c);
            for i in 0..n {
                let (ls, lc) = sin_cos_lanes(f64x4::splat(x[i]));
                assert_eq!(s[i].to_bits(), ls.to_array()[0].to_bits());
                assert_eq!(c[i].to_bits(), lc.to_array()[0].to_bits());
                let (ws, wc) = x[i].sin_cos();
                assert!((s[i] - ws).abs() <= TRIG_REL_BOUND * ws.abs() + TRIG_ABS_BOUND);
                assert!((c[i] - wc).abs() <= TRIG_REL_BOUND * wc.abs() + TRIG_ABS_BOUND);
            }
        }
    }
}
