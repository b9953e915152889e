//! `RotpenStateFeedback`: V = sat_{v_max}(K (r - x)) with r = [theta_ref, 0, 0, 0] and the
//! alpha error wrapped (`rotpen_core::blocks::StateFeedback`). Stateless, direct feedthrough.

use super::common::{self, state};
use crate::model::{Model, StepError, UnitDef, Values, Var, DEFAULT_EXPERIMENT};
use rotpen_core::blocks::StateFeedback;

const THETA_REF: usize = 1;
const X: usize = 2; // 4 inputs
const V: usize = 6;
const K: usize = 7; // 4 rows
const V_MAX: usize = 11;

pub static DEF: UnitDef = UnitDef {
    name: "RotpenStateFeedback",
    description:
        "State feedback V = sat(K (r - x)), r = [theta_ref, 0, 0, 0], alpha error wrapped \
                  (the rotpen_core block)",
    model_exchange: false,
    directional_derivatives: false,
    variables,
    n_internal: 0,
    create,
    default_experiment: DEFAULT_EXPERIMENT,
};

/// The paper's gain (Eq. 31), the default.
const K_PAPER: [f64; 4] = [-13.98, 293.8, -8.33, 31.38];
const K_UNITS: [&str; 4] = ["V/rad", "V/rad", "V s/rad", "V s/rad"];

fn variables() -> Vec<Var> {
    let mut v = vec![Var::input("theta_ref", "Arm-angle reference", 0.0).unit("rad")];
    common::state_inputs(&mut v, "x", "State seen by the controller");
    v.push(
        Var::output("V", "Motor voltage command, saturated")
            .unit("V")
            .depends_on(&[1, 2, 3, 4, 5]),
    );
    for (i, (name, _, _)) in common::STATE_ROWS.iter().enumerate() {
        v.push(
            Var::parameter(
                &format!("K[{}]", i + 1),
                &format!("Gain on the {name} error"),
                K_PAPER[i],
            )
            .unit(K_UNITS[i]),
        );
    }
    v.push(
        Var::parameter("v_max", "Saturation |V| <= v_max", 6.0)
            .unit("V")
            .min(0.0),
    );
    v
}

struct Feedback(StateFeedback);

fn create(v: &Values) -> Result<Box<dyn Model>, String> {
    Ok(Box::new(Feedback(StateFeedback::new(
        common::vars(v, K),
        v.real(V_MAX),
    )?)))
}

impl Model for Feedback {
    fn initialize(&self, _v: &mut Values, _t0: f64) -> Result<(), String> {
        Ok(())
    }

    fn evaluate(&self, v: &mut Values, _t: f64) {
        v.var[V] = self.0.voltage(v.real(THETA_REF), &state(v, X));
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
    fn layout_constants_match_the_table() {
        let s = Spec::new(&DEF).unwrap();
        let name = |i: usize| s.vars[i].name.as_str();
        assert_eq!(name(THETA_REF), "theta_ref");
        assert_eq!(name(X), "x.theta");
        assert_eq!(name(V), "V");
        assert_eq!(name(K + 3), "K[4]");
        assert_eq!(name(V_MAX), "v_max");
        assert_eq!(s.vars.len(), V_MAX + 1);
    }
}
