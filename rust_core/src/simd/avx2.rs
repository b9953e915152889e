//! AVX2 lanes (`__m256d`), used only after `is_x86_feature_detected!("avx2")`: the portable
//! build targets baseline x86-64 (SSE2), where `wide` can only use 128-bit registers.

use crate::simd::lanes::{Lane, Pair};
use crate::simd::real::Real;
use core::arch::x86_64::*;
use std::ops::{Add, Div, Mul, Neg, Sub};

/// Four f64 in a ymm register. Values exist only inside functions compiled with
/// `#[target_feature(enable = "avx2")]` that were entered after runtime detection (the type
/// is private to the crate, and the crate makes values only there: `simd::trig::sin_cos_slice`
/// and the batch's AVX2 tiles), which is what makes the intrinsics below sound; every method
/// is `#[inline(always)]` so it is compiled with those features.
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
            let sin_sign = _mm256_castsi256_pd(_mm256_slli_epi64::<62>(_mm256_and_si256(q, two)));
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

/// The lanes of the AVX2 kernel: two ymm vectors per pack (8 pendulums).
pub type Avx2Lanes = Pair<Avx4>;
