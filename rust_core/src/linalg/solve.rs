//! Linear systems by Gaussian elimination with partial pivoting on stack arrays ([`solve_rows`]),
//! the inverse by the same elimination ([`invert`]) and the 1-norm condition number
//! ([`cond1`]).

// Numerical kernels read clearest with explicit indices over several arrays.
#![allow(clippy::needless_range_loop)]

/// Solves `m z = rhs` (both row-major) by Gaussian elimination with partial
/// pivoting, which is backward stable, unlike multiplying by an inverse.
pub(crate) fn solve_rows<const N: usize, const K: usize>(
    mut m: [[f64; N]; N],
    mut rhs: [[f64; K]; N],
) -> Option<[[f64; K]; N]> {
    for k in 0..N {
        let mut p = k;
        for r in k + 1..N {
            if m[r][k].abs() > m[p][k].abs() {
                p = r;
            }
        }
        let piv = m[p][k];
        if !(piv != 0.0 && piv.is_finite()) {
            return None;
        }
        m.swap(k, p);
        rhs.swap(k, p);
        let (mk, rk) = (m[k], rhs[k]);
        for r in k + 1..N {
            let f = m[r][k] / piv;
            if f == 0.0 {
                continue;
            }
            for c in k..N {
                m[r][c] -= f * mk[c];
            }
            for c in 0..K {
                rhs[r][c] -= f * rk[c];
            }
        }
    }
    for k in (0..N).rev() {
        let mut row = rhs[k];
        for t in k + 1..N {
            let f = m[k][t];
            for c in 0..K {
                row[c] -= f * rhs[t][c];
            }
        }
        let d = m[k][k];
        rhs[k] = row.map(|z| z / d);
    }
    Some(rhs)
}

/// X^{-1} by the same elimination ([`solve_rows`] on the identity). Input column-major,
/// output row-major (rows of X^{-1} are what the KNV update reads).
pub(crate) fn invert<const N: usize>(x: &[[f64; N]; N]) -> Option<[[f64; N]; N]> {
    let rows: [[f64; N]; N] = std::array::from_fn(|r| std::array::from_fn(|c| x[c][r]));
    let identity: [[f64; N]; N] =
        std::array::from_fn(|r| std::array::from_fn(|c| f64::from(u8::from(r == c))));
    solve_rows(rows, identity)
}

/// 1-norm condition number from X (column-major) and X^{-1} (row-major).
pub(crate) fn cond1<const N: usize>(x: &[[f64; N]; N], xinv_rows: &[[f64; N]; N]) -> f64 {
    let nx = x
        .iter()
        .map(|col| col.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max);
    let mut ni = 0.0f64;
    for c in 0..N {
        ni = ni.max(xinv_rows.iter().map(|row| row[c].abs()).sum::<f64>());
    }
    nx * ni
}
