//! Gain design on the upright linearization: closed-loop poles from time-domain specs
//! (Eq. 28-30), the state-feedback gain K and the observer gain L placed at them, each checked
//! by the eigenvalues it actually achieves.
//!
//! This is the one design path of the project: the closed loop, its FMU units, the Python
//! blocks, `rotpen.run` and the sweeps all place their gains here, so the same poles on the
//! same model give the same K and L everywhere. python-control's `place` is the independent
//! check (tests compare the two).

use crate::control::place::place;
use crate::control::structural::{place_observer_with, Placement};
use crate::plant::model::{output_matrix, Mat4, Pendulum, State};
use nalgebra::{Complex, SMatrix};
use std::fmt;

/// Relative distance between an achieved and a requested pole above which a gain is refused.
/// Placement is exact in exact arithmetic; with the paper's model the achieved poles are
/// within 1e-10 of the request, while a request far beyond the model's time scales (poles at
/// -1e4, 1000x faster than the plant) loses every digit and would return a destabilising gain.
pub const POLE_TOL: f64 = 1e-6;

/// Why a design was refused.
#[derive(Debug, Clone, PartialEq)]
pub struct DesignError(pub String);

impl fmt::Display for DesignError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for DesignError {}

/// zeta with exp(-zeta pi / sqrt(1 - zeta^2)) = overshoot (Eq. 28).
pub fn damping_from_overshoot(overshoot: f64) -> Result<f64, DesignError> {
    if !(overshoot > 0.0 && overshoot < 1.0) {
        return Err(DesignError(format!(
            "overshoot must be in (0, 1), got {overshoot}"
        )));
    }
    let ln = overshoot.ln();
    Ok(-ln / (std::f64::consts::PI.powi(2) + ln * ln).sqrt())
}

/// The dominant pair from overshoot (Eq. 28) and settling time (T_s = 4 / (zeta w_n), Eq.
/// 30), then the `extra` poles. The paper rounds zeta = 0.690 (5 % overshoot) up to 0.7 (Eq.
/// 29), which gives its -2 +- 2.04j: `zeta_step` > 0 rounds zeta *up* to a multiple of it
/// (more damping, so the overshoot spec still holds), 0 keeps the exact zeta.
pub fn poles_from_specs(
    overshoot: f64,
    settling_time: f64,
    extra: [Complex<f64>; 2],
    zeta_step: f64,
) -> Result<[Complex<f64>; 4], DesignError> {
    if !(settling_time.is_finite() && settling_time > 0.0) {
        return Err(DesignError(format!(
            "settling_time must be > 0, got {settling_time}"
        )));
    }
    if !(zeta_step.is_finite() && zeta_step >= 0.0) {
        return Err(DesignError(format!(
            "zeta_step must be >= 0, got {zeta_step}"
        )));
    }
    let mut z = damping_from_overshoot(overshoot)?;
    if zeta_step > 0.0 {
        z = ((z / zeta_step - 1e-9).ceil() * zeta_step).min(0.999);
    }
    let wn = 4.0 / (z * settling_time);
    let (sigma, wd) = (z * wn, wn * (1.0 - z * z).sqrt());
    Ok([
        Complex::new(-sigma, wd),
        Complex::new(-sigma, -wd),
        extra[0],
        extra[1],
    ])
}

/// The paper's controller poles: 5 % overshoot, 2 s settling, zeta rounded up to 0.7, plus
/// -30 and -40 (the default of every state-feedback configuration).
pub fn paper_controller_poles() -> [Complex<f64>; 4] {
    let extra = [Complex::new(-30.0, 0.0), Complex::new(-40.0, 0.0)];
    // The specs are valid constants; the design cannot fail.
    poles_from_specs(0.05, 2.0, extra, 0.1).unwrap_or([Complex::new(-1.0, 0.0); 4])
}

/// The paper's observer poles (Sec. V-C).
pub fn paper_observer_poles() -> [Complex<f64>; 4] {
    [-4.0, -4.5, -5.0, -5.5].map(|p| Complex::new(p, 0.0))
}

/// Eigenvalues of a 4x4 matrix, sorted by (real, imaginary) part.
pub fn eigenvalues(m: &Mat4) -> [Complex<f64>; 4] {
    let ev = m.complex_eigenvalues();
    let mut out = [Complex::new(0.0, 0.0); 4];
    for (o, e) in out.iter_mut().zip(ev.iter()) {
        *o = *e;
    }
    out.sort_by(|a, b| a.re.total_cmp(&b.re).then(a.im.total_cmp(&b.im)));
    out
}

/// The worst relative distance from each requested pole to the nearest achieved one.
pub fn pole_error(achieved: &[Complex<f64>], requested: &[Complex<f64>]) -> f64 {
    requested
        .iter()
        .map(|p| {
            let d = achieved
                .iter()
                .map(|a| (a - p).norm())
                .fold(f64::INFINITY, f64::min);
            d / p.norm().max(1.0)
        })
        .fold(0.0, f64::max)
}

/// Whether the closed-loop matrix `closed` achieves the `requested` poles within
/// [`POLE_TOL`]; else an error naming `what`, both pole sets and the error.
pub fn check_achieved(
    what: &str,
    closed: &Mat4,
    requested: &[Complex<f64>; 4],
) -> Result<(), DesignError> {
    check_poles(what, &eigenvalues(closed), requested)
}

/// Whether the `achieved` eigenvalues (of a closed loop of any size) are the `requested`
/// poles within [`POLE_TOL`]; else an error naming `what`, both pole sets and the error.
pub fn check_poles(
    what: &str,
    achieved: &[Complex<f64>],
    requested: &[Complex<f64>],
) -> Result<(), DesignError> {
    let err = if achieved.len() == requested.len() {
        pole_error(achieved, requested)
    } else {
        f64::INFINITY
    };
    if err.is_finite() && err <= POLE_TOL {
        return Ok(());
    }
    let fmt = |ps: &[Complex<f64>]| {
        ps.iter()
            .map(|p| format!("{:.4}{:+.4}j", p.re, p.im))
            .collect::<Vec<_>>()
            .join(", ")
    };
    Err(DesignError(format!(
        "{what}: the placed gain achieves poles [{}] for the requested [{}] (relative error \
         {err:.1e} > {POLE_TOL:e}); the request is numerically out of reach for this model \
         (poles far faster than the plant's own, or repeated)",
        fmt(achieved),
        fmt(requested)
    )))
}

/// K (the closed loop is A - B K) placing the upright linearization of `model` at `poles`.
pub fn state_feedback_gain(
    model: &Pendulum,
    poles: &[Complex<f64>; 4],
) -> Result<[f64; 4], DesignError> {
    let (a, b) = model.jacobians(&State::zeros(), 0.0);
    let b = SMatrix::<f64, 4, 1>::from_column_slice(b.as_slice());
    let k = place(&a, &b, poles).map_err(|e| DesignError(format!("controller poles: {e}")))?;
    check_achieved("controller poles", &(a - b * k), poles)?;
    Ok([k[0], k[1], k[2], k[3]])
}

/// L (the error dynamics are A - L C, C = [I2 0]) placing the upright linearization of
/// `model` at `poles`, by `method`.
pub fn observer_gain(
    model: &Pendulum,
    poles: &[Complex<f64>; 4],
    method: Placement,
) -> Result<SMatrix<f64, 4, 2>, DesignError> {
    let (a, _) = model.jacobians(&State::zeros(), 0.0);
    let c = output_matrix();
    let l = place_observer_with(method, &a, &c, poles)
        .map_err(|e| DesignError(format!("observer poles: {e}")))?;
    check_achieved("observer poles", &(a - l * c), poles)?;
    Ok(l)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_papers_design() {
        let p = paper_controller_poles();
        assert!((p[0] - Complex::new(-2.0, 2.0404)).norm() < 1e-4, "{p:?}");
        let k = state_feedback_gain(&Pendulum::paper(), &p).unwrap();
        let want = [-13.98, 293.8, -8.33, 31.38];
        for (k, w) in k.iter().zip(want) {
            assert!((k - w).abs() < 2e-3 * w.abs(), "{k} vs {w}");
        }
        let (a, _) = Pendulum::paper().jacobians(&State::zeros(), 0.0);
        for method in [Placement::Structural, Placement::Knv] {
            let l = observer_gain(&Pendulum::paper(), &paper_observer_poles(), method).unwrap();
            let e = eigenvalues(&(a - l * output_matrix()));
            assert!(pole_error(&e, &paper_observer_poles()) < 1e-9, "{method:?}");
        }
    }

    #[test]
    fn out_of_reach_requests_are_refused() {
        let p = [-1e4, -2e4, -3e4, -4e4].map(|x| Complex::new(x, 0.0));
        let e = state_feedback_gain(&Pendulum::paper(), &p).unwrap_err();
        assert!(e.0.contains("out of reach"), "{e}");
        assert!(damping_from_overshoot(1.5).is_err());
        assert!(poles_from_specs(0.05, -1.0, [Complex::new(-1.0, 0.0); 2], 0.1).is_err());
    }
}
