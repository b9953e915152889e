//! The [`Summarizer`]s of a pack of cases updated together, lane-wise: [`SummarizerLanes`]
//! holds each lane's hot accumulators as arrays over the lanes and updates them in plain loops
//! over `W` lanes with selects, so they vectorize inside the lane loop's instruction-set
//! functions. Every lane scores exactly as its own [`Summarizer`] would, bit for bit.
//!
//! The rules come from `sim::metrics` (its row rules, a first catch, a segment's opening, a
//! run's reset and finish), not restated here: a lane's configuration and its waypoints'
//! accumulators live in a scalar [`Summarizer`] per lane; the hot state is loaded from it at
//! reset and stored back into (a copy of) it at finish. Rare events take a per-lane scalar path
//! found by a lane-wise test: a first catch, a waypoint's segment opening (only the open
//! segment is in lanes), an angle that needs `wrap_angle`'s general path (far from one turn,
//! or not finite), a re-entry into a settling band, a row naming no waypoint once one is
//! open, and a change of the lanes pushed (a lane left out keeps its state in its
//! [`Summarizer`]). So the hot loops mostly write every lane: a select keeping some lanes'
//! values would be compiled to a masked store, slow on some processors.

use crate::plant::model::{wrap_angle, wrap_angle_near};
use crate::sim::closed_loop::{col, LoopConfig, LoopResult, NCOL};
use crate::sim::metrics::{
    abs_alpha, has_converged, in_band, in_rms_window, is_balance_mode, is_catch, is_lost,
    is_upright, max_nan, names_waypoint, Basis, Settle, Summarizer, Summary, WaypointAcc,
};
use crate::simd::PAD;

/// Bit `j` in lane `j` (a lane's bit of a mask, lane-wise).
const BIT: [u32; PAD] = {
    let mut b = [0; PAD];
    let mut j = 0;
    while j < PAD {
        b[j] = 1 << j;
        j += 1;
    }
    b
};

/// `a` where `c`, `b` elsewhere: a select over lanes (a branch would get the work of one
/// side, then be predicated: masked loads and stores).
#[inline(always)]
fn sel<T>(c: bool, a: T, b: T) -> T {
    std::hint::select_unpredictable(c, a, b)
}

/// A flag per lane, held in 64 bits like the lanes' numbers: LLVM vectorizes a loop over
/// the lanes only if it can tell the accesses to their arrays apart, and it cannot between
/// arrays in one struct whose elements differ in size.
#[derive(Debug, Clone, Copy, Default)]
struct Flags([u64; PAD]);

impl Flags {
    #[inline(always)]
    fn get(&self, j: usize) -> bool {
        self.0[j] != 0
    }

    #[inline(always)]
    fn set(&mut self, j: usize, v: bool) {
        self.0[j] = v.into();
    }

    #[inline(always)]
    fn or(&mut self, j: usize, v: bool) {
        self.0[j] |= u64::from(v);
    }

    #[inline(always)]
    fn and(&mut self, j: usize, v: bool) {
        self.0[j] &= u64::from(v);
    }
}

/// A [`Settle`] per lane.
#[derive(Debug, Clone, Default)]
struct SettleLanes {
    any_out: Flags,
    last_out: Flags,
    t_after: [f64; PAD],
}

impl SettleLanes {
    #[inline(always)]
    fn get(&self, j: usize) -> Settle {
        Settle {
            any_out: self.any_out.get(j),
            last_out: self.last_out.get(j),
            t_after: self.t_after[j],
        }
    }

    #[inline(always)]
    fn set(&mut self, j: usize, s: Settle) {
        self.any_out.set(j, s.any_out);
        self.last_out.set(j, s.last_out);
        self.t_after[j] = s.t_after;
    }

    /// Lane `j`'s sample where `on`, but its time after the excursion: that is `t_after` if
    /// this returns true (a re-entry, rare: see [`SummarizerLanes::push`]).
    #[inline(always)]
    fn push(&mut self, j: usize, on: bool, inside: bool, t: f64, t_after: &mut f64) -> bool {
        let s = self.get(j);
        let n = s.pushed(inside, t);
        self.any_out.set(j, sel(on, n.any_out, s.any_out));
        self.last_out.set(j, sel(on, n.last_out, s.last_out));
        *t_after = n.t_after;
        on & s.reenters(inside)
    }
}

/// The [`Summarizer`]s of a pack of up to [`PAD`] cases, updated lane-wise (see the module
/// docs). Reuse it across packs (`reset`): its buffers keep their capacity, and `push`
/// allocates nothing.
#[derive(Debug, Clone, Default)]
pub struct SummarizerLanes {
    /// Per lane: its configuration and its waypoints' accumulators but the open segment's;
    /// all of its state while it is not live.
    cold: Vec<Summarizer>,
    /// The lanes whose state is in the arrays below (those of the last push).
    live: u32,
    swing: Flags,
    estimator: Flags,
    /// The number of waypoints scored (0 without a controller).
    n_waypoints: [f64; PAD],
    k: [usize; PAD],
    max_abs_u: [f64; PAD],
    /// The previous row's mode, kept without a swing-up too (then never read).
    prev_mode: [f64; PAD],
    caught: Flags,
    catch_time: [f64; PAD],
    catches: [u64; PAD],
    lost: Flags,
    balancing: Flags,
    balance_rows: [usize; PAD],
    max_abs_alpha: [f64; PAD],
    max_abs_u_balance: [f64; PAD],
    upright: Flags,
    /// The open segment's waypoint (NaN: none), the previous target, and the segment's
    /// accumulators.
    current: [f64; PAD],
    prev_target: [f64; PAD],
    step: [f64; PAD],
    sign: [f64; PAD],
    max_signed_err: [f64; PAD],
    settle: SettleLanes,
    err_sq: [[f64; PAD]; 4],
    err_n: [usize; PAD],
    converged: SettleLanes,
    last_state: [[f64; PAD]; 4],
}

impl SummarizerLanes {
    /// Ready for a new pack, lane `j` scoring a run of `configs[j]` (at most [`PAD`]).
    pub fn reset(&mut self, configs: &[&LoopConfig], basis: Basis) {
        assert!(configs.len() <= PAD, "at most {PAD} lanes");
        self.cold.resize_with(configs.len(), Summarizer::default);
        for (j, c) in configs.iter().enumerate() {
            let mut s = std::mem::take(&mut self.cold[j]);
            s.reset(c, basis);
            self.load(j, &s);
            self.cold[j] = s;
        }
        // Lanes beyond the pack score nothing (their bits are never set).
        for j in configs.len()..PAD {
            self.load(j, &Summarizer::default());
        }
        self.live = (1u64 << configs.len()).wrapping_sub(1) as u32;
    }

    /// The lanes of the pack.
    pub fn len(&self) -> usize {
        self.cold.len()
    }

    pub fn is_empty(&self) -> bool {
        self.cold.is_empty()
    }

    /// One record row for every lane `j < W` whose bit is set in `lanes`: exactly
    /// [`Summarizer::push`] of `[rows[0][j], ..., rows[NCOL - 1][j]]` (column-major rows).
    #[inline(always)]
    pub fn push<const W: usize>(&mut self, rows: &[[f64; PAD]; NCOL], lanes: u32) {
        const { assert!(W <= PAD) };
        debug_assert!(
            u64::from(lanes) >> self.len() == 0,
            "a lane beyond the pack"
        );
        debug_assert!(self.len() <= W, "a pack wider than the lanes");
        // Lanes left out of a push keep their state in `cold`, so the loops below update
        // every lane, those with garbage (a select keeping an off lane's value would be a
        // masked store, slow).
        if lanes != self.live {
            self.relive(lanes);
        }
        let (x, x_hat, t) = (
            &rows[col::X..col::X + 4],
            &rows[col::X_HAT..],
            &rows[col::T],
        );
        // The wrapped angle and the estimate's errors (alpha's wrapped) on the fast path, and
        // whether a lane needs the per-lane path: an angle for wrap_angle's general path, a
        // first catch, or a segment opening.
        let mut alpha = [0.0; W];
        let mut err = [[0.0; W]; 4];
        let mut rare = false;
        for j in 0..W {
            let on = lanes & BIT[j] != 0;
            let a = x[1][j];
            alpha[j] = wrap_angle_near(a);
            err[0][j] = x[0][j] - x_hat[0][j];
            err[1][j] = wrap_angle_near(a - x_hat[1][j]);
            err[2][j] = x[2][j] - x_hat[2][j];
            err[3][j] = x[3][j] - x_hat[3][j];
            let far =
                (alpha[j].is_nan() & a.is_finite()) | (self.estimator.get(j) & err[1][j].is_nan());
            let catch =
                self.swing.get(j) & is_balance_mode(rows[col::MODE][j]) & !self.caught.get(j);
            let idx = rows[col::WAYPOINT][j];
            let names = names_waypoint(idx, self.n_waypoints[j]);
            let opens = names & (idx != self.current[j]);
            // A row naming no waypoint while a segment is open keeps the previous target.
            let keeps = !names & !self.current[j].is_nan();
            rare |= on & (far | catch | opens | keeps);
        }
        let mut kept = [0.0; W];
        let keeps = if rare {
            self.rare_lanes::<W>(rows, lanes, &mut alpha, &mut err[1], &mut kept)
        } else {
            0
        };
        // NaN stays NaN and -inf leaves any other value as it is: a max left unchanged.
        let none = f64::NEG_INFINITY;
        let mut rms = [false; W];
        // Re-entries into a band (rare) set the time after the excursion below, from here:
        // a select keeping every other lane's value would be a masked store, slow.
        let (mut settle_after, mut converged_after) = ([0.0; W], [0.0; W]);
        let (mut settles, mut converges) = ([false; W], [false; W]);
        let mut reentry = false;
        for j in 0..W {
            let on = lanes & BIT[j] != 0;
            let u_abs = rows[col::U][j].abs();
            self.max_abs_u[j] = max_nan(self.max_abs_u[j], u_abs);
            let alpha_abs = abs_alpha(x[1][j], alpha[j]);
            // The swing-up: catches and losses (a first catch took the per-lane path).
            let swing = self.swing.get(j);
            let mode = rows[col::MODE][j];
            self.catches[j] += u64::from(swing & is_catch(self.k[j], mode, self.prev_mode[j]));
            self.lost
                .or(j, swing & self.caught.get(j) & is_lost(mode, alpha_abs));
            self.prev_mode[j] = mode;
            // The balancing phase.
            let bal = self.balancing.get(j);
            self.balance_rows[j] += usize::from(bal);
            self.max_abs_alpha[j] = max_nan(self.max_abs_alpha[j], sel(bal, alpha_abs, none));
            self.max_abs_u_balance[j] = max_nan(self.max_abs_u_balance[j], sel(bal, u_abs, none));
            self.upright.and(j, !bal | is_upright(alpha_abs));
            // The open waypoint segment (a row naming a waypoint has opened its segment).
            let wp = names_waypoint(rows[col::WAYPOINT][j], self.n_waypoints[j]);
            let target = rows[col::WAYPOINT_THETA][j];
            let e = x[0][j] - target;
            // Rows naming no waypoint: before the first segment opens the previous target is
            // not read, after it the lanes in `keeps` get theirs back below.
            self.prev_target[j] = target;
            let signed = sel(wp, self.sign[j] * e, none);
            self.max_signed_err[j] = max_nan(self.max_signed_err[j], signed);
            let inside = in_band(e, self.step[j]);
            settles[j] = on & self.settle.push(j, wp, inside, t[j], &mut settle_after[j]);
            // The estimator.
            let est = self.estimator.get(j);
            rms[j] = est & in_rms_window(t[j]);
            self.err_n[j] += usize::from(rms[j]);
            let inside = has_converged(err[0][j], err[1][j]);
            converges[j] = on
                & self
                    .converged
                    .push(j, est, inside, t[j], &mut converged_after[j]);
            reentry |= settles[j] | converges[j];
            self.k[j] += 1;
        }
        if reentry | (keeps != 0) {
            for j in 0..W {
                if settles[j] {
                    self.settle.t_after[j] = settle_after[j];
                }
                if converges[j] {
                    self.converged.t_after[j] = converged_after[j];
                }
                if keeps & BIT[j] != 0 {
                    self.prev_target[j] = kept[j];
                }
            }
        }
        // Per column, so that no inner loop has a condition fixed within it (LLVM would split
        // the loop over lanes on it). The sums are never -0, so adding +0 leaves them as they
        // are.
        for (acc, e) in self.err_sq.iter_mut().zip(&err) {
            for j in 0..W {
                acc[j] += sel(rms[j], e[j] * e[j], 0.0);
            }
        }
        for (s, xc) in self.last_state.iter_mut().zip(x) {
            s[..W].copy_from_slice(&xc[..W]);
        }
    }

    /// The lanes pushed from now on are `lanes`: the others' state into `cold`, and back.
    #[cold]
    #[inline(never)]
    fn relive(&mut self, lanes: u32) {
        for j in 0..self.len() {
            let (was, is) = (self.live >> j & 1 != 0, lanes >> j & 1 != 0);
            if was != is {
                let mut s = std::mem::take(&mut self.cold[j]);
                if was {
                    self.store(j, &mut s);
                } else {
                    self.load(j, &s);
                }
                self.cold[j] = s;
            }
        }
        self.live = lanes;
    }

    /// The per-lane path of [`Self::push`]: the angles the fast wrap left NaN, first catches,
    /// the segments this row opens, and the lanes whose previous target this row keeps (into
    /// `kept`; the mask of them is returned).
    #[cold]
    #[inline(never)]
    fn rare_lanes<const W: usize>(
        &mut self,
        rows: &[[f64; PAD]; NCOL],
        lanes: u32,
        alpha: &mut [f64; W],
        e_alpha: &mut [f64; W],
        kept: &mut [f64; W],
    ) -> u32 {
        let mut keeps = 0;
        for j in (0..W).filter(|&j| lanes & BIT[j] != 0) {
            let a = rows[col::X + 1][j];
            if alpha[j].is_nan() {
                alpha[j] = wrap_angle(a);
            }
            if e_alpha[j].is_nan() {
                e_alpha[j] = wrap_angle(a - rows[col::X_HAT + 1][j]);
            }
            let t = rows[col::T][j];
            if self.swing.get(j) && is_balance_mode(rows[col::MODE][j]) && !self.caught.get(j) {
                let mut s = std::mem::take(&mut self.cold[j]);
                self.store(j, &mut s);
                s.first_catch(t);
                self.load(j, &s);
                self.cold[j] = s;
            }
            let idx = rows[col::WAYPOINT][j];
            if !names_waypoint(idx, self.n_waypoints[j]) {
                if !self.current[j].is_nan() {
                    kept[j] = self.prev_target[j];
                    keeps |= BIT[j];
                }
            } else if idx != self.current[j] {
                let mut s = std::mem::take(&mut self.cold[j]);
                self.store_segment(j, &mut s);
                let (theta, target) = (rows[col::X][j], rows[col::WAYPOINT_THETA][j]);
                s.open_segment(idx as usize, self.k[j], t, theta, target);
                self.load_segment(j, &s);
                self.cold[j] = s;
            }
        }
        keeps
    }

    /// What lane `j`'s [`Summarizer::finish`] returns.
    pub fn finish(&self, j: usize, result: &LoopResult) -> Summary {
        if self.live & BIT[j] == 0 {
            return self.cold[j].finish(result);
        }
        let mut s = self.cold[j].clone();
        self.store(j, &mut s);
        s.finish(result)
    }

    /// Lane `j`'s state from `s`.
    fn load(&mut self, j: usize, s: &Summarizer) {
        self.swing.set(j, s.swing);
        self.estimator.set(j, s.estimator);
        self.n_waypoints[j] = s.acc.len() as f64;
        self.k[j] = s.k;
        self.max_abs_u[j] = s.max_abs_u;
        self.prev_mode[j] = s.prev_mode;
        self.caught.set(j, s.catch_time.is_some());
        self.catch_time[j] = s.catch_time.unwrap_or(f64::NAN);
        self.catches[j] = s.catches;
        self.lost.set(j, s.lost);
        self.balancing.set(j, s.balancing);
        self.balance_rows[j] = s.balance_rows;
        self.max_abs_alpha[j] = s.max_abs_alpha;
        self.max_abs_u_balance[j] = s.max_abs_u_balance;
        self.upright.set(j, s.upright);
        self.load_segment(j, s);
        for c in 0..4 {
            self.err_sq[c][j] = s.err_sq[c];
            self.last_state[c][j] = s.last_state[c];
        }
        self.err_n[j] = s.err_n;
        self.converged.set(j, s.converged);
    }

    /// Lane `j`'s state into `s` (whose configuration it was loaded from).
    fn store(&self, j: usize, s: &mut Summarizer) {
        s.k = self.k[j];
        s.max_abs_u = self.max_abs_u[j];
        s.prev_mode = self.prev_mode[j];
        s.catch_time = self.caught.get(j).then_some(self.catch_time[j]);
        s.catches = self.catches[j];
        s.lost = self.lost.get(j);
        s.balancing = self.balancing.get(j);
        s.balance_rows = self.balance_rows[j];
        s.max_abs_alpha = self.max_abs_alpha[j];
        s.max_abs_u_balance = self.max_abs_u_balance[j];
        s.upright = self.upright.get(j);
        self.store_segment(j, s);
        for c in 0..4 {
            s.err_sq[c] = self.err_sq[c][j];
            s.last_state[c] = self.last_state[c][j];
        }
        s.err_n = self.err_n[j];
        s.converged = self.converged.get(j);
    }

    /// Lane `j`'s open segment from `s`.
    fn load_segment(&mut self, j: usize, s: &Summarizer) {
        let w = s
            .current
            .map_or_else(WaypointAcc::default, |i| s.acc[i].clone());
        self.current[j] = s.current.map_or(f64::NAN, |i| i as f64);
        self.prev_target[j] = s.prev_target;
        self.step[j] = w.step;
        self.sign[j] = w.sign;
        self.max_signed_err[j] = w.max_signed_err;
        self.settle.set(j, w.settle);
    }

    /// Lane `j`'s open segment into `s` (the segment's step and sign never change once open).
    fn store_segment(&self, j: usize, s: &mut Summarizer) {
        s.prev_target = self.prev_target[j];
        if let Some(i) = s.current {
            s.acc[i].max_signed_err = self.max_signed_err[j];
            s.acc[i].settle = self.settle.get(j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::estimator::EstimatorKind;
    use crate::plant::model::{Pendulum, State};
    use crate::rng::Rng;
    use crate::sim::closed_loop::{ClosedLoop, Feedback};
    use std::f64::consts::{PI, TAU};

    type Rows = [[f64; PAD]; NCOL];
    type Push = fn(&mut SummarizerLanes, &Rows, u32);

    fn push_w<const W: usize>(s: &mut SummarizerLanes, rows: &Rows, lanes: u32) {
        s.push::<W>(rows, lanes);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn avx2_w<const W: usize>(s: &mut SummarizerLanes, rows: &Rows, lanes: u32) {
        s.push::<W>(rows, lanes);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn avx512_w<const W: usize>(s: &mut SummarizerLanes, rows: &Rows, lanes: u32) {
        s.push::<W>(rows, lanes);
    }

    #[cfg(target_arch = "x86_64")]
    fn push_avx2<const W: usize>(s: &mut SummarizerLanes, rows: &Rows, lanes: u32) {
        // Safety: only listed (`pushes`) where the CPU has AVX2.
        unsafe { avx2_w::<W>(s, rows, lanes) }
    }

    #[cfg(target_arch = "x86_64")]
    fn push_avx512<const W: usize>(s: &mut SummarizerLanes, rows: &Rows, lanes: u32) {
        // Safety: only listed (`pushes`) where the CPU has AVX-512F.
        unsafe { avx512_w::<W>(s, rows, lanes) }
    }

    /// Every lane width that holds `n` lanes, portable and (where the CPU has them) inside
    /// the instruction sets' functions, as the lane loop calls it.
    fn pushes(n: usize) -> Vec<(&'static str, Push)> {
        let mut v: Vec<(&'static str, Push)> = vec![("W=32", push_w::<PAD>)];
        if n <= 4 {
            v.push(("W=4", push_w::<4>));
        }
        if n <= 8 {
            v.push(("W=8", push_w::<8>));
        }
        #[cfg(target_arch = "x86_64")]
        {
            if is_x86_feature_detected!("avx2") {
                v.push(("avx2 W=32", push_avx2::<PAD>));
                if n <= 8 {
                    v.push(("avx2 W=8", push_avx2::<8>));
                }
            }
            if is_x86_feature_detected!("avx512f") {
                v.push(("avx512 W=32", push_avx512::<PAD>));
                if n <= 24 {
                    v.push(("avx512 W=24", push_avx512::<24>));
                }
            }
        }
        v
    }

    /// Rows of a pack, one per tick (column-major), with the lanes pushed at each tick.
    struct Stream {
        rows: Vec<Rows>,
        masks: Vec<u32>,
    }

    fn scalar(
        configs: &[LoopConfig],
        basis: Basis,
        st: &Stream,
        res: &[LoopResult],
    ) -> Vec<String> {
        let mut s = Summarizer::default();
        (0..configs.len())
            .map(|j| {
                s.reset(&configs[j], basis);
                for (rows, m) in st.rows.iter().zip(&st.masks) {
                    if m & (1 << j) != 0 {
                        s.push(&std::array::from_fn(|c| rows[c][j]));
                    }
                }
                format!("{:?}", s.finish(&res[j]))
            })
            .collect()
    }

    fn lanes(
        s: &mut SummarizerLanes,
        push: Push,
        configs: &[LoopConfig],
        basis: Basis,
        st: &Stream,
        res: &[LoopResult],
    ) -> Vec<String> {
        let refs: Vec<&LoopConfig> = configs.iter().collect();
        s.reset(&refs, basis);
        for (rows, &m) in st.rows.iter().zip(&st.masks) {
            push(s, rows, m);
        }
        // Debug of f64 is exact (shortest round-trip), so equal strings mean equal bits.
        (0..configs.len())
            .map(|j| format!("{:?}", s.finish(j, &res[j])))
            .collect()
    }

    fn check(
        s: &mut SummarizerLanes,
        what: &str,
        configs: &[LoopConfig],
        st: &Stream,
        res: &[LoopResult],
    ) {
        for basis in [Basis::TrueState, Basis::MeasuredAngles] {
            let want = scalar(configs, basis, st, res);
            for (name, push) in pushes(configs.len()) {
                let got = lanes(s, push, configs, basis, st, res);
                for (j, (g, w)) in got.iter().zip(&want).enumerate() {
                    assert_eq!(
                        g,
                        w,
                        "{what}: {} lanes, lane {j}, {name}, {basis:?}",
                        configs.len()
                    );
                }
            }
        }
    }

    const SPECIAL: [f64; 12] = [
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        0.0,
        -0.0,
        1e300,
        -1e300,
        40.0,
        -40.0,
        PI,
        -PI,
        3.0 * PI,
    ];

    fn random_config(rng: &mut Rng) -> LoopConfig {
        let mut c = LoopConfig::default();
        c.controller.enabled = rng.uniform() < 0.85;
        c.swing_up.enabled = rng.uniform() < 0.5;
        if rng.uniform() < 0.5 {
            c.estimator.kind = EstimatorKind::Linear;
        }
        let n = (rng.uniform() * 6.0) as usize;
        c.reference.waypoints = (0..n).map(|_| (rng.uniform() - 0.5) * 3.0).collect();
        c
    }

    /// A random record of `n` lanes: waypoints that advance, go back and are invalid, modes
    /// that flip, exact hits (signed zeros), angles far from one turn, NaN and infinities in
    /// every column; lanes that end early and lanes skipped at random ticks.
    fn random_stream(rng: &mut Rng, n: usize, ticks: usize) -> Stream {
        let mut u = |a: f64, b: f64| a + (b - a) * rng.uniform();
        let mut rows = vec![[[0.0; PAD]; NCOL]; ticks];
        let mut masks = vec![0u32; ticks];
        for j in 0..PAD {
            let live = j < n;
            let end = if u(0.0, 1.0) < 0.3 {
                u(0.0, ticks as f64) as usize
            } else {
                ticks
            };
            let skips = u(0.0, 1.0) < 0.3;
            let targets: Vec<f64> = (0..6).map(|_| u(-3.0, 3.0)).collect();
            let start = u(0.0, 30.0) as usize;
            let (mut wp, mut mode) = (0i64, if u(0.0, 1.0) < 0.5 { 0.0 } else { 1.0 });
            let (mut theta, mut alpha) = (u(-1.0, 1.0), u(-4.0, 4.0));
            for (k, r) in rows.iter_mut().enumerate() {
                let mut row = [0.0; NCOL];
                // A rare value in any column.
                let v = |x: f64, u: &mut dyn FnMut(f64, f64) -> f64| {
                    if u(0.0, 1.0) < 0.02 {
                        SPECIAL[u(0.0, SPECIAL.len() as f64) as usize]
                    } else {
                        x
                    }
                };
                row[col::T] = v(k as f64 * 0.01, &mut u);
                if u(0.0, 1.0) < 0.03 {
                    wp += 1;
                } else if u(0.0, 1.0) < 0.01 {
                    wp -= 1;
                }
                let idx = if k < start {
                    f64::NAN
                } else if u(0.0, 1.0) < 0.02 {
                    [1.5, -1.0, 99.0, 2.0f64.powi(60), -0.0][u(0.0, 5.0) as usize]
                } else {
                    wp.clamp(0, 5) as f64
                };
                row[col::WAYPOINT] = v(idx, &mut u);
                let target = targets[wp.clamp(0, 5) as usize] + TAU * u(-1.0, 2.0).floor();
                row[col::WAYPOINT_THETA] = v(target, &mut u);
                theta += 0.2 * (target - theta) + u(-0.05, 0.05);
                if u(0.0, 1.0) < 0.05 {
                    theta = target;
                }
                row[col::X] = v(theta, &mut u);
                alpha = if u(0.0, 1.0) < 0.1 {
                    u(-8.0, 8.0)
                } else {
                    alpha + u(-0.1, 0.1)
                };
                row[col::X + 1] = v(alpha, &mut u);
                row[col::X + 2] = v(u(-5.0, 5.0), &mut u);
                row[col::X + 3] = v(u(-20.0, 20.0), &mut u);
                row[col::U] = v(
                    if u(0.0, 1.0) < 0.05 {
                        6.0
                    } else {
                        u(-8.0, 8.0)
                    },
                    &mut u,
                );
                for c in 0..4 {
                    let e = match u(0.0, 10.0) as usize {
                        0 => 0.0,
                        1 => 0.1,
                        2 if c == 1 => TAU,
                        _ => u(-2e-3, 2e-3),
                    };
                    row[col::X_HAT + c] = v(row[col::X + c] + e, &mut u);
                }
                row[col::THETA_REF] = v(target, &mut u);
                row[col::Y] = v(theta, &mut u);
                row[col::Y + 1] = v(alpha, &mut u);
                if u(0.0, 1.0) < 0.05 {
                    mode = 1.0 - mode;
                }
                row[col::MODE] = if u(0.0, 1.0) < 0.02 {
                    [0.5, 2.0, f64::NAN][u(0.0, 3.0) as usize]
                } else {
                    mode
                };
                let on = live && k < end && !(skips && u(0.0, 1.0) < 0.2);
                for c in 0..NCOL {
                    // Lanes off this tick hold garbage that must not count.
                    r[c][j] = if on {
                        row[c]
                    } else {
                        SPECIAL[(k + c) % SPECIAL.len()]
                    };
                }
                masks[k] |= u32::from(on) << j;
            }
        }
        Stream { rows, masks }
    }

    fn random_results(rng: &mut Rng, n: usize) -> Vec<LoopResult> {
        (0..n)
            .map(|j| LoopResult {
                steps: j * 7,
                error: (rng.uniform() < 0.2).then(|| "diverged".to_string()),
                estimator_warnings: j as u64,
                reference_finished: rng.uniform() < 0.5,
                ..LoopResult::default()
            })
            .collect()
    }

    #[test]
    fn random_records_score_as_the_scalar_summarizer_in_every_lane() {
        let mut rng = Rng::new(5);
        let mut s = SummarizerLanes::default();
        let (mut caught, mut lost, mut reached) = (0, 0, 0);
        for n in 1..=PAD {
            for _ in 0..3 {
                let configs: Vec<LoopConfig> = (0..n).map(|_| random_config(&mut rng)).collect();
                let st = random_stream(&mut rng, n, 400);
                let res = random_results(&mut rng, n);
                check(&mut s, "random", &configs, &st, &res);
                let mut one = Summarizer::default();
                for (j, c) in configs.iter().enumerate() {
                    one.reset(c, Basis::TrueState);
                    for (rows, m) in st.rows.iter().zip(&st.masks) {
                        if m & (1 << j) != 0 {
                            one.push(&std::array::from_fn(|c| rows[c][j]));
                        }
                    }
                    let sm = one.finish(&res[j]);
                    caught += usize::from(sm.caught == Some(true));
                    lost += usize::from(sm.lost_after_catch == Some(true));
                    reached += sm.waypoints_reached.unwrap_or(0);
                }
            }
        }
        // The records reach the rare paths: catches, losses, segments opened.
        assert!(
            caught > 100 && lost > 100 && reached > 100,
            "{caught} {lost} {reached}"
        );
    }

    fn recording(c: &LoopConfig) -> LoopResult {
        let m = Pendulum::paper();
        ClosedLoop::new(m, m, c.clone()).unwrap().run()
    }

    #[test]
    fn recorded_runs_score_as_the_scalar_summarizer_in_every_lane() {
        let tracking = LoopConfig::default();
        let mut swing = LoopConfig::default();
        swing.plant.x0 = State::new(0.0, PI, 0.0, 0.0);
        swing.swing_up.enabled = true;
        let mut observer = LoopConfig::default();
        observer.estimator.kind = EstimatorKind::Linear;
        observer.controller.feedback = Feedback::Estimate;
        let scenarios = [tracking, swing, observer];
        let runs: Vec<LoopResult> = scenarios.iter().map(recording).collect();
        let ticks = runs.iter().map(|r| r.rows.len() / NCOL).max().unwrap();
        let mut s = SummarizerLanes::default();
        for n in [1, 3, 4, 8, 24, PAD] {
            // Lane j records scenario j % 3, cut short in some lanes (a lane that ends early).
            let configs: Vec<LoopConfig> = (0..n).map(|j| scenarios[j % 3].clone()).collect();
            let res: Vec<LoopResult> = (0..n).map(|j| runs[j % 3].clone()).collect();
            let mut st = Stream {
                rows: vec![[[f64::NAN; PAD]; NCOL]; ticks],
                masks: vec![0; ticks],
            };
            for (j, r) in res.iter().enumerate() {
                let len = r.rows.len() / NCOL;
                let len = if j % 4 == 3 {
                    len * (j + 1) / (n + 1)
                } else {
                    len
                };
                for (k, row) in r.rows.chunks_exact(NCOL).take(len).enumerate() {
                    for (c, v) in row.iter().enumerate() {
                        st.rows[k][c][j] = *v;
                    }
                    st.masks[k] |= 1 << j;
                }
            }
            check(&mut s, "recorded", &configs, &st, &res);
        }
        // The recordings reach what they are for: every waypoint, a catch, an estimate.
        let sm: Vec<Summary> = scenarios
            .iter()
            .zip(&runs)
            .map(|(c, r)| crate::sim::metrics::summarize_rows(c, Basis::TrueState, r))
            .collect();
        assert_eq!(sm[0].all_waypoints, Some(true), "{:?}", sm[0]);
        assert_eq!(sm[1].caught, Some(true), "{:?}", sm[1]);
        assert!(sm[2].estimator_converged_at.is_some(), "{:?}", sm[2]);
    }
}
