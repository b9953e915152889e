//! Energy swing-up (Eq. 38-43, with the sign corrected) and the switch to state feedback
//! (Eq. 44) made to hold the catch.
//!
//! The energy law, with E the pendulum energy in the pivot frame and E_r = (1/2) m_p g L_p:
//!   a = sat_{u_max}( mu (E_r - E) sign(alpha_dot cos alpha) )      (pivot acceleration)
//!   V = R_m J_r a / (eta_g eta_m K_g k_t L_r) + K_g k_m theta_dot  (Eq. 43), saturated.
//! The paper prints (E - E_r), which drains energy.
//!
//! What the paper's switch lacks, and why each addition is here:
//! - **Energy gate**: hand over only when |E - E_r| < `catch_energy_tol` E_r. A pendulum that
//!   arrives at 10 deg with much more energy than upright needs a large alpha_dot to be
//!   stopped, which the saturated (+-6 V) state feedback cannot deliver; it falls over again.
//! - **Arm-speed gate**: ... and only when |theta_dot| < `catch_max_arm_speed`. After a swing-up
//!   driven by a still-converging estimate the arm can be spinning at 10 rad/s; the state
//!   feedback then spends its whole +-6 V on the arm and drops the pendulum.
//! - **Hysteresis**: once balancing, go back to the swing-up only past `release_angle`, not
//!   at the catch angle, so that the feedback's first, saturated correction is not cut off
//!   and the two laws do not chatter at the boundary.

use crate::config::{validate, ConfigError};
use crate::plant::model::{wrap_angle, Pendulum, State};
use crate::simd::trig::sin_cos;
use std::hint::select_unpredictable;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    SwingUp = 0,
    Balance = 1,
}

fn check_switch(c: &SwingUpConfig) -> Result<(), ConfigError> {
    if !c.paper_switch && c.release_angle < c.catch_angle {
        return Err(ConfigError::new(
            "release_angle",
            format!(
                "must be >= catch_angle ({}), got {}",
                c.catch_angle, c.release_angle
            ),
        ));
    }
    Ok(())
}

crate::config! {
    /// The energy swing-up law (Eq. 38-43, sign corrected) and its switch to the balance
    /// controller (Eq. 44, with the energy and arm-speed gates and the hysteresis).
    #[cross_check(check_switch)]
    pub struct SwingUpConfig {
        /// Energy gain mu of a = sat(mu (E_r - E) sign(alpha_dot cos alpha)); found by a
        /// (mu, u_max) scan: catches within ~2.5 s from hanging under +-6 V.
        mu: f64 = 1000.0 => "m/(s^2 J)", Positive;
        /// Pivot acceleration limit.
        u_max: f64 = 6.0 => "m/s^2", Positive;
        /// Voltage limit of both laws; absent: the balance controller's saturation.
        v_max: Option<f64> = None => "V", Positive;
        /// Hand over to the balance controller when |alpha| is below this (paper: 10 deg).
        catch_angle: f64 = 10f64.to_radians() => "rad", Range(1e-9, std::f64::consts::PI);
        /// ... and |E - E_r| / E_r below this.
        catch_energy_tol: f64 = 0.1 => "", Positive;
        /// ... and |theta_dot| below this.
        catch_max_arm_speed: f64 = 4.0 => "rad/s", Positive;
        /// Back to swing-up when |alpha| exceeds this (>= catch_angle).
        release_angle: f64 = 30f64.to_radians() => "rad", Range(1e-9, std::f64::consts::PI);
        /// The paper's bare switch instead: no energy or arm-speed gate, release at the catch
        /// angle (the three fields above are ignored).
        paper_switch: bool = false => "", Any;
    }
}

/// `x` clamped to [lo, hi] as `f64::clamp` does it (NaN stays NaN), without its assertion on
/// the bounds (valid by construction here), so that a loop over lanes vectorizes.
#[inline(always)]
pub(crate) fn clamp(x: f64, lo: f64, hi: f64) -> f64 {
    // Selects, not branches (see `select_unpredictable`): both sides are cheap.
    select_unpredictable(x < lo, lo, select_unpredictable(x > hi, hi, x))
}

/// The law's numbers, fixed once the law is built: every method is a pure function of them
/// and the state the law sees, so the scalar [`SwingUp`] and the closed loop in lanes (one
/// `SwingLaw` per lane) run the same statements. `cos_alpha` is `cos(x[1])` of that state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SwingLaw {
    /// The voltage limit in use (the config's, or the balance controller's).
    pub v_max: f64,
    /// The switch's thresholds with the paper's switch applied.
    pub catch_angle: f64,
    pub energy_tol: f64,
    pub arm_speed: f64,
    pub release: f64,
    /// Gain mu and acceleration limit u_max of the energy law.
    pub mu: f64,
    pub u_max: f64,
    /// Pendulum inertia about its pivot (Eq. 38's J_p, which must be the pivot inertia).
    pub j_pivot: f64,
    /// E_r = (1/2) m_p g L_p.
    pub e_ref: f64,
    /// R_m J_r / (eta_g eta_m K_g k_t L_r): volts per m/s^2 of pivot acceleration.
    pub volts_per_accel: f64,
    /// K_g k_m: back-EMF compensation, V per rad/s.
    pub back_emf: f64,
}

impl SwingLaw {
    /// Numbers in [`Self::to_array`].
    pub const N: usize = 11;

    /// The numbers in field order.
    pub fn to_array(&self) -> [f64; Self::N] {
        [
            self.v_max,
            self.catch_angle,
            self.energy_tol,
            self.arm_speed,
            self.release,
            self.mu,
            self.u_max,
            self.j_pivot,
            self.e_ref,
            self.volts_per_accel,
            self.back_emf,
        ]
    }

    /// The inverse of [`Self::to_array`].
    #[inline(always)]
    pub fn from_array(v: &[f64; Self::N]) -> Self {
        Self {
            v_max: v[0],
            catch_angle: v[1],
            energy_tol: v[2],
            arm_speed: v[3],
            release: v[4],
            mu: v[5],
            u_max: v[6],
            j_pivot: v[7],
            e_ref: v[8],
            volts_per_accel: v[9],
            back_emf: v[10],
        }
    }

    /// Pendulum energy in the pivot frame (Eq. 39), J.
    #[inline(always)]
    pub fn energy(&self, alpha_dot: f64, cos_alpha: f64) -> f64 {
        0.5 * self.j_pivot * alpha_dot * alpha_dot + self.e_ref * cos_alpha
    }

    /// Pivot acceleration of the energy law, m/s^2.
    #[inline(always)]
    pub fn acceleration(&self, alpha_dot: f64, cos_alpha: f64) -> f64 {
        let s = alpha_dot * cos_alpha;
        let sign = select_unpredictable(s > 0.0, 1.0, select_unpredictable(s < 0.0, -1.0, 0.0));
        let a = self.mu * (self.e_ref - self.energy(alpha_dot, cos_alpha)) * sign;
        clamp(a, -self.u_max, self.u_max)
    }

    /// Eq. 43 voltage of the energy law, saturated.
    #[inline(always)]
    pub fn swing_voltage(&self, theta_dot: f64, alpha_dot: f64, cos_alpha: f64) -> f64 {
        let v = self.volts_per_accel * self.acceleration(alpha_dot, cos_alpha)
            + self.back_emf * theta_dot;
        clamp(v, -self.v_max, self.v_max)
    }

    /// The switch of Eq. 44 with the energy gate and hysteresis: balancing after this tick,
    /// from balancing before it, |wrap(alpha)| and the rest of the seen state.
    #[inline(always)]
    pub fn balancing_next(
        &self,
        balancing: bool,
        alpha_abs: f64,
        theta_dot: f64,
        alpha_dot: f64,
        cos_alpha: f64,
    ) -> bool {
        let held = !(alpha_abs > self.release);
        let energy_ok =
            ((self.energy(alpha_dot, cos_alpha) - self.e_ref) / self.e_ref).abs() < self.energy_tol;
        let caught =
            (alpha_abs < self.catch_angle) & energy_ok & (theta_dot.abs() < self.arm_speed);
        select_unpredictable(balancing, held, caught)
    }

    /// The voltage of the mode: the energy law, or `balance_voltage` (saturated).
    #[inline(always)]
    pub fn output(
        &self,
        balancing: bool,
        theta_dot: f64,
        alpha_dot: f64,
        cos_alpha: f64,
        balance_voltage: f64,
    ) -> f64 {
        select_unpredictable(
            balancing,
            clamp(balance_voltage, -self.v_max, self.v_max),
            self.swing_voltage(theta_dot, alpha_dot, cos_alpha),
        )
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct SwingUp {
    pub config: SwingUpConfig,
    /// The law's numbers.
    pub law: SwingLaw,
    mode: Mode,
}

impl SwingUp {
    /// The law on `model` (its energy and motor constants); `balance_v_max` is the limit when
    /// the config gives none.
    pub fn new(
        model: &Pendulum,
        config: SwingUpConfig,
        balance_v_max: f64,
    ) -> Result<Self, ConfigError> {
        validate(&config)?;
        let v_max = config.v_max.unwrap_or(balance_v_max);
        if !(v_max.is_finite() && v_max > 0.0) {
            return Err(ConfigError::new(
                "v_max",
                format!("must be > 0, got {v_max}"),
            ));
        }
        let p = model.params();
        let paper = config.paper_switch;
        let law = SwingLaw {
            v_max,
            catch_angle: config.catch_angle,
            energy_tol: if paper {
                f64::INFINITY
            } else {
                config.catch_energy_tol
            },
            arm_speed: if paper {
                f64::INFINITY
            } else {
                config.catch_max_arm_speed
            },
            release: if paper {
                config.catch_angle
            } else {
                config.release_angle
            },
            mu: config.mu,
            u_max: config.u_max,
            j_pivot: model.pendulum_pivot_inertia(),
            e_ref: model.gravity_torque(),
            volts_per_accel: p.R_m * p.J_r / (p.eta_g * p.eta_m * p.K_g * p.k_t * p.L_r),
            back_emf: p.K_g * p.k_m,
        };
        Ok(Self {
            config,
            law,
            mode: Mode::SwingUp,
        })
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn reset(&mut self) {
        self.mode = Mode::SwingUp;
    }

    /// Sets the switch's mode (its only evolving state), e.g. when restoring a checkpoint.
    pub fn set_mode(&mut self, mode: Mode) {
        self.mode = mode;
    }

    /// Pendulum energy in the pivot frame (Eq. 39), J.
    pub fn energy(&self, x: &State) -> f64 {
        self.law.energy(x[3], sin_cos(x[1]).1)
    }

    /// Pivot acceleration of the energy law, m/s^2.
    pub fn acceleration(&self, x: &State) -> f64 {
        self.law.acceleration(x[3], sin_cos(x[1]).1)
    }

    /// Eq. 43 voltage of the energy law, saturated.
    pub fn swing_voltage(&self, x: &State) -> f64 {
        self.law.swing_voltage(x[2], x[3], sin_cos(x[1]).1)
    }

    /// Updates the mode (the switch of Eq. 44 with the energy gate and hysteresis).
    pub fn update_mode(&mut self, x: &State) -> Mode {
        let alpha = wrap_angle(x[1]).abs();
        let balancing = self.law.balancing_next(
            self.mode == Mode::Balance,
            alpha,
            x[2],
            x[3],
            sin_cos(x[1]).1,
        );
        self.mode = if balancing {
            Mode::Balance
        } else {
            Mode::SwingUp
        };
        self.mode
    }

    /// The voltage of the current mode: the energy law, or `balance_voltage` (saturated).
    pub fn output(&self, x: &State, balance_voltage: f64) -> f64 {
        self.law.output(
            self.mode == Mode::Balance,
            x[2],
            x[3],
            sin_cos(x[1]).1,
            balance_voltage,
        )
    }

    /// `update_mode` then `output`.
    pub fn step(&mut self, x: &State, balance_voltage: f64) -> (f64, Mode) {
        let mode = self.update_mode(x);
        (self.output(x, balance_voltage), mode)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::scalar::Plant;

    #[test]
    fn corrected_sign_pumps_energy_in_and_papers_sign_drains_it() {
        let m = Pendulum::paper();
        let s = SwingUp::new(
            &m,
            SwingUpConfig {
                u_max: 2.0,
                ..Default::default()
            },
            6.0,
        )
        .unwrap();
        let dt = 1e-3;
        let run = |flip: f64| {
            let mut plant = Plant::new(m, State::new(0.0, std::f64::consts::PI - 0.3, 0.0, 0.0), 2);
            let e0 = s.energy(&plant.state);
            for _ in 0..1500 {
                let x = plant.state;
                let v = s.law.volts_per_accel * flip * s.acceleration(&x) + s.law.back_emf * x[2];
                plant.step(v.clamp(-6.0, 6.0), dt).unwrap();
            }
            s.energy(&plant.state) - e0
        };
        assert!(run(1.0) > 0.02, "corrected law must add energy");
        assert!(run(-1.0) < 0.0, "the paper's sign removes energy");
    }

    #[test]
    fn switch_gates_on_energy_and_has_hysteresis() {
        let m = Pendulum::paper();
        let mut s = SwingUp::new(&m, SwingUpConfig::default(), 6.0).unwrap();
        // Near upright but far too fast: stays in swing-up.
        assert_eq!(
            s.step(&State::new(0.0, 0.1, 0.0, 20.0), 1.0).1,
            Mode::SwingUp
        );
        // Near upright with about the upright energy: catches and uses the balance voltage.
        assert_eq!(
            s.step(&State::new(0.0, 0.1, 0.0, 0.1), 1.5),
            (1.5, Mode::Balance)
        );
        // Between catch and release angles: keeps balancing.
        assert_eq!(
            s.step(&State::new(0.0, 0.4, 0.0, 0.0), 9.0),
            (6.0, Mode::Balance)
        );
        assert_eq!(
            s.step(&State::new(0.0, 0.6, 0.0, 0.0), 0.0).1,
            Mode::SwingUp
        );
        // The paper's switch releases at the catch angle.
        let paper = SwingUpConfig {
            paper_switch: true,
            ..Default::default()
        };
        let mut p = SwingUp::new(&m, paper, 6.0).unwrap();
        assert_eq!(
            p.step(&State::new(0.0, 0.1, 0.0, 20.0), 0.0).1,
            Mode::Balance
        );
        assert_eq!(
            p.step(&State::new(0.0, 0.2, 0.0, 0.0), 0.0).1,
            Mode::SwingUp
        );
    }
}
