//! The paper's diagrams composed from the blocks and stepped wholly in Rust: plant, sensor,
//! estimator, reference generator, state feedback and the swing-up switch, one call for a
//! whole scenario, every signal recorded.
//!
//! One control tick k at t = k dt:
//!   y_k = sensor(x_k); the estimator moves to t_k with y_k (see `blocks::estimator`);
//!   the controller sees x_hat_k (or x_k, or y_k with true velocities: `Feedback`);
//!   r_k = reference(seen); u_k = controller(r_k, seen) (+ input pulses), held over the step;
//!   row k is recorded; the plant advances x_k -> x_{k+1}.

use crate::blocks::estimator::{Ekf, EkfConfig, Estimator, LinearObserver, NonlinearObserver};
use crate::blocks::{
    Mode, ReferenceConfig, ReferenceGenerator, Sensor, SensorConfig, StateFeedback, SwingUp,
    SwingUpConfig,
};
use crate::model::{Mat4, Pendulum, State};
use crate::plant::{check_dt, Plant};
use crate::rng::Rng;
use nalgebra::{Complex, SMatrix};

/// What the controller (and the reference generator) see.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feedback {
    /// The true plant state (ideal full-state feedback).
    TrueState,
    /// Measured angles y with the true velocities (the paper's Fig. 6 noise test).
    Measured,
    /// The estimator's output.
    Estimate,
}

#[derive(Debug, Clone, PartialEq)]
pub enum EstimatorConfig {
    Linear {
        a: Mat4,
        b: State,
        l: SMatrix<f64, 4, 2>,
    },
    Nonlinear {
        poles: [Complex<f64>; 4],
    },
    Ekf(EkfConfig),
}

/// An input pulse added to the plant voltage: `amplitude` V over [start, start + duration).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pulse {
    pub start: f64,
    pub duration: f64,
    pub amplitude: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct LoopConfig {
    pub dt: f64,
    pub steps: usize,
    pub plant_substeps: u32,
    pub x0: State,
    pub sensor: SensorConfig,
    pub estimator: Option<EstimatorConfig>,
    pub estimator_x0: State,
    pub estimator_substeps: u32,
    pub feedback: Feedback,
    /// State feedback; None runs open loop (only the pulses drive the plant).
    pub controller: Option<StateFeedback>,
    pub swing_up: Option<SwingUpConfig>,
    pub reference: ReferenceConfig,
    pub pulses: Vec<Pulse>,
}

impl LoopConfig {
    /// A balance-and-track loop with the given gain and everything else at the paper's values.
    pub fn tracking(k: [f64; 4], seconds: f64) -> Self {
        Self {
            dt: 1e-3,
            steps: (seconds / 1e-3).round() as usize,
            plant_substeps: 2,
            x0: State::zeros(),
            sensor: SensorConfig::default(),
            estimator: None,
            estimator_x0: State::zeros(),
            estimator_substeps: 1,
            feedback: Feedback::TrueState,
            controller: Some(StateFeedback { k, v_max: 6.0 }),
            swing_up: None,
            reference: ReferenceConfig::default(),
            pulses: Vec::new(),
        }
    }
}

/// Column names of a record row, in order.
pub const COLUMNS: [&str; 15] = [
    "t",
    "theta",
    "alpha",
    "theta_dot",
    "alpha_dot",
    "u",
    "theta_ref",
    "theta_hat",
    "alpha_hat",
    "theta_dot_hat",
    "alpha_dot_hat",
    "y_theta",
    "y_alpha",
    "mode",
    "waypoint",
];
pub const NCOL: usize = COLUMNS.len();

/// What a run produced.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LoopResult {
    /// Row-major, NCOL values a step.
    pub rows: Vec<f64>,
    pub steps: usize,
    /// Why the run stopped early, if it did (the rows up to then are kept).
    pub error: Option<String>,
    /// Estimator steps that reported a recoverable problem (e.g. a failed pole placement).
    pub estimator_warnings: u64,
    pub reference_finished: bool,
}

/// The composed loop; construct once, `run` many times (it resets itself).
#[derive(Debug, Clone)]
pub struct ClosedLoop {
    pub config: LoopConfig,
    plant: Plant,
    sensor: Sensor,
    estimator: Option<Estimator>,
    reference: ReferenceGenerator,
    swing_up: Option<SwingUp>,
    /// Ticks done since the last reset.
    k: usize,
    reference_running: bool,
    warnings: u64,
}

impl ClosedLoop {
    pub fn new(model: Pendulum, config: LoopConfig) -> Result<Self, String> {
        check_dt(config.dt).map_err(|e| format!("dt: {e}"))?;
        if config.x0.iter().any(|v| !v.is_finite())
            || config.estimator_x0.iter().any(|v| !v.is_finite())
        {
            return Err("x0 and estimator x0 must be finite".into());
        }
        if config.plant_substeps == 0 || config.estimator_substeps == 0 {
            return Err("substeps must be >= 1".into());
        }
        for p in &config.pulses {
            if !(p.start.is_finite()
                && p.duration.is_finite()
                && p.duration >= 0.0
                && p.amplitude.is_finite())
            {
                return Err("input pulses must be finite with duration >= 0".into());
            }
        }
        if let Some(c) = &config.controller {
            StateFeedback::new(c.k, c.v_max)?;
        }
        if config.feedback == Feedback::Estimate && config.estimator.is_none() {
            return Err("feedback = estimate needs an estimator".into());
        }
        let x_hat0 = config.estimator_x0;
        let sub = config.estimator_substeps;
        let estimator = match &config.estimator {
            None => None,
            Some(EstimatorConfig::Linear { a, b, l }) => Some(Estimator::Linear(
                LinearObserver::new(*a, *b, *l, x_hat0).map_err(|e| e.to_string())?,
            )),
            Some(EstimatorConfig::Nonlinear { poles }) => Some(Estimator::Nonlinear(
                NonlinearObserver::new(model, *poles, x_hat0, sub).map_err(|e| e.to_string())?,
            )),
            Some(EstimatorConfig::Ekf(c)) => Some(Estimator::Ekf(
                Ekf::new(model, *c, x_hat0, sub).map_err(|e| e.to_string())?,
            )),
        };
        let swing_up = match &config.swing_up {
            Some(c) => Some(SwingUp::new(&model, *c)?),
            None => None,
        };
        Ok(Self {
            plant: Plant::new(model, config.x0, config.plant_substeps),
            sensor: Sensor::new(config.sensor)?,
            estimator,
            reference: ReferenceGenerator::new(config.reference.clone())?,
            reference_running: swing_up.is_none(),
            swing_up,
            config,
            k: 0,
            warnings: 0,
        })
    }

    /// Back to the initial state (the loop's own x0 and estimator x0), at tick 0.
    pub fn reset(&mut self) {
        self.plant.reset(self.config.x0);
        self.sensor.reset();
        if let Some(e) = &mut self.estimator {
            e.reset(self.config.estimator_x0);
        }
        self.reference.reset(0.0);
        if let Some(s) = &mut self.swing_up {
            s.reset();
        }
        self.k = 0;
        // The reference starts when balancing starts (at once without a swing-up).
        self.reference_running = self.swing_up.is_none();
        self.warnings = 0;
    }

    /// Slots in [`ClosedLoop::save_state`].
    pub const STATE_SLOTS: usize =
        5 + Rng::SLOTS + Estimator::SLOTS + ReferenceGenerator::SLOTS + 4;

    /// Everything that evolves, as exactly representable numbers (for checkpoints, e.g. FMU
    /// state slots): plant state and time, sensor generator, estimator, reference, swing-up
    /// mode, tick count, whether the reference runs, estimator warnings. `load_state` on a
    /// loop of the same configuration continues bit for bit.
    pub fn save_state(&self) -> [f64; Self::STATE_SLOTS] {
        let mut s = [0.0; Self::STATE_SLOTS];
        s[..4].copy_from_slice(self.plant.state.as_slice());
        s[4] = self.plant.t;
        let mut i = 5;
        s[i..i + Rng::SLOTS].copy_from_slice(&self.sensor.rng().to_slots());
        i += Rng::SLOTS;
        if let Some(e) = &self.estimator {
            s[i..i + Estimator::SLOTS].copy_from_slice(&e.save());
        }
        i += Estimator::SLOTS;
        s[i..i + ReferenceGenerator::SLOTS].copy_from_slice(&self.reference.save());
        i += ReferenceGenerator::SLOTS;
        s[i] = self
            .swing_up
            .as_ref()
            .map_or(0.0, |w| w.mode() as u8 as f64);
        s[i + 1] = self.k as f64;
        s[i + 2] = f64::from(u8::from(self.reference_running));
        s[i + 3] = self.warnings as f64;
        s
    }

    pub fn load_state(&mut self, s: &[f64; Self::STATE_SLOTS]) {
        self.plant.state = State::from_column_slice(&s[..4]);
        self.plant.t = s[4];
        let mut i = 5;
        self.sensor.set_rng(Rng::from_slots(
            s[i..i + Rng::SLOTS].try_into().expect("slot count"),
        ));
        i += Rng::SLOTS;
        if let Some(e) = &mut self.estimator {
            e.load(s[i..i + Estimator::SLOTS].try_into().expect("slot count"));
        }
        i += Estimator::SLOTS;
        self.reference.load(
            s[i..i + ReferenceGenerator::SLOTS]
                .try_into()
                .expect("slot count"),
        );
        i += ReferenceGenerator::SLOTS;
        if let Some(w) = &mut self.swing_up {
            w.set_mode(if s[i] != 0.0 {
                Mode::Balance
            } else {
                Mode::SwingUp
            });
        }
        self.k = s[i + 1].max(0.0) as usize;
        self.reference_running = s[i + 2] != 0.0;
        self.warnings = s[i + 3].max(0.0) as u64;
    }

    /// The plant's state now.
    pub fn state(&self) -> State {
        self.plant.state
    }

    /// Ticks done since the reset.
    pub fn ticks(&self) -> usize {
        self.k
    }

    /// Estimator steps that reported a recoverable problem since the reset.
    pub fn estimator_warnings(&self) -> u64 {
        self.warnings
    }

    pub fn reference_finished(&self) -> bool {
        self.reference.output().finished
    }

    fn pulse_input(&self, t: f64) -> f64 {
        // Half a step of slack so that pulse edges land on ticks despite rounding in t.
        let eps = 0.5 * self.config.dt;
        self.config
            .pulses
            .iter()
            .filter(|p| t + eps >= p.start && t + eps < p.start + p.duration)
            .map(|p| p.amplitude)
            .sum()
    }

    /// Runs the whole scenario from the initial state.
    pub fn run(&mut self) -> LoopResult {
        let mut out = LoopResult::default();
        // The recording is reserved up front: a run too long for memory is an error, not an
        // abort of the host process.
        let mut rows: Vec<f64> = Vec::new();
        let want = self.config.steps.checked_mul(NCOL);
        if want.is_none_or(|n| rows.try_reserve_exact(n).is_err()) {
            out.error = Some(format!(
                "cannot allocate the recording of {} steps ({} values each)",
                self.config.steps, NCOL
            ));
            return out;
        }
        self.run_with(|row| rows.extend_from_slice(row), &mut out);
        out.rows = rows;
        out
    }

    /// Runs the scenario from the start, handing each record row to `sink` (no allocation in
    /// the loop); stops at the first error, keeping the rows so far.
    pub fn run_with<F: FnMut(&[f64; NCOL])>(&mut self, mut sink: F, out: &mut LoopResult) {
        self.reset();
        for _ in 0..self.config.steps {
            match self.tick() {
                Ok(row) => {
                    sink(&row);
                    out.steps = self.k;
                }
                Err((row, e)) => {
                    if let Some(row) = row {
                        sink(&row);
                        out.steps = self.k + 1;
                    }
                    out.error = Some(e);
                    break;
                }
            }
        }
        out.estimator_warnings = self.warnings;
        out.reference_finished = self.reference_finished();
    }

    /// One control tick at t = k dt (see the module docs): returns the record row of this tick.
    /// On an error the loop does not advance; the row is returned when it was complete (the
    /// plant failed on its step) so that a recording keeps it.
    #[allow(clippy::type_complexity, clippy::result_large_err)]
    pub fn tick(&mut self) -> Result<[f64; NCOL], (Option<[f64; NCOL]>, String)> {
        let dt = self.config.dt;
        let t = self.k as f64 * dt;
        let x = self.plant.state;
        let y = self.sensor.measure(&x);
        if let Some(est) = &mut self.estimator {
            match est.update(&y, dt) {
                Ok(()) => {}
                Err(crate::blocks::EstimatorError::Place(_)) => self.warnings += 1,
                Err(e) => return Err((None, format!("estimator at t = {t}: {e}"))),
            }
        }
        let x_hat = self.estimator.as_ref().map(|e| e.estimate());
        let seen = match self.config.feedback {
            Feedback::TrueState => x,
            Feedback::Measured => State::new(y[0], y[1], x[2], x[3]),
            Feedback::Estimate => x_hat.unwrap_or(x),
        };
        let mut mode = Mode::Balance;
        let mut u = 0.0;
        let mut theta_ref = f64::NAN;
        let mut waypoint = f64::NAN;
        if let Some(fb) = self.config.controller {
            if let Some(s) = &mut self.swing_up {
                // Decide the mode first; the reference starts on the first catch, from the arm
                // angle of that moment (no step at the hand-over) in the arm's current turn.
                mode = s.update_mode(&seen);
                if mode == Mode::Balance && !self.reference_running {
                    self.reference_running = true;
                    self.reference.reset_near(seen[0]);
                }
            }
            let r = if self.reference_running {
                let r = self.reference.step(&seen, dt);
                waypoint = r.index as f64;
                r.theta_ref
            } else {
                seen[0]
            };
            theta_ref = r;
            let v_bal = fb.voltage(r, &seen);
            u = match &self.swing_up {
                Some(s) => s.output(&seen, v_bal),
                None => v_bal,
            };
        }
        u += self.pulse_input(t);
        let xh = x_hat.unwrap_or(State::repeat(f64::NAN));
        let row = [
            t,
            x[0],
            x[1],
            x[2],
            x[3],
            u,
            theta_ref,
            xh[0],
            xh[1],
            xh[2],
            xh[3],
            y[0],
            y[1],
            mode as u8 as f64,
            waypoint,
        ];
        if let Err(e) = self.plant.step(u, dt) {
            return Err((Some(row), format!("plant at t = {t}: {e}")));
        }
        if let Some(est) = &mut self.estimator {
            est.set_input(u);
        }
        self.k += 1;
        Ok(row)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const K: [f64; 4] = [-13.98, 293.8, -8.33, 31.38];

    #[test]
    fn tracking_reaches_all_waypoints() {
        let mut cl = ClosedLoop::new(Pendulum::paper(), LoopConfig::tracking(K, 30.0)).unwrap();
        let r = cl.run();
        assert!(r.error.is_none());
        assert!(r.reference_finished, "all waypoints reached");
        let max_alpha = r
            .rows
            .chunks(NCOL)
            .map(|row| row[2].abs())
            .fold(0.0, f64::max);
        let max_u = r
            .rows
            .chunks(NCOL)
            .map(|row| row[5].abs())
            .fold(0.0, f64::max);
        assert!(
            max_alpha < 15f64.to_radians() && max_u < 6.0,
            "{max_alpha} {max_u}"
        );
    }

    #[test]
    fn saved_state_continues_bit_for_bit() {
        let mut cfg = LoopConfig::tracking(K, 1.0);
        cfg.sensor.noise_std = [0.01, 0.01];
        cfg.feedback = Feedback::Measured;
        let mut a = ClosedLoop::new(Pendulum::paper(), cfg).unwrap();
        let mut b = a.clone();
        for _ in 0..300 {
            a.tick().unwrap();
        }
        b.load_state(&a.save_state());
        for _ in 0..300 {
            assert_eq!(
                a.tick().unwrap().map(f64::to_bits),
                b.tick().unwrap().map(f64::to_bits)
            );
        }
    }

    #[test]
    fn a_recording_too_large_for_memory_is_an_error() {
        let mut cfg = LoopConfig::tracking(K, 1.0);
        cfg.steps = usize::MAX / 4;
        let r = ClosedLoop::new(Pendulum::paper(), cfg).unwrap().run();
        assert_eq!(r.steps, 0);
        assert!(r.error.unwrap().contains("cannot allocate"));
    }

    #[test]
    fn runs_are_repeatable() {
        let mut cfg = LoopConfig::tracking(K, 2.0);
        cfg.sensor.noise_std = [0.01, 0.01];
        cfg.feedback = Feedback::Measured;
        let mut cl = ClosedLoop::new(Pendulum::paper(), cfg).unwrap();
        let bits = |r: LoopResult| r.rows.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let first = bits(cl.run());
        assert!(first == bits(cl.run()), "two runs differ");
    }
}
