//! `RotpenObserver`: the state estimator from the measured angles and the motor voltage — the
//! paper's linear observer (Eq. 34), its nonlinear observer with the gain re-placed every step
//! (Eq. 45), or an EKF (`kind`), all the `rotpen_core::blocks::estimator` code.
//!
//! Timing (the closed loop's): the output at t_k is the estimate advanced from the committed
//! x_hat_{k-1} over the last step with u_{k-1} held and y interpolated linearly from the
//! committed y_{k-1} to the current inputs y_k — direct feedthrough from y_theta, y_alpha, none
//! from u. `do_step` commits that estimate and stores y_k and the current u (= u_k) for the
//! next step. The first output is the initial estimate (the EKF corrects it with y_0).

use super::common::{self, ESTIMATOR_ROWS};
use crate::checks;
use crate::model::{Model, StepError, UnitDef, Values, Var, DEFAULT_EXPERIMENT};
use rotpen_core::blocks::{Estimator, EstimatorError};
use std::sync::Mutex;

const Y_THETA: usize = 1;
const Y_ALPHA: usize = 2;
const U: usize = 3;
const XHAT: usize = 4; // 4 outputs
const PLACE_FAILURES: usize = 8;
const KIND: usize = 9;
const EST: usize = 10; // ESTIMATOR_ROWS rows
const PARAMS: usize = EST + ESTIMATOR_ROWS; // NUM_PARAMS rows
#[cfg(test)]
const END: usize = PARAMS + rotpen_core::NUM_PARAMS;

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
    variables,
    n_internal: Estimator::SLOTS + 2,
    create,
    default_experiment: DEFAULT_EXPERIMENT,
};

fn variables() -> Vec<Var> {
    let mut v = vec![
        Var::input("y_theta", "Measured arm angle", 0.0).unit("rad"),
        Var::input("y_alpha", "Measured pendulum angle", 0.0).unit("rad"),
        Var::input("u", "Motor voltage applied over the coming step", 0.0).unit("V"),
    ];
    for (name, unit, desc) in common::STATE_ROWS {
        v.push(
            Var::output(&format!("xhat.{name}"), &format!("Estimated {desc}"))
                .unit(unit)
                .depends_on(&[Y_THETA, Y_ALPHA]),
        );
    }
    v.push(
        Var::output(
            "place_failures",
            "Nonlinear observer: steps at which pole placement failed and the previous gain was kept",
        )
        .integer()
        .depends_on(&[]),
    );
    v.push(
        Var::parameter(
            "kind",
            "0 linear observer, 1 nonlinear observer, 2 extended Kalman filter",
            0.0,
        )
        .integer()
        .min(0.0)
        .max(2.0),
    );
    common::estimator_parameters(&mut v, "");
    common::physical_parameters(&mut v);
    v
}

struct Observer {
    /// The configured estimator (a cache: its evolving state is loaded from the slots).
    proto: Mutex<Estimator>,
    x0: [f64; 4],
}

fn create(v: &Values) -> Result<Box<dyn Model>, String> {
    let model = common::pendulum(v, PARAMS)?;
    let (cfg, x0, substeps) = common::estimator_config(v, EST, v.int(KIND), &model)?;
    let est = common::estimator(&cfg, model, x0, substeps)?;
    Ok(Box::new(Observer {
        proto: Mutex::new(est),
        x0: x0.into(),
    }))
}

impl Observer {
    /// The committed estimator advanced to the current inputs.
    fn advance(&self, v: &Values) -> (Estimator, Result<(), EstimatorError>) {
        let mut e = self.proto.lock().unwrap_or_else(|p| p.into_inner()).clone();
        e.load(&common::slots(v, STATE));
        let r = e.update(&[v.real(Y_THETA), v.real(Y_ALPHA)], v.internal[DT]);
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
        let (e, r) = self.advance(v);
        let x = match r {
            Ok(()) | Err(EstimatorError::Place(_)) => e.estimate(),
            // Diverged: show the committed estimate; do_step reports the failure.
            Err(_) => common::slots::<4>(v, STATE).into(),
        };
        v.var[XHAT..XHAT + 4].copy_from_slice(x.as_slice());
        v.var[PLACE_FAILURES] = v.internal[FAILURES];
        self.keep(&e);
    }

    fn do_step(&self, v: &mut Values, t: f64, h: f64) -> Result<(), StepError> {
        let (mut e, r) = self.advance(v);
        match r {
            Ok(()) => {}
            Err(EstimatorError::Place(_)) => v.internal[FAILURES] += 1.0,
            Err(err) => return Err(StepError::Discard(format!("observer at t = {t}: {err}"))),
        }
        e.set_input(v.real(U));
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
    fn layout_constants_match_the_table() {
        let s = Spec::new(&DEF).unwrap();
        let name = |i: usize| s.vars[i].name.as_str();
        assert_eq!(name(U), "u");
        assert_eq!(name(XHAT + 3), "xhat.alpha_dot");
        assert_eq!(name(KIND), "kind");
        assert_eq!(name(EST), "pole_re[1]");
        assert_eq!(name(EST + 8), "gain_from_poles");
        assert_eq!(name(EST + 9), "L[1,1]");
        assert_eq!(name(EST + 17), "x0.theta");
        assert_eq!(name(EST + 21), "substeps");
        assert_eq!(name(EST + 22), "ekf_q[1]");
        assert_eq!(name(EST + 26), "ekf_r[1]");
        assert_eq!(name(EST + 28), "ekf_p0[1]");
        assert_eq!(name(PARAMS), rotpen_core::PARAM_TABLE[0].name);
        assert_eq!(s.vars.len(), END);
    }
}
