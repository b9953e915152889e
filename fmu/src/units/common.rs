//! Row groups and readers shared by the units (the state seen by a controller, the physical
//! parameters, fixed-size slot blocks).

use crate::model::{Values, Var};
use nalgebra::{Complex, SMatrix};
use rotpen_core::blocks::estimator::output_matrix;
use rotpen_core::blocks::{Ekf, EkfConfig, Estimator, LinearObserver, NonlinearObserver};
use rotpen_core::closed_loop::EstimatorConfig;
use rotpen_core::place::place_observer;
use rotpen_core::{Params, Pendulum, State, NUM_PARAMS, PARAM_TABLE};

/// (name, unit, description) of the four state components.
pub const STATE_ROWS: [(&str, &str, &str); 4] = [
    ("theta", "rad", "arm angle"),
    ("alpha", "rad", "pendulum angle, 0 upright"),
    ("theta_dot", "rad/s", "arm angular velocity"),
    ("alpha_dot", "rad/s", "pendulum angular velocity"),
];

/// Four inputs `{prefix}.theta` ... `{prefix}.alpha_dot`.
pub fn state_inputs(v: &mut Vec<Var>, prefix: &str, what: &str) {
    for (name, unit, desc) in STATE_ROWS {
        v.push(Var::input(&format!("{prefix}.{name}"), &format!("{what}: {desc}"), 0.0).unit(unit));
    }
}

/// Four parameters `{prefix}[1]` ... `{prefix}[4]` (state-shaped).
pub fn state_parameters(v: &mut Vec<Var>, prefix: &str, what: &str, start: [f64; 4]) {
    for (k, (name, unit, desc)) in STATE_ROWS.iter().enumerate() {
        v.push(
            Var::parameter(
                &format!("{prefix}.{name}"),
                &format!("{what}: {desc}"),
                start[k],
            )
            .unit(unit),
        );
    }
}

/// The physical parameters in `PARAM_TABLE` order, start = the `paper` preset.
pub fn physical_parameters(v: &mut Vec<Var>) {
    for (info, start) in PARAM_TABLE.iter().zip(Params::paper().to_array()) {
        v.push(
            Var::parameter(info.name, info.description, start)
                .unit(info.unit)
                .min(0.0),
        );
    }
}

/// The pendulum model from the `NUM_PARAMS` rows starting at `at`.
pub fn pendulum(v: &Values, at: usize) -> Result<Pendulum, String> {
    let mut p = [0.0; NUM_PARAMS];
    p.copy_from_slice(&v.var[at..at + NUM_PARAMS]);
    let params = Params::from_array(&p).map_err(|e| e.to_string())?;
    Pendulum::new(params).map_err(|e| e.to_string())
}

pub fn state(v: &Values, at: usize) -> State {
    State::from_fn(|i, _| v.var[at + i])
}

pub fn vars<const N: usize>(v: &Values, at: usize) -> [f64; N] {
    std::array::from_fn(|i| v.var[at + i])
}

pub fn slots<const N: usize>(v: &Values, at: usize) -> [f64; N] {
    std::array::from_fn(|i| v.internal[at + i])
}

pub fn store(v: &mut Values, at: usize, s: &[f64]) {
    v.internal[at..at + s.len()].copy_from_slice(s);
}

/// Checks that a value is finite and > 0 (parameters whose zero makes no sense).
pub fn positive(name: &str, x: f64) -> Result<f64, String> {
    if x.is_finite() && x > 0.0 {
        Ok(x)
    } else {
        Err(format!("{name} must be finite and > 0, got {x}"))
    }
}

/// Rows of [`estimator_parameters`].
pub const ESTIMATOR_ROWS: usize = 32;

/// The estimator's parameter rows (`prefix` prepended to every name): observer poles (real
/// and imaginary parts), `gain_from_poles` and the explicit linear gain L, the initial
/// estimate, RK4 substeps, the EKF's q, r, p0.
pub fn estimator_parameters(v: &mut Vec<Var>, prefix: &str) {
    let n = |s: &str| format!("{prefix}{s}");
    let poles = [-4.0, -4.5, -5.0, -5.5];
    for (i, p) in poles.iter().enumerate() {
        v.push(
            Var::parameter(
                &n(&format!("pole_re[{}]", i + 1)),
                "Observer pole, real part",
                *p,
            )
            .unit("1/s"),
        );
    }
    for i in 0..4 {
        v.push(
            Var::parameter(
                &n(&format!("pole_im[{}]", i + 1)),
                "Observer pole, imaginary part (complex poles in conjugate pairs)",
                0.0,
            )
            .unit("1/s"),
        );
    }
    v.push(
        Var::parameter(
            &n("gain_from_poles"),
            "Linear observer: place L on the upright linearization from the poles (else use L[i,j])",
            1.0,
        )
        .boolean(),
    );
    for r in 0..4 {
        for c in 0..2 {
            let unit = if r < 2 { "1/s" } else { "1/s^2" };
            v.push(
                Var::parameter(
                    &n(&format!("L[{},{}]", r + 1, c + 1)),
                    "Linear observer gain (4 x 2), used when gain_from_poles = false",
                    0.0,
                )
                .unit(unit),
            );
        }
    }
    state_parameters(v, &n("x0"), "Initial estimate", [0.0; 4]);
    v.push(
        Var::parameter(
            &n("substeps"),
            "RK4 substeps per step (nonlinear observer, EKF)",
            1.0,
        )
        .integer()
        .min(1.0)
        .max(10000.0),
    );
    let d = EkfConfig::default();
    for (i, q) in d.q.iter().enumerate() {
        v.push(
            Var::parameter(
                &n(&format!("ekf_q[{}]", i + 1)),
                "EKF process noise density (diagonal)",
                *q,
            )
            .min(0.0),
        );
    }
    for (i, r) in d.r.iter().enumerate() {
        v.push(
            Var::parameter(
                &n(&format!("ekf_r[{}]", i + 1)),
                "EKF measurement noise variance, rad^2 (diagonal)",
                *r,
            )
            .min(0.0),
        );
    }
    for (i, p) in d.p0.iter().enumerate() {
        v.push(
            Var::parameter(
                &n(&format!("ekf_p0[{}]", i + 1)),
                "EKF initial covariance (diagonal)",
                *p,
            )
            .min(0.0),
        );
    }
}

/// The estimator configuration of `kind` (0 linear, 1 nonlinear, 2 EKF) from the rows of
/// [`estimator_parameters`] at `at`; also the initial estimate and the substeps.
pub fn estimator_config(
    v: &Values,
    at: usize,
    kind: i32,
    model: &Pendulum,
) -> Result<(EstimatorConfig, State, u32), String> {
    let poles: [Complex<f64>; 4] =
        std::array::from_fn(|i| Complex::new(v.real(at + i), v.real(at + 4 + i)));
    let x0 = state(v, at + 17);
    let substeps = v.int(at + 21);
    if !(1..=10_000).contains(&substeps) {
        return Err(format!("substeps must be in 1..=10000, got {substeps}"));
    }
    let cfg = match kind {
        0 => {
            let (a, b) = model.jacobians(&State::zeros(), 0.0);
            let l = if v.boolean(at + 8) {
                place_observer(&a, &output_matrix(), &poles)
                    .map_err(|e| format!("observer poles: {e}"))?
            } else {
                SMatrix::<f64, 4, 2>::from_fn(|r, c| v.real(at + 9 + 2 * r + c))
            };
            EstimatorConfig::Linear { a, b, l }
        }
        1 => EstimatorConfig::Nonlinear { poles },
        2 => EstimatorConfig::Ekf(EkfConfig {
            q: vars(v, at + 22),
            r: vars(v, at + 26),
            p0: vars(v, at + 28),
        }),
        k => return Err(format!("observer kind must be 0, 1 or 2, got {k}")),
    };
    Ok((cfg, x0, substeps as u32))
}

/// The estimator block for a configuration (what `ClosedLoop::new` builds).
pub fn estimator(
    cfg: &EstimatorConfig,
    model: Pendulum,
    x0: State,
    substeps: u32,
) -> Result<Estimator, String> {
    Ok(match cfg {
        EstimatorConfig::Linear { a, b, l } => {
            Estimator::Linear(LinearObserver::new(*a, *b, *l, x0).map_err(|e| e.to_string())?)
        }
        EstimatorConfig::Nonlinear { poles } => Estimator::Nonlinear(
            NonlinearObserver::new(model, *poles, x0, substeps).map_err(|e| e.to_string())?,
        ),
        EstimatorConfig::Ekf(c) => {
            Estimator::Ekf(Ekf::new(model, *c, x0, substeps).map_err(|e| e.to_string())?)
        }
    })
}
