//! Reference generator: waypoints for theta, advanced by the hold rule of the authors'
//! model, with theta_ref smoothed by the first-order filter a / (s + a).

use crate::config::{validate, ConfigError};
use crate::plant::model::{wrap_angle, State};

crate::config! {
    /// The reference generator: arm-angle waypoints advanced by the hold rule of the authors'
    /// model, theta_ref smoothed by the filter a / (s + a).
    pub struct ReferenceConfig {
        /// Arm-angle waypoints, visited in order (the paper: 30, -60, 45, -30 deg).
        waypoints: Vec<f64> = [30.0, -60.0, 45.0, -30.0].map(f64::to_radians).to_vec()
            => "rad", Range(-crate::plant::model::ANGLE_MAX, crate::plant::model::ANGLE_MAX), len 1..=8;
        /// Arrived: |theta - waypoint| below this.
        position_tol: f64 = 3f64.to_radians() => "rad", Positive;
        /// ... and |alpha| below this.
        alpha_tol: f64 = 3f64.to_radians() => "rad", Positive;
        /// ... and |theta_dot|, |alpha_dot| below this.
        speed_tol: f64 = 0.1 => "rad/s", Positive;
        /// How long arrival must hold before the next waypoint.
        hold_time: f64 = 3.0 => "s", NonNegative;
        /// Pole a of the reference filter a / (s + a).
        filter_bandwidth: f64 = 5.0 => "rad/s", Positive;
    }
}

/// How far (in ticks of the current step) the held time may fall short of `hold_time` and
/// still complete the hold: far above the rounding of thousands of summed step sizes (about
/// 1e-9 of a tick for 3 s at 1 ms, and for a master's accumulated communication points), far
/// below a whole tick, so a hold that is not a whole number of ticks still waits for the
/// next one.
pub const HOLD_TOLERANCE_TICKS: f64 = 1e-3;

/// What the generator outputs at one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceOutput {
    /// Filtered arm reference, rad.
    pub theta_ref: f64,
    /// The current (unfiltered) waypoint, rad.
    pub waypoint: f64,
    pub index: usize,
    /// The last waypoint has been held for the hold time.
    pub finished: bool,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceGenerator {
    pub config: ReferenceConfig,
    index: usize,
    held: f64,
    filtered: f64,
    finished: bool,
    /// Added to every waypoint: a whole number of turns, so that after a swing-up that left the
    /// arm several turns away the waypoints are the nearest equivalent angles.
    offset: f64,
    /// (dt, exp(-filter_bandwidth dt)) of the last step: the same step size every tick.
    decay: (f64, f64),
}

impl ReferenceGenerator {
    pub fn new(config: ReferenceConfig) -> Result<Self, ConfigError> {
        validate(&config)?;
        Ok(Self {
            config,
            index: 0,
            held: 0.0,
            filtered: 0.0,
            finished: false,
            offset: 0.0,
            decay: (0.0, 1.0),
        })
    }

    /// Restarts at the first waypoint with the filter output at `theta_ref0`.
    pub fn reset(&mut self, theta_ref0: f64) {
        self.index = 0;
        self.held = 0.0;
        self.filtered = theta_ref0;
        self.finished = false;
        self.offset = 0.0;
    }

    /// Restarts from arm angle `theta` with the waypoints moved by the whole turns nearest to
    /// it (the arm angle is periodic; a caught pendulum should not be dragged back turns).
    pub fn reset_near(&mut self, theta: f64) {
        self.reset(theta);
        self.offset = std::f64::consts::TAU * (theta / std::f64::consts::TAU).round();
    }

    /// Slots in [`ReferenceGenerator::save`].
    pub const SLOTS: usize = 5;
    /// The slot of the `finished` flag.
    pub const FINISHED_SLOT: usize = 3;

    /// The evolving state [index, held time, filter output, finished, turn offset] (for
    /// checkpoints, e.g. FMU state slots); `load` restores it on a generator of the same
    /// configuration.
    pub fn save(&self) -> [f64; Self::SLOTS] {
        [
            self.index as f64,
            self.held,
            self.filtered,
            f64::from(u8::from(self.finished)),
            self.offset,
        ]
    }

    /// Why `s` is not a state this generator could have saved, if it is not (checked field
    /// by field, as [`ReferenceGenerator::save`] writes them; `load` trusts its input).
    pub fn check_saved(&self, s: &[f64; Self::SLOTS]) -> Result<(), String> {
        use crate::config::show;
        use crate::plant::model::ANGLE_MAX;
        let last = self.config.waypoints.len() - 1;
        let [index, held, filtered, finished, offset] = *s;
        if !(index >= 0.0 && index <= last as f64 && index.fract() == 0.0) {
            return Err(format!(
                "[0] (the waypoint index) must be a whole number in 0..={last}, got {}",
                show(index)
            ));
        }
        if !(held >= 0.0 && held.is_finite()) {
            return Err(format!(
                "[1] (the held time) must be finite and >= 0 s, got {}",
                show(held)
            ));
        }
        if !(filtered.abs() <= ANGLE_MAX) {
            return Err(format!(
                "[2] (the filter output) must be an angle within +-{ANGLE_MAX:e} rad, got {}",
                show(filtered)
            ));
        }
        if finished != 0.0 && finished != 1.0 {
            return Err(format!(
                "[3] (finished) must be 0 or 1, got {}",
                show(finished)
            ));
        }
        let turns = (offset / std::f64::consts::TAU).round();
        if !(offset.abs() <= ANGLE_MAX && offset == std::f64::consts::TAU * turns) {
            return Err(format!(
                "[4] (the turn offset) must be a whole number of turns (2 pi n) within \
                 +-{ANGLE_MAX:e} rad, got {}",
                show(offset)
            ));
        }
        Ok(())
    }

    pub fn load(&mut self, s: &[f64; Self::SLOTS]) {
        self.index = (s[0].max(0.0) as usize).min(self.config.waypoints.len() - 1);
        self.held = s[1];
        self.filtered = s[2];
        self.finished = s[3] != 0.0;
        self.offset = s[4];
    }

    pub fn index(&self) -> usize {
        self.index
    }

    pub fn output(&self) -> ReferenceOutput {
        ReferenceOutput {
            theta_ref: self.filtered,
            waypoint: self.config.waypoints[self.index] + self.offset,
            index: self.index,
            finished: self.finished,
        }
    }

    /// Output at this tick from the state the controller sees, then advances by `dt`.
    pub fn step(&mut self, x: &State, dt: f64) -> ReferenceOutput {
        let out = self.output();
        let c = &self.config;
        let at = arrived(
            x,
            wrap_angle(x[1]),
            out.waypoint,
            [c.position_tol, c.alpha_tol, c.speed_tol],
        );
        self.held = held_next(self.held, at, dt);
        if self.held >= hold_limit(c.hold_time, dt) {
            self.advance();
        }
        self.filtered = filtered_next(self.filtered, out.waypoint, self.decay(dt));
        out
    }

    /// The hold is complete: on to the next waypoint, or finished at the last.
    pub(crate) fn advance(&mut self) {
        if self.index + 1 < self.config.waypoints.len() {
            self.index += 1;
            self.held = 0.0;
        } else {
            self.finished = true;
        }
    }

    /// The filter's decay over a step of `dt`, exp(-a dt), computed once per step size.
    pub(crate) fn decay(&mut self, dt: f64) -> f64 {
        if dt != self.decay.0 {
            self.decay = (dt, (-self.config.filter_bandwidth * dt).exp());
        }
        self.decay.1
    }
}

/// Whether the seen state `x` (its pendulum angle wrapped: `alpha`) is at `waypoint` (the
/// hold rule's test), with `tol` = [position_tol, alpha_tol, speed_tol].
#[inline(always)]
pub(crate) fn arrived(x: &State, alpha: f64, waypoint: f64, tol: [f64; 3]) -> bool {
    ((x[0] - waypoint).abs() < tol[0])
        & (alpha.abs() < tol[1])
        & (x[2].abs() < tol[2])
        & (x[3].abs() < tol[2])
}

/// The held time after a tick of `dt`: it grows while arrived and restarts otherwise.
#[inline(always)]
pub(crate) fn held_next(held: f64, arrived: bool, dt: f64) -> f64 {
    std::hint::select_unpredictable(arrived, held + dt, 0.0)
}

/// The held time at which the hold completes. Whole ticks: the hold is complete at the first
/// tick whose held time reaches hold_time to within a fraction of this tick, so a sum of step
/// sizes that rounds a little low (a master's accumulated time) completes on the same tick as
/// exact steps.
#[inline(always)]
pub(crate) fn hold_limit(hold_time: f64, dt: f64) -> f64 {
    hold_time - HOLD_TOLERANCE_TICKS * dt
}

/// The filter's output after a step with the waypoint held: the exact discretization of
/// a / (s + a), `decay` = exp(-a dt).
#[inline(always)]
pub(crate) fn filtered_next(filtered: f64, waypoint: f64, decay: f64) -> f64 {
    waypoint + (filtered - waypoint) * decay
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn advances_only_after_hold_and_filters() {
        let mut g = ReferenceGenerator::new(ReferenceConfig::default()).unwrap();
        let wp = g.config.waypoints.clone();
        let dt = 1e-3;
        // Far away: never advances, filter approaches the waypoint with time constant 0.2 s.
        for _ in 0..1000 {
            g.step(&State::zeros(), dt);
        }
        assert_eq!(g.index(), 0);
        let want = wp[0] * (1.0 - (-5.0f64).exp());
        assert!((g.output().theta_ref - want).abs() < 1e-12);
        // At the waypoint and still: advances after exactly 3 s.
        let at = State::new(wp[0], 0.0, 0.0, 0.0);
        for _ in 0..2999 {
            g.step(&at, dt);
        }
        assert_eq!(g.index(), 0);
        g.step(&at, dt);
        assert_eq!(g.index(), 1);
        // A moving pendulum resets the hold.
        let moving = State::new(wp[1], 0.0, 0.0, 0.2);
        for _ in 0..5000 {
            g.step(&moving, dt);
        }
        assert_eq!(g.index(), 1);
    }

    /// The tick at which the first waypoint is left, holding still at it with steps `h(k)`.
    fn switch_tick(cfg: &ReferenceConfig, h: impl Fn(usize) -> f64) -> usize {
        let mut g = ReferenceGenerator::new(cfg.clone()).unwrap();
        let at = State::new(cfg.waypoints[0], 0.0, 0.0, 0.0);
        (0..100_000)
            .find(|&k| {
                g.step(&at, h(k));
                g.index() == 1
            })
            .unwrap()
    }

    #[test]
    fn the_hold_counts_ticks_whatever_the_rounding_of_the_step_sizes() {
        let cfg = ReferenceConfig::default();
        let exact = switch_tick(&cfg, |_| 1e-3);
        assert_eq!(exact, 2999, "3 s at 1 ms: the 3000th tick");
        // OMSimulator's 1 ms steps, each 4e-16 s short: 3000 of them sum to 2.9999999999987 s,
        // which the old rule (held >= hold_time - 1e-12) took one tick late.
        let short = 1e-3 - 4e-16;
        let sum: f64 = (0..3000).map(|_| short).sum();
        assert!(sum < 3.0 - 1e-12, "the steps sum low: {sum}");
        assert_eq!(switch_tick(&cfg, |_| short), exact);
        // Every step 1e-8 short (the relative error of a final clipped step): the same tick.
        assert_eq!(switch_tick(&cfg, |_| 1e-3 * (1.0 - 1e-8)), exact);
        // A hold that is not a whole number of ticks waits for the next whole tick.
        let odd = ReferenceConfig {
            hold_time: 2.5e-3,
            ..ReferenceConfig::default()
        };
        assert_eq!(switch_tick(&odd, |_| 1e-3), 2, "2.5 ms: the third tick");
        // A real shortfall (a tenth of a tick per step) is not rounded away.
        assert_eq!(switch_tick(&cfg, |_| 0.9e-3), 3333);
    }

    #[test]
    fn a_saved_state_is_checked_slot_by_slot() {
        let mut g = ReferenceGenerator::new(ReferenceConfig::default()).unwrap();
        g.reset_near(-20.1);
        for _ in 0..10 {
            g.step(&State::new(-20.0, 0.0, 0.0, 0.0), 1e-3);
        }
        assert_eq!(g.check_saved(&g.save()), Ok(()));
        let bad = |slot: usize, v: f64| {
            let mut s = g.save();
            s[slot] = v;
            g.check_saved(&s).unwrap_err()
        };
        for (slot, v) in [
            (0, -5.0),
            (0, 99.0),
            (0, 1.5),
            (1, -5.0),
            (2, f64::NAN),
            (3, 0.5),
        ] {
            assert!(bad(slot, v).starts_with(&format!("[{slot}]")), "{slot} {v}");
        }
        assert!(bad(4, 1.0).contains("whole number of turns"));
        assert!(bad(4, 1e300).contains("1e300"));
    }

    #[test]
    fn finishes_at_last_waypoint() {
        let cfg = ReferenceConfig {
            waypoints: vec![0.1],
            hold_time: 0.01,
            ..Default::default()
        };
        let mut g = ReferenceGenerator::new(cfg).unwrap();
        for _ in 0..20 {
            g.step(&State::new(0.1, 0.0, 0.0, 0.0), 1e-3);
        }
        assert!(g.output().finished);
        assert!(ReferenceGenerator::new(ReferenceConfig {
            waypoints: vec![],
            ..Default::default()
        })
        .is_err());
        g.reset_near(-20.1);
        assert!((g.output().waypoint - (0.1 - 6.0 * std::f64::consts::PI)).abs() < 1e-12);
        assert_eq!(g.output().theta_ref, -20.1);
    }
}
