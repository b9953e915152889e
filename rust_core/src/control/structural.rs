//! The observer gain by the pendulum's structure: the closed form for A = [[0, I], [A21, A22]]
//! and C = [I 0] (the angles measured, their rates the next two states), and the choice
//! between it and the general KNV placement ([`Placement`]) that the estimators are
//! configured with.

use crate::control::place::{is_conjugate, is_real_pole, place_observer, PlaceError};
use crate::simd::real::Real;
use nalgebra::{Complex, SMatrix};

type C64 = Complex<f64>;

crate::choice! {
    /// How an observer gain L is placed. A multi-output L is not unique: the two methods give
    /// different, equally valid gains for the same poles.
    pub enum Placement {
        Structural = "structural": "the closed form for the pendulum's structure (A = [[0, I], [A21, A22]], C = [I 0]): theta takes the first pole and its partner, alpha the other two; exact, tens of flops",
        Knv = "knv": "Kautsky-Nichols-Van Dooren: any observable (A, C), eigenvectors kept well conditioned"
    }
}

/// Observer gain L (4 x 2) with eig(A - L C) = poles, by `method`.
pub fn place_observer_with(
    method: Placement,
    a: &SMatrix<f64, 4, 4>,
    c: &SMatrix<f64, 2, 4>,
    poles: &[Complex<f64>; 4],
) -> Result<SMatrix<f64, 4, 2>, PlaceError> {
    match method {
        Placement::Structural => place_observer_structural(a, c, poles),
        Placement::Knv => place_observer(a, c, poles),
    }
}

/// The exact closed-form observer gain for A = [[0, I], [A21, A22]] and C = [I 0] (2 x 2
/// blocks: the first two rows of the pendulum's Jacobian are always [0 I], q' = q_dot, and
/// the angles are what is measured).
///
/// With L = [L1; L2], L1 = A22 + D1 and L2 = A21 + A22 L1 + D2 (D1, D2 diagonal), the error
/// e = [e1; e1' + L1 e1] obeys e1'' = -D1 e1' - D2 e1: two decoupled second-order channels,
/// theta's and alpha's, with characteristic polynomials s^2 + d1_i s + d2_i. A channel with
/// poles p, q takes d1 = -(p + q), d2 = p q (for a complex pair a +- bj: d1 = -2a,
/// d2 = a^2 + b^2); poles -4, -4.5 give d1 = 8.5, d2 = 18.
///
/// Which poles go to which channel: theta takes the first requested pole and its partner,
/// its conjugate if it is complex, else the next *real* pole in the request; alpha takes the
/// other two. So a complex pair always stays in one channel, and real poles may be reordered
/// to let it: [-4, -1+2j, -1-2j, -5] places -4, -5 on theta and -1 +- 2j on alpha.
///
/// Two equal poles in one channel make its error dynamics a Jordan block: the placement is
/// still exact (the characteristic polynomial is), but such eigenvalues are only
/// sqrt(eps)-sensitive, as for any defective matrix.
pub fn place_observer_structural(
    a: &SMatrix<f64, 4, 4>,
    c: &SMatrix<f64, 2, 4>,
    poles: &[Complex<f64>; 4],
) -> Result<SMatrix<f64, 4, 2>, PlaceError> {
    if a.iter().chain(c.iter()).any(|v| !v.is_finite())
        || poles
            .iter()
            .any(|p| !(p.re.is_finite() && p.im.is_finite()))
    {
        return Err(PlaceError::NonFinite);
    }
    let structured = (0..2).all(|i| {
        (0..4).all(|j| {
            let one = if j == i + 2 { 1.0 } else { 0.0 };
            let eye = if j == i { 1.0 } else { 0.0 };
            a[(i, j)] == one && c[(i, j)] == eye
        })
    });
    if !structured {
        return Err(PlaceError::NotStructured);
    }
    let [(d1t, d2t), (d1a, d2a)] = channel_coefficients(poles)?;
    let block = |r: usize, c: usize| {
        [
            [a[(r, c)], a[(r, c + 1)]],
            [a[(r + 1, c)], a[(r + 1, c + 1)]],
        ]
    };
    let l = structural_gain(&block(2, 0), &block(2, 2), &[d1t, d2t, d1a, d2a]);
    Ok(SMatrix::<f64, 4, 2>::from_fn(|r, c| l[r][c]))
}

/// The closed form of [`place_observer_structural`] on A's lower blocks A21, A22 (rows) and
/// the channels' `d = [d1_theta, d2_theta, d1_alpha, d2_alpha]`: L (4 x 2, rows) = [L1; L2]
/// with L1 = A22 + D1, L2 = A21 + A22 L1 + D2 (the products in nalgebra's order), for f64
/// and for lanes (`control::observer_lanes`).
#[inline(always)]
pub fn structural_gain<T: Real>(a21: &[[T; 2]; 2], a22: &[[T; 2]; 2], d: &[T; 4]) -> [[T; 2]; 4] {
    let l1 = [[a22[0][0] + d[0], a22[0][1]], [a22[1][0], a22[1][1] + d[2]]];
    let mut l2 = *a21;
    for i in 0..2 {
        for j in 0..2 {
            l2[i][j] = a21[i][j] + (a22[i][0] * l1[0][j] + a22[i][1] * l1[1][j]);
        }
    }
    l2[0][0] = l2[0][0] + d[1];
    l2[1][1] = l2[1][1] + d[3];
    [l1[0], l1[1], l2[0], l2[1]]
}

/// (d1, d2) of the theta and alpha channels (see [`place_observer_structural`]).
pub(crate) fn channel_coefficients(poles: &[C64; 4]) -> Result<[(f64, f64); 2], PlaceError> {
    let is_real = is_real_pole;
    let conj_of = |p: C64, q: C64| is_conjugate(p, q) && !is_real(p);
    let coeffs = |p: C64, q: C64| -> Result<(f64, f64), PlaceError> {
        match (is_real(p), is_real(q)) {
            (true, true) => Ok((-(p.re + q.re), p.re * q.re)),
            (false, false) if conj_of(p, q) => {
                // The pair's mean, so that a slightly inexact conjugate still gives a real gain.
                let (re, im) = (0.5 * (p.re + q.re), 0.5 * (p.im - q.im));
                Ok((-2.0 * re, re * re + im * im))
            }
            _ => Err(PlaceError::NotConjugateClosed),
        }
    };
    let p0 = poles[0];
    let partner = if is_real(p0) {
        (1..4).find(|&k| is_real(poles[k]))
    } else {
        (1..4).find(|&k| conj_of(p0, poles[k]))
    }
    .ok_or(PlaceError::NotConjugateClosed)?;
    let mut rest = (1..4).filter(|&k| k != partner).map(|k| poles[k]);
    let (q0, q1) = match (rest.next(), rest.next()) {
        (Some(x), Some(y)) => (x, y),
        _ => return Err(PlaceError::NotConjugateClosed),
    };
    Ok([coeffs(p0, poles[partner])?, coeffs(q0, q1)?])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::place::tests::{eig_error, pendulum, random_poles, TestRng};
    use nalgebra::DMatrix;

    fn c(re: f64, im: f64) -> C64 {
        C64::new(re, im)
    }

    fn structural_error(a: &SMatrix<f64, 4, 4>, poles: &[C64; 4]) -> f64 {
        let cm = SMatrix::<f64, 2, 4>::from_row_slice(&[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
        let l = place_observer_with(Placement::Structural, a, &cm, poles).unwrap();
        let acl = a - l * cm;
        eig_error(&DMatrix::from_iterator(4, 4, acl.iter().copied()), poles)
    }

    #[test]
    fn structural_observer_places_the_poles_at_random_jacobians() {
        use crate::plant::{Params, Pendulum, State};
        let mut rng = TestRng::new(41);
        let mut worst = 0.0f64;
        for t in 0..2000 {
            let base = if t % 2 == 0 {
                Params::paper()
            } else {
                Params::table1()
            };
            let p = base
                .with("m_p", base.m_p * rng.range(0.5, 2.0))
                .and_then(|p| p.with("L_r", p.L_r * rng.range(0.5, 2.0)))
                .and_then(|p| p.with("B_p", p.B_p * rng.range(0.0, 3.0)))
                .unwrap();
            let m = Pendulum::new(p).unwrap();
            let x = State::new(
                rng.range(-3.0, 3.0),
                rng.range(-4.0, 4.0),
                rng.range(-20.0, 20.0),
                rng.range(-30.0, 30.0),
            );
            let (a, _) = m.jacobians(&x, rng.range(-6.0, 6.0));
            // Distinct within each channel (a repeated pole in one channel is a Jordan block).
            let poles = loop {
                let p = random_poles::<4>(&mut rng);
                let [(d1t, d2t), (d1a, d2a)] = channel_coefficients(&p).unwrap();
                if d1t * d1t - 4.0 * d2t != 0.0 && d1a * d1a - 4.0 * d2a != 0.0 {
                    break p;
                }
            };
            let err = structural_error(&a, &poles);
            assert!(err < 1e-8, "trial {t}: {err:e} for {poles:?}");
            worst = worst.max(err);
        }
        eprintln!("worst structural placement error: {worst:e}");
    }

    #[test]
    fn structural_channels_follow_the_request_order() {
        let (a, _) = pendulum();
        let cm = SMatrix::<f64, 2, 4>::from_row_slice(&[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
        // The paper's poles: theta -4, -4.5 (d1 = 8.5, d2 = 18), alpha -5, -5.5.
        let poles = [c(-4.0, 0.0), c(-4.5, 0.0), c(-5.0, 0.0), c(-5.5, 0.0)];
        assert_eq!(
            channel_coefficients(&poles).unwrap(),
            [(8.5, 18.0), (10.5, 27.5)]
        );
        let l = place_observer_structural(&a, &cm, &poles).unwrap();
        assert_eq!(l[(0, 0)], a[(2, 2)] + 8.5);
        assert_eq!(l[(0, 1)], a[(2, 3)]);
        assert!(structural_error(&a, &poles) < 1e-12);
        // Real poles move so that the pair stays in one channel: -4, -5 on theta.
        let mixed = [c(-4.0, 0.0), c(-1.0, 2.0), c(-1.0, -2.0), c(-5.0, 0.0)];
        assert_eq!(
            channel_coefficients(&mixed).unwrap(),
            [(9.0, 20.0), (2.0, 5.0)]
        );
        assert!(structural_error(&a, &mixed) < 1e-12);
        let pair_first = [c(-2.0, -3.0), c(-6.0, 0.0), c(-2.0, 3.0), c(-7.0, 0.0)];
        assert_eq!(
            channel_coefficients(&pair_first).unwrap(),
            [(4.0, 13.0), (13.0, 42.0)]
        );
        let two_pairs = [c(-1.0, 1.0), c(-3.0, 0.5), c(-1.0, -1.0), c(-3.0, -0.5)];
        assert!(structural_error(&a, &two_pairs) < 1e-12);
        // KNV places the same poles with a different gain.
        let knv = place_observer_with(Placement::Knv, &a, &cm, &poles).unwrap();
        assert!((knv - l).amax() > 1e-3);
    }

    #[test]
    fn structural_refusals() {
        let (a, _) = pendulum();
        let cm = SMatrix::<f64, 2, 4>::from_row_slice(&[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
        let good = [c(-1.0, 0.0), c(-2.0, 0.0), c(-3.0, 0.0), c(-4.0, 0.0)];
        let mut ab = a;
        ab[(0, 2)] = 0.5;
        assert_eq!(
            place_observer_structural(&ab, &cm, &good),
            Err(PlaceError::NotStructured)
        );
        let mut cb = cm;
        cb[(1, 3)] = 1.0;
        assert_eq!(
            place_observer_structural(&a, &cb, &good),
            Err(PlaceError::NotStructured)
        );
        let mut an = a;
        an[(3, 1)] = f64::NAN;
        assert_eq!(
            place_observer_structural(&an, &cm, &good),
            Err(PlaceError::NonFinite)
        );
        let lone = [c(-1.0, 1.0), c(-2.0, 0.0), c(-3.0, 0.0), c(-4.0, 0.0)];
        assert_eq!(
            place_observer_structural(&a, &cm, &lone),
            Err(PlaceError::NotConjugateClosed)
        );
        let mismatched = [c(-1.0, 1.0), c(-1.0, -1.0), c(-3.0, 2.0), c(-3.0, -2.5)];
        assert_eq!(
            place_observer_structural(&a, &cm, &mismatched),
            Err(PlaceError::NotConjugateClosed)
        );
    }
}
