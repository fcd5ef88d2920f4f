//! Benchmarks of the ground-station core: one predictor update at a short and a long horizon
//! (the cost must not depend on it), the whole paper scenario for all five predictors, and
//! the paper scenario's whole message path in the network world (30 s of scenario; its time
//! against those 30 s is how much faster than real time it runs).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use gcs::driver::DriverConfig;
use gcs::netsim::{NetWorld, NetWorldConfig};
use gcs::World;
use nalgebra::{Vector2, Vector4};
use station::{Predictor, PredictorKind, Scenario};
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

fn network_world(c: &mut Criterion) {
    let out = std::env::temp_dir().join(format!("formation-bench-world-{}", std::process::id()));
    let cfg = NetWorldConfig::for_scenario(
        DriverConfig::simulated(Scenario::paper(), PredictorKind::Robust),
        out.clone(),
    )
    .unwrap();
    let mut group = c.benchmark_group("network_world");
    group.sample_size(10);
    group.bench_function("paper_30s_robust_with_outputs", |b| {
        b.iter(|| black_box(NetWorld::simulate(&cfg).unwrap().net.summary))
    });
    group.finish();
    let _ = std::fs::remove_dir_all(out);
}

criterion_group!(benches, predictor_update, whole_scenario, network_world);
criterion_main!(benches);
