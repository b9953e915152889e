//! `RotpenPlant`: the nonlinear rotary pendulum, input V_m, measured angles (optional seeded
//! Gaussian noise) and the full state as outputs. Co-Simulation steps with
//! `rotpen_core::Plant::step` (RK4, `substeps` per communication step, input held), exactly
//! like `rotpen.Plant`; Model Exchange exposes the four states and their derivatives.
//!
//! Noise: Co-Simulation draws a new sample after every communication step; Model Exchange
//! draws one every `noise_period` s (time events, only while a noise level is > 0).

use crate::checks;
use crate::model::{Model, StepError, UnitDef, Values, Var, DEFAULT_EXPERIMENT};
use rotpen_core::rng::Rng;
use rotpen_core::{
    Params, Pendulum, Plant, State, StepError as CoreStepError, NUM_PARAMS, PARAM_TABLE,
};

// Value references (table positions; 0 is time). Append new rows at the end only.
const V_M: usize = 1;
const THETA_MEAS: usize = 2;
const ALPHA_MEAS: usize = 3;
const STATE: usize = 4; // 4 rows: theta, alpha, theta_dot, alpha_dot
const DER: usize = 8; // 4 rows: their derivatives
const PARAMS: usize = 12; // NUM_PARAMS rows in PARAM_TABLE order
const X0: usize = PARAMS + NUM_PARAMS; // 4 rows
const SUBSTEPS: usize = X0 + 4;
const SATURATE: usize = SUBSTEPS + 1;
const NOISE_THETA: usize = SATURATE + 1;
const NOISE_ALPHA: usize = NOISE_THETA + 1;
const NOISE_SEED: usize = NOISE_ALPHA + 1;
const NOISE_PERIOD: usize = NOISE_SEED + 1;
const NOISE_MODEL: usize = NOISE_PERIOD + 1;
const QUANTIZATION: usize = NOISE_MODEL + 1;

// Internal slots: generator state (2 slots), held noise samples (rad), next ME sample time.
const RNG: usize = 0;
const SAMPLE_THETA: usize = 2;
const SAMPLE_ALPHA: usize = 3;
const NEXT_SAMPLE: usize = 4;
const CORE_RNG: usize = 5; // Rng::SLOTS slots: the rotpen_core sensor generator (noise_model 1)

pub static DEF: UnitDef = UnitDef {
    name: "RotpenPlant",
    description:
        "Quanser rotary inverted (Furuta) pendulum: nonlinear plant, input motor voltage, \
                  outputs measured angles and the full state",
    model_exchange: true,
    directional_derivatives: true,
    variables,
    n_internal: 5 + Rng::SLOTS,
    create,
    default_experiment: DEFAULT_EXPERIMENT,
};

const STATE_ROWS: [(&str, &str, &str, &str); 4] = [
    ("theta", "rad", "Arm angle", "rad/s"),
    ("alpha", "rad", "Pendulum angle, 0 upright", "rad/s"),
    ("theta_dot", "rad/s", "Arm angular velocity", "rad/s^2"),
    ("alpha_dot", "rad/s", "Pendulum angular velocity", "rad/s^2"),
];

fn variables() -> Vec<Var> {
    let mut v = vec![
        Var::input("V_m", "Motor input voltage", 0.0).unit("V"),
        Var::output(
            "theta",
            "Measured arm angle (state.theta plus optional noise)",
        )
        .unit("rad")
        .depends_on(&[STATE]),
        Var::output(
            "alpha",
            "Measured pendulum angle, 0 upright (state.alpha plus optional noise)",
        )
        .unit("rad")
        .depends_on(&[STATE + 1]),
    ];
    for (name, unit, desc, _) in STATE_ROWS {
        v.push(
            Var::output(
                &format!("state.{name}"),
                &format!("{desc} (continuous state)"),
            )
            .unit(unit)
            .nominal(1.0)
            .depends_on(&[v.len() + 1]),
        );
    }
    for (k, (name, _, desc, dunit)) in STATE_ROWS.iter().enumerate() {
        v.push(
            Var::derivative(
                &format!("der(state.{name})"),
                &format!("Derivative of: {desc}"),
                STATE + k,
            )
            .unit(dunit),
        );
    }
    let paper = Params::paper().to_array();
    for (info, start) in PARAM_TABLE.iter().zip(paper) {
        v.push(
            Var::parameter(info.name, info.description, start)
                .unit(info.unit)
                .min(0.0),
        );
    }
    for (name, unit, desc, _) in STATE_ROWS {
        v.push(
            Var::parameter(&format!("{name}_0"), &format!("Initial value: {desc}"), 0.0).unit(unit),
        );
    }
    v.extend([
        Var::parameter(
            "substeps",
            "RK4 substeps per co-simulation communication step",
            1.0,
        )
        .integer()
        .min(1.0)
        .max(10000.0),
        Var::parameter(
            "saturate",
            "Clamp V_m to [-V_max, V_max] before it reaches the motor",
            0.0,
        )
        .boolean(),
        Var::parameter(
            "noise_theta",
            "Standard deviation of the Gaussian noise on theta (0: none)",
            0.0,
        )
        .unit("rad")
        .min(0.0),
        Var::parameter(
            "noise_alpha",
            "Standard deviation of the Gaussian noise on alpha (0: none)",
            0.0,
        )
        .unit("rad")
        .min(0.0),
        Var::parameter("noise_seed", "Seed of the measurement-noise generator", 1.0)
            .integer()
            .min(0.0),
        Var::parameter(
            "noise_period",
            "Model Exchange: noise sample period (time events)",
            0.001,
        )
        .unit("s")
        .min(1e-9),
        Var::parameter(
            "noise_model",
            "Noise generator: 0 splitmix64 pair per sample, 1 the rotpen_core sensor \
             (xoshiro256++, the same sequence as a scenario's sensor with this seed)",
            0.0,
        )
        .integer()
        .min(0.0)
        .max(1.0),
        Var::parameter(
            "quantization",
            "Encoder resolution of the measured angles, rad per count (0: none; applied before the noise)",
            0.0,
        )
        .unit("rad")
        .min(0.0),
    ]);
    v
}

struct PlantModel {
    pendulum: Pendulum,
    substeps: u32,
    saturate: bool,
    v_max: f64,
    noise: [f64; 2],
    period: f64,
    seed: u64,
    core_noise: bool,
    quantization: f64,
}

fn create(v: &Values) -> Result<Box<dyn Model>, String> {
    let mut p = [0.0; NUM_PARAMS];
    p.copy_from_slice(&v.var[PARAMS..PARAMS + NUM_PARAMS]);
    let params = Params::from_array(&p).map_err(|e| e.to_string())?;
    let pendulum = Pendulum::new(params).map_err(|e| e.to_string())?;
    let substeps = v.int(SUBSTEPS);
    if !(1..=10_000).contains(&substeps) {
        return Err(format!("substeps must be in 1..=10000, got {substeps}"));
    }
    let period = v.real(NOISE_PERIOD);
    if !(period.is_finite() && period > 0.0) {
        return Err(format!("noise_period must be > 0, got {period}"));
    }
    Ok(Box::new(PlantModel {
        pendulum,
        substeps: substeps as u32,
        saturate: v.boolean(SATURATE),
        v_max: params.V_max,
        noise: [v.real(NOISE_THETA), v.real(NOISE_ALPHA)],
        period,
        seed: v.int(NOISE_SEED) as u64,
        core_noise: v.int(NOISE_MODEL) == 1,
        quantization: v.real(QUANTIZATION),
    }))
}

fn state(v: &Values) -> State {
    State::from_fn(|i, _| v.var[STATE + i])
}

/// splitmix64: tiny, full-period, and its whole state is one u64 (kept in two slots).
fn next_u64(s: &mut u64) -> u64 {
    *s = s.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *s;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl PlantModel {
    fn input(&self, v: &Values) -> f64 {
        let u = v.real(V_M);
        if self.saturate {
            u.clamp(-self.v_max, self.v_max)
        } else {
            u
        }
    }

    fn noisy(&self) -> bool {
        self.noise.iter().any(|&s| s > 0.0)
    }

    /// Draws the next noise samples into the internal slots.
    fn draw(&self, v: &mut Values) {
        if !self.noisy() {
            // Nothing to draw: keep the generator where it is (no noise, no cost).
            v.internal[SAMPLE_THETA] = 0.0;
            v.internal[SAMPLE_ALPHA] = 0.0;
            return;
        }
        if self.core_noise {
            // Exactly `rotpen_core::blocks::Sensor::measure`: theta, then alpha, each only
            // when its level is > 0.
            let slots: &[f64; Rng::SLOTS] = v.internal[CORE_RNG..CORE_RNG + Rng::SLOTS]
                .try_into()
                .expect("slot count");
            let mut rng = Rng::from_slots(slots);
            for (k, slot) in [SAMPLE_THETA, SAMPLE_ALPHA].into_iter().enumerate() {
                let s = self.noise[k];
                v.internal[slot] = if s > 0.0 { s * rng.normal() } else { 0.0 };
            }
            v.internal[CORE_RNG..CORE_RNG + Rng::SLOTS].copy_from_slice(&rng.to_slots());
            return;
        }
        let mut s = v.internal_u64(RNG);
        let u1 = ((next_u64(&mut s) >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64);
        let u2 = (next_u64(&mut s) >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
        let r = (-2.0 * u1.ln()).sqrt();
        let (sn, cs) = (std::f64::consts::TAU * u2).sin_cos();
        v.internal[SAMPLE_THETA] = self.noise[0] * r * cs;
        v.internal[SAMPLE_ALPHA] = self.noise[1] * r * sn;
        v.set_internal_u64(RNG, s);
    }
}

impl Model for PlantModel {
    fn initialize(&self, v: &mut Values, t0: f64) -> Result<(), String> {
        for i in 0..4 {
            v.var[STATE + i] = v.var[X0 + i];
        }
        let mut s = self.seed;
        let mixed = next_u64(&mut s);
        v.set_internal_u64(RNG, mixed);
        v.internal[CORE_RNG..CORE_RNG + Rng::SLOTS]
            .copy_from_slice(&Rng::new(self.seed).to_slots());
        self.draw(v);
        v.internal[NEXT_SAMPLE] = t0 + self.period;
        Ok(())
    }

    fn evaluate(&self, v: &mut Values, _t: f64) {
        let x = state(v);
        let dx = self.pendulum.derivatives(&x, self.input(v));
        for i in 0..4 {
            v.var[DER + i] = dx[i];
        }
        let q = self.quantization;
        let quantized = |a: f64| if q > 0.0 { (a / q).round() * q } else { a };
        v.var[THETA_MEAS] = quantized(x[0]) + v.internal[SAMPLE_THETA];
        v.var[ALPHA_MEAS] = quantized(x[1]) + v.internal[SAMPLE_ALPHA];
    }

    fn directional_derivative(
        &self,
        v: &Values,
        unknowns: &[usize],
        knowns: &[usize],
        seed: &[f64],
        out: &mut [f64],
    ) -> Result<(), String> {
        let (x, u) = (state(v), self.input(v));
        let (a, b) = self.pendulum.jacobians(&x, u);
        // A saturated input has no effect at the margin.
        let du = if self.saturate && v.real(V_M).abs() > self.v_max {
            0.0
        } else {
            1.0
        };
        // d unknown / d known: knowns are the states (columns of A) and V_m (B).
        let partial = |un: usize, kn: usize| -> Result<f64, String> {
            let col = match kn {
                k if (STATE..STATE + 4).contains(&k) => Some(k - STATE),
                V_M => None,
                k => {
                    return Err(format!(
                        "known value reference {k} is not a state or the input"
                    ))
                }
            };
            let unit = |i: usize| if col == Some(i) { 1.0 } else { 0.0 };
            match un {
                k if (DER..DER + 4).contains(&k) => {
                    let i = k - DER;
                    Ok(col.map_or(b[i] * du, |j| a[(i, j)]))
                }
                k if (STATE..STATE + 4).contains(&k) => Ok(unit(k - STATE)),
                // Quantized outputs are piecewise constant: zero almost everywhere.
                THETA_MEAS | ALPHA_MEAS if self.quantization > 0.0 => Ok(0.0),
                THETA_MEAS => Ok(unit(0)),
                ALPHA_MEAS => Ok(unit(1)),
                k => Err(format!(
                    "unknown value reference {k} is not a derivative or an output"
                )),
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
        let mut plant = Plant::new(self.pendulum, state(v), self.substeps);
        plant.t = t;
        let u = self.input(v);
        let x = *plant.step(u, h).map_err(|e| match e {
            CoreStepError::Diverged => StepError::Discard(format!(
                "the plant diverged in the step from t = {t} by {h} s (V_m = {u})"
            )),
            e => StepError::Error(e.to_string()),
        })?;
        for i in 0..4 {
            v.var[STATE + i] = x[i];
        }
        self.draw(v);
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
        checks::half_words("noise generator", &s[RNG..SAMPLE_THETA])?;
        checks::finite(
            "noise samples and next sample time",
            &s[SAMPLE_THETA..CORE_RNG],
        )?;
        checks::rng("sensor generator", &s[CORE_RNG..])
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
        assert_eq!(name(V_M), "V_m");
        assert_eq!(name(THETA_MEAS), "theta");
        assert_eq!(name(ALPHA_MEAS), "alpha");
        assert_eq!(name(STATE + 3), "state.alpha_dot");
        assert_eq!(name(DER), "der(state.theta)");
        assert_eq!(name(PARAMS), PARAM_TABLE[0].name);
        assert_eq!(name(X0 - 1), PARAM_TABLE[NUM_PARAMS - 1].name);
        assert_eq!(name(X0 + 1), "alpha_0");
        assert_eq!(name(SUBSTEPS), "substeps");
        assert_eq!(name(NOISE_PERIOD), "noise_period");
        assert_eq!(name(QUANTIZATION), "quantization");
        assert_eq!(s.vars.len(), QUANTIZATION + 1);
        assert_eq!(s.states, vec![STATE, STATE + 1, STATE + 2, STATE + 3]);
    }
}
