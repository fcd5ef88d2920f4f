//! `gcs simulate` for large fleets: the closed loop of [`crate::world::World`], stepped in
//! blocks so that both cores share the followers, with the trace streamed to disk instead of
//! kept in memory.
//!
//! Followers do not act on the leader nor on each other: given the leader's states and the
//! predictions sent, each follower's run is independent. So each block of [`BLOCK`] steps
//! first runs the leader and the ground station's predictor (one thread), then the followers
//! in chunks on a pool of threads, then feeds the errors into the metrics in the order of the
//! serial world (step by step, followers in order). Every follower computes exactly what the
//! serial world computes, so the summary is the same to the last bit for any thread count
//! (tested against [`crate::world::World`]).
//!
//! What is kept (scenarios with more than [`STREAMED_ABOVE`] followers; smaller ones keep
//! today's full trace):
//! - `trace_<predictor>.csv`: the same columns as a small fleet's, one row every
//!   [`trace_every`] steps (for `F` followers, every `ceil(F / 10)` steps: 10 followers every
//!   step, 100 every 10 ms, 1000 every 100 ms at a 1 ms step), streamed as the run goes;
//! - the separation (the smallest distance between any two vehicles, in the summary and the
//!   trace's `separation` column), measured on those same steps whether or not the trace is
//!   written ([`station::separation`], O(F log F) a sample);
//! - the figures from at most [`PLOT_POINTS`] samples per run: prediction error, the stacked
//!   formation error per predictor, and per predictor `formation_bands_<predictor>.png`, the
//!   median, 90th percentile and maximum of the followers' formation errors over time, and the
//!   trajectories of the leader and at most [`TRACKED`] followers spread over the fleet.
//!
//! Memory is the vehicles and their delay lines (O(F N)), one block of errors and the plot
//! samples, whatever the run's length.

use crate::plot::{render_png, Figure, Marker, Series};
use crate::report::{SimulateOutput, SummaryDoc};
use anyhow::Context;
use nalgebra::Vector2;
use rayon::prelude::*;
use station::chatter::{worst, InputSummary, InputVariation};
use station::config::Scenario;
use station::kernel::{FollowerLane, LeaderLane, LeaderStep};
use station::metrics::write_csv_header;
use station::metrics::TraceRow;
use station::metrics::{
    formation_error, prediction_error, FollowerRow, MetricsAccumulator, Summary,
};
use station::predictor::PredictorKind;
use std::io::Write;
use std::path::{Path, PathBuf};
use vehicle_sim::{Disturbance, Input, Unicycle};

pub use station::config::STREAMED_ABOVE;
/// Steps per block.
pub const BLOCK: usize = 500;
/// Most samples per run kept for the figures.
pub const PLOT_POINTS: usize = 3000;
/// Most followers whose paths are drawn.
pub const TRACKED: usize = 12;

/// Steps between two rows of the streamed trace for `followers` followers.
pub fn trace_every(followers: usize) -> usize {
    followers.div_ceil(10).max(1)
}

/// Threads to use: `GCS_THREADS` if set to a number >= 1, else the machine's cores.
pub fn threads() -> usize {
    std::env::var("GCS_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&n: &usize| n >= 1)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// One follower: its vehicle, the targets in flight to it and its schedule.
/// A chunk of the followers, numbered, with its share of a block's errors and rows.
type Chunk<'a> = (
    usize,
    ((&'a mut [Member], &'a mut [f64]), &'a mut [FollowerRow]),
);

struct Member {
    lane: FollowerLane,
    /// Which of the fleet's shared disturbances it has, if it shares one.
    shared: Option<usize>,
    /// Its input variation from `metrics.from` on (the chattering measure).
    input: InputVariation,
}

/// Most distinct disturbances whose stage values are computed once per step for all the
/// followers that share them (a generated fleet has one or two).
const SHARED_DISTURBANCES: usize = 16;

/// What the figures need from one sample.
#[derive(Debug, Clone, Default)]
pub struct PlotSample {
    /// Time [s].
    pub t: f64,
    /// Prediction error.
    pub prediction_error: f64,
    /// `|eps|`, the formation errors stacked over the followers [m].
    pub stacked: f64,
    /// Median, 90th percentile and maximum of the followers' formation errors [m].
    pub p50: f64,
    /// 90th percentile [m].
    pub p90: f64,
    /// Maximum [m].
    pub max: f64,
    /// The leader's position.
    pub leader: Vector2<f64>,
    /// The tracked followers' positions.
    pub tracked: Vec<Vector2<f64>>,
}

/// Options of one streamed run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Threads for the followers (1: serial).
    pub threads: usize,
    /// Steps between trace rows (when a trace is written).
    pub trace_every: usize,
    /// Steps between plot samples; 0: no plot samples.
    pub plot_every: usize,
}

impl RunOptions {
    /// The defaults for `scenario`: every core, the documented decimation.
    pub fn for_scenario(scenario: &Scenario) -> Self {
        Self {
            threads: threads(),
            trace_every: trace_every(scenario.followers.len()),
            plot_every: scenario.steps.div_ceil(PLOT_POINTS).max(1),
        }
    }
}

/// The result of one streamed run.
#[derive(Debug, Clone)]
pub struct FleetRun {
    /// The metrics, as the serial world's.
    pub summary: Summary,
    /// Each follower's chattering measure, in follower order.
    pub inputs: Vec<InputSummary>,
    /// Samples for the figures.
    pub samples: Vec<PlotSample>,
    /// Indices of the tracked followers.
    pub tracked: Vec<usize>,
    /// First time a state went non-finite, if one did.
    pub diverged_at: Option<f64>,
}

/// Followers drawn in the trajectory figure: at most [`TRACKED`], spread over the fleet.
fn tracked(n: usize) -> Vec<usize> {
    if n <= TRACKED {
        return (0..n).collect();
    }
    (0..TRACKED).map(|m| m * n / TRACKED).collect()
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let idx = (q * (sorted.len() - 1) as f64).round() as usize;
    sorted[idx.min(sorted.len() - 1)]
}

/// Runs `scenario` with `kind`; with `csv`, streams the trace rows into it.
pub fn run(
    scenario: &Scenario,
    kind: PredictorKind,
    opts: &RunOptions,
    mut csv: Option<&mut dyn Write>,
) -> std::io::Result<FleetRun> {
    let dt = scenario.dt;
    let mut leader = LeaderLane::new(scenario, kind);
    let mut members: Vec<Member> = (0..scenario.followers.len())
        .map(|i| Member {
            lane: FollowerLane::new(scenario, leader.manager(), i),
            shared: None,
            input: InputVariation::default(),
        })
        .collect();
    // Disturbances shared by followers: evaluated once per step for all of them, with the
    // same arithmetic as each vehicle's own (Unicycle::stage_disturbances).
    let mut shared: Vec<Disturbance> = Vec::new();
    for m in &mut members {
        let d = m.lane.vehicle.disturbance();
        m.shared = match shared.iter().position(|s| s == d) {
            Some(i) => Some(i),
            None if shared.len() < SHARED_DISTURBANCES => {
                shared.push(d.clone());
                Some(shared.len() - 1)
            }
            None => None,
        };
    }
    let mut stages: Vec<[Input; 3]> = vec![[Input::default(); 3]; shared.len() * BLOCK];
    let count = members.len();
    let mut metrics = MetricsAccumulator::new(scenario.metrics);
    let tracked = tracked(count);
    let threads = opts.threads.clamp(1, count.max(1));
    let chunk = count.div_ceil(threads).max(1);
    // One thread runs the followers where it stands: no pool, no hand-over per block (a sweep
    // runs each of its points so, on its own pool).
    let pool = (threads > 1)
        .then(|| rayon::ThreadPoolBuilder::new().num_threads(threads).build())
        .transpose()
        .map_err(std::io::Error::other)?;
    let mut samples = Vec::new();
    let mut diverged_at = None;
    let sysids: Vec<u8> = std::iter::once(scenario.leader.system_id)
        .chain(scenario.followers.iter().map(|f| f.robot.system_id))
        .collect();
    let mut points: Vec<Vector2<f64>> = Vec::with_capacity(count + 1);
    if let Some(w) = csv.as_mut() {
        write_csv_header(w, count)?;
    }
    let mut leader_steps: Vec<(LeaderStep, f64)> = Vec::with_capacity(BLOCK);
    // errors[i * block + j]: follower i at the block's step j; rows likewise for trace rows.
    let mut errors = vec![0.0; count * BLOCK];
    let mut rows = vec![FollowerRow::default(); count * BLOCK];
    let mut k0 = 0;
    while k0 < scenario.steps {
        let len = BLOCK.min(scenario.steps - k0);
        leader_steps.clear();
        for k in k0..k0 + len {
            let t = k as f64 * dt;
            let s = leader.step(t, dt);
            leader_steps.push((s, prediction_error(&s.zeta, &s.arrived)));
            for (i, d) in shared.iter().enumerate() {
                stages[i * BLOCK + (k - k0)] = Unicycle::stage_disturbances(d, t, dt);
            }
        }
        let steps = &leader_steps;
        let stages = &stages;
        let manager = leader.manager();
        let (trace_every, plot_every) = (opts.trace_every.max(1), opts.plot_every);
        let from = scenario.metrics.from;
        // Trace-row steps keep their rows whether or not the trace is written: the separation
        // is measured on them.
        let keep_rows = move |k: usize| {
            k.is_multiple_of(trace_every) || (plot_every > 0 && k.is_multiple_of(plot_every))
        };
        // One chunk of followers through the block (on the pool's threads, or here with one).
        let job = |(c, ((group, errs), rws)): Chunk<'_>| {
            for (m, member) in group.iter_mut().enumerate() {
                let i = c * chunk + m;
                for (j, (s, _)) in steps.iter().enumerate() {
                    let sent = manager.target_from(i, s.sent, s.t);
                    let (zeta, target, out) = member.lane.control(sent, dt);
                    if s.t >= from {
                        member.input.add(s.t, out.input);
                    }
                    let offset = manager.offset(i, s.t);
                    let e = formation_error(&zeta, &s.zeta, &offset);
                    errs[m * BLOCK + j] = e;
                    if keep_rows(k0 + j) {
                        rws[m * BLOCK + j] = FollowerRow {
                            zeta,
                            target,
                            formation_error: e,
                        };
                    }
                    let vehicle = &mut member.lane.vehicle;
                    match member.shared {
                        Some(d) => vehicle.advance_with(stages[d * BLOCK + j], dt),
                        None => vehicle.advance(s.t, dt),
                    }
                }
            }
        };
        match &pool {
            Some(pool) => pool.install(|| {
                members
                    .par_chunks_mut(chunk)
                    .zip(errors.par_chunks_mut(chunk * BLOCK))
                    .zip(rows.par_chunks_mut(chunk * BLOCK))
                    .enumerate()
                    .for_each(job)
            }),
            // One thread: the whole fleet is the one chunk.
            None => job((0, ((&mut members[..], &mut errors[..]), &mut rows[..]))),
        }
        let mut sorted = Vec::new();
        for (j, (s, prediction_error)) in leader_steps.iter().enumerate() {
            let k = k0 + j;
            let mut separation = f64::NAN;
            if k.is_multiple_of(opts.trace_every.max(1)) {
                points.clear();
                points.push(Vector2::new(s.zeta[0], s.zeta[1]));
                points.extend((0..count).map(|i| {
                    let z = rows[i * BLOCK + j].zeta;
                    Vector2::new(z[0], z[1])
                }));
                separation = metrics.separation(s.t, &points, |i| sysids[i]);
            }
            metrics.add_prediction(s.t, *prediction_error);
            for i in 0..count {
                metrics.add_formation(s.t, errors[i * BLOCK + j]);
            }
            if diverged_at.is_none()
                && (!s.zeta.iter().all(|v| v.is_finite())
                    || !(0..count).all(|i| errors[i * BLOCK + j].is_finite()))
            {
                diverged_at = Some(s.t);
            }
            if let Some(w) = csv.as_mut() {
                if k.is_multiple_of(opts.trace_every.max(1)) {
                    TraceRow {
                        t: s.t,
                        leader: s.zeta,
                        prediction: s.arrived,
                        prediction_error: *prediction_error,
                        followers: (0..count).map(|i| rows[i * BLOCK + j]).collect(),
                        separation,
                    }
                    .write_csv(w)?;
                }
            }
            if opts.plot_every > 0 && k.is_multiple_of(opts.plot_every) {
                sorted.clear();
                sorted.extend((0..count).map(|i| errors[i * BLOCK + j]));
                let stacked = sorted.iter().map(|e| e * e).sum::<f64>().sqrt();
                sorted.sort_by(f64::total_cmp);
                samples.push(PlotSample {
                    t: s.t,
                    prediction_error: *prediction_error,
                    stacked,
                    p50: percentile(&sorted, 0.5),
                    p90: percentile(&sorted, 0.9),
                    max: sorted.last().copied().unwrap_or(f64::NAN),
                    leader: Vector2::new(s.zeta[0], s.zeta[1]),
                    tracked: tracked
                        .iter()
                        .map(|&i| {
                            let z = rows[i * BLOCK + j].zeta;
                            Vector2::new(z[0], z[1])
                        })
                        .collect(),
                });
            }
        }
        k0 += len;
    }
    let inputs: Vec<InputSummary> = members.iter().map(|m| m.input.summary()).collect();
    Ok(FleetRun {
        summary: Summary {
            input: worst(&inputs),
            ..metrics.summary()
        },
        inputs,
        samples,
        tracked,
        diverged_at,
    })
}

/// Lowest value drawn on the log-scale error plots (as the small fleets' figures).
const LOG_FLOOR: f64 = 1e-5;

fn series(label: &str, points: impl Iterator<Item = (f64, f64)>, log: bool) -> Series {
    Series::new(label, points, log.then_some(LOG_FLOOR))
}

/// The figures of a large fleet's runs (see the module docs); returns the files written.
pub fn render_fleet_figures(
    dir: &Path,
    runs: &[(PredictorKind, FleetRun)],
    switch: f64,
    followers: usize,
) -> anyhow::Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let mut save = |name: String, fig: &Figure, w: u32, h: u32| -> anyhow::Result<()> {
        let path = dir.join(name);
        render_png(&path, fig, w, h).with_context(|| format!("rendering {}", path.display()))?;
        written.push(path);
        Ok(())
    };
    let fig = Figure::errors_over_time(
        "Leader prediction error (Fig. 5 top)",
        "|zeta_o(t) - zeta_bar_o(t-r)|",
        runs.iter()
            .map(|(k, r)| {
                series(
                    k.name(),
                    r.samples.iter().map(|s| (s.t, s.prediction_error)),
                    true,
                )
            })
            .collect(),
        switch,
    );
    save("prediction_error.png".into(), &fig, 1200, 700)?;
    let fig = Figure::errors_over_time(
        format!("Formation error, {followers} followers stacked (Fig. 5 bottom)"),
        "|eps(t)| [m], followers stacked",
        runs.iter()
            .map(|(k, r)| series(k.name(), r.samples.iter().map(|s| (s.t, s.stacked)), true))
            .collect(),
        switch,
    );
    save("formation_error.png".into(), &fig, 1200, 700)?;
    for (kind, r) in runs {
        let fig = Figure::errors_over_time(
            format!(
                "Formation error of {followers} followers, {}: percentiles",
                kind.name()
            ),
            "|p_i - p_o - L_i| [m]",
            vec![
                series("median", r.samples.iter().map(|s| (s.t, s.p50)), true),
                series(
                    "90th percentile",
                    r.samples.iter().map(|s| (s.t, s.p90)),
                    true,
                ),
                series("maximum", r.samples.iter().map(|s| (s.t, s.max)), true),
            ],
            switch,
        );
        save(
            format!("formation_bands_{}.png", kind.name()),
            &fig,
            1200,
            700,
        )?;
        let mut paths = vec![series(
            "leader",
            r.samples.iter().map(|s| (s.leader.x, s.leader.y)),
            false,
        )];
        for (m, &i) in r.tracked.iter().enumerate() {
            paths.push(series(
                &format!("follower {}", i + 1),
                r.samples.iter().map(|s| (s.tracked[m].x, s.tracked[m].y)),
                false,
            ));
        }
        let mut markers = Vec::new();
        if let Some(s) = r.samples.iter().find(|s| s.t >= switch) {
            markers.push(Marker {
                label: format!("leader @ {switch} s"),
                x: s.leader.x,
                y: s.leader.y,
            });
        }
        let fig = Figure::paths(
            format!(
                "Trajectories, {}: {} of {followers} followers",
                kind.name(),
                r.tracked.len()
            ),
            paths,
            markers,
        );
        save(format!("trajectories_{}.png", kind.name()), &fig, 1000, 900)?;
    }
    Ok(written)
}

/// `gcs simulate` of a large fleet: every predictor in `kinds`, the streamed trace, the
/// summary and the figures into `out`.
pub fn run_simulate(
    scenario: &Scenario,
    kinds: &[PredictorKind],
    out: &Path,
) -> anyhow::Result<SimulateOutput> {
    std::fs::create_dir_all(out)
        .with_context(|| format!("creating output folder {}", out.display()))?;
    let opts = RunOptions::for_scenario(scenario);
    let mut files = Vec::new();
    let mut runs = Vec::new();
    for &kind in kinds {
        let path = out.join(format!("trace_{}.csv", kind.name()));
        let file =
            std::fs::File::create(&path).with_context(|| format!("writing {}", path.display()))?;
        let mut w = std::io::BufWriter::with_capacity(1 << 20, file);
        let r = run(scenario, kind, &opts, Some(&mut w))
            .and_then(|r| w.flush().map(|()| r))
            .with_context(|| format!("writing {}", path.display()))?;
        if let Some(t) = r.diverged_at {
            anyhow::bail!(
                "the run with predictor {} diverged: a state is not finite at t = {t} s; lower \
                 the controller gains or time.step",
                kind.name()
            );
        }
        files.push(path);
        runs.push((kind, r));
    }
    let results: Vec<_> = runs.iter().map(|(k, r)| (*k, r.summary)).collect();
    let doc = SummaryDoc::new(&scenario.name, &results);
    let path = out.join("summary.json");
    std::fs::write(&path, doc.to_json() + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    files.push(path);
    files.extend(render_fleet_figures(
        out,
        &runs,
        scenario.metrics.switch,
        scenario.followers.len(),
    )?);
    let inputs = runs.iter().map(|(k, r)| (*k, r.inputs.clone())).collect();
    Ok(SimulateOutput {
        results,
        inputs,
        files,
        formation: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::World;
    use std::path::Path;

    /// A 50-follower ring (3 s) in fleet syntax.
    pub(crate) fn ring(count: usize, duration: f64) -> Scenario {
        let text = station::config::PAPER_TOML
            .split("[[followers]]")
            .next()
            .unwrap()
            .replacen("duration = 30.0", &format!("duration = {duration}"), 1)
            .replacen("switch = 15.0", "switch = 1.5", 1)
            .replacen("from = 2.0", "from = 0.5", 1)
            .replacen("after_switch_from = 17.0", "after_switch_from = 2.0", 1)
            + &format!(
                "[fleet]\ncount = {count}\nspacing = 0.5\nshapes = [{{ at = 0.0, shape = \"ring\" }}, {{ at = 1.5, shape = \"grid\", transition = 0.5 }}]\n"
            );
        Scenario::from_toml_str(&text, Path::new("ring.toml")).unwrap()
    }

    #[test]
    fn blocks_and_threads_give_the_serial_worlds_numbers_and_trace() {
        let s = ring(50, 2.5);
        let serial = World::new(&s, PredictorKind::Robust).run(|_| {});
        let (_, trace) = crate::simulate::simulate(&s, PredictorKind::Robust);
        let mut want = Vec::new();
        trace.write_csv(&mut want).unwrap();
        for threads in [1, 2, 3] {
            let opts = RunOptions {
                threads,
                trace_every: 1,
                plot_every: 7,
            };
            let mut csv = Vec::new();
            let r = run(&s, PredictorKind::Robust, &opts, Some(&mut csv)).unwrap();
            assert_eq!(
                format!("{:?}", r.summary),
                format!("{serial:?}"),
                "threads {threads}"
            );
            assert!(r.summary.formation_rms_after_switch.is_finite());
            assert!(csv == want, "threads {threads}: trace differs");
            assert_eq!(r.samples.len(), s.steps.div_ceil(7));
            assert!(r.diverged_at.is_none());
        }
    }

    #[test]
    fn large_fleet_writes_a_decimated_trace_and_band_figures() {
        let s = ring(40, 1.0);
        let dir = std::env::temp_dir().join(format!("gcs-fleetsim-{}", std::process::id()));
        let out = run_simulate(&s, &[PredictorKind::Robust], &dir).unwrap();
        let csv = std::fs::read_to_string(dir.join("trace_robust.csv")).unwrap();
        // 1000 steps, a row every ceil(40 / 10) = 4 steps, and the header.
        assert_eq!(csv.lines().count(), 1 + 250);
        assert!(csv
            .lines()
            .next()
            .unwrap()
            .ends_with("f40_formation_error,separation"));
        // The separation is measured on every row: a ring of 40 slots 0.5 m apart.
        let last: f64 = csv
            .lines()
            .nth(1)
            .unwrap()
            .rsplit(',')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!((last - 0.5).abs() < 1e-9, "{last}");
        for f in [
            "formation_bands_robust.png",
            "trajectories_robust.png",
            "summary.json",
        ] {
            assert!(dir.join(f).exists(), "{f}");
        }
        assert_eq!(out.results.len(), 1);
        std::fs::remove_dir_all(&dir).ok();
    }
}
