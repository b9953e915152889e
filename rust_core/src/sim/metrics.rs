//! The one definition of a run's score: the numbers a control engineer reads off a closed-loop
//! record, the paper's requirements (Sec. V-A) judged on them, and whether the run succeeded.
//!
//! A [`Summarizer`] reads record rows one at a time (no recording is needed), so the same code
//! scores a single run, every case of a batch while it runs, and any other record with the
//! loop's columns (a co-simulation of the FMUs, a loop composed in Python). Each waypoint is
//! judged against the target the loop actually tracked (`waypoint_theta`, which after a
//! swing-up includes the whole turns the reference was moved by).

use crate::plant::model::wrap_angle;
use crate::sim::closed_loop::{col, LoopConfig, LoopResult, NCOL};
use std::hint::select_unpredictable;

/// The paper's requirements: |alpha| < 15 deg, |V| < 6 V, 5 % overshoot, 2 s settling.
pub const MAX_ALPHA_DEG: f64 = 15.0;
pub const MAX_VOLTAGE: f64 = 6.0;
pub const MAX_OVERSHOOT: f64 = 0.05;
pub const MAX_SETTLING_TIME: f64 = 2.0;
/// |alpha| beyond which a caught pendulum counts as lost.
pub const LOST_ANGLE_DEG: f64 = 90.0;
/// The settling band, a fraction of the waypoint step.
pub const SETTLING_BAND: f64 = 0.02;
/// The estimator has converged once the angle errors stay below this, rad.
pub const CONVERGED_TOL: f64 = 1e-3;
/// The estimator RMS is taken over t >= this, s.
pub const RMS_FROM: f64 = 1.0;

/// Every metric of [`Summary::to_node`] with its unit and meaning (the one list docs, plots
/// and tables read; items of `waypoints` are named `waypoints[].NAME`).
pub const METRICS: &[(&str, &str, &str)] = &[
    ("invalid", "", "why the case never ran (its configuration or parameters were refused)"),
    ("success", "", "ran to the end, upright throughout the balancing phase, and a swing-up caught and held"),
    ("error", "", "why the run stopped early"),
    ("steps", "", "control ticks run"),
    ("basis", "", "what the score is based on: the true state or, for a plant that reports no rates, the measured angles"),
    ("reference_finished", "", "the last waypoint was held for the hold time"),
    ("max_abs_u", "V", "largest |u| over the run"),
    ("caught", "", "the swing-up handed over to the balance controller"),
    ("catch_time", "s", "time of the first hand-over"),
    ("held_catch_time", "s", "the catch time of a successful run (undefined if never caught, or lost)"),
    ("lost_after_catch", "", "back to swing-up, or |alpha| > 90 deg, after the first catch"),
    ("catches", "", "hand-overs to the balance controller"),
    ("max_abs_alpha_deg", "deg", "largest |alpha| while balancing"),
    ("max_abs_u_balance", "V", "largest |u| while balancing"),
    ("upright_throughout", "", "|alpha| < 15 deg throughout the balancing phase"),
    ("waypoints_reached", "", "waypoints left for the next (the last: held)"),
    ("all_waypoints", "", "successful and every waypoint reached"),
    ("max_overshoot", "", "largest overshoot over the started waypoints, a fraction of the step"),
    ("max_settling_time", "s", "largest 2 % settling time over the started waypoints (inf: one never settled)"),
    ("waypoints[].waypoint_deg", "deg", "the configured waypoint"),
    ("waypoints[].started", "s", "when the waypoint became active"),
    ("waypoints[].reached", "", "left for the next waypoint (the last: held)"),
    ("waypoints[].step_deg", "deg", "the step from the previous target (the first: from the arm angle)"),
    ("waypoints[].overshoot", "", "overshoot beyond the tracked target, a fraction of the step"),
    ("waypoints[].settling_time", "s", "2 % settling time from the start (none: never settled)"),
    ("estimator_rms_after_1s", "rad, rad/s", "RMS of x - x_hat over t >= 1 s, per state (alpha wrapped)"),
    ("estimator_converged_at", "s", "from when both angle errors stay below 1e-3 rad"),
    ("estimator_warnings", "", "estimator steps that kept the previous gain (failed placement)"),
    ("requirements.alpha_below_15deg", "", "the paper's |alpha| < 15 deg while balancing"),
    ("requirements.voltage_within_6V", "", "the paper's |V| < 6 V (<= 6 V with a swing-up)"),
    ("requirements.overshoot_below_5pct", "", "the paper's overshoot <= 5 % at every started waypoint"),
    ("requirements.settling_below_2s", "", "the paper's 2 % settling within 2 s at every started waypoint"),
    ("final_state", "rad, rad/s", "the state of the last recorded tick"),
];

/// Per waypoint.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct WaypointSummary {
    /// The configured waypoint, deg.
    pub waypoint_deg: f64,
    /// When it became active; None if never.
    pub started: Option<f64>,
    /// Left for the next waypoint (the last: held for the hold time).
    pub reached: bool,
    /// The step from the previous target (the first: from the arm angle at its start), deg.
    pub step_deg: Option<f64>,
    /// Overshoot beyond the target, a fraction of the step.
    pub overshoot: Option<f64>,
    /// 2 % settling time from its start; None if it never settled within the band.
    pub settling_time: Option<f64>,
}

/// The paper's requirements, each None where it does not apply to the run.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Requirements {
    /// |alpha| < 15 deg while balancing.
    pub alpha_below_15deg: Option<bool>,
    /// |V| < 6 V (<= 6 V with a swing-up, which saturates at the limit by design).
    pub voltage_within_6v: Option<bool>,
    /// Every started waypoint's overshoot <= 5 %.
    pub overshoot_below_5pct: Option<bool>,
    /// Every started waypoint settled within 2 s.
    pub settling_below_2s: Option<bool>,
}

/// What the score of a run is based on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Basis {
    /// The recorded state is the plant's true state.
    #[default]
    TrueState,
    /// Only the measured angles are known (a plant that reports no rates): the angles are
    /// measured ones, and nothing is judged on the true state.
    MeasuredAngles,
}

/// What a run's score holds.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Summary {
    /// Why the case never ran (bad parameters or configuration); nothing else is set.
    pub invalid: Option<String>,
    pub steps: usize,
    /// Why the run stopped early, if it did.
    pub error: Option<String>,
    pub estimator_warnings: u64,
    pub reference_finished: bool,
    pub basis: Basis,
    /// Largest |u| of the run; None if no row was recorded.
    pub max_abs_u: Option<f64>,
    /// Swing-up runs only.
    pub caught: Option<bool>,
    pub catch_time: Option<f64>,
    pub lost_after_catch: Option<bool>,
    /// Hand-overs to the balance controller.
    pub catches: Option<u64>,
    /// Over the balancing phase (from the first catch with a swing-up); None if it never began.
    pub max_abs_alpha_deg: Option<f64>,
    pub max_abs_u_balance: Option<f64>,
    pub upright_throughout: Option<bool>,
    /// With a controller: every waypoint.
    pub waypoints: Vec<WaypointSummary>,
    pub waypoints_reached: Option<usize>,
    pub max_overshoot: Option<f64>,
    /// Infinite if a started waypoint never settled.
    pub max_settling_time: Option<f64>,
    /// With an estimator: RMS of x - x_hat over t >= 1 s (alpha wrapped).
    pub estimator_rms_after_1s: Option<[f64; 4]>,
    /// From when the angle errors stay below 1e-3 rad; None if never.
    pub estimator_converged_at: Option<f64>,
    pub requirements: Requirements,
    /// Ran to the end, balanced throughout its balancing phase, and (with a swing-up) caught
    /// the pendulum and never lost it. None for an open-loop run.
    pub success: Option<bool>,
    /// The catch time of a successful swing-up.
    pub held_catch_time: Option<f64>,
    /// Successful and every waypoint reached.
    pub all_waypoints: Option<bool>,
    /// The state of the last recorded row.
    pub final_state: [f64; 4],
}

impl Summary {
    pub fn invalid(reason: impl Into<String>) -> Self {
        Self {
            invalid: Some(reason.into()),
            final_state: [f64::NAN; 4],
            ..Self::default()
        }
    }
}

/// When a signal settled for good: the time after its last excursion out of its band.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Settle {
    pub(crate) any_out: bool,
    pub(crate) last_out: bool,
    pub(crate) t_after: f64,
}

impl Default for Settle {
    fn default() -> Self {
        Self {
            any_out: false,
            last_out: false,
            t_after: f64::NAN,
        }
    }
}

impl Settle {
    /// One sample at `t`: inside the band or not (NaN counts as outside).
    #[inline]
    fn push(&mut self, inside: bool, t: f64) {
        *self = self.pushed(inside, t);
    }

    /// The state after one sample (selects only, so a loop over lanes vectorizes it).
    #[inline(always)]
    pub(crate) fn pushed(self, inside: bool, t: f64) -> Self {
        Self {
            any_out: self.any_out | !inside,
            last_out: !inside,
            t_after: select_unpredictable(self.reenters(inside), t, self.t_after),
        }
    }

    /// The sample is back in the band: the time after the excursion changes.
    #[inline(always)]
    pub(crate) fn reenters(&self, inside: bool) -> bool {
        inside & self.last_out
    }

    /// `start` if it never left the band, the time after its last excursion if it ended
    /// inside, None if it ended outside.
    fn settled_at(&self, start: f64) -> Option<f64> {
        if !self.any_out {
            Some(start)
        } else if self.last_out {
            None
        } else {
            Some(self.t_after)
        }
    }
}

#[derive(Debug, Clone)]
pub(crate) struct WaypointAcc {
    pub(crate) k0: Option<usize>,
    pub(crate) t0: f64,
    pub(crate) step: f64,
    pub(crate) sign: f64,
    pub(crate) max_signed_err: f64,
    pub(crate) settle: Settle,
}

impl Default for WaypointAcc {
    fn default() -> Self {
        Self {
            k0: None,
            t0: f64::NAN,
            step: 0.0,
            sign: 0.0,
            max_signed_err: f64::NEG_INFINITY,
            settle: Settle::default(),
        }
    }
}

// The rules a row is judged by, each stated once: the scalar `Summarizer` and the lanes'
// (`sim::lane_metrics`) both call them. Non-short-circuit logic and selects rather than
// branches (which LLVM would fill with the work of one side and predicate), so a loop over
// lanes vectorizes them.

/// The larger of `acc` and `v`; NaN propagates: a non-finite record must not look good.
#[inline(always)]
pub(crate) fn max_nan(acc: f64, v: f64) -> f64 {
    select_unpredictable(acc.is_nan() | v.is_nan(), f64::NAN, acc.max(v))
}

/// |alpha| from `wrapped` = `wrap_angle(alpha)`; NaN for a non-finite alpha.
#[inline(always)]
pub(crate) fn abs_alpha(alpha: f64, wrapped: f64) -> f64 {
    select_unpredictable(alpha.is_finite(), wrapped.abs(), f64::NAN)
}

/// A row in balance mode (the swing-up handed over).
#[inline(always)]
pub(crate) fn is_balance_mode(mode: f64) -> bool {
    mode == 1.0
}

/// A hand-over at row `k`: balance mode on the first row or after a lower mode.
#[inline(always)]
pub(crate) fn is_catch(k: usize, mode: f64, prev_mode: f64) -> bool {
    is_balance_mode(mode) & ((k == 0) | (mode > prev_mode))
}

/// After a catch, the pendulum is lost: back in swing-up mode, or |alpha| beyond
/// [`LOST_ANGLE_DEG`] (or NaN).
#[inline(always)]
pub(crate) fn is_lost(mode: f64, alpha_abs: f64) -> bool {
    (mode == 0.0) | !(alpha_abs <= LOST_ANGLE_DEG.to_radians())
}

/// Upright while balancing: |alpha| below [`MAX_ALPHA_DEG`] (NaN is not).
#[inline(always)]
pub(crate) fn is_upright(alpha_abs: f64) -> bool {
    alpha_abs < MAX_ALPHA_DEG.to_radians()
}

/// The waypoint column `idx` names one of `n` waypoints (it is NaN before the reference runs).
#[inline(always)]
pub(crate) fn names_waypoint(idx: f64, n: f64) -> bool {
    idx.is_finite() & (idx >= 0.0) & (idx.fract() == 0.0) & (idx < n)
}

/// The arm error `err` within the settling band of a waypoint's `step` (NaN is outside).
#[inline(always)]
pub(crate) fn in_band(err: f64, step: f64) -> bool {
    err.abs() <= SETTLING_BAND * step.abs()
}

/// A row at time `t` counts towards the estimator RMS.
#[inline(always)]
pub(crate) fn in_rms_window(t: f64) -> bool {
    t >= RMS_FROM
}

/// The estimator's angle errors (alpha's wrapped) within [`CONVERGED_TOL`] (NaN is not).
#[inline(always)]
pub(crate) fn has_converged(e_theta: f64, e_alpha: f64) -> bool {
    (e_theta.abs() < CONVERGED_TOL) & (e_alpha.abs() < CONVERGED_TOL)
}

/// Reduces a stream of record rows to a [`Summary`]; reuse it across cases (`reset`), its
/// buffers keep their capacity.
#[derive(Debug, Clone, Default)]
pub struct Summarizer {
    pub(crate) swing: bool,
    pub(crate) controller: bool,
    pub(crate) estimator: bool,
    pub(crate) basis: Basis,
    pub(crate) waypoints_deg: Vec<f64>,
    pub(crate) k: usize,
    pub(crate) max_abs_u: f64,
    pub(crate) prev_mode: f64,
    pub(crate) catch_time: Option<f64>,
    pub(crate) catches: u64,
    pub(crate) lost: bool,
    pub(crate) balancing: bool,
    pub(crate) balance_rows: usize,
    pub(crate) max_abs_alpha: f64,
    pub(crate) max_abs_u_balance: f64,
    pub(crate) upright: bool,
    pub(crate) acc: Vec<WaypointAcc>,
    /// The waypoint whose segment is open, and the target of the previous one.
    pub(crate) current: Option<usize>,
    pub(crate) prev_target: f64,
    pub(crate) err_sq: [f64; 4],
    pub(crate) err_n: usize,
    pub(crate) converged: Settle,
    pub(crate) last_state: [f64; 4],
}

impl Summarizer {
    pub fn new(config: &LoopConfig, basis: Basis) -> Self {
        let mut s = Self::default();
        s.reset(config, basis);
        s
    }

    /// Ready for a new run with this configuration (buffers keep their capacity).
    pub fn reset(&mut self, config: &LoopConfig, basis: Basis) {
        let mut acc = std::mem::take(&mut self.acc);
        let mut wps = std::mem::take(&mut self.waypoints_deg);
        acc.clear();
        wps.clear();
        let controller = config.controller.enabled;
        if controller {
            wps.extend(config.reference.waypoints.iter().map(|w| w.to_degrees()));
            acc.resize(wps.len(), WaypointAcc::default());
        }
        let estimator = config.estimator.kind != crate::control::estimator::EstimatorKind::None;
        *self = Self {
            swing: config.swing_up.enabled && controller,
            controller,
            estimator: estimator && basis == Basis::TrueState,
            basis,
            waypoints_deg: wps,
            max_abs_u: f64::NEG_INFINITY,
            balancing: controller && !config.swing_up.enabled,
            max_abs_alpha: f64::NEG_INFINITY,
            max_abs_u_balance: f64::NEG_INFINITY,
            upright: true,
            acc,
            prev_target: f64::NAN,
            last_state: [f64::NAN; 4],
            ..Self::default()
        };
    }

    pub fn push(&mut self, row: &[f64; NCOL]) {
        let k = self.k;
        let t = row[col::T];
        let u_abs = row[col::U].abs();
        self.max_abs_u = max_nan(self.max_abs_u, u_abs);
        let alpha = row[col::X + 1];
        let alpha_abs = abs_alpha(alpha, wrap_angle(alpha));
        if self.swing {
            let mode = row[col::MODE];
            if is_balance_mode(mode) && self.catch_time.is_none() {
                self.first_catch(t);
            }
            if is_catch(k, mode, self.prev_mode) {
                self.catches += 1;
            }
            if self.catch_time.is_some() && is_lost(mode, alpha_abs) {
                self.lost = true;
            }
            self.prev_mode = mode;
        }
        if self.balancing {
            self.balance_rows += 1;
            self.max_abs_alpha = max_nan(self.max_abs_alpha, alpha_abs);
            self.max_abs_u_balance = max_nan(self.max_abs_u_balance, u_abs);
            if !is_upright(alpha_abs) {
                self.upright = false;
            }
        }
        if self.controller {
            self.push_waypoint(k, t, row);
        }
        if self.estimator {
            let mut e = [0.0; 4];
            for (j, ej) in e.iter_mut().enumerate() {
                *ej = row[col::X + j] - row[col::X_HAT + j];
            }
            e[1] = wrap_angle(e[1]);
            if in_rms_window(t) {
                for (acc, ej) in self.err_sq.iter_mut().zip(e) {
                    *acc += ej * ej;
                }
                self.err_n += 1;
            }
            self.converged.push(has_converged(e[0], e[1]), t);
        }
        self.last_state = [
            row[col::X],
            row[col::X + 1],
            row[col::X + 2],
            row[col::X + 3],
        ];
        self.k += 1;
    }

    fn push_waypoint(&mut self, k: usize, t: f64, row: &[f64; NCOL]) {
        let idx = row[col::WAYPOINT];
        let target = row[col::WAYPOINT_THETA];
        if !names_waypoint(idx, self.acc.len() as f64) {
            return;
        }
        let i = idx as usize;
        let theta = row[col::X];
        if self.current != Some(i) {
            self.open_segment(i, k, t, theta, target);
        }
        self.prev_target = target;
        let w = &mut self.acc[i];
        let err = theta - target;
        w.max_signed_err = max_nan(w.max_signed_err, w.sign * err);
        w.settle.push(in_band(err, w.step), t);
    }

    /// The first hand-over to the balance controller, at `t`: the balancing phase begins.
    pub(crate) fn first_catch(&mut self, t: f64) {
        self.catch_time = Some(t);
        self.balancing = true;
    }

    /// Waypoint `i`'s segment opens at row `k` (time `t`, arm angle `theta`, tracked target
    /// `target`); on its first opening its step is from the previous target (or the arm's
    /// angle).
    pub(crate) fn open_segment(&mut self, i: usize, k: usize, t: f64, theta: f64, target: f64) {
        let prev = if self.current.is_some() {
            self.prev_target
        } else {
            theta
        };
        self.current = Some(i);
        let w = &mut self.acc[i];
        if w.k0.is_none() {
            w.k0 = Some(k);
            w.t0 = t;
            w.step = target - prev;
            w.sign = w.step.signum();
        }
    }

    /// The summary of the rows pushed so far, with the run's own report.
    pub fn finish(&self, result: &LoopResult) -> Summary {
        let mut s = Summary {
            steps: result.steps,
            error: result.error.clone(),
            estimator_warnings: result.estimator_warnings,
            reference_finished: result.reference_finished,
            basis: self.basis,
            max_abs_u: (self.k > 0).then_some(self.max_abs_u),
            final_state: self.last_state,
            ..Summary::default()
        };
        if self.swing {
            s.caught = Some(self.catch_time.is_some());
            s.catch_time = self.catch_time;
            s.lost_after_catch = self.catch_time.map(|_| self.lost);
            s.catches = self.catch_time.map(|_| self.catches);
        }
        let began = self.balancing && self.balance_rows > 0;
        if began {
            s.max_abs_alpha_deg = Some(self.max_abs_alpha.to_degrees());
            s.max_abs_u_balance = Some(self.max_abs_u_balance);
            s.upright_throughout = Some(self.upright);
        }
        if self.controller {
            self.finish_waypoints(&mut s, result.reference_finished);
        }
        if self.estimator {
            let n = self.err_n.max(1) as f64;
            s.estimator_rms_after_1s = Some(self.err_sq.map(|e| {
                if self.err_n == 0 {
                    f64::NAN
                } else {
                    (e / n).sqrt()
                }
            }));
            s.estimator_converged_at = self.converged.settled_at(0.0);
        }
        s.requirements = Requirements {
            alpha_below_15deg: s.max_abs_alpha_deg.map(|a| a < MAX_ALPHA_DEG),
            voltage_within_6v: s.max_abs_u_balance.and(s.max_abs_u).map(|u| {
                if self.swing {
                    u <= MAX_VOLTAGE + 1e-12
                } else {
                    u < MAX_VOLTAGE
                }
            }),
            overshoot_below_5pct: s.max_overshoot.map(|o| o <= MAX_OVERSHOOT),
            settling_below_2s: s.max_settling_time.map(|t| t <= MAX_SETTLING_TIME),
        };
        if self.controller {
            let mut ok = s.error.is_none() && s.upright_throughout == Some(true);
            if self.swing {
                ok = ok && s.caught == Some(true) && s.lost_after_catch == Some(false);
            }
            s.success = Some(ok);
            s.held_catch_time = if ok { s.catch_time } else { None };
            s.all_waypoints = Some(
                ok && !s.waypoints.is_empty() && s.waypoints_reached == Some(s.waypoints.len()),
            );
        }
        s
    }

    fn finish_waypoints(&self, s: &mut Summary, finished: bool) {
        let n = self.acc.len();
        s.waypoints = self
            .acc
            .iter()
            .zip(&self.waypoints_deg)
            .enumerate()
            .map(|(i, (w, &deg))| {
                let mut ws = WaypointSummary {
                    waypoint_deg: deg,
                    ..WaypointSummary::default()
                };
                if w.k0.is_some() {
                    ws.started = Some(w.t0);
                    ws.reached = if i + 1 < n {
                        self.acc[i + 1].k0.is_some()
                    } else {
                        finished
                    };
                    ws.step_deg = Some(w.step.to_degrees());
                    ws.overshoot = Some(if w.step != 0.0 {
                        w.max_signed_err.max(0.0) / w.step.abs()
                    } else {
                        0.0
                    });
                    ws.settling_time = w.settle.settled_at(w.t0).map(|t| t - w.t0);
                }
                ws
            })
            .collect();
        s.waypoints_reached = Some(s.waypoints.iter().filter(|w| w.reached).count());
        let started: Vec<&WaypointSummary> =
            s.waypoints.iter().filter(|w| w.started.is_some()).collect();
        if !started.is_empty() {
            s.max_overshoot = started.iter().filter_map(|w| w.overshoot).reduce(max_nan);
            s.max_settling_time = Some(
                started
                    .iter()
                    .map(|w| w.settling_time.unwrap_or(f64::INFINITY))
                    .fold(0.0, max_nan),
            );
        }
    }
}

/// The summary computed from a recorded run.
pub fn summarize_rows(config: &LoopConfig, basis: Basis, result: &LoopResult) -> Summary {
    summarize_record(config, basis, &result.rows, result)
}

/// The summary of record `rows` (row-major, NCOL values a row) of a run that ended as
/// `result` says (its own rows unused): a run's, a co-simulation's, a composed loop's.
pub fn summarize_record(
    config: &LoopConfig,
    basis: Basis,
    rows: &[f64],
    result: &LoopResult,
) -> Summary {
    let mut s = Summarizer::new(config, basis);
    for row in rows.chunks_exact(NCOL) {
        if let Ok(r) = row.try_into() {
            s.push(r);
        }
    }
    s.finish(result)
}

/// A summary as a tree of named values (what the bindings turn into dicts and flat rows).
/// Every leaf has its type even when it is missing, so a column has one type whatever the
/// cases it holds.
#[derive(Debug, Clone, PartialEq)]
pub enum Node {
    Number(Option<f64>),
    Count(Option<u64>),
    Flag(Option<bool>),
    Text(Option<String>),
    List(Vec<Node>),
    Map(Vec<(&'static str, Node)>),
}

fn state_map(x: Option<&[f64; 4]>) -> Node {
    let names = crate::plant::model::STATE_NAMES;
    Node::Map(
        names
            .iter()
            .enumerate()
            .map(|(i, n)| (*n, Node::Number(x.map(|x| x[i]))))
            .collect(),
    )
}

/// A leaf of a flattened summary: its kind and value (a count is a number).
#[derive(Debug, Clone, PartialEq)]
pub enum Leaf {
    Number(Option<f64>),
    Flag(Option<bool>),
    Text(Option<String>),
}

impl Leaf {
    pub fn kind(&self) -> &'static str {
        match self {
            Leaf::Number(_) => "number",
            Leaf::Flag(_) => "flag",
            Leaf::Text(_) => "text",
        }
    }
}

impl Node {
    /// The leaves by flat name: map keys joined by '.', list items as `[i]`
    /// (`waypoints[0].overshoot`: the columns of a sweep).
    pub fn flatten(&self) -> Vec<(String, Leaf)> {
        let mut out = Vec::with_capacity(64);
        self.flatten_into("", &mut out);
        out
    }

    fn flatten_into(&self, prefix: &str, out: &mut Vec<(String, Leaf)>) {
        match self {
            Node::Number(x) => out.push((prefix.to_string(), Leaf::Number(*x))),
            Node::Count(x) => out.push((prefix.to_string(), Leaf::Number(x.map(|x| x as f64)))),
            Node::Flag(b) => out.push((prefix.to_string(), Leaf::Flag(*b))),
            Node::Text(s) => out.push((prefix.to_string(), Leaf::Text(s.clone()))),
            Node::List(items) => {
                for (i, it) in items.iter().enumerate() {
                    it.flatten_into(&format!("{prefix}[{i}]"), out);
                }
            }
            Node::Map(entries) => {
                for (k, v) in entries {
                    let key = if prefix.is_empty() {
                        k.to_string()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    v.flatten_into(&key, out);
                }
            }
        }
    }
}

impl Summary {
    /// Every metric by name, in a fixed order (`invalid` first; an invalid case has only it).
    pub fn to_node(&self) -> Node {
        let mut m: Vec<(&'static str, Node)> = vec![("invalid", Node::Text(self.invalid.clone()))];
        if self.invalid.is_some() {
            return Node::Map(m);
        }
        let r = &self.requirements;
        let basis = match self.basis {
            Basis::TrueState => "true state",
            Basis::MeasuredAngles => "measured angles",
        };
        m.extend([
            ("success", Node::Flag(self.success)),
            ("error", Node::Text(self.error.clone())),
            ("steps", Node::Count(Some(self.steps as u64))),
            ("basis", Node::Text(Some(basis.into()))),
            (
                "reference_finished",
                Node::Flag(Some(self.reference_finished)),
            ),
            ("max_abs_u", Node::Number(self.max_abs_u)),
            ("caught", Node::Flag(self.caught)),
            ("catch_time", Node::Number(self.catch_time)),
            ("held_catch_time", Node::Number(self.held_catch_time)),
            ("lost_after_catch", Node::Flag(self.lost_after_catch)),
            ("catches", Node::Count(self.catches)),
            ("max_abs_alpha_deg", Node::Number(self.max_abs_alpha_deg)),
            ("max_abs_u_balance", Node::Number(self.max_abs_u_balance)),
            ("upright_throughout", Node::Flag(self.upright_throughout)),
            (
                "waypoints_reached",
                Node::Count(self.waypoints_reached.map(|n| n as u64)),
            ),
            ("all_waypoints", Node::Flag(self.all_waypoints)),
            ("max_overshoot", Node::Number(self.max_overshoot)),
            ("max_settling_time", Node::Number(self.max_settling_time)),
            (
                "waypoints",
                Node::List(
                    self.waypoints
                        .iter()
                        .map(|w| {
                            Node::Map(vec![
                                ("waypoint_deg", Node::Number(Some(w.waypoint_deg))),
                                ("started", Node::Number(w.started)),
                                ("reached", Node::Flag(Some(w.reached))),
                                ("step_deg", Node::Number(w.step_deg)),
                                ("overshoot", Node::Number(w.overshoot)),
                                ("settling_time", Node::Number(w.settling_time)),
                            ])
                        })
                        .collect(),
                ),
            ),
            (
                "estimator_rms_after_1s",
                state_map(self.estimator_rms_after_1s.as_ref()),
            ),
            (
                "estimator_converged_at",
                Node::Number(self.estimator_converged_at),
            ),
            (
                "estimator_warnings",
                Node::Count(Some(self.estimator_warnings)),
            ),
            (
                "requirements",
                Node::Map(vec![
                    ("alpha_below_15deg", Node::Flag(r.alpha_below_15deg)),
                    ("voltage_within_6V", Node::Flag(r.voltage_within_6v)),
                    ("overshoot_below_5pct", Node::Flag(r.overshoot_below_5pct)),
                    ("settling_below_2s", Node::Flag(r.settling_below_2s)),
                ]),
            ),
            ("final_state", state_map(Some(&self.final_state))),
        ]);
        Node::Map(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::model::{Pendulum, State};
    use crate::sim::closed_loop::{ClosedLoop, LoopConfig};
    use std::f64::consts::PI;

    fn swing(seconds: f64) -> LoopConfig {
        let mut c = LoopConfig {
            duration: seconds,
            ..LoopConfig::default()
        };
        c.plant.x0 = State::new(0.0, PI + 0.5, 0.0, 0.0);
        c.swing_up.enabled = true;
        c
    }

    fn run(c: &LoopConfig) -> (LoopResult, Summary) {
        let m = Pendulum::paper();
        let r = ClosedLoop::new(m, m, c.clone()).unwrap().run();
        let s = summarize_rows(c, Basis::TrueState, &r);
        (r, s)
    }

    #[test]
    fn swing_up_waypoints_are_judged_against_the_tracked_targets() {
        let (r, s) = run(&swing(25.0));
        assert!(r.error.is_none());
        assert_eq!(s.caught, Some(true));
        assert_eq!(s.success, Some(true));
        assert_eq!(s.waypoints_reached, Some(4));
        assert!(s.waypoints.iter().all(|w| w.reached), "{:?}", s.waypoints);
        for w in &s.waypoints {
            let o = w.overshoot.unwrap();
            assert!(o < 0.2, "overshoot {o} of {w:?}");
            assert!(w.settling_time.is_some(), "{w:?}");
        }
        // The targets were moved by whole turns: the steps are the waypoints' differences.
        let steps: Vec<f64> = s.waypoints[1..]
            .iter()
            .map(|w| w.step_deg.unwrap())
            .collect();
        for (got, want) in steps.iter().zip([-90.0, 105.0, -75.0]) {
            assert!((got - want).abs() < 1e-9, "{steps:?}");
        }
    }

    #[test]
    fn open_loop_runs_have_no_balance_requirements() {
        let mut c = LoopConfig {
            duration: 1.0,
            ..LoopConfig::default()
        };
        c.controller.enabled = false;
        c.plant.x0 = State::new(0.0, 0.3, 0.0, 0.0);
        let (_, s) = run(&c);
        assert_eq!(s.success, None);
        assert_eq!(s.requirements, Requirements::default());
        assert!(s.max_abs_alpha_deg.is_none() && s.waypoints.is_empty());
    }

    fn names(prefix: &str, n: &Node, out: &mut Vec<String>) {
        match n {
            Node::Map(entries)
                if !entries.is_empty()
                    && prefix != "estimator_rms_after_1s"
                    && prefix != "final_state" =>
            {
                for (k, v) in entries {
                    let key = if prefix.is_empty() {
                        k.to_string()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    names(&key, v, out);
                }
            }
            Node::List(items) => {
                for it in items.iter().take(1) {
                    names(&format!("{prefix}[]"), it, out);
                }
            }
            _ => out.push(prefix.to_string()),
        }
    }

    #[test]
    fn every_metric_is_documented_once() {
        let (_, s) = run(&swing(3.0));
        let mut got = Vec::new();
        names("", &s.to_node(), &mut got);
        let listed: Vec<String> = METRICS.iter().map(|(n, _, _)| n.to_string()).collect();
        assert_eq!(got, listed);
    }

    #[test]
    fn summary_matches_a_direct_reading_of_the_rows() {
        let c = swing(6.0);
        let (r, s) = run(&c);
        let rows: Vec<&[f64]> = r.rows.chunks(NCOL).collect();
        let first = rows.iter().position(|row| row[col::MODE] == 1.0).unwrap();
        assert_eq!(s.catch_time, Some(rows[first][col::T]));
        let max_u = rows.iter().map(|row| row[col::U].abs()).fold(0.0, f64::max);
        assert_eq!(s.max_abs_u, Some(max_u));
        let max_a = rows[first..]
            .iter()
            .map(|row| wrap_angle(row[col::X + 1]).abs())
            .fold(0.0, f64::max);
        assert_eq!(s.max_abs_alpha_deg, Some(max_a.to_degrees()));
        assert_eq!(s.final_state[0], rows.last().unwrap()[col::X]);
    }
}
