//! Householder QR with column pivoting, real or complex ([`Scalar`]): of a tall matrix
//! ([`pivoted_qr`]) and of the span of some columns, for its orthogonal complement
//! ([`complement`]).

// Numerical kernels read clearest with explicit indices over several arrays.
#![allow(clippy::needless_range_loop)]

use super::columns::dot;
use nalgebra::Complex;
use std::ops::{Add, AddAssign, Mul, Sub, SubAssign};

type C64 = Complex<f64>;

/// The arithmetic shared by the real and the complex Householder QR.
pub(crate) trait Scalar:
    Copy
    + PartialEq
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + AddAssign
    + SubAssign
{
    const ZERO: Self;
    const ONE: Self;
    fn conj(self) -> Self;
    fn abs2(self) -> f64;
    fn scale(self, s: f64) -> Self;
}

impl Scalar for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline]
    fn conj(self) -> Self {
        self
    }
    #[inline]
    fn abs2(self) -> f64 {
        self * self
    }
    #[inline]
    fn scale(self, s: f64) -> Self {
        self * s
    }
}

impl Scalar for C64 {
    const ZERO: Self = C64::new(0.0, 0.0);
    const ONE: Self = C64::new(1.0, 0.0);
    #[inline]
    fn conj(self) -> Self {
        Complex::conj(&self)
    }
    #[inline]
    fn abs2(self) -> f64 {
        self.norm_sqr()
    }
    #[inline]
    fn scale(self, s: f64) -> Self {
        self * s
    }
}

/// `B P = Q [R; 0]` (B: N x M, column-major) with column pivoting, so that rank is detected
/// reliably.
pub(crate) struct PivotedQr<const N: usize, const M: usize> {
    /// Full orthogonal Q, column-major: `q[..M]` = U0, `q[M..]` = U1.
    pub q: [[f64; N]; N],
    /// Upper-triangular R, column-major (`r[col][row]`).
    pub r: [[f64; M]; M],
    /// Column k of B P is column `perm[k]` of B.
    pub perm: [usize; M],
}

/// The pivoted Householder QR of B; None if B lacks full column rank: a pivot `|R_kk|` at or
/// below `rank_tol * |R_00|` (or zero).
pub(crate) fn pivoted_qr<const N: usize, const M: usize>(
    b: &[[f64; N]; M],
    rank_tol: f64,
) -> Option<PivotedQr<N, M>> {
    let mut w = *b;
    let mut perm: [usize; M] = std::array::from_fn(|i| i);
    let mut vs = [[0.0; N]; M];
    let mut taus = [0.0; M];
    let mut r00 = 0.0;
    for k in 0..M.min(N) {
        let mut best = k;
        let mut best_n = -1.0;
        for c in k..M {
            let n: f64 = w[c][k..].iter().map(|v| v * v).sum();
            if n > best_n {
                best_n = n;
                best = c;
            }
        }
        w.swap(k, best);
        perm.swap(k, best);
        let nrm = best_n.max(0.0).sqrt();
        if k == 0 {
            r00 = nrm;
        }
        if !(nrm > rank_tol * r00 && nrm > 0.0) {
            return None;
        }
        let x0 = w[k][k];
        let alpha = if x0 >= 0.0 { -nrm } else { nrm };
        let mut v = [0.0; N];
        v[k..].copy_from_slice(&w[k][k..]);
        v[k] -= alpha;
        let tau = 1.0 / (nrm * (nrm + x0.abs()));
        for c in k + 1..M {
            let g = tau * dot(&v, &w[c]);
            for i in k..N {
                w[c][i] -= g * v[i];
            }
        }
        w[k][k] = alpha;
        for e in w[k][k + 1..].iter_mut() {
            *e = 0.0;
        }
        vs[k] = v;
        taus[k] = tau;
    }
    let mut r = [[0.0; M]; M];
    for c in 0..M {
        for i in 0..=c {
            r[c][i] = w[c][i];
        }
    }
    let mut q = [[0.0; N]; N];
    for (c, col) in q.iter_mut().enumerate() {
        col[c] = 1.0;
        for h in (0..M).rev() {
            let g = taus[h] * dot(&vs[h], col);
            for i in 0..N {
                col[i] -= g * vs[h][i];
            }
        }
    }
    Some(PivotedQr { q, r, perm })
}

/// Orthonormal basis of the orthogonal complement of the span of the first
/// `N - K` columns of `w` (destroyed): the trailing K columns of Q from a
/// Householder QR. This needs only N x N buffers, whereas a null-space
/// routine would need width N - K, which is not a stable const expression.
/// Column pivoting makes the pivots reveal rank; a pivot `<= tol` (the span
/// is smaller than `N - K`, i.e. the PBH test fails) gives `None`.
pub(crate) fn complement<T: Scalar, const N: usize, const K: usize>(
    w: &mut [[T; N]; N],
    tol: f64,
) -> Option<[[T; N]; K]> {
    let k = N.checked_sub(K)?;
    let mut vs = [[T::ZERO; N]; N];
    let mut taus = [0.0; N];
    for s in 0..k {
        let mut best = s;
        let mut best_n = -1.0;
        for c in s..k {
            let n: f64 = w[c][s..].iter().map(|z| z.abs2()).sum();
            if n > best_n {
                best_n = n;
                best = c;
            }
        }
        w.swap(s, best);
        let nrm = best_n.max(0.0).sqrt();
        if !(nrm > tol && nrm > 0.0) {
            return None;
        }
        let x0 = w[s][s];
        let a0 = x0.abs2().sqrt();
        let phase = if a0 > 0.0 { x0.scale(1.0 / a0) } else { T::ONE };
        let mut v = [T::ZERO; N];
        v[s..].copy_from_slice(&w[s][s..]);
        v[s] += phase.scale(nrm);
        let tau = 1.0 / (nrm * (nrm + a0));
        for c in s + 1..k {
            let mut g = T::ZERO;
            for i in s..N {
                g += v[i].conj() * w[c][i];
            }
            let g = g.scale(tau);
            for i in s..N {
                w[c][i] -= v[i] * g;
            }
        }
        vs[s] = v;
        taus[s] = tau;
    }
    let mut out = [[T::ZERO; N]; K];
    for (t, col) in out.iter_mut().enumerate() {
        col[k + t] = T::ONE;
        for h in (0..k).rev() {
            let mut g = T::ZERO;
            for i in h..N {
                g += vs[h][i].conj() * col[i];
            }
            let g = g.scale(taus[h]);
            for i in h..N {
                col[i] -= vs[h][i] * g;
            }
        }
    }
    Some(out)
}
