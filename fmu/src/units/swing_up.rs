//! `RotpenSwingUp`: the energy swing-up law and the switch to the balance voltage
//! (`rotpen_core::control::SwingUp`: energy gate, arm-speed gate, hysteresis); its parameters are
//! the core's `SwingUpConfig` rows and the physical parameters. Direct feedthrough: at t_k the
//! mode is decided from the committed mode and the state seen, and V is the energy law or the
//! balance voltage; `do_step` commits the mode. With `v_max.given` false the limit is the
//! motor's V_max.

use super::common::{self, state, Block, Table};
use crate::checks;
use crate::model::{Model, StepError, UnitDef, Values, Var, DEFAULT_EXPERIMENT};
use rotpen_core::control::{Mode, SwingUp, SwingUpConfig};
use std::sync::OnceLock;

struct Layout {
    vars: Vec<Var>,
    x: usize,
    v_balance: usize,
    v: usize,
    mode: usize,
    energy: usize,
    config: Block,
    params: usize,
}

fn layout() -> &'static Layout {
    static L: OnceLock<Layout> = OnceLock::new();
    L.get_or_init(|| {
        let mut t = Table::default();
        let x = t.state_inputs("x", "State seen by the controller");
        let v_balance = t.push(
            Var::input("V_balance", "Voltage of the balancing state feedback", 0.0).unit("V"),
        );
        let v = t.push(
            Var::output(
                "V",
                "Motor voltage: the energy law (mode 0) or V_balance (mode 1), saturated",
            )
            .unit("V")
            .depends_on(&[x, x + 1, x + 2, x + 3, v_balance]),
        );
        let mode = t.push(
            Var::output("mode", "0 swing-up, 1 balance")
                .integer()
                .depends_on(&[x, x + 1, x + 2, x + 3]),
        );
        let energy = t.push(
            Var::output("energy", "Pendulum energy in the pivot frame (Eq. 39)")
                .unit("J")
                .depends_on(&[x + 1, x + 3]),
        );
        let config = t.config("", &SwingUpConfig::default(), &[]);
        // The energy law's constants, the gates and the limit: used from the next decision on
        // (the committed mode is kept).
        t.tunable(config, |_| false);
        let params = t.physical_parameters();
        Layout {
            vars: t.vars,
            x,
            v_balance,
            v,
            mode,
            energy,
            config,
            params,
        }
    })
}

const MODE_SLOT: usize = 0;

pub static DEF: UnitDef = UnitDef {
    name: "RotpenSwingUp",
    description:
        "Energy swing-up (Eq. 38-43, sign corrected) and the switch to the balance voltage \
                  (the rotpen_core block, with energy and arm-speed gates and hysteresis)",
    model_exchange: false,
    directional_derivatives: false,
    variables: || layout().vars.clone(),
    n_internal: 1,
    create,
    default_experiment: DEFAULT_EXPERIMENT,
};

struct Switch(SwingUp);

fn create(v: &Values) -> Result<Box<dyn Model>, String> {
    let l = layout();
    let model = common::pendulum(v, l.params)?;
    let config: SwingUpConfig = common::read(v, l.config, "", &[])?;
    let s = SwingUp::new(&model, config, model.params().V_max).map_err(|e| e.to_string())?;
    Ok(Box::new(Switch(s)))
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
        s.update_mode(&state(v, layout().x));
        s
    }
}

impl Model for Switch {
    fn initialize(&self, v: &mut Values, _t0: f64) -> Result<(), String> {
        v.internal[MODE_SLOT] = 0.0;
        Ok(())
    }

    fn evaluate(&self, v: &mut Values, _t: f64) {
        let l = layout();
        let s = self.decide(v);
        let x = state(v, l.x);
        v.var[l.v] = s.output(&x, v.real(l.v_balance));
        v.var[l.mode] = s.mode() as u8 as f64;
        v.var[l.energy] = s.energy(&x);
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
    fn the_layout_names_its_rows() {
        let s = Spec::new(&DEF).unwrap();
        let l = layout();
        let name = |i: usize| s.vars[i].name.as_str();
        assert_eq!(name(l.v_balance), "V_balance");
        assert_eq!(name(l.energy), "energy");
        assert_eq!(name(l.config.at), "mu");
        assert_eq!(name(l.params), rotpen_core::PARAM_TABLE[0].name);
    }
}
