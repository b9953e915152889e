//! The paper's diagrams composed from the blocks and stepped wholly in Rust: plant, sensor,
//! estimator, reference generator, state feedback and the swing-up switch, one call for a
//! whole scenario, every signal recorded.
//!
//! One control tick k at t = k dt, in this order (the Python blocks document the same order,
//! and a loop composed from them reproduces this one bit for bit):
//!
//! 1. `y = sensor.measure(x)`: the plant's state x_k measured (quantized, noisy);
//! 2. `estimator.update(y, dt)`: the estimate moves to t_k with u_{k-1} held and y
//!    interpolated linearly from y_{k-1} (see `blocks::estimator`); `x_hat = estimate()`;
//! 3. `seen` = x_k, or y with the true rates, or x_hat (`controller.feedback`);
//! 4. with a swing-up, `swing_up.update_mode(seen)`; on the first catch the reference starts
//!    from the arm angle of that moment in the arm's current turn (`reference.reset_near`);
//! 5. `r = reference.step(seen, dt)` once it runs (else the seen arm angle);
//! 6. `v = controller.voltage(r, seen)`; with a swing-up `u = swing_up.output(seen, v)`;
//!    then the input pulses are added, and with `plant.saturate` the sum is clamped to the
//!    plant's V_max (`Plant::applied`);
//! 7. row k is recorded; the plant advances x_k -> x_{k+1} with u held;
//!    `estimator.set_input(u)`.

use crate::config::{ConfigError, Valid};
use crate::control::estimator::{Estimator, EstimatorConfig, EstimatorKind};
use crate::control::feedback::StateFeedbackConfig;
use crate::control::{
    EstimatorError, Mode, ReferenceConfig, ReferenceGenerator, Sensor, SensorConfig, StateFeedback,
    SwingUp, SwingUpConfig,
};
use crate::plant::model::{Pendulum, State};
use crate::plant::scalar::{Plant, StepError};
use crate::rng::Rng;

crate::choice! {
    /// What the controller (and the reference generator) see.
    pub enum Feedback {
        TrueState = "true": "the true plant state (ideal full-state feedback)",
        Measured = "measured": "the measured angles y with the true rates (the paper's Fig. 6)",
        Estimate = "estimate": "the estimator's output"
    }
}

crate::config! {
    /// The plant: its initial state and integration.
    pub struct PlantConfig {
        /// Initial state [theta, alpha, theta_dot, alpha_dot] (alpha = 0 upright, pi hanging).
        x0: State = State::zeros() => "rad|rad|rad/s|rad/s", State;
        /// RK4 substeps per control step.
        substeps: u32 = crate::plant::DEFAULT_SUBSTEPS => "", Range(1.0, crate::plant::MAX_SUBSTEPS as f64);
        /// Clamp the input to the motor's limit V_max before it reaches the motor.
        saturate: bool = false => "", Any;
    }
}

crate::config! {
    /// The balance controller and what it sees.
    pub struct ControllerConfig {
        /// State feedback on; off runs open loop (only the input pulses drive the plant).
        enabled: bool = true => "", Any;
        /// What the controller and the reference generator see.
        feedback: Feedback = Feedback::TrueState => "", Any;
        /// The state-feedback law.
        law: StateFeedbackConfig = StateFeedbackConfig::default() => flatten;
    }
}

crate::config! {
    /// The energy swing-up in front of the balance controller.
    pub struct SwingUpStage {
        /// Swing up from hanging first, then hand over to the balance controller.
        enabled: bool = false => "", Any;
        /// The law and its switch.
        law: SwingUpConfig = SwingUpConfig::default() => flatten;
    }
}

crate::config! {
    /// A voltage pulse added to the plant input.
    pub struct Pulse {
        /// Start time.
        start: f64 = 0.0 => "s", Any;
        /// Length: the pulse covers [start, start + duration).
        duration: f64 = 0.0 => "s", NonNegative;
        /// Volts added to u.
        amplitude: f64 = 0.0 => "V", Range(-crate::plant::params::V_MAX_LIMIT, crate::plant::params::V_MAX_LIMIT);
    }
}

/// Longest run, in control ticks (28 h at 1 ms): a typo in `duration` is refused up front.
pub const MAX_STEPS: usize = 100_000_000;
/// Most RK4 substeps (plant and estimator together) a run may take (about a minute or two).
pub const MAX_WORK: f64 = 2e9;

/// round(duration / dt), the control periods of a run or an episode, checked to be at least
/// one and at most `max` (`what` names them in the message, e.g. "ticks per run").
pub fn control_steps(duration: f64, dt: f64, max: f64, what: &str) -> Result<f64, ConfigError> {
    let steps = (duration / dt).round();
    if steps < 1.0 {
        return Err(ConfigError::new(
            "duration",
            format!("must be at least one control period dt = {dt}, got {duration}"),
        ));
    }
    if steps > max {
        return Err(ConfigError::new(
            "duration",
            format!(
                "duration / dt = {steps:e} exceeds the cap of {max} {what} ({:.0} s at dt = {dt})",
                max * dt
            ),
        ));
    }
    Ok(steps)
}

fn check_loop(c: &LoopConfig) -> Result<(), ConfigError> {
    let steps = control_steps(c.duration, c.dt, MAX_STEPS as f64, "ticks per run")?;
    let est_sub = match c.estimator.kind {
        EstimatorKind::Nonlinear | EstimatorKind::Ekf => f64::from(c.estimator.substeps),
        _ => 0.0,
    };
    let work = steps * (f64::from(c.plant.substeps) + est_sub);
    if work > MAX_WORK {
        return Err(ConfigError::new(
            "duration",
            format!(
                "{steps:e} ticks x {} substeps = {work:e} integrator steps exceeds the cap of \
                 {MAX_WORK:e} per run; shorten the run or use fewer substeps",
                f64::from(c.plant.substeps) + est_sub
            ),
        ));
    }
    if c.controller.feedback == Feedback::Estimate && c.estimator.kind == EstimatorKind::None {
        return Err(ConfigError::new(
            "controller.feedback",
            "'estimate' needs an estimator (estimator.kind is 'none')",
        ));
    }
    Ok(())
}

crate::config! {
    /// One closed-loop experiment: the blocks of the paper's diagrams, how long it runs and
    /// at what control period.
    #[cross_check(check_loop)]
    pub struct LoopConfig {
        /// Control period: every block ticks once per dt, the input is held over it.
        dt: f64 = 1e-3 => "s", Range(1e-6, 1.0);
        /// Length of the run (duration / dt ticks, rounded).
        duration: f64 = 20.0 => "s", Positive;
        /// The plant.
        plant: PlantConfig = PlantConfig::default() => "", Any;
        /// The sensor.
        sensor: SensorConfig = SensorConfig::default() => "", Any;
        /// The balance controller.
        controller: ControllerConfig = ControllerConfig::default() => "", Any;
        /// The estimator.
        estimator: EstimatorConfig = EstimatorConfig::default() => "", Any;
        /// The reference generator.
        reference: ReferenceConfig = ReferenceConfig::default() => "", Any;
        /// The swing-up.
        swing_up: SwingUpStage = SwingUpStage::default() => "", Any;
        /// Voltage pulses added to the input (Fig. 3's open-loop test).
        pulses: Vec<Pulse> = Vec::new() => "", Any, len 0..=8;
    }
}

impl LoopConfig {
    /// Control ticks of a run.
    pub fn steps(&self) -> usize {
        (self.duration / self.dt).round().max(0.0) as usize
    }
}

/// The columns of a record row, in order: (name, unit, meaning). A value the run does not have
/// (no estimator, no reference yet) is NaN.
pub const COLUMN_INFO: [(&str, &str, &str); 16] = [
    ("t", "s", "Time of the tick"),
    ("theta", "rad", "Arm angle (plant state)"),
    ("alpha", "rad", "Pendulum angle, 0 upright (plant state)"),
    ("theta_dot", "rad/s", "Arm angular velocity (plant state)"),
    (
        "alpha_dot",
        "rad/s",
        "Pendulum angular velocity (plant state)",
    ),
    ("u", "V", "Plant input voltage held over [t, t + dt)"),
    (
        "theta_ref",
        "rad",
        "Arm reference used by the state feedback",
    ),
    ("theta_hat", "rad", "Estimated arm angle"),
    ("alpha_hat", "rad", "Estimated pendulum angle"),
    ("theta_dot_hat", "rad/s", "Estimated arm angular velocity"),
    (
        "alpha_dot_hat",
        "rad/s",
        "Estimated pendulum angular velocity",
    ),
    ("y_theta", "rad", "Measured arm angle"),
    ("y_alpha", "rad", "Measured pendulum angle"),
    ("mode", "", "0 swing-up, 1 balance"),
    ("waypoint", "", "Index of the current waypoint, from 0"),
    (
        "waypoint_theta",
        "rad",
        "The waypoint the reference approaches, turn offset included",
    ),
];

/// Column names of a record row, in order.
pub const COLUMNS: [&str; 16] = {
    let mut names = [""; 16];
    let mut i = 0;
    while i < 16 {
        names[i] = COLUMN_INFO[i].0;
        i += 1;
    }
    names
};
pub const NCOL: usize = COLUMNS.len();

/// Column indices of a record row.
pub mod col {
    pub const T: usize = 0;
    /// The state: 4 columns.
    pub const X: usize = 1;
    pub const U: usize = 5;
    pub const THETA_REF: usize = 6;
    /// The estimate: 4 columns.
    pub const X_HAT: usize = 7;
    /// The measurement: 2 columns.
    pub const Y: usize = 11;
    pub const MODE: usize = 13;
    /// Index of the current waypoint (NaN before the reference runs).
    pub const WAYPOINT: usize = 14;
    /// The waypoint the reference approaches, turn offset included (NaN before it runs).
    pub const WAYPOINT_THETA: usize = 15;
}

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

/// Blocks supplied from outside the core (e.g. Python callables). [`External::replaces`] says
/// which blocks are replaced, and the loop calls only those blocks' methods; each returns an
/// `Err` with the reason when the block fails (the defaults: an error for a block that is
/// not there, nothing to do for a reset or an input). [`Native`] replaces nothing.
pub trait External {
    /// Which blocks are replaced (decided once, when the loop is built).
    fn replaces(&self) -> Replaced {
        Replaced::default()
    }
    /// The balance voltage from (t, seen, r = [theta_ref, 0, 0, 0]); the loop saturates it.
    fn controller(&mut self, _t: f64, _seen: &State, _r: &State) -> Result<f64, String> {
        Err("no external controller".into())
    }
    /// Resets the estimator.
    fn estimator_reset(&mut self) -> Result<(), String> {
        Ok(())
    }
    /// Moves the estimate to this tick with y (step 2 of the tick) and returns it.
    fn estimator_update(&mut self, _y: &[f64; 2], _dt: f64) -> Result<State, String> {
        Err("no external estimator".into())
    }
    /// The input held over the coming step.
    fn estimator_input(&mut self, _u: f64) -> Result<(), String> {
        Ok(())
    }
    /// Resets the plant and returns its state (NaN rates: only the angles are measured).
    fn plant_reset(&mut self) -> Result<State, String> {
        Err("no external plant".into())
    }
    /// Holds u for dt; returns the new state (NaN rates: only the angles are measured).
    fn plant_step(&mut self, _u: f64, _dt: f64) -> Result<State, String> {
        Err("no external plant".into())
    }
}

/// What an [`External`] replaces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Replaced {
    pub controller: bool,
    pub estimator: bool,
    pub plant: bool,
}

/// Nothing replaced: the whole loop runs in Rust.
#[derive(Debug, Clone, Copy, Default)]
pub struct Native;

impl External for Native {}

/// What went wrong in a tick: the row when it was complete (a failed plant step), and why.
#[derive(Debug, Clone, PartialEq)]
pub struct TickError {
    pub row: Option<[f64; NCOL]>,
    pub message: String,
    /// The failure came from an external block (its own error is the one to report).
    pub external: bool,
}

/// The composed loop; construct once, `run` many times (it resets itself).
#[derive(Debug, Clone)]
pub struct ClosedLoop<X: External = Native> {
    pub config: LoopConfig,
    plant: Plant,
    sensor: Sensor,
    estimator: Option<Estimator>,
    controller: Option<StateFeedback>,
    /// Saturation of an external controller.
    v_max: f64,
    reference: ReferenceGenerator,
    swing_up: Option<SwingUp>,
    external: X,
    replaced: Replaced,
    /// The plant's state now (the external plant's last report).
    x: State,
    /// Ticks done since the last reset.
    k: usize,
    reference_running: bool,
    warnings: u64,
}

/// Slots of [`ClosedLoop::save_state`], by name.
pub mod slot {
    use super::*;
    /// The plant state (4) and time.
    pub const PLANT: usize = 0;
    pub const TIME: usize = 4;
    pub const SENSOR: usize = 5;
    pub const ESTIMATOR: usize = SENSOR + Rng::SLOTS;
    pub const REFERENCE: usize = ESTIMATOR + Estimator::SLOTS;
    pub const MODE: usize = REFERENCE + ReferenceGenerator::SLOTS;
    pub const TICKS: usize = MODE + 1;
    pub const REFERENCE_RUNNING: usize = TICKS + 1;
    pub const WARNINGS: usize = REFERENCE_RUNNING + 1;
    pub const COUNT: usize = WARNINGS + 1;
}

/// A loop's saved state with named readers (for hosts that keep it, e.g. FMU state slots).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Snapshot(pub [f64; slot::COUNT]);

impl Snapshot {
    pub fn estimator_warnings(&self) -> f64 {
        self.0[slot::WARNINGS]
    }

    pub fn reference_finished(&self) -> bool {
        self.0[slot::REFERENCE + ReferenceGenerator::FINISHED_SLOT] != 0.0
    }
}

impl ClosedLoop<Native> {
    /// The loop of `config` on the plant `model`, its controller and estimators designed on
    /// `design` (the model the engineer knows; the same as `model` unless a study says not).
    pub fn new(model: Pendulum, design: Pendulum, config: LoopConfig) -> Result<Self, ConfigError> {
        Self::with_external(model, design, config, Native)
    }
}

impl<X: External> ClosedLoop<X> {
    /// As [`ClosedLoop::new`], with some blocks replaced by `external`.
    pub fn with_external(
        model: Pendulum,
        design: Pendulum,
        config: LoopConfig,
        external: X,
    ) -> Result<Self, ConfigError> {
        Self::from_valid(model, design, Valid::new(config)?, external)
    }

    /// As [`ClosedLoop::with_external`], for a configuration already validated (not checked
    /// again).
    pub fn from_valid(
        model: Pendulum,
        design: Pendulum,
        config: Valid<LoopConfig>,
        external: X,
    ) -> Result<Self, ConfigError> {
        let config = config.into_inner();
        let replaced = external.replaces();
        let c = &config;
        let law = &c.controller.law;
        let v_max = law.resolved_v_max(model.params().V_max);
        let controller = if c.controller.enabled && !replaced.controller {
            Some(
                StateFeedback::new(&design, law, model.params().V_max)
                    .map_err(|e| e.within("controller"))?,
            )
        } else {
            None
        };
        let estimator = if replaced.estimator {
            None
        } else {
            Estimator::new(&design, &c.estimator).map_err(|e| e.within("estimator"))?
        };
        let swing_up = if c.swing_up.enabled {
            Some(
                SwingUp::new(&design, c.swing_up.law.clone(), v_max)
                    .map_err(|e| e.within("swing_up"))?,
            )
        } else {
            None
        };
        Ok(Self {
            plant: Plant {
                saturate: c.plant.saturate,
                ..Plant::new(model, c.plant.x0, c.plant.substeps)
            },
            sensor: Sensor::new(c.sensor.clone()).map_err(|e| e.within("sensor"))?,
            estimator,
            controller,
            v_max,
            reference: ReferenceGenerator::new(c.reference.clone())
                .map_err(|e| e.within("reference"))?,
            reference_running: swing_up.is_none(),
            swing_up,
            x: c.plant.x0,
            external,
            replaced,
            config,
            k: 0,
            warnings: 0,
        })
    }

    /// The external blocks (e.g. to take back an error they kept).
    pub fn external_mut(&mut self) -> &mut X {
        &mut self.external
    }

    /// The state-feedback gain in use (None: open loop or an external controller).
    pub fn gain(&self) -> Option<[f64; 4]> {
        self.controller.map(|c| c.k)
    }

    /// The saturation of the balance controller, V.
    pub fn v_max(&self) -> f64 {
        self.v_max
    }

    /// The estimator block (None without one, or when it is external).
    pub fn estimator(&self) -> Option<&Estimator> {
        self.estimator.as_ref()
    }

    /// Back to the initial state (the loop's own x0 and estimator x0), at tick 0.
    pub fn reset(&mut self) -> Result<(), String> {
        self.plant.reset(self.config.plant.x0);
        self.x = if self.replaced.plant {
            self.external.plant_reset()?
        } else {
            self.config.plant.x0
        };
        self.sensor.reset();
        if let Some(e) = &mut self.estimator {
            e.reset(self.config.estimator.x0);
        }
        if self.replaced.estimator {
            self.external.estimator_reset()?;
        }
        self.reference.reset(0.0);
        if let Some(s) = &mut self.swing_up {
            s.reset();
        }
        self.k = 0;
        // The reference starts when balancing starts (at once without a swing-up).
        self.reference_running = self.swing_up.is_none();
        self.warnings = 0;
        Ok(())
    }

    /// Everything that evolves, as exactly representable numbers (for checkpoints, e.g. FMU
    /// state slots); `load_state` on a loop of the same configuration continues bit for bit.
    /// External blocks keep their own state.
    pub fn save_state(&self) -> Snapshot {
        let mut s = [0.0; slot::COUNT];
        s[slot::PLANT..slot::PLANT + 4].copy_from_slice(self.x.as_slice());
        s[slot::TIME] = self.plant.t;
        s[slot::SENSOR..slot::ESTIMATOR].copy_from_slice(&self.sensor.rng().to_slots());
        if let Some(e) = &self.estimator {
            s[slot::ESTIMATOR..slot::REFERENCE].copy_from_slice(&e.save());
        }
        s[slot::REFERENCE..slot::MODE].copy_from_slice(&self.reference.save());
        s[slot::MODE] = self
            .swing_up
            .as_ref()
            .map_or(0.0, |w| w.mode() as u8 as f64);
        s[slot::TICKS] = self.k as f64;
        s[slot::REFERENCE_RUNNING] = f64::from(u8::from(self.reference_running));
        s[slot::WARNINGS] = self.warnings as f64;
        Snapshot(s)
    }

    pub fn load_state(&mut self, snapshot: &Snapshot) {
        let s = &snapshot.0;
        self.x = State::from_column_slice(&s[slot::PLANT..slot::PLANT + 4]);
        self.plant.state = self.x;
        self.plant.t = s[slot::TIME];
        let rng: &[f64; Rng::SLOTS] = s[slot::SENSOR..slot::ESTIMATOR]
            .try_into()
            .unwrap_or(&[0.0; Rng::SLOTS]);
        self.sensor.set_rng(Rng::from_slots(rng));
        if let Some(e) = &mut self.estimator {
            if let Ok(es) = s[slot::ESTIMATOR..slot::REFERENCE].try_into() {
                e.load(es);
            }
        }
        if let Ok(rs) = s[slot::REFERENCE..slot::MODE].try_into() {
            self.reference.load(rs);
        }
        if let Some(w) = &mut self.swing_up {
            w.set_mode(if s[slot::MODE] != 0.0 {
                Mode::Balance
            } else {
                Mode::SwingUp
            });
        }
        self.k = s[slot::TICKS].max(0.0) as usize;
        self.reference_running = s[slot::REFERENCE_RUNNING] != 0.0;
        self.warnings = s[slot::WARNINGS].max(0.0) as u64;
    }

    /// The plant's state now.
    pub fn state(&self) -> State {
        self.x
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
        pulse_voltage(&self.config.pulses, t, self.config.dt)
    }

    /// Runs the whole scenario from the initial state.
    pub fn run(&mut self) -> LoopResult {
        let mut out = LoopResult::default();
        let steps = self.config.steps();
        // The recording is reserved up front: a run too long for memory is an error, not an
        // abort of the host process.
        let mut rows: Vec<f64> = Vec::new();
        let want = steps.checked_mul(NCOL);
        if want.is_none_or(|n| rows.try_reserve_exact(n).is_err()) {
            out.error = Some(format!(
                "cannot allocate the recording of {steps} ticks ({NCOL} values each)"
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
        if let Err(e) = self.reset() {
            out.error = Some(format!("plant reset: {e}"));
            return;
        }
        for _ in 0..self.config.steps() {
            match self.tick() {
                Ok(row) => {
                    sink(&row);
                    out.steps = self.k;
                }
                Err(e) => {
                    if let Some(row) = e.row {
                        sink(&row);
                        out.steps = self.k + 1;
                    }
                    out.error = Some(e.message);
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
    pub fn tick(&mut self) -> Result<[f64; NCOL], Box<TickError>> {
        let y = self.measure();
        let x_hat = self.estimate(&y)?;
        let (row, u) = self.decide(&y, x_hat)?;
        if self.replaced.plant {
            let dt = self.config.dt;
            match self.external.plant_step(u, dt) {
                Ok(next) => {
                    self.x = next;
                    self.plant.t += dt;
                }
                Err(e) => {
                    let msg = format!("plant at t = {}: {e}", row[col::T]);
                    return Err(fail(Some(row), msg, true));
                }
            }
            self.after_plant(row, u)
        } else {
            let next = self.plant.step(u, self.config.dt).copied();
            self.finish_step(row, u, next)
        }
    }

    /// Tick step 1: the plant's state now, measured.
    pub(crate) fn measure(&mut self) -> [f64; 2] {
        self.sensor.measure(&self.x)
    }

    /// Why the estimator stopped the run at this tick (the error of tick step 2).
    pub(crate) fn estimator_failed(&self, e: &EstimatorError) -> Box<TickError> {
        let t = self.k as f64 * self.config.dt;
        fail(None, estimator_message(t, e), false)
    }

    /// Tick step 2: the estimate moved to this tick with `y` (None without an estimator).
    pub(crate) fn estimate(&mut self, y: &[f64; 2]) -> Result<Option<State>, Box<TickError>> {
        let dt = self.config.dt;
        if let Some(est) = &mut self.estimator {
            match est.update(y, dt) {
                Ok(()) => {}
                Err(EstimatorError::Place(_)) => self.warnings += 1,
                Err(e) => return Err(self.estimator_failed(&e)),
            }
            Ok(Some(est.estimate()))
        } else if self.replaced.estimator {
            match self.external.estimator_update(y, dt) {
                Ok(xh) => Ok(Some(xh)),
                Err(e) => {
                    let t = self.k as f64 * dt;
                    Err(fail(None, estimator_message(t, &e), true))
                }
            }
        } else {
            Ok(None)
        }
    }

    /// Tick steps 3 to 6 from the measurement `y` and the estimate `x_hat`: this tick's record
    /// row and the input u to hold over the plant's step.
    pub(crate) fn decide(
        &mut self,
        y: &[f64; 2],
        x_hat: Option<State>,
    ) -> Result<([f64; NCOL], f64), Box<TickError>> {
        let dt = self.config.dt;
        let t = self.k as f64 * dt;
        let x = self.x;
        let seen = match self.config.controller.feedback {
            crate::sim::closed_loop::Feedback::TrueState => x,
            Feedback::Measured => State::new(y[0], y[1], x[2], x[3]),
            Feedback::Estimate => x_hat.unwrap_or(x),
        };
        if !seen.iter().all(|v| v.is_finite()) {
            let msg = unseen_message(t, &seen, self.config.controller.feedback);
            return Err(fail(None, msg, false));
        }
        let mut mode = Mode::Balance;
        let mut u = 0.0;
        let (mut theta_ref, mut waypoint, mut target) = (f64::NAN, f64::NAN, f64::NAN);
        if self.config.controller.enabled {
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
                target = r.waypoint;
                r.theta_ref
            } else {
                seen[0]
            };
            theta_ref = r;
            let v_bal = match &self.controller {
                Some(fb) => fb.voltage(r, &seen),
                None => {
                    let rs = State::new(r, 0.0, 0.0, 0.0);
                    match self.external.controller(t, &seen, &rs) {
                        Ok(v) if v.is_finite() => v.clamp(-self.v_max, self.v_max),
                        Ok(v) => {
                            let msg =
                                format!("controller at t = {t} returned {v}, not a finite voltage");
                            return Err(fail(None, msg, false));
                        }
                        Err(e) => {
                            return Err(fail(None, format!("controller at t = {t}: {e}"), true))
                        }
                    }
                }
            };
            u = match &self.swing_up {
                Some(s) => s.output(&seen, v_bal),
                None => v_bal,
            };
        }
        u += self.pulse_input(t);
        u = self.plant.applied(u); // the input as the motor takes it (and the record shows)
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
            target,
        ];
        Ok((row, u))
    }

    /// Tick step 7 after the native plant's step: `next` is its new state (the plant already
    /// holds it), or why it refused the step.
    fn finish_step(
        &mut self,
        row: [f64; NCOL],
        u: f64,
        next: Result<State, StepError>,
    ) -> Result<[f64; NCOL], Box<TickError>> {
        match next {
            Ok(next) => self.x = next,
            Err(e) => return Err(fail(Some(row), plant_message(row[col::T], &e), false)),
        }
        self.after_plant(row, u)
    }

    /// The end of tick step 7: the input held for the estimator, and the tick counted.
    fn after_plant(&mut self, row: [f64; NCOL], u: f64) -> Result<[f64; NCOL], Box<TickError>> {
        if let Some(est) = &mut self.estimator {
            est.set_input(u);
        } else if self.replaced.estimator {
            if let Err(e) = self.external.estimator_input(u) {
                let msg = format!("estimator at t = {}: {e}", row[col::T]);
                return Err(fail(Some(row), msg, true));
            }
        }
        self.k += 1;
        Ok(row)
    }

    /// The plant (its model and substeps, for a driver that steps it elsewhere).
    pub(crate) fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The estimator block, mutable (for a driver that runs its arithmetic elsewhere).
    pub(crate) fn estimator_mut(&mut self) -> Option<&mut Estimator> {
        self.estimator.as_mut()
    }

    /// The sensor (for a driver that measures elsewhere).
    pub(crate) fn sensor(&self) -> &Sensor {
        &self.sensor
    }

    /// The laws a driver that runs the tick elsewhere (`sim::lanes`) reads its numbers from:
    /// the state feedback and the swing-up.
    pub(crate) fn laws(&self) -> (Option<StateFeedback>, Option<&SwingUp>) {
        (self.controller, self.swing_up.as_ref())
    }

    /// The reference generator, for such a driver to hand it the rare events (a first catch,
    /// a completed hold).
    pub(crate) fn reference_mut(&mut self) -> &mut ReferenceGenerator {
        &mut self.reference
    }
}

/// Why the estimator stopped the run at time `t`.
pub(crate) fn estimator_message(t: f64, e: &impl std::fmt::Display) -> String {
    format!("estimator at t = {t}: {e}")
}

/// Why the controller could not act at time `t`: the state it sees is not finite.
pub(crate) fn unseen_message(t: f64, seen: &State, feedback: Feedback) -> String {
    format!(
        "the state the controller sees is not finite at t = {t} ({seen:?}); feedback = '{}' \
         needs the plant's full state",
        crate::config::Choice::name(feedback)
    )
}

/// Why the plant refused the step of the tick at time `t`.
pub(crate) fn plant_message(t: f64, e: &StepError) -> String {
    format!("plant at t = {t}: {e}")
}

fn fail(row: Option<[f64; NCOL]>, message: String, external: bool) -> Box<TickError> {
    Box::new(TickError {
        row,
        message,
        external,
    })
}

/// The voltage the pulses add at the tick at time t: each pulse covers the ticks in
/// [start, start + duration), with half a period of slack so that edges land on ticks despite
/// rounding in t.
pub fn pulse_voltage(pulses: &[Pulse], t: f64, dt: f64) -> f64 {
    let eps = 0.5 * dt;
    pulses
        .iter()
        .filter(|p| t + eps >= p.start && t + eps < p.start + p.duration)
        .map(|p| p.amplitude)
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::schema;

    fn tracking(seconds: f64) -> LoopConfig {
        LoopConfig {
            duration: seconds,
            ..LoopConfig::default()
        }
    }

    fn paper() -> Pendulum {
        Pendulum::paper()
    }

    #[test]
    fn tracking_reaches_all_waypoints() {
        let mut cl = ClosedLoop::new(paper(), paper(), tracking(30.0)).unwrap();
        let r = cl.run();
        assert!(r.error.is_none());
        assert!(r.reference_finished, "all waypoints reached");
        let max = |c: usize| {
            r.rows
                .chunks(NCOL)
                .map(|row| row[c].abs())
                .fold(0.0, f64::max)
        };
        assert!(
            max(col::X + 1) < 15f64.to_radians() && max(col::U) < 6.0,
            "{} {}",
            max(col::X + 1),
            max(col::U)
        );
    }

    #[test]
    fn saved_state_continues_bit_for_bit() {
        let mut cfg = tracking(1.0);
        cfg.sensor.noise_std = [0.01, 0.01];
        cfg.controller.feedback = Feedback::Measured;
        let mut a = ClosedLoop::new(paper(), paper(), cfg).unwrap();
        a.reset().unwrap();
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
    fn typos_that_make_enormous_work_are_refused() {
        let mut cfg = tracking(1e9);
        let e = ClosedLoop::new(paper(), paper(), cfg.clone()).unwrap_err();
        assert_eq!(e.field, "duration");
        assert!(e.reason.contains("cap"), "{e}");
        cfg.duration = 1.0;
        cfg.plant.substeps = 1_000_000_000;
        assert_eq!(
            ClosedLoop::new(paper(), paper(), cfg).unwrap_err().field,
            "plant.substeps"
        );
        let mut cfg = tracking(100_000.0);
        cfg.estimator.kind = EstimatorKind::Nonlinear;
        cfg.estimator.substeps = 10_000;
        assert!(ClosedLoop::new(paper(), paper(), cfg)
            .unwrap_err()
            .reason
            .contains("integrator steps"));
    }

    #[test]
    fn runs_are_repeatable() {
        let mut cfg = tracking(2.0);
        cfg.sensor.noise_std = [0.01, 0.01];
        cfg.controller.feedback = Feedback::Measured;
        let mut cl = ClosedLoop::new(paper(), paper(), cfg).unwrap();
        let bits = |r: LoopResult| r.rows.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let first = bits(cl.run());
        assert!(first == bits(cl.run()), "two runs differ");
    }

    #[test]
    fn errors_name_the_field_inside_the_loop() {
        let mut cfg = tracking(1.0);
        cfg.controller.feedback = Feedback::Estimate;
        assert_eq!(
            ClosedLoop::new(paper(), paper(), cfg).unwrap_err().field,
            "controller.feedback"
        );
        let mut cfg = tracking(1.0);
        cfg.swing_up.law.mu = -1.0;
        assert_eq!(
            ClosedLoop::new(paper(), paper(), cfg).unwrap_err().field,
            "swing_up.mu"
        );
        let mut cfg = tracking(1.0);
        cfg.pulses = vec![Pulse {
            duration: -1.0,
            ..Pulse::default()
        }];
        assert_eq!(
            ClosedLoop::new(paper(), paper(), cfg).unwrap_err().field,
            "pulses[0].duration"
        );
    }

    #[test]
    fn the_schema_covers_the_loop() {
        let s = schema::<LoopConfig>();
        let has = |p: &str| s.iter().any(|e| e.path == p);
        for p in [
            "dt",
            "plant.x0",
            "sensor.seed",
            "controller.feedback",
            "controller.overshoot",
            "controller.K",
            "estimator.poles",
            "reference.waypoints",
            "swing_up.mu",
            "swing_up.enabled",
            "pulses[].amplitude",
        ] {
            assert!(has(p), "{p} missing");
        }
    }
}
