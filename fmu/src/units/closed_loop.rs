//! `RotpenClosedLoop`: a whole scenario in one unit — `rotpen_core::ClosedLoop` (plant,
//! sensor, estimator, reference, state feedback, swing-up switch, input pulses), the loop the
//! Python API runs, configured by the core's `LoopConfig` rows (all but `duration`: the run
//! lasts as long as the host steps it) and the physical parameters. No inputs; the outputs at
//! t_k are record row k of the loop (the state at t_k and the input u_k computed from it). A
//! communication step must be a whole number of control periods `dt` (to within
//! [`STEP_TOLERANCE_TICKS`] of a tick: it is rounded to ticks); each period is one
//! `ClosedLoop::tick`, and one step may span at most [`MAX_TICKS_PER_STEP`] of them.
//!
//! Values a run records as NaN are output as 0 (estimates without an estimator, theta_ref
//! without a controller) and -1 (waypoint before the reference starts).

use super::common::{self, Block, Table};
use crate::checks;
use crate::model::{Model, StepError, UnitDef, Values, Var, DEFAULT_EXPERIMENT};
use rotpen_core::sim::closed_loop::{col, LoopConfig, Snapshot, COLUMN_INFO, NCOL};
use rotpen_core::ClosedLoop;
use std::sync::{Mutex, OnceLock};

/// Most control ticks one communication step may run (a typo in the step size must not keep
/// the host busy for minutes).
pub const MAX_TICKS_PER_STEP: f64 = 1e6;
/// How far (in ticks) a communication step may be from a whole number of ticks and still be
/// taken as that many: masters accumulate time and clip the last step to the stop time
/// (OMSimulator's last 1 ms step is 0.9999999863e-3 s, 1.4e-8 ticks short), while a step that
/// really is not a whole number of ticks is off by far more.
pub const STEP_TOLERANCE_TICKS: f64 = 1e-6;
/// LoopConfig rows the unit has no use for.
const SKIP: &[&str] = &["duration"];

struct Layout {
    vars: Vec<Var>,
    /// The record columns after `t`, in order.
    signals: usize,
    finished: usize,
    warnings: usize,
    config: Block,
    params: usize,
}

fn layout() -> &'static Layout {
    static L: OnceLock<Layout> = OnceLock::new();
    L.get_or_init(|| {
        let mut t = Table::default();
        let signals = t.next();
        for (name, unit, desc) in &COLUMN_INFO[1..] {
            let row = Var::output(name, desc).depends_on(&[]);
            t.push(if unit.is_empty() {
                row.integer()
            } else {
                row.unit(unit)
            });
        }
        let finished = t.push(
            Var::output("finished", "The reference has held its last waypoint")
                .boolean()
                .depends_on(&[]),
        );
        let warnings = t.push(
            Var::output(
                "estimator_warnings",
                "Estimator steps with a recoverable problem (failed placement)",
            )
            .integer()
            .depends_on(&[]),
        );
        let config = t.config("", &LoopConfig::default(), SKIP);
        // The controller, the reference and the swing-up law may be tuned between steps (the
        // loop is rebuilt from them and runs its next tick with them); the plant, sensor,
        // estimator and timing are fixed, and so is whether there is a swing-up at all.
        t.tunable(config, |n| {
            n == "swing_up.enabled"
                || !["controller.", "reference.", "swing_up."]
                    .iter()
                    .any(|p| n.starts_with(p))
        });
        let params = t.physical_parameters();
        Layout {
            vars: t.vars,
            signals,
            finished,
            warnings,
            config,
            params,
        }
    })
}

// Internal slots: the loop's state, then the record row at the current time.
const LOOP: usize = 0;
const ROW: usize = rotpen_core::sim::closed_loop::slot::COUNT;

pub static DEF: UnitDef = UnitDef {
    name: "RotpenClosedLoop",
    description: "A whole rotpen scenario in one unit: plant, sensor, estimator, reference, state \
                  feedback, swing-up switch (rotpen_core::ClosedLoop, one tick per dt)",
    model_exchange: false,
    directional_derivatives: false,
    variables: || layout().vars.clone(),
    n_internal: ROW + NCOL,
    create,
    default_experiment: DEFAULT_EXPERIMENT,
};

struct Loop {
    cl: Mutex<ClosedLoop>,
    dt: f64,
}

fn create(v: &Values) -> Result<Box<dyn Model>, String> {
    let l = layout();
    let model = common::pendulum(v, l.params)?;
    let cfg: LoopConfig = common::read(v, l.config, "", SKIP)?;
    let dt = cfg.dt;
    Ok(Box::new(Loop {
        cl: Mutex::new(ClosedLoop::new(model, model, cfg).map_err(|e| e.to_string())?),
        dt,
    }))
}

impl Loop {
    /// Loads the committed loop, runs `ticks` ticks, then records the next row without
    /// committing it (a tick on a copy). Returns the new slots.
    fn run(&self, v: &Values, ticks: usize) -> Result<(Snapshot, [f64; NCOL]), String> {
        let mut cl = self.cl.lock().unwrap_or_else(|p| p.into_inner());
        cl.load_state(&Snapshot(common::slots(v, LOOP)));
        for _ in 0..ticks {
            cl.tick().map_err(|e| e.message)?;
        }
        let row = match cl.clone().tick() {
            Ok(row) => row,
            Err(e) => e.row.ok_or(e.message)?,
        };
        Ok((cl.save_state(), row))
    }

    fn commit(v: &mut Values, s: &Snapshot, row: &[f64]) {
        common::store(v, LOOP, &s.0);
        common::store(v, ROW, row);
    }
}

impl Model for Loop {
    fn initialize(&self, v: &mut Values, _t0: f64) -> Result<(), String> {
        let mut cl = self.cl.lock().unwrap_or_else(|p| p.into_inner());
        cl.reset()?;
        common::store(v, LOOP, &cl.save_state().0);
        drop(cl);
        let (s, row) = self.run(v, 0)?;
        Self::commit(v, &s, &row);
        Ok(())
    }

    fn evaluate(&self, v: &mut Values, _t: f64) {
        let l = layout();
        for i in 0..NCOL - 1 {
            let x = v.internal[ROW + 1 + i];
            let missing = if i + 1 == col::WAYPOINT { -1.0 } else { 0.0 };
            v.var[l.signals + i] = if x.is_nan() { missing } else { x };
        }
        let s = Snapshot(common::slots(v, LOOP));
        v.var[l.finished] = f64::from(u8::from(s.reference_finished()));
        v.var[l.warnings] = s.estimator_warnings();
    }

    fn do_step(&self, v: &mut Values, t: f64, h: f64) -> Result<(), StepError> {
        let n = (h / self.dt).round();
        if n < 1.0 || (h / self.dt - n).abs() > STEP_TOLERANCE_TICKS {
            return Err(StepError::Error(format!(
                "the communication step {h} s is not a whole multiple of dt = {} s (within \
                 {STEP_TOLERANCE_TICKS:e} of a tick)",
                self.dt
            )));
        }
        if n > MAX_TICKS_PER_STEP {
            return Err(StepError::Error(format!(
                "the communication step {h} s spans {n:e} control periods; one step may span at most \
                 {MAX_TICKS_PER_STEP:e} ({} s at dt = {}): use smaller steps",
                MAX_TICKS_PER_STEP * self.dt,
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
        let n = self
            .cl
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .config
            .reference
            .waypoints
            .len();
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
    fn the_layout_names_its_rows() {
        let s = Spec::new(&DEF).unwrap();
        let l = layout();
        let name = |i: usize| s.vars[i].name.as_str();
        assert_eq!(name(l.signals), "theta");
        assert_eq!(name(l.signals + NCOL - 2), "waypoint_theta");
        assert_eq!(name(l.config.at), "dt");
        assert!(s.index("duration").is_none());
        assert!(s.index("estimator.poles[1].re").is_some());
        assert!(s.index("pulses[8].amplitude").is_some());
        assert_eq!(name(l.params), rotpen_core::PARAM_TABLE[0].name);
    }
}
