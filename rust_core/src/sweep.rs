//! Batch closed loop for sweeps: N independent cases (each its own plant parameters and
//! [`LoopConfig`]) run in parallel with rayon, each reduced to a compact [`Summary`] while its
//! rows stream through [`ClosedLoop::run_with`] (no recording beyond what the estimator RMS
//! needs).
//!
//! The summary is defined to be *exactly* what `rotpen.metrics.compute` reads off a full
//! recording (same wrapping, the same comparisons, numpy's pairwise summation for the RMS), so
//! a case of a sweep and the single run of the same scenario give bit-identical numbers.
//! [`summarize_rows`] computes it from recorded rows; [`run_case`] and [`run_cases`] stream.

use crate::closed_loop::{ClosedLoop, LoopConfig, LoopResult, NCOL};
use crate::model::Pendulum;
use rayon::prelude::*;
use std::f64::consts::PI;

/// Degrees to radians as `rotpen.metrics.DEG` (np.pi / 180.0).
pub const DEG: f64 = PI / 180.0;
/// |alpha| beyond which a caught pendulum counts as lost (metrics.compute: 90 deg).
const LOST_ANGLE: f64 = 90.0 * DEG;
/// The paper's |alpha| requirement (15 deg).
const UPRIGHT_ANGLE: f64 = 15.0 * DEG;
const SETTLING_BAND: f64 = 0.02;
const CONVERGED_TOL: f64 = 1e-3;
/// The estimator RMS is taken over t >= this.
const RMS_FROM: f64 = 1.0;

// Columns of a record row (closed_loop::COLUMNS).
const T: usize = 0;
const X: usize = 1;
const U: usize = 5;
const XHAT: usize = 7;
const MODE: usize = 13;
const WAYPOINT: usize = 14;

/// Angle wrapped to (-pi, pi] exactly as `metrics.wrap` (np.mod(a + pi, 2 pi) - pi, -pi -> pi).
pub fn wrap_np(a: f64) -> f64 {
    let b = 2.0 * PI;
    let mut m = (a + PI) % b; // C fmod, as numpy's npy_remainder starts with
    if m != 0.0 {
        if m < 0.0 {
            m += b;
        }
    } else {
        m = 0.0; // copysign(0, b) with b > 0
    }
    let w = m - PI;
    if w == -PI {
        PI
    } else {
        w
    }
}

/// np.max semantics on a running maximum: NaN propagates.
fn nan_max(acc: f64, v: f64) -> f64 {
    if acc.is_nan() || v.is_nan() {
        f64::NAN
    } else if v > acc {
        v
    } else {
        acc
    }
}

/// numpy's pairwise summation of a contiguous float64 array (`DOUBLE_pairwise_sum`), so that
/// a mean here is bit-identical to `np.mean` there.
pub fn pairwise_sum(a: &[f64]) -> f64 {
    let n = a.len();
    if n < 8 {
        let mut res = 0.0;
        for v in a {
            res += v;
        }
        res
    } else if n <= 128 {
        let mut r = [0.0; 8];
        r.copy_from_slice(&a[..8]);
        let mut i = 8;
        while i < n - (n % 8) {
            for j in 0..8 {
                r[j] += a[i + j];
            }
            i += 8;
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        while i < n {
            res += a[i];
            i += 1;
        }
        res
    } else {
        let mut n2 = n / 2;
        n2 -= n2 % 8;
        pairwise_sum(&a[..n2]) + pairwise_sum(&a[n2..])
    }
}

/// Per waypoint, as in `metrics.waypoint_metrics`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct WaypointSummary {
    /// The waypoint in degrees (config value / DEG).
    pub waypoint_deg: f64,
    /// Time it became active; None if never.
    pub started: Option<f64>,
    /// Left for the next waypoint.
    pub reached: bool,
    pub step_deg: f64,
    pub overshoot: f64,
    /// 2 % settling time from its start; None if it never settled within the band.
    pub settling_time: Option<f64>,
}

/// What a sweep keeps of one case.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Summary {
    /// Why the case never ran (bad parameters or configuration); every other field is default.
    pub invalid: Option<String>,
    pub steps: usize,
    /// Why the run stopped early, if it did.
    pub error: Option<String>,
    pub estimator_warnings: u64,
    pub reference_finished: bool,
    /// NaN if no row was recorded.
    pub max_abs_u: f64,
    /// Swing-up cases only (None otherwise).
    pub caught: Option<bool>,
    pub catch_time: Option<f64>,
    pub lost_after_catch: Option<bool>,
    /// Number of hand-overs to balance; only when caught.
    pub catches: Option<u64>,
    /// Over the balancing phase (from the first catch with a swing-up), None if it never began.
    pub max_abs_alpha_deg: Option<f64>,
    pub max_abs_u_balance: Option<f64>,
    pub upright_throughout: bool,
    /// State-feedback cases only (empty otherwise).
    pub waypoints: Vec<WaypointSummary>,
    pub has_controller: bool,
    /// Estimator cases only: RMS of x - x_hat over t >= 1 s (alpha wrapped).
    pub estimator_rms_after_1s: Option<[f64; 4]>,
    /// First time from which max(|theta err|, |alpha err|) stays < 1e-3; None if never.
    pub estimator_converged_at: Option<f64>,
    /// The state of the last recorded row.
    pub final_state: [f64; 4],
}

impl Summary {
    pub fn invalid(reason: impl Into<String>) -> Self {
        Self {
            invalid: Some(reason.into()),
            max_abs_u: f64::NAN,
            final_state: [f64::NAN; 4],
            ..Self::default()
        }
    }
}

#[derive(Debug, Clone)]
struct WaypointAcc {
    k0: Option<usize>,
    t0: f64,
    target: f64,
    step: f64,
    sign: f64,
    max_signed_err: f64,
    any_outside: bool,
    last_was_outside: bool,
    t_after_outside: f64,
}

impl WaypointAcc {
    fn new(target: f64) -> Self {
        Self {
            k0: None,
            t0: f64::NAN,
            target,
            step: 0.0,
            sign: 0.0,
            max_signed_err: f64::NEG_INFINITY,
            any_outside: false,
            last_was_outside: false,
            t_after_outside: f64::NAN,
        }
    }
}

/// Reduces a stream of record rows to a [`Summary`]; reuse it across cases (`reset`), its
/// buffers keep their capacity.
#[derive(Debug, Clone)]
pub struct Summarizer {
    swing: bool,
    controller: bool,
    estimator: bool,
    k: usize,
    max_abs_u: f64,
    prev_mode: f64,
    catch_k: Option<usize>,
    catch_time: f64,
    catches: u64,
    lost: bool,
    balancing: bool,
    max_abs_alpha: f64,
    max_abs_u_balance: f64,
    upright: bool,
    waypoints: Vec<WaypointAcc>,
    /// The waypoint whose segment is open.
    current: Option<usize>,
    err_sq: [Vec<f64>; 4],
    conv_any_above: bool,
    conv_last_above: bool,
    conv_t_after: f64,
    last_state: [f64; 4],
}

impl Summarizer {
    pub fn new(config: &LoopConfig) -> Self {
        let mut s = Self {
            swing: false,
            controller: false,
            estimator: false,
            k: 0,
            max_abs_u: f64::NEG_INFINITY,
            prev_mode: 0.0,
            catch_k: None,
            catch_time: f64::NAN,
            catches: 0,
            lost: false,
            balancing: false,
            max_abs_alpha: f64::NEG_INFINITY,
            max_abs_u_balance: f64::NEG_INFINITY,
            upright: true,
            waypoints: Vec::new(),
            current: None,
            err_sq: Default::default(),
            conv_any_above: false,
            conv_last_above: false,
            conv_t_after: f64::NAN,
            last_state: [f64::NAN; 4],
        };
        s.reset(config);
        s
    }

    /// Ready for a new case with this configuration (buffers keep their capacity).
    pub fn reset(&mut self, config: &LoopConfig) {
        let err_sq = std::mem::take(&mut self.err_sq);
        let mut wps = std::mem::take(&mut self.waypoints);
        wps.clear();
        wps.extend(
            config
                .reference
                .waypoints
                .iter()
                .map(|&w| WaypointAcc::new(w)),
        );
        *self = Self {
            swing: config.swing_up.is_some(),
            controller: config.controller.is_some(),
            estimator: config.estimator.is_some(),
            k: 0,
            max_abs_u: f64::NEG_INFINITY,
            prev_mode: 0.0,
            catch_k: None,
            catch_time: f64::NAN,
            catches: 0,
            lost: false,
            balancing: config.swing_up.is_none(),
            max_abs_alpha: f64::NEG_INFINITY,
            max_abs_u_balance: f64::NEG_INFINITY,
            upright: true,
            waypoints: wps,
            current: None,
            err_sq,
            conv_any_above: false,
            conv_last_above: false,
            conv_t_after: f64::NAN,
            last_state: [f64::NAN; 4],
        };
        for v in &mut self.err_sq {
            v.clear();
        }
    }

    pub fn push(&mut self, row: &[f64; NCOL]) {
        let k = self.k;
        let t = row[T];
        let u_abs = row[U].abs();
        self.max_abs_u = nan_max(self.max_abs_u, u_abs);
        let alpha_w = wrap_np(row[X + 1]);
        let alpha_abs = alpha_w.abs();
        if self.swing {
            let mode = row[MODE];
            if mode == 1.0 {
                if self.catch_k.is_none() {
                    self.catch_k = Some(k);
                    self.catch_time = t;
                    self.balancing = true;
                }
                // np.diff(mode) > 0, plus mode[0] == 1
                if k == 0 || mode - self.prev_mode > 0.0 {
                    self.catches += 1;
                }
            }
            if self.catch_k.is_some() && (mode == 0.0 || alpha_abs > LOST_ANGLE) {
                self.lost = true;
            }
            self.prev_mode = mode;
        }
        if self.balancing {
            self.max_abs_alpha = nan_max(self.max_abs_alpha, alpha_abs);
            self.max_abs_u_balance = nan_max(self.max_abs_u_balance, u_abs);
            // np.all(x < limit): False for NaN
            if !(alpha_abs < UPRIGHT_ANGLE) {
                self.upright = false;
            }
        }
        if self.controller {
            let idx = row[WAYPOINT];
            if idx.is_finite() {
                let i = idx as usize;
                if self.current != Some(i) && i < self.waypoints.len() && idx == i as f64 {
                    self.current = Some(i);
                    let prev = if i > 0 {
                        self.waypoints[i - 1].target
                    } else {
                        row[X]
                    };
                    let w = &mut self.waypoints[i];
                    if w.k0.is_none() {
                        w.k0 = Some(k);
                        w.t0 = t;
                        w.step = w.target - prev;
                        w.sign = if w.step > 0.0 {
                            1.0
                        } else if w.step < 0.0 {
                            -1.0
                        } else if w.step == 0.0 {
                            0.0
                        } else {
                            f64::NAN
                        };
                    }
                }
                if let Some(i) = self.current.filter(|&c| idx == c as f64) {
                    let w = &mut self.waypoints[i];
                    let err = row[X] - w.target;
                    w.max_signed_err = nan_max(w.max_signed_err, w.sign * err);
                    if err.abs() > SETTLING_BAND * w.step.abs() {
                        w.any_outside = true;
                        w.last_was_outside = true;
                    } else if w.last_was_outside {
                        w.last_was_outside = false;
                        w.t_after_outside = t;
                    }
                }
            }
        }
        if self.estimator {
            let mut e = [0.0; 4];
            for (j, ej) in e.iter_mut().enumerate() {
                *ej = row[X + j] - row[XHAT + j];
            }
            e[1] = wrap_np(e[1]);
            if t >= RMS_FROM {
                for (buf, ej) in self.err_sq.iter_mut().zip(e) {
                    buf.push(ej * ej);
                }
            }
            let angle_err = nan_max(e[0].abs(), e[1].abs());
            // angle_err >= 1e-3 is False for NaN
            if angle_err >= CONVERGED_TOL {
                self.conv_any_above = true;
                self.conv_last_above = true;
            } else if self.conv_last_above {
                self.conv_last_above = false;
                self.conv_t_after = t;
            }
        }
        self.last_state = [row[X], row[X + 1], row[X + 2], row[X + 3]];
        self.k += 1;
    }

    /// The summary of the rows pushed so far, with the run's own report.
    pub fn finish(&self, result: &LoopResult) -> Summary {
        let none_if_empty = |v: f64| if self.k == 0 { f64::NAN } else { v };
        let mut s = Summary {
            invalid: None,
            steps: result.steps,
            error: result.error.clone(),
            estimator_warnings: result.estimator_warnings,
            reference_finished: result.reference_finished,
            max_abs_u: none_if_empty(self.max_abs_u),
            has_controller: self.controller,
            final_state: self.last_state,
            ..Summary::default()
        };
        if self.swing {
            s.caught = Some(self.catch_k.is_some());
            s.catch_time = self.catch_k.map(|_| self.catch_time);
            s.lost_after_catch = self.catch_k.map(|_| self.lost);
            s.catches = self.catch_k.map(|_| self.catches);
        }
        let began = self.balancing && self.k > 0;
        if began {
            s.max_abs_alpha_deg = Some(self.max_abs_alpha / DEG);
            s.max_abs_u_balance = Some(self.max_abs_u_balance);
        }
        s.upright_throughout = began && self.upright;
        if self.controller {
            let n = self.waypoints.len();
            s.waypoints = self
                .waypoints
                .iter()
                .enumerate()
                .map(|(i, w)| {
                    let started = w.k0.is_some();
                    let mut ws = WaypointSummary {
                        waypoint_deg: w.target / DEG,
                        ..WaypointSummary::default()
                    };
                    if started {
                        ws.started = Some(w.t0);
                        ws.reached = i + 1 < n && self.waypoints[i + 1].k0.is_some();
                        ws.step_deg = w.step / DEG;
                        ws.overshoot = if w.step != 0.0 {
                            // Python: max(0.0, x) is x only if x > 0.0
                            let m = if w.max_signed_err > 0.0 {
                                w.max_signed_err
                            } else {
                                0.0
                            };
                            m / w.step.abs()
                        } else {
                            0.0
                        };
                        ws.settling_time = if !w.any_outside {
                            Some(0.0)
                        } else if w.last_was_outside {
                            None
                        } else {
                            Some(w.t_after_outside - w.t0)
                        };
                    }
                    ws
                })
                .collect();
        }
        if self.estimator {
            let mut rms = [0.0; 4];
            for (r, buf) in rms.iter_mut().zip(&self.err_sq) {
                *r = (pairwise_sum(buf) / buf.len() as f64).sqrt();
            }
            s.estimator_rms_after_1s = Some(rms);
            s.estimator_converged_at = if !self.conv_any_above {
                Some(0.0)
            } else if self.conv_last_above {
                None
            } else {
                Some(self.conv_t_after)
            };
        }
        s
    }
}

/// The summary computed from a recorded run (`ClosedLoop::run`).
pub fn summarize_rows(config: &LoopConfig, result: &LoopResult) -> Summary {
    let mut s = Summarizer::new(config);
    for row in result.rows.chunks_exact(NCOL) {
        s.push(row.try_into().expect("NCOL columns"));
    }
    s.finish(result)
}

/// One case: (plant model, loop configuration), or why it cannot run.
pub type Case = Result<(Pendulum, LoopConfig), String>;

/// Runs one case, streaming its rows into `summarizer` (reset here).
pub fn run_case(case: &Case, summarizer: &mut Summarizer) -> Summary {
    let (model, config) = match case {
        Ok(c) => c,
        Err(reason) => return Summary::invalid(reason.clone()),
    };
    let mut cl = match ClosedLoop::new(*model, config.clone()) {
        Ok(cl) => cl,
        Err(e) => return Summary::invalid(e),
    };
    summarizer.reset(config);
    let mut out = LoopResult::default();
    cl.run_with(|row| summarizer.push(row), &mut out);
    summarizer.finish(&out)
}

/// Runs every case in parallel (`threads` rayon threads; 0 = rayon's default, all cores) and
/// returns their summaries in order. Identical for any thread count.
pub fn run_cases(cases: &[Case], threads: usize) -> Result<Vec<Summary>, String> {
    let work = || {
        cases
            .par_iter()
            .with_max_len(1)
            .map_init(
                || Summarizer::new(&LoopConfig::tracking([0.0; 4], 0.0)),
                |s, case| run_case(case, s),
            )
            .collect()
    };
    if threads == 0 {
        Ok(work())
    } else {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| format!("thread pool: {e}"))?;
        Ok(pool.install(work))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blocks::SwingUpConfig;
    use crate::closed_loop::{EstimatorConfig, Feedback};
    use crate::params::Params;
    use crate::State;

    const K: [f64; 4] = [-13.98, 293.8, -8.33, 31.38];

    fn swing_case(mu: f64, u_max: f64, seconds: f64) -> (Pendulum, LoopConfig) {
        let mut cfg = LoopConfig::tracking(K, seconds);
        cfg.x0 = State::new(0.0, PI + 0.5, 0.0, 0.0);
        cfg.swing_up = Some(SwingUpConfig {
            mu,
            u_max,
            v_max: 6.0,
            ..SwingUpConfig::default()
        });
        (Pendulum::paper(), cfg)
    }

    fn cases() -> Vec<Case> {
        let mut v: Vec<Case> = Vec::new();
        for (mu, u_max) in [(1000.0, 6.0), (50.0, 2.0), (300.0, 10.0)] {
            v.push(Ok(swing_case(mu, u_max, 6.0)));
        }
        let mut noisy = LoopConfig::tracking(K, 8.0);
        noisy.sensor.noise_std = [2e-3, 2e-3];
        noisy.sensor.seed = 7;
        noisy.feedback = Feedback::Measured;
        v.push(Ok((Pendulum::paper(), noisy)));
        let mut ekf = swing_case(1000.0, 6.0, 6.0);
        ekf.1.estimator = Some(EstimatorConfig::Ekf(Default::default()));
        ekf.1.feedback = Feedback::Estimate;
        ekf.1.estimator_x0 = State::new(0.1, PI + 0.3, 0.0, 0.0);
        v.push(Ok(ekf));
        let mut bad = LoopConfig::tracking(K, 1.0);
        bad.plant_substeps = 0;
        v.push(Ok((Pendulum::paper(), bad)));
        v.push(Err("params.m_p: must be > 0".into()));
        v
    }

    fn bits(s: &Summary) -> String {
        // Debug of f64 is exact (shortest round-trip), so equal strings mean equal bits.
        format!("{s:?}")
    }

    #[test]
    fn batch_equals_single_runs_summarized_from_their_rows() {
        let cs = cases();
        for threads in [1, 2, 3] {
            let batch = run_cases(&cs, threads).unwrap();
            assert_eq!(batch.len(), cs.len());
            for (case, b) in cs.iter().zip(&batch) {
                let single = match case {
                    Ok((m, cfg)) => match ClosedLoop::new(*m, cfg.clone()) {
                        Ok(mut cl) => summarize_rows(cfg, &cl.run()),
                        Err(e) => Summary::invalid(e),
                    },
                    Err(e) => Summary::invalid(e.clone()),
                };
                assert_eq!(bits(b), bits(&single), "threads = {threads}");
            }
        }
    }

    #[test]
    fn invalid_cases_are_rows_with_their_reason() {
        let out = run_cases(&cases(), 2).unwrap();
        assert!(out[5].invalid.as_deref().unwrap().contains("substeps"));
        assert_eq!(out[6].invalid.as_deref(), Some("params.m_p: must be > 0"));
        assert!(out[..5].iter().all(|s| s.invalid.is_none()));
        let bad = Params {
            m_p: -1.0,
            ..Params::paper()
        };
        assert!(Pendulum::new(bad).is_err());
    }

    #[test]
    fn summary_matches_a_direct_reading_of_the_rows() {
        let (m, cfg) = swing_case(1000.0, 6.0, 6.0);
        let r = ClosedLoop::new(m, cfg.clone()).unwrap().run();
        let s = summarize_rows(&cfg, &r);
        let rows: Vec<&[f64]> = r.rows.chunks(NCOL).collect();
        let first = rows.iter().position(|row| row[MODE] == 1.0).unwrap();
        assert_eq!(s.catch_time, Some(rows[first][T]));
        assert_eq!(s.caught, Some(true));
        let max_u = rows.iter().map(|row| row[U].abs()).fold(0.0, f64::max);
        assert_eq!(s.max_abs_u, max_u);
        let max_a = rows[first..]
            .iter()
            .map(|row| wrap_np(row[2]).abs())
            .fold(0.0, f64::max);
        assert_eq!(s.max_abs_alpha_deg, Some(max_a / DEG));
        assert_eq!(s.final_state[0], rows.last().unwrap()[1]);
    }

    #[test]
    fn wrap_matches_numpy_conventions() {
        assert_eq!(wrap_np(PI), PI);
        assert_eq!(wrap_np(-PI), PI);
        assert_eq!(wrap_np(3.0 * PI), PI);
        assert!((wrap_np(PI + 0.5) - (0.5 - PI)).abs() < 1e-15);
        assert_eq!(wrap_np(0.25), 0.25);
        assert!((wrap_np(-7.0) - (-7.0 + 2.0 * PI)).abs() < 1e-15);
    }

    #[test]
    fn pairwise_sum_is_numpys_tree() {
        let v: Vec<f64> = (0..1000).map(|i| (i as f64 * 0.37).sin().powi(2)).collect();
        let naive: f64 = v.iter().sum();
        assert!((pairwise_sum(&v) - naive).abs() < 1e-10);
        assert_eq!(pairwise_sum(&v[..5]), v[..5].iter().sum::<f64>());
    }
}
