//! State estimators from y = [theta, alpha] and u: the paper's linear observer (Eq. 34), its
//! nonlinear observer with the gain re-placed at every step (Eq. 45), and an extended Kalman
//! filter as the standard alternative.
//!
//! Timing, the same for all three: at tick k, `update(y_k, dt)` brings the estimate from
//! t_{k-1} to t_k with the input u_{k-1} held (the plant's zero-order hold) and the
//! measurement interpolated linearly from y_{k-1} to y_k (a first-order hold: what a
//! continuous-time observer fed by a sampled sensor sees best, and causal, since y_k is
//! known at t_k). The controller then reads `estimate()` and the loop calls
//! `set_input(u_k)`. The first `update` only records y_0 (the EKF also corrects with it).

use crate::config::{validate, ConfigError};
use crate::control::design::paper_observer_poles;
#[cfg(test)]
use crate::control::place::place_observer;
use crate::control::place::PlaceError;
use crate::control::structural::{place_observer_with, Placement};
use crate::plant::integrate::rk4;
use crate::plant::model::{axpy, Dynamics, WithCoulomb};
use crate::plant::model::{output_matrix, Mat4, Pendulum, State};
use crate::simd::real::Real;
use crate::simd::{sin_cos_lanes, Lane};
use nalgebra::{Complex, Matrix2, SMatrix, Vector2};
use std::fmt;

crate::choice! {
    /// Which estimator runs.
    pub enum EstimatorKind {
        None = "none": "no estimator",
        Linear = "linear": "the paper's linear observer on the upright linearization (Eq. 34)",
        Nonlinear = "nonlinear": "the paper's nonlinear observer, its gain placed every step (Eq. 45)",
        Ekf = "ekf": "an extended Kalman filter on the same model"
    }
}

crate::config! {
    /// The state estimator from y = [theta, alpha] and u, and the gains it is designed with.
    pub struct EstimatorConfig {
        /// Which estimator.
        kind: EstimatorKind = EstimatorKind::None => "", Any;
        /// Observer poles (linear: of A - L C at upright; nonlinear: at every step).
        poles: [Complex<f64>; 4] = paper_observer_poles() => "1/s", Any;
        /// How L is placed at the poles (the linear observer's when L is absent, and the
        /// nonlinear observer's at every step).
        placement: Placement = Placement::Structural => "", Any;
        /// Linear observer gain (4 x 2); absent: placed at the poles on the design model.
        L: Option<[[f64; 2]; 4]> = None => "1/s|1/s|1/s^2|1/s^2", Any;
        /// Initial estimate.
        x0: State = State::zeros() => "rad|rad|rad/s|rad/s", State;
        /// RK4 substeps per control step (nonlinear observer, EKF).
        substeps: u32 = 1 => "", Range(1.0, crate::plant::MAX_SUBSTEPS as f64);
        /// EKF process noise spectral density on the state derivatives (diagonal).
        ekf_q: [f64; 4] = [1e-6, 1e-6, 1e-2, 1e-2] => "", NonNegative;
        /// EKF measurement noise variance on [theta, alpha] (diagonal).
        ekf_r: [f64; 2] = [1e-4, 1e-4] => "rad^2", Positive;
        /// EKF initial covariance (diagonal).
        ekf_p0: [f64; 4] = [1.0; 4] => "", NonNegative;
    }
}

impl EstimatorConfig {
    /// The EKF's noise model.
    pub fn ekf(&self) -> EkfConfig {
        EkfConfig {
            q: self.ekf_q,
            r: self.ekf_r,
            p0: self.ekf_p0,
        }
    }

    /// The linear observer's gain: given, or placed at the poles on `design`.
    pub fn linear_gain(&self, design: &Pendulum) -> Result<Mat42, ConfigError> {
        match self.L {
            Some(l) => Ok(Mat42::from_fn(|r, c| l[r][c])),
            None => crate::control::design::observer_gain(design, &self.poles, self.placement)
                .map_err(|e| ConfigError::new("poles", e.0)),
        }
    }
}

type Mat42 = SMatrix<f64, 4, 2>;

#[derive(Debug, Clone, PartialEq)]
pub enum EstimatorError {
    BadConfig(String),
    /// The estimate became non-finite; it is kept at its last finite value.
    Diverged,
    /// Pole placement failed at this estimate; the previous gain was kept.
    Place(PlaceError),
}

impl fmt::Display for EstimatorError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadConfig(s) => write!(f, "{s}"),
            Self::Diverged => write!(f, "the estimate became non-finite"),
            Self::Place(e) => write!(f, "observer pole placement failed: {e}"),
        }
    }
}

impl std::error::Error for EstimatorError {}

fn check_finite(values: &[f64], name: &str) -> Result<(), EstimatorError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(EstimatorError::BadConfig(format!("{name} must be finite")))
    }
}

fn innovation(y: &[f64; 2], x: &State) -> Vector2<f64> {
    Vector2::new(y[0] - x[0], y[1] - x[1])
}

/// The samples an estimator holds between ticks.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Held {
    y_prev: Option<[f64; 2]>,
    u: f64,
}

impl Held {
    const EMPTY: Self = Self {
        y_prev: None,
        u: 0.0,
    };

    fn save(&self, out: &mut [f64]) {
        out[0] = f64::from(u8::from(self.y_prev.is_some()));
        let y = self.y_prev.unwrap_or([0.0; 2]);
        out[1] = y[0];
        out[2] = y[1];
        out[3] = self.u;
    }

    fn load(s: &[f64]) -> Self {
        Self {
            y_prev: (s[0] != 0.0).then_some([s[1], s[2]]),
            u: s[3],
        }
    }
}

/// x_hat_dot = A x_hat + B u + L (y - C x_hat), discretized exactly for a held u and a
/// linearly interpolated y.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearObserver {
    pub a: Mat4,
    pub b: State,
    pub l: Mat42,
    x_hat: State,
    held: Held,
    dt: f64,
    phi: Mat4,
    /// Response to [u, y] held at the step's start value.
    gamma0: SMatrix<f64, 4, 3>,
    /// Response to the step's ramp in [u, y] (per unit change over the step).
    gamma1: SMatrix<f64, 4, 3>,
}

impl LinearObserver {
    pub fn new(a: Mat4, b: State, l: Mat42, x_hat0: State) -> Result<Self, EstimatorError> {
        check_finite(a.as_slice(), "observer.A")?;
        check_finite(b.as_slice(), "observer.B")?;
        check_finite(l.as_slice(), "observer.L")?;
        check_finite(x_hat0.as_slice(), "observer.x0")?;
        Ok(Self {
            a,
            b,
            l,
            x_hat: x_hat0,
            held: Held::EMPTY,
            dt: f64::NAN,
            phi: Mat4::zeros(),
            gamma0: SMatrix::zeros(),
            gamma1: SMatrix::zeros(),
        })
    }

    fn discretize(&mut self, dt: f64) {
        // z = [x, w, w'] with w = [u, y] entering through [B L] and w' its constant slope:
        // expm of the 10 x 10 block matrix gives the exact first-order-hold response.
        let acl = self.a - self.l * output_matrix();
        let mut m = SMatrix::<f64, 10, 10>::zeros();
        m.fixed_view_mut::<4, 4>(0, 0).copy_from(&acl);
        m.fixed_view_mut::<4, 1>(0, 4).copy_from(&self.b);
        m.fixed_view_mut::<4, 2>(0, 5).copy_from(&self.l);
        m.fixed_view_mut::<3, 3>(4, 7)
            .copy_from(&nalgebra::Matrix3::identity());
        let e = crate::linalg::expm(&(m * dt));
        self.phi = e.fixed_view::<4, 4>(0, 0).into_owned();
        self.gamma0 = e.fixed_view::<4, 3>(0, 4).into_owned();
        // E13 multiplies the slope w' = dw / dt; fold the 1 / dt in here.
        self.gamma1 = e.fixed_view::<4, 3>(0, 7).into_owned() / dt;
        self.dt = dt;
    }

    pub fn estimate(&self) -> State {
        self.x_hat
    }

    /// The exact discretization at `dt` that `update` applies: (Phi, Gamma0, Gamma1), the
    /// next estimate being Phi x_hat + Gamma0 w0 + Gamma1 dw with w0 = [u, y_{k-1}] and
    /// dw = [0, y_k - y_{k-1}] (for a driver that runs the update elsewhere, `sim::lanes`).
    pub(crate) fn transition(&mut self, dt: f64) -> (Mat4, SMatrix<f64, 4, 3>, SMatrix<f64, 4, 3>) {
        if dt != self.dt {
            self.discretize(dt);
        }
        (self.phi, self.gamma0, self.gamma1)
    }

    pub fn reset(&mut self, x_hat0: State) {
        self.x_hat = x_hat0;
        self.held = Held::EMPTY;
    }

    pub fn set_input(&mut self, u: f64) {
        self.held.u = u;
    }

    pub fn update(&mut self, y: &[f64; 2], dt: f64) -> Result<(), EstimatorError> {
        let Some(y0) = self.held.y_prev else {
            self.held.y_prev = Some(*y);
            return Ok(());
        };
        if dt != self.dt {
            self.discretize(dt);
        }
        let u = self.held.u;
        let w0 = nalgebra::Vector3::new(u, y0[0], y0[1]);
        let dw = nalgebra::Vector3::new(0.0, y[0] - y0[0], y[1] - y0[1]);
        let next = self.phi * self.x_hat + self.gamma0 * w0 + self.gamma1 * dw;
        if !next.iter().all(|v| v.is_finite()) {
            return Err(EstimatorError::Diverged);
        }
        self.x_hat = next;
        self.held.y_prev = Some(*y);
        Ok(())
    }
}

/// x_hat_dot = f(x_hat, u) + L(x_hat) (y - C x_hat), with L(x_hat) placed on the analytic
/// Jacobian at the current estimate at every step, held over the step, RK4-integrated.
#[derive(Debug, Clone, PartialEq)]
pub struct NonlinearObserver {
    pub model: Pendulum,
    pub poles: [Complex<f64>; 4],
    pub placement: Placement,
    pub substeps: u32,
    x_hat: State,
    held: Held,
    l: Mat42,
    /// Steps at which placement failed and the previous gain was kept.
    pub place_failures: u64,
}

impl NonlinearObserver {
    pub fn new(
        model: Pendulum,
        poles: [Complex<f64>; 4],
        placement: Placement,
        x_hat0: State,
        substeps: u32,
    ) -> Result<Self, EstimatorError> {
        check_finite(x_hat0.as_slice(), "observer.x0")?;
        // Validate the poles once on the upright linearization, and start from that gain.
        let (a, _) = model.jacobians(&State::zeros(), 0.0);
        let l = place_observer_with(placement, &a, &output_matrix(), &poles)
            .map_err(EstimatorError::Place)?;
        Ok(Self {
            model,
            poles,
            placement,
            substeps: substeps.max(1),
            x_hat: x_hat0,
            held: Held::EMPTY,
            l,
            place_failures: 0,
        })
    }

    pub fn estimate(&self) -> State {
        self.x_hat
    }

    /// The gain used in the last step.
    pub fn gain(&self) -> Mat42 {
        self.l
    }

    /// The input held over the last step (the one its gain was placed for).
    pub fn held_input(&self) -> f64 {
        self.held.u
    }

    /// The sample y_{k-1} the next update interpolates from (None before the first update).
    pub fn held_sample(&self) -> Option<[f64; 2]> {
        self.held.y_prev
    }

    pub fn reset(&mut self, x_hat0: State) {
        self.x_hat = x_hat0;
        self.held = Held::EMPTY;
        self.place_failures = 0;
    }

    pub fn set_input(&mut self, u: f64) {
        self.held.u = u;
    }

    pub fn update(&mut self, y: &[f64; 2], dt: f64) -> Result<(), EstimatorError> {
        let Some(y0) = self.held.y_prev else {
            self.held.y_prev = Some(*y);
            return Ok(());
        };
        let u = self.held.u;
        let (a, _) = self.model.jacobians(&self.x_hat, u);
        // Nothing is committed before the step is known to be finite: a refused update
        // leaves the observer (gain and failure count included) as it was.
        let (l, result) =
            match place_observer_with(self.placement, &a, &output_matrix(), &self.poles) {
                Ok(l) => (l, Ok(())),
                Err(e) => (self.l, Err(EstimatorError::Place(e))),
            };
        let x = [self.x_hat[0], self.x_hat[1], self.x_hat[2], self.x_hat[3]];
        let (gain, dy) = (gain_rows(&l), [y[0] - y0[0], y[1] - y0[1]]);
        let n = self.substeps.max(1);
        let steps = TvSteps::new(dt, f64::from(n));
        let k = self.model.constants();
        let next = State::from(match self.model.coulomb() {
            None => ObserverRhs::new(k, u, gain, y0, dy).integrate(x, n, &steps),
            Some(&friction) => {
                let with = WithCoulomb { k, friction };
                ObserverRhs::new(&with, u, gain, y0, dy).integrate(x, n, &steps)
            }
        });
        if !next.iter().all(|v| v.is_finite()) {
            return Err(EstimatorError::Diverged);
        }
        self.l = l;
        if result.is_err() {
            self.place_failures += 1;
        }
        self.x_hat = next;
        self.held.y_prev = Some(*y);
        // A failed placement is reported but not fatal: the step ran with the previous gain.
        result
    }
}

/// L (4 x 2) as rows.
fn gain_rows<T: Copy>(l: &SMatrix<T, 4, 2>) -> [[T; 2]; 4] {
    std::array::from_fn(|r| [l[(r, 0)], l[(r, 1)]])
}

/// The step sizes of the nonlinear observer's RK4 over an update of `dt`: h = dt / substeps,
/// h / 2 and h / 6 (f64 or lanes).
#[derive(Debug, Clone, Copy)]
pub(crate) struct TvSteps<L> {
    pub dt: L,
    pub h: L,
    pub half: L,
    pub sixth: L,
}

impl<L: Real> TvSteps<L> {
    #[inline(always)]
    pub fn new(dt: L, substeps: L) -> Self {
        let h = dt / substeps;
        Self {
            dt,
            h,
            half: L::splat(0.5) * h,
            sixth: h / L::splat(6.0),
        }
    }
}

/// The nonlinear observer's right-hand side over one update, x' = f(x, u) + L (y(s) - C x)
/// with y(s) from y_{k-1} to y_k in a straight line, and its RK4 (classical, the stage times
/// s, s + h/2, s + h): one statement of the arithmetic for [`NonlinearObserver::update`]
/// (f64) and `control::observer_lanes` (lanes).
pub(crate) struct ObserverRhs<'a, L, D> {
    dynamics: &'a D,
    u: L,
    gain: [[L; 2]; 4],
    y0: [L; 2],
    /// y_k - y_{k-1}.
    dy: [L; 2],
}

impl<'a, L: Lane, D: Dynamics<L>> ObserverRhs<'a, L, D> {
    #[inline(always)]
    pub fn new(dynamics: &'a D, u: L, gain: [[L; 2]; 4], y0: [L; 2], dy: [L; 2]) -> Self {
        Self {
            dynamics,
            u,
            gain,
            y0,
            dy,
        }
    }

    /// The right-hand side at x, a fraction `frac` into the step, alpha's (sin, cos) `sc`.
    #[inline(always)]
    fn at(&self, x: &[L; 4], frac: L, sc: (L, L)) -> [L; 4] {
        let f = self.dynamics.derivatives_sc(x, self.u, sc.0, sc.1);
        let (y0, dy, g) = (&self.y0, &self.dy, &self.gain);
        let e = [(y0[0] + frac * dy[0]) - x[0], (y0[1] + frac * dy[1]) - x[1]];
        [
            f[0] + (g[0][0] * e[0] + g[0][1] * e[1]),
            f[1] + (g[1][0] * e[0] + g[1][1] * e[1]),
            f[2] + (g[2][0] * e[0] + g[2][1] * e[1]),
            f[3] + (g[3][0] * e[0] + g[3][1] * e[1]),
        ]
    }

    /// RK4 substep `i` (from s = i h) from x, whose alpha's (sin, cos) is `sc`.
    #[inline(always)]
    pub fn substep(&self, x: &[L; 4], i: u32, st: &TvSteps<L>, sc: (L, L)) -> [L; 4] {
        let s = L::splat(f64::from(i)) * st.h;
        let mid = (s + st.half) / st.dt;
        let k1 = self.at(x, s / st.dt, sc);
        let x2 = axpy(x, &k1, st.half);
        let k2 = self.at(&x2, mid, sin_cos_lanes(x2[1]));
        let x3 = axpy(x, &k2, st.half);
        let k3 = self.at(&x3, mid, sin_cos_lanes(x3[1]));
        let x4 = axpy(x, &k3, st.h);
        let k4 = self.at(&x4, (s + st.h) / st.dt, sin_cos_lanes(x4[1]));
        let two = L::splat(2.0);
        let mut next = *x;
        for r in 0..4 {
            next[r] = x[r] + (k1[r] + (k2[r] + k3[r]) * two + k4[r]) * st.sixth;
        }
        next
    }

    /// `substeps` substeps from x over the update.
    #[inline(always)]
    pub fn integrate(&self, x: [L; 4], substeps: u32, st: &TvSteps<L>) -> [L; 4] {
        let mut x = x;
        for i in 0..substeps {
            x = self.substep(&x, i, st, sin_cos_lanes(x[1]));
        }
        x
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EkfConfig {
    /// Process noise spectral density on the state derivatives (diagonal), per s.
    pub q: [f64; 4],
    /// Measurement noise variance on [theta, alpha], rad^2.
    pub r: [f64; 2],
    /// Initial covariance (diagonal).
    pub p0: [f64; 4],
}

/// Continuous-discrete extended Kalman filter on the same model: `update(y_k)` predicts
/// from t_{k-1} with u_{k-1} and then corrects with y_k.
#[derive(Debug, Clone, PartialEq)]
pub struct Ekf {
    pub model: Pendulum,
    pub config: EkfConfig,
    pub substeps: u32,
    x_hat: State,
    p: Mat4,
    held: Held,
}

impl Ekf {
    pub fn new(
        model: Pendulum,
        config: EkfConfig,
        x_hat0: State,
        substeps: u32,
    ) -> Result<Self, EstimatorError> {
        check_finite(x_hat0.as_slice(), "ekf.x0")?;
        let ok = config
            .q
            .iter()
            .chain(&config.p0)
            .all(|v| v.is_finite() && *v >= 0.0)
            && config.r.iter().all(|v| v.is_finite() && *v > 0.0);
        if !ok {
            return Err(EstimatorError::BadConfig(
                "ekf: q and p0 must be >= 0, r must be > 0".into(),
            ));
        }
        let p = Mat4::from_diagonal(&State::from(config.p0));
        Ok(Self {
            model,
            config,
            substeps: substeps.max(1),
            x_hat: x_hat0,
            p,
            held: Held::EMPTY,
        })
    }

    pub fn estimate(&self) -> State {
        self.x_hat
    }

    pub fn covariance(&self) -> Mat4 {
        self.p
    }

    pub fn reset(&mut self, x_hat0: State) {
        self.x_hat = x_hat0;
        self.p = Mat4::from_diagonal(&State::from(self.config.p0));
        self.held = Held::EMPTY;
    }

    pub fn set_input(&mut self, u: f64) {
        self.held.u = u;
    }

    pub fn update(&mut self, y: &[f64; 2], dt: f64) -> Result<(), EstimatorError> {
        let (mut x, mut p) = (self.x_hat, self.p);
        if self.held.y_prev.is_some() {
            // Predict: the state by RK4, the covariance through the Jacobian's transition matrix.
            let (m, u) = (&self.model, self.held.u);
            let (a, _) = m.jacobians(&x, u);
            x = rk4(|z| m.derivatives(z, u), &x, dt, self.substeps);
            let phi = crate::linalg::expm(&(a * dt));
            p = phi * p * phi.transpose() + Mat4::from_diagonal(&State::from(self.config.q)) * dt;
        }
        // Correct with y_k (Joseph form keeps P symmetric positive semi-definite).
        let c = output_matrix();
        let r = Matrix2::new(self.config.r[0], 0.0, 0.0, self.config.r[1]);
        let s_inv = (c * p * c.transpose() + r)
            .try_inverse()
            .ok_or(EstimatorError::Diverged)?;
        let k = p * c.transpose() * s_inv;
        x += k * innovation(y, &x);
        let ikc = Mat4::identity() - k * c;
        p = ikc * p * ikc.transpose() + k * r * k.transpose();
        p = (p + p.transpose()) * 0.5;
        if !x.iter().chain(p.iter()).all(|v| v.is_finite()) {
            return Err(EstimatorError::Diverged);
        }
        self.x_hat = x;
        self.p = p;
        self.held.y_prev = Some(*y);
        Ok(())
    }
}

/// The estimator in the loop, selected by configuration.
#[derive(Debug, Clone, PartialEq)]
pub enum Estimator {
    Linear(LinearObserver),
    Nonlinear(NonlinearObserver),
    Ekf(Ekf),
}

impl Estimator {
    /// The estimator a configuration selects, designed on `design` (None for kind = none).
    pub fn new(design: &Pendulum, config: &EstimatorConfig) -> Result<Option<Self>, ConfigError> {
        validate(config)?;
        let bad = |e: EstimatorError| match e {
            EstimatorError::Place(p) => ConfigError::new("poles", p.to_string()),
            e => ConfigError::new("", e.to_string()),
        };
        let (x0, sub) = (config.x0, config.substeps);
        Ok(match config.kind {
            EstimatorKind::None => None,
            EstimatorKind::Linear => {
                let (a, b) = design.jacobians(&State::zeros(), 0.0);
                let l = config.linear_gain(design)?;
                Some(Self::Linear(LinearObserver::new(a, b, l, x0).map_err(bad)?))
            }
            EstimatorKind::Nonlinear => Some(Self::Nonlinear(
                NonlinearObserver::new(*design, config.poles, config.placement, x0, sub)
                    .map_err(bad)?,
            )),
            EstimatorKind::Ekf => Some(Self::Ekf(
                Ekf::new(*design, config.ekf(), x0, sub).map_err(bad)?,
            )),
        })
    }

    /// Slots in [`Estimator::save`].
    pub const SLOTS: usize = 24;

    /// The evolving state as numbers, for checkpoints (e.g. FMU state slots): the estimate
    /// (4), the held samples (y_{k-1} flag and value, u_{k-1}: 4), then the last gain L
    /// (nonlinear, 8, row-major) or the covariance P (EKF, 16). `load` restores it on an
    /// estimator of the same configuration (caches such as the linear observer's
    /// discretization are kept).
    pub fn save(&self) -> [f64; Self::SLOTS] {
        let mut s = [0.0; Self::SLOTS];
        let (x, held) = match self {
            Self::Linear(o) => (o.x_hat, o.held),
            Self::Nonlinear(o) => {
                for r in 0..4 {
                    for c in 0..2 {
                        s[8 + 2 * r + c] = o.l[(r, c)];
                    }
                }
                (o.x_hat, o.held)
            }
            Self::Ekf(o) => {
                for r in 0..4 {
                    for c in 0..4 {
                        s[8 + 4 * r + c] = o.p[(r, c)];
                    }
                }
                (o.x_hat, o.held)
            }
        };
        s[..4].copy_from_slice(x.as_slice());
        held.save(&mut s[4..8]);
        s
    }

    /// Why `s` is not a state this estimator could have saved, if it is not (checked slot by
    /// slot as [`Estimator::save`] writes them; `load` trusts its input).
    pub fn check_saved(&self, s: &[f64; Self::SLOTS]) -> Result<(), String> {
        use crate::config::show;
        use crate::plant::model::{out_of_range, ANGLE_MAX, STATE_NAMES};
        if let Some(i) = out_of_range(&s[..4]) {
            return Err(format!(
                "[{i}] (the estimate's {}) = {} is outside the model's valid state range",
                STATE_NAMES[i],
                show(s[i])
            ));
        }
        if s[4] != 0.0 && s[4] != 1.0 {
            return Err(format!(
                "[4] (a sample is held) must be 0 or 1, got {}",
                show(s[4])
            ));
        }
        for i in 5..7 {
            if !(s[i].abs() <= ANGLE_MAX) || (s[4] == 0.0 && s[i] != 0.0) {
                return Err(format!(
                    "[{i}] (the held sample y) must be an angle within +-{ANGLE_MAX:e} rad \
                     (0 when none is held), got {}",
                    show(s[i])
                ));
            }
        }
        if !s[7].is_finite() {
            return Err(format!(
                "[7] (the held input u) must be finite, got {}",
                show(s[7])
            ));
        }
        let used = match self {
            Self::Linear(_) => 8,
            Self::Nonlinear(_) => 16,
            Self::Ekf(_) => 24,
        };
        if let Some(i) = (8..used).find(|&i| !s[i].is_finite()) {
            return Err(format!(
                "[{i}] (a gain or covariance entry) must be finite, got {}",
                show(s[i])
            ));
        }
        if let Some(i) = (used..Self::SLOTS).find(|&i| s[i] != 0.0) {
            return Err(format!(
                "[{i}] is unused by this estimator and must be 0, got {}",
                show(s[i])
            ));
        }
        if let Self::Ekf(_) = self {
            let p = |r: usize, c: usize| s[8 + 4 * r + c];
            for r in 0..4 {
                if p(r, r) < 0.0 {
                    return Err(format!(
                        "[{}] (the covariance P[{r}][{r}]) must be >= 0, got {}",
                        8 + 5 * r,
                        p(r, r)
                    ));
                }
                for c in 0..r {
                    if p(r, c) != p(c, r) {
                        return Err(format!(
                            "[{}] (the covariance P[{r}][{c}]) must equal P[{c}][{r}] (P is \
                             symmetric), got {} and {}",
                            8 + 4 * r + c,
                            p(r, c),
                            p(c, r)
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    pub fn load(&mut self, s: &[f64; Self::SLOTS]) {
        let x = State::from_column_slice(&s[..4]);
        let held = Held::load(&s[4..8]);
        match self {
            Self::Linear(o) => {
                o.x_hat = x;
                o.held = held;
            }
            Self::Nonlinear(o) => {
                o.x_hat = x;
                o.held = held;
                o.l = Mat42::from_fn(|r, c| s[8 + 2 * r + c]);
            }
            Self::Ekf(o) => {
                o.x_hat = x;
                o.held = held;
                o.p = Mat4::from_fn(|r, c| s[8 + 4 * r + c]);
            }
        }
    }

    /// Updates at which the gain placement failed and the previous gain was kept (only the
    /// nonlinear observer places a gain as it runs; the others never fail to).
    pub fn place_failures(&self) -> u64 {
        match self {
            Self::Nonlinear(o) => o.place_failures,
            _ => 0,
        }
    }

    /// Restores the count of [`Estimator::place_failures`] (a checkpoint's); a no-op for an
    /// estimator that places no gain.
    pub fn set_place_failures(&mut self, n: u64) {
        if let Self::Nonlinear(o) = self {
            o.place_failures = n;
        }
    }

    pub fn estimate(&self) -> State {
        match self {
            Self::Linear(o) => o.estimate(),
            Self::Nonlinear(o) => o.estimate(),
            Self::Ekf(o) => o.estimate(),
        }
    }

    pub fn update(&mut self, y: &[f64; 2], dt: f64) -> Result<(), EstimatorError> {
        match self {
            Self::Linear(o) => o.update(y, dt),
            Self::Nonlinear(o) => o.update(y, dt),
            Self::Ekf(o) => o.update(y, dt),
        }
    }

    pub fn set_input(&mut self, u: f64) {
        match self {
            Self::Linear(o) => o.set_input(u),
            Self::Nonlinear(o) => o.set_input(u),
            Self::Ekf(o) => o.set_input(u),
        }
    }

    pub fn reset(&mut self, x_hat0: State) {
        match self {
            Self::Linear(o) => o.reset(x_hat0),
            Self::Nonlinear(o) => o.reset(x_hat0),
            Self::Ekf(o) => o.reset(x_hat0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::scalar::Plant;

    fn poles() -> [Complex<f64>; 4] {
        [-4.0, -4.5, -5.0, -5.5].map(|p| Complex::new(p, 0.0))
    }

    /// Runs an estimator against a plant with the loop's timing; returns the worst error
    /// over the last `late` steps.
    fn track(
        est: &mut Estimator,
        plant: &mut Plant,
        steps: usize,
        late: usize,
        u: impl Fn(usize) -> f64,
    ) -> f64 {
        let dt = 1e-3;
        let mut worst: f64 = 0.0;
        for k in 0..steps {
            est.update(&[plant.state[0], plant.state[1]], dt).unwrap();
            if k + late >= steps {
                worst = worst.max((plant.state - est.estimate()).amax());
            }
            est.set_input(u(k));
            plant.step(u(k), dt).unwrap();
        }
        worst
    }

    #[test]
    fn saved_states_pass_their_check_and_a_diverging_step_changes_nothing() {
        let m = Pendulum::paper();
        for kind in [
            EstimatorKind::Linear,
            EstimatorKind::Nonlinear,
            EstimatorKind::Ekf,
        ] {
            let cfg = EstimatorConfig {
                kind,
                ..Default::default()
            };
            let mut est = Estimator::new(&m, &cfg).unwrap().unwrap();
            assert_eq!(est.check_saved(&est.save()), Ok(()), "{kind:?} fresh");
            let mut plant = Plant::new(m, State::new(0.0, 0.05, 0.0, 0.0), 2);
            track(&mut est, &mut plant, 50, 1, |k| 0.1 * (k as f64).sin());
            let saved = est.save();
            assert_eq!(est.check_saved(&saved), Ok(()), "{kind:?}");
            let mut bad = saved;
            bad[4] = 0.5;
            assert!(est.check_saved(&bad).unwrap_err().starts_with("[4]"));
            // A wild sample: the step is refused and nothing is committed.
            // (A step linear in y may stay finite; the binding refuses an estimate that
            // leaves the valid range. The nonlinear observer's RK4 overflows.)
            let before = est.clone();
            let result = est.update(&[0.0, 1e300], 1e-3);
            if kind == EstimatorKind::Nonlinear {
                assert_eq!(result, Err(EstimatorError::Diverged));
            }
            if result.is_err() {
                assert_eq!(est, before, "{kind:?}");
            }
        }
    }

    #[test]
    fn linear_observer_decays_exactly_like_a_minus_lc() {
        let m = Pendulum::paper();
        let (a, b) = m.jacobians(&State::zeros(), 0.0);
        let l = place_observer(&a, &output_matrix(), &poles()).unwrap();
        let e0 = State::new(0.1, -0.1, 0.3, 0.2);
        let mut obs = LinearObserver::new(a, b, l, e0).unwrap();
        // Plant at rest at the origin: the estimate is the error, e(t) = expm((A - L C) t) e0.
        for _ in 0..=2000 {
            obs.update(&[0.0, 0.0], 1e-3).unwrap();
        }
        let want = crate::linalg::expm(&((a - l * output_matrix()) * 2.0)) * e0;
        assert!(
            (obs.estimate() - want).amax() < 1e-12,
            "{} vs {}",
            obs.estimate(),
            want
        );
    }

    #[test]
    fn linear_observer_tracks_the_linear_plant_with_a_ramp_hold() {
        // With y interpolated linearly, a slowly varying input leaves only O(dt^2) error.
        let m = Pendulum::paper();
        let (a, b) = m.jacobians(&State::zeros(), 0.0);
        let l = place_observer(&a, &output_matrix(), &poles()).unwrap();
        let mut obs = LinearObserver::new(a, b, l, State::repeat(0.05)).unwrap();
        let dt = 1e-3;
        let (phi, gam) = crate::linalg::discretize_zoh(
            &a,
            &SMatrix::<f64, 4, 1>::from_column_slice(b.as_slice()),
            dt,
        );
        let mut x = State::zeros();
        let mut worst: f64 = 0.0;
        for k in 0..3000 {
            obs.update(&[x[0], x[1]], dt).unwrap();
            if k > 2500 {
                worst = worst.max((x - obs.estimate()).amax());
            }
            // Stabilized by the paper's gain so the state stays bounded.
            let kx = -13.98 * x[0] + 293.8 * x[1] - 8.33 * x[2] + 31.38 * x[3];
            let u = -kx + 0.5 * (k as f64 * 1e-3 * 3.0).sin();
            obs.set_input(u);
            x = phi * x + gam * u;
        }
        assert!(worst < 1e-4, "{worst}");
    }

    #[test]
    fn nonlinear_observer_converges_on_a_falling_pendulum() {
        let m = Pendulum::paper();
        let mut plant = Plant::new(m, State::new(0.0, 0.05, 0.0, 0.0), 2);
        let obs =
            NonlinearObserver::new(m, poles(), Placement::Knv, State::repeat(0.5), 1).unwrap();
        let mut est = Estimator::Nonlinear(obs);
        let worst = track(&mut est, &mut plant, 4000, 1000, |_| 0.0);
        assert!(worst < 1e-4, "{worst}");
        let Estimator::Nonlinear(obs) = est else {
            unreachable!()
        };
        assert_eq!(obs.place_failures, 0);
    }

    #[test]
    fn the_per_step_gain_places_the_poles_at_every_step() {
        // Along a falling pendulum (alpha through every angle), both methods: the achieved
        // eigenvalues of A(x_hat) - L C stay within 1e-8 of the requested poles.
        use crate::control::design::{eigenvalues, pole_error};
        let m = Pendulum::paper();
        let requested = [
            Complex::new(-4.0, 1.0),
            Complex::new(-4.0, -1.0),
            Complex::new(-5.0, 0.0),
            Complex::new(-5.5, 0.0),
        ];
        for method in [Placement::Structural, Placement::Knv] {
            for ps in [poles(), requested] {
                let mut plant = Plant::new(m, State::new(0.0, 0.05, 0.0, 0.0), 2);
                let mut obs = NonlinearObserver::new(m, ps, method, State::repeat(0.5), 1).unwrap();
                let mut worst: f64 = 0.0;
                for k in 0..3000 {
                    let (x_hat, u) = (obs.estimate(), 0.2 * (k as f64 * 1e-3).sin());
                    obs.update(&[plant.state[0], plant.state[1]], 1e-3).unwrap();
                    if k > 0 {
                        let (a, _) = m.jacobians(&x_hat, obs.held_input());
                        let e = eigenvalues(&(a - obs.gain() * output_matrix()));
                        worst = worst.max(pole_error(&e, &ps));
                    }
                    obs.set_input(u);
                    plant.step(u, 1e-3).unwrap();
                }
                assert!(worst < 1e-8, "{method:?}: {worst:e}");
            }
        }
    }

    #[test]
    fn ekf_converges_on_a_falling_pendulum() {
        let m = Pendulum::paper();
        let mut plant = Plant::new(m, State::new(0.0, 0.05, 0.0, 0.0), 2);
        let mut est = Estimator::Ekf(
            Ekf::new(m, EstimatorConfig::default().ekf(), State::repeat(0.5), 1).unwrap(),
        );
        let worst = track(&mut est, &mut plant, 4000, 1000, |_| 0.0);
        assert!(worst < 1e-2, "{worst}");
    }

    #[test]
    fn save_and_load_continue_bit_for_bit() {
        let m = Pendulum::paper();
        let (a, b) = m.jacobians(&State::zeros(), 0.0);
        let l = place_observer(&a, &output_matrix(), &poles()).unwrap();
        let all = [
            Estimator::Linear(LinearObserver::new(a, b, l, State::repeat(0.1)).unwrap()),
            Estimator::Nonlinear(
                NonlinearObserver::new(m, poles(), Placement::Knv, State::repeat(0.1), 1).unwrap(),
            ),
            Estimator::Ekf(
                Ekf::new(m, EstimatorConfig::default().ekf(), State::repeat(0.1), 1).unwrap(),
            ),
        ];
        for mut e in all {
            let mut fresh = e.clone();
            for k in 0..5 {
                e.update(&[0.01 * k as f64, 0.02], 1e-3).unwrap();
                e.set_input(0.3);
            }
            fresh.load(&e.save());
            e.update(&[0.06, 0.01], 1e-3).unwrap();
            fresh.update(&[0.06, 0.01], 1e-3).unwrap();
            assert_eq!(e.save().map(f64::to_bits), fresh.save().map(f64::to_bits));
        }
    }

    #[test]
    fn bad_configs_are_rejected() {
        let m = Pendulum::paper();
        assert!(
            NonlinearObserver::new(m, poles(), Placement::Knv, State::repeat(f64::NAN), 1).is_err()
        );
        let bad = EkfConfig {
            r: [0.0, 1.0],
            ..EstimatorConfig::default().ekf()
        };
        assert!(Ekf::new(m, bad, State::zeros(), 1).is_err());
        let l = Mat42::repeat(f64::INFINITY);
        assert!(LinearObserver::new(Mat4::zeros(), State::zeros(), l, State::zeros()).is_err());
    }
}
