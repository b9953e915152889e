//! `RotpenSwingUp`: the energy swing-up law and the switch to the balance voltage
//! (`rotpen_core::blocks::SwingUp`: energy gate, arm-speed gate, hysteresis). Direct
//! feedthrough: at t_k the mode is decided from the committed mode and the state seen, and
//! V is the energy law or the balance voltage; `do_step` commits the mode.

use super::common::{self, state};
use crate::checks;
use crate::model::{Model, StepError, UnitDef, Values, Var, DEFAULT_EXPERIMENT};
use rotpen_core::blocks::{Mode, SwingUp, SwingUpConfig};

const X: usize = 1; // 4 inputs
const V_BALANCE: usize = 5;
const V: usize = 6;
const MODE: usize = 7;
const ENERGY: usize = 8;
const MU: usize = 9;
const U_MAX: usize = 10;
const V_MAX: usize = 11;
const CATCH_ANGLE: usize = 12;
const ENERGY_TOL: usize = 13;
const ARM_SPEED: usize = 14;
const RELEASE_ANGLE: usize = 15;
const PARAMS: usize = 16; // NUM_PARAMS rows
#[cfg(test)]
const END: usize = PARAMS + rotpen_core::NUM_PARAMS;

const MODE_SLOT: usize = 0;

pub static DEF: UnitDef = UnitDef {
    name: "RotpenSwingUp",
    description:
        "Energy swing-up (Eq. 38-43, sign corrected) and the switch to the balance voltage \
                  (the rotpen_core block, with energy and arm-speed gates and hysteresis)",
    model_exchange: false,
    directional_derivatives: false,
    variables,
    n_internal: 1,
    create,
    default_experiment: DEFAULT_EXPERIMENT,
};

fn variables() -> Vec<Var> {
    let d = SwingUpConfig::default();
    let mut v = Vec::new();
    common::state_inputs(&mut v, "x", "State seen by the controller");
    v.extend([
        Var::input("V_balance", "Voltage of the balancing state feedback", 0.0).unit("V"),
        Var::output(
            "V",
            "Motor voltage: the energy law (mode 0) or V_balance (mode 1), saturated",
        )
        .unit("V")
        .depends_on(&[X, X + 1, X + 2, X + 3, V_BALANCE]),
        Var::output("mode", "0 swing-up, 1 balance")
            .integer()
            .depends_on(&[X, X + 1, X + 2, X + 3]),
        Var::output("energy", "Pendulum energy in the pivot frame (Eq. 39)")
            .unit("J")
            .depends_on(&[X + 1, X + 3]),
        Var::parameter("mu", "Energy gain", d.mu)
            .unit("m/(s^2 J)")
            .min(0.0),
        Var::parameter("u_max", "Pivot acceleration limit", d.u_max)
            .unit("m/s^2")
            .min(0.0),
        Var::parameter("v_max", "Voltage limit", d.v_max)
            .unit("V")
            .min(0.0),
        Var::parameter(
            "catch_angle",
            "Hand over when |alpha| is below this",
            d.catch_angle,
        )
        .unit("rad")
        .min(0.0),
        Var::parameter(
            "catch_energy_tol",
            "... and |E - E_r| / E_r below this (a huge value, e.g. 1e300: the paper's switch)",
            d.catch_energy_tol,
        )
        .min(0.0),
        Var::parameter(
            "catch_max_arm_speed",
            "... and |theta_dot| below this (a huge value: the paper's switch)",
            d.catch_max_arm_speed,
        )
        .unit("rad/s")
        .min(0.0),
        Var::parameter(
            "release_angle",
            "Back to swing-up when |alpha| exceeds this",
            d.release_angle,
        )
        .unit("rad")
        .min(0.0),
    ]);
    common::physical_parameters(&mut v);
    v
}

struct Switch(SwingUp);

fn create(v: &Values) -> Result<Box<dyn Model>, String> {
    let model = common::pendulum(v, PARAMS)?;
    let config = SwingUpConfig {
        mu: v.real(MU),
        u_max: v.real(U_MAX),
        v_max: v.real(V_MAX),
        catch_angle: v.real(CATCH_ANGLE),
        catch_energy_tol: v.real(ENERGY_TOL),
        catch_max_arm_speed: v.real(ARM_SPEED),
        release_angle: v.real(RELEASE_ANGLE),
    };
    Ok(Box::new(Switch(SwingUp::new(&model, config)?)))
}

impl Switch {
    /// The block at the committed mode, its mode decided for the current inputs.
    fn decide(&self, v: &Values) -> SwingUp {
        let mut s = self.0.clone();
        s.set_mode(if v.internal[MODE_SLOT] != 0.0 {
            Mode::Balance
        } else {
            Mode::SwingUp
        });
        s.update_mode(&state(v, X));
        s
    }
}

impl Model for Switch {
    fn initialize(&self, v: &mut Values, _t0: f64) -> Result<(), String> {
        v.internal[MODE_SLOT] = 0.0;
        Ok(())
    }

    fn evaluate(&self, v: &mut Values, _t: f64) {
        let s = self.decide(v);
        let x = state(v, X);
        v.var[V] = s.output(&x, v.real(V_BALANCE));
        v.var[MODE] = s.mode() as u8 as f64;
        v.var[ENERGY] = s.energy(&x);
    }

    fn do_step(&self, v: &mut Values, _t: f64, _h: f64) -> Result<(), StepError> {
        v.internal[MODE_SLOT] = self.decide(v).mode() as u8 as f64;
        Ok(())
    }

    fn check_state(&self, v: &Values) -> Result<(), String> {
        checks::flag("mode", v.internal[MODE_SLOT])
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
        assert_eq!(name(V_BALANCE), "V_balance");
        assert_eq!(name(ENERGY), "energy");
        assert_eq!(name(RELEASE_ANGLE), "release_angle");
        assert_eq!(name(PARAMS), rotpen_core::PARAM_TABLE[0].name);
        assert_eq!(s.vars.len(), END);
    }
}
