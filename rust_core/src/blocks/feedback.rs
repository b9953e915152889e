//! State feedback u = K (r - x_hat), alpha error wrapped to (-pi, pi], saturated.

use crate::model::{wrap_angle, State};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateFeedback {
    /// Gain row K (the closed loop is A - B K).
    pub k: [f64; 4],
    /// Saturation |u| <= v_max, V.
    pub v_max: f64,
}

impl StateFeedback {
    pub fn new(k: [f64; 4], v_max: f64) -> Result<Self, String> {
        if k.iter().any(|v| !v.is_finite()) {
            return Err("controller.K must be finite".into());
        }
        if !(v_max.is_finite() && v_max > 0.0) {
            return Err(format!(
                "controller.v_max must be finite and > 0, got {v_max}"
            ));
        }
        Ok(Self { k, v_max })
    }

    /// Unsaturated voltage for reference r = [theta_ref, 0, 0, 0].
    #[inline]
    pub fn raw(&self, theta_ref: f64, x: &State) -> f64 {
        let e = [theta_ref - x[0], wrap_angle(-x[1]), -x[2], -x[3]];
        self.k[0] * e[0] + self.k[1] * e[1] + self.k[2] * e[2] + self.k[3] * e[3]
    }

    #[inline]
    pub fn voltage(&self, theta_ref: f64, x: &State) -> f64 {
        self.raw(theta_ref, x).clamp(-self.v_max, self.v_max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sign_wrap_and_saturation() {
        let f = StateFeedback::new([-13.98, 293.8, -8.33, 31.38], 6.0).unwrap();
        // Pendulum leaning to +alpha: u = K (r - x) = -K_alpha alpha.
        let u = f.raw(0.0, &State::new(0.0, 0.01, 0.0, 0.0));
        assert!((u + 2.938).abs() < 1e-12);
        // Wrapping: alpha = 2 pi - 0.01 is the same as -0.01.
        let u2 = f.raw(
            0.0,
            &State::new(0.0, std::f64::consts::TAU - 0.01, 0.0, 0.0),
        );
        assert!((u2 - 2.938).abs() < 1e-9);
        assert_eq!(f.voltage(0.0, &State::new(0.0, 1.0, 0.0, 0.0)), -6.0);
        assert!(StateFeedback::new([f64::NAN, 0.0, 0.0, 0.0], 6.0).is_err());
    }
}
