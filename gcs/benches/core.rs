//! Benchmarks of the ground-station core: one predictor update at a short and a long horizon
//! (the cost must not depend on it) and the whole paper scenario for all five predictors.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use gcs::{Predictor, PredictorKind, Scenario, World};
use nalgebra::{Vector2, Vector4};
use std::hint::black_box;

fn predictor_update(c: &mut Criterion) {
    let dt = 1e-3;
    let mut group = c.benchmark_group("predictor_update");
    for (label, steps) in [("r=0.1s", 100usize), ("r=10s", 10_000)] {
        for kind in [PredictorKind::Standard, PredictorKind::Robust] {
            let mut pred = Predictor::new(kind, dt, steps, Vector4::zeros());
            let mut k = 0u64;
            group.bench_function(BenchmarkId::new(kind.name(), label), |b| {
                b.iter(|| {
                    k += 1;
                    let t = k as f64 * dt;
                    let z = Vector4::new(t.sin(), t.cos(), 0.1, 0.2);
                    black_box(pred.update(black_box(z), Vector2::new(0.01, -0.02)))
                })
            });
        }
    }
    group.finish();
}

fn whole_scenario(c: &mut Criterion) {
    let scenario = Scenario::paper();
    let mut group = c.benchmark_group("paper_scenario");
    group.sample_size(10);
    group.bench_function("30s_3_robots_all_5_predictors", |b| {
        b.iter(|| {
            for kind in PredictorKind::ALL {
                black_box(World::new(&scenario, kind).run(|_| {}));
            }
        })
    });
    group.finish();
}

criterion_group!(benches, predictor_update, whole_scenario);
criterion_main!(benches);
