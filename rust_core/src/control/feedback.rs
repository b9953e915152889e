//! State feedback u = K (r - x_hat), alpha error wrapped to (-pi, pi], saturated, with K
//! given or placed on the design model from the time-domain specs (Sec. V-A).

use crate::config::{validate, ConfigError};
use crate::control::design;
use crate::plant::model::{wrap_angle, Pendulum, State};
use nalgebra::Complex;

fn check_specs(c: &StateFeedbackConfig) -> Result<(), ConfigError> {
    if !(c.overshoot > 0.0 && c.overshoot < 1.0) {
        return Err(ConfigError::new(
            "overshoot",
            format!("must be in (0, 1), got {}", c.overshoot),
        ));
    }
    Ok(())
}

crate::config! {
    /// The state-feedback controller: its gain K, given or placed at poles that are given or
    /// follow from the specs (5 % overshoot, 2 s settling, two extra poles), and its
    /// saturation.
    #[cross_check(check_specs)]
    pub struct StateFeedbackConfig {
        /// Peak overshoot of the dominant pair (Eq. 28), a fraction in (0, 1).
        overshoot: f64 = 0.05 => "", Positive;
        /// 2 % settling time of the dominant pair, T_s = 4 / (zeta w_n) (Eq. 30).
        settling_time: f64 = 2.0 => "s", Positive;
        /// The two poles beyond the dominant pair.
        extra_poles: [Complex<f64>; 2] = [Complex::new(-30.0, 0.0), Complex::new(-40.0, 0.0)]
            => "1/s", Any;
        /// zeta is rounded up to a multiple of this (the paper: 0.690 to 0.7); 0 keeps it exact.
        zeta_step: f64 = 0.1 => "", NonNegative;
        /// Closed-loop poles; absent: from the specs above.
        poles: Option<[Complex<f64>; 4]> = None => "1/s", Any;
        /// The gain row K (the closed loop is A - B K); absent: placed at the poles on the
        /// upright linearization of the design model.
        K: Option<[f64; 4]> = None => "V/rad|V/rad|V s/rad|V s/rad", Any;
        /// Saturation |u| <= v_max; absent: the motor's limit V_max.
        v_max: Option<f64> = None => "V", Positive;
    }
}

impl StateFeedbackConfig {
    /// The saturation the law runs with: its own `v_max` if given, else the motor's limit
    /// `motor_v_max` (the plant's V_max). The one place this rule is written.
    pub fn resolved_v_max(&self, motor_v_max: f64) -> f64 {
        self.v_max.unwrap_or(motor_v_max)
    }

    /// The closed-loop poles: given, or from the specs.
    pub fn closed_loop_poles(&self) -> Result<[Complex<f64>; 4], ConfigError> {
        match self.poles {
            Some(p) => Ok(p),
            None => design::poles_from_specs(
                self.overshoot,
                self.settling_time,
                self.extra_poles,
                self.zeta_step,
            )
            .map_err(|e| ConfigError::new("poles", e.0)),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateFeedback {
    /// Gain row K (the closed loop is A - B K).
    pub k: [f64; 4],
    /// Saturation |u| <= v_max, V.
    pub v_max: f64,
}

impl StateFeedback {
    /// The controller a configuration describes, designed on `design` (K placed unless given;
    /// v_max from `motor_v_max` unless given).
    pub fn new(
        design: &Pendulum,
        config: &StateFeedbackConfig,
        motor_v_max: f64,
    ) -> Result<Self, ConfigError> {
        validate(config)?;
        let k = match config.K {
            Some(k) => k,
            None => {
                let poles = config.closed_loop_poles()?;
                design::state_feedback_gain(design, &poles)
                    .map_err(|e| ConfigError::new("poles", e.0))?
            }
        };
        Self::from_gain(k, config.resolved_v_max(motor_v_max))
    }

    /// A controller with this gain and saturation.
    pub fn from_gain(k: [f64; 4], v_max: f64) -> Result<Self, ConfigError> {
        if k.iter().any(|v| !v.is_finite()) {
            return Err(ConfigError::new("K", "must be finite"));
        }
        if !(v_max.is_finite() && v_max > 0.0) {
            return Err(ConfigError::new(
                "v_max",
                format!("must be finite and > 0, got {v_max}"),
            ));
        }
        Ok(Self { k, v_max })
    }

    /// Unsaturated voltage for reference r = [theta_ref, 0, 0, 0].
    #[inline]
    pub fn raw(&self, theta_ref: f64, x: &State) -> f64 {
        self.raw_wrapped(theta_ref, x[0], wrap_angle(-x[1]), x[2], x[3])
    }

    /// [`Self::raw`] from the state's parts, the pendulum's error `wrap_angle(-alpha)` given
    /// (the closed loop in lanes wraps a pack's angles together).
    #[inline(always)]
    pub fn raw_wrapped(
        &self,
        theta_ref: f64,
        theta: f64,
        alpha_error: f64,
        theta_dot: f64,
        alpha_dot: f64,
    ) -> f64 {
        let e = [theta_ref - theta, alpha_error, -theta_dot, -alpha_dot];
        self.k[0] * e[0] + self.k[1] * e[1] + self.k[2] * e[2] + self.k[3] * e[3]
    }

    /// `v` clamped to the saturation.
    #[inline]
    pub fn saturate(&self, v: f64) -> f64 {
        crate::control::swing_up::clamp(v, -self.v_max, self.v_max)
    }

    #[inline]
    pub fn voltage(&self, theta_ref: f64, x: &State) -> f64 {
        self.saturate(self.raw(theta_ref, x))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sign_wrap_and_saturation() {
        let f = StateFeedback::from_gain([-13.98, 293.8, -8.33, 31.38], 6.0).unwrap();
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
        assert!(StateFeedback::from_gain([f64::NAN, 0.0, 0.0, 0.0], 6.0).is_err());
    }

    #[test]
    fn designed_from_the_specs_or_given() {
        let m = Pendulum::paper();
        let f = StateFeedback::new(&m, &StateFeedbackConfig::default(), 6.0).unwrap();
        assert!((f.k[1] - 293.8).abs() < 0.1, "{:?}", f.k);
        let given = StateFeedbackConfig {
            K: Some([1.0, 2.0, 3.0, 4.0]),
            v_max: Some(3.0),
            ..Default::default()
        };
        let g = StateFeedback::new(&m, &given, 6.0).unwrap();
        assert_eq!((g.k, g.v_max), ([1.0, 2.0, 3.0, 4.0], 3.0));
        let bad = StateFeedbackConfig {
            overshoot: 1.5,
            ..Default::default()
        };
        assert_eq!(
            StateFeedback::new(&m, &bad, 6.0).unwrap_err().field,
            "overshoot"
        );
    }
}
