//! The configuration of an environment: timing, episode, start, reward weights,
//! termination, observation, sensor and autoreset ([`EnvConfig`], every field checked by the
//! crate's one schema), and the two tasks' defaults. The step that uses them is
//! [`crate::rl::vec_env`]'s.

use crate::plant::model::State;
use std::f64::consts::PI;

/// Longest observation delay, in control periods.
pub const MAX_DELAY: u32 = 64;

crate::choice! {
    /// What an observation holds, from the measured angles y = [y_θ, y_α] and the true rates.
    pub enum ObsKind {
        SinCos = "sincos": "[cos y_θ, sin y_θ, cos y_α, sin y_α, θ̇, α̇]",
        Angles = "angles": "[y_θ, wrap(y_α), θ̇, α̇] (wrap to (-π, π], 0 upright)",
        Measured = "measured": "[y_θ, wrap(y_α)]: the encoder angles only, as a rig gives them"
    }
}

crate::choice! {
    /// When an env whose episode ended starts the next one (gymnasium 1.x's autoreset modes).
    pub enum Autoreset {
        NextStep = "next_step": "at the next step: its action is ignored, reward 0, the new first observation",
        SameStep = "same_step": "within the step that ended it: the new first observation, the final one in final_obs",
        Disabled = "disabled": "never inside step (reset it yourself)"
    }
}

crate::config! {
    /// Weights of the reward r = upright (1 + cos α) / 2 + upright_linear (1 - |wrap(α)| / π)
    /// - voltage (u / V_max)^2 - arm_speed θ̇^2 - arm_travel (1 - cos θ) / 2, per control
    /// step, on the state the step reached. Defaults: the balance task's; the swing-up's are
    /// [`RewardConfig::swing_up`].
    pub struct RewardConfig {
        /// Weight of (1 + cos α) / 2: 1 upright, 0 hanging.
        upright: f64 = 1.0 => "", NonNegative;
        /// Weight of 1 - |wrap(α)| / π: 1 upright, 0 hanging, linear in the angle (so that any
        /// swing away from hanging pays at once, where the cosine's gain is quadratic).
        upright_linear: f64 = 0.0 => "", NonNegative;
        /// Weight of (u / V_max)^2, the squared voltage as a fraction of the limit.
        voltage: f64 = 0.05 => "", NonNegative;
        /// Weight of θ̇^2, the squared arm speed.
        arm_speed: f64 = 0.002 => "s^2/rad^2", NonNegative;
        /// Weight of (1 - cos θ) / 2: 0 at the arm's zero, 1 half a turn away (about θ^2 / 4
        /// near zero; whole turns score alike, as the observation shows them alike).
        arm_travel: f64 = 0.08 => "", NonNegative;
    }
}

impl RewardConfig {
    /// The swing-up task's weights: the linear upright term (doing nothing scores 0, any
    /// swing scores more) and light penalties (so that exploring is not worse than resting).
    pub fn swing_up() -> Self {
        Self {
            upright: 0.0,
            upright_linear: 1.0,
            voltage: 0.01,
            arm_speed: 0.0005,
            arm_travel: 0.1,
        }
    }
}

crate::choice! {
    /// What an action is.
    pub enum ActionKind {
        Volts = "volts": "the motor voltage, clamped to ±V_max",
        Normalized = "normalized": "a in [-1, 1] (clamped), applied as a V_max"
    }
}

crate::config! {
    /// One environment (all envs of a vector share it): timing, episode, start, reward,
    /// termination, observation, sensor and autoreset.
    pub struct EnvConfig {
        /// Control period: the action is held for dt.
        dt: f64 = 0.01 => "s", Range(1e-5, 1.0);
        /// RK4 substeps per control period.
        substeps: u32 = crate::plant::DEFAULT_SUBSTEPS => "", Range(1.0, 1000.0);
        /// Episode length in steps (5 s at the default dt): truncated after this many; absent:
        /// never (a wrapper such as gymnasium's TimeLimit ends the episode).
        max_episode_steps: Option<u32> = Some(500) => "", Range(1.0, 4294967295.0);
        /// What an action is: volts or normalized to [-1, 1].
        action: ActionKind = ActionKind::Volts => "", Any;
        /// Centre of the initial state [θ, α, θ̇, α̇] (α = 0 upright, π hanging).
        x0: State = State::new(0.0, PI, 0.0, 0.0) => "rad|rad|rad/s|rad/s", Any;
        /// Half-widths of the uniform spread around x0 drawn at each reset.
        x0_spread: [f64; 4] = [0.05; 4] => "rad|rad|rad/s|rad/s", NonNegative;
        /// Terminated when |α| (wrapped to (-π, π]) exceeds this; absent: never.
        alpha_limit: Option<f64> = None => "rad", Positive;
        /// Terminated when |θ| exceeds this (a rig's end stops or cable); absent: never.
        theta_limit: Option<f64> = None => "rad", Positive;
        /// The reward's weights.
        reward: RewardConfig = RewardConfig::default() => "", Any;
        /// What an observation holds.
        observation: ObsKind = ObsKind::SinCos => "", Any;
        /// Append the voltage applied over the last step (0 after a reset).
        last_action: bool = false => "", Any;
        /// Sensor latency: the observation carries the measurement of this many steps ago.
        obs_delay: u32 = 0 => "", Range(0.0, 64.0);
        /// Standard deviation of the white Gaussian noise on the measured [θ, α].
        noise_std: [f64; 2] = [0.0; 2] => "rad", NonNegative;
        /// Encoder resolution of the measured angles (applied before the noise); 0: exact.
        quantization: f64 = 0.0 => "rad", NonNegative;
        /// When an env whose episode ended is reset.
        autoreset: Autoreset = Autoreset::NextStep => "", Any;
        /// Caught when |α| (wrapped) first falls below this (the paper's hand-over angle).
        catch_angle: f64 = crate::control::swing_up::SwingUpConfig::default().catch_angle => "rad", Range(1e-9, PI);
        /// Lost when |α| (wrapped) exceeds this after the catch (the paper's criterion).
        lost_angle: f64 = crate::sim::metrics::LOST_ANGLE_DEG.to_radians() => "rad", Range(1e-9, PI);
        /// A success is held at least this long after the catch (and to the episode's end).
        hold_time: f64 = 1.0 => "s", NonNegative;
    }
}

impl EnvConfig {
    /// The swing-up task (the default): from hanging, no termination, 5 s episodes.
    pub fn swing_up() -> Self {
        Self {
            reward: RewardConfig::swing_up(),
            ..Self::default()
        }
    }

    /// The balance task: from near upright, terminated when |α| passes 0.35 rad (20 deg).
    pub fn balance() -> Self {
        Self {
            x0: State::zeros(),
            x0_spread: [0.1, 0.05, 0.05, 0.05],
            alpha_limit: Some(0.35),
            ..Self::default()
        }
    }

    /// The defaults of a task by name: "swing_up" or "balance".
    pub fn for_task(task: &str) -> Option<Self> {
        match task {
            "swing_up" => Some(Self::swing_up()),
            "balance" => Some(Self::balance()),
            _ => None,
        }
    }

    /// Steps per episode (u32::MAX: never truncated).
    pub fn episode_steps(&self) -> u32 {
        self.max_episode_steps.unwrap_or(u32::MAX)
    }

    /// Steps a success must be held after the catch.
    pub(crate) fn hold_steps(&self) -> u32 {
        (self.hold_time / self.dt).round().min(f64::from(u32::MAX)) as u32
    }

    /// Values of the measurement part of an observation.
    pub fn measurement_dim(&self) -> usize {
        match self.observation {
            ObsKind::SinCos => 6,
            ObsKind::Angles => 4,
            ObsKind::Measured => 2,
        }
    }

    /// Values of an observation.
    pub fn obs_dim(&self) -> usize {
        self.measurement_dim() + usize::from(self.last_action)
    }

    /// The sensor measures exactly (no noise, no quantization).
    pub(crate) fn exact_sensor(&self) -> bool {
        self.noise_std == [0.0; 2] && self.quantization == 0.0
    }
}
