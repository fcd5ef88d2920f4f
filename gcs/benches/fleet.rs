//! Benchmarks of large fleets on virtual time (`gcs::fleetsim`): a generated ring of N
//! followers, 2 s of the paper scenario's robots and delay, with one thread and with two;
//! their ratio is what the second core buys. `scripts/scale_bench.py` measures the whole
//! commands (30 s, outputs, peak memory) and writes docs/scale.md.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use gcs::fleetsim::{run, RunOptions};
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
            let opts = RunOptions {
                threads,
                trace_every: 1,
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

criterion_group!(benches, fleet);
criterion_main!(benches);
