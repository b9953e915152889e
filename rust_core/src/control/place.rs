//! Robust pole placement: Kautsky–Nichols–Van Dooren (KNV) "method 0".
//!
//! KNV is used rather than Ackermann's formula because with several inputs
//! the gain is not unique, and KNV picks the closed-loop eigenvector matrix
//! `X` to be well conditioned, which keeps the placed poles insensitive to
//! model error (the Bauer–Fike bound is proportional to `cond(X)`).
//!
//! Everything runs on stack arrays of const-generic size: this is called at
//! every step of a nonlinear observer, so it must not allocate. nalgebra's
//! decompositions cannot be used because their bounds (`DimMin`, `DimSub`,
//! ...) cannot be stated for arbitrary const generics on stable Rust, so the
//! few kernels needed (Householder QR, Gaussian elimination) are written out
//! on column arrays in [`crate::linalg`].
//!
//! Complex eigenvectors are stored as two real columns `[Re x, Im x]`: this
//! is the complex algorithm with each conjugate pair `(x, x̄)` kept exactly
//! conjugate by construction, at a quarter of the flops of complex storage.
// Numerical kernels read clearest with explicit indices over several arrays.
#![allow(clippy::needless_range_loop)]

use crate::linalg::{
    complement, cond1, dot, frob, invert, nrm2, pivoted_qr, solve_rows, PivotedQr,
};
use nalgebra::{Complex, SMatrix};

type C64 = Complex<f64>;
const ZERO: C64 = C64::new(0.0, 0.0);

/// Relative tolerance for pairing a pole with its conjugate and for treating
/// a tiny imaginary part as zero (poles are usually computed, not typed).
const CONJ_TOL: f64 = 1e-12;
/// Relative distance under which two poles count as the same (repeated) pole.
const REPEAT_TOL: f64 = 1e-12;
/// `|R_kk| / |R_00|` of B's pivoted QR below which B is rank deficient.
const B_RANK_TOL: f64 = 1e-13;
/// PBH test: smallest pivot of `(A - λI)^H U1` relative to `‖A‖_F + |λ|`.
const PBH_TOL: f64 = 1e-12;
/// Krylov controllability test: residual of `A q` relative to `‖A‖_F`.
const CTRB_TOL: f64 = 1e-10;
/// Sweep limit. KNV converges only linearly; on random N=4, M=2 problems six
/// sweeps bring cond(X) to within 0.1% (median) / 10% (90th percentile) of
/// scipy's YT run for 100 iterations, while each further sweep costs
/// 0.1-0.17 µs, as much as a quarter of a whole call. A fixed bound also
/// keeps the cost deterministic for real-time use.
const MAX_SWEEPS: usize = 6;
/// Stop sweeping when no unit eigenvector moves more than this in a sweep.
/// Kept tight on purpose: the sweep count is then effectively fixed, so K
/// varies continuously with A when it is recomputed at every observer step.
const CONV_TOL: f64 = 1e-12;
/// Skip an update whose target direction is (nearly) orthogonal to `S_j`.
const PROJ_TOL: f64 = 1e-8;
/// Largest accepted 1-norm condition number of the final eigenvector matrix.
const MAX_COND: f64 = 1e10;
/// Largest accepted condition number of the column-scaled controllability
/// matrix in the single-input Ackermann fallback.
const ACK_COND: f64 = 1e12;
/// Largest accepted backward error `‖(A-BK)X - XΛ‖ / ((‖A‖+‖B‖‖K‖+max|λ|)‖X‖)`:
/// a last guard so that a wrong gain is never returned silently.
const RES_TOL: f64 = 1e-10;

/// Why a pole placement was refused.
#[derive(Debug, Clone, PartialEq)]
pub enum PlaceError {
    /// Complex poles must come in conjugate pairs, or no real gain exists.
    NotConjugateClosed,
    /// A, B (or C) or a pole contains NaN or an infinity.
    NonFinite,
    /// B does not have full column rank (observer: C not full row rank).
    RankDeficientInput,
    /// The pair is not controllable (observer: not observable).
    Uncontrollable,
    /// With several inputs, a pole is requested more often than rank(B): the
    /// closed loop would need a Jordan block, which KNV cannot build.
    RepeatedPoleTooMany,
    /// A gain exists in principle, but the eigenvector matrix is too close
    /// to singular for the result to be trustworthy.
    IllConditioned,
    /// A closed form for second-order structure was asked for, but the pair lacks it:
    /// A = [[0, I], [A21, A22]] and C = [I 0] exactly.
    NotStructured,
}

impl std::fmt::Display for PlaceError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let msg = match self {
            PlaceError::NotConjugateClosed => {
                "requested poles are not closed under complex conjugation"
            }
            PlaceError::NonFinite => "input contains NaN or infinite values",
            PlaceError::RankDeficientInput => "input matrix does not have full rank",
            PlaceError::Uncontrollable => "system is not controllable at the requested poles",
            PlaceError::RepeatedPoleTooMany => "a pole is repeated more than rank(B) times",
            PlaceError::IllConditioned => "pole placement is too ill-conditioned to be reliable",
            PlaceError::NotStructured => {
                "structural placement needs A = [[0, I], [A21, A22]] and C = [I 0] (2 x 2 blocks)"
            }
        };
        f.write_str(msg)
    }
}

impl std::error::Error for PlaceError {}

/// Role of a pole (and of the matching column of the real eigenvector
/// matrix) in the internal ordering.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Kind {
    Real,
    /// Complex pole with positive imaginary part; its column holds `Re x`.
    Head,
    /// Conjugate of the preceding `Head`; its column holds `Im x`.
    Tail,
}

/// K (M x N) such that eig(A - B K) = poles.
///
/// Multi-input: KNV method 0, conjugate eigenvectors kept exactly conjugate
/// so that K is real. Single input: K is unique; distinct poles use the
/// eigenvector formula directly, repeated or clustered ones Ackermann's
/// formula. Never panics and never allocates.
pub fn place<const N: usize, const M: usize>(
    a: &SMatrix<f64, N, N>,
    b: &SMatrix<f64, N, M>,
    poles: &[Complex<f64>; N],
) -> Result<SMatrix<f64, M, N>, PlaceError> {
    if a.iter().chain(b.iter()).any(|v| !v.is_finite())
        || poles
            .iter()
            .any(|p| !(p.re.is_finite() && p.im.is_finite()))
    {
        return Err(PlaceError::NonFinite);
    }
    let (lam, kind) = normalize_poles(poles)?;
    if N == 0 {
        return Ok(SMatrix::zeros());
    }
    if M == 0 {
        return Err(PlaceError::Uncontrollable);
    }
    if M > N {
        return Err(PlaceError::RankDeficientInput);
    }

    let a_cols: [[f64; N]; N] = std::array::from_fn(|c| std::array::from_fn(|r| a[(r, c)]));
    let b_cols: [[f64; N]; M] = std::array::from_fn(|c| std::array::from_fn(|r| b[(r, c)]));
    let bqr = pivoted_qr(&b_cols, B_RANK_TOL).ok_or(PlaceError::RankDeficientInput)?;

    let mut mult = [1usize; N];
    for j in 0..N {
        for k in j + 1..N {
            if same_pole(lam[j], lam[k]) {
                mult[j] += 1;
                mult[k] += 1;
            }
        }
    }
    let max_mult = mult.iter().copied().max().unwrap_or(1);
    if M >= 2 && max_mult > M {
        return Err(PlaceError::RepeatedPoleTooMany);
    }

    // atq[c] = A^T q_c for every column of B's Q: the U1 part builds the
    // pole spaces, the U0 part the gain.
    let mut atq = [[0.0; N]; N];
    for c in 0..N {
        for i in 0..N {
            atq[c][i] = dot(&a_cols[i], &bqr.q[c]);
        }
    }
    // S_j = null(U1^T (A - λ_j I)) = range((A - λ_j I)^H U1)^⊥, the space of
    // achievable eigenvectors for λ_j: the trailing M columns of the Q of a
    // QR of (A - λ_j I)^H U1. Real poles need only real arithmetic; a
    // conjugate's space is the conjugate one, so tails are skipped.
    let anorm = frob(&a_cols);
    let mut s_re = [[[0.0; N]; M]; N];
    let mut s_im = [[[0.0; N]; M]; N];
    for j in 0..N {
        let tol = PBH_TOL * (anorm + cabs(lam[j]));
        match kind[j] {
            Kind::Tail => {}
            Kind::Real => {
                let mut w = [[0.0; N]; N];
                for c in 0..N - M {
                    for i in 0..N {
                        w[c][i] = atq[M + c][i] - lam[j].re * bqr.q[M + c][i];
                    }
                }
                s_re[j] = complement::<f64, N, M>(&mut w, tol).ok_or(PlaceError::Uncontrollable)?;
            }
            Kind::Head => {
                let lc = lam[j].conj();
                let mut w = [[ZERO; N]; N];
                for c in 0..N - M {
                    for i in 0..N {
                        let qv = bqr.q[M + c][i];
                        w[c][i] = C64::new(atq[M + c][i] - lc.re * qv, -lc.im * qv);
                    }
                }
                let sc = complement::<C64, N, M>(&mut w, tol).ok_or(PlaceError::Uncontrollable)?;
                for t in 0..M {
                    for i in 0..N {
                        s_re[j][t][i] = sc[t][i].re;
                        s_im[j][t][i] = sc[t][i].im;
                    }
                }
            }
        }
    }

    if M == 1 {
        if max_mult > 1 {
            return ackermann(&a_cols, &b_cols, &bqr, &lam, &kind);
        }
        // Single input: each S_j is a line, so X is fixed up to scaling and
        // there is nothing to iterate on.
        let mut x = [[0.0; N]; N];
        for j in 0..N {
            if let (Some(re), Some(im)) = (s_re[j].first(), s_im[j].first()) {
                match kind[j] {
                    Kind::Real => x[j] = *re,
                    Kind::Head if j + 1 < N => {
                        x[j] = *re;
                        x[j + 1] = *im;
                    }
                    _ => {}
                }
            }
        }
        return match finish(&a_cols, &b_cols, &bqr, &atq, &x, &lam, &kind) {
            Some(k) => Ok(k),
            // Clustered poles: X is (nearly) singular, but K is still unique.
            None => ackermann(&a_cols, &b_cols, &bqr, &lam, &kind),
        };
    }

    // Multi-input: start from an orthogonal X (not yet in the S_j) so that
    // X^{-1} is known without factorizing, and every sweep, including the
    // first one that moves the columns into the S_j, is a cheap low-rank
    // update of X^{-1}. This also gives repeated poles independent vectors.
    let (mut x, mut xinv) = generic_start(&kind);
    let mut placed = [false; N];
    for _ in 0..MAX_SWEEPS {
        let change = knv_sweep(&mut x, &mut xinv, &mut placed, &s_re, &s_im, &kind);
        // Written so that a NaN change also stops.
        let moving = change >= CONV_TOL;
        if !moving {
            break;
        }
    }
    if placed.iter().any(|p| !p) {
        return Err(diagnose(&a_cols, &bqr.q, M));
    }
    finish(&a_cols, &b_cols, &bqr, &atq, &x, &lam, &kind)
        .ok_or_else(|| diagnose(&a_cols, &bqr.q, M))
}

/// Observer gain L (N x P) such that eig(A - L C) = poles (duality: place(A^T, C^T)^T).
///
/// Error meanings transpose too: `RankDeficientInput` means C lacks full row
/// rank and `Uncontrollable` means (A, C) is not observable.
pub fn place_observer<const N: usize, const P: usize>(
    a: &SMatrix<f64, N, N>,
    c: &SMatrix<f64, P, N>,
    poles: &[Complex<f64>; N],
) -> Result<SMatrix<f64, N, P>, PlaceError> {
    place::<N, P>(&a.transpose(), &c.transpose(), poles).map(|k| k.transpose())
}

// ---------------------------------------------------------------------------
// Pole bookkeeping

/// Reorders the poles so that each complex pair is adjacent (positive
/// imaginary part first) and exactly conjugate; the real eigenvector matrix
/// then has the pair's `Re x`, `Im x` in adjacent columns.
fn normalize_poles<const N: usize>(poles: &[C64; N]) -> Result<([C64; N], [Kind; N]), PlaceError> {
    // Max-norm comparisons: overflow-free and cheap; "relative" is the same
    // to within a factor √2.
    let is_real = is_real_pole;
    let mut used = [false; N];
    let mut lam = [ZERO; N];
    let mut kind = [Kind::Real; N];
    let mut n = 0usize;
    for i in 0..N {
        if used[i] {
            continue;
        }
        used[i] = true;
        let p = poles[i];
        if is_real(p) {
            lam[n] = C64::new(p.re, 0.0);
            kind[n] = Kind::Real;
            n += 1;
            continue;
        }
        let target = p.conj();
        let mut best: Option<(usize, f64)> = None;
        for k in i + 1..N {
            let q = poles[k];
            if used[k] || is_real(q) {
                continue;
            }
            let d = maxabs(q - target);
            if is_conjugate(p, q) && best.is_none_or(|(_, bd)| d < bd) {
                best = Some((k, d));
            }
        }
        let Some((k, _)) = best else {
            return Err(PlaceError::NotConjugateClosed);
        };
        used[k] = true;
        let avg = (p + poles[k].conj()) * 0.5;
        let head = if avg.im > 0.0 { avg } else { avg.conj() };
        // Poles i and k were both unused, so n + 1 < N.
        if n + 1 < N {
            lam[n] = head;
            kind[n] = Kind::Head;
            lam[n + 1] = head.conj();
            kind[n + 1] = Kind::Tail;
        }
        n += 2;
    }
    Ok((lam, kind))
}

/// Whether a pole counts as real: its imaginary part negligible next to its real part.
pub(crate) fn is_real_pole(p: C64) -> bool {
    p.im.abs() <= CONJ_TOL * p.re.abs()
}

/// Whether q is p's conjugate, to within [`CONJ_TOL`] (max-norm, relative).
pub(crate) fn is_conjugate(p: C64, q: C64) -> bool {
    maxabs(q - p.conj()) <= CONJ_TOL * maxabs(p).max(maxabs(q))
}

fn same_pole(p: C64, q: C64) -> bool {
    maxabs(p - q) <= REPEAT_TOL * maxabs(p).max(maxabs(q))
}

fn maxabs(z: C64) -> f64 {
    z.re.abs().max(z.im.abs())
}

/// |z| without the cost of libm's `hypot` and without overflow.
fn cabs(z: C64) -> f64 {
    let (a, b) = (z.re.abs(), z.im.abs());
    let (hi, lo) = if a >= b { (a, b) } else { (b, a) };
    if hi > 0.0 {
        let r = lo / hi;
        hi * (1.0 + r * r).sqrt()
    } else {
        hi
    }
}

// ---------------------------------------------------------------------------
// KNV sweeps

/// Orthogonal starting point: a Householder reflector of an unstructured
/// vector, so that no column is orthogonal to some S_j except by accident.
/// Pair columns are scaled by 1/√2 so each complex column has unit norm.
/// Its inverse is known in closed form, so no factorization is needed.
fn generic_start<const N: usize>(kind: &[Kind; N]) -> ([[f64; N]; N], [[f64; N]; N]) {
    let v: [f64; N] = std::array::from_fn(|i| 1.0 + 0.618 * (i as f64 + 1.0).sqrt());
    let vv = dot(&v, &v);
    let mut x = [[0.0; N]; N];
    let mut xinv = [[0.0; N]; N];
    for j in 0..N {
        let d = if kind[j] == Kind::Real {
            1.0
        } else {
            std::f64::consts::FRAC_1_SQRT_2
        };
        for i in 0..N {
            // H is symmetric, so X^{-1} = D^{-1} H for X = H D.
            let h = f64::from(u8::from(i == j)) - 2.0 * v[i] * v[j] / vv;
            x[j][i] = h * d;
            xinv[j][i] = h / d;
        }
    }
    (x, xinv)
}

/// `X^{-1} v` for row-major X^{-1}.
fn apply_inv<const N: usize>(xinv: &[[f64; N]; N], v: &[f64; N]) -> [f64; N] {
    let mut z = [0.0; N];
    for r in 0..N {
        z[r] = dot(&xinv[r], v);
    }
    z
}

/// Replaces columns j, j+1 of X (a conjugate pair's `Re x`, `Im x`) by
/// `new_a`, `new_b` and updates X^{-1} by the rank-2 Woodbury formula, given
/// `za = X^{-1} new_a`, `zb = X^{-1} new_b`. Refused, changing nothing, if
/// `|det X_new / det X| < need`.
fn update_pair<const N: usize>(
    x: &mut [[f64; N]; N],
    xinv: &mut [[f64; N]; N],
    j: usize,
    new: (&[f64; N], &[f64; N]),
    z: (&[f64; N], &[f64; N]),
    need: f64,
) -> bool {
    let (za, zb) = z;
    if j + 1 >= N {
        return false;
    }
    // With W = X^{-1} (X_new - X) = [za - e_j, zb - e_{j+1}], the capacitance
    // matrix I + W[j..j+2] is just rows j, j+1 of [za, zb].
    let (c00, c01, c10, c11) = (za[j], zb[j], za[j + 1], zb[j + 1]);
    let det = c00 * c11 - c01 * c10;
    if !(det.abs() >= need && det.abs() > 1e-150 && det.is_finite()) {
        return false;
    }
    let (ra, rb) = (xinv[j], xinv[j + 1]);
    let dinv = 1.0 / det;
    let (c00, c01, c10, c11) = (c00 * dinv, c01 * dinv, c10 * dinv, c11 * dinv);
    let mut t1 = [0.0; N];
    let mut t2 = [0.0; N];
    for c in 0..N {
        t1[c] = c11 * ra[c] - c01 * rb[c];
        t2[c] = c00 * rb[c] - c10 * ra[c];
    }
    for r in 0..N {
        let w1 = za[r] - f64::from(u8::from(r == j));
        let w2 = zb[r] - f64::from(u8::from(r == j + 1));
        for c in 0..N {
            xinv[r][c] -= w1 * t1[c] + w2 * t2[c];
        }
    }
    x[j] = *new.0;
    x[j + 1] = *new.1;
    true
}

/// One KNV0 sweep: each real eigenvector, and each conjugate pair, in turn
/// is replaced by the vector of its S_j that maximizes |det X| with the
/// other columns fixed. Columns have unit norm, so |det X| is a volume and
/// maximizing it makes X well conditioned; every accepted update of a placed
/// column increases it, so the sweep is monotone. X^{-1} is kept up to date
/// by low-rank (Sherman–Morrison / Woodbury) updates, O(N^2) each, instead
/// of a QR of the other columns per update. Returns the largest column
/// change (infinite while some column is not yet in its S_j).
fn knv_sweep<const N: usize, const M: usize>(
    x: &mut [[f64; N]; N],
    xinv: &mut [[f64; N]; N],
    placed: &mut [bool; N],
    s_re: &[[[f64; N]; M]; N],
    s_im: &[[[f64; N]; M]; N],
    kind: &[Kind; N],
) -> f64 {
    let mut change2 = 0.0f64;
    for j in 0..N {
        match kind[j] {
            Kind::Tail => {}
            Kind::Real => {
                // The det ratio is (X^{-1} x)_j = y·x with y = row j of X^{-1}
                // (orthogonal to every other column); over unit x in S_j it is
                // maximal at x = p/‖p‖, p = S S^T y, where it equals ‖p‖.
                let y = xinv[j];
                let mut p = [0.0; N];
                for col in s_re[j].iter() {
                    let c = dot(col, &y);
                    for i in 0..N {
                        p[i] += c * col[i];
                    }
                }
                let pn2 = dot(&p, &p);
                let usable = pn2 > PROJ_TOL * PROJ_TOL * dot(&y, &y);
                if !usable {
                    continue;
                }
                // Computed before normalizing, to shorten the dependency chain.
                let zp = apply_inv(xinv, &p);
                let inv = 1.0 / pn2.sqrt();
                if !(inv.is_finite() && inv > 0.0) {
                    continue;
                }
                let xnew = p.map(|v| v * inv);
                // Sherman–Morrison with w = X^{-1} xnew - e_j and 1 + w_j = ‖p‖.
                let rj = y.map(|v| v * inv);
                for r in 0..N {
                    let wr = zp[r] * inv - f64::from(u8::from(r == j));
                    for c in 0..N {
                        xinv[r][c] -= wr * rj[c];
                    }
                }
                let mut delta2 = 0.0;
                for i in 0..N {
                    delta2 += (xnew[i] - x[j][i]) * (xnew[i] - x[j][i]);
                }
                x[j] = xnew;
                placed[j] = true;
                change2 = change2.max(delta2);
            }
            Kind::Head => {
                if j + 1 >= N {
                    continue;
                }
                // The partner is forced to x̄, so projecting the single-column
                // direction can collapse the pair (x ≈ x̄ when S_j contains
                // real vectors, e.g. M > N/2). Instead maximize the pair's
                // det ratio |r x|² - |r x̄|², r = (row_j - i row_{j+1})/2 the
                // complex row of X^{-1}: for x = S g it is g^H (u^H u - w^H w) g
                // with u = r S, w = r̄ S, a rank-2 Hermitian form whose extreme
                // eigenvector lies in span{u^H, w^H}: a closed-form 2x2 problem.
                let (ra, rb) = (&xinv[j], &xinv[j + 1]);
                let mut u = [ZERO; M];
                let mut w = [ZERO; M];
                for t in 0..M {
                    let (sr, si) = (&s_re[j][t], &s_im[j][t]);
                    let (ar, ai, br, bi) = (dot(ra, sr), dot(ra, si), dot(rb, sr), dot(rb, si));
                    u[t] = C64::new(0.5 * (ar + bi), 0.5 * (ai - br));
                    w[t] = C64::new(0.5 * (ar - bi), 0.5 * (ai + br));
                }
                let p: f64 = u.iter().map(|z| z.norm_sqr()).sum();
                let q: f64 = w.iter().map(|z| z.norm_sqr()).sum();
                let mut sc = ZERO;
                for t in 0..M {
                    sc += u[t] * w[t].conj();
                }
                let disc = ((p + q) * (p + q) - 4.0 * sc.norm_sqr()).max(0.0).sqrt();
                let mu = if p >= q {
                    0.5 * (p - q + disc)
                } else {
                    0.5 * (p - q - disc)
                };
                let usable = mu.abs() > PROJ_TOL * (p + q);
                if !usable {
                    continue;
                }
                // Eigenvector of [[p, sc], [-conj(sc), -q]] for mu, from
                // whichever row gives the larger (better conditioned) vector.
                let ca = (sc, C64::new(mu - p, 0.0));
                let cb = (C64::new(q + mu, 0.0), -sc.conj());
                let (c1, c2) =
                    if ca.0.norm_sqr() + ca.1.norm_sqr() >= cb.0.norm_sqr() + cb.1.norm_sqr() {
                        ca
                    } else {
                        cb
                    };
                let mut nr = [0.0; N];
                let mut ni = [0.0; N];
                for t in 0..M {
                    let g = c1 * u[t].conj() + c2 * w[t].conj();
                    let (sr, si) = (&s_re[j][t], &s_im[j][t]);
                    for i in 0..N {
                        nr[i] += sr[i] * g.re - si[i] * g.im;
                        ni[i] += sr[i] * g.im + si[i] * g.re;
                    }
                }
                let (zr, zi) = (apply_inv(xinv, &nr), apply_inv(xinv, &ni));
                // x is free up to a phase (the pair's real span does not
                // change); align it with the old x so "change" is meaningful,
                // and normalize it.
                let (or, oi) = (&x[j], &x[j + 1]);
                let ph = C64::new(dot(or, &nr) + dot(oi, &ni), dot(or, &ni) - dot(oi, &nr));
                let nx2 = dot(&nr, &nr) + dot(&ni, &ni);
                let ph2 = ph.norm_sqr();
                let rot = if ph2 > 1e-200 * nx2 {
                    ph.conj() * (1.0 / (ph2 * nx2).sqrt())
                } else {
                    C64::new(1.0 / nx2.sqrt(), 0.0)
                };
                if !(rot.re.is_finite() && rot.im.is_finite()) {
                    continue;
                }
                let mut xa = [0.0; N];
                let mut xb = [0.0; N];
                let mut za = [0.0; N];
                let mut zb = [0.0; N];
                let mut delta2 = 0.0;
                for i in 0..N {
                    xa[i] = nr[i] * rot.re - ni[i] * rot.im;
                    xb[i] = nr[i] * rot.im + ni[i] * rot.re;
                    za[i] = zr[i] * rot.re - zi[i] * rot.im;
                    zb[i] = zr[i] * rot.im + zi[i] * rot.re;
                    delta2 += (xa[i] - or[i]) * (xa[i] - or[i]) + (xb[i] - oi[i]) * (xb[i] - oi[i]);
                }
                // Once placed, the current pair has ratio 1: never accept a loss.
                let need = if placed[j] { 1.0 } else { 0.0 };
                if update_pair(x, xinv, j, (&xa, &xb), (&za, &zb), need) {
                    placed[j] = true;
                    placed[j + 1] = true;
                    change2 = change2.max(delta2);
                }
            }
        }
    }
    if placed.iter().any(|p| !p) {
        f64::INFINITY
    } else {
        change2.sqrt()
    }
}

// ---------------------------------------------------------------------------
// Gain

/// K = Z^{-1} U0^T (A - X Λ X^{-1}) in the real basis (Λ block diagonal with
/// `[[σ, ω], [-ω, σ]]` per pair), with checks on cond(X) and on the backward
/// error; `None` means "not trustworthy".
fn finish<const N: usize, const M: usize>(
    a: &[[f64; N]; N],
    b: &[[f64; N]; M],
    bqr: &PivotedQr<N, M>,
    atq: &[[f64; N]; N],
    x: &[[f64; N]; N],
    lam: &[C64; N],
    kind: &[Kind; N],
) -> Option<SMatrix<f64, M, N>> {
    let xinv = invert(x)?;
    // Comparisons are phrased so that NaN counts as failure.
    let well_conditioned = cond1(x, &xinv) <= MAX_COND;
    if !well_conditioned {
        return None;
    }
    let mut xl = [[0.0; N]; N]; // X Λ
    for j in 0..N {
        let (sg, om) = (lam[j].re, lam[j].im);
        match kind[j] {
            Kind::Real => xl[j] = x[j].map(|v| v * sg),
            Kind::Head if j + 1 < N => {
                for i in 0..N {
                    let (re, im) = (x[j][i], x[j + 1][i]);
                    xl[j][i] = sg * re - om * im;
                    xl[j + 1][i] = om * re + sg * im;
                }
            }
            _ => {}
        }
    }
    // Solve Y X = G with G = U0^T (A X - X Λ) (i.e. X^T Y^T = G^T) instead of
    // forming X Λ X^{-1}: the same matrix mathematically, but the explicit
    // product costs a factor cond(X) in backward error, which shows for
    // clustered single-input poles.
    let mut gt = [[0.0; M]; N];
    for c in 0..N {
        for r in 0..M {
            gt[c][r] = dot(&atq[r], &x[c]) - dot(&bqr.q[r], &xl[c]);
        }
    }
    // Column-major X is row-major X^T.
    let yt = solve_rows(*x, gt)?;
    let mut y = [[0.0; N]; M]; // row-major
    for r in 0..M {
        for c in 0..N {
            y[r][c] = yt[c][r];
        }
    }
    // Z K = Y with Z = R P^T: back-substitute R, then undo B's pivoting.
    for r in (0..M).rev() {
        for t in r + 1..M {
            let rt = bqr.r[t][r];
            let yt = y[t];
            for c in 0..N {
                y[r][c] -= rt * yt[c];
            }
        }
        let d = bqr.r[r][r];
        for v in y[r].iter_mut() {
            *v /= d;
        }
    }
    let mut k = [[0.0; N]; M];
    for r in 0..M {
        if let Some(row) = k.get_mut(bqr.perm[r]) {
            *row = y[r];
        }
    }
    if !k.iter().flatten().all(|v| v.is_finite()) {
        return None;
    }
    // Backward error of the eigen-decomposition (A - B K) X = X Λ.
    let mut res = 0.0;
    for j in 0..N {
        let mut kx = [0.0; M];
        for r in 0..M {
            kx[r] = dot(&k[r], &x[j]);
        }
        for i in 0..N {
            let mut acc = -xl[j][i];
            for t in 0..N {
                acc += a[t][i] * x[j][t];
            }
            for r in 0..M {
                acc -= b[r][i] * kx[r];
            }
            res += acc * acc;
        }
    }
    let lmax = lam.iter().map(|&l| cabs(l)).fold(0.0, f64::max);
    let scale = (frob(a) + frob(b) * frob(&k) + lmax) * frob(x);
    let consistent = res.sqrt() <= RES_TOL * scale;
    if !consistent {
        return None;
    }
    Some(SMatrix::from_fn(|r, c| k[r][c]))
}

/// Single-input fallback for repeated or clustered poles, where the closed
/// loop must be (nearly) a Jordan block and the eigenvector matrix singular:
/// K = e_N^T C^{-1} φ(A), C the controllability matrix, φ the desired
/// characteristic polynomial.
fn ackermann<const N: usize, const M: usize>(
    a: &[[f64; N]; N],
    b: &[[f64; N]; M],
    bqr: &PivotedQr<N, M>,
    lam: &[C64; N],
    kind: &[Kind; N],
) -> Result<SMatrix<f64, M, N>, PlaceError> {
    let Some(b0) = b.first() else {
        return Err(PlaceError::Uncontrollable);
    };
    // Monic φ(s) = s^N + c[N-1] s^(N-1) + ... + c[0], multiplied out from
    // real linear and quadratic factors so it is exactly real.
    let mut coef = [0.0; N];
    let mut deg = 0usize;
    let old = |c: &[f64; N], k: usize, d: usize| -> f64 {
        if k == d {
            1.0
        } else if k < d {
            c[k]
        } else {
            0.0
        }
    };
    for j in 0..N {
        match kind[j] {
            Kind::Real if deg < N => {
                let r = lam[j].re;
                for k in (0..=deg).rev() {
                    let lower = if k == 0 { 0.0 } else { old(&coef, k - 1, deg) };
                    coef[k] = lower - r * old(&coef, k, deg);
                }
                deg += 1;
            }
            Kind::Head if deg + 1 < N => {
                let p = -2.0 * lam[j].re;
                let q = lam[j].norm_sqr();
                for k in (0..=deg + 1).rev() {
                    let l2 = if k >= 2 { old(&coef, k - 2, deg) } else { 0.0 };
                    let l1 = if k >= 1 { old(&coef, k - 1, deg) } else { 0.0 };
                    coef[k] = l2 + p * l1 + q * old(&coef, k, deg);
                }
                deg += 2;
            }
            _ => {}
        }
    }
    // φ(A) by Horner.
    let mut phi = [[0.0; N]; N];
    for (i, col) in phi.iter_mut().enumerate() {
        col[i] = 1.0;
    }
    for k in (0..N).rev() {
        let mut next = [[0.0; N]; N];
        for c in 0..N {
            for t in 0..N {
                let p = phi[c][t];
                for i in 0..N {
                    next[c][i] += a[t][i] * p;
                }
            }
            next[c][c] += coef[k];
        }
        phi = next;
    }
    // Controllability matrix with unit columns (the scaling only serves to
    // judge its rank fairly; it is undone below).
    let mut cm = [[0.0; N]; N];
    let mut scales = [0.0; N];
    let mut v = *b0;
    for k in 0..N {
        let n = nrm2(&v);
        if !(n > 0.0 && n.is_finite()) {
            return Err(diagnose(a, &bqr.q, M));
        }
        scales[k] = n;
        cm[k] = v.map(|e| e / n);
        let mut nv = [0.0; N];
        for t in 0..N {
            for i in 0..N {
                nv[i] += a[t][i] * v[t];
            }
        }
        v = nv;
    }
    let Some(cinv) = invert(&cm) else {
        return Err(diagnose(a, &bqr.q, M));
    };
    let well_conditioned = cond1(&cm, &cinv) <= ACK_COND;
    if !well_conditioned {
        return Err(diagnose(a, &bqr.q, M));
    }
    // e_N^T C^{-1} = (last row of Ĉ^{-1}) / scale_N.
    let (Some(last), Some(&sn)) = (cinv.last(), scales.last()) else {
        return Err(PlaceError::Uncontrollable);
    };
    let mut k = [[0.0; N]; M];
    if let Some(row) = k.first_mut() {
        for c in 0..N {
            row[c] = dot(last, &phi[c]) / sn;
        }
    }
    if !k.iter().flatten().all(|v| v.is_finite()) {
        return Err(PlaceError::IllConditioned);
    }
    Ok(SMatrix::from_fn(|r, c| k[r][c]))
}

/// Tells "impossible" from "possible but unreliable" once the main path has
/// failed: an orthonormal Krylov basis of (A, range B) spans the
/// controllable subspace.
fn diagnose<const N: usize>(a: &[[f64; N]; N], q: &[[f64; N]; N], m: usize) -> PlaceError {
    let tol = CTRB_TOL * frob(a);
    let mut basis = [[0.0; N]; N];
    let mut r = m.min(N);
    basis[..r].copy_from_slice(&q[..r]);
    let mut i = 0usize;
    while i < r && r < N {
        let mut v = [0.0; N];
        for t in 0..N {
            for e in 0..N {
                v[e] += a[t][e] * basis[i][t];
            }
        }
        // Two Gram–Schmidt passes: one is not enough for orthogonality.
        for _ in 0..2 {
            for col in basis[..r].iter() {
                let g = dot(col, &v);
                for e in 0..N {
                    v[e] -= g * col[e];
                }
            }
        }
        let n = nrm2(&v);
        if n > tol && n > 0.0 {
            basis[r] = v.map(|e| e / n);
            r += 1;
        }
        i += 1;
    }
    if r == N {
        PlaceError::IllConditioned
    } else {
        PlaceError::Uncontrollable
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::DMatrix;

    fn c(re: f64, im: f64) -> C64 {
        C64::new(re, im)
    }

    pub(crate) fn pendulum() -> (SMatrix<f64, 4, 4>, SMatrix<f64, 4, 1>) {
        let a = SMatrix::<f64, 4, 4>::from_row_slice(&[
            0.0, 0.0, 1.0, 0.0, //
            0.0, 0.0, 0.0, 1.0, //
            0.0, 12.2761, -8.6711, -0.0764, //
            0.0, 51.4399, -3.4932, -0.3201,
        ]);
        let b = SMatrix::<f64, 4, 1>::from_column_slice(&[0.0, 0.0, 15.0712, 6.0715]);
        (a, b)
    }

    /// The crate's seeded generator, with a range helper.
    pub(crate) struct TestRng(crate::rng::Rng);
    impl TestRng {
        pub(crate) fn new(seed: u64) -> Self {
            Self(crate::rng::Rng::new(seed))
        }
        fn next(&mut self) -> f64 {
            self.0.uniform()
        }
        pub(crate) fn range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.next()
        }
    }

    fn closed_loop<const N: usize, const M: usize>(
        a: &SMatrix<f64, N, N>,
        b: &SMatrix<f64, N, M>,
        k: &SMatrix<f64, M, N>,
    ) -> DMatrix<f64> {
        let acl = a - b * k;
        DMatrix::from_iterator(N, N, acl.iter().copied())
    }

    /// Parlett–Reinsch diagonal balancing (as LAPACK's xGEEV does before its
    /// QR iteration); nalgebra's Schur does not balance, and large gains make
    /// A - BK badly scaled, which would make the *check* inaccurate.
    fn balance(mut m: DMatrix<f64>) -> DMatrix<f64> {
        let n = m.nrows();
        for _ in 0..100 {
            let mut done = true;
            for i in 0..n {
                let (mut c, mut r) = (0.0, 0.0);
                for j in 0..n {
                    if j != i {
                        c += m[(j, i)].abs();
                        r += m[(i, j)].abs();
                    }
                }
                if c == 0.0 || r == 0.0 {
                    continue;
                }
                let mut f = 1.0;
                let s = c + r;
                while c < r / 2.0 {
                    c *= 2.0;
                    r /= 2.0;
                    f *= 2.0;
                }
                while c >= r * 2.0 {
                    c /= 2.0;
                    r *= 2.0;
                    f /= 2.0;
                }
                if (c + r) < 0.95 * s {
                    done = false;
                    for j in 0..n {
                        m[(i, j)] /= f;
                        m[(j, i)] *= f;
                    }
                }
            }
            if done {
                break;
            }
        }
        m
    }

    /// Max over requested poles of |achieved - requested| / |requested|,
    /// pairing each requested pole with the nearest unused eigenvalue.
    pub(crate) fn eig_error(acl: &DMatrix<f64>, poles: &[C64]) -> f64 {
        let eig = balance(acl.clone()).complex_eigenvalues();
        let mut used = vec![false; eig.len()];
        let mut worst = 0.0f64;
        for p in poles {
            let mut best = None;
            for (i, e) in eig.iter().enumerate() {
                if used[i] {
                    continue;
                }
                let d = (e - p).norm();
                if best.is_none_or(|(_, bd)| d < bd) {
                    best = Some((i, d));
                }
            }
            let (i, d) = best.expect("as many eigenvalues as poles");
            used[i] = true;
            worst = worst.max(d / p.norm().max(1e-300));
        }
        worst
    }

    pub(crate) fn random_poles<const N: usize>(rng: &mut TestRng) -> [C64; N] {
        let mut poles = [ZERO; N];
        let mut i = 0;
        while i < N {
            if i + 1 < N && rng.next() < 0.5 {
                let re = rng.range(-8.0, -0.5);
                let im = rng.range(0.3, 6.0);
                poles[i] = c(re, im);
                poles[i + 1] = c(re, -im);
                i += 2;
            } else {
                poles[i] = c(rng.range(-10.0, -0.5), 0.0);
                i += 1;
            }
        }
        // Shuffle so pairs are not always adjacent in the input.
        for k in (1..N).rev() {
            let j = (rng.next() * (k + 1) as f64) as usize % (k + 1);
            poles.swap(k, j);
        }
        poles
    }

    /// Condition number of the closed-loop eigenvector matrix, with each
    /// eigenvector taken as the smallest right singular vector of A - μI.
    fn eigvec_cond(acl: &DMatrix<f64>) -> f64 {
        let n = acl.nrows();
        let eig = balance(acl.clone()).complex_eigenvalues();
        let ac = acl.map(|v| c(v, 0.0));
        let mut v = DMatrix::<C64>::zeros(n, n);
        for (j, mu) in eig.iter().enumerate() {
            let shifted = &ac - DMatrix::<C64>::identity(n, n) * *mu;
            let svd = shifted.svd(false, true);
            let vt = svd.v_t.expect("requested");
            let (imin, _) = svd.singular_values.argmin();
            for i in 0..n {
                v[(i, j)] = vt[(imin, i)].conj();
            }
        }
        let sv = v.svd(false, false).singular_values;
        sv.max() / sv.min()
    }

    /// Random controllable systems with random real/complex pole sets; the
    /// achieved eigenvalues must match to 1e-8 relative. Multi-input: always.
    /// Single input, where K is unique and A - BK can be far from normal,
    /// merely rounding A - BK to f64 can move its eigenvalues by more than
    /// 1e-8 (checked for one such case in 60-digit arithmetic: K was accurate
    /// to 6e-11); those trials are held to the bound f64 can verify,
    /// 1e3·ε·cond(V)·(‖A‖ + ‖B‖‖K‖), and must stay rare.
    fn random_case<const N: usize, const M: usize>(seed: u64, trials: usize) -> f64 {
        let mut rng = TestRng::new(seed);
        let mut worst = 0.0f64;
        let mut relaxed = 0usize;
        for t in 0..trials {
            let a = SMatrix::<f64, N, N>::from_fn(|_, _| rng.range(-3.0, 3.0));
            let b = SMatrix::<f64, N, M>::from_fn(|_, _| rng.range(-2.0, 2.0));
            let poles = random_poles::<N>(&mut rng);
            let k =
                place(&a, &b, &poles).unwrap_or_else(|e| panic!("trial {t}: {e:?} for {poles:?}"));
            let acl = closed_loop(&a, &b, &k);
            let err = eig_error(&acl, &poles);
            if err < 1e-8 {
                worst = worst.max(err);
                continue;
            }
            assert!(
                M == 1,
                "N={N} M={M} trial {t}: error {err:e}, poles {poles:?}"
            );
            let pmin = poles.iter().map(|p| p.norm()).fold(f64::INFINITY, f64::min);
            let verifiable =
                1e3 * f64::EPSILON * eigvec_cond(&acl) * (a.norm() + b.norm() * k.norm()) / pmin;
            assert!(
                err < verifiable,
                "N={N} M={M} trial {t}: error {err:e} > {verifiable:e}"
            );
            relaxed += 1;
        }
        assert!(
            relaxed * 50 <= trials,
            "N={N} M={M}: {relaxed} of {trials} trials beyond 1e-8"
        );
        worst
    }

    #[test]
    fn single_input_pendulum_matches_reference() {
        let (a, b) = pendulum();
        let poles = [c(-2.0, 2.04), c(-2.0, -2.04), c(-30.0, 0.0), c(-40.0, 0.0)];
        let k = place(&a, &b, &poles).unwrap();
        let want = [-13.98, 293.8, -8.33, 31.38];
        for (got, want) in k.iter().zip(want) {
            assert!(((got - want) / want).abs() < 1e-3, "K = {k}");
        }
        // Reference value from scipy.signal.place_poles.
        let scipy = [-13.97680477, 293.84115017, -8.3277168, 31.37898139];
        for (got, want) in k.iter().zip(scipy) {
            assert!(((got - want) / want).abs() < 1e-7, "K = {k}");
        }
        assert!(eig_error(&closed_loop(&a, &b, &k), &poles) < 1e-10);
    }

    #[test]
    fn observer_pendulum_two_outputs() {
        let (a, _) = pendulum();
        let cm = SMatrix::<f64, 2, 4>::from_row_slice(&[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
        let poles = [c(-4.0, 0.0), c(-4.5, 0.0), c(-5.0, 0.0), c(-5.5, 0.0)];
        let l = place_observer(&a, &cm, &poles).unwrap();
        let acl = a - l * cm;
        let acl = DMatrix::from_iterator(4, 4, acl.iter().copied());
        let err = eig_error(&acl, &poles);
        assert!(err < 1e-8, "error {err:e}, L = {l}");
    }

    #[test]
    fn complex_pairs_two_inputs() {
        let (a, b1) = pendulum();
        let b = SMatrix::<f64, 4, 2>::from_fn(|r, col| {
            if col == 0 {
                b1[r]
            } else {
                [0.0, 1.0, 0.5, -2.0][r]
            }
        });
        let sets = [
            [c(-2.0, 2.04), c(-2.0, -2.04), c(-30.0, 0.0), c(-40.0, 0.0)],
            [c(-1.0, -3.0), c(-6.0, 0.5), c(-1.0, 3.0), c(-6.0, -0.5)],
            [c(-3.0, 1.0), c(-3.0, -1.0), c(-3.0, 1.0), c(-3.0, -1.0)],
        ];
        for poles in sets {
            let k = place(&a, &b, &poles).unwrap();
            let err = eig_error(&closed_loop(&a, &b, &k), &poles);
            assert!(err < 1e-8, "error {err:e} for {poles:?}");
        }
    }

    #[test]
    fn repeated_poles_two_inputs() {
        let (a, b1) = pendulum();
        let b = SMatrix::<f64, 4, 2>::from_fn(|r, col| {
            if col == 0 {
                b1[r]
            } else {
                [1.0, 0.0, 0.0, 0.3][r]
            }
        });
        for poles in [
            [c(-3.0, 0.0), c(-3.0, 0.0), c(-5.0, 0.0), c(-6.0, 0.0)],
            [c(-3.0, 0.0), c(-5.0, 0.0), c(-3.0, 0.0), c(-5.0, 0.0)],
            [c(-2.0, 1.0), c(-4.0, 0.0), c(-2.0, -1.0), c(-4.0, 0.0)],
        ] {
            let k = place(&a, &b, &poles).unwrap();
            let err = eig_error(&closed_loop(&a, &b, &k), &poles);
            assert!(err < 1e-8, "error {err:e} for {poles:?}");
        }
    }

    /// Characteristic polynomial coefficients (monic, highest first) via
    /// Faddeev–LeVerrier; fine for the small test sizes.
    fn charpoly(m: &DMatrix<f64>) -> Vec<f64> {
        let n = m.nrows();
        let mut coef = vec![1.0];
        let mut mk = DMatrix::<f64>::zeros(n, n);
        for k in 1..=n {
            let prev = *coef.last().unwrap();
            mk = m * &mk + DMatrix::identity(n, n) * prev;
            let ck = -(m * &mk).trace() / k as f64;
            coef.push(ck);
        }
        coef
    }

    fn poly_from_roots(roots: &[C64]) -> Vec<f64> {
        let mut p = vec![c(1.0, 0.0)];
        for r in roots {
            let mut q = vec![ZERO; p.len() + 1];
            for (i, v) in p.iter().enumerate() {
                q[i] += v;
                q[i + 1] -= v * r;
            }
            p = q;
        }
        p.iter().map(|z| z.re).collect()
    }

    #[test]
    fn single_input_repeated_poles_use_ackermann() {
        let (a, b) = pendulum();
        for poles in [
            [c(-5.0, 0.0), c(-5.0, 0.0), c(-5.0, 0.0), c(-5.0, 0.0)],
            [c(-3.0, 0.0), c(-3.0, 0.0), c(-8.0, 1.0), c(-8.0, -1.0)],
            // Distinct but clustered: eigenvector matrix too ill-conditioned.
            [
                c(-4.0, 0.0),
                c(-4.0 + 1e-9, 0.0),
                c(-6.0, 0.0),
                c(-7.0, 0.0),
            ],
        ] {
            let k = place(&a, &b, &poles).unwrap();
            let got = charpoly(&closed_loop(&a, &b, &k));
            let want = poly_from_roots(&poles);
            for (g, w) in got.iter().zip(&want) {
                assert!(
                    (g - w).abs() <= 1e-8 * w.abs().max(1.0),
                    "{got:?} vs {want:?}"
                );
            }
        }
    }

    #[test]
    fn random_systems_n4_m2() {
        let worst = random_case::<4, 2>(1, 2000);
        assert!(worst < 1e-8);
    }

    #[test]
    fn random_systems_other_sizes() {
        random_case::<1, 1>(2, 100);
        random_case::<2, 1>(3, 300);
        random_case::<2, 2>(4, 300);
        random_case::<3, 1>(5, 300);
        random_case::<3, 2>(6, 300);
        random_case::<4, 1>(7, 300);
        random_case::<4, 3>(8, 300);
        random_case::<4, 4>(9, 300);
        random_case::<5, 2>(10, 300);
        random_case::<6, 3>(11, 300);
        random_case::<6, 2>(12, 300);
    }

    #[test]
    fn random_observers() {
        let mut rng = TestRng::new(99);
        for t in 0..500 {
            let a = SMatrix::<f64, 4, 4>::from_fn(|_, _| rng.range(-3.0, 3.0));
            let cm = SMatrix::<f64, 2, 4>::from_fn(|_, _| rng.range(-2.0, 2.0));
            let poles = random_poles::<4>(&mut rng);
            let l = place_observer(&a, &cm, &poles).unwrap_or_else(|e| panic!("trial {t}: {e:?}"));
            let acl = a - l * cm;
            let err = eig_error(&DMatrix::from_iterator(4, 4, acl.iter().copied()), &poles);
            assert!(err < 1e-8, "trial {t}: {err:e}");
        }
    }

    #[test]
    fn error_cases() {
        let (a, b1) = pendulum();
        let b = SMatrix::<f64, 4, 2>::from_fn(|r, col| {
            if col == 0 {
                b1[r]
            } else {
                [1.0, 0.0, 0.0, 0.3][r]
            }
        });
        let good = [c(-1.0, 0.0), c(-2.0, 0.0), c(-3.0, 0.0), c(-4.0, 0.0)];

        let mut an = a;
        an[(2, 1)] = f64::NAN;
        assert_eq!(place(&an, &b, &good), Err(PlaceError::NonFinite));
        let mut bn = b;
        bn[(0, 1)] = f64::INFINITY;
        assert_eq!(place(&a, &bn, &good), Err(PlaceError::NonFinite));
        let bad = [c(-1.0, 0.0), c(f64::NAN, 0.0), c(-3.0, 0.0), c(-4.0, 0.0)];
        assert_eq!(place(&a, &b, &bad), Err(PlaceError::NonFinite));

        let unpaired = [c(-1.0, 1.0), c(-1.0, -1.1), c(-3.0, 0.0), c(-4.0, 0.0)];
        assert_eq!(
            place(&a, &b, &unpaired),
            Err(PlaceError::NotConjugateClosed)
        );
        let lone = [c(-1.0, 1.0), c(-2.0, 0.0), c(-3.0, 0.0), c(-4.0, 0.0)];
        assert_eq!(place(&a, &b, &lone), Err(PlaceError::NotConjugateClosed));
        // Tiny imaginary parts from upstream arithmetic are accepted as real.
        let nearly_real = [c(-1.0, 1e-15), c(-2.0, 0.0), c(-3.0, -1e-14), c(-4.0, 0.0)];
        assert!(place(&a, &b, &nearly_real).is_ok());

        let parallel = SMatrix::<f64, 4, 2>::from_fn(|r, col| b1[r] * (col as f64 + 1.0));
        assert_eq!(
            place(&a, &parallel, &good),
            Err(PlaceError::RankDeficientInput)
        );
        assert_eq!(
            place(&a, &SMatrix::<f64, 4, 1>::zeros(), &good),
            Err(PlaceError::RankDeficientInput)
        );
        assert_eq!(
            place(&a, &SMatrix::<f64, 4, 2>::zeros(), &good),
            Err(PlaceError::RankDeficientInput)
        );
        let wide = SMatrix::<f64, 2, 3>::from_fn(|r, col| (r + col) as f64);
        let a2 = SMatrix::<f64, 2, 2>::identity();
        assert_eq!(
            place(&a2, &wide, &[c(-1.0, 0.0), c(-2.0, 0.0)]),
            Err(PlaceError::RankDeficientInput)
        );

        let thrice = [c(-2.0, 0.0), c(-2.0, 0.0), c(-2.0, 0.0), c(-4.0, 0.0)];
        assert_eq!(place(&a, &b, &thrice), Err(PlaceError::RepeatedPoleTooMany));

        // Third state is neither driven nor coupled: mode at 0.5 is uncontrollable.
        let au =
            SMatrix::<f64, 3, 3>::from_row_slice(&[0.0, 1.0, 0.0, -2.0, -1.0, 0.0, 0.0, 0.0, 0.5]);
        let bu = SMatrix::<f64, 3, 1>::from_column_slice(&[0.0, 1.0, 0.0]);
        let p3 = [c(-1.0, 0.0), c(-2.0, 0.0), c(-3.0, 0.0)];
        assert_eq!(place(&au, &bu, &p3), Err(PlaceError::Uncontrollable));
        // Requested pole sits on the uncontrollable mode (PBH fails there).
        let p3b = [c(-1.0, 0.0), c(-2.0, 0.0), c(0.5, 0.0)];
        assert_eq!(place(&au, &bu, &p3b), Err(PlaceError::Uncontrollable));
        let bu2 = SMatrix::<f64, 3, 2>::from_row_slice(&[0.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
        assert_eq!(place(&au, &bu2, &p3), Err(PlaceError::Uncontrollable));
        // Observer dual: the second state is not seen by C.
        let ao = SMatrix::<f64, 2, 2>::from_row_slice(&[-1.0, 0.0, 0.0, -2.0]);
        let co = SMatrix::<f64, 1, 2>::from_row_slice(&[1.0, 0.0]);
        assert_eq!(
            place_observer(&ao, &co, &[c(-3.0, 0.0), c(-4.0, 0.0)]),
            Err(PlaceError::Uncontrollable)
        );

        // Three poles 1e-10 apart (farther than REPEAT_TOL, so distinct) with
        // two inputs: solvable in principle, but X is nearly singular.
        let cluster = [
            c(-2.0, 0.0),
            c(-2.0 * (1.0 + 1e-10), 0.0),
            c(-2.0 * (1.0 - 1e-10), 0.0),
            c(-4.0, 0.0),
        ];
        assert_eq!(place(&a, &b, &cluster), Err(PlaceError::IllConditioned));

        assert_eq!(
            PlaceError::IllConditioned.to_string(),
            "pole placement is too ill-conditioned to be reliable"
        );
    }

    #[test]
    fn degenerate_sizes() {
        let a0 = SMatrix::<f64, 0, 0>::zeros();
        let b0 = SMatrix::<f64, 0, 1>::zeros();
        assert_eq!(place(&a0, &b0, &[]).map(|k| k.len()), Ok(0));
        let a1 = SMatrix::<f64, 1, 1>::new(2.0);
        let bz = SMatrix::<f64, 1, 0>::zeros();
        assert_eq!(
            place(&a1, &bz, &[c(-1.0, 0.0)]),
            Err(PlaceError::Uncontrollable)
        );
        let k = place(&a1, &SMatrix::<f64, 1, 1>::new(4.0), &[c(-1.0, 0.0)]).unwrap();
        assert!((k[0] - 0.75).abs() < 1e-14);
    }

    /// Garbage in (zeros, huge and tiny scales, exact symmetries) must give
    /// Ok or Err, never a panic, and Ok results must be finite.
    #[test]
    fn never_panics() {
        let mut rng = TestRng::new(2024);
        let scales = [0.0, 1e-300, 1e-12, 1.0, 1e12, 1e300, f64::MAX];
        for _ in 0..3000 {
            let sa = scales[(rng.next() * 7.0) as usize % 7];
            let sb = scales[(rng.next() * 7.0) as usize % 7];
            let sp = scales[(rng.next() * 7.0) as usize % 7];
            let sparse = rng.next();
            let a = SMatrix::<f64, 4, 4>::from_fn(|_, _| {
                if rng.next() < sparse {
                    0.0
                } else {
                    sa * rng.range(-1.0, 1.0)
                }
            });
            let b = SMatrix::<f64, 4, 2>::from_fn(|_, _| {
                if rng.next() < sparse {
                    0.0
                } else {
                    sb * rng.range(-1.0, 1.0)
                }
            });
            let mut poles = random_poles::<4>(&mut rng).map(|p| p * sp);
            if rng.next() < 0.2 {
                poles[1] = poles[0];
            }
            if let Ok(k) = place(&a, &b, &poles) {
                assert!(k.iter().all(|v| v.is_finite()));
            }
            let b1 = SMatrix::<f64, 4, 1>::from_fn(|r, _| b[(r, 0)]);
            if let Ok(k) = place(&a, &b1, &poles) {
                assert!(k.iter().all(|v| v.is_finite()));
            }
        }
    }
}
