//! The closed loop of a pack of cases at once: up to [`pack_width`] loops, each with its own
//! plant, design, gains, seeds, initial state and configuration, ticked together, their
//! plants (and linear observers) stepped in the SIMD lanes of the batch kernels, and each case
//! scored by its own [`Summarizer`] as its rows come (nothing is recorded).
//!
//! The tick is [`ClosedLoop`]'s own, in its order, shared rather than rewritten: per lane the
//! loop measures (`ClosedLoop::measure`), estimates (`estimate`), and decides the input and
//! the record row (`decide`: feedback, swing-up switch, reference, saturation, pulses); then
//! every lane's plant takes its step in one [`rk4`] over the lanes, and each loop finishes its
//! tick with that state (`finish_lane_step`). Divergent cases are lane masks: a lane whose run
//! ended (its last tick, or an error) drops out of the mask, the others go on.
//!
//! Accuracy contract: bit-identical to [`ClosedLoop::run_with`] for every case, every metric
//! (tested in `lanes_equal_the_scalar_loop`). The plant's RK4 is the same generic function on
//! lanes, the same IEEE operations in the same order (no FMA contraction), with libm's
//! `f64::sin_cos` per lane where the scalar plant calls it (the batch's exact trig); the
//! linear observer's update is nalgebra's order of operations written out on lanes; every
//! other block is the scalar block itself, per lane. The sensor noise of a case is drawn from
//! its own generator in the same sequence as in the scalar loop.
//!
//! What runs where: the plant and the linear observer in lanes; the nonlinear observer and the
//! EKF per lane with their scalar code (their cost is a pole placement, resp. a 4 x 4 matrix
//! exponential, at every tick: branchy scalar algebra that does not vectorize). A pack is
//! uniform in [`PackKind`] (the lane-wise linear observer or not, and the plant's RK4
//! substeps, which the lanes share); [`crate::sim::sweep`] groups cases by it.

use crate::control::estimator::{Estimator, EstimatorError, EstimatorKind};
use crate::plant::model::{out_of_range, rk4, ModelConstants, State, StepSizes};
use crate::plant::scalar::{check_step, StepError};
use crate::sim::closed_loop::{ClosedLoop, LoopResult, NCOL};
use crate::sim::metrics::{Basis, Summarizer, Summary};

// The SIMD items of this module, all imported here (the batch's lane types and trig).
use crate::plant::batch::Kernel;
#[cfg(target_arch = "x86_64")]
use crate::simd::avx2::Avx2Lanes;
#[cfg(target_arch = "x86_64")]
use crate::simd::avx512::Avx512Lanes;
use crate::simd::{Lane, Trig, PAD};
use wide::{f64x4, f64x8};

/// What the lanes of one pack share.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PackKind {
    /// The linear observer, stepped in lanes (every other estimator runs per lane).
    pub linear_observer: bool,
    /// RK4 substeps of the plant per tick.
    pub substeps: u32,
}

impl PackKind {
    /// The kind of a loop.
    pub fn of(cl: &ClosedLoop) -> Self {
        Self {
            linear_observer: cl.config.estimator.kind == EstimatorKind::Linear,
            substeps: cl.plant().substeps,
        }
    }
}

/// Cases per pack on `kernel`: the lane width of the batch kernel of that name.
pub fn pack_width(kernel: Kernel) -> usize {
    match kernel.lanes() {
        Kernel::X4 => f64x4::W,
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => Avx2Lanes::W,
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx512 => Avx512Lanes::W,
        _ => f64x8::W,
    }
}

/// Runs the loops of one pack (at most [`pack_width`]`(kernel)`, all of one [`PackKind`])
/// from their initial states to the end, each scored by its summarizer in `summarizers` (as
/// many as loops; reset here); returns the summaries in order. `kernel` must be available on
/// this CPU ([`Kernel::available`]).
pub fn run_pack(
    loops: &mut [ClosedLoop],
    summarizers: &mut [Summarizer],
    kernel: Kernel,
) -> Vec<Summary> {
    let n = loops.len();
    assert!(n <= pack_width(kernel) && summarizers.len() >= n);
    assert!(
        kernel.lanes().available(),
        "kernel {} unavailable",
        kernel.name()
    );
    if n == 0 {
        return Vec::new();
    }
    let kind = PackKind::of(&loops[0]);
    assert!(
        loops.iter().all(|cl| PackKind::of(cl) == kind),
        "mixed pack"
    );
    let mut outs = vec![LoopResult::default(); n];
    for (cl, s) in loops.iter().zip(summarizers.iter_mut()) {
        s.reset(&cl.config, Basis::TrueState);
    }
    let sums = &mut summarizers[..n];
    match kernel.lanes() {
        Kernel::X4 => run_lanes::<f64x4>(loops, sums, &mut outs, kind),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the kernel is available (asserted above): the CPU has AVX2.
        Kernel::Avx2 => unsafe { run_avx2(loops, sums, &mut outs, kind) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above, AVX-512F.
        Kernel::Avx512 => unsafe { run_avx512(loops, sums, &mut outs, kind) },
        _ => run_lanes::<f64x8>(loops, sums, &mut outs, kind),
    }
    sums.iter().zip(&outs).map(|(s, o)| s.finish(o)).collect()
}

/// [`run_lanes`] on the AVX2 kernel's lanes, compiled with AVX2.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn run_avx2(
    loops: &mut [ClosedLoop],
    sums: &mut [Summarizer],
    outs: &mut [LoopResult],
    kind: PackKind,
) {
    run_lanes::<Avx2Lanes>(loops, sums, outs, kind)
}

/// [`run_lanes`] on the AVX-512 kernel's lanes, compiled with AVX-512F.
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn run_avx512(
    loops: &mut [ClosedLoop],
    sums: &mut [Summarizer],
    outs: &mut [LoopResult],
    kind: PackKind,
) {
    run_lanes::<Avx512Lanes>(loops, sums, outs, kind)
}

/// One value per lane.
type Col = [f64; PAD];

/// The linear observers of a pack, in lanes: x_hat = Phi x_hat + Gamma0 w0 + Gamma1 dw per
/// lane, with each lane's own discretization.
struct LinearLanes {
    phi: [[Col; 4]; 4],
    gamma0: [[Col; 3]; 4],
    gamma1: [[Col; 3]; 4],
    x_hat: [Col; 4],
    y_prev: [Col; 2],
    u: Col,
}

impl LinearLanes {
    fn new(loops: &mut [ClosedLoop]) -> Self {
        let z = [0.0; PAD];
        let mut o = Self {
            phi: [[z; 4]; 4],
            gamma0: [[z; 3]; 4],
            gamma1: [[z; 3]; 4],
            x_hat: [z; 4],
            y_prev: [z; 2],
            u: z,
        };
        for (j, cl) in loops.iter_mut().enumerate() {
            let (dt, x0) = (cl.config.dt, cl.config.estimator.x0);
            if let Some(Estimator::Linear(obs)) = cl.estimator_mut() {
                let (phi, g0, g1) = obs.transition(dt);
                for r in 0..4 {
                    for c in 0..4 {
                        o.phi[r][c][j] = phi[(r, c)];
                    }
                    for c in 0..3 {
                        o.gamma0[r][c][j] = g0[(r, c)];
                        o.gamma1[r][c][j] = g1[(r, c)];
                    }
                    o.x_hat[r][j] = x0[r];
                }
            }
        }
        o
    }

    /// `LinearObserver::update` in every lane from tick 1 on (tick 0 only holds y): returns
    /// the lanes whose new estimate is not finite (their estimate is left as it was).
    #[inline(always)]
    fn update<L: Lane>(&mut self, y: &[Col; 2], first: bool, lanes: u32) -> u32 {
        if first {
            self.y_prev = *y;
            return 0;
        }
        // No closures: they would not inherit the caller's target features.
        let x = [
            L::load(&self.x_hat[0]),
            L::load(&self.x_hat[1]),
            L::load(&self.x_hat[2]),
            L::load(&self.x_hat[3]),
        ];
        let (y0, y1) = (L::load(&self.y_prev[0]), L::load(&self.y_prev[1]));
        let w0 = [L::load(&self.u), y0, y1];
        let dw = [L::splat(0.0), L::load(&y[0]) - y0, L::load(&y[1]) - y1];
        // nalgebra's matrix-vector product: column by column, from the first.
        let mut next = [L::splat(0.0); 4];
        let mut bad = 0;
        for (r, nr) in next.iter_mut().enumerate() {
            let mut p = L::load(&self.phi[r][0]) * x[0];
            for (m, xc) in self.phi[r].iter().zip(&x).skip(1) {
                p = L::load(m) * *xc + p;
            }
            let mut q = L::load(&self.gamma0[r][0]) * w0[0];
            let mut s = L::load(&self.gamma1[r][0]) * dw[0];
            for c in 1..3 {
                q = L::load(&self.gamma0[r][c]) * w0[c] + q;
                s = L::load(&self.gamma1[r][c]) * dw[c] + s;
            }
            *nr = (p + q) + s;
            bad |= nr.out_of_range(f64::MAX);
        }
        bad &= lanes;
        let mut out = [[0.0; PAD]; 4];
        for (o, v) in out.iter_mut().zip(next) {
            v.store(o);
        }
        for (r, o) in out.iter().enumerate() {
            for j in set_bits(lanes & !bad) {
                self.x_hat[r][j] = o[j];
            }
        }
        for j in set_bits(lanes & !bad) {
            self.y_prev[0][j] = y[0][j];
            self.y_prev[1][j] = y[1][j];
        }
        bad
    }

    fn estimate(&self, j: usize) -> State {
        State::new(
            self.x_hat[0][j],
            self.x_hat[1][j],
            self.x_hat[2][j],
            self.x_hat[3][j],
        )
    }
}

/// The indices of the set bits of `mask`, lowest first.
#[inline(always)]
fn set_bits(mut mask: u32) -> impl Iterator<Item = usize> {
    std::iter::from_fn(move || {
        (mask != 0).then(|| {
            let j = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            j
        })
    })
}

/// The whole run of a pack on lanes `L` (see the module docs). Allocates nothing per tick.
#[inline(always)]
fn run_lanes<L: Lane>(
    loops: &mut [ClosedLoop],
    sums: &mut [Summarizer],
    outs: &mut [LoopResult],
    kind: PackKind,
) {
    let n = loops.len();
    let z = [0.0; PAD];
    // Padding lanes repeat lane 0's constants and state (finite arithmetic, never read).
    let (mut kc, mut h, mut x) = ([z; 8], [z; 3], [z; 4]);
    let mut steps = [0usize; PAD];
    let mut refused: [Option<StepError>; PAD] = std::array::from_fn(|_| None);
    let mut alive = 0u32;
    for j in 0..L::W {
        let cl = &mut loops[if j < n { j } else { 0 }];
        let p = cl.plant();
        let (dt, x0) = (cl.config.dt, cl.config.plant.x0);
        let consts = p.model.constants().to_array();
        for (c, v) in kc.iter_mut().zip(consts) {
            c[j] = v;
        }
        let hs = StepSizes::<f64>::new(dt, p.substeps);
        (h[0][j], h[1][j], h[2][j]) = (hs.full, hs.half, hs.sixth);
        for (c, v) in x.iter_mut().zip(x0.iter()) {
            c[j] = *v;
        }
        if j < n {
            refused[j] = check_step(&p.model, dt, p.substeps).err();
            steps[j] = cl.config.steps();
            if let Err(e) = cl.reset() {
                outs[j].error = Some(format!("plant reset: {e}"));
            } else if steps[j] > 0 {
                alive |= 1 << j;
            }
        }
    }
    let k = ModelConstants {
        a1: L::load(&kc[0]),
        c1: L::load(&kc[1]),
        h12: L::load(&kc[2]),
        h22: L::load(&kc[3]),
        gt: L::load(&kc[4]),
        kv: L::load(&kc[5]),
        br_eff: L::load(&kc[6]),
        bp: L::load(&kc[7]),
    };
    let hs = StepSizes {
        full: L::load(&h[0]),
        half: L::load(&h[1]),
        sixth: L::load(&h[2]),
    };
    let mut linear = kind.linear_observer.then(|| LinearLanes::new(loops));
    let mut rows = [[0.0; NCOL]; PAD];
    let (mut y, mut u) = ([z; 2], z);
    let mut x_hat: [Option<State>; PAD] = [None; PAD];
    let mut first = true;
    while alive != 0 {
        // Steps 1 and 2: measure, estimate.
        for j in set_bits(alive) {
            let cl = &mut loops[j];
            let yj = cl.measure();
            (y[0][j], y[1][j]) = (yj[0], yj[1]);
            if linear.is_none() {
                match cl.estimate(&yj) {
                    Ok(e) => x_hat[j] = e,
                    Err(e) => {
                        outs[j].error = Some(e.message);
                        alive &= !(1 << j);
                    }
                }
            }
        }
        if let Some(lin) = &mut linear {
            let bad = lin.update::<L>(&y, first, alive);
            for j in set_bits(alive) {
                if bad & (1 << j) != 0 {
                    let e = loops[j].estimator_failed(&EstimatorError::Diverged);
                    outs[j].error = Some(e.message);
                    alive &= !(1 << j);
                } else {
                    x_hat[j] = Some(lin.estimate(j));
                }
            }
        }
        first = false;
        // Steps 3 to 6: feedback, switch, reference, input.
        for j in set_bits(alive) {
            match loops[j].decide(&[y[0][j], y[1][j]], x_hat[j]) {
                Ok((row, uj)) => (rows[j], u[j]) = (row, uj),
                Err(e) => {
                    outs[j].error = Some(e.message);
                    alive &= !(1 << j);
                }
            }
        }
        // Step 7: every plant's step in lanes, then each loop finishes its tick.
        let xl = [
            L::load(&x[0]),
            L::load(&x[1]),
            L::load(&x[2]),
            L::load(&x[3]),
        ];
        let next = rk4(&k, xl, L::load(&u), &hs, kind.substeps, &Trig);
        for (c, v) in x.iter_mut().zip(next) {
            v.store(c);
        }
        for j in set_bits(alive) {
            let nj = [x[0][j], x[1][j], x[2][j], x[3][j]];
            let result = if !u[j].is_finite() {
                Err(StepError::BadInput(u[j]))
            } else if let Some(e) = &refused[j] {
                Err(e.clone())
            } else if out_of_range(&nj).is_some() {
                Err(StepError::Diverged)
            } else {
                Ok(State::from(nj))
            };
            let cl = &mut loops[j];
            match cl.finish_lane_step(rows[j], u[j], result) {
                Ok(row) => {
                    sums[j].push(&row);
                    outs[j].steps = cl.ticks();
                    if let Some(lin) = &mut linear {
                        lin.u[j] = u[j];
                    }
                    if cl.ticks() == steps[j] {
                        alive &= !(1 << j);
                    }
                }
                Err(e) => {
                    if let Some(row) = e.row {
                        sums[j].push(&row);
                        outs[j].steps = cl.ticks() + 1;
                    }
                    outs[j].error = Some(e.message);
                    alive &= !(1 << j);
                }
            }
        }
        // Lanes out of the run restart from a benign state (no libm on huge or NaN angles).
        for j in (0..L::W).filter(|j| alive & (1 << j) == 0) {
            for c in x.iter_mut() {
                c[j] = 0.0;
            }
        }
    }
    for (cl, out) in loops.iter().zip(outs.iter_mut()) {
        out.estimator_warnings = cl.estimator_warnings();
        out.reference_finished = cl.reference_finished();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::estimator::EstimatorKind;
    use crate::control::structural::Placement;
    use crate::plant::model::Pendulum;
    use crate::plant::params::Params;
    use crate::rng::Rng;
    use crate::sim::closed_loop::{Feedback, LoopConfig, Pulse};
    use crate::sim::sweep::run_case;
    use std::f64::consts::PI;

    /// A random case of one of several kinds: balance or swing-up, each estimator, noise,
    /// quantization, saturation, pulses, perturbed plants and designs.
    fn random_case(rng: &mut Rng, kind: usize) -> (Pendulum, Pendulum, LoopConfig) {
        let mut u = |a: f64, b: f64| a + (b - a) * rng.uniform();
        let p = Params::paper();
        let mut q = p;
        q.m_p *= u(0.8, 1.2);
        q.L_p *= u(0.9, 1.1);
        q.B_r *= u(0.5, 1.5);
        let (plant, design) = (Pendulum::new(q).unwrap(), Pendulum::new(p).unwrap());
        let mut c = LoopConfig {
            duration: if kind.is_multiple_of(2) {
                u(3.0, 5.0)
            } else {
                u(1.5, 3.0)
            },
            ..LoopConfig::default()
        };
        c.sensor.seed = u(1.0, 1e6) as u32;
        if kind.is_multiple_of(2) {
            c.plant.x0 = State::new(u(-0.2, 0.2), PI + u(-0.6, 0.6), 0.0, u(-1.0, 1.0));
            c.swing_up.enabled = true;
            c.swing_up.law.mu = u(300.0, 1500.0);
        } else {
            c.plant.x0 = State::new(u(-0.3, 0.3), u(-0.15, 0.15), 0.0, 0.0);
        }
        c.sensor.noise_std = [u(0.0, 3e-3), u(0.0, 3e-3)];
        if u(0.0, 1.0) < 0.3 {
            c.sensor.quantization = 2.0 * PI / 4096.0;
        }
        c.plant.saturate = u(0.0, 1.0) < 0.5;
        c.controller.law.v_max = Some(u(3.0, 8.0));
        if u(0.0, 1.0) < 0.3 {
            c.pulses = vec![Pulse {
                start: u(0.2, 1.0),
                duration: 0.05,
                amplitude: u(-8.0, 8.0),
            }];
        }
        let (est, fb) = match (kind / 2) % 4 {
            0 => (EstimatorKind::None, Feedback::Measured),
            1 => (EstimatorKind::Linear, Feedback::Estimate),
            2 => (EstimatorKind::Nonlinear, Feedback::Estimate),
            _ => (EstimatorKind::Ekf, Feedback::Estimate),
        };
        c.estimator.kind = est;
        c.controller.feedback = fb;
        if est != EstimatorKind::None {
            c.estimator.x0 = State::new(c.plant.x0[0], c.plant.x0[1] + u(-0.05, 0.05), 0.0, 0.0);
            c.estimator.placement = Placement::Structural;
        }
        if kind % 5 == 4 {
            c.controller.feedback = Feedback::TrueState;
        }
        (plant, design, c)
    }

    fn bits(s: &Summary) -> String {
        // Debug of f64 is exact (shortest round-trip), so equal strings mean equal bits.
        format!("{s:?}")
    }

    fn scalar(cases: &[(Pendulum, Pendulum, LoopConfig)]) -> Vec<Summary> {
        let mut s = Summarizer::default();
        cases
            .iter()
            .map(|c| run_case(&Ok(c.clone()), &mut s))
            .collect()
    }

    fn lanes(cases: &[(Pendulum, Pendulum, LoopConfig)], kernel: Kernel) -> Vec<Summary> {
        let mut out = Vec::new();
        let w = pack_width(kernel);
        for chunk in cases.chunks(w) {
            let mut loops: Vec<ClosedLoop> = chunk
                .iter()
                .map(|(m, d, c)| ClosedLoop::new(*m, *d, c.clone()).unwrap())
                .collect();
            let mut sums = vec![Summarizer::default(); loops.len()];
            out.extend(run_pack(&mut loops, &mut sums, kernel));
        }
        out
    }

    fn kernels() -> Vec<Kernel> {
        [Kernel::X4, Kernel::X8, Kernel::Avx2, Kernel::Avx512]
            .into_iter()
            .filter(|k| k.available())
            .collect()
    }

    #[test]
    fn lanes_equal_the_scalar_loop() {
        let mut rng = Rng::new(11);
        let (mut caught, mut balanced) = (0, 0);
        for kind in 0..8 {
            let cases: Vec<_> = (0..13).map(|_| random_case(&mut rng, kind)).collect();
            let want = scalar(&cases);
            for k in kernels() {
                let got = lanes(&cases, k);
                for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                    assert_eq!(
                        bits(g),
                        bits(w),
                        "kind {kind}, case {i}, kernel {}",
                        k.name()
                    );
                }
            }
            caught += want.iter().filter(|s| s.caught == Some(true)).count();
            balanced += want.iter().filter(|s| s.success == Some(true)).count();
        }
        // The cases are not all alike: swing-ups that catch, balance runs that hold.
        assert!(caught >= 5 && balanced >= 10, "{caught} {balanced}");
    }

    #[test]
    fn errors_lost_and_saturated_lanes_end_as_in_the_scalar_loop() {
        let m = Pendulum::paper();
        let mut cases = Vec::new();
        // Lost: caught, then knocked over by a pulse (and saturated at the motor).
        let mut lost = LoopConfig {
            duration: 6.0,
            ..LoopConfig::default()
        };
        lost.plant.x0 = State::new(0.0, PI + 0.5, 0.0, 0.0);
        lost.swing_up.enabled = true;
        lost.plant.saturate = true;
        lost.pulses = vec![Pulse {
            start: 4.0,
            duration: 0.3,
            amplitude: 12.0,
        }];
        cases.push((m, m, lost));
        // Diverges: open loop from rates near the model's limit.
        let mut div = LoopConfig {
            duration: 2.0,
            ..LoopConfig::default()
        };
        div.controller.enabled = false;
        div.plant.x0 = State::new(0.0, 0.0, 9000.0, 9000.0);
        cases.push((m, m, div));
        // Refused step: a substep beyond the RK4 limit fails on the first tick.
        let mut long = LoopConfig {
            dt: 0.5,
            duration: 2.0,
            ..LoopConfig::default()
        };
        long.controller.enabled = false;
        cases.push((m, m, long));
        // A short run next to long ones, and an estimate that is not finite.
        let mut short = LoopConfig {
            duration: 0.01,
            ..LoopConfig::default()
        };
        short.estimator.kind = EstimatorKind::Linear;
        short.controller.feedback = Feedback::Estimate;
        cases.push((m, m, short.clone()));
        short.duration = 0.5;
        // An unstable observer (A - L C with poles at +2000/s) overflows within the run.
        short.estimator.L = Some([[-2000.0, 0.0], [0.0, -2000.0], [0.0, 0.0], [0.0, 0.0]]);
        short.estimator.x0 = State::new(0.1, 0.1, 0.0, 0.0);
        cases.push((m, m, short));
        let want = scalar(&cases);
        assert_eq!(want[0].lost_after_catch, Some(true), "{:?}", want[0]);
        assert!(want[1].error.is_some(), "{:?}", want[1]);
        assert!(want[2].error.is_some(), "{:?}", want[2]);
        assert!(want[4].error.is_some(), "{:?}", want[4]);
        let mut kinds: Vec<Vec<(Pendulum, Pendulum, LoopConfig)>> = Vec::new();
        for c in cases.iter().cloned() {
            let cl = ClosedLoop::new(c.0, c.1, c.2.clone()).unwrap();
            let kind = PackKind::of(&cl);
            match kinds.iter_mut().find(|g| {
                PackKind::of(&ClosedLoop::new(g[0].0, g[0].1, g[0].2.clone()).unwrap()) == kind
            }) {
                Some(g) => g.push(c),
                None => kinds.push(vec![c]),
            }
        }
        for k in kernels() {
            for g in &kinds {
                for (got, c) in lanes(g, k).iter().zip(g) {
                    let i = cases.iter().position(|x| x.2 == c.2).unwrap();
                    assert_eq!(bits(got), bits(&want[i]), "case {i}, kernel {}", k.name());
                }
            }
        }
    }
}
