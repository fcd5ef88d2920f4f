//! `gcs sweep`: a scenario over a grid of parameters on virtual time, in parallel, into one
//! table (`sweep.csv`, `sweep.json`) and figures, with each predictor's delay margin.
//!
//! The grid is the product of the delay r (`--delay`), the predictor (`--predictor`), the
//! super-twisting gains k1 and k2 (`--k1`, `--k2`, both axes of every robot), a scale of
//! every robot's disturbance amplitudes (`--disturbance`) and a seed (`--seed`). A list is
//! `a,b,c` or a range `start:stop:step` (both ends included). Points are numbered in a fixed
//! order (predictor, then delay, k1, k2, disturbance, seed, each in the order given), which
//! is the table's order.
//!
//! The seed moves every follower's start: seed 0 is the scenario's own initial states; seed
//! s > 0 shifts each follower's initial x and y by up to `--jitter` metres (default 0.2) and
//! its heading by up to `--jitter` radians, uniformly, drawn from (seed, follower index) by
//! SplitMix64, so a seed means the same starts on every machine.
//!
//! The delay margin of a predictor (for each combination of the other parameters, and
//! overall the smallest of those) is the largest delay r of the grid such that the formation
//! error after the switch (`formation_rms_after_switch`) is below `--threshold` (default
//! 0.05 m) at that r and at every smaller r of the grid; none when already the smallest r
//! fails. A run that diverges counts as failing.
//!
//! `--shard K/N` (K in 1..=N) runs the points whose number is K - 1 modulo N and writes
//! them in the same format; `gcs sweep merge DIR... --out DIR` checks that the shards belong
//! to one sweep and together hold each point once, and writes the same table, margins and
//! figures an unsharded run writes (byte for byte). The sweep itself is a job array on any
//! scheduler: `gcs sweep --shard $((SLURM_ARRAY_TASK_ID + 1))/$SLURM_ARRAY_TASK_COUNT ...`.

use crate::fleetsim::{self, RunOptions};
use crate::plot::{render_png, Figure, Series};
use anyhow::{bail, Context};
use rand_xoshiro::rand_core::{Rng, SeedableRng};
use rand_xoshiro::SplitMix64;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use station::config::Scenario;
use station::metrics::Summary;
use station::predictor::PredictorKind;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use vehicle_sim::Disturbance;

/// Most points of one sweep.
pub const MAX_POINTS: usize = 1_000_000;
/// Largest disturbance scale.
pub const MAX_DISTURBANCE_SCALE: f64 = 1e3;

/// The grid as given, one list per parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    /// Delays r [s].
    pub delay: Vec<f64>,
    /// Predictors.
    pub predictor: Vec<PredictorKind>,
    /// k1 of both axes of every robot.
    pub k1: Vec<f64>,
    /// k2 of both axes of every robot.
    pub k2: Vec<f64>,
    /// Scales of every robot's disturbance amplitudes.
    pub disturbance: Vec<f64>,
    /// Seeds of the followers' starts (0: the scenario's).
    pub seed: Vec<u64>,
    /// The seeds' largest shift [m, rad].
    pub jitter: f64,
}

/// One point of the grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// Its number in the grid's order.
    pub index: usize,
    /// r [s].
    pub delay: f64,
    /// Predictor.
    pub predictor: PredictorKind,
    /// k1.
    pub k1: f64,
    /// k2.
    pub k2: f64,
    /// Disturbance scale.
    pub disturbance: f64,
    /// Seed.
    pub seed: u64,
}

impl Grid {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.delay.len()
            * self.predictor.len()
            * self.k1.len()
            * self.k2.len()
            * self.disturbance.len()
            * self.seed.len()
    }

    /// True when the grid has no point.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Every point, in the grid's order.
    pub fn points(&self) -> Vec<Point> {
        let mut out = Vec::with_capacity(self.len());
        for &predictor in &self.predictor {
            for &delay in &self.delay {
                for &k1 in &self.k1 {
                    for &k2 in &self.k2 {
                        for &disturbance in &self.disturbance {
                            for &seed in &self.seed {
                                out.push(Point {
                                    index: out.len(),
                                    delay,
                                    predictor,
                                    k1,
                                    k2,
                                    disturbance,
                                    seed,
                                });
                            }
                        }
                    }
                }
            }
        }
        out
    }
}

/// Parses a list of numbers: `a,b,c` or `start:stop:step` (both ends included); `flag` names
/// the option in errors. Refuses empty lists and non-finite values.
pub fn parse_list(flag: &str, text: &str) -> anyhow::Result<Vec<f64>> {
    let num = |s: &str| -> anyhow::Result<f64> {
        let v: f64 = s
            .trim()
            .parse()
            .map_err(|_| anyhow::anyhow!("{flag}: `{s}` is not a number"))?;
        if !v.is_finite() {
            bail!(
                "{flag}: {v} is not a finite number; write a list a,b,c or a range start:stop:step"
            );
        }
        Ok(v)
    };
    let parts: Vec<&str> = text.split(':').collect();
    let values = match parts.as_slice() {
        [start, stop, step] => {
            let (start, stop, step) = (num(start)?, num(stop)?, num(step)?);
            if step <= 0.0 {
                bail!("{flag}: the range {text} needs a step > 0, got {step}");
            }
            if stop < start {
                bail!("{flag}: the range {text} is empty (stop {stop} < start {start})");
            }
            let n = ((stop - start) / step + 1e-9).floor();
            if n >= MAX_POINTS as f64 {
                bail!("{flag}: the range {text} has more than {MAX_POINTS} values");
            }
            // Each value from the index, rounded to 12 significant digits, so 0:2:0.1 gives
            // 0.3 and not 0.30000000000000004.
            (0..=n as usize)
                .map(|i| {
                    let v = start + i as f64 * step;
                    format!("{v:.12e}").parse::<f64>().unwrap_or(v)
                })
                .collect()
        }
        [_] => text
            .split(',')
            .filter(|s| !s.trim().is_empty())
            .map(num)
            .collect::<anyhow::Result<Vec<f64>>>()?,
        _ => bail!("{flag}: `{text}` is neither a list a,b,c nor a range start:stop:step"),
    };
    if values.is_empty() {
        bail!("{flag}: no values in `{text}`; the grid needs at least one");
    }
    Ok(values)
}

/// Parses `--shard K/N`: K in 1..=N.
pub fn parse_shard(text: &str) -> anyhow::Result<(usize, usize)> {
    let bad = || {
        anyhow::anyhow!(
            "--shard: `{text}` must be K/N with whole numbers 1 <= K <= N (shard K of N)"
        )
    };
    let (k, n) = text.split_once('/').ok_or_else(bad)?;
    let (k, n): (usize, usize) = (
        k.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if n == 0 || k == 0 || k > n {
        return Err(bad());
    }
    Ok((k, n))
}

/// SplitMix64's first output from state `x`: the seeds' deterministic draws.
fn splitmix(x: u64) -> u64 {
    SplitMix64::seed_from_u64(x).next_u64()
}

/// A draw in [-1, 1) from (seed, follower, channel).
fn draw(seed: u64, follower: usize, channel: u64) -> f64 {
    let h = splitmix(splitmix(seed ^ 0x5EED) ^ splitmix(follower as u64 * 8 + channel));
    (h >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

/// Every robot's disturbance amplitudes times `scale`.
pub fn scale_disturbance(d: &Disturbance, scale: f64) -> Disturbance {
    match d {
        Disturbance::Zero => Disturbance::Zero,
        Disturbance::Constant { force, torque } => Disturbance::Constant {
            force: force * scale,
            torque: torque * scale,
        },
        Disturbance::Sinusoids { force, torque } => {
            let times = |terms: &Vec<vehicle_sim::Sinusoid>| {
                terms
                    .iter()
                    .map(|s| vehicle_sim::Sinusoid {
                        amplitude: s.amplitude * scale,
                        ..*s
                    })
                    .collect()
            };
            Disturbance::Sinusoids {
                force: times(force),
                torque: times(torque),
            }
        }
    }
}

/// The scenario of one point.
pub fn scenario_at(base: &Scenario, p: &Point, jitter: f64) -> Scenario {
    let mut s = base.clone();
    s.delay = p.delay;
    s.delay_steps = (p.delay / s.dt).round() as usize;
    let robots = std::iter::once(&mut s.leader).chain(s.followers.iter_mut().map(|f| &mut f.robot));
    for r in robots {
        r.vehicle.gains.k1 = [p.k1; 2];
        r.vehicle.gains.k2 = [p.k2; 2];
        if p.disturbance != 1.0 {
            r.vehicle.disturbance = scale_disturbance(&r.vehicle.disturbance, p.disturbance);
        }
    }
    if p.seed != 0 {
        for (i, f) in s.followers.iter_mut().enumerate() {
            let x = &mut f.robot.vehicle.initial;
            x.x += jitter * draw(p.seed, i, 0);
            x.y += jitter * draw(p.seed, i, 1);
            x.th += jitter * draw(p.seed, i, 2);
        }
    }
    s
}

/// Checks the grid against `scenario`: delays whole steps of its dt within its duration,
/// gains and scales in range, at least one point and at most [`MAX_POINTS`].
pub fn check_grid(scenario: &Scenario, grid: &Grid) -> anyhow::Result<()> {
    let duration = scenario.steps as f64 * scenario.dt;
    for &r in &grid.delay {
        if !(0.0..=station::config::MAX_DELAY).contains(&r) || r > duration + 1e-9 {
            bail!(
                "--delay: {r} s must be in [0, {}] s and at most the scenario's duration {duration} s",
                station::config::MAX_DELAY
            );
        }
        let n = r / scenario.dt;
        if (n - n.round()).abs() > 1e-6 * n.round().max(1.0) {
            bail!(
                "--delay: {r} s is not a whole number of the scenario's steps of {} s",
                scenario.dt
            );
        }
    }
    for (flag, list) in [("--k1", &grid.k1), ("--k2", &grid.k2)] {
        for &v in list {
            vehicle_sim::bounds::GAIN
                .check(v)
                .map_err(|m| anyhow::anyhow!("{flag}: {m}"))?;
        }
    }
    for &v in &grid.disturbance {
        if !(0.0..=MAX_DISTURBANCE_SCALE).contains(&v) {
            bail!("--disturbance: the scale {v} must be in [0, {MAX_DISTURBANCE_SCALE}]");
        }
    }
    if !(grid.jitter.is_finite() && (0.0..=100.0).contains(&grid.jitter)) {
        bail!("--jitter: {} must be in [0, 100] m (and rad)", grid.jitter);
    }
    if grid.is_empty() {
        bail!("the grid has no points: every list needs at least one value");
    }
    if grid.len() > MAX_POINTS {
        bail!(
            "the grid has {} points, more than {MAX_POINTS}: split it into several sweeps",
            grid.len()
        );
    }
    Ok(())
}

/// One row of the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// The point (its fields stand in the row itself in JSON).
    #[serde(flatten)]
    pub point: Point,
    /// The summary's metrics; null where a window is empty or the run diverged.
    pub prediction_rms: Option<f64>,
    /// See [`Summary`].
    pub prediction_max: Option<f64>,
    /// See [`Summary`].
    pub formation_rms: Option<f64>,
    /// See [`Summary`].
    pub formation_max: Option<f64>,
    /// See [`Summary`].
    pub formation_rms_before_switch: Option<f64>,
    /// See [`Summary`].
    pub formation_rms_after_switch: Option<f64>,
    /// True when a state went non-finite.
    pub diverged: bool,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

impl Row {
    fn new(p: &Point, s: &Summary, diverged: bool) -> Self {
        let m = |v: f64| if diverged { None } else { finite(v) };
        Self {
            point: *p,
            prediction_rms: m(s.prediction_rms),
            prediction_max: m(s.prediction_max),
            formation_rms: m(s.formation_rms),
            formation_max: m(s.formation_max),
            formation_rms_before_switch: m(s.formation_rms_before_switch),
            formation_rms_after_switch: m(s.formation_rms_after_switch),
            diverged,
        }
    }
}

/// A predictor's margin for one combination of the other parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Margin {
    /// Predictor.
    pub predictor: PredictorKind,
    /// k1.
    pub k1: f64,
    /// k2.
    pub k2: f64,
    /// Disturbance scale.
    pub disturbance: f64,
    /// Seed.
    pub seed: u64,
    /// The largest r [s] up to which the error after the switch stays below the threshold;
    /// null when the smallest r already fails.
    pub margin: Option<f64>,
}

/// The document written as `sweep.json` (and read back by `merge`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepDoc {
    /// Scenario name.
    pub scenario: String,
    /// SHA-256 of the scenario's content ([`scenario_digest`]): shards of different scenarios
    /// that share a name are told apart by it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scenario_digest: Option<String>,
    /// The grid.
    pub grid: Grid,
    /// Points in the whole grid.
    pub points: usize,
    /// `K/N` for a shard's output, absent for a whole sweep.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<String>,
    /// The threshold on `formation_rms_after_switch` [m].
    pub threshold: f64,
    /// Per predictor, the smallest margin over the other parameters [s] (whole sweeps only).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub margin: BTreeMap<String, Option<f64>>,
    /// Margins per combination (whole sweeps only).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub margins: Vec<Margin>,
    /// The rows, in the grid's order.
    pub rows: Vec<Row>,
}

/// What `gcs sweep` is asked to do.
#[derive(Debug, Clone)]
pub struct SweepRequest {
    /// The grid.
    pub grid: Grid,
    /// Threshold [m].
    pub threshold: f64,
    /// `(K, N)`.
    pub shard: Option<(usize, usize)>,
    /// Worker threads.
    pub threads: usize,
}

/// Runs the points of `points` on `threads` threads; rows in the order of `points`.
pub fn run_points(scenario: &Scenario, points: &[Point], jitter: f64, threads: usize) -> Vec<Row> {
    let run = |p: &Point| {
        let s = scenario_at(scenario, p, jitter);
        let opts = RunOptions {
            threads: 1,
            trace_every: 1,
            plot_every: 0,
        };
        let r = fleetsim::run(&s, p.predictor, &opts, None).expect("no trace is written");
        Row::new(p, &r.summary, r.diverged_at.is_some())
    };
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads.clamp(1, points.len().max(1)))
        .build()
        .expect("the sweep's worker threads start")
        .install(|| points.par_iter().map(run).collect())
}

/// The margins of `rows` (a whole sweep) at `threshold`.
pub fn margins(
    grid: &Grid,
    rows: &[Row],
    threshold: f64,
) -> (Vec<Margin>, BTreeMap<String, Option<f64>>) {
    let mut delays = grid.delay.clone();
    delays.sort_by(f64::total_cmp);
    delays.dedup();
    let passes =
        |r: &Row| !r.diverged && r.formation_rms_after_switch.is_some_and(|e| e < threshold);
    let mut out = Vec::new();
    let mut overall: BTreeMap<String, Option<f64>> = BTreeMap::new();
    for &predictor in &grid.predictor {
        let mut worst: Option<Option<f64>> = None;
        for &k1 in &grid.k1 {
            for &k2 in &grid.k2 {
                for &disturbance in &grid.disturbance {
                    for &seed in &grid.seed {
                        let mut margin = None;
                        for &d in &delays {
                            let ok = rows
                                .iter()
                                .filter(|r| {
                                    let p = &r.point;
                                    p.predictor == predictor
                                        && p.delay == d
                                        && p.k1 == k1
                                        && p.k2 == k2
                                        && p.disturbance == disturbance
                                        && p.seed == seed
                                })
                                .all(passes);
                            if !ok {
                                break;
                            }
                            margin = Some(d);
                        }
                        worst = Some(match worst {
                            None => margin,
                            Some(w) => match (w, margin) {
                                (Some(a), Some(b)) => Some(a.min(b)),
                                _ => None,
                            },
                        });
                        out.push(Margin {
                            predictor,
                            k1,
                            k2,
                            disturbance,
                            seed,
                            margin,
                        });
                    }
                }
            }
        }
        overall.insert(predictor.name().to_string(), worst.flatten());
    }
    (out, overall)
}

fn csv_num(v: Option<f64>) -> String {
    v.map_or("NaN".to_string(), |v| v.to_string())
}

/// The table as CSV.
pub fn to_csv(rows: &[Row]) -> String {
    let mut s = String::from(
        "index,delay,predictor,k1,k2,disturbance,seed,prediction_rms,prediction_max,\
         formation_rms,formation_max,formation_rms_before_switch,formation_rms_after_switch,diverged\n",
    );
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.point.index,
            r.point.delay,
            r.point.predictor.name(),
            r.point.k1,
            r.point.k2,
            r.point.disturbance,
            r.point.seed,
            csv_num(r.prediction_rms),
            csv_num(r.prediction_max),
            csv_num(r.formation_rms),
            csv_num(r.formation_max),
            csv_num(r.formation_rms_before_switch),
            csv_num(r.formation_rms_after_switch),
            r.diverged
        ));
    }
    s
}

/// Writes `sweep.json`, `sweep.csv` and, for a whole sweep, `margins.csv` and the figures.
pub fn write_outputs(doc: &SweepDoc, out: &Path) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut files = Vec::new();
    let mut write = |name: &str, text: String| -> anyhow::Result<()> {
        let path = out.join(name);
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
        files.push(path);
        Ok(())
    };
    write(
        "sweep.json",
        serde_json::to_string_pretty(doc).expect("serializes") + "\n",
    )?;
    write("sweep.csv", to_csv(&doc.rows))?;
    if doc.shard.is_none() {
        let mut m = String::from("predictor,k1,k2,disturbance,seed,margin\n");
        for g in &doc.margins {
            m.push_str(&format!(
                "{},{},{},{},{},{}\n",
                g.predictor.name(),
                g.k1,
                g.k2,
                g.disturbance,
                g.seed,
                csv_num(g.margin)
            ));
        }
        write("margins.csv", m)?;
        files.extend(render(doc, out)?);
    }
    Ok(files)
}

/// One metric of a row.
type Metric = dyn Fn(&Row) -> Option<f64>;

/// `formation_vs_delay.png` and `prediction_vs_delay.png`: per predictor, the worst value
/// over the other parameters at each delay; the threshold and each margin marked.
fn render(doc: &SweepDoc, out: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut delays = doc.grid.delay.clone();
    delays.sort_by(f64::total_cmp);
    delays.dedup();
    let worst = |p: PredictorKind, d: f64, f: &dyn Fn(&Row) -> Option<f64>| {
        doc.rows
            .iter()
            .filter(|r| r.point.predictor == p && r.point.delay == d)
            .map(|r| f(r).unwrap_or(f64::INFINITY))
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let mut files = Vec::new();
    let figs: [(&str, &str, &str, &Metric); 2] = [
        (
            "formation_vs_delay.png",
            "Formation error after the switch vs delay",
            "formation_rms_after_switch [m]",
            &|r: &Row| r.formation_rms_after_switch,
        ),
        (
            "prediction_vs_delay.png",
            "Prediction error vs delay",
            "prediction_rms",
            &|r: &Row| r.prediction_rms,
        ),
    ];
    for (name, title, y, f) in figs {
        let mut series: Vec<Series> = doc
            .grid
            .predictor
            .iter()
            .map(|&p| Series {
                label: match doc.margin.get(p.name()) {
                    Some(Some(m)) if name.starts_with("formation") => {
                        format!("{} (margin {m} s)", p.name())
                    }
                    Some(None) if name.starts_with("formation") => {
                        format!("{} (no margin)", p.name())
                    }
                    _ => p.name().to_string(),
                },
                points: delays.iter().map(|&d| (d, worst(p, d, f))).collect(),
            })
            .collect();
        let mut vertical_lines = Vec::new();
        if name.starts_with("formation") {
            series.push(Series {
                label: format!("threshold {} m", doc.threshold),
                points: vec![
                    (delays[0], doc.threshold),
                    (*delays.last().expect("not empty"), doc.threshold),
                ],
            });
            for &p in &doc.grid.predictor {
                if let Some(Some(m)) = doc.margin.get(p.name()) {
                    // Named in the legend; labels here would overlap where margins are close.
                    vertical_lines.push((*m, String::new()));
                }
            }
        }
        let fig = Figure {
            title: format!("{title} ({})", doc.scenario),
            x_label: "delay r [s]".to_string(),
            y_label: y.to_string(),
            series,
            vertical_lines,
            markers: vec![],
            log_y: true,
            equal_aspect: false,
        };
        let path = out.join(name);
        render_png(&path, &fig, 1200, 700)
            .with_context(|| format!("rendering {}", path.display()))?;
        files.push(path);
    }
    Ok(files)
}

/// A whole sweep's document from all its rows.
/// The SHA-256 (hex) of everything `scenario` holds, as parsed and checked: two scenario files
/// that differ in any number, however they share a name, differ here.
pub fn scenario_digest(scenario: &Scenario) -> String {
    use sha2::{Digest, Sha256};
    let digest = Sha256::digest(format!("{scenario:?}").as_bytes());
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

fn whole(
    scenario: &str,
    digest: Option<String>,
    grid: &Grid,
    threshold: f64,
    rows: Vec<Row>,
) -> SweepDoc {
    let (margins, margin) = margins(grid, &rows, threshold);
    SweepDoc {
        scenario: scenario.to_string(),
        scenario_digest: digest,
        grid: grid.clone(),
        points: grid.len(),
        shard: None,
        threshold,
        margin,
        margins,
        rows,
    }
}

/// Runs the sweep (or one shard of it) and writes its outputs into `out`.
pub fn run_sweep(
    scenario: &Scenario,
    req: &SweepRequest,
    out: &Path,
) -> anyhow::Result<(SweepDoc, Vec<PathBuf>)> {
    check_grid(scenario, &req.grid)?;
    check_threshold(req.threshold)?;
    let all = req.grid.points();
    let points: Vec<Point> = match req.shard {
        None => all,
        Some((k, n)) => all.into_iter().filter(|p| p.index % n == k - 1).collect(),
    };
    let rows = run_points(scenario, &points, req.grid.jitter, req.threads);
    let digest = Some(scenario_digest(scenario));
    let doc = match req.shard {
        None => whole(&scenario.name, digest, &req.grid, req.threshold, rows),
        Some((k, n)) => SweepDoc {
            scenario: scenario.name.clone(),
            scenario_digest: digest,
            grid: req.grid.clone(),
            points: req.grid.len(),
            shard: Some(format!("{k}/{n}")),
            threshold: req.threshold,
            margin: BTreeMap::new(),
            margins: Vec::new(),
            rows,
        },
    };
    let files = write_outputs(&doc, out)?;
    Ok((doc, files))
}

/// `--threshold`: a finite number > 0 [m].
pub fn check_threshold(t: f64) -> anyhow::Result<()> {
    if !(t.is_finite() && t > 0.0) {
        bail!("--threshold: must be a finite number > 0 m, got {t}");
    }
    Ok(())
}

/// Merges the shards' outputs in `dirs` into the whole sweep's, written into `out`.
pub fn merge(dirs: &[PathBuf], out: &Path) -> anyhow::Result<(SweepDoc, Vec<PathBuf>)> {
    if dirs.is_empty() {
        bail!("sweep merge: give the shards' output folders");
    }
    // Writing into a shard's own folder would overwrite that shard's files.
    if let Ok(o) = out.canonicalize() {
        if let Some(d) = dirs.iter().find(|d| d.canonicalize().is_ok_and(|d| d == o)) {
            bail!(
                "sweep merge: --out {} is one of the shards' folders ({}); give a folder of its own",
                out.display(),
                d.display()
            );
        }
    }
    let mut docs = Vec::new();
    for d in dirs {
        let path = d.join("sweep.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        let doc: SweepDoc = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a sweep's sweep.json", path.display()))?;
        docs.push((path, doc));
    }
    let (first_path, first) = &docs[0];
    let mut rows: Vec<Option<Row>> = vec![None; first.points];
    for (path, doc) in &docs {
        if doc.scenario != first.scenario
            || doc.scenario_digest != first.scenario_digest
            || doc.grid != first.grid
            || doc.threshold != first.threshold
        {
            bail!(
                "{} is from another sweep than {} (scenario, its content, grid or threshold \
                 differ)",
                path.display(),
                first_path.display()
            );
        }
        for r in &doc.rows {
            let slot = rows.get_mut(r.point.index).with_context(|| {
                format!(
                    "{}: point {} is not in the grid",
                    path.display(),
                    r.point.index
                )
            })?;
            if slot.is_some() {
                bail!(
                    "{}: point {} is in more than one shard",
                    path.display(),
                    r.point.index
                );
            }
            *slot = Some(r.clone());
        }
    }
    let missing: Vec<usize> = rows
        .iter()
        .enumerate()
        .filter(|(_, r)| r.is_none())
        .map(|(i, _)| i)
        .take(10)
        .collect();
    if !missing.is_empty() {
        bail!(
            "sweep merge: points {missing:?}{} are in no shard; merge every shard's folder",
            if missing.len() == 10 { " ..." } else { "" }
        );
    }
    let rows = rows.into_iter().map(|r| r.expect("checked")).collect();
    let doc = whole(
        &first.scenario,
        first.scenario_digest.clone(),
        &first.grid,
        first.threshold,
        rows,
    );
    let files = write_outputs(&doc, out)?;
    Ok((doc, files))
}

/// A readable table of the margins.
pub fn margin_table(doc: &SweepDoc) -> String {
    let mut s = format!(
        "scenario {}: {} points; delay margin = largest r with formation_rms_after_switch < {} m at every r up to it\n",
        doc.scenario, doc.points, doc.threshold
    );
    for (p, m) in &doc.margin {
        s.push_str(&format!(
            "{p:<17} {}\n",
            m.map_or("none (fails at the smallest r)".to_string(), |m| format!(
                "{m} s"
            ))
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn short_paper() -> Scenario {
        let text = station::config::PAPER_TOML
            .replacen("duration = 30.0", "duration = 4.0", 1)
            .replacen("switch = 15.0", "switch = 2.0", 1)
            .replacen("from = 2.0", "from = 1.0", 1)
            .replacen("after_switch_from = 17.0", "after_switch_from = 3.0", 1)
            .replacen("at = 15.0", "at = 2.0", 2);
        Scenario::from_toml_str(&text, Path::new("short.toml")).unwrap()
    }

    fn grid() -> Grid {
        Grid {
            delay: parse_list("--delay", "0:0.6:0.2").unwrap(),
            predictor: vec![PredictorKind::None, PredictorKind::Robust],
            k1: vec![100.0],
            k2: vec![100.0, 50.0],
            disturbance: vec![1.0],
            seed: vec![0, 3],
            jitter: 0.2,
        }
    }

    #[test]
    fn lists_and_ranges_parse_and_bad_ones_name_the_flag() {
        assert_eq!(
            parse_list("--delay", "0:2:0.1").unwrap(),
            (0..=20).map(|i| i as f64 / 10.0).collect::<Vec<_>>()
        );
        assert_eq!(parse_list("--k1", "1, 2.5").unwrap(), vec![1.0, 2.5]);
        for (text, says) in [
            ("", "no values"),
            ("1,nan", "not a finite"),
            ("0:1:0", "step > 0"),
            ("1:0:0.1", "empty"),
            ("0:inf:1", "not a finite"),
            ("a", "not a number"),
            ("1:2", "neither"),
        ] {
            let e = parse_list("--k2", text).unwrap_err().to_string();
            assert!(e.starts_with("--k2: ") && e.contains(says), "{text}: {e}");
        }
    }

    #[test]
    fn shards_out_of_range_are_refused() {
        assert_eq!(parse_shard("2/3").unwrap(), (2, 3));
        for bad in ["0/3", "4/3", "1/0", "x/2", "3"] {
            let e = parse_shard(bad).unwrap_err().to_string();
            assert!(
                e.contains("--shard") && e.contains("1 <= K <= N"),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn bad_grids_are_refused_by_flag() {
        let s = short_paper();
        let mut g = grid();
        g.delay = vec![0.0005];
        let e = check_grid(&s, &g).unwrap_err().to_string();
        assert!(
            e.starts_with("--delay") && e.contains("whole number"),
            "{e}"
        );
        let mut g = grid();
        g.delay = vec![5.0];
        assert!(check_grid(&s, &g)
            .unwrap_err()
            .to_string()
            .contains("duration"));
        let mut g = grid();
        g.k1 = vec![0.0];
        assert!(check_grid(&s, &g)
            .unwrap_err()
            .to_string()
            .starts_with("--k1"));
        let mut g = grid();
        g.disturbance = vec![-1.0];
        assert!(check_grid(&s, &g)
            .unwrap_err()
            .to_string()
            .starts_with("--disturbance"));
        let mut g = grid();
        g.seed.clear();
        assert!(check_grid(&s, &g)
            .unwrap_err()
            .to_string()
            .contains("no points"));
        assert!(check_threshold(f64::NAN).is_err() && check_threshold(0.0).is_err());
    }

    #[test]
    fn a_point_at_the_scenarios_own_values_is_the_scenarios_run() {
        let s = short_paper();
        let p = Point {
            index: 0,
            delay: 0.4,
            predictor: PredictorKind::Robust,
            k1: 100.0,
            k2: 100.0,
            disturbance: 1.0,
            seed: 0,
        };
        let rows = run_points(&s, &[p], 0.2, 1);
        let want = crate::World::new(&s, PredictorKind::Robust).run(|_| {});
        assert_eq!(rows[0], Row::new(&p, &want, false));
        let moved = scenario_at(&s, &Point { seed: 7, ..p }, 0.2);
        let (a, b) = (
            &s.followers[0].robot.vehicle.initial,
            &moved.followers[0].robot.vehicle.initial,
        );
        assert!(a != b && (a.x - b.x).abs() <= 0.2 && (a.th - b.th).abs() <= 0.2);
        assert_eq!(
            moved,
            scenario_at(&s, &Point { seed: 7, ..p }, 0.2),
            "seeded starts repeat"
        );
        let quiet = scenario_at(
            &s,
            &Point {
                disturbance: 0.0,
                ..p
            },
            0.2,
        );
        assert_eq!(
            quiet.followers[1].robot.vehicle.disturbance.at(1.3),
            vehicle_sim::plant::Input::default()
        );
    }

    #[test]
    fn merged_shards_equal_the_whole_sweep() {
        let s = short_paper();
        let base = std::env::temp_dir().join(format!("gcs-sweep-{}", std::process::id()));
        let req = |shard| SweepRequest {
            grid: grid(),
            threshold: 0.05,
            shard,
            threads: 2,
        };
        let (whole_doc, _) = run_sweep(&s, &req(None), &base.join("whole")).unwrap();
        assert_eq!(whole_doc.rows.len(), 32);
        let dirs: Vec<PathBuf> = (1..=3).map(|k| base.join(format!("shard{k}"))).collect();
        for (k, d) in dirs.iter().enumerate() {
            run_sweep(&s, &req(Some((k + 1, 3))), d).unwrap();
        }
        let (merged, _) = merge(&dirs, &base.join("merged")).unwrap();
        assert_eq!(merged, whole_doc);
        for f in ["sweep.csv", "sweep.json", "margins.csv"] {
            let a = std::fs::read(base.join("whole").join(f)).unwrap();
            let b = std::fs::read(base.join("merged").join(f)).unwrap();
            assert!(a == b, "{f} differs");
        }
        assert!(base.join("merged/formation_vs_delay.png").exists());
        let e = merge(&dirs[..2], &base.join("bad"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("in no shard"), "{e}");
        let e = merge(&[dirs[0].clone(), dirs[0].clone()], &base.join("bad"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("more than one shard"), "{e}");
        // A shard of another scenario with the same name is refused by its content.
        let mut other = s.clone();
        other.delay += other.dt;
        run_sweep(&other, &req(Some((3, 3))), &base.join("other3")).unwrap();
        let mixed = [dirs[0].clone(), dirs[1].clone(), base.join("other3")];
        let e = merge(&mixed, &base.join("bad")).unwrap_err().to_string();
        assert!(e.contains("another sweep"), "{e}");
        // An --out among the inputs would overwrite a shard: refused, the shard intact.
        let before = std::fs::read(dirs[0].join("sweep.json")).unwrap();
        let e = merge(&dirs, &dirs[0]).unwrap_err().to_string();
        assert!(e.contains("one of the shards' folders"), "{e}");
        assert_eq!(std::fs::read(dirs[0].join("sweep.json")).unwrap(), before);
        std::fs::remove_dir_all(&base).ok();
    }

    #[test]
    fn margin_is_the_last_delay_before_the_first_failure() {
        let g = Grid {
            delay: vec![0.0, 0.1, 0.2, 0.3],
            predictor: vec![PredictorKind::Robust],
            k1: vec![1.0],
            k2: vec![1.0],
            disturbance: vec![1.0],
            seed: vec![0],
            jitter: 0.0,
        };
        let rows: Vec<Row> = g
            .points()
            .iter()
            .zip([0.01, 0.02, 0.09, 0.01])
            .map(|(p, e)| {
                let mut r = Row::new(
                    p,
                    &Summary {
                        prediction_rms: 0.0,
                        prediction_max: 0.0,
                        formation_rms: 0.0,
                        formation_max: 0.0,
                        formation_rms_before_switch: 0.0,
                        formation_rms_after_switch: e,
                        input: Default::default(),
                        separation: Default::default(),
                        safety: Default::default(),
                    },
                    false,
                );
                r.diverged = false;
                r
            })
            .collect();
        let (_, m) = margins(&g, &rows, 0.05);
        assert_eq!(m["robust"], Some(0.1), "the island at 0.3 s does not count");
        let (_, m) = margins(&g, &rows, 0.005);
        assert_eq!(m["robust"], None);
    }
}
