//! `RotpenStateFeedback`: V = sat_{v_max}(K (r - x)) with r = [theta_ref, 0, 0, 0] and the
//! alpha error wrapped (`rotpen_core::control::StateFeedback`). Its parameters are the core's
//! `StateFeedbackConfig` rows: K given (`K.given`), or placed at the poles (given, or from the
//! overshoot and settling specs) on the upright linearization of the physical parameters
//! below, exactly as a scenario does. Stateless, direct feedthrough.

use super::common::{self, state, Block, Table};
use crate::model::{Model, StepError, UnitDef, Values, Var, DEFAULT_EXPERIMENT};
use rotpen_core::control::{StateFeedback, StateFeedbackConfig};
use std::sync::OnceLock;

struct Layout {
    vars: Vec<Var>,
    theta_ref: usize,
    x: usize,
    v: usize,
    config: Block,
    params: usize,
}

fn layout() -> &'static Layout {
    static L: OnceLock<Layout> = OnceLock::new();
    L.get_or_init(|| {
        let mut t = Table::default();
        let theta_ref = t.push(Var::input("theta_ref", "Arm-angle reference", 0.0).unit("rad"));
        let x = t.state_inputs("x", "State seen by the controller");
        let v = t.push(
            Var::output("V", "Motor voltage command, saturated")
                .unit("V")
                .depends_on(&[theta_ref, x, x + 1, x + 2, x + 3]),
        );
        let config = t.config("", &StateFeedbackConfig::default(), &[]);
        // The gain (given or designed again from the poles or specs) and the limit: used at
        // once, the unit has no state.
        t.tunable(config, |_| false);
        let params = t.physical_parameters();
        Layout {
            vars: t.vars,
            theta_ref,
            x,
            v,
            config,
            params,
        }
    })
}

pub static DEF: UnitDef = UnitDef {
    name: "RotpenStateFeedback",
    description: "State feedback V = sat(K (r - x)), r = [theta_ref, 0, 0, 0], alpha error wrapped, K given or \
                  placed from the specs (the rotpen_core block)",
    model_exchange: false,
    directional_derivatives: false,
    variables: || layout().vars.clone(),
    n_internal: 0,
    create,
    default_experiment: DEFAULT_EXPERIMENT,
};

struct Feedback(StateFeedback);

fn create(v: &Values) -> Result<Box<dyn Model>, String> {
    let l = layout();
    let model = common::pendulum(v, l.params)?;
    let config: StateFeedbackConfig = common::read(v, l.config, "", &[])?;
    let fb =
        StateFeedback::new(&model, &config, model.params().V_max).map_err(|e| e.to_string())?;
    Ok(Box::new(Feedback(fb)))
}

impl Model for Feedback {
    fn initialize(&self, _v: &mut Values, _t0: f64) -> Result<(), String> {
        Ok(())
    }

    fn evaluate(&self, v: &mut Values, _t: f64) {
        let l = layout();
        v.var[l.v] = self.0.voltage(v.real(l.theta_ref), &state(v, l.x));
    }

    fn do_step(&self, _v: &mut Values, _t: f64, _h: f64) -> Result<(), StepError> {
        Ok(())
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
        assert_eq!(name(l.theta_ref), "theta_ref");
        assert_eq!(name(l.x), "x.theta");
        assert_eq!(name(l.v), "V");
        assert_eq!(name(l.config.at), "overshoot");
        assert_eq!(name(l.params), rotpen_core::PARAM_TABLE[0].name);
    }
}
