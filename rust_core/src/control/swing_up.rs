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

#[derive(Debug, Clone, PartialEq)]
pub struct SwingUp {
    pub config: SwingUpConfig,
    /// The voltage limit in use (the config's, or the balance controller's).
    v_max: f64,
    /// The switch's thresholds with the paper's switch applied.
    energy_tol: f64,
    arm_speed: f64,
    release: f64,
    /// Pendulum inertia about its pivot (Eq. 38's J_p, which must be the pivot inertia).
    j_pivot: f64,
    /// E_r = (1/2) m_p g L_p.
    e_ref: f64,
    /// R_m J_r / (eta_g eta_m K_g k_t L_r): volts per m/s^2 of pivot acceleration.
    volts_per_accel: f64,
    /// K_g k_m: back-EMF compensation, V per rad/s.
    back_emf: f64,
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
        Ok(Self {
            v_max,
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
            config,
            j_pivot: model.pendulum_pivot_inertia(),
            e_ref: model.gravity_torque(),
            volts_per_accel: p.R_m * p.J_r / (p.eta_g * p.eta_m * p.K_g * p.k_t * p.L_r),
            back_emf: p.K_g * p.k_m,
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
        0.5 * self.j_pivot * x[3] * x[3] + self.e_ref * sin_cos(x[1]).1
    }

    /// Pivot acceleration of the energy law, m/s^2.
    pub fn acceleration(&self, x: &State) -> f64 {
        let s = x[3] * sin_cos(x[1]).1;
        let sign = if s > 0.0 {
            1.0
        } else if s < 0.0 {
            -1.0
        } else {
            0.0
        };
        (self.config.mu * (self.e_ref - self.energy(x)) * sign)
            .clamp(-self.config.u_max, self.config.u_max)
    }

    /// Eq. 43 voltage of the energy law, saturated.
    pub fn swing_voltage(&self, x: &State) -> f64 {
        (self.volts_per_accel * self.acceleration(x) + self.back_emf * x[2])
            .clamp(-self.v_max, self.v_max)
    }

    /// Updates the mode (the switch of Eq. 44 with the energy gate and hysteresis).
    pub fn update_mode(&mut self, x: &State) -> Mode {
        let alpha = wrap_angle(x[1]).abs();
        self.mode = match self.mode {
            Mode::SwingUp => {
                let energy_ok =
                    ((self.energy(x) - self.e_ref) / self.e_ref).abs() < self.energy_tol;
                if alpha < self.config.catch_angle && energy_ok && x[2].abs() < self.arm_speed {
                    Mode::Balance
                } else {
                    Mode::SwingUp
                }
            }
            Mode::Balance if alpha > self.release => Mode::SwingUp,
            Mode::Balance => Mode::Balance,
        };
        self.mode
    }

    /// The voltage of the current mode: the energy law, or `balance_voltage` (saturated).
    pub fn output(&self, x: &State, balance_voltage: f64) -> f64 {
        match self.mode {
            Mode::SwingUp => self.swing_voltage(x),
            Mode::Balance => balance_voltage.clamp(-self.v_max, self.v_max),
        }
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
                let v = s.volts_per_accel * flip * s.acceleration(&x) + s.back_emf * x[2];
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
