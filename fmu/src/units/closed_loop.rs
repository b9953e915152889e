//! `RotpenClosedLoop`: a whole scenario in one unit — `rotpen_core::ClosedLoop` (plant,
//! sensor, estimator, reference, state feedback, swing-up switch, input pulses), the loop the
//! Python API runs. No inputs; the outputs at t_k are record row k of the loop (the state at
//! t_k and the input u_k computed from it). A communication step must be a whole number of
//! control periods `dt`; each period is one `ClosedLoop::tick`.
//!
//! Values a run records as NaN are output as 0 (estimates without an estimator, theta_ref
//! without a controller) and -1 (waypoint before the reference starts).

use super::common::{self, ESTIMATOR_ROWS};
use crate::checks;
use crate::model::{Model, StepError, UnitDef, Values, Var, DEFAULT_EXPERIMENT};
use rotpen_core::blocks::Estimator;
use rotpen_core::blocks::{ReferenceConfig, SensorConfig, StateFeedback, SwingUpConfig};
use rotpen_core::closed_loop::{Feedback, LoopConfig, Pulse, NCOL};
use rotpen_core::rng::Rng;
use rotpen_core::ClosedLoop;
use std::sync::Mutex;

/// Record columns after `t`, output in this order (mode and waypoint as Integers).
const SIGNALS: [(&str, &str, &str); 14] = [
    ("theta", "rad", "Arm angle (plant state)"),
    ("alpha", "rad", "Pendulum angle, 0 upright (plant state)"),
    ("theta_dot", "rad/s", "Arm angular velocity (plant state)"),
    (
        "alpha_dot",
        "rad/s",
        "Pendulum angular velocity (plant state)",
    ),
    ("u", "V", "Plant input voltage over [t, t + dt)"),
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
    (
        "waypoint",
        "",
        "Current waypoint index (-1 before the reference starts)",
    ),
];
pub const MAX_WAYPOINTS: usize = 8;
pub const MAX_PULSES: usize = 4;

const OUT: usize = 1; // 14 signal outputs
const FINISHED: usize = OUT + 14;
const WARNINGS: usize = FINISHED + 1;
const DT: usize = WARNINGS + 1;
const PLANT_SUBSTEPS: usize = DT + 1;
const X0: usize = PLANT_SUBSTEPS + 1; // 4
const NOISE: usize = X0 + 4; // 2
const QUANTIZATION: usize = NOISE + 2;
const SEED: usize = QUANTIZATION + 1;
const FEEDBACK: usize = SEED + 1;
const CONTROLLER: usize = FEEDBACK + 1;
const K: usize = CONTROLLER + 1; // 4
const V_MAX: usize = K + 4;
const ESTIMATOR: usize = V_MAX + 1;
const EST: usize = ESTIMATOR + 1; // ESTIMATOR_ROWS
const N_WAYPOINTS: usize = EST + ESTIMATOR_ROWS;
const WAYPOINTS: usize = N_WAYPOINTS + 1; // MAX_WAYPOINTS
const REF_TOLS: usize = WAYPOINTS + MAX_WAYPOINTS; // 5: position, alpha, speed, hold, bandwidth
const SWING_UP: usize = REF_TOLS + 5;
const SWING: usize = SWING_UP + 1; // 7: mu, u_max, v_max, catch, energy tol, arm speed, release
const N_PULSES: usize = SWING + 7;
const PULSES: usize = N_PULSES + 1; // 3 * MAX_PULSES
const PARAMS: usize = PULSES + 3 * MAX_PULSES; // NUM_PARAMS
#[cfg(test)]
const END: usize = PARAMS + rotpen_core::NUM_PARAMS;

// Internal slots: the loop's state, then the record row at the current time.
const LOOP: usize = 0;
const ROW: usize = ClosedLoop::STATE_SLOTS;
/// The reference's `finished` flag in `ClosedLoop::save_state`.
const REFERENCE_FINISHED: usize = 5 + Rng::SLOTS + Estimator::SLOTS + 3;

pub static DEF: UnitDef = UnitDef {
    name: "RotpenClosedLoop",
    description: "A whole rotpen scenario in one unit: plant, sensor, estimator, reference, state \
                  feedback, swing-up switch (rotpen_core::ClosedLoop, one tick per dt)",
    model_exchange: false,
    directional_derivatives: false,
    variables,
    n_internal: ClosedLoop::STATE_SLOTS + NCOL,
    create,
    default_experiment: DEFAULT_EXPERIMENT,
};

fn variables() -> Vec<Var> {
    let mut v = Vec::new();
    for (name, unit, desc) in SIGNALS {
        let row = Var::output(name, desc).depends_on(&[]);
        v.push(if unit.is_empty() {
            row.integer()
        } else {
            row.unit(unit)
        });
    }
    v.push(
        Var::output("finished", "The reference has held its last waypoint")
            .boolean()
            .depends_on(&[]),
    );
    v.push(
        Var::output(
            "estimator_warnings",
            "Estimator steps with a recoverable problem (failed placement)",
        )
        .integer()
        .depends_on(&[]),
    );
    v.push(
        Var::parameter(
            "dt",
            "Control period (communication steps are whole multiples)",
            1e-3,
        )
        .unit("s")
        .min(1e-9),
    );
    v.push(
        Var::parameter("plant_substeps", "RK4 substeps of the plant per dt", 2.0)
            .integer()
            .min(1.0)
            .max(10000.0),
    );
    common::state_parameters(&mut v, "x0", "Initial plant state", [0.0; 4]);
    for (i, n) in ["theta", "alpha"].iter().enumerate() {
        v.push(
            Var::parameter(
                &format!("sensor.noise_std[{}]", i + 1),
                &format!("Noise std dev on {n}"),
                0.0,
            )
            .unit("rad")
            .min(0.0),
        );
    }
    v.push(
        Var::parameter("sensor.quantization", "Encoder resolution (0: none)", 0.0)
            .unit("rad")
            .min(0.0),
    );
    v.push(
        Var::parameter("sensor.seed", "Seed of the sensor noise", 0.0)
            .integer()
            .min(0.0),
    );
    v.push(
        Var::parameter(
            "feedback",
            "What the controller sees: 0 true state, 1 measured angles + true rates, 2 estimate",
            0.0,
        )
        .integer()
        .min(0.0)
        .max(2.0),
    );
    v.push(
        Var::parameter(
            "controller",
            "State feedback on (off: open loop, pulses only)",
            1.0,
        )
        .boolean(),
    );
    let k_paper = [-13.98, 293.8, -8.33, 31.38];
    let k_units = ["V/rad", "V/rad", "V s/rad", "V s/rad"];
    for i in 0..4 {
        v.push(
            Var::parameter(&format!("K[{}]", i + 1), "State-feedback gain", k_paper[i])
                .unit(k_units[i]),
        );
    }
    v.push(
        Var::parameter("v_max", "State-feedback saturation", 6.0)
            .unit("V")
            .min(0.0),
    );
    v.push(
        Var::parameter(
            "estimator",
            "0 none, 1 linear observer, 2 nonlinear observer, 3 EKF",
            0.0,
        )
        .integer()
        .min(0.0)
        .max(3.0),
    );
    common::estimator_parameters(&mut v, "estimator.");
    let r = ReferenceConfig::default();
    v.push(
        Var::parameter(
            "reference.n_waypoints",
            "Waypoints used",
            r.waypoints.len() as f64,
        )
        .integer()
        .min(1.0)
        .max(MAX_WAYPOINTS as f64),
    );
    for i in 0..MAX_WAYPOINTS {
        let w = r.waypoints.get(i).copied().unwrap_or(0.0);
        v.push(
            Var::parameter(
                &format!("reference.waypoint[{}]", i + 1),
                "Arm-angle waypoint",
                w,
            )
            .unit("rad"),
        );
    }
    v.extend([
        Var::parameter(
            "reference.position_tol",
            "Arrived: |theta - waypoint| below",
            r.position_tol,
        )
        .unit("rad")
        .min(0.0),
        Var::parameter("reference.alpha_tol", "Arrived: |alpha| below", r.alpha_tol)
            .unit("rad")
            .min(0.0),
        Var::parameter("reference.speed_tol", "Arrived: |rates| below", r.speed_tol)
            .unit("rad/s")
            .min(0.0),
        Var::parameter(
            "reference.hold_time",
            "Hold before the next waypoint",
            r.hold_time,
        )
        .unit("s")
        .min(0.0),
        Var::parameter(
            "reference.filter_bandwidth",
            "Reference filter pole a",
            r.filter_bandwidth,
        )
        .unit("rad/s")
        .min(0.0),
    ]);
    let s = SwingUpConfig::default();
    v.push(Var::parameter("swing_up", "Energy swing-up and switch on", 0.0).boolean());
    v.extend([
        Var::parameter("swing_up.mu", "Energy gain", s.mu)
            .unit("m/(s^2 J)")
            .min(0.0),
        Var::parameter("swing_up.u_max", "Pivot acceleration limit", s.u_max)
            .unit("m/s^2")
            .min(0.0),
        Var::parameter("swing_up.v_max", "Voltage limit", s.v_max)
            .unit("V")
            .min(0.0),
        Var::parameter(
            "swing_up.catch_angle",
            "Catch below this |alpha|",
            s.catch_angle,
        )
        .unit("rad")
        .min(0.0),
        Var::parameter(
            "swing_up.catch_energy_tol",
            "... and |E - E_r| / E_r below this",
            s.catch_energy_tol,
        )
        .min(0.0),
        Var::parameter(
            "swing_up.catch_max_arm_speed",
            "... and |theta_dot| below this",
            s.catch_max_arm_speed,
        )
        .unit("rad/s")
        .min(0.0),
        Var::parameter(
            "swing_up.release_angle",
            "Release above this |alpha|",
            s.release_angle,
        )
        .unit("rad")
        .min(0.0),
    ]);
    v.push(
        Var::parameter("n_pulses", "Input pulses used", 0.0)
            .integer()
            .min(0.0)
            .max(MAX_PULSES as f64),
    );
    for i in 1..=MAX_PULSES {
        v.extend([
            Var::parameter(&format!("pulse[{i}].start"), "Pulse start", 0.0).unit("s"),
            Var::parameter(&format!("pulse[{i}].duration"), "Pulse duration", 0.0)
                .unit("s")
                .min(0.0),
            Var::parameter(
                &format!("pulse[{i}].amplitude"),
                "Pulse voltage added to u",
                0.0,
            )
            .unit("V"),
        ]);
    }
    common::physical_parameters(&mut v);
    v
}

struct Loop {
    cl: Mutex<ClosedLoop>,
    dt: f64,
}

fn config(v: &Values) -> Result<(rotpen_core::Pendulum, LoopConfig), String> {
    let model = common::pendulum(v, PARAMS)?;
    let dt = common::positive("dt", v.real(DT))?;
    let mut cfg = LoopConfig::tracking(common::vars(v, K), 0.0);
    cfg.dt = dt;
    cfg.steps = 0;
    cfg.plant_substeps = v.int(PLANT_SUBSTEPS).max(1) as u32;
    cfg.x0 = common::state(v, X0);
    cfg.sensor = SensorConfig {
        noise_std: common::vars(v, NOISE),
        quantization: v.real(QUANTIZATION),
        seed: v.int(SEED) as u64,
    };
    cfg.feedback = match v.int(FEEDBACK) {
        0 => Feedback::TrueState,
        1 => Feedback::Measured,
        _ => Feedback::Estimate,
    };
    cfg.controller = if v.boolean(CONTROLLER) {
        Some(StateFeedback::new(common::vars(v, K), v.real(V_MAX))?)
    } else {
        None
    };
    cfg.estimator = match v.int(ESTIMATOR) {
        0 => None,
        k => {
            let (c, x0, sub) = common::estimator_config(v, EST, k - 1, &model)?;
            cfg.estimator_x0 = x0;
            cfg.estimator_substeps = sub;
            Some(c)
        }
    };
    let n = v.int(N_WAYPOINTS).clamp(1, MAX_WAYPOINTS as i32) as usize;
    cfg.reference = ReferenceConfig {
        waypoints: (0..n).map(|i| v.real(WAYPOINTS + i)).collect(),
        position_tol: v.real(REF_TOLS),
        alpha_tol: v.real(REF_TOLS + 1),
        speed_tol: v.real(REF_TOLS + 2),
        hold_time: v.real(REF_TOLS + 3),
        filter_bandwidth: v.real(REF_TOLS + 4),
    };
    cfg.swing_up = v.boolean(SWING_UP).then(|| SwingUpConfig {
        mu: v.real(SWING),
        u_max: v.real(SWING + 1),
        v_max: v.real(SWING + 2),
        catch_angle: v.real(SWING + 3),
        catch_energy_tol: v.real(SWING + 4),
        catch_max_arm_speed: v.real(SWING + 5),
        release_angle: v.real(SWING + 6),
    });
    cfg.pulses = (0..v.int(N_PULSES).clamp(0, MAX_PULSES as i32) as usize)
        .map(|i| Pulse {
            start: v.real(PULSES + 3 * i),
            duration: v.real(PULSES + 3 * i + 1),
            amplitude: v.real(PULSES + 3 * i + 2),
        })
        .collect();
    Ok((model, cfg))
}

fn create(v: &Values) -> Result<Box<dyn Model>, String> {
    let (model, cfg) = config(v)?;
    let dt = cfg.dt;
    Ok(Box::new(Loop {
        cl: Mutex::new(ClosedLoop::new(model, cfg)?),
        dt,
    }))
}

impl Loop {
    /// Loads the committed loop, runs `ticks` ticks, then records the next row without
    /// committing it (a tick on a copy). Returns the new slots.
    fn run(
        &self,
        v: &Values,
        ticks: usize,
    ) -> Result<([f64; ClosedLoop::STATE_SLOTS], [f64; NCOL]), String> {
        let mut cl = self.cl.lock().unwrap_or_else(|p| p.into_inner());
        cl.load_state(&common::slots(v, LOOP));
        for _ in 0..ticks {
            cl.tick().map_err(|(_, e)| e)?;
        }
        let row = match cl.clone().tick() {
            Ok(row) | Err((Some(row), _)) => row,
            Err((None, e)) => return Err(e),
        };
        Ok((cl.save_state(), row))
    }

    fn commit(v: &mut Values, s: &[f64], row: &[f64]) {
        common::store(v, LOOP, s);
        common::store(v, ROW, row);
    }
}

impl Model for Loop {
    fn initialize(&self, v: &mut Values, _t0: f64) -> Result<(), String> {
        let mut cl = self.cl.lock().unwrap_or_else(|p| p.into_inner());
        cl.reset();
        common::store(v, LOOP, &cl.save_state());
        drop(cl);
        let (s, row) = self.run(v, 0)?;
        Self::commit(v, &s, &row);
        Ok(())
    }

    fn evaluate(&self, v: &mut Values, _t: f64) {
        for i in 0..14 {
            let x = v.internal[ROW + 1 + i];
            v.var[OUT + i] = if x.is_nan() {
                if i == 13 {
                    -1.0
                } else {
                    0.0
                }
            } else {
                x
            };
        }
        v.var[FINISHED] = v.internal[LOOP + REFERENCE_FINISHED];
        v.var[WARNINGS] = v.internal[LOOP + ClosedLoop::STATE_SLOTS - 1];
    }

    fn do_step(&self, v: &mut Values, t: f64, h: f64) -> Result<(), StepError> {
        let n = (h / self.dt).round();
        if n < 1.0 || (n * self.dt - h).abs() > 1e-9 * h {
            return Err(StepError::Error(format!(
                "the communication step {h} s is not a whole multiple of dt = {} s",
                self.dt
            )));
        }
        let (s, row) = self
            .run(v, n as usize)
            .map_err(|e| StepError::Discard(format!("closed loop from t = {t}: {e}")))?;
        Self::commit(v, &s, &row);
        Ok(())
    }

    fn check_state(&self, v: &Values) -> Result<(), String> {
        let n = v.int(N_WAYPOINTS).clamp(1, MAX_WAYPOINTS as i32) as usize;
        checks::closed_loop(&v.internal[LOOP..ROW], n)?;
        // The record row: NaN where a run records none (no estimator, no controller).
        let row = &v.internal[ROW..];
        match row.iter().position(|x| x.is_infinite()) {
            Some(i) => Err(format!("record row[{i}] = {} is infinite", row[i])),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::Spec;

    #[test]
    fn layout_constants_match_the_table() {
        let s = Spec::new(&DEF).unwrap();
        let name = |i: usize| s.vars[i].name.as_str();
        assert_eq!(name(OUT + 13), "waypoint");
        assert_eq!(name(DT), "dt");
        assert_eq!(name(X0 + 3), "x0.alpha_dot");
        assert_eq!(name(SEED), "sensor.seed");
        assert_eq!(name(V_MAX), "v_max");
        assert_eq!(name(EST), "estimator.pole_re[1]");
        assert_eq!(name(EST + ESTIMATOR_ROWS - 1), "estimator.ekf_p0[4]");
        assert_eq!(name(N_WAYPOINTS), "reference.n_waypoints");
        assert_eq!(name(REF_TOLS + 4), "reference.filter_bandwidth");
        assert_eq!(name(SWING + 6), "swing_up.release_angle");
        assert_eq!(name(PULSES + 11), "pulse[4].amplitude");
        assert_eq!(name(PARAMS), rotpen_core::PARAM_TABLE[0].name);
        assert_eq!(s.vars.len(), END);
    }
}
