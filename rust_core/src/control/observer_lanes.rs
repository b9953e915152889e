//! The nonlinear observers of a pack in SIMD lanes ([`NonlinearLanes`]): per lane exactly
//! [`NonlinearObserver::update`], bit for bit, for the closed loop in lanes (`sim::lanes`).
//!
//! The arithmetic is the scalar update's own, on lanes: the Jacobian's rows, the structural
//! gain and the RK4 of x' = f(x, u) + L (y(s) - C x) are the very functions the scalar code
//! calls (`ModelConstants::jacobian_rows`, `structural::structural_gain`,
//! `estimator::ObserverRhs`, generic over `Real` / `Lane`: the same IEEE operations in the
//! same order, no FMA contraction), the sin/cos `sin_cos_lanes`, the model's own. What is
//! this module's: the lanes' bookkeeping (masks, a failed placement's kept gain, lanes with
//! fewer substeps stopping early, a diverged lane left unchanged).
//!
//! What stays scalar: a lane whose observer places by KNV, whose model has Coulomb friction
//! (never in a pack: packs are frictionless) or whose poles the closed form refuses runs
//! that lane's own [`NonlinearObserver`] (a copy held here). A structural placement fails at
//! a tick only on a non-finite Jacobian; that lane keeps its previous gain, as the scalar code.

// The lane loops index several columns by the same lane j.
#![allow(clippy::needless_range_loop)]
use crate::control::estimator::{EstimatorError, NonlinearObserver, ObserverRhs, TvSteps};
use crate::control::structural::{channel_coefficients, structural_gain, Placement};
use crate::plant::model::{ModelConstants, State};
use crate::simd::{set_bits, sin_cos_lanes, Col, Lane, PAD};

/// The nonlinear observers of a pack (up to [`PAD`] lanes), structure of arrays: each lane
/// its own model constants, poles (as channel coefficients), substeps, gain, estimate and held
/// samples. Lanes that need the general path run their own observer (see the module).
#[derive(Debug, Clone)]
pub struct NonlinearLanes {
    /// Model constants in `ModelConstants::to_array` order.
    k: [Col; 8],
    /// Channel coefficients [d1_theta, d2_theta, d1_alpha, d2_alpha].
    d: [Col; 4],
    /// RK4 substeps per update, as f64, and their largest.
    substeps: Col,
    max_substeps: u32,
    /// The lanes whose substeps are below `max_substeps` (they stop early).
    ragged: bool,
    x_hat: [Col; 4],
    gain: [[Col; 2]; 4],
    y_prev: [Col; 2],
    /// Lanes holding a previous sample (their next update steps).
    held: u32,
    u: Col,
    place_failures: [u64; PAD],
    /// The lanes that run their own scalar observer, and those observers.
    scalar: u32,
    scalar_obs: [Option<NonlinearObserver>; PAD],
}

impl NonlinearLanes {
    /// The observers of a pack, lane j from `observers[j]` in its current state (estimate,
    /// gain, held samples, failure count). Lanes beyond them copy lane 0's numbers (never
    /// read, but benign arithmetic).
    pub fn new(observers: &[&NonlinearObserver]) -> Self {
        assert!(observers.len() <= PAD, "more observers than lanes");
        let z = [0.0; PAD];
        let mut o = Self {
            k: [z; 8],
            d: [z; 4],
            substeps: [1.0; PAD],
            max_substeps: 1,
            ragged: false,
            x_hat: [z; 4],
            gain: [[z; 2]; 4],
            y_prev: [z; 2],
            held: 0,
            u: z,
            place_failures: [0; PAD],
            scalar: 0,
            scalar_obs: std::array::from_fn(|_| None),
        };
        for j in 0..PAD {
            let Some(obs) = observers.get(j).or(observers.first()) else {
                break;
            };
            let channels = channel_coefficients(&obs.poles);
            let lanes = obs.placement == Placement::Structural
                && obs.model.coulomb().is_none()
                && channels.is_ok();
            if j < observers.len() && !lanes {
                o.scalar |= 1 << j;
                o.scalar_obs[j] = Some((*obs).clone());
            }
            if let Ok([(d1t, d2t), (d1a, d2a)]) = channels {
                for (c, v) in o.d.iter_mut().zip([d1t, d2t, d1a, d2a]) {
                    c[j] = v;
                }
            }
            for (c, v) in o.k.iter_mut().zip(obs.model.constants().to_array()) {
                c[j] = v;
            }
            let n = obs.substeps.max(1);
            o.substeps[j] = f64::from(n);
            o.max_substeps = o.max_substeps.max(n);
            let (x, l) = (obs.estimate(), obs.gain());
            for r in 0..4 {
                o.x_hat[r][j] = x[r];
                for c in 0..2 {
                    o.gain[r][c][j] = l[(r, c)];
                }
            }
            o.u[j] = obs.held_input();
            if j < observers.len() {
                if let Some(y) = obs.held_sample() {
                    (o.y_prev[0][j], o.y_prev[1][j]) = (y[0], y[1]);
                    o.held |= 1 << j;
                }
                o.place_failures[j] = obs.place_failures;
            }
        }
        o.ragged = o.substeps.iter().any(|&n| n != f64::from(o.max_substeps));
        o
    }

    /// The estimates, one column per state component.
    pub fn estimate(&self) -> &[Col; 4] {
        &self.x_hat
    }

    /// Lane j's estimate.
    pub fn estimate_of(&self, j: usize) -> State {
        State::new(
            self.x_hat[0][j],
            self.x_hat[1][j],
            self.x_hat[2][j],
            self.x_hat[3][j],
        )
    }

    /// Lane j's updates that kept the previous gain (`NonlinearObserver::place_failures`).
    pub fn place_failures(&self, j: usize) -> u64 {
        self.place_failures[j]
    }

    /// The input of every lane, held over the next update.
    pub fn set_input(&mut self, u: &Col) {
        self.u = *u;
        for j in set_bits(self.scalar) {
            if let Some(obs) = &mut self.scalar_obs[j] {
                obs.set_input(u[j]);
            }
        }
    }

    /// `NonlinearObserver::update(&[y[0][j], y[1][j]], dt[j])` in every lane j of `lanes`
    /// (the others untouched). Returns the lanes whose step diverged (left unchanged, the
    /// scalar `Diverged`) and those whose placement failed (previous gain kept and counted,
    /// the step taken: the scalar `Place`).
    #[inline(always)]
    pub fn update<L: Lane>(&mut self, y: &[Col; 2], dt: &Col, lanes: u32) -> (u32, u32) {
        let lanes = lanes & (u32::MAX >> (32 - L::W));
        let fresh = lanes & !self.held & !self.scalar;
        let stepping = lanes & self.held & !self.scalar;
        let (mut diverged, mut failed) = if stepping != 0 {
            self.step::<L>(y, dt, stepping)
        } else {
            (0, 0)
        };
        for j in set_bits(fresh) {
            (self.y_prev[0][j], self.y_prev[1][j]) = (y[0][j], y[1][j]);
        }
        self.held |= fresh;
        for j in set_bits(lanes & self.scalar) {
            let Some(obs) = &mut self.scalar_obs[j] else {
                continue;
            };
            match obs.update(&[y[0][j], y[1][j]], dt[j]) {
                Ok(()) => {}
                Err(EstimatorError::Place(_)) => failed |= 1 << j,
                Err(_) => diverged |= 1 << j,
            }
            let x = obs.estimate();
            for r in 0..4 {
                self.x_hat[r][j] = x[r];
            }
            self.place_failures[j] = obs.place_failures;
        }
        (diverged, failed)
    }

    /// One update of the lanes in `mask` (all holding a sample, all in lanes).
    #[inline(always)]
    fn step<L: Lane>(&mut self, y: &[Col; 2], dt: &Col, mask: u32) -> (u32, u32) {
        let k = ModelConstants::from_array(L::load_columns(&self.k));
        let x0: [L; 4] = L::load_columns(&self.x_hat);
        let u = L::load(&self.u);
        // The gain at x_hat; a lane whose Jacobian is not finite keeps its previous one.
        let sc0 = sin_cos_lanes(x0[1]);
        let [j2, j3] = k.jacobian_rows(sc0.0, sc0.1, x0[2], x0[3], u, None);
        let mut place_failed = 0;
        for v in [j2[0], j2[1], j2[2], j3[0], j3[1], j3[2]] {
            place_failed |= v.out_of_range(f64::MAX);
        }
        let zero = L::splat(0.0);
        let a21 = [[zero, j2[0]], [zero, j3[0]]];
        let a22 = [[j2[1], j2[2]], [j3[1], j3[2]]];
        let placed = structural_gain(&a21, &a22, &L::load_columns(&self.d));
        let mut gain = placed;
        for r in 0..4 {
            for c in 0..2 {
                if place_failed != 0 {
                    gain[r][c] = placed[r][c].blend(L::load(&self.gain[r][c]), place_failed);
                }
            }
        }
        // The update's RK4 over s in [0, dt] with y interpolated from y_{k-1} to y_k.
        let y0 = [L::load(&self.y_prev[0]), L::load(&self.y_prev[1])];
        let dy = [L::load(&y[0]) - y0[0], L::load(&y[1]) - y0[1]];
        let steps = TvSteps::new(L::load(dt), L::load(&self.substeps));
        let rhs = ObserverRhs::new(&k, u, gain, y0, dy);
        let mut x = x0;
        for i in 0..self.max_substeps {
            let sc = if i == 0 { sc0 } else { sin_cos_lanes(x[1]) };
            let mut next = rhs.substep(&x, i, &steps, sc);
            if self.ragged {
                let mut on = 0u32;
                for j in 0..L::W {
                    on |= u32::from(self.substeps[j] > f64::from(i)) << j;
                }
                for r in 0..4 {
                    next[r] = x[r].blend(next[r], on);
                }
            }
            x = next;
        }
        let mut diverged = 0;
        for v in &x {
            diverged |= v.out_of_range(f64::MAX);
        }
        diverged &= mask;
        let commit = mask & !diverged;
        for r in 0..4 {
            L::load(&self.x_hat[r])
                .blend(x[r], commit)
                .store(&mut self.x_hat[r]);
            for c in 0..2 {
                L::load(&self.gain[r][c])
                    .blend(gain[r][c], commit)
                    .store(&mut self.gain[r][c]);
            }
        }
        for i in 0..2 {
            L::load(&self.y_prev[i])
                .blend(L::load(&y[i]), commit)
                .store(&mut self.y_prev[i]);
        }
        let failed = place_failed & commit;
        for j in set_bits(failed) {
            self.place_failures[j] += 1;
        }
        (diverged, failed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::estimator::EstimatorError;
    use crate::plant::model::Pendulum;
    use crate::plant::params::Params;
    use crate::rng::Rng;
    use crate::simd::{Pair, Tri};
    use nalgebra::Complex;
    use wide::{f64x4, f64x8};

    type Update = fn(&mut NonlinearLanes, &[Col; 2], &Col, u32) -> (u32, u32);

    fn portable<L: Lane>(o: &mut NonlinearLanes, y: &[Col; 2], dt: &Col, m: u32) -> (u32, u32) {
        o.update::<L>(y, dt, m)
    }

    /// # Safety
    /// The CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn avx2(o: &mut NonlinearLanes, y: &[Col; 2], dt: &Col, m: u32) -> (u32, u32) {
        o.update::<crate::simd::avx2::Avx2Lanes>(y, dt, m)
    }

    /// Every lane type with its width.
    fn updates() -> Vec<(usize, Update)> {
        let mut v: Vec<(usize, Update)> = vec![
            (1, portable::<f64>),
            (4, portable::<f64x4>),
            (8, portable::<f64x8>),
            (24, portable::<Tri<f64x8>>),
            (32, portable::<Pair<Pair<f64x8>>>),
        ];
        #[cfg(target_arch = "x86_64")]
        if is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (detected above).
            v.push((8, |o, y, dt, m| unsafe { avx2(o, y, dt, m) }));
        }
        v
    }

    fn range(rng: &mut Rng, a: f64, b: f64) -> f64 {
        a + (b - a) * rng.uniform()
    }

    /// Four real poles, a complex pair and two real ones, or two pairs, in random order.
    fn random_poles(rng: &mut Rng) -> [Complex<f64>; 4] {
        let mut p = [Complex::new(0.0, 0.0); 4];
        let pairs = (rng.uniform() * 3.0) as usize;
        for i in 0..4 {
            p[i] = Complex::new(range(rng, -12.0, -2.0), 0.0);
        }
        for k in 0..pairs {
            let (re, im) = (range(rng, -10.0, -2.0), range(rng, 0.5, 6.0));
            p[2 * k] = Complex::new(re, im);
            p[2 * k + 1] = Complex::new(re, -im);
        }
        for k in (1..4).rev() {
            let j = (rng.uniform() * (k + 1) as f64) as usize;
            p.swap(k, j);
        }
        p
    }

    /// A plant within +-20 % of the paper's (every physical parameter), its poles, substeps
    /// 1 to 3 and initial estimate random; `placement` as given.
    fn random_observer(rng: &mut Rng, placement: Placement) -> NonlinearObserver {
        let mut v = Params::paper().to_array();
        for (i, x) in v.iter_mut().enumerate().take(15) {
            // The efficiencies (eta_m, eta_g) are at most 1.
            let top = if matches!(i, 9 | 10) { 1.0 } else { 1.2 };
            *x *= range(rng, 0.8, top);
        }
        let model = Pendulum::new(Params::from_array(&v).unwrap()).unwrap();
        let x0 = State::new(
            range(rng, -0.3, 0.3),
            range(rng, -0.3, 0.3),
            range(rng, -1.0, 1.0),
            range(rng, -1.0, 1.0),
        );
        let substeps = 1 + (rng.uniform() * 3.0) as u32;
        NonlinearObserver::new(model, random_poles(rng), placement, x0, substeps).unwrap()
    }

    /// Runs `obs` in lanes by `update` and each one by itself for `ticks` ticks, fed the same
    /// noisy y and inputs, each lane in a random ~85 % of the ticks; checks every estimate's
    /// bits and the returned masks after every tick. `wild` overrides lane j's y at tick k.
    fn check(
        rng: &mut Rng,
        update: Update,
        mut obs: Vec<NonlinearObserver>,
        dt: &[f64],
        ticks: usize,
        wild: impl Fn(usize, usize) -> Option<[f64; 2]>,
    ) -> (u32, u32) {
        let n = obs.len();
        let refs: Vec<&NonlinearObserver> = obs.iter().collect();
        let mut lanes = NonlinearLanes::new(&refs);
        let mut dtc = [1e-3; PAD];
        dtc[..n].copy_from_slice(dt);
        let phase: Vec<[f64; 4]> = (0..n)
            .map(|_| [0.0; 4].map(|_| range(rng, 0.0, 6.0)))
            .collect();
        let (mut all_div, mut all_failed) = (0, 0);
        for k in 0..ticks {
            let mut y = [[f64::NAN; PAD]; 2];
            let mut mask = 0u32;
            for j in 0..n {
                let t = k as f64 * dt[j];
                let p = &phase[j];
                y[0][j] = 0.3 * (1.7 * t + p[0]).sin() + 1e-3 * rng.normal();
                y[1][j] = 0.2 * (2.9 * t + p[1]).sin() + 1e-3 * rng.normal();
                if let Some(w) = wild(j, k) {
                    (y[0][j], y[1][j]) = (w[0], w[1]);
                }
                mask |= u32::from(rng.uniform() < 0.85) << j;
            }
            let (div, failed) = update(&mut lanes, &y, &dtc, mask);
            let (mut want_div, mut want_failed) = (0, 0);
            for j in 0..n {
                if mask & (1 << j) == 0 {
                    continue;
                }
                match obs[j].update(&[y[0][j], y[1][j]], dt[j]) {
                    Ok(()) => {}
                    Err(EstimatorError::Place(_)) => want_failed |= 1 << j,
                    Err(_) => want_div |= 1 << j,
                }
            }
            assert_eq!((div, failed), (want_div, want_failed), "tick {k}");
            (all_div, all_failed) = (all_div | div, all_failed | failed);
            for j in 0..n {
                let (got, want) = (lanes.estimate_of(j), obs[j].estimate());
                assert_eq!(
                    got.map(f64::to_bits),
                    want.map(f64::to_bits),
                    "tick {k}, lane {j} of {n}: {got} vs {want}"
                );
                assert_eq!(lanes.place_failures(j), obs[j].place_failures);
            }
            let mut u = [0.0; PAD];
            for j in 0..n {
                u[j] = range(rng, -6.0, 6.0);
                obs[j].set_input(u[j]);
            }
            lanes.set_input(&u);
        }
        (all_div, all_failed)
    }

    #[test]
    fn every_lane_is_its_scalar_observer_bit_for_bit() {
        let mut rng = Rng::new(7);
        for (w, update) in updates() {
            let counts: Vec<usize> = if w == PAD {
                (1..=PAD).collect()
            } else {
                vec![1, w.saturating_sub(1).max(1), w]
            };
            for n in counts {
                let obs: Vec<_> = (0..n)
                    .map(|_| random_observer(&mut rng, Placement::Structural))
                    .collect();
                let dt: Vec<f64> = (0..n).map(|_| range(&mut rng, 5e-4, 2e-3)).collect();
                check(&mut rng, update, obs, &dt, 300, |_, _| None);
            }
        }
    }

    #[test]
    fn knv_and_friction_lanes_run_their_own_observer() {
        let mut rng = Rng::new(8);
        for (w, update) in updates() {
            let n = w.min(6);
            let mut obs: Vec<_> = (0..n)
                .map(|j| {
                    let p = if j % 3 == 1 {
                        Placement::Knv
                    } else {
                        Placement::Structural
                    };
                    random_observer(&mut rng, p)
                })
                .collect();
            if n > 2 {
                let p = obs[2].model.params().with("Fc_r", 0.01).unwrap();
                obs[2].model = Pendulum::new(p).unwrap();
            }
            let dt = vec![1e-3; n];
            check(&mut rng, update, obs, &dt, 200, |_, _| None);
        }
    }

    #[test]
    fn failed_placements_and_divergence_as_in_the_scalar_code() {
        let mut rng = Rng::new(9);
        for (w, update) in updates() {
            let n = w.min(4);
            let mut obs: Vec<_> = (0..n)
                .map(|_| random_observer(&mut rng, Placement::Structural))
                .collect();
            // A Jacobian that overflows (theta_dot^2) where the step, a tiny one at alpha
            // near 0, stays finite: the placement fails, the previous gain is kept.
            let mut dt = vec![1e-3; n];
            let fail = n - 1;
            obs[fail].reset(State::new(0.0, 1e-30, 1e160, 0.0));
            dt[fail] = 1e-200;
            // A wild sample makes lane 0 diverge at tick 5 (and later ticks step again).
            let (div, failed) = check(&mut rng, update, obs, &dt, 40, |j, k| {
                (j == 0 && k == 5).then_some([0.0, 1e300])
            });
            assert_eq!(div & 1, 1, "width {w}");
            assert_ne!(failed & (1 << fail), 0, "width {w}");
        }
    }
}
