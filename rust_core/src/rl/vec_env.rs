//! Reinforcement-learning environments on the batch kernel: N rotary pendulums with their
//! rewards, terminations, sensors and autoresets, all stepped in one call.
//!
//! One step of env i with the action a (volts), in this order:
//!
//! 1. `u = clamp(a, -V_max, V_max)` with the V_max of the episode's parameters;
//! 2. `x_{k+1}`: the state after holding u over `dt` (RK4, `substeps`; the batch kernel);
//! 3. on `x_{k+1} = [θ, α, θ̇, α̇]` (α = 0 upright, θ counting whole turns):
//!    - reward `r = w_upright (1 + cos α) / 2 + w_upright_linear (1 - |wrap(α)| / π) -
//!      w_voltage (u / V_max)^2 - w_arm_speed θ̇^2 - w_arm_travel (1 - cos θ) / 2`: a
//!      function of what a sin/cos or angle observation carries (θ enters through its cosine,
//!      so whole turns of the arm that the observation cannot tell apart score alike);
//!    - `terminated = |wrap(α)| > alpha_limit or |θ| > theta_limit` (each only if set);
//!    - `truncated = k + 1 >= max_episode_steps` (the episode's step count; never if unset);
//!    - the episode's catch diagnostics (the paper's criterion): caught at the first step
//!      with `|wrap(α)| < catch_angle`, lost if `|wrap(α)| > lost_angle` after that; a
//!      success is caught, never lost, not terminated and held at least `hold_time`;
//! 4. the observation: the sensor measures `y = quantize([θ, α]) + noise` (the core's
//!    [`Sensor`]) from `x_{k+1}`, i.e. after the step the action caused; the observation kind
//!    makes the measurement vector from y and the true rates (see [`ObsKind`]); with
//!    `obs_delay = d` the observation carries the measurement taken d steps earlier (a rig's
//!    sensor latency); with `last_action` the applied u is appended (not delayed: the
//!    controller knows its own output).
//!
//! Autoreset (gymnasium 1.x's modes): `next_step` resets an env at the step after the one
//! that ended its episode (its action is ignored, reward 0, neither flag set, the
//! observation is the new episode's first); `same_step` resets it within the step that ended
//! it (the observation is the new episode's first, the final one is written to `final_obs`);
//! `disabled` never resets inside `step`.
//!
//! A reset draws the initial state `x0 + x0_spread * (2 U - 1)` (four uniforms U from the
//! env's episode stream, a seeded [`Rng`]), seeds the sensor's noise from the same stream,
//! and takes the env's pending parameters if it has any (domain randomization: the caller
//! draws the next episode's parameters ahead; [`Pendulum::new`] recomputes every derived
//! constant from them). Every env's computation depends only on its own seed, parameters and
//! actions: the same bits whatever N, the chunking or the thread count.
//!
//! The configuration is [`crate::rl::config`]'s, the errors [`crate::rl::error`]'s. The envs
//! are split into chunks of [`CHUNK`] pendulums, each a single-threaded [`BatchPlant`]
//! stepped by [`BatchPlant::step`]; a step is one parallel pass over the chunks (one task per
//! chunk on [`crate::parallel`]'s pool) that integrates a chunk and then scores and observes
//! it while its state is in cache. Nothing is allocated in `step` after the first (which
//! sizes each batch's next-state buffer).

use crate::config::{validate, ConfigError};
use crate::control::{Sensor, SensorConfig};
use crate::parallel::{Rows, Threads};
use crate::plant::batch::{BatchError, BatchPlant, Kernel};
use crate::plant::model::{out_of_range, wrap_angle, Pendulum, State};
use crate::plant::params::{Params, NUM_PARAMS};
use crate::plant::scalar::check_step;
use crate::rl::config::{ActionKind, Autoreset, EnvConfig, ObsKind, MAX_DELAY};
use crate::rl::error::EnvError;
use crate::rng::Rng;
use crate::simd::sin_cos_slice;
use std::f64::consts::PI;

/// Pendulums per chunk: enough work per task to amortize sharing it with a worker, and 16
/// tasks at N = 4096 to balance two to eight threads.
pub const CHUNK: usize = 256;
/// The outputs of [`VecEnv::step`], one row per env (`obs` and `final_obs`: `obs_dim` values
/// a row).
pub struct StepOut<'a> {
    pub obs: &'a mut [f32],
    pub reward: &'a mut [f64],
    pub terminated: &'a mut [bool],
    pub truncated: &'a mut [bool],
    /// Envs reset within this step (they took their pending parameters).
    pub reset: &'a mut [bool],
    /// Same-step autoreset: the last observation of each env whose episode ended; other
    /// rows are left as they were.
    pub final_obs: &'a mut [f32],
}

/// What every env of the vector shares, derived once from the configuration.
#[derive(Debug, Clone)]
struct Layout {
    cfg: EnvConfig,
    max_steps: u32,
    mdim: usize,
    odim: usize,
    /// Ring entries per env: obs_delay + 1.
    ring: usize,
    exact_sensor: bool,
    hold_steps: u32,
}

/// What one env's step reads and writes besides its pendulum (compact: a step streams
/// through these; the rarely used parts live in `Chunk::cold`).
#[derive(Debug, Clone, Copy)]
struct Slot {
    /// V_max of this episode's parameters.
    v_max: f64,
    last_u: f64,
    steps: u32,
    /// Next ring entry to write.
    head: u32,
    /// The last step ended the episode.
    done: bool,
    /// The last step terminated the episode.
    terminated: bool,
    /// The episode's step at which it was caught ([`NOT_CAUGHT`]: not yet).
    catch_step: u32,
    /// |wrap(α)| went past `lost_angle` after the catch.
    lost: bool,
    /// The largest |wrap(α)| after the catch (0 before it).
    max_after: f64,
}

/// [`Slot::catch_step`] of an episode not caught (yet).
const NOT_CAUGHT: u32 = u32::MAX;

impl Slot {
    fn stats(&self, hold_steps: u32) -> EpisodeStats {
        let caught = self.catch_step != NOT_CAUGHT;
        EpisodeStats {
            steps: self.steps,
            catch_step: caught.then_some(self.catch_step),
            max_abs_alpha_after_catch: if caught { self.max_after } else { f64::NAN },
            success: caught
                && !self.lost
                && !self.terminated
                && self.steps - self.catch_step >= hold_steps,
        }
    }
}

/// What happened in an episode (so far, or until its end), on the true state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeStats {
    /// Steps taken.
    pub steps: u32,
    /// The step (1-based: the state after that many steps) at which |wrap(α)| first fell
    /// below `catch_angle`.
    pub catch_step: Option<u32>,
    /// The largest |wrap(α)| from the catch on (NaN if not caught).
    pub max_abs_alpha_after_catch: f64,
    /// Caught, never past `lost_angle` since, not terminated, held at least `hold_time`.
    pub success: bool,
}

impl Default for EpisodeStats {
    fn default() -> Self {
        Self {
            steps: 0,
            catch_step: None,
            max_abs_alpha_after_catch: f64::NAN,
            success: false,
        }
    }
}

/// One env's parts that only resets and noisy measurements touch.
#[derive(Debug, Clone)]
struct Cold {
    /// The episode stream: initial states and each episode's noise seed.
    rng: Rng,
    sensor: Sensor,
    /// Parameters for the next episode, taken at its reset.
    pending: Option<Pendulum>,
    /// The statistics of the last episode that ended (written at its last step).
    last: EpisodeStats,
}

/// The envs `start .. start + slots.len()`, integrated by their own single-threaded batch.
#[derive(Debug)]
struct Chunk {
    start: usize,
    batch: BatchPlant,
    /// Each env's current parameters (for queries and resets; not read in the step).
    models: Vec<Pendulum>,
    slots: Vec<Slot>,
    cold: Vec<Cold>,
    /// The applied (clamped) inputs.
    u: Vec<f64>,
    /// Measurements kept for the delay: `ring` entries of `mdim` values per env.
    ring: Vec<f32>,
    /// sin and cos of each env's [θ, α] after the step.
    trig: Trig,
    /// With a noisy or quantizing sensor: each env's measured [θ, α] after the step, and
    /// their sin and cos (the observation's), each in one pass over the chunk.
    measured: Vec<f64>,
    measured_trig: Trig,
}

/// [sin a, cos a, sin b, cos b] by the batch's vectorized sin/cos (within 2 eps of libm's).
#[inline]
fn trig2(a: f64, b: f64) -> [f64; 4] {
    let (mut s, mut c) = ([0.0; 2], [0.0; 2]);
    sin_cos_slice(&[a, b], &mut s, &mut c);
    [s[0], c[0], s[1], c[1]]
}

/// Scratch of [`Chunk::trig`]: the angles of a chunk, θ then α, and their sin and cos.
#[derive(Debug)]
struct Trig {
    angles: Vec<f64>,
    sin: Vec<f64>,
    cos: Vec<f64>,
}

impl Trig {
    fn new(len: usize) -> Self {
        Self {
            angles: vec![0.0; 2 * len],
            sin: vec![0.0; 2 * len],
            cos: vec![0.0; 2 * len],
        }
    }

    /// sin and cos of α alone of every row of an n x 4 state (what the reward needs when the
    /// observation is taken from measured angles); read them with [`Trig::cos_alpha`].
    fn compute_alpha(&mut self, state: &[f64]) {
        let n = self.angles.len() / 2;
        for (x, a) in state.chunks_exact(4).zip(&mut self.angles[n..]) {
            *a = x[1];
        }
        sin_cos_slice(&self.angles[n..], &mut self.sin[n..], &mut self.cos[n..]);
    }

    #[inline]
    fn cos_theta(&self, i: usize) -> f64 {
        self.cos[i]
    }

    #[inline]
    fn cos_alpha(&self, i: usize) -> f64 {
        self.cos[self.angles.len() / 2 + i]
    }

    /// sin and cos of every row's [θ, α] of an n x 4 state, in one vector pass.
    fn compute(&mut self, state: &[f64]) {
        let n = self.angles.len() / 2;
        let (th, al) = self.angles.split_at_mut(n);
        for ((x, t), a) in state.chunks_exact(4).zip(th).zip(al) {
            *t = x[0];
            *a = x[1];
        }
        sin_cos_slice(&self.angles, &mut self.sin, &mut self.cos);
    }

    /// [sin θ, cos θ, sin α, cos α] of row i.
    #[inline]
    fn row(&self, i: usize) -> [f64; 4] {
        let n = self.angles.len() / 2;
        [self.sin[i], self.cos[i], self.sin[n + i], self.cos[n + i]]
    }
}

/// A chunk (a one-element slice) and its output rows, as a step's tasks get them.
type ChunkRows<'a> = (
    &'a mut [Chunk],
    &'a mut [f32],
    &'a mut [f64],
    &'a mut [bool],
    &'a mut [bool],
    &'a mut [bool],
    &'a mut [f32],
);

/// Output rows of one chunk.
struct ChunkOut<'a> {
    obs: &'a mut [f32],
    reward: &'a mut [f64],
    terminated: &'a mut [bool],
    truncated: &'a mut [bool],
    reset: &'a mut [bool],
    final_obs: &'a mut [f32],
}

impl Chunk {
    fn len(&self) -> usize {
        self.slots.len()
    }

    /// The observation part of env i's measurement `y` of its state `x` (`trig`: sin and
    /// cos of y), written into `m` (`mdim` values).
    #[inline(always)]
    fn write_measurement(lay: &Layout, x: &[f64], y: [f64; 2], trig: &[f64; 4], m: &mut [f32]) {
        match lay.cfg.observation {
            ObsKind::SinCos => {
                let [st, ct, sa, ca] = *trig;
                for (mi, v) in m.iter_mut().zip([ct, st, ca, sa, x[2], x[3]]) {
                    *mi = v as f32;
                }
            }
            ObsKind::Angles => {
                for (mi, v) in m.iter_mut().zip([y[0], wrap_angle(y[1]), x[2], x[3]]) {
                    *mi = v as f32;
                }
            }
            ObsKind::Measured => {
                m[0] = y[0] as f32;
                m[1] = wrap_angle(y[1]) as f32;
            }
        }
    }

    /// Writes env i's observation from its measurement `y` (and `trig`, sin and cos of y);
    /// `fill` (a reset) fills the whole delay line with this measurement.
    #[inline(always)]
    fn observe(
        &mut self,
        i: usize,
        lay: &Layout,
        y: [f64; 2],
        trig: &[f64; 4],
        fill: bool,
        obs: &mut [f32],
    ) {
        let slot = &mut self.slots[i];
        let x = &self.batch.state[4 * i..4 * i + 4];
        let md = lay.mdim;
        if lay.ring == 1 {
            Self::write_measurement(lay, x, y, trig, &mut obs[..md]);
        } else {
            let ring = &mut self.ring[i * lay.ring * md..(i + 1) * lay.ring * md];
            let at = if fill { 0 } else { slot.head as usize };
            Self::write_measurement(lay, x, y, trig, &mut ring[at * md..(at + 1) * md]);
            if fill {
                let (first, rest) = ring.split_at_mut(md);
                for e in rest.chunks_exact_mut(md) {
                    e.copy_from_slice(first);
                }
                slot.head = 0;
            } else {
                slot.head = (slot.head + 1) % lay.ring as u32;
            }
            // After the write, the entry at `head` is the oldest: obs_delay steps old.
            let h = slot.head as usize;
            obs[..md].copy_from_slice(&ring[h * md..(h + 1) * md]);
        }
        if lay.cfg.last_action {
            obs[md] = slot.last_u as f32;
        }
    }

    /// Starts env i's next episode: draws its initial state (or takes `given`), seeds its
    /// noise, takes its pending parameters, and writes its first observation.
    fn reset_env(&mut self, i: usize, lay: &Layout, given: Option<&[f64]>, obs: &mut [f32]) {
        let cfg = &lay.cfg;
        let cold = &mut self.cold[i];
        let mut x = [0.0; 4];
        for (j, xj) in x.iter_mut().enumerate() {
            *xj = cfg.x0[j] + cfg.x0_spread[j] * (2.0 * cold.rng.uniform() - 1.0);
        }
        // The draws above are taken even for a given state, so that later episodes do not
        // depend on whether one was given.
        if let Some(g) = given {
            x.copy_from_slice(g);
        }
        cold.sensor.set_rng(Rng::new(cold.rng.next_u64()));
        let slot = &mut self.slots[i];
        if let Some(m) = cold.pending.take() {
            // Cannot fail: pending parameters are only accepted for per-env batches.
            let _ = self.batch.set_model(i, &m);
            slot.v_max = m.params().V_max;
            self.models[i] = m;
        }
        slot.steps = 0;
        slot.done = false;
        slot.terminated = false;
        slot.catch_step = NOT_CAUGHT;
        slot.lost = false;
        slot.max_after = 0.0;
        slot.last_u = 0.0;
        self.batch.state[4 * i..4 * i + 4].copy_from_slice(&x);
        let y = if lay.exact_sensor {
            [x[0], x[1]]
        } else {
            self.cold[i]
                .sensor
                .measure(&State::new(x[0], x[1], x[2], x[3]))
        };
        self.observe(i, lay, y, &trig2(y[0], y[1]), true, obs);
    }

    fn step(
        &mut self,
        lay: &Layout,
        actions: &[f64],
        out: ChunkOut<'_>,
    ) -> Result<usize, EnvError> {
        let cfg = &lay.cfg;
        let next_step = cfg.autoreset == Autoreset::NextStep;
        let normalized = cfg.action == ActionKind::Normalized;
        for ((u, s), a) in self.u.iter_mut().zip(&self.slots).zip(actions) {
            // A finished env's action is ignored under next-step autoreset (it is reset below).
            // max/min rather than clamp: the actions are checked finite, and this vectorizes.
            *u = if next_step && s.done {
                0.0
            } else if normalized {
                a.clamp(-1.0, 1.0) * s.v_max
            } else {
                a.max(-s.v_max).min(s.v_max)
            };
        }
        // The batch builds the new state in its own buffer and swaps it in (no copy).
        let start = self.start;
        self.batch.step(&self.u, cfg.dt).map_err(|e| match e {
            BatchError::Diverged { pendulum, .. } => EnvError::Diverged {
                env: start + pendulum,
            },
            e => EnvError::Batch(e),
        })?;
        // Only a sin/cos observation needs the sines and cosines of what is observed.
        let sin_cos_obs = lay.cfg.observation == ObsKind::SinCos;
        let arm_cos = cfg.reward.arm_travel != 0.0;
        if (lay.exact_sensor && sin_cos_obs) || arm_cos {
            self.trig.compute(&self.batch.state);
        } else {
            self.trig.compute_alpha(&self.batch.state);
        }
        if !lay.exact_sensor {
            // Every env observed below is measured first (each draws from its own sensor's
            // stream, so the order across envs does not matter), and the sin and cos of the
            // measurements are taken in one vector pass rather than per env.
            for (i, y) in self.measured.chunks_exact_mut(4).enumerate() {
                if !(next_step && self.slots[i].done) {
                    let x = &self.batch.state[4 * i..4 * i + 4];
                    let m = self.cold[i]
                        .sensor
                        .measure(&State::new(x[0], x[1], x[2], x[3]));
                    y[..2].copy_from_slice(&m);
                }
            }
            if sin_cos_obs {
                self.measured_trig.compute(&self.measured);
            }
        }
        let w = &cfg.reward;
        let od = lay.odim;
        let mut resets = 0;
        for i in 0..self.len() {
            let obs = &mut out.obs[i * od..(i + 1) * od];
            if next_step && self.slots[i].done {
                self.reset_env(i, lay, None, obs);
                out.reward[i] = 0.0;
                out.terminated[i] = false;
                out.truncated[i] = false;
                out.reset[i] = true;
                resets += 1;
                continue;
            }
            let u = self.u[i];
            let x = &self.batch.state[4 * i..4 * i + 4];
            let (th, al, td) = (x[0], x[1], x[2]);
            let ca = self.trig.cos_alpha(i);
            let ct = if arm_cos { self.trig.cos_theta(i) } else { 1.0 };
            let abs_alpha = wrap_angle(al).abs();
            let slot = &mut self.slots[i];
            slot.steps += 1;
            slot.last_u = u;
            let un = u / slot.v_max;
            out.reward[i] = w.upright * 0.5 * (1.0 + ca)
                + w.upright_linear * (1.0 - abs_alpha / PI)
                - w.voltage * un * un
                - w.arm_speed * td * td
                - w.arm_travel * 0.5 * (1.0 - ct);
            let terminated = cfg.alpha_limit.is_some_and(|l| abs_alpha > l)
                || cfg.theta_limit.is_some_and(|l| th.abs() > l);
            if slot.catch_step == NOT_CAUGHT && abs_alpha < cfg.catch_angle {
                slot.catch_step = slot.steps;
            }
            if slot.catch_step != NOT_CAUGHT {
                slot.max_after = slot.max_after.max(abs_alpha);
                slot.lost |= !(abs_alpha <= cfg.lost_angle);
            }
            let truncated = slot.steps >= lay.max_steps;
            let done = terminated || truncated;
            slot.done = done;
            slot.terminated = terminated;
            if done {
                self.cold[i].last = slot.stats(lay.hold_steps);
            }
            out.terminated[i] = terminated;
            out.truncated[i] = truncated;
            out.reset[i] = false;
            if lay.exact_sensor {
                let trig = self.trig.row(i);
                self.observe(i, lay, [th, al], &trig, false, obs);
            } else {
                let y = [self.measured[4 * i], self.measured[4 * i + 1]];
                let mtrig = self.measured_trig.row(i);
                self.observe(i, lay, y, &mtrig, false, obs);
            }
            if done && cfg.autoreset == Autoreset::SameStep {
                out.final_obs[i * od..(i + 1) * od].copy_from_slice(obs);
                self.reset_env(i, lay, None, obs);
                out.reset[i] = true;
                resets += 1;
            }
        }
        Ok(resets)
    }
}

/// N environments stepped together. See the module docs.
#[derive(Debug)]
pub struct VecEnv {
    lay: Layout,
    n: usize,
    per_env: bool,
    chunks: Vec<Chunk>,
    /// The threads a step runs on, one chunk per task.
    threads: Threads,
    broken: bool,
}

impl VecEnv {
    /// `n` envs with the parameters `models` (one for all, or one per env). `per_env`: give
    /// every env its own model slot, so that pending parameters can replace it at a reset
    /// (implied by `models.len() == n > 1`). `threads`: None, one per core; 1, the calling
    /// thread only. Every env is reset once, with episode stream i, before this returns.
    pub fn new(
        config: EnvConfig,
        models: &[Pendulum],
        n: usize,
        per_env: bool,
        threads: Option<usize>,
    ) -> Result<Self, EnvError> {
        validate(&config)?;
        if models.len() != 1 && models.len() != n {
            return Err(EnvError::BadLength {
                what: "models",
                expected: n,
                got: models.len(),
            });
        }
        for (i, m) in models.iter().enumerate() {
            check_model(&config, i, m)?;
        }
        let per_env = per_env || models.len() > 1;
        let sensor = Sensor::new(SensorConfig {
            noise_std: config.noise_std,
            quantization: config.quantization,
            seed: 0,
        })?;
        let lay = Layout {
            max_steps: config.episode_steps(),
            mdim: config.measurement_dim(),
            odim: config.obs_dim(),
            ring: config.obs_delay.min(MAX_DELAY) as usize + 1,
            exact_sensor: config.exact_sensor(),
            hold_steps: config.hold_steps(),
            cfg: config,
        };
        let model = |i: usize| models[if models.len() == 1 { 0 } else { i }];
        let mut chunks = Vec::with_capacity(n.div_ceil(CHUNK));
        for start in (0..n).step_by(CHUNK) {
            let len = CHUNK.min(n - start);
            let ms: Vec<Pendulum> = (start..start + len).map(model).collect();
            let x0: Vec<f64> = (0..len)
                .flat_map(|_| lay.cfg.x0.iter().copied().collect::<Vec<_>>())
                .collect();
            let n_models = if per_env { len } else { 1 };
            let batch = BatchPlant::from_models(
                n_models,
                |j| ms[j],
                x0,
                lay.cfg.substeps,
                Some(1),
                Kernel::best(),
            )
            .map_err(EnvError::Batch)?;
            let slots = ms
                .iter()
                .map(|m| Slot {
                    v_max: m.params().V_max,
                    last_u: 0.0,
                    steps: 0,
                    head: 0,
                    done: false,
                    terminated: false,
                    catch_step: NOT_CAUGHT,
                    lost: false,
                    max_after: 0.0,
                })
                .collect();
            let cold = (start..start + len)
                .map(|i| Cold {
                    rng: Rng::new(i as u64),
                    sensor: sensor.clone(),
                    pending: None,
                    last: EpisodeStats::default(),
                })
                .collect();
            chunks.push(Chunk {
                start,
                batch,
                models: ms,
                slots,
                cold,
                u: vec![0.0; len],
                ring: vec![0.0; len * lay.ring * lay.mdim],
                trig: Trig::new(len),
                measured: vec![0.0; if lay.exact_sensor { 0 } else { 4 * len }],
                measured_trig: Trig::new(if lay.exact_sensor { 0 } else { len }),
            });
        }
        let threads = Threads::new(threads).map_err(|e| {
            EnvError::Batch(BatchError::Threads {
                threads: e.threads,
                reason: e.reason,
            })
        })?;
        let mut env = Self {
            lay,
            n,
            per_env,
            chunks,
            threads,
            broken: false,
        };
        let mut obs = vec![0.0f32; n * env.lay.odim];
        env.reset(None, None, &mut obs)?;
        Ok(env)
    }

    pub fn n(&self) -> usize {
        self.n
    }

    pub fn config(&self) -> &EnvConfig {
        &self.lay.cfg
    }

    pub fn obs_dim(&self) -> usize {
        self.lay.odim
    }

    pub fn threads(&self) -> usize {
        self.threads.get()
    }

    /// Whether envs can be given their own parameters ([`Self::set_pending`]).
    pub fn per_env(&self) -> bool {
        self.per_env
    }

    fn locate(&self, i: usize, what: &'static str) -> Result<(usize, usize), EnvError> {
        if i < self.n {
            Ok((i / CHUNK, i % CHUNK))
        } else {
            Err(EnvError::BadIndex { what, index: i })
        }
    }

    /// Restarts env i's episode stream from `seed` (the next reset draws from it).
    pub fn seed(&mut self, i: usize, seed: u64) -> Result<(), EnvError> {
        let (c, j) = self.locate(i, "seed")?;
        self.chunks[c].cold[j].rng = Rng::new(seed);
        Ok(())
    }

    /// Parameters for env i's next episode (replacing any pending ones).
    pub fn set_pending(&mut self, i: usize, model: Pendulum) -> Result<(), EnvError> {
        if !self.per_env {
            return Err(EnvError::SharedModel);
        }
        let (c, j) = self.locate(i, "set_pending")?;
        check_model(&self.lay.cfg, i, &model)?;
        self.chunks[c].cold[j].pending = Some(model);
        Ok(())
    }

    /// Env i's current parameters.
    pub fn model(&self, i: usize) -> Result<&Pendulum, EnvError> {
        let (c, j) = self.locate(i, "model")?;
        Ok(&self.chunks[c].models[j])
    }

    /// Env i's state [θ, α, θ̇, α̇].
    pub fn state(&self, i: usize) -> Result<[f64; 4], EnvError> {
        let (c, j) = self.locate(i, "state")?;
        let s = &self.chunks[c].batch.state[4 * j..4 * j + 4];
        Ok([s[0], s[1], s[2], s[3]])
    }

    /// Steps env i has taken in its episode.
    pub fn episode_steps(&self, i: usize) -> Result<u32, EnvError> {
        let (c, j) = self.locate(i, "episode_steps")?;
        Ok(self.chunks[c].slots[j].steps)
    }

    /// Env i's current episode so far.
    pub fn episode_stats(&self, i: usize) -> Result<EpisodeStats, EnvError> {
        let (c, j) = self.locate(i, "episode_stats")?;
        Ok(self.chunks[c].slots[j].stats(self.lay.hold_steps))
    }

    /// Env i's last episode that ended (default values before any ended).
    pub fn final_stats(&self, i: usize) -> Result<EpisodeStats, EnvError> {
        let (c, j) = self.locate(i, "final_stats")?;
        Ok(self.chunks[c].cold[j].last)
    }

    /// The voltage env i applied over its last step (0 after a reset).
    pub fn last_u(&self, i: usize) -> Result<f64, EnvError> {
        let (c, j) = self.locate(i, "last_u")?;
        Ok(self.chunks[c].slots[j].last_u)
    }

    /// Values per env in [`Self::snapshot`].
    pub fn snapshot_len(&self) -> usize {
        4 + NUM_PARAMS + 8 + 2 * Rng::SLOTS + 1 + NUM_PARAMS + 4 + self.lay.ring * self.lay.mdim
    }

    /// Everything that decides the envs' future (states, parameters, counters, catch
    /// statistics, episode and sensor generators, pending parameters, the delay line), as
    /// exactly representable f64 values: `n * snapshot_len()` values, then the vector's
    /// needs-reset flag. [`Self::restore`] takes them back bit for bit.
    pub fn snapshot(&self) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.n * self.snapshot_len() + 1);
        let ring = self.lay.ring * self.lay.mdim;
        for c in &self.chunks {
            for j in 0..c.len() {
                let (slot, cold) = (&c.slots[j], &c.cold[j]);
                out.extend_from_slice(&c.batch.state[4 * j..4 * j + 4]);
                out.extend(c.models[j].params().to_array());
                out.extend([
                    slot.last_u,
                    f64::from(slot.steps),
                    f64::from(slot.head),
                    f64::from(u8::from(slot.done)),
                    f64::from(u8::from(slot.terminated)),
                    f64::from(slot.catch_step),
                    f64::from(u8::from(slot.lost)),
                    slot.max_after,
                ]);
                out.extend(cold.rng.to_slots());
                out.extend(cold.sensor.rng().to_slots());
                match &cold.pending {
                    Some(m) => {
                        out.push(1.0);
                        out.extend(m.params().to_array());
                    }
                    None => out.extend([0.0; NUM_PARAMS + 1]),
                }
                let last = &cold.last;
                out.extend([
                    f64::from(last.steps),
                    last.catch_step.map_or(f64::from(NOT_CAUGHT), f64::from),
                    last.max_abs_alpha_after_catch,
                    f64::from(u8::from(last.success)),
                ]);
                out.extend(
                    c.ring[j * ring..(j + 1) * ring]
                        .iter()
                        .map(|&v| f64::from(v)),
                );
            }
        }
        out.push(f64::from(u8::from(self.broken)));
        out
    }

    /// Restores a [`Self::snapshot`] of a vector with this configuration and size, each value
    /// checked as if the env had produced it (a state in the model's range, parameters a
    /// model this config can step, counters whole and in range, generators not all zero);
    /// refused, nothing changes.
    pub fn restore(&mut self, snap: &[f64]) -> Result<(), EnvError> {
        let len = self.snapshot_len();
        check_len("snapshot", self.n * len + 1, snap.len())?;
        let bad = |what: &'static str, env: usize| {
            EnvError::Config(ConfigError::new(
                "snapshot",
                format!("env {env}: {what} is not one this environment could have"),
            ))
        };
        let whole = |v: f64, hi: f64| v.is_finite() && v >= 0.0 && v <= hi && v.fract() == 0.0;
        let flag = |v: f64| v == 0.0 || v == 1.0;
        let model_of = |row: &[f64], env: usize| -> Result<Pendulum, EnvError> {
            let arr: [f64; NUM_PARAMS] = row.try_into().map_err(|_| bad("parameters", env))?;
            let m = Params::from_array(&arr)
                .and_then(Pendulum::new)
                .map_err(|_| bad("parameters", env))?;
            check_model(&self.lay.cfg, env, &m)?;
            Ok(m)
        };
        let rng_of = |v: &[f64], env: usize| -> Result<Rng, EnvError> {
            if v.iter().any(|&w| !whole(w, f64::from(u32::MAX))) || v.iter().all(|&w| w == 0.0) {
                return Err(bad("generator", env));
            }
            let arr: [f64; Rng::SLOTS] = v.try_into().map_err(|_| bad("generator", env))?;
            Ok(Rng::from_slots(&arr))
        };
        struct Env {
            x: [f64; 4],
            model: Pendulum,
            slot: Slot,
            rng: Rng,
            sensor_rng: Rng,
            pending: Option<Pendulum>,
            last: EpisodeStats,
        }
        let ring = self.lay.ring * self.lay.mdim;
        let mut envs = Vec::with_capacity(self.n);
        for (i, v) in snap[..self.n * len].chunks_exact(len).enumerate() {
            let x = [v[0], v[1], v[2], v[3]];
            if let Some(k) = out_of_range(&x) {
                return Err(EnvError::BadState {
                    index: 4 * i + k,
                    value: x[k],
                });
            }
            let mut at = 4;
            let model = model_of(&v[at..at + NUM_PARAMS], i)?;
            if !self.per_env && model.params() != self.chunks[0].models[0].params() {
                return Err(EnvError::SharedModel);
            }
            at += NUM_PARAMS;
            let f = &v[at..at + 8];
            at += 8;
            let max_steps = f64::from(self.lay.max_steps);
            let caught_ok = f[5] == f64::from(NOT_CAUGHT) || (whole(f[5], f[1]) && f[5] >= 1.0);
            let last_u_ok = f[0].is_finite() && f[0].abs() <= model.params().V_max;
            if !last_u_ok
                || !whole(f[1], max_steps)
                || !whole(f[2], (self.lay.ring - 1) as f64)
                || !flag(f[3])
                || !flag(f[4])
                || !caught_ok
                || !flag(f[6])
                || !(f[7].is_finite() && (0.0..=PI).contains(&f[7]))
            {
                return Err(bad("step counters", i));
            }
            let slot = Slot {
                v_max: model.params().V_max,
                last_u: f[0],
                steps: f[1] as u32,
                head: f[2] as u32,
                done: f[3] == 1.0,
                terminated: f[4] == 1.0,
                catch_step: f[5] as u32,
                lost: f[6] == 1.0,
                max_after: f[7],
            };
            let rng = rng_of(&v[at..at + Rng::SLOTS], i)?;
            at += Rng::SLOTS;
            let sensor_rng = rng_of(&v[at..at + Rng::SLOTS], i)?;
            at += Rng::SLOTS;
            let pending = match v[at] {
                0.0 if v[at + 1..at + 1 + NUM_PARAMS].iter().all(|&p| p == 0.0) => None,
                1.0 if self.per_env => Some(model_of(&v[at + 1..at + 1 + NUM_PARAMS], i)?),
                _ => return Err(bad("pending parameters", i)),
            };
            at += 1 + NUM_PARAMS;
            let l = &v[at..at + 4];
            at += 4;
            let last_caught = l[1] == f64::from(NOT_CAUGHT) || whole(l[1], l[0]);
            if !whole(l[0], max_steps) || !last_caught || !flag(l[3]) || l[2] > PI || l[2] < 0.0 {
                return Err(bad("last episode's statistics", i));
            }
            let last = EpisodeStats {
                steps: l[0] as u32,
                catch_step: (l[1] != f64::from(NOT_CAUGHT)).then_some(l[1] as u32),
                max_abs_alpha_after_catch: l[2],
                success: l[3] == 1.0,
            };
            if v[at..at + ring]
                .iter()
                .any(|w| !w.is_finite() || f64::from(*w as f32) != *w)
            {
                return Err(bad("delay line", i));
            }
            envs.push(Env {
                x,
                model,
                slot,
                rng,
                sensor_rng,
                pending,
                last,
            });
        }
        let broken = snap[self.n * len];
        if !flag(broken) {
            return Err(bad("needs-reset flag", 0));
        }
        // Everything is checked: from here on nothing fails.
        for (i, (e, v)) in envs.into_iter().zip(snap.chunks_exact(len)).enumerate() {
            let (c, j) = (i / CHUNK, i % CHUNK);
            let ch = &mut self.chunks[c];
            ch.batch.state[4 * j..4 * j + 4].copy_from_slice(&e.x);
            if self.per_env {
                let _ = ch.batch.set_model(j, &e.model);
            }
            ch.models[j] = e.model;
            ch.slots[j] = e.slot;
            ch.cold[j].rng = e.rng;
            ch.cold[j].sensor.set_rng(e.sensor_rng);
            ch.cold[j].pending = e.pending;
            ch.cold[j].last = e.last;
            let from = len - ring;
            for (d, s) in ch.ring[j * ring..(j + 1) * ring].iter_mut().zip(&v[from..]) {
                *d = *s as f32;
            }
        }
        self.broken = broken == 1.0;
        Ok(())
    }

    /// Resets the envs of `mask` (None: all) and writes their first observations into their
    /// rows of `obs` (`n * obs_dim`; other rows untouched). `states` (`4 n` values, None:
    /// drawn) gives initial states; rows of envs outside the mask are ignored.
    pub fn reset(
        &mut self,
        mask: Option<&[bool]>,
        states: Option<&[f64]>,
        obs: &mut [f32],
    ) -> Result<(), EnvError> {
        let (n, od) = (self.n, self.lay.odim);
        check_len("obs", n * od, obs.len())?;
        if let Some(m) = mask {
            check_len("mask", n, m.len())?;
        }
        if let Some(s) = states {
            check_len("states", 4 * n, s.len())?;
            let bad = (0..n)
                .filter(|&i| mask.is_none_or(|m| m[i]))
                .find_map(|i| out_of_range(&s[4 * i..4 * i + 4]).map(|j| 4 * i + j));
            if let Some(k) = bad {
                return Err(EnvError::BadState {
                    index: k,
                    value: s[k],
                });
            }
        }
        for c in &mut self.chunks {
            for j in 0..c.len() {
                let i = c.start + j;
                if mask.is_some_and(|m| !m[i]) {
                    continue;
                }
                let given = states.map(|s| &s[4 * i..4 * i + 4]);
                c.reset_env(j, &self.lay, given, &mut obs[i * od..(i + 1) * od]);
            }
        }
        if mask.is_none_or(|m| m.iter().all(|&b| b)) {
            self.broken = false;
        }
        Ok(())
    }

    /// One step of every env with `actions` (n volts): see the module docs. Returns how many
    /// envs were reset within the step. A non-finite action is refused before anything
    /// changes.
    pub fn step(&mut self, actions: &[f64], out: StepOut<'_>) -> Result<usize, EnvError> {
        let (n, od) = (self.n, self.lay.odim);
        if self.broken {
            return Err(EnvError::NeedsReset);
        }
        check_len("actions", n, actions.len())?;
        check_len("obs", n * od, out.obs.len())?;
        check_len("final_obs", n * od, out.final_obs.len())?;
        for (what, len) in [
            ("reward", out.reward.len()),
            ("terminated", out.terminated.len()),
            ("truncated", out.truncated.len()),
            ("reset", out.reset.len()),
        ] {
            check_len(what, n, len)?;
        }
        if let Some(i) = actions.iter().position(|a| !a.is_finite()) {
            return Err(EnvError::BadAction {
                index: i,
                value: actions[i],
            });
        }
        let lay = &self.lay;
        let StepOut {
            obs,
            reward,
            terminated,
            truncated,
            reset,
            final_obs,
        } = out;
        let rows = (
            Rows::new(&mut self.chunks, 1),
            Rows::new(obs, CHUNK * od),
            Rows::new(reward, CHUNK),
            Rows::new(terminated, CHUNK),
            Rows::new(truncated, CHUNK),
            Rows::new(reset, CHUNK),
            Rows::new(final_obs, CHUNK * od),
        );
        // One task per chunk; the first error by env index (by chunk: the envs of one
        // chunk precede the next's), else the total reset count.
        let step = |_: &mut (), k: usize, rows: ChunkRows<'_>| {
            let (c, obs, reward, terminated, truncated, reset, final_obs) = rows;
            let a = &actions[k * CHUNK..((k + 1) * CHUNK).min(n)];
            let out = ChunkOut {
                obs,
                reward,
                terminated,
                truncated,
                reset,
                final_obs,
            };
            c[0].step(lay, a, out).map_err(|e| (k, e))
        };
        let first = |a: Result<usize, (usize, EnvError)>, b| match (a, b) {
            (Err(x), Err(y)) => Err(if y.0 < x.0 { y } else { x }),
            (Err(e), _) | (_, Err(e)) => Err(e),
            (Ok(x), Ok(y)) => Ok(x + y),
        };
        let result = self
            .threads
            .run_parts(rows, || (), step, first)
            .unwrap_or(Ok(0))
            .map_err(|(_, e)| e);
        if result.is_err() {
            // Some chunks have stepped and others not: only a reset makes the vector whole.
            self.broken = true;
        }
        result
    }
}

/// An env model must take the config's RK4 substep (else every step of it would fail).
fn check_model(cfg: &EnvConfig, env: usize, model: &Pendulum) -> Result<(), EnvError> {
    // The envs step on the batch kernels, which do not model Coulomb friction.
    model
        .require_frictionless("the vector envs")
        .map_err(|e| EnvError::Config(ConfigError::new("params", e.to_string())))?;
    check_step(model, cfg.dt, cfg.substeps).map_err(|e| match e {
        crate::plant::scalar::StepError::TooLong { h, h_max } => {
            EnvError::TooLong { env, h, h_max }
        }
        e => EnvError::Config(ConfigError::new("dt", e.to_string())),
    })
}

fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), EnvError> {
    if expected == got {
        Ok(())
    } else {
        Err(EnvError::BadLength {
            what,
            expected,
            got,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Params, Plant};

    /// Buffers for one step of n envs.
    struct Bufs {
        obs: Vec<f32>,
        reward: Vec<f64>,
        terminated: Vec<bool>,
        truncated: Vec<bool>,
        reset: Vec<bool>,
        final_obs: Vec<f32>,
    }

    impl Bufs {
        fn new(n: usize, od: usize) -> Self {
            Self {
                obs: vec![0.0; n * od],
                reward: vec![0.0; n],
                terminated: vec![false; n],
                truncated: vec![false; n],
                reset: vec![false; n],
                final_obs: vec![0.0; n * od],
            }
        }

        fn out(&mut self) -> StepOut<'_> {
            StepOut {
                obs: &mut self.obs,
                reward: &mut self.reward,
                terminated: &mut self.terminated,
                truncated: &mut self.truncated,
                reset: &mut self.reset,
                final_obs: &mut self.final_obs,
            }
        }
    }

    fn noisy(autoreset: Autoreset) -> EnvConfig {
        EnvConfig {
            max_episode_steps: Some(30),
            noise_std: [2e-3, 3e-3],
            quantization: 1e-3,
            obs_delay: 2,
            last_action: true,
            autoreset,
            ..EnvConfig::balance()
        }
    }

    fn random_model(rng: &mut Rng) -> Pendulum {
        let p = Params::paper();
        let p = p.with("m_p", p.m_p * (0.7 + 0.6 * rng.uniform())).unwrap();
        let p = p.with("L_r", p.L_r * (0.7 + 0.6 * rng.uniform())).unwrap();
        let p = p.with("V_max", 3.0 + 3.0 * rng.uniform()).unwrap();
        Pendulum::new(p).unwrap()
    }

    /// Runs `steps` random steps, giving each env new parameters after every reset (drawn
    /// from a per-env generator, as the Python layer does); returns every output.
    fn trajectory(
        cfg: &EnvConfig,
        envs: &mut [VecEnv],
        steps: usize,
        seed: u64,
    ) -> (Vec<f32>, Vec<f64>, [Vec<bool>; 3], Vec<f32>) {
        let n: usize = envs.iter().map(|e| e.n()).sum();
        let od = cfg.obs_dim();
        let mut draws: Vec<Rng> = (0..n).map(|i| Rng::new(1000 + i as u64)).collect();
        let mut act = Rng::new(seed);
        let mut all = (Vec::new(), Vec::new(), [vec![], vec![], vec![]], Vec::new());
        // env index -> (vector, index inside it)
        let map: Vec<(usize, usize)> = envs
            .iter()
            .enumerate()
            .flat_map(|(v, e)| (0..e.n()).map(move |j| (v, j)))
            .collect();
        for (i, &(v, j)) in map.iter().enumerate() {
            envs[v].seed(j, 77 + i as u64).unwrap();
            envs[v].set_pending(j, random_model(&mut draws[i])).unwrap();
        }
        for e in envs.iter_mut() {
            let mut obs = vec![0.0; e.n() * od];
            e.reset(None, None, &mut obs).unwrap();
            all.0.extend(obs);
        }
        for (i, &(v, j)) in map.iter().enumerate() {
            envs[v].set_pending(j, random_model(&mut draws[i])).unwrap();
        }
        let mut bufs: Vec<Bufs> = envs.iter().map(|e| Bufs::new(e.n(), od)).collect();
        for _ in 0..steps {
            let a: Vec<f64> = (0..n).map(|_| 14.0 * act.uniform() - 7.0).collect();
            let mut k = 0;
            for (e, b) in envs.iter_mut().zip(&mut bufs) {
                e.step(&a[k..k + e.n()], b.out()).unwrap();
                k += e.n();
            }
            for b in &bufs {
                all.0.extend(&b.obs);
                all.1.extend(&b.reward);
                all.2[0].extend(&b.terminated);
                all.2[1].extend(&b.truncated);
                all.2[2].extend(&b.reset);
                all.3.extend(&b.final_obs);
            }
            let flags: Vec<bool> = bufs.iter().flat_map(|b| b.reset.clone()).collect();
            for (i, &(v, j)) in map.iter().enumerate() {
                if flags[i] {
                    envs[v].set_pending(j, random_model(&mut draws[i])).unwrap();
                }
            }
        }
        all
    }

    #[test]
    fn a_vector_is_n_single_envs_bit_for_bit() {
        for mode in [Autoreset::NextStep, Autoreset::SameStep] {
            let cfg = noisy(mode);
            let m = Pendulum::paper();
            let n = CHUNK + 37; // two chunks, the second partial
            let mut vector = [VecEnv::new(cfg.clone(), &[m], n, true, Some(2)).unwrap()];
            let mut singles: Vec<VecEnv> = (0..n)
                .map(|_| VecEnv::new(cfg.clone(), &[m], 1, true, Some(1)).unwrap())
                .collect();
            let a = trajectory(&cfg, &mut vector, 120, 5);
            let b = trajectory(&cfg, &mut singles, 120, 5);
            assert!(a
                .1
                .iter()
                .zip(&b.1)
                .all(|(x, y)| x.to_bits() == y.to_bits()));
            assert_eq!(a.0, b.0);
            assert_eq!(a.2, b.2);
            assert_eq!(a.3, b.3);
            // Episodes ended (terminations and truncations) and envs were reset.
            let count = |v: &Vec<bool>| v.iter().filter(|&&r| r).count();
            let [te, tr, re] = &a.2;
            assert!(
                count(te) > n / 4 && count(tr) > n / 4,
                "{} {}",
                count(te),
                count(tr)
            );
            let ended: Vec<bool> = te.iter().zip(tr).map(|(a, b)| *a || *b).collect();
            // Every ended episode is reset: in the same step, or the next one (the last
            // step's endings are reset after the run).
            let (ended, reset) = (count(&ended), count(re));
            assert!(reset <= ended && reset + n >= ended, "{reset} {ended}");
        }
    }

    #[test]
    fn threads_do_not_change_results() {
        let cfg = noisy(Autoreset::NextStep);
        let m = Pendulum::paper();
        let n = 3 * CHUNK + 5;
        let mut one = [VecEnv::new(cfg.clone(), &[m], n, true, Some(1)).unwrap()];
        let mut two = [VecEnv::new(cfg.clone(), &[m], n, true, Some(2)).unwrap()];
        assert_eq!(
            trajectory(&cfg, &mut one, 50, 9),
            trajectory(&cfg, &mut two, 50, 9)
        );
    }

    #[test]
    fn reward_termination_and_observation_follow_the_formulas() {
        let cfg = EnvConfig {
            observation: ObsKind::Angles,
            x0_spread: [0.0; 4],
            x0: State::new(0.2, 0.3, -0.1, 0.5),
            ..EnvConfig::balance()
        };
        let m = Pendulum::paper();
        let mut env = VecEnv::new(cfg.clone(), &[m], 1, false, Some(1)).unwrap();
        let mut plant = Plant::new(m, cfg.x0, cfg.substeps);
        let mut b = Bufs::new(1, 4);
        let w = &cfg.reward;
        for k in 0..200 {
            let a = if k % 2 == 0 { 9.0 } else { -2.0 }; // 9 V is clamped to V_max = 6
            env.step(&[a], b.out()).unwrap();
            let x = *plant.step(a.clamp(-6.0, 6.0), cfg.dt).unwrap();
            let s = env.state(0).unwrap();
            // The batch's vectorized sin/cos is within 2 eps of libm's.
            assert!((0..4).all(|j| (s[j] - x[j]).abs() < 1e-9 * (1.0 + x[j].abs())));
            let u = a.clamp(-6.0, 6.0) / 6.0;
            let r = w.upright * 0.5 * (1.0 + s[1].cos())
                + w.upright_linear * (1.0 - wrap_angle(s[1]).abs() / PI)
                - w.voltage * u * u
                - w.arm_speed * s[2] * s[2]
                - w.arm_travel * 0.5 * (1.0 - s[0].cos());
            // cos by the batch's vectorized sin/cos: within 2 eps of libm's.
            assert!((b.reward[0] - r).abs() < 1e-15, "{} {r}", b.reward[0]);
            let want = [s[0], wrap_angle(s[1]), s[2], s[3]].map(|v| v as f32);
            assert_eq!(b.obs, want);
            assert_eq!(b.terminated[0], wrap_angle(s[1]).abs() > 0.35);
            if b.terminated[0] {
                assert!(k > 0);
                // The next step is the reset (next-step autoreset): reward 0, x0 observed.
                env.step(&[5.0], b.out()).unwrap();
                assert!(b.reset[0] && !b.terminated[0] && b.reward[0] == 0.0);
                assert_eq!(env.state(0).unwrap(), [0.2, 0.3, -0.1, 0.5]);
                assert_eq!(env.episode_steps(0).unwrap(), 0);
                return;
            }
        }
        panic!("the pendulum never fell past the limit");
    }

    #[test]
    fn normalized_actions_are_fractions_of_v_max() {
        let volts = EnvConfig::swing_up();
        let norm = EnvConfig {
            action: ActionKind::Normalized,
            ..volts.clone()
        };
        let m = Pendulum::paper();
        let mut a = VecEnv::new(volts, &[m], 3, false, Some(1)).unwrap();
        let mut b = VecEnv::new(norm, &[m], 3, false, Some(1)).unwrap();
        let (mut ba, mut bb) = (Bufs::new(3, 6), Bufs::new(3, 6));
        for k in 0..50 {
            let s = if k % 7 < 3 { 1.0 } else { -1.0 };
            // 0.5 -> 3 V; 2.0 is clamped to 1 -> 6 V, as 9 V is clamped to 6 V.
            a.step(&[3.0 * s, 9.0 * s, -6.0 * s], ba.out()).unwrap();
            b.step(&[0.5 * s, 2.0 * s, -s], bb.out()).unwrap();
            assert_eq!(ba.obs, bb.obs);
            assert_eq!(ba.reward, bb.reward);
        }
        assert!(a.state(0).unwrap() != a.state(1).unwrap());
    }

    #[test]
    fn catch_diagnostics_follow_the_paper_criterion() {
        let cfg = EnvConfig {
            x0: State::new(0.0, 0.1, 0.0, 0.0),
            x0_spread: [0.0; 4],
            hold_time: 0.05,
            max_episode_steps: Some(300),
            ..EnvConfig::swing_up()
        };
        let mut env = VecEnv::new(cfg.clone(), &[Pendulum::paper()], 1, false, Some(1)).unwrap();
        let mut b = Bufs::new(1, 6);
        let mut max_after: f64 = 0.0;
        let mut lost_at = None;
        for k in 1..=300u32 {
            env.step(&[0.0], b.out()).unwrap();
            let st = env.episode_stats(0).unwrap();
            // 0.1 rad is within the 10 deg catch angle: caught at the first step.
            assert_eq!(st.catch_step, Some(1));
            let al = wrap_angle(env.state(0).unwrap()[1]).abs();
            max_after = max_after.max(al);
            assert_eq!(st.max_abs_alpha_after_catch, max_after);
            if lost_at.is_none() && al > cfg.lost_angle {
                lost_at = Some(k);
            }
            // Held 5 steps (0.05 s) and not past 90 deg: a success until it falls.
            assert_eq!(st.success, k > 5 && lost_at.is_none(), "step {k}");
            if k == 300 {
                assert!(b.truncated[0]);
                // The finished episode's statistics outlive its (next-step) reset.
                env.step(&[0.0], b.out()).unwrap();
                assert!(b.reset[0]);
                let last = env.final_stats(0).unwrap();
                assert_eq!(
                    (last.steps, last.catch_step, last.success),
                    (300, Some(1), false)
                );
                assert_eq!(last.max_abs_alpha_after_catch, max_after);
                assert_eq!(env.episode_stats(0).unwrap().catch_step, None);
            }
        }
        assert!(lost_at.is_some(), "with no input the pendulum falls");
        // From hanging with no input: never caught, no statistics after a catch.
        let mut env =
            VecEnv::new(EnvConfig::swing_up(), &[Pendulum::paper()], 1, false, None).unwrap();
        env.step(&[0.0], b.out()).unwrap();
        let st = env.episode_stats(0).unwrap();
        assert!(st.catch_step.is_none() && st.max_abs_alpha_after_catch.is_nan() && !st.success);
    }

    #[test]
    fn a_snapshot_restores_every_future_bit_for_bit() {
        let cfg = noisy(Autoreset::SameStep);
        let mut rng = Rng::new(7);
        let models: Vec<Pendulum> = (0..3).map(|_| random_model(&mut rng)).collect();
        let mut a = VecEnv::new(cfg.clone(), &models, 3, true, Some(1)).unwrap();
        let mut b = VecEnv::new(cfg, &models, 3, true, Some(1)).unwrap();
        let (mut ba, mut bb) = (Bufs::new(3, 7), Bufs::new(3, 7));
        for k in 0..45 {
            a.step(&[1.0, -2.0, 0.5 * k as f64], ba.out()).unwrap();
        }
        a.set_pending(1, random_model(&mut rng)).unwrap();
        b.restore(&a.snapshot()).unwrap();
        assert_eq!(a.snapshot(), b.snapshot());
        for k in 0..80 {
            let act = [f64::from(k % 5) - 2.0, 3.0, -1.0];
            a.step(&act, ba.out()).unwrap();
            b.step(&act, bb.out()).unwrap();
            assert_eq!(ba.obs, bb.obs);
            assert_eq!(ba.reward, bb.reward);
            assert_eq!(ba.reset, bb.reset);
        }
        // A refused snapshot changes nothing.
        let before = b.snapshot();
        let len = b.snapshot_len();
        // The slot's fields follow the state and the parameters.
        let slot = 4 + NUM_PARAMS;
        for (at, v) in [
            (1, f64::NAN),
            (4, -1.0),
            (slot + 1, 0.5),
            (slot + 1, 1e9),
            (slot + 8, 0.0),
            (len + 3, 1e300),
        ] {
            let mut bad = before.clone();
            bad[at] = v;
            if at == slot + 8 {
                bad[at..at + Rng::SLOTS].fill(0.0);
            }
            assert!(b.restore(&bad).is_err(), "value {v} at {at}");
            assert_eq!(b.snapshot(), before);
        }
        assert!(b.restore(&before[1..]).is_err());
    }

    #[test]
    fn delay_carries_the_measurement_of_d_steps_ago() {
        let base = EnvConfig {
            observation: ObsKind::Measured,
            last_action: true,
            max_episode_steps: Some(1000),
            ..EnvConfig::swing_up()
        };
        let delayed = EnvConfig {
            obs_delay: 3,
            ..base.clone()
        };
        let m = Pendulum::paper();
        let mut a = VecEnv::new(base, &[m], 1, false, Some(1)).unwrap();
        let mut b = VecEnv::new(delayed, &[m], 1, false, Some(1)).unwrap();
        let (mut ba, mut bb) = (Bufs::new(1, 3), Bufs::new(1, 3));
        let mut now = Vec::new();
        let mut obs0 = vec![0.0; 3];
        a.reset(None, None, &mut obs0).unwrap();
        b.reset(None, None, &mut obs0).unwrap();
        for k in 0..20 {
            let u = (k as f64 * 0.7).sin() * 5.0;
            a.step(&[u], ba.out()).unwrap();
            b.step(&[u], bb.out()).unwrap();
            now.push(ba.obs.clone());
            let want = if k >= 3 { &now[k - 3][..2] } else { &obs0[..2] };
            assert_eq!(&bb.obs[..2], want, "step {k}");
            // The last action is the one just applied, not delayed.
            assert_eq!(bb.obs[2], u as f32);
        }
    }

    #[test]
    fn pending_parameters_are_recomputed_models() {
        // A reset with new parameters integrates exactly as a fresh plant of them.
        let cfg = EnvConfig {
            x0_spread: [0.0; 4],
            ..EnvConfig::swing_up()
        };
        let p = Params::paper().with("L_p", 0.2).unwrap();
        let m = Pendulum::new(p).unwrap();
        let mut env = VecEnv::new(cfg.clone(), &[Pendulum::paper()], 1, true, Some(1)).unwrap();
        let mut fresh = VecEnv::new(cfg.clone(), &[m], 1, false, Some(1)).unwrap();
        env.set_pending(0, m).unwrap();
        let mut obs = vec![0.0; 6];
        env.reset(None, None, &mut obs).unwrap();
        assert_eq!(env.model(0).unwrap().params().L_p, 0.2);
        let (mut b1, mut b2) = (Bufs::new(1, 6), Bufs::new(1, 6));
        for k in 0..50 {
            let u = if k < 10 { 3.0 } else { -3.0 };
            env.step(&[u], b1.out()).unwrap();
            fresh.step(&[u], b2.out()).unwrap();
            assert_eq!(env.state(0).unwrap(), fresh.state(0).unwrap());
        }
        // A shared vector refuses per-env parameters.
        let mut shared = VecEnv::new(cfg, &[Pendulum::paper()], 3, false, Some(1)).unwrap();
        assert_eq!(shared.set_pending(1, m), Err(EnvError::SharedModel));
    }

    #[test]
    fn a_model_beyond_the_rk4_limit_is_refused_where_it_is_given() {
        // Table I's set is stiff (h_max 0.012 s): a 0.05 s step in one substep is beyond it.
        let cfg = EnvConfig {
            dt: 0.05,
            substeps: 1,
            ..EnvConfig::swing_up()
        };
        let stiff = Pendulum::new(Params::table1()).unwrap();
        assert!(matches!(
            VecEnv::new(cfg.clone(), &[Pendulum::paper(), stiff], 2, true, Some(1)),
            Err(EnvError::TooLong { env: 1, .. })
        ));
        let mut env = VecEnv::new(cfg, &[Pendulum::paper()], 2, true, Some(1)).unwrap();
        let e = env.set_pending(1, stiff).unwrap_err();
        assert!(matches!(e, EnvError::TooLong { env: 1, .. }), "{e}");
        assert!(e.to_string().contains("at least 5 substeps"), "{e}");
        let mut obs = vec![0.0; 12];
        env.reset(None, None, &mut obs).unwrap();
        assert_eq!(env.model(1).unwrap(), &Pendulum::paper());
    }

    #[test]
    fn bad_input_changes_nothing() {
        let cfg = EnvConfig::swing_up();
        let mut env = VecEnv::new(cfg, &[Pendulum::paper()], 3, false, Some(1)).unwrap();
        let before: Vec<_> = (0..3).map(|i| env.state(i).unwrap()).collect();
        let mut b = Bufs::new(3, 6);
        assert!(matches!(
            env.step(&[0.0, f64::NAN, 0.0], b.out()),
            Err(EnvError::BadAction { index: 1, .. })
        ));
        assert!(matches!(
            env.step(&[0.0, 0.0], b.out()),
            Err(EnvError::BadLength { .. })
        ));
        let after: Vec<_> = (0..3).map(|i| env.state(i).unwrap()).collect();
        assert_eq!(before, after);
        assert!(env.step(&[0.0; 3], b.out()).is_ok());
        let mut obs = vec![0.0; 18];
        assert!(matches!(
            env.reset(None, Some(&[f64::INFINITY; 12]), &mut obs),
            Err(EnvError::BadState { index: 0, .. })
        ));
        let mut x = [0.0; 12];
        x[5] = 2e6; // env 1's alpha, beyond the model's valid range
        let kept = env.state(1).unwrap();
        assert!(matches!(
            env.reset(None, Some(&x), &mut obs),
            Err(EnvError::BadState { index: 5, .. })
        ));
        assert_eq!(kept, env.state(1).unwrap());
        let bad = EnvConfig {
            max_episode_steps: Some(0),
            ..EnvConfig::swing_up()
        };
        assert!(matches!(
            VecEnv::new(bad, &[Pendulum::paper()], 1, false, None),
            Err(EnvError::Config(ConfigError { ref field, .. })) if field == "max_episode_steps"
        ));
    }

    #[test]
    fn divergence_is_reported_and_needs_a_reset() {
        let cfg = EnvConfig {
            dt: 0.2,
            substeps: 1,
            x0: State::new(0.0, 0.0, 50.0, 80.0),
            x0_spread: [0.0; 4],
            max_episode_steps: Some(500),
            ..EnvConfig::swing_up()
        };
        let mut env = VecEnv::new(cfg, &[Pendulum::paper()], 2, false, Some(1)).unwrap();
        let mut b = Bufs::new(2, 6);
        let mut err = None;
        for _ in 0..50 {
            if let Err(e) = env.step(&[6.0, 6.0], b.out()) {
                err = Some(e);
                break;
            }
        }
        assert!(
            matches!(err, Some(EnvError::Diverged { env: 0 })),
            "{err:?}"
        );
        assert_eq!(env.step(&[0.0; 2], b.out()), Err(EnvError::NeedsReset));
        let mut obs = vec![0.0; 12];
        env.reset(None, None, &mut obs).unwrap();
        assert!(env.step(&[0.0; 2], b.out()).is_ok());
    }
}
