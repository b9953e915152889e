//! Parameter derivatives of the plant and forward sensitivities of a simulation, for system
//! identification: df/dp (analytic, through the model constants: df/dp = df/dk dk/dp) and the
//! derivatives of a simulated trajectory with respect to its initial state and a chosen set of
//! parameters, integrated alongside it (the exact derivative of the discrete RK4 map, built
//! from df/dx of [`Pendulum::jacobians`] and df/dp at every stage).

use crate::plant::model::{out_of_range, Coulomb, Pendulum, State, MODEL_CONSTANT_NAMES};
use crate::plant::params::{Params, NUM_PARAMS};
use nalgebra::{Matrix2, SMatrix, Vector2};
use std::fmt;

/// Number of constants the dynamics read: the 8 model constants and the 2 Coulomb levels.
pub const NUM_CONSTANTS: usize = MODEL_CONSTANT_NAMES.len() + 2;

/// The constants the dynamics read, in the order of the rows of [`constants_jacobian`]: the
/// model constants ([`MODEL_CONSTANT_NAMES`]), then the Coulomb friction levels of the arm
/// and the pendulum (`fc_r` = Fc_r, `fc_p` = Fc_p: they enter alone). The identifiable
/// combinations of the parameters.
pub const CONSTANT_NAMES: [&str; NUM_CONSTANTS] = {
    let mut names = [""; NUM_CONSTANTS];
    let mut i = 0;
    while i < MODEL_CONSTANT_NAMES.len() {
        names[i] = MODEL_CONSTANT_NAMES[i];
        i += 1;
    }
    names[i] = "fc_r";
    names[i + 1] = "fc_p";
    names
};

/// The values of [`CONSTANT_NAMES`] for a model.
pub fn constants_of(m: &Pendulum) -> [f64; NUM_CONSTANTS] {
    let mut v = [0.0; NUM_CONSTANTS];
    let k = m.constants().to_array();
    v[..k.len()].copy_from_slice(&k);
    v[k.len()] = m.params().Fc_r;
    v[k.len() + 1] = m.params().Fc_p;
    v
}
/// d k / d p: each model constant's derivative by each table parameter.
pub type ConstantsJacobian = SMatrix<f64, NUM_CONSTANTS, NUM_PARAMS>;
/// d f / d k.
pub type ConstantsSensitivity = SMatrix<f64, 4, NUM_CONSTANTS>;
/// d f / d p.
pub type ParamJacobian = SMatrix<f64, 4, NUM_PARAMS>;
/// Most sensitivity columns of one simulation: the 4 initial states and every parameter.
pub const MAX_COLUMNS: usize = 4 + NUM_PARAMS;

/// dk/dp of [`crate::plant::model::ModelConstants::new`] and the friction levels, row per
/// constant of [`CONSTANT_NAMES`], column per parameter in table order. m_r and V_max do not
/// enter: their columns are zero.
pub fn constants_jacobian(p: &Params) -> ConstantsJacobian {
    let i = |name: &str| Params::index_of(name).unwrap_or_else(|| unreachable!("{name}"));
    let mut d = ConstantsJacobian::zeros();
    let eta = p.eta();
    let kv = eta * p.K_g * p.k_t / p.R_m;
    // a1 = J_r + m_p L_r^2
    d[(0, i("J_r"))] = 1.0;
    d[(0, i("m_p"))] = p.L_r * p.L_r;
    d[(0, i("L_r"))] = 2.0 * p.m_p * p.L_r;
    // c1 = m_p L_p^2 / 4
    d[(1, i("m_p"))] = 0.25 * p.L_p * p.L_p;
    d[(1, i("L_p"))] = 0.5 * p.m_p * p.L_p;
    // h12 = m_p L_p L_r / 2
    d[(2, i("m_p"))] = 0.5 * p.L_p * p.L_r;
    d[(2, i("L_p"))] = 0.5 * p.m_p * p.L_r;
    d[(2, i("L_r"))] = 0.5 * p.m_p * p.L_p;
    // h22 = J_p + m_p L_p^2 / 4
    d[(3, i("J_p"))] = 1.0;
    d[(3, i("m_p"))] = 0.25 * p.L_p * p.L_p;
    d[(3, i("L_p"))] = 0.5 * p.m_p * p.L_p;
    // gt = m_p g L_p / 2
    d[(4, i("m_p"))] = 0.5 * p.g * p.L_p;
    d[(4, i("L_p"))] = 0.5 * p.m_p * p.g;
    d[(4, i("g"))] = 0.5 * p.m_p * p.L_p;
    // kv = eta_m eta_g K_g k_t / R_m
    let dkv = [
        ("eta_m", p.eta_g * p.K_g * p.k_t / p.R_m),
        ("eta_g", p.eta_m * p.K_g * p.k_t / p.R_m),
        ("K_g", eta * p.k_t / p.R_m),
        ("k_t", eta * p.K_g / p.R_m),
        ("R_m", -kv / p.R_m),
    ];
    for (name, v) in dkv {
        d[(5, i(name))] = v;
        // br_eff = kv K_g k_m + B_r, through kv
        d[(6, i(name))] = v * p.K_g * p.k_m;
    }
    // ... and K_g, k_m, B_r directly
    d[(6, i("K_g"))] += kv * p.k_m;
    d[(6, i("k_m"))] = kv * p.K_g;
    d[(6, i("B_r"))] = 1.0;
    // bp = B_p
    d[(7, i("B_p"))] = 1.0;
    // fc_r = Fc_r, fc_p = Fc_p
    d[(8, i("Fc_r"))] = 1.0;
    d[(9, i("Fc_p"))] = 1.0;
    d
}

/// df/dk at (x, u) with (s, c) = (sin, cos) of x[1]: q_dd = H^-1 r, so
/// d q_dd / dk = H^-1 (dr/dk - dH/dk q_dd). Rows 0 and 1 (the angle rates) are zero.
fn constants_sensitivity(
    m: &Pendulum,
    x: &[f64; 4],
    u: f64,
    s: f64,
    c: f64,
) -> ConstantsSensitivity {
    let (td, ad) = (x[2], x[3]);
    let s2 = 2.0 * s * c;
    let (hinv, r) = m.inverse_mass_and_rhs(s, c, td, ad, u);
    let qdd = hinv * r;
    // (dH/dk, dr/dk) per constant, in CONSTANT_NAMES order.
    let z = Matrix2::zeros();
    let [fr, fp] = Coulomb::shapes(td, ad);
    let parts: [(Matrix2<f64>, Vector2<f64>); NUM_CONSTANTS] = [
        (Matrix2::new(1.0, 0.0, 0.0, 0.0), Vector2::zeros()),
        (
            Matrix2::new(s * s, 0.0, 0.0, 0.0),
            Vector2::new(-s2 * ad * td, 0.5 * s2 * td * td),
        ),
        (
            Matrix2::new(0.0, -c, -c, 0.0),
            Vector2::new(-s * ad * ad, 0.0),
        ),
        (Matrix2::new(0.0, 0.0, 0.0, 1.0), Vector2::zeros()),
        (z, Vector2::new(0.0, s)),
        (z, Vector2::new(u, 0.0)),
        (z, Vector2::new(-td, 0.0)),
        (z, Vector2::new(0.0, -ad)),
        (z, Vector2::new(-fr, 0.0)),
        (z, Vector2::new(0.0, -fp)),
    ];
    let mut out = ConstantsSensitivity::zeros();
    for (j, (dh, dr)) in parts.iter().enumerate() {
        let d = hinv * (dr - dh * qdd);
        out[(2, j)] = d[0];
        out[(3, j)] = d[1];
    }
    out
}

impl Pendulum {
    /// Analytic df/dp at (x, u): one column per table parameter (zero for m_r and V_max, which
    /// the dynamics do not read).
    pub fn param_jacobian(&self, x: &State, u: f64) -> ParamJacobian {
        let (s, c) = crate::simd::trig::sin_cos(x[1]);
        let xs = [x[0], x[1], x[2], x[3]];
        constants_sensitivity(self, &xs, u, s, c) * constants_jacobian(self.params())
    }

    /// df/dk at (x, u): the derivatives by the model constants themselves (the identifiable
    /// combinations of the parameters).
    pub fn constants_sensitivity(&self, x: &State, u: f64) -> ConstantsSensitivity {
        let (s, c) = crate::simd::trig::sin_cos(x[1]);
        constants_sensitivity(self, &[x[0], x[1], x[2], x[3]], u, s, c)
    }
}

/// Why a simulation with sensitivities was refused or stopped.
#[derive(Debug, Clone, PartialEq)]
pub enum SensitivityError {
    /// A bad argument, named, with what to fix.
    Argument(String),
    /// The state left the model's valid range at sample `index` (the parameters or the
    /// initial state make the run diverge).
    Diverged { index: usize },
}

impl fmt::Display for SensitivityError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Argument(m) => f.write_str(m),
            Self::Diverged { index } => write!(
                f,
                "the simulation left the model's valid state range at sample {index}"
            ),
        }
    }
}

impl std::error::Error for SensitivityError {}

/// The trajectory's derivative directions: what each column of the sensitivity matrix
/// differentiates by, besides the 4 initial states.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Directions<'a> {
    /// Table parameters, by index.
    Params(&'a [usize]),
    /// Constants the dynamics read, by index in [`CONSTANT_NAMES`].
    Constants(&'a [usize]),
}

impl Directions<'_> {
    fn indices(&self) -> &[usize] {
        match self {
            Self::Params(i) | Self::Constants(i) => i,
        }
    }
}

/// f and its [x0 | directions] tangent K = A S + [0 | F_dir] at one stage (y, S).
#[inline]
fn stage(
    m: &Pendulum,
    dk: &SMatrix<f64, NUM_CONSTANTS, NUM_PARAMS>,
    dirs: &Directions<'_>,
    y: &[f64; 4],
    sy: &[[f64; MAX_COLUMNS]; 4],
    ncol: usize,
    u: f64,
) -> ([f64; 4], [[f64; MAX_COLUMNS]; 4]) {
    let x = State::new(y[0], y[1], y[2], y[3]);
    let f = m.derivatives(&x, u);
    let (a, _) = m.jacobians(&x, u);
    let (s, c) = crate::simd::trig::sin_cos(y[1]);
    let fk = constants_sensitivity(m, y, u, s, c);
    let mut k = [[0.0; MAX_COLUMNS]; 4];
    // Rows 0, 1: d(theta_dot, alpha_dot) = rows 2, 3 of S.
    k[0][..ncol].copy_from_slice(&sy[2][..ncol]);
    k[1][..ncol].copy_from_slice(&sy[3][..ncol]);
    for r in 2..4 {
        for j in 0..ncol {
            k[r][j] = a[(r, 0)] * sy[0][j]
                + a[(r, 1)] * sy[1][j]
                + a[(r, 2)] * sy[2][j]
                + a[(r, 3)] * sy[3][j];
        }
        for (jj, &idx) in dirs.indices().iter().enumerate() {
            let extra = match dirs {
                Directions::Params(_) => {
                    (0..NUM_CONSTANTS).map(|q| fk[(r, q)] * dk[(q, idx)]).sum()
                }
                Directions::Constants(_) => fk[(r, idx)],
            };
            k[r][4 + jj] += extra;
        }
    }
    ([f[0], f[1], f[2], f[3]], k)
}

/// Simulates the plant from `x0` over the time stamps `t` (strictly increasing) with the
/// voltage `u[i]` held on [t_i, t_{i+1}) and writes the state at every t_i (`states`,
/// n x 4 row-major) and its derivatives by [x0, directions] (`sens`, n x 4 x (4 + m)
/// row-major: `sens[(i * 4 + r) * (4 + m) + j]` = d x_r(t_i) / d z_j). Each interval takes
/// the fewest equal RK4 substeps no longer than `max_step` (capped by the model's own
/// stability limit). The sensitivities are the exact derivatives of that discrete map.
/// Allocates nothing.
#[allow(clippy::too_many_arguments)] // the model, the directions, the inputs and two outputs
pub fn simulate(
    m: &Pendulum,
    dirs: Directions<'_>,
    x0: [f64; 4],
    t: &[f64],
    u: &[f64],
    max_step: f64,
    states: &mut [f64],
    sens: &mut [f64],
) -> Result<(), SensitivityError> {
    let arg = |msg: String| Err(SensitivityError::Argument(msg));
    let n = t.len();
    let idx = dirs.indices();
    let limit = match dirs {
        Directions::Params(_) => NUM_PARAMS,
        Directions::Constants(_) => NUM_CONSTANTS,
    };
    if let Some(&bad) = idx.iter().find(|&&i| i >= limit) {
        return arg(format!("direction index {bad} is out of range (< {limit})"));
    }
    let ncol = 4 + idx.len();
    if n == 0 {
        return arg("t must have at least one time stamp".into());
    }
    if u.len() != n {
        return arg(format!("u has {} values, t has {n}", u.len()));
    }
    if states.len() != n * 4 || sens.len() != n * 4 * ncol {
        return arg("output buffers have the wrong length".into());
    }
    if !(max_step > 0.0) || !max_step.is_finite() {
        return arg(format!(
            "max_step must be positive and finite, got {max_step:?}"
        ));
    }
    if let Some(i) = t.windows(2).position(|w| !(w[1] > w[0])) {
        return arg(format!(
            "t must be strictly increasing: t[{}] = {:?} is not after t[{i}] = {:?}",
            i + 1,
            t[i + 1],
            t[i]
        ));
    }
    if let Some(i) = t.iter().chain(u.iter()).position(|v| !v.is_finite()) {
        return arg(if i < n {
            format!("t[{i}] is not finite")
        } else {
            format!("u[{}] is not finite", i - n)
        });
    }
    if out_of_range(&x0).is_some() {
        return arg(format!(
            "x0 = {x0:?} is outside the model's valid state range"
        ));
    }
    let h_cap = max_step.min(m.h_max());
    let dk = constants_jacobian(m.params());
    let mut y = x0;
    let mut sy = [[0.0; MAX_COLUMNS]; 4];
    for (r, row) in sy.iter_mut().enumerate() {
        row[r] = 1.0;
    }
    let write = |i: usize,
                 y: &[f64; 4],
                 sy: &[[f64; MAX_COLUMNS]; 4],
                 states: &mut [f64],
                 sens: &mut [f64]| {
        states[i * 4..i * 4 + 4].copy_from_slice(y);
        for (r, row) in sy.iter().enumerate() {
            let o = (i * 4 + r) * ncol;
            sens[o..o + ncol].copy_from_slice(&row[..ncol]);
        }
    };
    write(0, &y, &sy, states, sens);
    for i in 0..n - 1 {
        let dt = t[i + 1] - t[i];
        // A ratio that rounding put a hair above an integer takes that integer.
        let sub = (dt / h_cap * (1.0 - 1e-9)).ceil().max(1.0);
        if sub > 1e7 {
            return arg(format!(
                "interval t[{i}]..t[{}] needs more than 1e7 substeps",
                i + 1
            ));
        }
        let h = dt / sub;
        for _ in 0..sub as u64 {
            let comb = |base: &[f64; 4],
                        sb: &[[f64; MAX_COLUMNS]; 4],
                        k: &[f64; 4],
                        sk: &[[f64; MAX_COLUMNS]; 4],
                        a: f64| {
                let mut yo = *base;
                let mut so = *sb;
                for r in 0..4 {
                    yo[r] += k[r] * a;
                    for j in 0..ncol {
                        so[r][j] += sk[r][j] * a;
                    }
                }
                (yo, so)
            };
            let (k1, s1) = stage(m, &dk, &dirs, &y, &sy, ncol, u[i]);
            let (y2, sy2) = comb(&y, &sy, &k1, &s1, 0.5 * h);
            let (k2, s2) = stage(m, &dk, &dirs, &y2, &sy2, ncol, u[i]);
            let (y3, sy3) = comb(&y, &sy, &k2, &s2, 0.5 * h);
            let (k3, s3) = stage(m, &dk, &dirs, &y3, &sy3, ncol, u[i]);
            let (y4, sy4) = comb(&y, &sy, &k3, &s3, h);
            let (k4, s4) = stage(m, &dk, &dirs, &y4, &sy4, ncol, u[i]);
            let sixth = h / 6.0;
            for r in 0..4 {
                y[r] += (k1[r] + (k2[r] + k3[r]) * 2.0 + k4[r]) * sixth;
                for j in 0..ncol {
                    sy[r][j] += (s1[r][j] + (s2[r][j] + s3[r][j]) * 2.0 + s4[r][j]) * sixth;
                }
            }
            if out_of_range(&y).is_some()
                || sy
                    .iter()
                    .any(|row| row[..ncol].iter().any(|v| !v.is_finite()))
            {
                return Err(SensitivityError::Diverged { index: i + 1 });
            }
        }
        write(i + 1, &y, &sy, states, sens);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::params::PARAM_TABLE;
    use crate::rng::Rng;

    /// The paper's set with Coulomb friction (so its columns are tested too), every value but
    /// the efficiencies scaled by 0.6..1.4.
    fn perturbed(seed: &mut Rng) -> Params {
        let p = Params::paper().with("Fc_r", 0.004).unwrap();
        let mut v = p.with("Fc_p", 2e-4).unwrap().to_array();
        for (i, x) in v.iter_mut().enumerate() {
            if !matches!(PARAM_TABLE[i].name, "eta_m" | "eta_g") {
                *x *= 0.6 + 0.8 * seed.uniform();
            }
        }
        Params::from_array(&v).unwrap()
    }

    #[test]
    fn param_jacobian_matches_central_differences() {
        let mut seed = Rng::new(11);
        for _ in 0..200 {
            let p = perturbed(&mut seed);
            let m = Pendulum::new(p).unwrap();
            let x = State::new(
                4.0 * seed.uniform() - 2.0,
                8.0 * seed.uniform() - 4.0,
                20.0 * seed.uniform() - 10.0,
                40.0 * seed.uniform() - 20.0,
            );
            let u = 12.0 * seed.uniform() - 6.0;
            let jp = m.param_jacobian(&x, u);
            for (j, info) in PARAM_TABLE.iter().enumerate() {
                let v = p.to_array()[j];
                let h = 1e-6 * v;
                let fp = Pendulum::new(p.with(info.name, v + h).unwrap())
                    .unwrap()
                    .derivatives(&x, u);
                let fm = Pendulum::new(p.with(info.name, v - h).unwrap())
                    .unwrap()
                    .derivatives(&x, u);
                let fd = (fp - fm) / (2.0 * h);
                for r in 0..4 {
                    // Relative to the scale of f's change over the parameter's size.
                    let tol =
                        1e-6 * (fd[r].abs() + 1e-3 * (1.0 + m.derivatives(&x, u)[r].abs()) / v);
                    assert!(
                        (jp[(r, j)] - fd[r]).abs() <= tol,
                        "df{r}/d{}: {} vs {}",
                        info.name,
                        jp[(r, j)],
                        fd[r]
                    );
                }
            }
            for name in ["m_r", "V_max"] {
                let j = Params::index_of(name).unwrap();
                assert!((0..4).all(|r| jp[(r, j)] == 0.0), "{name} must not enter f");
            }
        }
    }

    #[test]
    fn sensitivities_match_finite_differences_of_the_simulation() {
        let m = Pendulum::new(Params::paper().with("B_p", 0.002).unwrap()).unwrap();
        sensitivities_match(&m, &["J_p", "B_r", "k_t"]);
    }

    #[test]
    fn sensitivities_with_friction_match_finite_differences_of_the_simulation() {
        let p = Params::paper().with("Fc_r", 0.003).unwrap();
        let m = Pendulum::new(p.with("Fc_p", 1e-4).unwrap()).unwrap();
        sensitivities_match(&m, &["Fc_r", "Fc_p", "J_p"]);
    }

    fn sensitivities_match(m: &Pendulum, names: &[&str]) {
        let m = *m;
        let n = 400;
        let t: Vec<f64> = (0..n)
            .map(|i| 0.002 * i as f64 + 1e-4 * ((i * 7) % 3) as f64)
            .collect();
        let u: Vec<f64> = (0..n)
            .map(|i| 3.0 * (0.01 * (i * i) as f64).sin())
            .collect();
        let free: Vec<usize> = names.iter().map(|n| Params::index_of(n).unwrap()).collect();
        let x0 = [0.1, 2.5, -0.5, 1.0];
        let ncol = 4 + free.len();
        let run = |m: &Pendulum, x0: [f64; 4]| {
            let mut st = vec![0.0; n * 4];
            let mut se = vec![0.0; n * 4 * ncol];
            simulate(
                m,
                Directions::Params(&free),
                x0,
                &t,
                &u,
                1e-3,
                &mut st,
                &mut se,
            )
            .unwrap();
            (st, se)
        };
        let (_, sens) = run(&m, x0);
        for j in 0..ncol {
            let (plus, minus, h) = if j < 4 {
                let h = 1e-6;
                let mut xp = x0;
                let mut xm = x0;
                xp[j] += h;
                xm[j] -= h;
                (run(&m, xp).0, run(&m, xm).0, h)
            } else {
                let name = PARAM_TABLE[free[j - 4]].name;
                let v = m.params().get(name).unwrap();
                let h = 1e-6 * v;
                let mp = Pendulum::new(m.params().with(name, v + h).unwrap()).unwrap();
                let mm = Pendulum::new(m.params().with(name, v - h).unwrap()).unwrap();
                (run(&mp, x0).0, run(&mm, x0).0, h)
            };
            let scale = (0..n * 4)
                .map(|q| ((plus[q] - minus[q]) / (2.0 * h)).abs())
                .fold(0.0, f64::max);
            for q in 0..n * 4 {
                let fd = (plus[q] - minus[q]) / (2.0 * h);
                let got = sens[q * ncol + j];
                assert!(
                    (got - fd).abs() <= 1e-5 * scale,
                    "col {j} entry {q}: {got} vs {fd}"
                );
            }
        }
    }

    #[test]
    fn states_match_the_plain_rk4_and_bad_input_is_named() {
        let m = Pendulum::paper();
        let t: Vec<f64> = (0..50).map(|i| 0.002 * i as f64).collect();
        let u = vec![1.0; 50];
        let mut st = vec![0.0; 200];
        let mut se = vec![0.0; 200 * 4];
        simulate(
            &m,
            Directions::Params(&[]),
            [0.0, 3.0, 0.0, 0.0],
            &t,
            &u,
            1e-3,
            &mut st,
            &mut se,
        )
        .unwrap();
        let mut x = State::new(0.0, 3.0, 0.0, 0.0);
        for i in 1..50 {
            x = crate::plant::integrate::rk4(|y| m.derivatives(y, 1.0), &x, 0.002, 2);
            for r in 0..4 {
                assert!((st[i * 4 + r] - x[r]).abs() <= 1e-12 * (1.0 + x[r].abs()));
            }
        }
        let mut bad_t = t.clone();
        bad_t[10] = bad_t[9];
        let e = simulate(
            &m,
            Directions::Params(&[]),
            [0.0; 4],
            &bad_t,
            &u,
            1e-3,
            &mut st,
            &mut se,
        )
        .unwrap_err();
        assert!(e.to_string().contains("t[10]"), "{e}");
        let e = simulate(
            &m,
            Directions::Params(&[99]),
            [0.0; 4],
            &t,
            &u,
            1e-3,
            &mut st,
            &mut se,
        )
        .unwrap_err();
        assert!(e.to_string().contains("99"), "{e}");
    }
}
