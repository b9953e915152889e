//! `RotpenPlant`: the nonlinear rotary pendulum, input V_m, the measured angles (the core's
//! sensor: quantization, seeded Gaussian noise) and the full state as outputs. Co-Simulation
//! steps with `rotpen_core::plant::scalar::step_from`, the step of `Plant::step` (RK4, `substeps` per
//! communication step, input held), exactly like `rotpen.Plant`; Model Exchange exposes the
//! four states and their derivatives.
//!
//! Its parameters are the core's `PlantConfig` (`x0.*`, `substeps`, `saturate`) and
//! `SensorConfig` (`sensor.*`) rows, and the physical parameters. Noise: Co-Simulation draws
//! the next sample after every communication step (the measured output at t_k is the state at
//! t_k plus the k-th sample, as a scenario's sensor gives it); Model Exchange draws one every
//! `noise_period` s (time events, only while a noise level is > 0).

use super::common::{self, Block, Table};
use crate::checks;
use crate::model::{Model, StepError, UnitDef, Values, Var, DEFAULT_EXPERIMENT};
use rotpen_core::control::{Sensor, SensorConfig};
use rotpen_core::plant::scalar::{applied, step_from};
use rotpen_core::rng::Rng;
use rotpen_core::sim::closed_loop::PlantConfig;
use rotpen_core::{Pendulum, State, StepError as CoreStepError};
use std::sync::OnceLock;

struct Layout {
    vars: Vec<Var>,
    v_m: usize,
    theta: usize,
    alpha: usize,
    /// The 4 continuous states and their 4 derivatives.
    state: usize,
    der: usize,
    params: usize,
    plant: Block,
    sensor: Block,
    noise_period: usize,
}

fn layout() -> &'static Layout {
    static L: OnceLock<Layout> = OnceLock::new();
    L.get_or_init(|| {
        let mut t = Table::default();
        let v_m = t.push(Var::input("V_m", "Motor input voltage", 0.0).unit("V"));
        // The measured outputs depend on the states, which follow: their value references.
        let state = v_m + 3;
        let theta = t.push(
            Var::output(
                "theta",
                "Measured arm angle (state.theta quantized, plus the sensor noise)",
            )
            .unit("rad")
            .depends_on(&[state]),
        );
        let alpha = t.push(
            Var::output(
                "alpha",
                "Measured pendulum angle, 0 upright (quantized, plus the sensor noise)",
            )
            .unit("rad")
            .depends_on(&[state + 1]),
        );
        for (k, (name, unit, desc)) in common::STATE_ROWS.iter().enumerate() {
            let at = t.push(
                Var::output(
                    &format!("state.{name}"),
                    &format!("The {desc} (continuous state)"),
                )
                .unit(unit)
                .nominal(1.0)
                .copies(state + k),
            );
            debug_assert_eq!(at, state + k);
        }
        let der = t.next();
        for (k, (name, _, desc)) in common::STATE_ROWS.iter().enumerate() {
            let dunit = if k < 2 { "rad/s" } else { "rad/s^2" };
            let row = Var::derivative(
                &format!("der(state.{name})"),
                &format!("Derivative of the {desc}"),
                state + k,
            )
            .unit(dunit);
            // The angles' derivatives are the rates; the accelerations depend on the pendulum
            // angle, both rates and the voltage, never on the arm angle (it is cyclic).
            t.push(if k < 2 {
                row.copies(state + 2 + k)
            } else {
                row.depends_on(&[v_m, state + 1, state + 2, state + 3])
            });
        }
        let params = t.physical_parameters();
        let plant = t.config("", &PlantConfig::default(), &[]);
        let sensor = t.config("sensor.", &SensorConfig::default(), &[]);
        let noise_period = t.push(
            Var::parameter(
                "noise_period",
                "Model Exchange: noise sample period (time events)",
                0.001,
            )
            .unit("s")
            .min(1e-9),
        );
        Layout {
            vars: t.vars,
            v_m,
            theta,
            alpha,
            state,
            der,
            params,
            plant,
            sensor,
            noise_period,
        }
    })
}

// Internal slots: the noise samples held on the outputs, the next ME sample time, then the
// sensor's generator.
const SAMPLE: usize = 0; // 2 slots
const NEXT_SAMPLE: usize = 2;
const RNG: usize = 3; // Rng::SLOTS slots

pub static DEF: UnitDef = UnitDef {
    name: "RotpenPlant",
    description: "Quanser rotary inverted (Furuta) pendulum: nonlinear plant, input motor voltage, outputs the \
                  measured angles and the full state",
    model_exchange: true,
    directional_derivatives: true,
    variables: || layout().vars.clone(),
    n_internal: 3 + Rng::SLOTS,
    create,
    default_experiment: DEFAULT_EXPERIMENT,
};

struct PlantModel {
    pendulum: Pendulum,
    plant: PlantConfig,
    v_max: f64,
    sensor: Sensor,
    period: f64,
}

fn create(v: &Values) -> Result<Box<dyn Model>, String> {
    let l = layout();
    let pendulum = common::pendulum(v, l.params)?;
    let plant: PlantConfig = common::read(v, l.plant, "", &[])?;
    let sensor: SensorConfig = common::read(v, l.sensor, "sensor.", &[])?;
    let period = v.real(l.noise_period);
    if !(period.is_finite() && period > 0.0) {
        return Err(format!("noise_period must be > 0, got {period}"));
    }
    Ok(Box::new(PlantModel {
        v_max: pendulum.params().V_max,
        pendulum,
        plant,
        sensor: Sensor::new(sensor).map_err(|e| e.within("sensor").to_string())?,
        period,
    }))
}

fn state(v: &Values) -> State {
    common::state(v, layout().state)
}

impl PlantModel {
    fn input(&self, v: &Values) -> f64 {
        applied(&self.pendulum, v.real(layout().v_m), self.plant.saturate)
    }

    fn noisy(&self) -> bool {
        self.sensor.config.noise_std.iter().any(|&s| s > 0.0)
    }

    /// Draws the next noise samples with the sensor's generator kept in the slots.
    fn draw(&self, v: &mut Values) {
        let mut s = self.sensor.clone();
        s.set_rng(Rng::from_slots(&common::slots(v, RNG)));
        let n = s.draw_noise();
        common::store(v, SAMPLE, &n);
        common::store(v, RNG, &s.rng().to_slots());
    }
}

impl Model for PlantModel {
    fn initialize(&self, v: &mut Values, t0: f64) -> Result<(), String> {
        let l = layout();
        for i in 0..4 {
            v.var[l.state + i] = self.plant.x0[i];
        }
        let mut s = self.sensor.clone();
        s.reset();
        common::store(v, RNG, &s.rng().to_slots());
        self.draw(v);
        v.internal[NEXT_SAMPLE] = t0 + self.period;
        Ok(())
    }

    fn evaluate(&self, v: &mut Values, _t: f64) {
        let l = layout();
        let x = state(v);
        let dx = self.pendulum.derivatives(&x, self.input(v));
        for i in 0..4 {
            v.var[l.der + i] = dx[i];
        }
        let q = self.sensor.quantize(&x);
        v.var[l.theta] = q[0] + v.internal[SAMPLE];
        v.var[l.alpha] = q[1] + v.internal[SAMPLE + 1];
    }

    fn directional_derivative(
        &self,
        v: &Values,
        unknowns: &[usize],
        knowns: &[usize],
        seed: &[f64],
        out: &mut [f64],
    ) -> Result<(), String> {
        let l = layout();
        let (x, u) = (state(v), self.input(v));
        let (a, b) = self.pendulum.jacobians(&x, u);
        // A saturated input has no effect at the margin.
        let du = if self.plant.saturate && v.real(l.v_m).abs() > self.v_max {
            0.0
        } else {
            1.0
        };
        let quantized = self.sensor.config.quantization > 0.0;
        // d unknown / d known: knowns are the states (columns of A) and V_m (B).
        let partial = |un: usize, kn: usize| -> Result<f64, String> {
            let col = if (l.state..l.state + 4).contains(&kn) {
                Some(kn - l.state)
            } else if kn == l.v_m {
                None
            } else {
                return Err(format!(
                    "known value reference {kn} is not a state or the input"
                ));
            };
            let unit = |i: usize| if col == Some(i) { 1.0 } else { 0.0 };
            if (l.der..l.der + 4).contains(&un) {
                let i = un - l.der;
                Ok(col.map_or(b[i] * du, |j| a[(i, j)]))
            } else if (l.state..l.state + 4).contains(&un) {
                Ok(unit(un - l.state))
            } else if un == l.theta || un == l.alpha {
                // Quantized outputs are piecewise constant: zero almost everywhere.
                Ok(if quantized {
                    0.0
                } else {
                    unit(usize::from(un == l.alpha))
                })
            } else {
                Err(format!(
                    "unknown value reference {un} is not a derivative or an output"
                ))
            }
        };
        for (o, &un) in out.iter_mut().zip(unknowns) {
            let mut acc = 0.0;
            for (&kn, &s) in knowns.iter().zip(seed) {
                acc += s * partial(un, kn)?;
            }
            *o = acc;
        }
        Ok(())
    }

    fn step_reads_outputs(&self) -> bool {
        false // the step reads V_m and the state only
    }

    fn do_step(&self, v: &mut Values, t: f64, h: f64) -> Result<(), StepError> {
        let u = self.input(v);
        let x = step_from(&self.pendulum, &state(v), u, h, self.plant.substeps).map_err(
            |e| match e {
                CoreStepError::Diverged => StepError::Discard(format!(
                    "the plant diverged in the step from t = {t} by {h} s (V_m = {u})"
                )),
                e => StepError::Error(e.to_string()),
            },
        )?;
        let at = layout().state;
        for i in 0..4 {
            v.var[at + i] = x[i];
        }
        if self.noisy() {
            self.draw(v);
        }
        Ok(())
    }

    fn update_discrete(&self, v: &mut Values, t: f64) -> Option<f64> {
        if !self.noisy() {
            return None;
        }
        let eps = 1e-12 * t.abs().max(1.0);
        if t + eps >= v.internal[NEXT_SAMPLE] {
            self.draw(v);
            let mut next = v.internal[NEXT_SAMPLE];
            while next <= t + eps {
                next += self.period;
            }
            v.internal[NEXT_SAMPLE] = next;
        }
        Some(v.internal[NEXT_SAMPLE])
    }

    fn check_state(&self, v: &Values) -> Result<(), String> {
        let s = &v.internal;
        checks::finite("noise samples and next sample time", &s[SAMPLE..RNG])?;
        checks::rng("sensor generator", &s[RNG..])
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
        assert_eq!(name(l.v_m), "V_m");
        assert_eq!((name(l.theta), name(l.alpha)), ("theta", "alpha"));
        assert_eq!(name(l.state + 3), "state.alpha_dot");
        assert_eq!(name(l.der), "der(state.theta)");
        assert_eq!(name(l.params), rotpen_core::PARAM_TABLE[0].name);
        assert_eq!(name(l.plant.at), "x0.theta");
        assert_eq!(name(l.sensor.at), "sensor.noise_std[1]");
        assert_eq!(name(l.noise_period), "noise_period");
        assert_eq!(
            s.states,
            vec![l.state, l.state + 1, l.state + 2, l.state + 3]
        );
    }
}
