//! The lane types: a SIMD vector of f64 the batch kernel is written over
//! ([`Lane`], on top of the model's [`Real`]), its portable implementations on `wide::f64x4`
//! and `wide::f64x8`, and [`Pair`] / [`Tri`], two or three vectors side by side. The
//! instruction-set lanes are in `simd::avx2` and `simd::avx512`.

use crate::simd::real::Real;
use std::ops::{Add, Div, Mul, Neg, Sub};
use wide::{f64x4, f64x8};

/// The widest lane type has at most this many lanes (sizes the lane buffers).
pub const PAD: usize = 32;

/// One value per lane: a column of a pack (the lane code's structure-of-arrays storage).
pub type Col = [f64; PAD];

/// The indices of the set bits of a lane mask, lowest first.
#[inline(always)]
pub fn set_bits(mut mask: u32) -> impl Iterator<Item = usize> {
    std::iter::from_fn(move || {
        (mask != 0).then(|| {
            let j = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            j
        })
    })
}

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
    /// The first `W` values of each of `N` columns.
    #[inline(always)]
    fn load_columns<const N: usize>(cols: &[Col; N]) -> [Self; N] {
        // A loop, no closure: a closure would not inherit the caller's target features.
        let mut out = [Self::splat(0.0); N];
        for (o, c) in out.iter_mut().zip(cols) {
            *o = Self::load(c);
        }
        out
    }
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

/// One lane: the scalar plant runs the lane code (its trig above all) on plain `f64`, so a
/// pendulum alone and a pendulum in any batch take the same bits.
impl Lane for f64 {
    const W: usize = 1;
    #[inline(always)]
    fn load(s: &[f64]) -> Self {
        s[0]
    }
    #[inline(always)]
    fn store(self, s: &mut [f64]) {
        s[0] = self;
    }
    #[inline(always)]
    fn quadrant(t: Self, s: Self, c: Self) -> (Self, Self) {
        let q = t.to_bits();
        let (sin, cos) = if q & 1 == 1 { (c, s) } else { (s, c) };
        let sin_sign = (q & 2) << 62;
        let cos_sign = (q.wrapping_add(1) & 2) << 62;
        (
            f64::from_bits(sin.to_bits() ^ sin_sign),
            f64::from_bits(cos.to_bits() ^ cos_sign),
        )
    }
    #[inline(always)]
    fn out_of_range(self, bound: f64) -> u32 {
        u32::from(!(self.abs() <= bound))
    }
    #[inline(always)]
    fn blend(self, other: Self, mask: u32) -> Self {
        if mask & 1 != 0 {
            other
        } else {
            self
        }
    }
}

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
