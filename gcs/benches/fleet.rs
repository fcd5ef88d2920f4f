//! Benchmarks of large fleets on virtual time (`gcs::fleetsim`): a generated ring of N
//! followers, 2 s of the paper scenario's robots and delay, with one thread and with two;
//! their ratio is what the second core buys. `scripts/scale_bench.py` measures the whole
//! commands (30 s, outputs, peak memory) and writes docs/scale.md. Also the separation's
//! closest pair ([`station::separation`]) for a fleet's positions, as measured once per trace
//! row in a run and once per tick by the ground station.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use gcs::fleetsim::{run, RunOptions};
use nalgebra::Vector2;
use station::assignment::min_total_squared_distance;
use station::separation::closest_pair;
use station::{PredictorKind, Scenario};
use std::hint::black_box;
use std::path::Path;

fn ring(n: usize) -> Scenario {
    let head = station::config::PAPER_TOML
        .split("[[followers]]")
        .next()
        .expect("paper.toml has followers")
        .replacen("duration = 30.0", "duration = 2.0", 1)
        .replacen("from = 2.0", "from = 0.5", 1)
        .replacen("switch = 15.0", "switch = 1.0", 1)
        .replacen("after_switch_from = 17.0", "after_switch_from = 1.5", 1);
    let text = format!(
        "{head}[fleet]\ncount = {n}\nspacing = 0.3\nshapes = [{{ at = 0.0, shape = \"ring\", radius = {} }}]\n",
        (0.3 / (2.0 * (std::f64::consts::PI / n as f64).sin())).max(1.0)
    );
    Scenario::from_toml_str(&text, Path::new("ring.toml")).expect("valid ring")
}

fn fleet(c: &mut Criterion) {
    let mut group = c.benchmark_group("fleet_2s");
    group.sample_size(10);
    for n in [100usize, 1000] {
        let s = ring(n);
        for threads in [1usize, 2] {
            // The separation is measured on the trace rows' steps, as in `gcs simulate`.
            let opts = RunOptions {
                threads,
                trace_every: gcs::fleetsim::trace_every(n),
                plot_every: 0,
            };
            group.bench_function(
                BenchmarkId::new(format!("{n}_followers"), format!("{threads}_threads")),
                |b| b.iter(|| black_box(run(&s, PredictorKind::Robust, &opts, None).unwrap())),
            );
        }
    }
    group.finish();
}

/// Positions of the leader and `n` followers in a ring, a line abreast and a grid, 0.3 m apart.
fn shapes(n: usize) -> Vec<(&'static str, Vec<Vector2<f64>>)> {
    let r = 0.3 / (2.0 * (std::f64::consts::PI / n as f64).sin());
    let ring = (0..n)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / n as f64;
            Vector2::new(r * a.cos(), r * a.sin())
        })
        .collect();
    let line = (0..n)
        .map(|k| Vector2::new(0.0, 0.3 * (k as f64 + 1.0)))
        .collect();
    let cols = (n as f64).sqrt().ceil() as usize;
    let grid = (0..n)
        .map(|k| Vector2::new(-0.3 * (k / cols + 1) as f64, 0.3 * (k % cols) as f64))
        .collect();
    [("ring", ring), ("line", line), ("grid", grid)]
        .into_iter()
        .map(|(name, mut p): (&str, Vec<Vector2<f64>>)| {
            p.insert(0, Vector2::zeros());
            (name, p)
        })
        .collect()
}

fn separation(c: &mut Criterion) {
    let mut group = c.benchmark_group("separation");
    for n in [253usize, 1000] {
        for (name, points) in shapes(n) {
            group.bench_function(BenchmarkId::new(format!("{n}_followers"), name), |b| {
                b.iter(|| black_box(closest_pair(black_box(&points))))
            });
        }
    }
    group.finish();
}

/// The slots of a change of shape ([`station::assignment`]): a ring that widens (the
/// identity is best) and a wedge that turns into a line abreast, of `n` slots 0.3 m apart.
fn assignment(c: &mut Criterion) {
    let mut group = c.benchmark_group("assignment");
    group.sample_size(10);
    for n in [100usize, 253, 1000] {
        let ring = |s: f64| -> Vec<Vector2<f64>> {
            let r = s / (2.0 * (std::f64::consts::PI / n as f64).sin());
            (0..n)
                .map(|k| {
                    let a = std::f64::consts::TAU * k as f64 / n as f64;
                    Vector2::new(r * a.cos(), r * a.sin())
                })
                .collect()
        };
        let side = |j: usize| if j % 2 == 1 { 1.0 } else { -1.0 };
        let wedge: Vec<_> = (1..=n)
            .map(|j| {
                Vector2::new(
                    -0.3 * j.div_ceil(2) as f64,
                    side(j) * 0.3 * j.div_ceil(2) as f64,
                )
            })
            .collect();
        let line: Vec<_> = (1..=n)
            .map(|j| Vector2::new(0.0, side(j) * 0.4 * j.div_ceil(2) as f64))
            .collect();
        for (name, from, to) in [
            ("ring_widens", ring(0.3), ring(0.302)),
            ("wedge_to_line", wedge, line),
        ] {
            group.bench_function(BenchmarkId::new(format!("{n}_followers"), name), |b| {
                b.iter(|| black_box(min_total_squared_distance(&from, &to)))
            });
        }
    }
    group.finish();
}

criterion_group!(benches, fleet, separation, assignment);
criterion_main!(benches);
