//! The nonlinear rotary-pendulum plant in manipulator form
//! H(q) q_dd + C(q, q_d) q_d + G(q) + F(q_d) = B u, with alpha = 0 upright and F the optional,
//! smoothed Coulomb friction of the two joints ([`Coulomb`]; absent by default).
//!
//! The paper's printing errors are corrected here (see `docs/paper-notes.md`):
//! C(1,2) carries alpha_dot, and the potential is (1/2) m_p g L_p cos(alpha).

use crate::plant::params::{ParamError, Params, NUM_PARAMS};
use crate::simd::real::{Real, StageTrig};
use crate::simd::trig::{sin_cos, Trig};
use nalgebra::{Matrix2, SMatrix, SVector, Vector2};
use std::hint::select_unpredictable;

/// State [theta, alpha, theta_dot, alpha_dot] in rad and rad/s.
pub type State = SVector<f64, 4>;
/// Jacobian df/dx.
pub type Mat4 = SMatrix<f64, 4, 4>;
/// The output matrix's shape: two measurements of the four states.
pub type Mat24 = SMatrix<f64, 2, 4>;

/// C = [I2 0]: theta and alpha are measured (y = C x).
pub fn output_matrix() -> Mat24 {
    Mat24::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
}

/// Index names of the state vector.
pub const STATE_NAMES: [&str; 4] = ["theta", "alpha", "theta_dot", "alpha_dot"];

/// The model's valid state range: |theta|, |alpha| <= ANGLE_MAX (rad). Far beyond any real
/// motion (160,000 turns), and where the angles still carry sub-nanoradian precision.
pub const ANGLE_MAX: f64 = 1e6;
/// The model's valid state range: |theta_dot|, |alpha_dot| <= RATE_MAX (rad/s), about 100
/// times what a motor or a falling pendulum reaches. Within both bounds (and parameters in
/// their table ranges) every derivative, Jacobian and energy is finite.
pub const RATE_MAX: f64 = 1e4;
/// Bound on |x[i]|, per state component.
pub const STATE_BOUNDS: [f64; 4] = [ANGLE_MAX, ANGLE_MAX, RATE_MAX, RATE_MAX];

/// The first state component outside the valid range (NaN included), if any.
#[inline]
pub fn out_of_range(x: &[f64]) -> Option<usize> {
    x.iter()
        .zip(STATE_BOUNDS.iter().cycle())
        .position(|(v, b)| !(v.abs() <= *b))
}

/// RK4's stability limit on the negative real axis is h |lambda| = 2.785 (2.828 on the
/// imaginary axis); a substep beyond 2.8 / rho is refused (see [`ModelConstants::h_max`]).
const RK4_STABILITY: f64 = 2.8;

/// The joint speed (rad/s) over which the smoothed Coulomb friction turns from -F to +F:
/// tau = -F tanh(omega / COULOMB_SMOOTHING). Small against any speed an encoder resolves (one
/// count of 4096 per 2 ms is 0.77 rad/s), so the law is Coulomb's wherever the data can tell;
/// smooth (analytic), so RK4 and the analytic Jacobians see a differentiable right-hand side.
/// Its slope at rest, F / COULOMB_SMOOTHING, is a viscous damping there, counted in
/// [`Pendulum::h_max`].
pub const COULOMB_SMOOTHING: f64 = 0.01;

/// Coulomb friction of the arm and pendulum joints (the parameters `Fc_r`, `Fc_p`, in N m),
/// smoothed by [`COULOMB_SMOOTHING`]. A [`Pendulum`] holds one only when either is nonzero:
/// without friction the model runs exactly the frictionless operations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coulomb {
    /// Fc_r: friction torque level of the arm joint, N m.
    pub arm: f64,
    /// Fc_p: friction torque level of the pendulum joint, N m.
    pub pendulum: f64,
}

impl Coulomb {
    /// The friction of a parameter set; None when both levels are 0.
    pub fn of(p: &Params) -> Option<Self> {
        (p.Fc_r != 0.0 || p.Fc_p != 0.0).then_some(Self {
            arm: p.Fc_r,
            pendulum: p.Fc_p,
        })
    }

    /// tanh(omega / COULOMB_SMOOTHING) of the two joint rates: the friction torques per unit
    /// level, with the sign of the motion.
    #[inline]
    pub fn shapes(td: f64, ad: f64) -> [f64; 2] {
        [
            (td / COULOMB_SMOOTHING).tanh(),
            (ad / COULOMB_SMOOTHING).tanh(),
        ]
    }

    /// The generalized friction torques on (arm, pendulum) at rates (td, ad): -F tanh(omega /
    /// COULOMB_SMOOTHING), opposing the motion.
    #[inline]
    pub fn torques(&self, td: f64, ad: f64) -> [f64; 2] {
        let [sr, sp] = Self::shapes(td, ad);
        [-self.arm * sr, -self.pendulum * sp]
    }

    /// d torque / d rate of each joint: -F (1 - tanh^2) / COULOMB_SMOOTHING.
    #[inline]
    pub fn slopes(&self, td: f64, ad: f64) -> [f64; 2] {
        let [sr, sp] = Self::shapes(td, ad);
        [
            -self.arm * (1.0 - sr * sr) / COULOMB_SMOOTHING,
            -self.pendulum * (1.0 - sp * sp) / COULOMB_SMOOTHING,
        ]
    }
}

/// The model's constants derived from [`Params`]: the only place they are computed (the
/// plant, the batch kernels and, through the binding, the benchmark's contenders read them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelConstants<T = f64> {
    /// J_r + m_p L_r^2: arm inertia seen at the pivot with the pendulum mass at its tip.
    pub a1: T,
    /// m_p L_p^2 / 4.
    pub c1: T,
    /// m_p L_p L_r / 2: coupling between arm and pendulum.
    pub h12: T,
    /// J_p + m_p L_p^2 / 4: pendulum inertia about its pivot.
    pub h22: T,
    /// m_p g L_p / 2: gravity torque amplitude.
    pub gt: T,
    /// eta K_g k_t / R_m: volts to arm torque.
    pub kv: T,
    /// eta K_g^2 k_t k_m / R_m + B_r: back-EMF plus viscous damping of the arm.
    pub br_eff: T,
    /// B_p.
    pub bp: T,
}

/// Names of [`ModelConstants`] in the order of [`ModelConstants::to_array`].
pub const MODEL_CONSTANT_NAMES: [&str; 8] = ["a1", "c1", "h12", "h22", "gt", "kv", "br_eff", "bp"];

/// Smallest accepted det(H) / (H11 H22) over all angles: below it the mass matrix is singular
/// to working precision (inertias negligible against m_p L^2), and its inverse meaningless.
const MIN_MASS_CONDITION: f64 = 1e-6;

impl ModelConstants<f64> {
    /// H^-1 and the right-hand side r of H q_dd = r at alpha's (sin, cos) = (s, c), the rates
    /// (td, ad) and the input u: what every analytic derivative of q_dd = H^-1 r starts from
    /// (df/dx and df/du in `Pendulum::jacobians`, df/dk in `sensitivity`), without friction
    /// (see [`Pendulum::inverse_mass_and_rhs`]).
    pub(crate) fn inverse_mass_and_rhs(
        &self,
        s: f64,
        c: f64,
        td: f64,
        ad: f64,
        u: f64,
    ) -> (Matrix2<f64>, Vector2<f64>) {
        let (h, r) = self.inverse_mass_and_rhs_sc(s, c, td, ad, u);
        (
            Matrix2::new(h[0][0], h[0][1], h[1][0], h[1][1]),
            Vector2::new(r[0], r[1]),
        )
    }

    /// The constants of a validated parameter set; refuses a set whose constants are not
    /// finite or whose mass matrix is numerically singular (the error names the parameters).
    pub fn new(p: &Params) -> Result<Self, ParamError> {
        let kv = p.eta() * p.K_g * p.k_t / p.R_m;
        let k = Self {
            a1: p.J_r + p.m_p * p.L_r * p.L_r,
            c1: 0.25 * p.m_p * p.L_p * p.L_p,
            h12: 0.5 * p.m_p * p.L_p * p.L_r,
            h22: p.J_p + 0.25 * p.m_p * p.L_p * p.L_p,
            gt: 0.5 * p.m_p * p.g * p.L_p,
            kv,
            br_eff: kv * p.K_g * p.k_m + p.B_r,
            bp: p.B_p,
        };
        if let Some(i) = k.to_array().iter().position(|v| !v.is_finite()) {
            return Err(ParamError {
                name: MODEL_CONSTANT_NAMES[i].to_string(),
                value: k.to_array()[i],
                reason: "this derived constant is not finite".to_string(),
            });
        }
        // det H(alpha) is smallest at sin(alpha) = 0.
        let det = k.a1 * k.h22 - k.h12 * k.h12;
        let cond = det / (k.a1 * k.h22);
        if !(cond >= MIN_MASS_CONDITION) {
            return Err(ParamError {
                name: "J_r, J_p".to_string(),
                value: cond,
                reason: format!(
                    "the mass matrix is singular to working precision: det H / (H11 H22) \
                     must be >= {MIN_MASS_CONDITION:e} (inertias J_r, J_p too small against \
                     m_p L_r^2, m_p L_p^2)"
                ),
            });
        }
        Ok(k)
    }

    /// Values in the order of [`MODEL_CONSTANT_NAMES`].
    pub fn to_array(&self) -> [f64; 8] {
        [
            self.a1,
            self.c1,
            self.h12,
            self.h22,
            self.gt,
            self.kv,
            self.br_eff,
            self.bp,
        ]
    }

    /// Largest RK4 substep h = dt / substeps that [`crate::Plant`] and the batch accept:
    /// 2.8 / rho, with rho >= the spectral radius of the Jacobian at rest, upright or hanging
    /// (where the mass matrix is smallest): the scaled infinity norm
    /// max(s, |J21| / s + |J22|) of [[0, I], [J21, J22]] at its best s. Beyond it RK4 is
    /// unstable already for the linearization (for the paper's set about 0.22 s; Table I's,
    /// with its 5.5 times stronger back-EMF, about 0.012 s). Faster motion adds Coriolis
    /// terms; a step that then blows up leaves the valid range and is refused as a divergence.
    pub fn h_max(&self) -> f64 {
        self.h_max_damped(self.br_eff, self.bp)
    }

    /// [`Self::h_max`] with the arm's and the pendulum's damping at rest given (`br`, `bp`:
    /// the model's own plus what friction adds there).
    pub fn h_max_damped(&self, br: f64, bp: f64) -> f64 {
        let det = self.a1 * self.h22 - self.h12 * self.h12;
        // H^-1 = [[h22, h12], [h12, a1]] / det up to the sign of the off-diagonal.
        let j22 = ((self.h22 * br + self.h12 * bp).max(self.h12 * br + self.a1 * bp)) / det;
        let j21 = self.h12.max(self.a1) * self.gt / det;
        let rho = 0.5 * (j22 + (j22 * j22 + 4.0 * j21).sqrt());
        RK4_STABILITY / rho
    }
}

impl<T: Real> ModelConstants<T> {
    /// The constants from their values in the order of [`MODEL_CONSTANT_NAMES`] (the inverse
    /// of [`ModelConstants::to_array`]; lanes: one column of a pack each).
    #[inline(always)]
    pub fn from_array(v: [T; 8]) -> Self {
        let [a1, c1, h12, h22, gt, kv, br_eff, bp] = v;
        Self {
            a1,
            c1,
            h12,
            h22,
            gt,
            kv,
            br_eff,
            bp,
        }
    }

    /// H^-1 (rows) and r of [`ModelConstants::inverse_mass_and_rhs`], for f64 and lanes.
    #[inline(always)]
    pub fn inverse_mass_and_rhs_sc(&self, s: T, c: T, td: T, ad: T, u: T) -> ([[T; 2]; 2], [T; 2]) {
        let s2 = T::splat(2.0) * s * c;
        let h11 = self.a1 + self.c1 * s * s;
        let h12 = -self.h12 * c;
        let inv_det = T::splat(1.0) / (h11 * self.h22 - h12 * h12);
        let hinv = [
            [self.h22 * inv_det, -h12 * inv_det],
            [-h12 * inv_det, h11 * inv_det],
        ];
        let r = [
            self.kv * u - self.br_eff * td - self.c1 * s2 * ad * td - self.h12 * s * ad * ad,
            T::splat(0.5) * self.c1 * s2 * td * td - self.bp * ad + self.gt * s,
        ];
        (hinv, r)
    }

    /// Rows 3 and 4 of the Jacobians at alpha's (s, c), the rates (td, ad) and the input u,
    /// each [df/d alpha, df/d theta_dot, df/d alpha_dot, df/du] (df/dx's first column is 0,
    /// its first two rows [0 I]): d q_dd / dz = H^-1 (dr/dz - dH/dz q_dd), with `friction`'s
    /// torques and their slopes d tau / d rate added where the model has it.
    #[inline(always)]
    pub fn jacobian_rows(
        &self,
        s: T,
        c: T,
        td: T,
        ad: T,
        u: T,
        friction: Option<([T; 2], [T; 2])>,
    ) -> [[T; 4]; 2] {
        let sp = T::splat;
        let s2 = sp(2.0) * s * c;
        let c2 = c * c - s * s;
        let (hinv, mut r) = self.inverse_mass_and_rhs_sc(s, c, td, ad, u);
        if let Some((tau, _)) = friction {
            r = [r[0] + tau[0], r[1] + tau[1]];
        }
        let qdd = mat2_vec(&hinv, r);
        // dH/d alpha, its (1, 1) entry a 0 that is multiplied (as a matrix entry is).
        let dh = [[self.c1 * s2, self.h12 * s], [self.h12 * s, sp(0.0)]];
        let dh_qdd = mat2_vec(&dh, qdd);
        let dr_dalpha = [
            sp(-2.0) * self.c1 * c2 * ad * td - self.h12 * c * ad * ad,
            self.c1 * c2 * td * td + self.gt * c,
        ];
        let mut dr_dtd = [-self.br_eff - self.c1 * s2 * ad, self.c1 * s2 * td];
        let mut dr_dad = [-self.c1 * s2 * td - sp(2.0) * self.h12 * s * ad, -self.bp];
        if let Some((_, slopes)) = friction {
            dr_dtd[0] = dr_dtd[0] + slopes[0];
            dr_dad[1] = dr_dad[1] + slopes[1];
        }
        let d_alpha = mat2_vec(&hinv, [dr_dalpha[0] - dh_qdd[0], dr_dalpha[1] - dh_qdd[1]]);
        let d_td = mat2_vec(&hinv, dr_dtd);
        let d_ad = mat2_vec(&hinv, dr_dad);
        let d_u = mat2_vec(&hinv, [self.kv, sp(0.0)]);
        [
            [d_alpha[0], d_td[0], d_ad[0], d_u[0]],
            [d_alpha[1], d_td[1], d_ad[1], d_u[1]],
        ]
    }

    /// x_dot = f(x, u) given (s, c) = (sin x[1], cos x[1]): the model's arithmetic, written
    /// out once for one pendulum and for SIMD lanes (no FMA contraction: the same IEEE
    /// operations in the same order, so the same bits in every lane type).
    #[inline(always)]
    pub fn derivatives_sc(&self, x: &[T; 4], u: T, s: T, c: T) -> [T; 4] {
        let (r1, r2) = self.rhs_sc(x, u, s, c);
        self.solve_sc(x, r1, r2, s, c)
    }

    /// [`Self::derivatives_sc`] with the generalized torques `tau` (friction) added to the
    /// right-hand side r.
    #[inline(always)]
    pub fn derivatives_with_torques_sc(&self, x: &[T; 4], u: T, s: T, c: T, tau: [T; 2]) -> [T; 4] {
        let (r1, r2) = self.rhs_sc(x, u, s, c);
        self.solve_sc(x, r1 + tau[0], r2 + tau[1], s, c)
    }

    /// r = B u - C q_d - G.
    #[inline(always)]
    fn rhs_sc(&self, x: &[T; 4], u: T, s: T, c: T) -> (T, T) {
        let (td, ad) = (x[2], x[3]);
        let s2 = T::splat(2.0) * s * c;
        let r1 = self.kv * u - self.br_eff * td - self.c1 * s2 * ad * td - self.h12 * s * ad * ad;
        let r2 = T::splat(0.5) * self.c1 * s2 * td * td - self.bp * ad + self.gt * s;
        (r1, r2)
    }

    /// x_dot = [q_d, H^-1 r].
    #[inline(always)]
    fn solve_sc(&self, x: &[T; 4], r1: T, r2: T, s: T, c: T) -> [T; 4] {
        let (td, ad) = (x[2], x[3]);
        let h11 = self.a1 + self.c1 * s * s;
        let h12 = -self.h12 * c;
        let inv_det = T::splat(1.0) / (h11 * self.h22 - h12 * h12);
        [
            td,
            ad,
            (self.h22 * r1 - h12 * r2) * inv_det,
            (h11 * r2 - h12 * r1) * inv_det,
        ]
    }
}

/// The right-hand side [`rk4`] integrates, given alpha's (s, c): the model's constants (the
/// frictionless plant, scalar or lanes) or [`WithCoulomb`] (scalar only).
pub trait Dynamics<T> {
    fn derivatives_sc(&self, x: &[T; 4], u: T, s: T, c: T) -> [T; 4];
}

impl<T: Real> Dynamics<T> for ModelConstants<T> {
    #[inline(always)]
    fn derivatives_sc(&self, x: &[T; 4], u: T, s: T, c: T) -> [T; 4] {
        ModelConstants::derivatives_sc(self, x, u, s, c)
    }
}

/// The scalar model with Coulomb friction: its torques at the stage's rates added to r.
#[derive(Debug, Clone, Copy)]
pub struct WithCoulomb<'a> {
    pub k: &'a ModelConstants,
    pub friction: Coulomb,
}

impl Dynamics<f64> for WithCoulomb<'_> {
    #[inline(always)]
    fn derivatives_sc(&self, x: &[f64; 4], u: f64, s: f64, c: f64) -> [f64; 4] {
        let tau = self.friction.torques(x[2], x[3]);
        self.k.derivatives_with_torques_sc(x, u, s, c, tau)
    }
}

// ---------------------------------------------------------------------------------------------
// RK4 with the stage sin/cos from the first stage's.
// ---------------------------------------------------------------------------------------------

/// The step sizes of [`rk4`]: h = dt / substeps, h / 2 and h / 6.
#[derive(Debug, Clone, Copy)]
pub struct StepSizes<T> {
    pub full: T,
    pub half: T,
    pub sixth: T,
}

impl<T: Real> StepSizes<T> {
    pub fn new(dt: f64, substeps: u32) -> Self {
        let h = dt / f64::from(substeps.max(1));
        Self {
            full: T::splat(h),
            half: T::splat(0.5 * h),
            sixth: T::splat(h / 6.0),
        }
    }
}

/// x + k h, component by component.
#[inline(always)]
pub(crate) fn axpy<T: Real>(x: &[T; 4], k: &[T; 4], h: T) -> [T; 4] {
    [
        x[0] + k[0] * h,
        x[1] + k[1] * h,
        x[2] + k[2] * h,
        x[3] + k[3] * h,
    ]
}

/// `substeps` classical RK4 steps of the plant `k` with u held, the same operations as
/// [`crate::plant::integrate::rk4`] on [`Pendulum::derivatives`] except where the stage sin/cos
/// come from (`trig`, see [`StageTrig`]): the first stage's from `trig.sin_cos`, the others
/// shifted from it. That takes three of the four sin/cos calls off the serial chain of stages.
#[inline(always)]
pub fn rk4<T: Real, D: Dynamics<T>, G: StageTrig<T>>(
    k: &D,
    x: [T; 4],
    u: T,
    h: &StepSizes<T>,
    substeps: u32,
    trig: &G,
) -> [T; 4] {
    let mut y = x;
    for _ in 0..substeps.max(1) {
        let alpha = y[1];
        let (s, c) = trig.sin_cos(alpha);
        let k1 = k.derivatives_sc(&y, u, s, c);
        let y2 = axpy(&y, &k1, h.half);
        let (s2, c2) = trig.shifted(y2[1], alpha, s, c);
        let k2 = k.derivatives_sc(&y2, u, s2, c2);
        let y3 = axpy(&y, &k2, h.half);
        let (s3, c3) = trig.shifted(y3[1], alpha, s, c);
        let k3 = k.derivatives_sc(&y3, u, s3, c3);
        let y4 = axpy(&y, &k3, h.full);
        let (s4, c4) = trig.shifted(y4[1], alpha, s, c);
        let k4 = k.derivatives_sc(&y4, u, s4, c4);
        let two = T::splat(2.0);
        y = [
            y[0] + (k1[0] + (k2[0] + k3[0]) * two + k4[0]) * h.sixth,
            y[1] + (k1[1] + (k2[1] + k3[1]) * two + k4[1]) * h.sixth,
            y[2] + (k1[2] + (k2[2] + k3[2]) * two + k4[2]) * h.sixth,
            y[3] + (k1[3] + (k2[3] + k3[3]) * two + k4[3]) * h.sixth,
        ];
    }
    y
}

/// The plant with its parameter-derived constants precomputed (the hot loop reads only these).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pendulum {
    params: Params,
    k: ModelConstants,
    coulomb: Option<Coulomb>,
    h_max: f64,
}

impl Pendulum {
    /// Validates the parameters (each in its table range, the derived constants finite and
    /// the mass matrix regular) and precomputes the model constants.
    pub fn new(params: Params) -> Result<Self, ParamError> {
        params.validate()?;
        let k = ModelConstants::new(&params)?;
        let coulomb = Coulomb::of(&params);
        let h_max = match coulomb {
            None => k.h_max(),
            // The friction's slope at rest is a damping there.
            Some(f) => k.h_max_damped(
                k.br_eff + f.arm / COULOMB_SMOOTHING,
                k.bp + f.pendulum / COULOMB_SMOOTHING,
            ),
        };
        Ok(Self {
            params,
            k,
            coulomb,
            h_max,
        })
    }

    /// The model of parameter values in table order (`PARAM_TABLE`), validated as by
    /// [`Pendulum::new`]: what every boundary holding the numbers builds its model with.
    pub fn from_values(values: &[f64]) -> Result<Self, ParamError> {
        let arr: &[f64; NUM_PARAMS] = values.try_into().map_err(|_| ParamError {
            name: "params".into(),
            value: values.len() as f64,
            reason: format!(
                "needs {NUM_PARAMS} values in table order, got {}",
                values.len()
            ),
        })?;
        // Validated once, by `new`.
        Self::new(Params::unvalidated(arr))
    }

    /// The paper's parameter set.
    pub fn paper() -> Self {
        // The preset is valid by construction (tested in params).
        Self::new(Params::paper()).unwrap_or_else(|_| unreachable!())
    }

    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The derived constants the dynamics are computed from (with [`Self::coulomb`]).
    pub fn constants(&self) -> &ModelConstants {
        &self.k
    }

    /// The joints' Coulomb friction, None when the parameters switch it off (Fc_r = Fc_p = 0).
    pub fn coulomb(&self) -> Option<&Coulomb> {
        self.coulomb.as_ref()
    }

    /// Ok when the model has no Coulomb friction; else an error naming the nonzero parameter,
    /// for the code paths that do not model it (`what`, e.g. "the batch kernels").
    pub fn require_frictionless(&self, what: &str) -> Result<(), ParamError> {
        let Some(f) = self.coulomb else {
            return Ok(());
        };
        let (name, value) = if f.arm != 0.0 {
            ("Fc_r", f.arm)
        } else {
            ("Fc_p", f.pendulum)
        };
        Err(ParamError {
            name: name.to_string(),
            value,
            reason: format!(
                "{what} do not model Coulomb friction: set Fc_r and Fc_p to 0, or use the \
                 scalar plant (rotpen.run, Plant)"
            ),
        })
    }

    /// Largest RK4 substep accepted for this model (see [`ModelConstants::h_max`]; with
    /// Coulomb friction, its slope at rest counted as damping).
    pub fn h_max(&self) -> f64 {
        self.h_max
    }

    /// Pendulum inertia about its pivot, J_p + m_p L_p^2 / 4 (used by the swing-up energy).
    pub fn pendulum_pivot_inertia(&self) -> f64 {
        self.k.h22
    }

    /// Gravity torque amplitude (1/2) m_p g L_p; also the upright energy E_r of the swing-up.
    pub fn gravity_torque(&self) -> f64 {
        self.k.gt
    }

    /// Motor torque for a voltage and arm speed: eta K_g k_t (V - K_g k_m theta_dot) / R_m.
    pub fn motor_torque(&self, volts: f64, theta_dot: f64) -> f64 {
        let p = &self.params;
        self.k.kv * (volts - p.K_g * p.k_m * theta_dot)
    }

    /// Inertia matrix H(q).
    pub fn mass_matrix(&self, alpha: f64) -> Matrix2<f64> {
        let k = &self.k;
        let (s, c) = sin_cos(alpha);
        Matrix2::new(k.a1 + k.c1 * s * s, -k.h12 * c, -k.h12 * c, k.h22)
    }

    /// C(q, q_d) as the paper writes it: Coriolis/centrifugal terms plus damping and back-EMF.
    pub fn coriolis_matrix(&self, x: &State) -> Matrix2<f64> {
        let k = &self.k;
        let (s, c) = sin_cos(x[1]);
        let s2 = 2.0 * s * c;
        Matrix2::new(
            k.c1 * s2 * x[3] + k.br_eff,
            k.h12 * s * x[3],
            -0.5 * k.c1 * s2 * x[2],
            k.bp,
        )
    }

    /// G(q).
    pub fn gravity_vector(&self, alpha: f64) -> Vector2<f64> {
        Vector2::new(0.0, -self.k.gt * sin_cos(alpha).0)
    }

    /// F(q_d): the Coulomb friction of the manipulator form (zero without friction).
    pub fn friction_vector(&self, x: &State) -> Vector2<f64> {
        self.coulomb.map_or(Vector2::zeros(), |f| {
            let tau = f.torques(x[2], x[3]);
            Vector2::new(-tau[0], -tau[1])
        })
    }

    /// B of the manipulator form: volts to generalized forces.
    pub fn input_vector(&self) -> Vector2<f64> {
        Vector2::new(self.k.kv, 0.0)
    }

    /// x_dot = f(x, u) (libm sin/cos of alpha).
    #[inline]
    pub fn derivatives(&self, x: &State, u: f64) -> State {
        let (s, c) = sin_cos(x[1]);
        let xs = [x[0], x[1], x[2], x[3]];
        State::from(match self.coulomb {
            None => self.k.derivatives_sc(&xs, u, s, c),
            Some(f) => self
                .k
                .derivatives_with_torques_sc(&xs, u, s, c, f.torques(x[2], x[3])),
        })
    }

    /// The state after `substeps` RK4 steps covering `dt` with u held: [`rk4`] with libm for
    /// each substep's first stage (within [`SHIFT_REL_BOUND`] of calling libm at every stage).
    #[inline]
    pub fn rk4(&self, x: &State, u: f64, dt: f64, substeps: u32) -> State {
        let h = StepSizes::new(dt, substeps);
        let xs = [x[0], x[1], x[2], x[3]];
        State::from(match self.coulomb {
            None => rk4(&self.k, xs, u, &h, substeps, &Trig),
            Some(friction) => {
                let with = WithCoulomb {
                    k: &self.k,
                    friction,
                };
                rk4(&with, xs, u, &h, substeps, &Trig)
            }
        })
    }

    /// H^-1 and the right-hand side r of H q_dd = r (friction included), at alpha's (s, c),
    /// the rates (td, ad) and the input u: what every analytic derivative starts from.
    pub(crate) fn inverse_mass_and_rhs(
        &self,
        s: f64,
        c: f64,
        td: f64,
        ad: f64,
        u: f64,
    ) -> (Matrix2<f64>, Vector2<f64>) {
        let (hinv, r) = self.k.inverse_mass_and_rhs(s, c, td, ad, u);
        match self.coulomb {
            None => (hinv, r),
            Some(f) => {
                let tau = f.torques(td, ad);
                (hinv, r + Vector2::new(tau[0], tau[1]))
            }
        }
    }

    /// Analytic Jacobians (df/dx, df/du) at any (x, u):
    /// d q_dd / dz = H^-1 (dr/dz - dH/dz q_dd).
    pub fn jacobians(&self, x: &State, u: f64) -> (Mat4, State) {
        let (s, c) = sin_cos(x[1]);
        let friction = self
            .coulomb
            .map(|f| (f.torques(x[2], x[3]), f.slopes(x[2], x[3])));
        let [j2, j3] = self.k.jacobian_rows(s, c, x[2], x[3], u, friction);
        let a = Mat4::new(
            0.0, 0.0, 1.0, 0.0, //
            0.0, 0.0, 0.0, 1.0, //
            0.0, j2[0], j2[1], j2[2], //
            0.0, j3[0], j3[1], j3[2],
        );
        (a, State::new(0.0, 0.0, j2[3], j3[3]))
    }

    /// Total mechanical energy (1/2) q_d^T H q_d + (1/2) m_p g L_p cos(alpha), in J.
    pub fn energy(&self, x: &State) -> f64 {
        let qd = Vector2::new(x[2], x[3]);
        0.5 * qd.dot(&(self.mass_matrix(x[1]) * qd)) + self.k.gt * sin_cos(x[1]).1
    }

    /// dE/dt: the power the input delivers minus what back-EMF, damping and friction
    /// dissipate (used to check the energy balance with damping on).
    pub fn power_in(&self, x: &State, u: f64) -> f64 {
        let p = self.motor_torque(u, x[2]) * x[2]
            - self.params.B_r * x[2] * x[2]
            - self.k.bp * x[3] * x[3];
        match self.coulomb {
            None => p,
            Some(f) => {
                let tau = f.torques(x[2], x[3]);
                p + tau[0] * x[2] + tau[1] * x[3]
            }
        }
    }
}

/// A 2 x 2 matrix (rows) times a vector, in nalgebra's order (column 0's product first).
#[inline(always)]
fn mat2_vec<T: Real>(m: &[[T; 2]; 2], v: [T; 2]) -> [T; 2] {
    [
        m[0][0] * v[0] + m[0][1] * v[1],
        m[1][0] * v[0] + m[1][1] * v[1],
    ]
}

/// Wraps an angle to (-pi, pi].
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    let w = wrap_angle_near(a);
    if w.is_nan() {
        wrap_angle_far(a)
    } else {
        w
    }
}

/// [`wrap_angle`] of `a` for `a + pi` within one turn either side of [0, 2 pi) (every angle a
/// loop wraps), NaN otherwise (then [`wrap_angle`] takes its general path). Selects, not
/// branches, so a loop over lanes vectorizes it.
#[inline(always)]
pub fn wrap_angle_near(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let x = a + PI;
    // rem_euclid(x, TAU) without its software fmod: within these turns fmod is exact, and so
    // are x and x - TAU (Sterbenz), while x < 0 takes the same rounded x + TAU as rem_euclid;
    // the bits are the same.
    let r = select_unpredictable(x < 0.0, x + TAU, select_unpredictable(x >= TAU, x - TAU, x));
    let near = (-TAU..2.0 * TAU).contains(&x);
    wrapped(select_unpredictable(near, r, f64::NAN) - PI)
}

/// [`wrap_angle`] through rem_euclid (any angle, NaN for a non-finite one).
#[cold]
fn wrap_angle_far(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    wrapped((a + PI).rem_euclid(TAU) - PI)
}

/// -pi, the one value of [-pi, pi) outside (-pi, pi], as pi.
#[inline(always)]
fn wrapped(w: f64) -> f64 {
    use std::f64::consts::PI;
    select_unpredictable(w == -PI, PI, w)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simd::real::{sin_cos_shifted, SHIFT_MAX, SHIFT_REL_BOUND};

    #[test]
    fn wrap_angle_is_rem_euclid_bit_for_bit() {
        use std::f64::consts::{PI, TAU};
        let reference = |a: f64| {
            let w = (a + PI).rem_euclid(TAU) - PI;
            if w == -PI {
                PI
            } else {
                w
            }
        };
        let mut rng = crate::rng::Rng::new(11);
        let mut edges = vec![
            0.0,
            PI,
            -PI,
            TAU,
            -TAU,
            3.0 * PI,
            -3.0 * PI,
            1e-300,
            -1e-300,
        ];
        for e in [PI, -PI, TAU - PI, -TAU - PI, 2.0 * TAU - PI, 3.0 * PI] {
            edges.extend([e, e.next_up(), e.next_down()]);
        }
        for k in 0..200_000 {
            let scale = [1.0, 10.0, 1e3, 1e9][k % 4];
            edges.push((rng.uniform() * 2.0 - 1.0) * scale);
        }
        for a in edges {
            assert_eq!(wrap_angle(a).to_bits(), reference(a).to_bits(), "a = {a:e}");
        }
        assert!(wrap_angle(f64::NAN).is_nan());
    }
    use crate::rng::Rng;

    /// The stated bound of [`Pendulum::rk4`] against the all-libm RK4 step, per component:
    /// |new - old| <= RK4_SHIFT_BOUND (|x_i| + dt |f_i(x, u)|).
    const RK4_SHIFT_BOUND: f64 = 4.0 * f64::EPSILON;

    #[test]
    fn upright_jacobian_matches_paper() {
        let m = Pendulum::paper();
        let (a, b) = m.jacobians(&State::zeros(), 0.0);
        let want_a3 = [0.0, 12.2761, -8.6711, -0.0764];
        let want_a4 = [0.0, 51.4399, -3.4932, -0.3201];
        for j in 0..4 {
            assert!(
                (a[(2, j)] - want_a3[j]).abs() <= 5e-5 * want_a3[j].abs().max(1.0),
                "A3{j}"
            );
            assert!(
                (a[(3, j)] - want_a4[j]).abs() <= 5e-5 * want_a4[j].abs().max(1.0),
                "A4{j}"
            );
        }
        assert!((b[2] - 15.0712).abs() < 5e-4 && (b[3] - 6.0715).abs() < 5e-4);
    }

    /// The paper's set with Coulomb friction on both joints (levels like a bench-top rig's).
    fn with_friction() -> Pendulum {
        let p = Params::paper().with("Fc_r", 0.004).unwrap();
        Pendulum::new(p.with("Fc_p", 2e-4).unwrap()).unwrap()
    }

    /// A random state; with `slow`, rates within a few COULOMB_SMOOTHING of 0 (where the
    /// friction law turns).
    fn random_state(seed: &mut Rng, slow: bool) -> State {
        let rate = if slow { 6.0 * COULOMB_SMOOTHING } else { 1.0 };
        State::new(
            4.0 * seed.uniform() - 2.0,
            8.0 * seed.uniform() - 4.0,
            rate * (20.0 * seed.uniform() - 10.0),
            rate * (40.0 * seed.uniform() - 20.0),
        )
    }

    #[test]
    fn jacobian_matches_central_differences_at_random_states() {
        check_jacobian(&Pendulum::paper(), 7, false);
    }

    #[test]
    fn jacobian_with_friction_matches_central_differences() {
        check_jacobian(&with_friction(), 8, false);
        check_jacobian(&with_friction(), 9, true);
    }

    fn check_jacobian(m: &Pendulum, seed: u64, slow: bool) {
        let m = *m;
        let mut seed = Rng::new(seed);
        for _ in 0..500 {
            let x = random_state(&mut seed, slow);
            let u = 12.0 * seed.uniform() - 6.0;
            let (a, b) = m.jacobians(&x, u);
            for j in 0..4 {
                // The friction's tanh turns over COULOMB_SMOOTHING: the rates take steps
                // small against it.
                let h = if j >= 2 && m.coulomb().is_some() {
                    1e-7
                } else {
                    1e-6 * (1.0 + x[j].abs())
                };
                let mut xp = x;
                let mut xm = x;
                xp[j] += h;
                xm[j] -= h;
                let fd = (m.derivatives(&xp, u) - m.derivatives(&xm, u)) / (2.0 * h);
                for i in 0..4 {
                    let tol = 1e-6 * (1.0 + fd[i].abs());
                    assert!(
                        (a[(i, j)] - fd[i]).abs() < tol,
                        "A[{i},{j}] {} vs {}",
                        a[(i, j)],
                        fd[i]
                    );
                }
            }
            let fd = (m.derivatives(&x, u + 1e-6) - m.derivatives(&x, u - 1e-6)) / 2e-6;
            assert!((b - fd).amax() < 1e-6 * (1.0 + fd.amax()));
        }
    }

    #[test]
    fn manipulator_form_is_consistent_with_derivatives() {
        for (m, x) in [
            (Pendulum::paper(), State::new(0.3, 2.0, -1.5, 4.0)),
            (with_friction(), State::new(0.3, 2.0, -1.5, 4.0)),
            (with_friction(), State::new(0.3, 2.0, 0.004, -0.007)),
        ] {
            let u = 2.5;
            let f = m.derivatives(&x, u);
            let qd = Vector2::new(x[2], x[3]);
            let qdd = Vector2::new(f[2], f[3]);
            let lhs = m.mass_matrix(x[1]) * qdd
                + m.coriolis_matrix(&x) * qd
                + m.gravity_vector(x[1])
                + m.friction_vector(&x);
            assert!((lhs - m.input_vector() * u).amax() < 1e-12);
        }
        assert_eq!(
            Pendulum::paper().friction_vector(&State::new(0.0, 0.0, 5.0, 5.0)),
            Vector2::zeros()
        );
    }

    #[test]
    fn friction_is_off_by_default_and_named_where_it_is_not_modelled() {
        let m = Pendulum::paper();
        assert!(m.coulomb().is_none() && m.require_frictionless("x").is_ok());
        assert!(Pendulum::new(Params::table1()).unwrap().coulomb().is_none());
        let f = with_friction();
        assert_eq!(
            f.coulomb(),
            Some(&Coulomb {
                arm: 0.004,
                pendulum: 2e-4
            })
        );
        let e = f.require_frictionless("the batch kernels").unwrap_err();
        assert_eq!(e.name, "Fc_r");
        let p = Params::paper().with("Fc_p", 1e-3).unwrap();
        let e = Pendulum::new(p)
            .unwrap()
            .require_frictionless("the batch kernels")
            .unwrap_err();
        assert_eq!(e.name, "Fc_p");
        assert!(
            e.to_string().contains("do not model Coulomb friction"),
            "{e}"
        );
        // The table's descriptions quote the smoothing speed this module uses.
        for name in ["Fc_r", "Fc_p"] {
            let info = &crate::plant::params::PARAM_TABLE[Params::index_of(name).unwrap()];
            assert!(
                info.description
                    .contains(&format!("omega_s = {COULOMB_SMOOTHING} rad/s")),
                "{}",
                info.description
            );
        }
        // Friction at rest adds its slope F / omega_s to the damping: a shorter RK4 limit.
        assert!(
            f.h_max() < 0.5 * m.h_max(),
            "{} vs {}",
            f.h_max(),
            m.h_max()
        );
    }

    #[test]
    fn friction_dissipates_energy_monotonically_in_a_free_swing() {
        // Only friction dissipates (no viscous damping, no back-EMF, 0 V): the energy must
        // fall at every step until the motion stops, by what the friction's power says; and
        // without friction the same swing keeps its energy.
        let base = Params::paper()
            .with("B_r", 0.0)
            .and_then(|p| p.with("B_p", 0.0))
            .and_then(|p| p.with("k_m", 0.0))
            .unwrap();
        let free = Pendulum::new(base).unwrap();
        let rubbing = Pendulum::new(
            base.with("Fc_r", 0.002)
                .and_then(|p| p.with("Fc_p", 5e-4))
                .unwrap(),
        )
        .unwrap();
        let x0 = State::new(0.0, 2.0, 1.0, 0.0);
        let (dt, sub) = (1e-3, 4);
        let (mut x, mut y) = (x0, x0);
        let e0 = free.energy(&x0);
        let mut e_prev = rubbing.energy(&x0);
        let mut rises = 0;
        for _ in 0..20_000 {
            x = free.rk4(&x, 0.0, dt, sub);
            y = rubbing.rk4(&y, 0.0, dt, sub);
            let e = rubbing.energy(&y);
            // A step's energy change is its friction work (<= 0) up to RK4's error, which
            // the free swing bounds (< 1e-9 J per step here).
            if e > e_prev + 1e-12 {
                rises += 1;
            }
            assert!(e <= e_prev + 1e-9, "energy rose by {}", e - e_prev);
            e_prev = e;
        }
        assert!((free.energy(&x) - e0).abs() < 1e-7 * e0.abs().max(1.0));
        assert_eq!(rises, 0, "the energy rose at {rises} steps");
        // ... and most of the swing's energy above the bottom is gone (the pendulum swings
        // within 0.1 rad after 20 s).
        let bottom = -rubbing.gravity_torque();
        assert!(
            e_prev - bottom < 0.05 * (e0 - bottom),
            "E = {e_prev} vs bottom {bottom}"
        );
    }

    #[test]
    fn energy_rate_equals_input_power() {
        for m in [Pendulum::paper(), with_friction()] {
            energy_rate_matches(&m);
        }
    }

    fn energy_rate_matches(m: &Pendulum) {
        let m = *m;
        let mut seed = Rng::new(3);
        for _ in 0..100 {
            let x = State::from_fn(|_, _| 6.0 * seed.uniform() - 3.0);
            let u = 4.0 * seed.uniform() - 2.0;
            let f = m.derivatives(&x, u);
            let grad = {
                let mut g = State::zeros();
                for j in 0..4 {
                    let mut xp = x;
                    let mut xm = x;
                    xp[j] += 1e-6;
                    xm[j] -= 1e-6;
                    g[j] = (m.energy(&xp) - m.energy(&xm)) / 2e-6;
                }
                g
            };
            let de = grad.dot(&f);
            assert!((de - m.power_in(&x, u)).abs() < 1e-6 * (1.0 + de.abs()));
        }
    }

    /// alpha from several scales, and a stage angle a = alpha + delta rounded as `rk4` forms it.
    fn stage_angles(seed: &mut Rng) -> (f64, f64) {
        let scale =
            [1e-9, 1e-3, 0.1, 1.0, 3.2, 10.0, 1e3, ANGLE_MAX][(seed.uniform() * 8.0) as usize];
        let alpha = scale * (2.0 * seed.uniform() - 1.0);
        let k = 2.0 * seed.uniform() - 1.0;
        let h = [SHIFT_MAX, 1e-2, 1e-4, 1e-9][(seed.uniform() * 4.0) as usize];
        (alpha, alpha + k * h)
    }

    #[test]
    fn shifted_sin_cos_is_within_its_bound() {
        let mut seed = Rng::new(17);
        let mut worst = 0.0f64;
        let mut check = |alpha: f64, a: f64| {
            let d = a - alpha;
            assert!(d.abs() <= SHIFT_MAX);
            let (s, c) = alpha.sin_cos();
            let (ss, cs) = sin_cos_shifted(s, c, d);
            for (got, want) in [(ss, a.sin()), (cs, a.cos())] {
                let scale = want.abs() + d.abs();
                let err = (got - want).abs();
                assert!(
                    err <= SHIFT_REL_BOUND * scale,
                    "alpha {alpha:e} d {d:e}: {got:e} vs {want:e}"
                );
                worst = worst.max(err / (f64::EPSILON * scale));
            }
        };
        for _ in 0..400_000 {
            let (alpha, a) = stage_angles(&mut seed);
            check(alpha, a);
        }
        // Results that cancel: a near a multiple of pi/2 while alpha is not.
        for k in 0..2000 {
            let m = f64::from(k % 8) * std::f64::consts::FRAC_PI_2;
            let a = m + 1e-12 * (2.0 * seed.uniform() - 1.0);
            check(a - SHIFT_MAX * seed.uniform(), a);
            check(a + SHIFT_MAX * seed.uniform(), a);
        }
        eprintln!("worst shifted sin/cos error: {worst:.3} eps (|f| + |d|)");
    }

    #[test]
    fn rk4_with_shifted_stages_is_within_a_few_ulp_of_libm_at_every_stage() {
        // The all-libm step (crate::plant::integrate::rk4 on derivatives) was the plant's step before
        // the stages were shifted: the new one differs from it by rounding only.
        use crate::plant::integrate::rk4 as rk4_libm;
        let mut seed = Rng::new(23);
        let ms: Vec<Pendulum> = (0..8)
            .map(|i| {
                let p = Params::paper();
                let p = if i % 2 == 0 { p } else { Params::table1() };
                Pendulum::new(p.with("m_p", p.m_p * (0.5 + seed.uniform())).unwrap()).unwrap()
            })
            .collect();
        let mut worst = 0.0f64;
        for t in 0..100_000 {
            let m = &ms[t % ms.len()];
            let x = State::new(
                20.0 * seed.uniform() - 10.0,
                8.0 * seed.uniform() - 4.0,
                60.0 * seed.uniform() - 30.0,
                100.0 * seed.uniform() - 50.0,
            );
            let u = 24.0 * seed.uniform() - 12.0;
            let dt = [1e-4, 5e-4, 1e-3, 2e-3][t % 4];
            let sub = 1 + (t / 4 % 3) as u32;
            let new = m.rk4(&x, u, dt, sub);
            let old = rk4_libm(|y| m.derivatives(y, u), &x, dt, sub);
            let f = m.derivatives(&x, u);
            for i in 0..4 {
                // The step's scale in component i: where it started and how far it moved.
                let scale = x[i].abs() + dt * f[i].abs();
                let err = (new[i] - old[i]).abs();
                assert!(
                    err <= RK4_SHIFT_BOUND * scale,
                    "x {x:?} u {u} dt {dt} x{sub}: [{i}] {} vs {}",
                    new[i],
                    old[i]
                );
                worst = worst.max(err / (f64::EPSILON * scale));
            }
        }
        eprintln!("worst step difference: {worst:.3} eps (|x_i| + dt |f_i|)");
    }

    #[test]
    fn h_max_bounds_the_linearization_at_rest_within_a_small_factor() {
        // RK4 is stable for h |lambda| <= 2.785 on the real axis (2.828 on the imaginary):
        // h_max must keep every eigenvalue at rest (upright and hanging) inside, without
        // being much more conservative than that.
        use nalgebra::DMatrix;
        let mut seed = Rng::new(31);
        let scale = |seed: &mut Rng| 0.3 + 3.0 * seed.uniform();
        for t in 0..300 {
            let base = if t % 2 == 0 {
                Params::paper()
            } else {
                Params::table1()
            };
            let mut v = base.to_array();
            for x in v.iter_mut().take(15) {
                *x *= scale(&mut seed);
            }
            v[9] = v[9].min(1.0);
            v[10] = v[10].min(1.0);
            if t % 3 == 0 {
                // Coulomb friction: its slope at rest is a damping there.
                v[Params::index_of("Fc_r").unwrap()] = 0.01 * seed.uniform();
                v[Params::index_of("Fc_p").unwrap()] = 1e-3 * seed.uniform();
            }
            let Ok(p) = Params::from_array(&v) else {
                continue;
            };
            let m = Pendulum::new(p).unwrap();
            let mut ratio = 0.0f64;
            for alpha in [0.0, std::f64::consts::PI] {
                let (a, _) = m.jacobians(&State::new(0.0, alpha, 0.0, 0.0), 0.0);
                let eig = DMatrix::from_iterator(4, 4, a.iter().copied()).complex_eigenvalues();
                let rho = eig.iter().map(|z| z.norm()).fold(0.0, f64::max);
                ratio = ratio.max(m.h_max() * rho);
            }
            assert!(
                ratio <= 2.8 * (1.0 + 1e-9),
                "trial {t}: h_max |lambda| = {ratio}"
            );
            assert!(
                ratio >= 1.0,
                "trial {t}: h_max far too conservative ({ratio})"
            );
        }
        assert!((Pendulum::paper().h_max() - 0.219).abs() < 1e-3);
        let t1 = Pendulum::new(Params::table1()).unwrap().h_max();
        assert!((0.011..0.0116).contains(&t1), "{t1}");
    }

    #[test]
    fn wrap() {
        use std::f64::consts::PI;
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert!((wrap_angle(3.0 * PI + 0.5) - (-PI + 0.5)).abs() < 1e-12);
        assert!((wrap_angle(0.2) - 0.2).abs() < 1e-15);
    }
}
