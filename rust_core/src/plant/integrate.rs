//! ODE integrators on fixed-size vectors: fixed-step RK4 for the hot loop (deterministic,
//! allocation-free) and adaptive Dormand-Prince 5(4) as an accuracy reference, and the cap on
//! RK4 substeps per control step ([`MAX_SUBSTEPS`]).

use nalgebra::SVector;
use std::fmt;

/// Most RK4 substeps per control step any block takes (the plant, an estimator): a typo
/// cannot make one step run for hours.
pub const MAX_SUBSTEPS: u32 = 10_000;

/// One classical RK4 step of x_dot = f(x).
#[inline(always)]
pub fn rk4_step<const N: usize, F>(f: F, x: &SVector<f64, N>, h: f64) -> SVector<f64, N>
where
    F: Fn(&SVector<f64, N>) -> SVector<f64, N>,
{
    let k1 = f(x);
    let k2 = f(&(x + k1 * (0.5 * h)));
    let k3 = f(&(x + k2 * (0.5 * h)));
    let k4 = f(&(x + k3 * h));
    x + (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0)
}

/// `substeps` RK4 steps covering `dt`, the input held by the caller (zero-order hold).
#[inline]
pub fn rk4<const N: usize, F>(f: F, x: &SVector<f64, N>, dt: f64, substeps: u32) -> SVector<f64, N>
where
    F: Fn(&SVector<f64, N>) -> SVector<f64, N>,
{
    let h = dt / f64::from(substeps.max(1));
    let mut y = *x;
    for _ in 0..substeps.max(1) {
        y = rk4_step(&f, &y, h);
    }
    y
}

/// Why an adaptive integration stopped early.
#[derive(Debug, Clone, PartialEq)]
pub enum IntegrateError {
    StepTooSmall { t: f64 },
    NonFinite { t: f64 },
    TooManySteps { t: f64 },
}

impl fmt::Display for IntegrateError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::StepTooSmall { t } => write!(f, "step size underflow at t = {t}"),
            Self::NonFinite { t } => write!(f, "state became non-finite at t = {t}"),
            Self::TooManySteps { t } => write!(f, "step limit reached at t = {t}"),
        }
    }
}

impl std::error::Error for IntegrateError {}

/// Result statistics of an adaptive integration.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Dopri5Stats {
    pub accepted: usize,
    pub rejected: usize,
}

/// Tolerances for [`dopri5`]; the error test is the usual mixed rtol/atol RMS norm.
#[derive(Debug, Clone, Copy)]
pub struct Dopri5Options {
    pub rtol: f64,
    pub atol: f64,
    pub max_steps: usize,
    /// Largest step; keeps the integrator from stepping over short features.
    pub max_step: f64,
}

impl Default for Dopri5Options {
    fn default() -> Self {
        Self {
            rtol: 1e-10,
            atol: 1e-12,
            max_steps: 10_000_000,
            max_step: f64::INFINITY,
        }
    }
}

// Dormand-Prince 5(4) tableau.
const C2: f64 = 1.0 / 5.0;
const C3: f64 = 3.0 / 10.0;
const C4: f64 = 4.0 / 5.0;
const C5: f64 = 8.0 / 9.0;
const A21: f64 = 1.0 / 5.0;
const A31: f64 = 3.0 / 40.0;
const A32: f64 = 9.0 / 40.0;
const A41: f64 = 44.0 / 45.0;
const A42: f64 = -56.0 / 15.0;
const A43: f64 = 32.0 / 9.0;
const A51: f64 = 19372.0 / 6561.0;
const A52: f64 = -25360.0 / 2187.0;
const A53: f64 = 64448.0 / 6561.0;
const A54: f64 = -212.0 / 729.0;
const A61: f64 = 9017.0 / 3168.0;
const A62: f64 = -355.0 / 33.0;
const A63: f64 = 46732.0 / 5247.0;
const A64: f64 = 49.0 / 176.0;
const A65: f64 = -5103.0 / 18656.0;
const B1: f64 = 35.0 / 384.0;
const B3: f64 = 500.0 / 1113.0;
const B4: f64 = 125.0 / 192.0;
const B5: f64 = -2187.0 / 6784.0;
const B6: f64 = 11.0 / 84.0;
// Error coefficients: 5th-order minus embedded 4th-order weights.
const E1: f64 = 71.0 / 57600.0;
const E3: f64 = -71.0 / 16695.0;
const E4: f64 = 71.0 / 1920.0;
const E5: f64 = -17253.0 / 339200.0;
const E6: f64 = 22.0 / 525.0;
const E7: f64 = -1.0 / 40.0;

/// Adaptive Dormand-Prince 5(4) from t0 to t1 of x_dot = f(t, x), with FSAL and a PI-free
/// standard step controller. Returns the state at t1.
pub fn dopri5<const N: usize, F>(
    f: F,
    t0: f64,
    x0: &SVector<f64, N>,
    t1: f64,
    opts: &Dopri5Options,
) -> Result<(SVector<f64, N>, Dopri5Stats), IntegrateError>
where
    F: Fn(f64, &SVector<f64, N>) -> SVector<f64, N>,
{
    let mut stats = Dopri5Stats::default();
    let span = t1 - t0;
    if span == 0.0 {
        return Ok((*x0, stats));
    }
    let dir = span.signum();
    let mut t = t0;
    let mut x = *x0;
    let mut k1 = f(t, &x);
    // Hairer's starting step: 1 % of the state scale over the derivative scale.
    let scale0 = x.abs() * opts.rtol + SVector::<f64, N>::repeat(opts.atol);
    let d0 = x.component_div(&scale0).norm();
    let d1 = k1.component_div(&scale0).norm();
    let h0 = if d0 < 1e-5 || d1 < 1e-5 {
        1e-6
    } else {
        0.01 * d0 / d1
    };
    let mut h = dir * h0.min(opts.max_step).min(span.abs());
    while (t1 - t) * dir > 0.0 {
        if stats.accepted + stats.rejected >= opts.max_steps {
            return Err(IntegrateError::TooManySteps { t });
        }
        if (t + h - t1) * dir > 0.0 {
            h = t1 - t;
        }
        let k2 = f(t + C2 * h, &(x + k1 * (A21 * h)));
        let k3 = f(t + C3 * h, &(x + (k1 * A31 + k2 * A32) * h));
        let k4 = f(t + C4 * h, &(x + (k1 * A41 + k2 * A42 + k3 * A43) * h));
        let k5 = f(
            t + C5 * h,
            &(x + (k1 * A51 + k2 * A52 + k3 * A53 + k4 * A54) * h),
        );
        let k6 = f(
            t + h,
            &(x + (k1 * A61 + k2 * A62 + k3 * A63 + k4 * A64 + k5 * A65) * h),
        );
        let xn = x + (k1 * B1 + k3 * B3 + k4 * B4 + k5 * B5 + k6 * B6) * h;
        let k7 = f(t + h, &xn);
        let err = (k1 * E1 + k3 * E3 + k4 * E4 + k5 * E5 + k6 * E6 + k7 * E7) * h;
        let scale = x.abs().sup(&xn.abs()) * opts.rtol + SVector::<f64, N>::repeat(opts.atol);
        let en = err.component_div(&scale).norm() / (N as f64).sqrt();
        if !en.is_finite() || !xn.iter().all(|v| v.is_finite()) {
            // Shrink hard; a genuinely non-finite solution ends in StepTooSmall or NonFinite.
            if h.abs() < 1e-14 * t.abs().max(1.0) {
                return Err(IntegrateError::NonFinite { t });
            }
            h *= 0.1;
            stats.rejected += 1;
            continue;
        }
        if en <= 1.0 {
            t += h;
            x = xn;
            k1 = k7;
            stats.accepted += 1;
        } else {
            stats.rejected += 1;
        }
        let factor = if en == 0.0 {
            5.0
        } else {
            (0.9 * en.powf(-0.2)).clamp(0.2, 5.0)
        };
        h = dir * (h.abs() * factor).min(opts.max_step);
        if h.abs() < 1e-14 * t.abs().max(1.0) {
            return Err(IntegrateError::StepTooSmall { t });
        }
    }
    Ok((x, stats))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    // Harmonic oscillator: exact solution cos/sin.
    fn osc(x: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new(x[1], -x[0])
    }

    #[test]
    fn rk4_is_fourth_order() {
        let x0 = Vector2::new(1.0, 0.0);
        let err = |n: u32| {
            let x = rk4(osc, &x0, 2.0, n);
            (x - Vector2::new(2f64.cos(), -(2f64.sin()))).norm()
        };
        let (e1, e2) = (err(20), err(40));
        let order = (e1 / e2).log2();
        assert!((order - 4.0).abs() < 0.1, "order {order}");
    }

    #[test]
    fn dopri5_meets_tolerance_and_converges_at_fifth_order() {
        let x0 = Vector2::new(1.0, 0.0);
        let exact = Vector2::new(10f64.cos(), -(10f64.sin()));
        let mut last = f64::INFINITY;
        for &tol in &[1e-6, 1e-8, 1e-10] {
            let opts = Dopri5Options {
                rtol: tol,
                atol: tol,
                ..Default::default()
            };
            let (x, _) = dopri5(|_, x| osc(x), 0.0, &x0, 10.0, &opts).unwrap();
            let e = (x - exact).norm();
            assert!(e < 1e3 * tol, "tol {tol}: err {e}");
            assert!(e < last);
            last = e;
        }
        // Fixed-step order check: force equal steps through max_step and a loose tolerance.
        let fixed = |h: f64| {
            let opts = Dopri5Options {
                rtol: 1.0,
                atol: 1.0,
                max_step: h,
                ..Default::default()
            };
            (dopri5(|_, x| osc(x), 0.0, &x0, 2.0, &opts).unwrap().0
                - Vector2::new(2f64.cos(), -(2f64.sin())))
            .norm()
        };
        let order = (fixed(0.1) / fixed(0.05)).log2();
        assert!((order - 5.0).abs() < 0.3, "order {order}");
    }

    #[test]
    fn dopri5_backward_and_zero_span() {
        let x0 = Vector2::new(1.0, 0.0);
        let (x, _) = dopri5(|_, x| osc(x), 0.0, &x0, 0.0, &Dopri5Options::default()).unwrap();
        assert_eq!(x, x0);
        let (x, _) = dopri5(|_, x| osc(x), 1.0, &x0, 0.0, &Dopri5Options::default()).unwrap();
        assert!((x - Vector2::new(1f64.cos(), 1f64.sin())).norm() < 1e-8);
    }

    #[test]
    fn dopri5_reports_blow_up() {
        let x0 = SVector::<f64, 1>::new(1.0);
        // x' = x^2 blows up at t = 1.
        let r = dopri5(
            |_, x| x.component_mul(x),
            0.0,
            &x0,
            2.0,
            &Dopri5Options::default(),
        );
        assert!(r.is_err());
    }
}
