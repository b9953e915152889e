//! `RotpenObserver`: the state estimator from the measured angles and the motor voltage — the
//! paper's linear observer (Eq. 34), its nonlinear observer with the gain re-placed every step
//! (Eq. 45), or an EKF (`kind`), all the `rotpen_core::control::estimator` code, configured by
//! the core's `EstimatorConfig` rows (the linear observer's L given, or placed at the poles on
//! the physical parameters below, exactly as a scenario does).
//!
//! Timing (the closed loop's): the output at t_k is the estimate advanced from the committed
//! x_hat_{k-1} over the last step with u_{k-1} held and y interpolated linearly from the
//! committed y_{k-1} to the current inputs y_k — direct feedthrough from y_theta, y_alpha, none
//! from u. `do_step` commits that estimate and stores y_k and the current u (= u_k) for the
//! next step. The first output is the initial estimate (the EKF corrects it with y_0).

use super::common::{self, Block, Table};
use crate::checks;
use crate::model::{Model, StepError, UnitDef, Values, Var, DEFAULT_EXPERIMENT};
use rotpen_core::control::{Estimator, EstimatorConfig, EstimatorError, EstimatorKind};
use std::sync::{Mutex, OnceLock};

struct Layout {
    vars: Vec<Var>,
    y_theta: usize,
    y_alpha: usize,
    u: usize,
    xhat: usize,
    place_failures: usize,
    config: Block,
    params: usize,
}

/// The unit's default estimator: the paper's linear observer.
fn default_config() -> EstimatorConfig {
    EstimatorConfig {
        kind: EstimatorKind::Linear,
        ..EstimatorConfig::default()
    }
}

fn layout() -> &'static Layout {
    static L: OnceLock<Layout> = OnceLock::new();
    L.get_or_init(|| {
        let mut t = Table::default();
        let y_theta = t.push(Var::input("y_theta", "Measured arm angle", 0.0).unit("rad"));
        let y_alpha = t.push(Var::input("y_alpha", "Measured pendulum angle", 0.0).unit("rad"));
        let u = t.push(Var::input("u", "Motor voltage applied over the coming step", 0.0).unit("V"));
        let xhat = t.next();
        for (name, unit, desc) in common::STATE_ROWS {
            t.push(
                Var::output(&format!("xhat.{name}"), &format!("Estimated {desc}"))
                    .unit(unit)
                    .depends_on(&[y_theta, y_alpha]),
            );
        }
        let place_failures = t.push(
            Var::output(
                "place_failures",
                "Nonlinear observer: steps at which pole placement failed and the previous gain was kept",
            )
            .integer()
            .depends_on(&[]),
        );
        let config = t.config("", &default_config(), &[]);
        let params = t.physical_parameters();
        Layout { vars: t.vars, y_theta, y_alpha, u, xhat, place_failures, config, params }
    })
}

// Internal slots: the estimator's state, the last step size, the placement failures.
const STATE: usize = 0;
const DT: usize = Estimator::SLOTS;
const FAILURES: usize = DT + 1;

pub static DEF: UnitDef = UnitDef {
    name: "RotpenObserver",
    description:
        "State estimator from y = [theta, alpha] and u: linear observer, nonlinear observer \
                  (gain placed every step) or EKF (the rotpen_core blocks)",
    model_exchange: false,
    directional_derivatives: false,
    variables: || layout().vars.clone(),
    n_internal: Estimator::SLOTS + 2,
    create,
    default_experiment: DEFAULT_EXPERIMENT,
};

struct Observer {
    /// The configured estimator (a cache: its evolving state is loaded from the slots).
    proto: Mutex<Estimator>,
    x0: [f64; 4],
}

fn create(v: &Values) -> Result<Box<dyn Model>, String> {
    let l = layout();
    let model = common::pendulum(v, l.params)?;
    let config: EstimatorConfig = common::read(v, l.config, "", &[])?;
    let est = Estimator::new(&model, &config)
        .map_err(|e| e.to_string())?
        .ok_or("kind = 0 (none) is not an estimator: choose 1 linear, 2 nonlinear or 3 ekf")?;
    Ok(Box::new(Observer {
        proto: Mutex::new(est),
        x0: config.x0.into(),
    }))
}

impl Observer {
    /// The committed estimator advanced to the current inputs.
    fn advance(&self, v: &Values) -> (Estimator, Result<(), EstimatorError>) {
        let l = layout();
        let mut e = self.proto.lock().unwrap_or_else(|p| p.into_inner()).clone();
        e.load(&common::slots(v, STATE));
        let r = e.update(&[v.real(l.y_theta), v.real(l.y_alpha)], v.internal[DT]);
        (e, r)
    }

    fn keep(&self, e: &Estimator) {
        // Keeps caches such as the linear observer's discretization for the step size.
        *self.proto.lock().unwrap_or_else(|p| p.into_inner()) = e.clone();
    }
}

impl Model for Observer {
    fn initialize(&self, v: &mut Values, _t0: f64) -> Result<(), String> {
        let mut e = self.proto.lock().unwrap_or_else(|p| p.into_inner()).clone();
        e.reset(self.x0.into());
        common::store(v, STATE, &e.save());
        v.internal[DT] = 0.0;
        v.internal[FAILURES] = 0.0;
        Ok(())
    }

    fn evaluate(&self, v: &mut Values, _t: f64) {
        let l = layout();
        let (e, r) = self.advance(v);
        let x = match r {
            Ok(()) | Err(EstimatorError::Place(_)) => e.estimate(),
            // Diverged: show the committed estimate; do_step reports the failure.
            Err(_) => common::slots::<4>(v, STATE).into(),
        };
        v.var[l.xhat..l.xhat + 4].copy_from_slice(x.as_slice());
        v.var[l.place_failures] = v.internal[FAILURES];
        self.keep(&e);
    }

    fn do_step(&self, v: &mut Values, t: f64, h: f64) -> Result<(), StepError> {
        let (mut e, r) = self.advance(v);
        match r {
            Ok(()) => {}
            Err(EstimatorError::Place(_)) => v.internal[FAILURES] += 1.0,
            Err(err) => return Err(StepError::Discard(format!("observer at t = {t}: {err}"))),
        }
        e.set_input(v.real(layout().u));
        common::store(v, STATE, &e.save());
        v.internal[DT] = h;
        Ok(())
    }

    fn check_state(&self, v: &Values) -> Result<(), String> {
        checks::estimator("estimator", &v.internal[STATE..DT])?;
        checks::non_negative("last step size", v.internal[DT])?;
        checks::count("placement failures", v.internal[FAILURES], 2f64.powi(53))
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
        assert_eq!(name(l.u), "u");
        assert_eq!(name(l.xhat + 3), "xhat.alpha_dot");
        assert_eq!(name(l.config.at), "kind");
        assert_eq!(s.vars[l.config.at].start, 1.0, "linear by default");
        assert_eq!(name(l.params), rotpen_core::PARAM_TABLE[0].name);
    }
}
