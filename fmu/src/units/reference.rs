//! `RotpenReference`: the waypoint reference generator (`rotpen_core::control::ReferenceGenerator`)
//! with the hold rule and the a / (s + a) filter; its parameters are the core's
//! `ReferenceConfig` rows. Direct feedthrough: its outputs at t_k are the committed generator's
//! output (or, before it runs, the seen arm angle); `do_step` then applies the hold rule to the
//! state seen at t_k and advances the filter by the step.
//!
//! `enable` starts it: unconnected (start 1) it runs from t = 0 with the filter at
//! `theta_ref_0`; wired to the swing-up's `mode` it starts at the catch, from the arm angle
//! of that moment with the waypoints moved by the nearest whole turns (`start_at_arm`) — the
//! closed loop's hand-over. It keeps running once started.

use super::common::{self, state, Block, Table};
use crate::checks;
use crate::model::{Model, StepError, UnitDef, Values, Var, DEFAULT_EXPERIMENT};
use rotpen_core::control::{ReferenceConfig, ReferenceGenerator};
use std::sync::OnceLock;

struct Layout {
    vars: Vec<Var>,
    x: usize,
    enable: usize,
    theta_ref: usize,
    index: usize,
    finished: usize,
    waypoint: usize,
    config: Block,
    theta_ref_0: usize,
    start_at_arm: usize,
}

fn layout() -> &'static Layout {
    static L: OnceLock<Layout> = OnceLock::new();
    L.get_or_init(|| {
        let mut t = Table::default();
        let x = t.state_inputs("x", "State seen by the controller");
        let enable = t.push(
            Var::input(
                "enable",
                "Start (and keep running) when != 0: leave at 1 to run from t = 0, or wire the swing-up's mode",
                1.0,
            )
            .integer(),
        );
        let theta_ref = t.push(
            Var::output("theta_ref", "Filtered arm reference (the seen arm angle until started)")
                .unit("rad")
                .depends_on(&[x, enable]),
        );
        let index = t.push(
            Var::output("waypoint_index", "Index of the current waypoint, from 0 (-1 until started)")
                .integer()
                .depends_on(&[enable]),
        );
        let finished = t.push(
            Var::output("finished", "The last waypoint has been held for the hold time")
                .boolean()
                .depends_on(&[]),
        );
        let waypoint = t.push(
            Var::output("waypoint", "The current (unfiltered) waypoint, turn offset included")
                .unit("rad")
                .depends_on(&[x, enable]),
        );
        let config = t.config("", &ReferenceConfig::default(), &[]);
        // Waypoints, tolerances, hold time and filter: used from the next step on.
        t.tunable(config, |_| false);
        let theta_ref_0 = t.push(
            Var::parameter("theta_ref_0", "Initial filter output when started without start_at_arm", 0.0).unit("rad"),
        );
        let start_at_arm = t.push(
            Var::parameter(
                "start_at_arm",
                "On start, begin the filter at the seen arm angle and move the waypoints by the nearest whole turns",
                0.0,
            )
            .boolean(),
        );
        Layout { vars: t.vars, x, enable, theta_ref, index, finished, waypoint, config, theta_ref_0, start_at_arm }
    })
}

// Internal slots: the generator's state, then whether it runs.
const GEN: usize = 0;
const RUNNING: usize = ReferenceGenerator::SLOTS;

pub static DEF: UnitDef = UnitDef {
    name: "RotpenReference",
    description: "Arm-angle waypoints advanced by the hold rule, theta_ref filtered by a/(s+a) \
                  (the rotpen_core reference generator)",
    model_exchange: false,
    directional_derivatives: false,
    variables: || layout().vars.clone(),
    n_internal: ReferenceGenerator::SLOTS + 1,
    create,
    default_experiment: DEFAULT_EXPERIMENT,
};

struct Reference {
    proto: ReferenceGenerator,
    theta_ref_0: f64,
    start_at_arm: bool,
}

fn create(v: &Values) -> Result<Box<dyn Model>, String> {
    let l = layout();
    let config: ReferenceConfig = common::read(v, l.config, "", &[])?;
    Ok(Box::new(Reference {
        proto: ReferenceGenerator::new(config).map_err(|e| e.to_string())?,
        theta_ref_0: v.real(l.theta_ref_0),
        start_at_arm: v.boolean(l.start_at_arm),
    }))
}

impl Reference {
    /// The generator as committed, started now if `enable` asks for it; None while waiting.
    fn current(&self, v: &Values) -> Option<ReferenceGenerator> {
        let l = layout();
        let mut g = self.proto.clone();
        if v.internal[RUNNING] != 0.0 {
            g.load(&common::slots(v, GEN));
        } else if v.int(l.enable) != 0 {
            if self.start_at_arm {
                g.reset_near(v.real(l.x));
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
        let l = layout();
        match self.current(v) {
            Some(g) => {
                let o = g.output();
                v.var[l.theta_ref] = o.theta_ref;
                v.var[l.index] = o.index as f64;
                v.var[l.finished] = f64::from(u8::from(o.finished));
                v.var[l.waypoint] = o.waypoint;
            }
            None => {
                v.var[l.theta_ref] = v.real(l.x);
                v.var[l.index] = -1.0;
                v.var[l.finished] = 0.0;
                v.var[l.waypoint] = v.real(l.x);
            }
        }
    }

    fn do_step(&self, v: &mut Values, _t: f64, h: f64) -> Result<(), StepError> {
        if let Some(mut g) = self.current(v) {
            g.step(&state(v, layout().x), h);
            common::store(v, GEN, &g.save());
            v.internal[RUNNING] = 1.0;
        }
        Ok(())
    }

    fn check_state(&self, v: &Values) -> Result<(), String> {
        let n = self.proto.config.waypoints.len();
        checks::reference("generator", &v.internal[GEN..RUNNING], n)?;
        checks::flag("running", v.internal[RUNNING])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::Spec;

    #[test]
    fn the_layout_names_its_rows() {
        let s = Spec::new(&DEF).unwrap();
        let l = layout();
        let name = |i: usize| s.vars[i].name.as_str();
        assert_eq!(name(l.x + 3), "x.alpha_dot");
        assert_eq!(name(l.enable), "enable");
        assert_eq!(name(l.waypoint), "waypoint");
        assert_eq!(name(l.config.at), "waypoints.n");
        assert_eq!(name(l.config.at + l.config.len - 1), "filter_bandwidth");
        assert_eq!(name(l.start_at_arm), "start_at_arm");
        assert_eq!(s.vars.len(), l.start_at_arm + 1);
    }
}
