//! `RotpenReference`: the waypoint reference generator (`rotpen_core::blocks::ReferenceGenerator`)
//! with the hold rule and the a / (s + a) filter. Direct feedthrough: its outputs at t_k are
//! the committed generator's output (or, before it runs, the seen arm angle); `do_step` then
//! applies the hold rule to the state seen at t_k and advances the filter by the step.
//!
//! `enable` starts it: unconnected (start 1) it runs from t = 0 with the filter at
//! `theta_ref_0`; wired to the swing-up's `mode` it starts at the catch, from the arm angle
//! of that moment with the waypoints moved by the nearest whole turns (`start_at_arm`) — the
//! closed loop's hand-over. It keeps running once started.

use super::common::{self, state};
use crate::checks;
use crate::model::{Model, StepError, UnitDef, Values, Var, DEFAULT_EXPERIMENT};
use rotpen_core::blocks::{ReferenceConfig, ReferenceGenerator};

/// Waypoint parameter rows (`n_waypoints` of them are used).
pub const MAX_WAYPOINTS: usize = 8;

const X: usize = 1; // 4 inputs: the state seen
const ENABLE: usize = 5;
const THETA_REF: usize = 6;
const INDEX: usize = 7;
const FINISHED: usize = 8;
const WAYPOINT: usize = 9;
const N_WAYPOINTS: usize = 10;
const WAYPOINTS: usize = 11; // MAX_WAYPOINTS rows
const POSITION_TOL: usize = WAYPOINTS + MAX_WAYPOINTS;
const ALPHA_TOL: usize = POSITION_TOL + 1;
const SPEED_TOL: usize = ALPHA_TOL + 1;
const HOLD_TIME: usize = SPEED_TOL + 1;
const BANDWIDTH: usize = HOLD_TIME + 1;
const THETA_REF_0: usize = BANDWIDTH + 1;
const START_AT_ARM: usize = THETA_REF_0 + 1;

// Internal slots: the generator's state, then whether it runs.
const GEN: usize = 0;
const RUNNING: usize = ReferenceGenerator::SLOTS;

pub static DEF: UnitDef = UnitDef {
    name: "RotpenReference",
    description: "Arm-angle waypoints advanced by the hold rule, theta_ref filtered by a/(s+a) \
                  (the rotpen_core reference generator)",
    model_exchange: false,
    directional_derivatives: false,
    variables,
    n_internal: ReferenceGenerator::SLOTS + 1,
    create,
    default_experiment: DEFAULT_EXPERIMENT,
};

fn variables() -> Vec<Var> {
    let d = ReferenceConfig::default();
    let mut v = Vec::new();
    common::state_inputs(&mut v, "x", "State seen by the controller");
    v.extend([
        Var::input(
            "enable",
            "Start (and keep running) when != 0: leave at 1 to run from t = 0, or wire the swing-up's mode",
            1.0,
        )
        .integer(),
        Var::output("theta_ref", "Filtered arm reference (the seen arm angle until started)")
            .unit("rad")
            .depends_on(&[X, ENABLE]),
        Var::output("waypoint_index", "Index of the current waypoint, from 0 (-1 until started)")
            .integer()
            .depends_on(&[ENABLE]),
        Var::output("finished", "The last waypoint has been held for the hold time")
            .boolean()
            .depends_on(&[]),
        Var::output("waypoint", "The current (unfiltered) waypoint, turn offset included")
            .unit("rad")
            .depends_on(&[X, ENABLE]),
        Var::parameter("n_waypoints", "Number of waypoints used (waypoint[1] ... waypoint[n])", d.waypoints.len() as f64)
            .integer()
            .min(1.0)
            .max(MAX_WAYPOINTS as f64),
    ]);
    for i in 0..MAX_WAYPOINTS {
        let start = d.waypoints.get(i).copied().unwrap_or(0.0);
        v.push(
            Var::parameter(&format!("waypoint[{}]", i + 1), "Arm-angle waypoint", start)
                .unit("rad"),
        );
    }
    v.extend([
        Var::parameter("position_tol", "Arrived: |theta - waypoint| below this", d.position_tol)
            .unit("rad")
            .min(0.0),
        Var::parameter("alpha_tol", "Arrived: |alpha| below this", d.alpha_tol).unit("rad").min(0.0),
        Var::parameter("speed_tol", "Arrived: |theta_dot| and |alpha_dot| below this", d.speed_tol)
            .unit("rad/s")
            .min(0.0),
        Var::parameter("hold_time", "How long arrival must hold before the next waypoint", d.hold_time)
            .unit("s")
            .min(0.0),
        Var::parameter("filter_bandwidth", "Pole a of the reference filter a / (s + a)", d.filter_bandwidth)
            .unit("rad/s")
            .min(0.0),
        Var::parameter("theta_ref_0", "Initial filter output when started without start_at_arm", 0.0).unit("rad"),
        Var::parameter(
            "start_at_arm",
            "On start, begin the filter at the seen arm angle and move the waypoints by the nearest whole turns",
            0.0,
        )
        .boolean(),
    ]);
    v
}

struct Reference {
    proto: ReferenceGenerator,
    theta_ref_0: f64,
    start_at_arm: bool,
}

fn create(v: &Values) -> Result<Box<dyn Model>, String> {
    let n = v.int(N_WAYPOINTS) as usize;
    if !(1..=MAX_WAYPOINTS).contains(&n) {
        return Err(format!(
            "n_waypoints must be in 1..={MAX_WAYPOINTS}, got {n}"
        ));
    }
    let config = ReferenceConfig {
        waypoints: (0..n).map(|i| v.real(WAYPOINTS + i)).collect(),
        position_tol: v.real(POSITION_TOL),
        alpha_tol: v.real(ALPHA_TOL),
        speed_tol: v.real(SPEED_TOL),
        hold_time: v.real(HOLD_TIME),
        filter_bandwidth: v.real(BANDWIDTH),
    };
    Ok(Box::new(Reference {
        proto: ReferenceGenerator::new(config)?,
        theta_ref_0: v.real(THETA_REF_0),
        start_at_arm: v.boolean(START_AT_ARM),
    }))
}

impl Reference {
    /// The generator as committed, started now if `enable` asks for it; None while waiting.
    fn current(&self, v: &Values) -> Option<ReferenceGenerator> {
        let mut g = self.proto.clone();
        if v.internal[RUNNING] != 0.0 {
            g.load(&common::slots(v, GEN));
        } else if v.int(ENABLE) != 0 {
            if self.start_at_arm {
                g.reset_near(v.real(X));
            } else {
                g.reset(self.theta_ref_0);
            }
        } else {
            return None;
        }
        Some(g)
    }
}

impl Model for Reference {
    fn initialize(&self, v: &mut Values, _t0: f64) -> Result<(), String> {
        let mut g = self.proto.clone();
        g.reset(self.theta_ref_0);
        common::store(v, GEN, &g.save());
        v.internal[RUNNING] = 0.0;
        Ok(())
    }

    fn evaluate(&self, v: &mut Values, _t: f64) {
        match self.current(v) {
            Some(g) => {
                let o = g.output();
                v.var[THETA_REF] = o.theta_ref;
                v.var[INDEX] = o.index as f64;
                v.var[FINISHED] = f64::from(u8::from(o.finished));
                v.var[WAYPOINT] = o.waypoint;
            }
            None => {
                v.var[THETA_REF] = v.real(X);
                v.var[INDEX] = -1.0;
                v.var[FINISHED] = 0.0;
                v.var[WAYPOINT] = v.real(X);
            }
        }
    }

    fn do_step(&self, v: &mut Values, _t: f64, h: f64) -> Result<(), StepError> {
        if let Some(mut g) = self.current(v) {
            g.step(&state(v, X), h);
            common::store(v, GEN, &g.save());
            v.internal[RUNNING] = 1.0;
        }
        Ok(())
    }

    fn check_state(&self, v: &Values) -> Result<(), String> {
        let n = v.int(N_WAYPOINTS) as usize;
        checks::reference("generator", &v.internal[GEN..RUNNING], n)?;
        checks::flag("running", v.internal[RUNNING])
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
        assert_eq!(name(X + 3), "x.alpha_dot");
        assert_eq!(name(ENABLE), "enable");
        assert_eq!(name(WAYPOINT), "waypoint");
        assert_eq!(name(WAYPOINTS + MAX_WAYPOINTS - 1), "waypoint[8]");
        assert_eq!(name(START_AT_ARM), "start_at_arm");
        assert_eq!(s.vars.len(), START_AT_ARM + 1);
    }
}
