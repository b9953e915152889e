//! AVX-512 lanes (`__m512d`), used only after `is_x86_feature_detected!("avx512f")`.

use crate::simd::lanes::{Lane, Tri};
use crate::simd::real::Real;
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
            let sin_sign = _mm512_castsi512_pd(_mm512_slli_epi64::<62>(_mm512_and_si512(q, two)));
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

/// The lanes of the AVX-512 kernel: three zmm vectors per pack (24 pendulums). One chain of
/// dependent operations per stage leaves the units idle; measured on a Sapphire Rapids core,
/// three independent chains ran 3 % faster than four (which spill) and 1.5 times one.
pub type Avx512Lanes = Tri<Avx8>;
