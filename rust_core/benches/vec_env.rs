//! Vector-environment benches (what the `#[ignore]` probes of `rl::vec_env` printed): a step
//! of the default swing-up at N = 4096 per thread count; the observation's sin/cos per env,
//! the vectorized slice against libm; the batch kernel on one chunk, 1000 one-step calls (how
//! the envs use it) against one 1000-step call.
//! `cargo bench -p rotpen_core --bench vec_env`; throughput is in env-steps or pendulum-steps.

use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rotpen_core::plant::batch::{BatchPlant, Kernel};
use rotpen_core::rl::{EnvConfig, StepOut, VecEnv, CHUNK};
use rotpen_core::simd::sin_cos_slice;
use rotpen_core::Pendulum;

fn step(c: &mut Criterion) {
    let n = 4096;
    let mut g = c.benchmark_group("vec_env_step_4096");
    g.throughput(Throughput::Elements(n as u64));
    for threads in [1, 2] {
        let mut env = VecEnv::new(
            EnvConfig::swing_up(),
            &[Pendulum::paper()],
            n,
            false,
            Some(threads),
        )
        .unwrap();
        let od = env.obs_dim();
        let (mut obs, mut fo) = (vec![0.0f32; n * od], vec![0.0f32; n * od]);
        let (mut r, mut te, mut tr, mut re) =
            (vec![0.0; n], vec![false; n], vec![false; n], vec![false; n]);
        let a: Vec<f64> = (0..n).map(|i| ((i * 7919) % 13) as f64 - 6.0).collect();
        g.bench_with_input(BenchmarkId::from_parameter(threads), &threads, |b, _| {
            b.iter(|| {
                env.step(
                    &a,
                    StepOut {
                        obs: &mut obs,
                        reward: &mut r,
                        terminated: &mut te,
                        truncated: &mut tr,
                        reset: &mut re,
                        final_obs: &mut fo,
                    },
                )
                .unwrap()
            })
        });
    }
    g.finish();
}

fn observation_trig(c: &mut Criterion) {
    let n = 4096;
    let state: Vec<f64> = (0..4 * n).map(|i| (i as f64 * 0.37).sin() * 3.0).collect();
    let mut g = c.benchmark_group("env_trig_4096");
    g.throughput(Throughput::Elements(n as u64));
    // As the env takes them: the angles θ then α of every row, in one vector pass.
    let mut angles = vec![0.0; 2 * n];
    let (mut sin, mut cos) = (vec![0.0; 2 * n], vec![0.0; 2 * n]);
    g.bench_function("lanes", |b| {
        b.iter(|| {
            let (th, al) = angles.split_at_mut(n);
            for ((x, t), a) in black_box(&state).chunks_exact(4).zip(th).zip(al) {
                *t = x[0];
                *a = x[1];
            }
            sin_cos_slice(&angles, &mut sin, &mut cos);
            black_box((&sin, &cos));
        })
    });
    let mut out = vec![[0.0; 4]; n];
    g.bench_function("libm", |b| {
        b.iter(|| {
            for (x, t) in black_box(&state).chunks_exact(4).zip(&mut out) {
                let (st, ct) = x[0].sin_cos();
                let (sa, ca) = x[1].sin_cos();
                *t = [st, ct, sa, ca];
            }
            black_box(&out);
        })
    });
    g.finish();
}

fn chunk_calls(c: &mut Criterion) {
    let x0: Vec<f64> = (0..CHUNK)
        .flat_map(|i| [0.0, 0.01 * i as f64, 0.0, 0.0])
        .collect();
    let b = BatchPlant::new(&[Pendulum::paper()], x0, 2, Some(1), Kernel::best()).unwrap();
    let u1 = vec![0.5; CHUNK];
    let u = vec![0.5; CHUNK * 1000];
    let mut out = vec![0.0; 4 * CHUNK];
    let mut g = c.benchmark_group("chunk_1000_steps_substeps_2");
    g.sample_size(20);
    g.throughput(Throughput::Elements((1000 * CHUNK) as u64));
    g.bench_function("one_step_calls", |bch| {
        bch.iter(|| {
            for _ in 0..1000 {
                b.advance_into(&u1, 0.01, false, &mut out).unwrap();
            }
        })
    });
    g.bench_function("one_call", |bch| {
        bch.iter(|| b.advance_into(&u, 0.01, false, &mut out).unwrap())
    });
    g.finish();
}

criterion_group!(benches, step, observation_trig, chunk_calls);
criterion_main!(benches);
