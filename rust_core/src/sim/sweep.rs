//! The batch closed loop of sweeps: N independent cases (each its own plant, design model and
//! [`LoopConfig`]) run in parallel on the crate's pool ([`crate::parallel`]), in packs of the
//! lane-wise loop ([`crate::sim::lanes`]), each scored by the [`Summarizer`] while its rows
//! stream by (nothing is recorded), so a case of a sweep and the single run of the same
//! scenario give the same numbers, bit for bit. [`run_case`], one case on the scalar loop, is
//! the reference.

use crate::parallel::{Rows, Threads};
use crate::plant::batch::Kernel;
use crate::plant::model::Pendulum;
use crate::sim::closed_loop::{ClosedLoop, LoopConfig, LoopResult};
use crate::sim::lane_metrics::SummarizerLanes;
use crate::sim::lanes::{pack_width, run_pack, PackKind};
use crate::sim::metrics::{Basis, Summarizer, Summary};
use std::borrow::Borrow;

/// One case: (plant, design model, loop configuration), or why it cannot run.
pub type Case = Result<(Pendulum, Pendulum, LoopConfig), String>;

/// Runs one case, streaming its rows into `summarizer` (reset here).
pub fn run_case(case: &Case, summarizer: &mut Summarizer) -> Summary {
    let (model, design, config) = match case {
        Ok(c) => c,
        Err(reason) => return Summary::invalid(reason.clone()),
    };
    let mut cl = match ClosedLoop::new(*model, *design, config.clone()) {
        Ok(cl) => cl,
        Err(e) => return Summary::invalid(e.to_string()),
    };
    summarizer.reset(config, Basis::TrueState);
    let mut out = LoopResult::default();
    cl.run_with(|row| summarizer.push(row), &mut out);
    summarizer.finish(&out)
}

/// How a batch of cases runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engine {
    /// One case at a time on the scalar loop (the reference).
    Scalar,
    /// Packs of cases on the lane-wise loop with this kernel's lanes (bit-identical).
    Lanes(Kernel),
}

impl Default for Engine {
    fn default() -> Self {
        Self::Lanes(Kernel::best())
    }
}

/// Builds and runs cases `range` (at most a pack's width) in packs of uniform [`PackKind`] on
/// `kernel`'s lanes, scored by `scores` (the lanes', and the scalar one for the cases the
/// scalar loop runs); invalid cases are summaries with their reason.
fn run_chunk<C: Borrow<Case>>(
    range: std::ops::Range<usize>,
    case: &(impl Fn(usize) -> C + Sync),
    scores: &mut (SummarizerLanes, Summarizer),
    kernel: Kernel,
) -> Vec<Summary> {
    let mut out: Vec<Option<Summary>> = vec![None; range.len()];
    let mut groups: Vec<(PackKind, Vec<usize>, Vec<ClosedLoop>)> = Vec::new();
    for (slot, i) in range.enumerate() {
        let c = case(i);
        if matches!(c.borrow(), Ok((m, _, _)) if m.require_frictionless("").is_err()) {
            // The lanes step the frictionless model: a plant with Coulomb friction runs on the
            // scalar loop (the reference), so every engine gives the same rows.
            out[slot] = Some(run_case(c.borrow(), &mut scores.1));
            continue;
        }
        let built = match c.borrow() {
            Ok((m, d, cfg)) => ClosedLoop::new(*m, *d, cfg.clone()).map_err(|e| e.to_string()),
            Err(reason) => Err(reason.clone()),
        };
        match built {
            Ok(cl) => {
                let kind = PackKind::of(&cl);
                match groups.iter_mut().find(|g| g.0 == kind) {
                    Some(g) => {
                        g.1.push(slot);
                        g.2.push(cl);
                    }
                    None => groups.push((kind, vec![slot], vec![cl])),
                }
            }
            Err(reason) => out[slot] = Some(Summary::invalid(reason)),
        }
    }
    for (_, slots, mut loops) in groups {
        for (slot, s) in slots
            .into_iter()
            .zip(run_pack(&mut loops, &mut scores.0, kernel))
        {
            out[slot] = Some(s);
        }
    }
    out.into_iter().flatten().collect()
}

/// Runs cases 0..n in parallel on `threads` and `engine` (a lane kernel must be available on
/// this CPU) and returns their summaries in order; `case(i)` builds or lends case i. One case a
/// task on the scalar loop, one pack a task on the lanes, with the scorers (a pack's lanes,
/// a scalar one) kept by each thread. Identical for any thread count and engine.
pub fn run_each<C: Borrow<Case>>(
    threads: Threads,
    n: usize,
    case: impl Fn(usize) -> C + Sync,
    engine: Engine,
) -> Vec<Summary> {
    let mut out: Vec<Option<Summary>> = (0..n).map(|_| None).collect();
    match engine {
        Engine::Scalar => threads.run_parts(
            Rows::new(&mut out, 1),
            Summarizer::default,
            |s, i, row| {
                if let Some(slot) = row.first_mut() {
                    *slot = Some(run_case(case(i).borrow(), s));
                }
            },
            |(), ()| (),
        ),
        Engine::Lanes(kernel) => {
            let w = pack_width(kernel);
            threads.run_parts(
                Rows::new(&mut out, w),
                || (SummarizerLanes::default(), Summarizer::default()),
                |sums, p, rows| {
                    let start = p * w;
                    let summaries = run_chunk(start..start + rows.len(), &case, sums, kernel);
                    for (slot, s) in rows.iter_mut().zip(summaries) {
                        *slot = Some(s);
                    }
                },
                |(), ()| (),
            )
        }
    };
    // Every case ran (`run_parts` runs each part once).
    out.into_iter().flatten().collect()
}

/// Runs every case in parallel (`threads` threads; 0 = one per core) on `engine` and returns
/// their summaries in order. Identical for any thread count and engine.
pub fn run_cases(cases: &[Case], threads: usize, engine: Engine) -> Result<Vec<Summary>, String> {
    let threads =
        Threads::new((threads != 0).then_some(threads)).map_err(|e| format!("threads: {e}"))?;
    Ok(run_each(threads, cases.len(), |i| &cases[i], engine))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::estimator::EstimatorKind;
    use crate::plant::params::Params;
    use crate::plant::State;
    use crate::sim::closed_loop::Feedback;
    use crate::sim::metrics::summarize_rows;
    use std::f64::consts::PI;

    fn swing_case(mu: f64, u_max: f64, seconds: f64) -> (Pendulum, Pendulum, LoopConfig) {
        let mut cfg = LoopConfig {
            duration: seconds,
            ..LoopConfig::default()
        };
        cfg.plant.x0 = State::new(0.0, PI + 0.5, 0.0, 0.0);
        cfg.swing_up.enabled = true;
        cfg.swing_up.law.mu = mu;
        cfg.swing_up.law.u_max = u_max;
        (Pendulum::paper(), Pendulum::paper(), cfg)
    }

    fn cases() -> Vec<Case> {
        let mut v: Vec<Case> = Vec::new();
        for (mu, u_max) in [(1000.0, 6.0), (50.0, 2.0), (300.0, 10.0)] {
            v.push(Ok(swing_case(mu, u_max, 6.0)));
        }
        let mut noisy = LoopConfig {
            duration: 8.0,
            ..LoopConfig::default()
        };
        noisy.sensor.noise_std = [2e-3, 2e-3];
        noisy.sensor.seed = 7;
        noisy.controller.feedback = Feedback::Measured;
        v.push(Ok((Pendulum::paper(), Pendulum::paper(), noisy)));
        let mut ekf = swing_case(1000.0, 6.0, 6.0);
        ekf.2.estimator.kind = EstimatorKind::Ekf;
        ekf.2.controller.feedback = Feedback::Estimate;
        ekf.2.estimator.x0 = State::new(0.1, PI + 0.3, 0.0, 0.0);
        v.push(Ok(ekf));
        let mut bad = LoopConfig::default();
        bad.plant.substeps = 0;
        v.push(Ok((Pendulum::paper(), Pendulum::paper(), bad)));
        v.push(Err("params.m_p: must be > 0".into()));
        // A rig with Coulomb friction (the lanes hand it to the scalar loop).
        let rig = Params::paper()
            .with("Fc_r", 2e-3)
            .unwrap()
            .with("Fc_p", 1e-4)
            .unwrap();
        let rig = Pendulum::new(rig).unwrap();
        v.push(Ok((rig, Pendulum::paper(), swing_case(1000.0, 6.0, 6.0).2)));
        v
    }

    fn bits(s: &Summary) -> String {
        // Debug of f64 is exact (shortest round-trip), so equal strings mean equal bits.
        format!("{s:?}")
    }

    #[test]
    fn batch_equals_single_runs_summarized_from_their_rows() {
        let cs = cases();
        let mut engines = vec![Engine::Scalar];
        for k in [Kernel::X4, Kernel::X8, Kernel::Avx2, Kernel::Avx512] {
            if k.available() {
                engines.push(Engine::Lanes(k));
            }
        }
        for (threads, engine) in [1, 2, 3]
            .into_iter()
            .flat_map(|t| engines.iter().map(move |e| (t, *e)))
        {
            let batch = run_cases(&cs, threads, engine).unwrap();
            assert_eq!(batch.len(), cs.len());
            for (case, b) in cs.iter().zip(&batch) {
                let single = match case {
                    Ok((m, d, cfg)) => match ClosedLoop::new(*m, *d, cfg.clone()) {
                        Ok(mut cl) => summarize_rows(cfg, Basis::TrueState, &cl.run()),
                        Err(e) => Summary::invalid(e.to_string()),
                    },
                    Err(e) => Summary::invalid(e.clone()),
                };
                assert_eq!(bits(b), bits(&single), "threads = {threads}, {engine:?}");
            }
        }
    }

    #[test]
    fn invalid_cases_are_rows_with_their_reason() {
        let out = run_cases(&cases(), 2, Engine::default()).unwrap();
        assert!(out[5]
            .invalid
            .as_deref()
            .unwrap()
            .contains("plant.substeps"));
        assert_eq!(out[6].invalid.as_deref(), Some("params.m_p: must be > 0"));
        assert!(out[..5].iter().all(|s| s.invalid.is_none()));
        let bad = Params {
            m_p: -1.0,
            ..Params::paper()
        };
        assert!(Pendulum::new(bad).is_err());
    }
}
