//! The nonlinear rotary-pendulum plant in manipulator form
//! H(q) q_dd + C(q, q_d) q_d + G(q) = B u, with alpha = 0 upright.
//!
//! The paper's printing errors are corrected here (see `paper-notes.md`):
//! C(1,2) carries alpha_dot, and the potential is (1/2) m_p g L_p cos(alpha).

use crate::params::{ParamError, Params};
use nalgebra::{Matrix2, SMatrix, SVector, Vector2};

/// State [theta, alpha, theta_dot, alpha_dot] in rad and rad/s.
pub type State = SVector<f64, 4>;
/// Jacobian df/dx.
pub type Mat4 = SMatrix<f64, 4, 4>;

/// Index names of the state vector.
pub const STATE_NAMES: [&str; 4] = ["theta", "alpha", "theta_dot", "alpha_dot"];

/// The plant with its parameter-derived constants precomputed (the hot loop reads only these).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pendulum {
    params: Params,
    /// J_r + m_p L_r^2: arm inertia seen at the pivot with the pendulum mass at its tip.
    a1: f64,
    /// m_p L_p^2 / 4.
    c1: f64,
    /// m_p L_p L_r / 2: coupling between arm and pendulum.
    h12: f64,
    /// J_p + m_p L_p^2 / 4: pendulum inertia about its pivot.
    h22: f64,
    /// m_p g L_p / 2: gravity torque amplitude.
    gt: f64,
    /// eta K_g k_t / R_m: volts to arm torque.
    kv: f64,
    /// eta K_g^2 k_t k_m / R_m + B_r: back-EMF plus viscous damping of the arm.
    br_eff: f64,
    bp: f64,
}

impl Pendulum {
    /// Validates the parameters and precomputes the model constants.
    pub fn new(params: Params) -> Result<Self, ParamError> {
        params.validate()?;
        let p = &params;
        let kv = p.eta() * p.K_g * p.k_t / p.R_m;
        Ok(Self {
            params,
            a1: p.J_r + p.m_p * p.L_r * p.L_r,
            c1: 0.25 * p.m_p * p.L_p * p.L_p,
            h12: 0.5 * p.m_p * p.L_p * p.L_r,
            h22: p.J_p + 0.25 * p.m_p * p.L_p * p.L_p,
            gt: 0.5 * p.m_p * p.g * p.L_p,
            kv,
            br_eff: kv * p.K_g * p.k_m + p.B_r,
            bp: p.B_p,
        })
    }

    /// The paper's parameter set.
    pub fn paper() -> Self {
        // The preset is valid by construction (tested in params).
        Self::new(Params::paper()).unwrap_or_else(|_| unreachable!())
    }

    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Pendulum inertia about its pivot, J_p + m_p L_p^2 / 4 (used by the swing-up energy).
    pub fn pendulum_pivot_inertia(&self) -> f64 {
        self.h22
    }

    /// Gravity torque amplitude (1/2) m_p g L_p; also the upright energy E_r of the swing-up.
    pub fn gravity_torque(&self) -> f64 {
        self.gt
    }

    /// Motor torque for a voltage and arm speed: eta K_g k_t (V - K_g k_m theta_dot) / R_m.
    pub fn motor_torque(&self, volts: f64, theta_dot: f64) -> f64 {
        let p = &self.params;
        self.kv * (volts - p.K_g * p.k_m * theta_dot)
    }

    /// Inertia matrix H(q).
    pub fn mass_matrix(&self, alpha: f64) -> Matrix2<f64> {
        let (s, c) = alpha.sin_cos();
        Matrix2::new(
            self.a1 + self.c1 * s * s,
            -self.h12 * c,
            -self.h12 * c,
            self.h22,
        )
    }

    /// C(q, q_d) as the paper writes it: Coriolis/centrifugal terms plus damping and back-EMF.
    pub fn coriolis_matrix(&self, x: &State) -> Matrix2<f64> {
        let (s, c) = x[1].sin_cos();
        let s2 = 2.0 * s * c;
        Matrix2::new(
            self.c1 * s2 * x[3] + self.br_eff,
            self.h12 * s * x[3],
            -0.5 * self.c1 * s2 * x[2],
            self.bp,
        )
    }

    /// G(q).
    pub fn gravity_vector(&self, alpha: f64) -> Vector2<f64> {
        Vector2::new(0.0, -self.gt * alpha.sin())
    }

    /// B of the manipulator form: volts to generalized forces.
    pub fn input_vector(&self) -> Vector2<f64> {
        Vector2::new(self.kv, 0.0)
    }

    /// x_dot = f(x, u): the hot path, written out so it compiles to straight-line code.
    #[inline]
    pub fn derivatives(&self, x: &State, u: f64) -> State {
        let (s, c) = x[1].sin_cos();
        let (td, ad) = (x[2], x[3]);
        let s2 = 2.0 * s * c;
        // r = B u - C q_d - G
        let r1 = self.kv * u - self.br_eff * td - self.c1 * s2 * ad * td - self.h12 * s * ad * ad;
        let r2 = 0.5 * self.c1 * s2 * td * td - self.bp * ad + self.gt * s;
        let h11 = self.a1 + self.c1 * s * s;
        let h12 = -self.h12 * c;
        let inv_det = 1.0 / (h11 * self.h22 - h12 * h12);
        State::new(
            td,
            ad,
            (self.h22 * r1 - h12 * r2) * inv_det,
            (h11 * r2 - h12 * r1) * inv_det,
        )
    }

    /// Analytic Jacobians (df/dx, df/du) at any (x, u):
    /// d q_dd / dz = H^-1 (dr/dz - dH/dz q_dd).
    pub fn jacobians(&self, x: &State, u: f64) -> (Mat4, State) {
        let (s, c) = x[1].sin_cos();
        let (td, ad) = (x[2], x[3]);
        let s2 = 2.0 * s * c;
        let c2 = c * c - s * s;
        let h11 = self.a1 + self.c1 * s * s;
        let h12 = -self.h12 * c;
        let inv_det = 1.0 / (h11 * self.h22 - h12 * h12);
        let hinv = Matrix2::new(self.h22, -h12, -h12, h11) * inv_det;

        let r = Vector2::new(
            self.kv * u - self.br_eff * td - self.c1 * s2 * ad * td - self.h12 * s * ad * ad,
            0.5 * self.c1 * s2 * td * td - self.bp * ad + self.gt * s,
        );
        let qdd = hinv * r;

        let dh_dalpha = Matrix2::new(self.c1 * s2, self.h12 * s, self.h12 * s, 0.0);
        let dr_dalpha = Vector2::new(
            -2.0 * self.c1 * c2 * ad * td - self.h12 * c * ad * ad,
            self.c1 * c2 * td * td + self.gt * c,
        );
        let dr_dtd = Vector2::new(-self.br_eff - self.c1 * s2 * ad, self.c1 * s2 * td);
        let dr_dad = Vector2::new(-self.c1 * s2 * td - 2.0 * self.h12 * s * ad, -self.bp);

        let d_alpha = hinv * (dr_alpha_minus(dr_dalpha, dh_dalpha, qdd));
        let d_td = hinv * dr_dtd;
        let d_ad = hinv * dr_dad;
        let d_u = hinv * Vector2::new(self.kv, 0.0);

        let a = Mat4::new(
            0.0, 0.0, 1.0, 0.0, //
            0.0, 0.0, 0.0, 1.0, //
            0.0, d_alpha[0], d_td[0], d_ad[0], //
            0.0, d_alpha[1], d_td[1], d_ad[1],
        );
        (a, State::new(0.0, 0.0, d_u[0], d_u[1]))
    }

    /// Total mechanical energy (1/2) q_d^T H q_d + (1/2) m_p g L_p cos(alpha), in J.
    pub fn energy(&self, x: &State) -> f64 {
        let qd = Vector2::new(x[2], x[3]);
        0.5 * qd.dot(&(self.mass_matrix(x[1]) * qd)) + self.gt * x[1].cos()
    }

    /// Power dissipated by damping and back-EMF, minus the power the input delivers
    /// (d E / dt = -this); used to check energy balance with damping on.
    pub fn power_in(&self, x: &State, u: f64) -> f64 {
        self.motor_torque(u, x[2]) * x[2] - self.params.B_r * x[2] * x[2] - self.bp * x[3] * x[3]
    }

    /// Pendulum energy in the pivot frame (Eq. 39 with the pivot inertia), zero when hanging at rest
    /// is -E_r and upright at rest is +E_r with E_r = (1/2) m_p g L_p.
    pub fn pendulum_energy(&self, alpha: f64, alpha_dot: f64) -> f64 {
        0.5 * self.h22 * alpha_dot * alpha_dot + self.gt * alpha.cos()
    }
}

#[inline]
fn dr_alpha_minus(dr: Vector2<f64>, dh: Matrix2<f64>, qdd: Vector2<f64>) -> Vector2<f64> {
    dr - dh * qdd
}

/// Wraps an angle to (-pi, pi].
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w == -PI {
        PI
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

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

    #[test]
    fn jacobian_matches_central_differences_at_random_states() {
        let m = Pendulum::paper();
        let mut seed = Rng::new(7);
        for _ in 0..500 {
            let x = State::new(
                4.0 * seed.uniform() - 2.0,
                8.0 * seed.uniform() - 4.0,
                20.0 * seed.uniform() - 10.0,
                40.0 * seed.uniform() - 20.0,
            );
            let u = 12.0 * seed.uniform() - 6.0;
            let (a, b) = m.jacobians(&x, u);
            for j in 0..4 {
                let h = 1e-6 * (1.0 + x[j].abs());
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
        let m = Pendulum::paper();
        let x = State::new(0.3, 2.0, -1.5, 4.0);
        let u = 2.5;
        let f = m.derivatives(&x, u);
        let qd = Vector2::new(x[2], x[3]);
        let qdd = Vector2::new(f[2], f[3]);
        let lhs = m.mass_matrix(x[1]) * qdd + m.coriolis_matrix(&x) * qd + m.gravity_vector(x[1]);
        assert!((lhs - m.input_vector() * u).amax() < 1e-12);
    }

    #[test]
    fn energy_rate_equals_input_power() {
        let m = Pendulum::paper();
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

    #[test]
    fn wrap() {
        use std::f64::consts::PI;
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert!((wrap_angle(3.0 * PI + 0.5) - (-PI + 0.5)).abs() < 1e-12);
        assert!((wrap_angle(0.2) - 0.2).abs() < 1e-15);
    }
}
