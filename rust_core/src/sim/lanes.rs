//! The closed loop of a pack of cases at once: up to [`pack_width`] loops, each with its own
//! plant, design, gains, seeds, initial state and configuration, ticked together in the SIMD
//! lanes of the batch kernels, and each case scored in its lane of a [`SummarizerLanes`] as
//! its rows come (nothing is recorded).
//!
//! The tick is [`ClosedLoop`]'s, in its order, over a pack's columns (one value per lane):
//! the sensors measure ([`SensorLanes`]), the estimators update (the linear observer's
//! transition written out on lanes, the nonlinear observer's [`NonlinearLanes`], the EKF per
//! lane), then the switch, the reference, the state feedback, the swing-up law, the pulses
//! and the saturation (`decide`), and every plant steps in one [`rk4`] over the lanes. Each
//! block's rule is one pure function that the scalar block and the lanes both call
//! (`SwingLaw`, the reference's `arrived` / `held_next` / `filtered_next`,
//! `StateFeedback::raw_wrapped`, `wrap_angle_near`), over the lanes' columns here. Divergent
//! cases are lane masks: a mode is a column, a lane whose run ended (its last tick, or an
//! error) drops out of the mask, and the rare events (a first catch, a completed hold) go to
//! the loop's own reference generator, kept in step for them.
//!
//! Accuracy contract: bit-identical to [`ClosedLoop::run_with`] for every case, every metric,
//! on every kernel (tested in `lanes_equal_the_scalar_loop` and its neighbours): the same IEEE
//! operations in the same order (no FMA contraction), the plant's sin/cos the same function
//! on lanes and on `f64` (`simd::trig`), and the sensor noise of a case drawn from its own
//! generator in the same sequence as in the scalar loop.
//!
//! What runs where: everything in lanes but the EKF, which runs per lane with its scalar code
//! (its cost is a 4 x 4 matrix exponential at every tick, by a scaling and squaring whose
//! count depends on the lane's data), and a nonlinear observer placing by KNV (the general
//! placement's iterations), which [`NonlinearLanes`] runs on its own scalar code. A pack is
//! uniform in [`PackKind`] (its estimator, feedback, controller and swing-up, and the plant's
//! RK4 substeps); [`crate::sim::sweep`] groups cases by it.

// The lane loops index several columns by the same lane j.
#![allow(clippy::needless_range_loop)]
use crate::control::estimator::{Estimator, EstimatorError, EstimatorKind, NonlinearObserver};
use crate::control::observer_lanes::NonlinearLanes;
use crate::control::reference::{arrived, filtered_next, held_next, hold_limit};
use crate::control::sensor::{Sensor, SensorLanes};
use crate::control::swing_up::{clamp, SwingLaw};
use crate::control::{ReferenceGenerator, StateFeedback};
use crate::plant::model::{
    out_of_range, rk4, wrap_angle, wrap_angle_near, ModelConstants, State, StepSizes, STATE_BOUNDS,
};
use crate::plant::scalar::{check_step, StepError};
use crate::sim::closed_loop::{
    col, estimator_message, plant_message, pulse_voltage, unseen_message, ClosedLoop, Feedback,
    LoopConfig, LoopResult, NCOL,
};
use crate::sim::lane_metrics::SummarizerLanes;
use crate::sim::metrics::{Basis, Summary};

// The SIMD items of this module, all imported here (the batch's lane types and trig).
use crate::plant::batch::Kernel;
#[cfg(target_arch = "x86_64")]
use crate::simd::avx2::Avx2Lanes;
#[cfg(target_arch = "x86_64")]
use crate::simd::avx512::Avx512Lanes;
use crate::simd::{set_bits, sin_cos_lanes, Col, Lane, Trig, PAD};
use std::hint::select_unpredictable;
use wide::{f64x4, f64x8};

/// What the lanes of one pack share: the blocks in the loop and their kinds (so that the lane
/// code branches per pack, not per lane) and the plant's RK4 substeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PackKind {
    /// The estimator (the linear and nonlinear observers run in lanes, the EKF per lane).
    pub estimator: EstimatorKind,
    /// What the controller sees.
    pub feedback: Feedback,
    /// The balance controller on.
    pub controller: bool,
    /// The swing-up in front of it.
    pub swing_up: bool,
    /// RK4 substeps of the plant per tick.
    pub substeps: u32,
}

impl PackKind {
    /// The kind of a loop.
    pub fn of(cl: &ClosedLoop) -> Self {
        let c = &cl.config;
        Self {
            estimator: c.estimator.kind,
            feedback: c.controller.feedback,
            controller: c.controller.enabled,
            swing_up: c.swing_up.enabled,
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
/// from their initial states to the end, each scored in its lane of `sums` (reset here, its
/// buffers reused across packs); returns the summaries in order. `kernel` must be available
/// on this CPU ([`Kernel::available`]).
pub fn run_pack(
    loops: &mut [ClosedLoop],
    sums: &mut SummarizerLanes,
    kernel: Kernel,
) -> Vec<Summary> {
    let n = loops.len();
    assert!(n <= pack_width(kernel));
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
    let configs: Vec<&LoopConfig> = loops.iter().map(|cl| &cl.config).collect();
    sums.reset(&configs, Basis::TrueState);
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
    outs.iter()
        .enumerate()
        .map(|(j, o)| sums.finish(j, o))
        .collect()
}

/// [`run_lanes`] on the AVX2 kernel's lanes, compiled with AVX2.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn run_avx2(
    loops: &mut [ClosedLoop],
    sums: &mut SummarizerLanes,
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
    sums: &mut SummarizerLanes,
    outs: &mut [LoopResult],
    kind: PackKind,
) {
    run_lanes::<Avx512Lanes>(loops, sums, outs, kind)
}

/// `$obj.$method::<W>(args)` with W the lane width `$w` of a lane type (a constant per
/// monomorphization, so the match folds away): the lane blocks take their width as a const
/// generic, which a lane type's associated constant cannot be given as directly.
macro_rules! by_width {
    ($w:expr, $obj:ident.$method:ident($($arg:expr),*)) => {
        match $w {
            4 => $obj.$method::<4>($($arg),*),
            8 => $obj.$method::<8>($($arg),*),
            24 => $obj.$method::<24>($($arg),*),
            _ => $obj.$method::<PAD>($($arg),*),
        }
    };
}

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
    /// the lanes whose new estimate is not finite (their run ends there; every lane's estimate
    /// and y are replaced, a lane out of the run is never read again).
    #[inline(always)]
    fn update<L: Lane>(&mut self, y: &[Col; 2], first: bool, lanes: u32) -> u32 {
        if first {
            self.y_prev = *y;
            return 0;
        }
        // No closures: they would not inherit the caller's target features.
        let x: [L; 4] = L::load_columns(&self.x_hat);
        let (y0, y1) = (L::load(&self.y_prev[0]), L::load(&self.y_prev[1]));
        let w0 = [L::load(&self.u), y0, y1];
        let dw = [L::splat(0.0), L::load(&y[0]) - y0, L::load(&y[1]) - y1];
        // nalgebra's matrix-vector product: column by column, from the first.
        let mut bad = 0;
        for r in 0..4 {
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
            let next = (p + q) + s;
            bad |= next.out_of_range(f64::MAX);
            next.store(&mut self.x_hat[r]);
        }
        self.y_prev = *y;
        bad & lanes
    }
}

/// The nonlinear observers of a pack in lanes, from the loops' own (None if a loop has none).
fn nonlinear_lanes(loops: &[ClosedLoop]) -> Option<NonlinearLanes> {
    let obs: Vec<&NonlinearObserver> = loops
        .iter()
        .filter_map(|cl| match cl.estimator() {
            Some(Estimator::Nonlinear(o)) => Some(o),
            _ => None,
        })
        .collect();
    (obs.len() == loops.len()).then(|| NonlinearLanes::new(&obs))
}

/// What the blocks of a pack hold per lane, structure of arrays: their numbers (read once from
/// the loops) and their hot state. The rare events (a catch, a completed hold) are handed to
/// the loop's own block, whose state is kept in step for them.
struct Blocks {
    dt: Col,
    steps: [usize; PAD],
    /// The state-feedback gain, and its saturation.
    gain: [Col; 4],
    gain_v_max: Col,
    /// The swing-up law (its numbers in `SwingLaw::to_array` order) and whether it balances.
    law: [Col; SwingLaw::N],
    balancing: [bool; PAD],
    /// The reference generator: running, its current waypoint (turn offset included) and
    /// index, held time, filter output, decay, hold limit and tolerances.
    running: [bool; PAD],
    waypoint: Col,
    index: Col,
    held: Col,
    filtered: Col,
    decay: Col,
    hold_limit: Col,
    tol: [Col; 3],
    /// The motor's saturation (+-V_max with `plant.saturate`, else +-inf: the same bits).
    u_lim: Col,
    /// The lanes whose reference finished.
    finished: u32,
    /// Any pulses in the pack.
    pulses: bool,
    /// Estimator steps with a recoverable problem.
    warnings: [u64; PAD],
}

impl Blocks {
    fn new(loops: &mut [ClosedLoop]) -> Self {
        let z = [0.0; PAD];
        let mut b = Self {
            dt: z,
            steps: [0; PAD],
            gain: [z; 4],
            gain_v_max: z,
            law: [z; SwingLaw::N],
            balancing: [false; PAD],
            running: [false; PAD],
            waypoint: z,
            index: z,
            held: z,
            filtered: z,
            decay: z,
            hold_limit: z,
            tol: [z; 3],
            u_lim: [f64::INFINITY; PAD],
            finished: 0,
            pulses: false,
            warnings: [0; PAD],
        };
        for (j, cl) in loops.iter_mut().enumerate() {
            let c = &cl.config;
            let dt = c.dt;
            b.dt[j] = dt;
            b.steps[j] = c.steps();
            b.pulses |= !c.pulses.is_empty();
            if c.plant.saturate {
                b.u_lim[j] = cl.plant().model.params().V_max;
            }
            let rc = &c.reference;
            b.hold_limit[j] = hold_limit(rc.hold_time, dt);
            b.tol[0][j] = rc.position_tol;
            b.tol[1][j] = rc.alpha_tol;
            b.tol[2][j] = rc.speed_tol;
            let swing = c.swing_up.enabled;
            let (fb, sw) = cl.laws();
            if let Some(fb) = fb {
                for (g, k) in b.gain.iter_mut().zip(fb.k) {
                    g[j] = k;
                }
                b.gain_v_max[j] = fb.v_max;
            }
            if let Some(sw) = sw {
                for (c, v) in b.law.iter_mut().zip(sw.law.to_array()) {
                    c[j] = v;
                }
            }
            let reference = cl.reference_mut();
            b.decay[j] = reference.decay(dt);
            b.running[j] = !swing;
            b.pull(j, reference);
        }
        b
    }

    /// Lane j's swing-up law.
    #[inline(always)]
    fn law(&self, j: usize) -> SwingLaw {
        let mut v = [0.0; SwingLaw::N];
        for (x, c) in v.iter_mut().zip(&self.law) {
            *x = c[j];
        }
        SwingLaw::from_array(&v)
    }

    /// Lane j's reference state from its generator (after a reset or a rare event).
    fn pull(&mut self, j: usize, g: &ReferenceGenerator) {
        let [index, held, filtered, _, _] = g.save();
        self.index[j] = index;
        self.held[j] = held;
        self.filtered[j] = filtered;
        self.waypoint[j] = g.output().waypoint;
    }

    /// Lane j's hot reference state into its generator (before a rare event).
    fn push(&self, j: usize, g: &mut ReferenceGenerator) {
        let mut s = g.save();
        s[1] = self.held[j];
        s[2] = self.filtered[j];
        g.load(&s);
    }
}

/// The record columns of a tick, one value per lane each.
type Rows = [Col; NCOL];

/// The whole run of a pack on lanes `L` (see the module docs). Allocates nothing per tick.
#[inline(always)]
fn run_lanes<L: Lane>(
    loops: &mut [ClosedLoop],
    sums: &mut SummarizerLanes,
    outs: &mut [LoopResult],
    kind: PackKind,
) {
    let n = loops.len();
    let w = L::W;
    let z = [0.0; PAD];
    // Padding lanes repeat lane 0's constants and state (finite arithmetic, never read).
    let (mut kc, mut h, mut x) = ([z; 8], [z; 3], [z; 4]);
    let mut refused: [Option<StepError>; PAD] = std::array::from_fn(|_| None);
    let mut alive = 0u32;
    for j in 0..w {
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
            if let Err(e) = cl.reset() {
                outs[j].error = Some(format!("plant reset: {e}"));
            } else if cl.config.steps() > 0 {
                alive |= 1 << j;
            }
        }
    }
    let mut b = Blocks::new(&mut loops[..n]);
    let mut sensors = {
        let refs: Vec<&Sensor> = loops.iter().map(|cl| cl.sensor()).collect();
        SensorLanes::new(&refs)
    };
    let k = ModelConstants::from_array(L::load_columns(&kc));
    let hs = StepSizes {
        full: L::load(&h[0]),
        half: L::load(&h[1]),
        sixth: L::load(&h[2]),
    };
    let mut linear = (kind.estimator == EstimatorKind::Linear).then(|| LinearLanes::new(loops));
    let mut nonlinear = (kind.estimator == EstimatorKind::Nonlinear)
        .then(|| nonlinear_lanes(loops))
        .flatten();
    let per_lane_estimator = !matches!(kind.estimator, EstimatorKind::None | EstimatorKind::Linear)
        && nonlinear.is_none();
    let mut r: Rows = [[f64::NAN; PAD]; NCOL];
    let (mut y, mut seen, mut u) = ([z; 2], [z; 4], z);
    let mut refused_mask = 0u32;
    for (j, e) in refused.iter().enumerate() {
        refused_mask |= u32::from(e.is_some()) << j;
    }
    let mut tick = 0usize;
    while alive != 0 {
        for j in 0..w {
            r[col::T][j] = tick as f64 * b.dt[j];
        }
        // Step 1: measure.
        by_width!(L::W, sensors.measure(&x[0], &x[1], alive, &mut y));
        // Step 2: estimate.
        if let Some(lin) = &mut linear {
            let bad = lin.update::<L>(&y, tick == 0, alive);
            for j in set_bits(bad) {
                outs[j].error = Some(estimator_message(r[col::T][j], &EstimatorError::Diverged));
                alive &= !(1 << j);
            }
            for (c, xh) in r[col::X_HAT..col::X_HAT + 4].iter_mut().zip(&lin.x_hat) {
                copy_lanes(c, xh, w);
            }
        } else if let Some(nl) = &mut nonlinear {
            let (bad, failed) = nl.update::<L>(&y, &b.dt, alive);
            for j in set_bits(failed) {
                b.warnings[j] += 1;
            }
            for j in set_bits(bad) {
                outs[j].error = Some(estimator_message(r[col::T][j], &EstimatorError::Diverged));
                alive &= !(1 << j);
            }
            for (c, xh) in r[col::X_HAT..col::X_HAT + 4].iter_mut().zip(nl.estimate()) {
                copy_lanes(c, xh, w);
            }
        } else if per_lane_estimator {
            for j in set_bits(alive) {
                let Some(est) = loops[j].estimator_mut() else {
                    continue;
                };
                match est.update(&[y[0][j], y[1][j]], b.dt[j]) {
                    Ok(()) => {}
                    Err(EstimatorError::Place(_)) => b.warnings[j] += 1,
                    Err(e) => {
                        outs[j].error = Some(estimator_message(r[col::T][j], &e));
                        alive &= !(1 << j);
                        continue;
                    }
                }
                let e = est.estimate();
                for (i, c) in r[col::X_HAT..col::X_HAT + 4].iter_mut().enumerate() {
                    c[j] = e[i];
                }
            }
        }
        // Step 3: what the controller sees.
        match kind.feedback {
            Feedback::TrueState => {
                for (s, c) in seen.iter_mut().zip(&x) {
                    copy_lanes(s, c, w);
                }
            }
            Feedback::Measured => {
                for (s, c) in seen.iter_mut().zip([&y[0], &y[1], &x[2], &x[3]]) {
                    copy_lanes(s, c, w);
                }
            }
            Feedback::Estimate => {
                for (i, s) in seen.iter_mut().enumerate() {
                    copy_lanes(s, &r[col::X_HAT + i], w);
                }
            }
        }
        let mut unseen = 0u32;
        for c in &seen {
            unseen |= L::load(c).out_of_range(f64::MAX);
        }
        for j in set_bits(unseen & alive) {
            let s = State::new(seen[0][j], seen[1][j], seen[2][j], seen[3][j]);
            outs[j].error = Some(unseen_message(r[col::T][j], &s, kind.feedback));
            alive &= !(1 << j);
        }
        // Steps 4 to 6: the switch, the reference, the feedback, the input.
        if kind.controller {
            decide::<L>(&mut b, loops, &seen, &mut r, &mut u, kind.swing_up, alive);
        } else {
            for j in 0..w {
                u[j] = 0.0;
                r[col::MODE][j] = 1.0;
            }
        }
        if b.pulses {
            for j in set_bits(alive) {
                let c = &loops[j].config;
                u[j] += pulse_voltage(&c.pulses, r[col::T][j], c.dt);
            }
        }
        for j in 0..w {
            u[j] = clamp(u[j], -b.u_lim[j], b.u_lim[j]);
            r[col::U][j] = u[j];
        }
        for (c, v) in r[col::X..col::X + 4].iter_mut().zip(&x) {
            copy_lanes(c, v, w);
        }
        copy_lanes(&mut r[col::Y], &y[0], w);
        copy_lanes(&mut r[col::Y + 1], &y[1], w);
        // Step 7: every plant's step in lanes; each lane's row is scored.
        let ul = L::load(&u);
        let next = rk4(&k, L::load_columns(&x), ul, &hs, kind.substeps, &Trig);
        let mut nx = [z; 4];
        let mut failed = ul.out_of_range(f64::MAX) | refused_mask;
        for ((c, v), bound) in nx.iter_mut().zip(next).zip(STATE_BOUNDS) {
            failed |= v.out_of_range(bound);
            v.store(c);
        }
        by_width!(L::W, sums.push(&r, alive));
        for j in set_bits(alive) {
            outs[j].steps = tick + 1;
        }
        for j in set_bits(alive & failed) {
            let nj = [nx[0][j], nx[1][j], nx[2][j], nx[3][j]];
            let e = if !u[j].is_finite() {
                StepError::BadInput(u[j])
            } else if let Some(e) = &refused[j] {
                e.clone()
            } else {
                debug_assert!(out_of_range(&nj).is_some());
                StepError::Diverged
            };
            outs[j].error = Some(plant_message(r[col::T][j], &e));
        }
        alive &= !failed;
        if per_lane_estimator {
            for j in set_bits(alive) {
                if let Some(est) = loops[j].estimator_mut() {
                    est.set_input(u[j]);
                }
            }
        }
        for j in set_bits(alive) {
            if tick + 1 == b.steps[j] {
                alive &= !(1 << j);
            }
        }
        if let Some(lin) = &mut linear {
            copy_lanes(&mut lin.u, &u, w);
        }
        if let Some(nl) = &mut nonlinear {
            nl.set_input(&u);
        }
        // The lanes go on from the new states; lanes out of the run restart from a benign
        // state (no fallback trig on huge or NaN angles).
        for (c, v) in x.iter_mut().zip(&nx) {
            for j in 0..w {
                c[j] = if alive & (1 << j) != 0 { v[j] } else { 0.0 };
            }
        }
        tick += 1;
    }
    for (j, (cl, out)) in loops.iter().zip(outs.iter_mut()).enumerate() {
        out.estimator_warnings = b.warnings[j];
        out.reference_finished = cl.reference_finished();
    }
}

/// `wrap_angle` of every lane of `a` (of `-a` with `negate`): the branch-free near path in
/// every lane, the full function only in the lanes (if any) it leaves NaN.
#[inline(always)]
fn wrap_lanes<L: Lane>(a: &Col, negate: bool) -> Col {
    let mut out = [0.0; PAD];
    for j in 0..L::W {
        out[j] = wrap_angle_near(if negate { -a[j] } else { a[j] });
    }
    for j in set_bits(L::load(&out).out_of_range(f64::MAX)) {
        out[j] = wrap_angle(if negate { -a[j] } else { a[j] });
    }
    out
}

/// The first `w` lanes of `src` into `dst` (a pack uses `w` of the `PAD` lanes a column has).
#[inline(always)]
fn copy_lanes(dst: &mut Col, src: &Col, w: usize) {
    dst[..w].copy_from_slice(&src[..w]);
}

/// The lanes whose flag is set, as a bit mask.
#[inline(always)]
fn mask_of(flags: &[bool; PAD], w: usize) -> u32 {
    let mut m = 0u32;
    for (j, f) in flags.iter().enumerate().take(w) {
        m |= u32::from(*f) << j;
    }
    m
}

/// Tick steps 4 to 6 of the alive lanes (`ClosedLoop::decide`'s, lane by lane): the swing-up
/// switch (a first catch starts the reference near the arm angle), the reference, the state
/// feedback and the swing-up law; writes u (before the pulses and the motor's saturation)
/// and the record's reference and mode columns.
#[inline(always)]
fn decide<L: Lane>(
    b: &mut Blocks,
    loops: &mut [ClosedLoop],
    seen: &[Col; 4],
    r: &mut Rows,
    u: &mut Col,
    swing: bool,
    alive: u32,
) {
    let w = L::W;
    let alpha = wrap_lanes::<L>(&seen[1], false);
    let alpha_error = wrap_lanes::<L>(&seen[1], true);
    let mut cos = [0.0; PAD];
    let mut flag = [false; PAD];
    if swing {
        let (_, c) = sin_cos_lanes(L::load(&seen[1]));
        c.store(&mut cos);
        for j in 0..w {
            let law = b.law(j);
            let (was, a) = (b.balancing[j], alpha[j].abs());
            let now = law.balancing_next(was, a, seen[2][j], seen[3][j], cos[j]);
            b.balancing[j] = now;
            flag[j] = now & !b.running[j];
            r[col::MODE][j] = select_unpredictable(now, 1.0, 0.0);
        }
        // The first catch: the reference starts from the arm angle of that moment.
        for j in set_bits(mask_of(&flag, w) & alive) {
            b.running[j] = true;
            let g = loops[j].reference_mut();
            g.reset_near(seen[0][j]);
            b.pull(j, g);
        }
    } else {
        r[col::MODE][..w].fill(1.0);
    }
    for j in 0..w {
        let s = State::new(seen[0][j], seen[1][j], seen[2][j], seen[3][j]);
        let (wp, running) = (b.waypoint[j], b.running[j]);
        let tol = [b.tol[0][j], b.tol[1][j], b.tol[2][j]];
        let at = arrived(&s, alpha[j], wp, tol);
        let theta_ref = select_unpredictable(running, b.filtered[j], s[0]);
        r[col::THETA_REF][j] = theta_ref;
        r[col::WAYPOINT][j] = select_unpredictable(running, b.index[j], f64::NAN);
        r[col::WAYPOINT_THETA][j] = select_unpredictable(running, wp, f64::NAN);
        let held = held_next(b.held[j], at, b.dt[j]);
        let filtered = filtered_next(b.filtered[j], wp, b.decay[j]);
        b.held[j] = select_unpredictable(running, held, b.held[j]);
        b.filtered[j] = select_unpredictable(running, filtered, b.filtered[j]);
        flag[j] = running & (held >= b.hold_limit[j]);
        let fb = StateFeedback {
            k: [b.gain[0][j], b.gain[1][j], b.gain[2][j], b.gain[3][j]],
            v_max: b.gain_v_max[j],
        };
        let v = fb.saturate(fb.raw_wrapped(theta_ref, s[0], alpha_error[j], s[2], s[3]));
        u[j] = if swing {
            b.law(j).output(b.balancing[j], s[2], s[3], cos[j], v)
        } else {
            v
        };
    }
    // A completed hold: the generator moves on (or finishes); its filter output stays ours.
    for j in set_bits(mask_of(&flag, w) & alive & !b.finished) {
        let g = loops[j].reference_mut();
        b.push(j, g);
        g.advance();
        let filtered = b.filtered[j];
        b.pull(j, g);
        b.filtered[j] = filtered;
        // Finished at the last waypoint, a completed hold changes nothing more.
        b.finished |= u32::from(g.output().finished) << j;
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
    use crate::sim::metrics::Summarizer;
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
            let mut sums = SummarizerLanes::default();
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
        // Tracking with short holds: every waypoint is reached and the reference finishes
        // (held on after the last), with noise and a swing-up's catch near another turn.
        let mut track = LoopConfig {
            duration: 9.0,
            ..LoopConfig::default()
        };
        track.reference.hold_time = 0.2;
        track.reference.position_tol = 8f64.to_radians();
        track.reference.speed_tol = 1.0;
        track.sensor.noise_std = [1e-3, 1e-3];
        cases.push((m, m, track.clone()));
        track.swing_up.enabled = true;
        track.duration = 12.0;
        track.plant.x0 = State::new(4.0 * PI, PI - 0.4, 0.0, 0.0);
        cases.push((m, m, track));
        let want = scalar(&cases);
        assert!(want[5].reference_finished, "{:?}", want[5]);
        assert_eq!(want[5].waypoints_reached, Some(4), "{:?}", want[5]);
        assert_eq!(want[6].caught, Some(true), "{:?}", want[6]);
        assert!(want[6].waypoints_reached >= Some(1), "{:?}", want[6]);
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
