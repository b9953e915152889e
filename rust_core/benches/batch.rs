//! Kernel benches: the scalar plant RK4 step, sin/cos (scalar libm vs the SIMD kernel), the
//! batch plant (4096 pendulums x 1000 steps) per kernel and thread count, and observer pole
//! placement (structural closed form vs KNV) on the pendulum's Jacobian.
//! `cargo bench -p rotpen_core --bench batch`; throughput is in pendulum-steps (elements).

use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use nalgebra::{Complex, SMatrix};
use rotpen_core::control::structural::{place_observer_with, Placement};
use rotpen_core::plant::batch::{BatchPlant, Kernel};
use rotpen_core::simd::sin_cos_lanes;
use rotpen_core::{Pendulum, Plant, State};
use wide::f64x4;

const DT: f64 = 1e-3;

fn plant_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("plant");
    g.throughput(Throughput::Elements(1000));
    g.bench_function("rk4_step_x1000", |b| {
        let mut p = Plant::new(Pendulum::paper(), State::new(0.0, 0.1, 0.0, 0.0), 1);
        b.iter(|| {
            p.reset(State::new(0.0, 0.1, 0.0, 0.0));
            for k in 0..1000 {
                let _ = black_box(p.step(black_box(0.001 * k as f64), DT));
            }
        })
    });
    g.finish();
}

fn trig(c: &mut Criterion) {
    let xs: Vec<f64> = (0..4096).map(|i| (i as f64 - 2048.0) * 0.01).collect();
    let mut g = c.benchmark_group("sin_cos");
    g.throughput(Throughput::Elements(xs.len() as u64));
    g.bench_function("libm_scalar", |b| {
        b.iter(|| {
            xs.iter()
                .map(|x| {
                    let (s, c) = black_box(*x).sin_cos();
                    s + c
                })
                .sum::<f64>()
        })
    });
    g.bench_function("simd_f64x4", |b| {
        b.iter(|| {
            let mut acc = f64x4::splat(0.0);
            for ch in xs.chunks_exact(4) {
                let (s, c) = sin_cos_lanes(black_box(f64x4::new([ch[0], ch[1], ch[2], ch[3]])));
                acc += s + c;
            }
            acc.reduce_add()
        })
    });
    g.finish();
}

fn batch(c: &mut Criterion) {
    let n = 4096;
    let steps = 1000;
    let x0: Vec<f64> = (0..n)
        .flat_map(|i| [0.0, 3.0 + 0.0001 * i as f64, 0.0, 0.0])
        .collect();
    let u: Vec<f64> = (0..steps * n)
        .map(|k| ((k % 7) as f64 - 3.0) * 0.5)
        .collect();
    let mut fin = vec![0.0; 4 * n];
    let mut g = c.benchmark_group("batch_4096x1000");
    g.sample_size(10);
    g.throughput(Throughput::Elements((n * steps) as u64));
    for (name, kernel) in [
        ("avx512", Kernel::Avx512),
        ("avx2", Kernel::Avx2),
        ("x8", Kernel::X8),
        ("x4", Kernel::X4),
        ("exact", Kernel::Exact),
    ] {
        if !kernel.available() {
            continue;
        }
        for threads in [1, 2] {
            let b = BatchPlant::new(&[Pendulum::paper()], x0.clone(), 1, Some(threads), kernel)
                .unwrap();
            g.bench_with_input(BenchmarkId::new(name, threads), &threads, |bch, _| {
                bch.iter(|| b.advance_into(&u, DT, false, &mut fin).unwrap())
            });
        }
    }
    g.finish();
}

fn place(c: &mut Criterion) {
    let m = Pendulum::paper();
    // Jacobians along a swing, as the nonlinear observer sees them.
    let jac: Vec<_> = (0..64)
        .map(|i| {
            let x = State::new(0.0, 0.1 * i as f64, 2.0 - 0.05 * i as f64, 3.0);
            m.jacobians(&x, 1.0).0
        })
        .collect();
    let cm = SMatrix::<f64, 2, 4>::from_row_slice(&[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
    let poles = [-4.0, -4.5, -5.0, -5.5].map(|p| Complex::new(p, 0.0));
    let mut g = c.benchmark_group("place_observer");
    g.throughput(Throughput::Elements(jac.len() as u64));
    for (name, method) in [
        ("structural", Placement::Structural),
        ("knv", Placement::Knv),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                jac.iter()
                    .map(|a| {
                        place_observer_with(method, black_box(a), &cm, &poles).unwrap()[(2, 0)]
                    })
                    .sum::<f64>()
            })
        });
    }
    g.finish();
}

criterion_group!(benches, plant_step, trig, batch, place);
criterion_main!(benches);
