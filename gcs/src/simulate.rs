//! `gcs simulate`: runs a scenario on virtual time for one or every predictor and writes the
//! trace CSVs, the summary and the figures into an output folder.

use crate::plot::{Figure, Series};
use crate::report::{render_figures, SimulateOutput, SummaryDoc};
use crate::world::World;
use anyhow::Context;
use rayon::prelude::*;
use station::chatter::InputSummary;
use station::config::Scenario;
use station::metrics::{FollowerRow, Summary, Trace, TraceRow};
use station::predictor::PredictorKind;
use std::path::{Path, PathBuf};

/// Runs `scenario` with `kind` and records every step.
pub fn simulate(scenario: &Scenario, kind: PredictorKind) -> (Summary, Trace) {
    let (summary, trace, _) = simulate_with_inputs(scenario, kind);
    (summary, trace)
}

/// [`simulate`], and each follower's chattering measure.
pub fn simulate_with_inputs(
    scenario: &Scenario,
    kind: PredictorKind,
) -> (Summary, Trace, Vec<InputSummary>) {
    let mut trace = Trace {
        rows: Vec::with_capacity(scenario.steps),
    };
    let mut world = World::new(scenario, kind);
    let summary = world.run(|v| {
        trace.rows.push(TraceRow {
            t: v.t,
            leader: v.leader_zeta,
            prediction: v.prediction_arrived,
            prediction_error: v.prediction_error,
            followers: v
                .followers
                .iter()
                .map(|f| FollowerRow {
                    zeta: f.zeta,
                    target: f.target,
                    formation_error: f.formation_error,
                })
                .collect(),
            separation: v.separation,
        });
    });
    (summary, trace, world.inputs())
}

/// True when every state and target in `row` is a finite number.
fn row_is_finite(row: &TraceRow) -> bool {
    row.leader.iter().all(|v| v.is_finite())
        && row
            .followers
            .iter()
            .all(|f| f.zeta.iter().chain(f.target.iter()).all(|v| v.is_finite()))
}

/// Runs every predictor in `kinds`, writes `trace_<predictor>.csv`, `summary.json` and the
/// figures into `out`.
pub fn run_simulate(
    scenario: &Scenario,
    kinds: &[PredictorKind],
    out: &Path,
) -> anyhow::Result<SimulateOutput> {
    // Large fleets: both cores, the trace streamed to disk (gcs/src/fleetsim.rs).
    if scenario.followers.len() > crate::fleetsim::STREAMED_ABOVE {
        return crate::fleetsim::run_simulate(scenario, kinds, out);
    }
    std::fs::create_dir_all(out)
        .with_context(|| format!("creating output folder {}", out.display()))?;
    let mut results = Vec::new();
    let mut traces = Vec::new();
    let mut files = Vec::new();
    let mut inputs = Vec::new();
    for &kind in kinds {
        let (summary, trace, followers) = simulate_with_inputs(scenario, kind);
        inputs.push((kind, followers));
        if let Some(row) = trace.rows.iter().find(|r| !row_is_finite(r)) {
            anyhow::bail!(
                "the run with predictor {} diverged: a state is not finite at t = {} s; lower \
                 the controller gains or time.step",
                kind.name(),
                row.t
            );
        }
        let path = out.join(format!("trace_{}.csv", kind.name()));
        trace
            .save_csv(&path)
            .with_context(|| format!("writing {}", path.display()))?;
        files.push(path);
        results.push((kind, summary));
        traces.push((kind, trace));
    }
    let doc = SummaryDoc::new(&scenario.name, &results);
    let path = out.join("summary.json");
    std::fs::write(&path, doc.to_json() + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    files.push(path);
    let refs: Vec<_> = traces.iter().map(|(k, t)| (*k, t)).collect();
    files.extend(render_figures(out, &refs, scenario.metrics.switch).context("rendering figures")?);
    let formation = traces
        .iter()
        .map(|(k, t)| (*k, t.global_formation_error()))
        .collect();
    Ok(SimulateOutput {
        results,
        inputs,
        files,
        formation,
    })
}

/// Which controllers `gcs simulate` runs: every robot on one discretization, or each robot on
/// the one its scenario file names (`scenario`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerChoice {
    /// Every robot on this discretization.
    All(vehicle_sim::ControllerKind),
    /// Each robot as the scenario file says (`controller.kind`, its own `controller`).
    Scenario,
}

impl ControllerChoice {
    /// The name in tables, JSON and output folders.
    pub fn name(self) -> &'static str {
        match self {
            ControllerChoice::All(k) => k.name(),
            ControllerChoice::Scenario => "scenario",
        }
    }

    /// `scenario` with this choice applied to every robot; `stock-rover` and `px4-rover`,
    /// followers' laws, to the followers only (the leader keeps its own, so that the
    /// comparison changes only the followers' controller).
    pub fn apply(self, scenario: &Scenario) -> Scenario {
        let mut s = scenario.clone();
        if let ControllerChoice::All(kind) = self {
            if !kind.is_stock() {
                s.leader.vehicle.controller = kind;
            }
            for f in &mut s.followers {
                f.robot.vehicle.controller = kind;
            }
        }
        s
    }
}

impl std::str::FromStr for ControllerChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "scenario" {
            return Ok(ControllerChoice::Scenario);
        }
        s.parse().map(ControllerChoice::All).map_err(
            |_: vehicle_sim::controller::UnknownController| {
                format!(
                    "unknown controller `{s}` (allowed: sta, implicit-sta, stock-rover, px4-rover, scenario)"
                )
            },
        )
    }
}

/// Each follower's chattering measure (in follower order) by controller and predictor name.
pub type FollowersInput =
    std::collections::BTreeMap<String, std::collections::BTreeMap<String, Vec<InputSummary>>>;

/// What `gcs simulate` produced over several controllers.
#[derive(Debug)]
pub struct ControllersOutput {
    /// Metrics per controller and predictor, in run order.
    pub results: Vec<(String, PredictorKind, Summary)>,
    /// Each follower's chattering measure, by controller and predictor name.
    pub inputs: FollowersInput,
    /// Files written.
    pub files: Vec<PathBuf>,
}

/// [`run_simulate`] once per controller: the first controller's outputs go into `out` (for
/// `sta`, exactly today's files), every other one's into `out/<controller>/`; `summary.json`
/// in `out` then holds every controller's metrics too.
pub fn run_simulate_controllers(
    scenario: &Scenario,
    controllers: &[ControllerChoice],
    kinds: &[PredictorKind],
    out: &Path,
) -> anyhow::Result<ControllersOutput> {
    let mut results = Vec::new();
    let mut files = Vec::new();
    let mut inputs = FollowersInput::new();
    let mut formation = Vec::new();
    // The controllers' runs are independent: run side by side, collected in order, so the
    // outputs are those of running them one after the other.
    let runs: Vec<anyhow::Result<SimulateOutput>> = controllers
        .par_iter()
        .enumerate()
        .map(|(i, c)| {
            let dir = if i == 0 {
                out.to_path_buf()
            } else {
                out.join(c.name())
            };
            run_simulate(&c.apply(scenario), kinds, &dir)
                .with_context(|| format!("controller {}", c.name()))
        })
        .collect();
    for (c, o) in controllers.iter().zip(runs) {
        let o = o?;
        results.extend(
            o.results
                .into_iter()
                .map(|(k, s)| (c.name().to_string(), k, s)),
        );
        for (k, f) in o.inputs {
            inputs
                .entry(c.name().to_string())
                .or_default()
                .insert(k.name().to_string(), f);
        }
        files.extend(o.files);
        for (k, points) in o.formation {
            formation.push((format!("{} / {}", c.name(), k.name()), points));
        }
    }
    if controllers.len() > 1 && !formation.is_empty() {
        let path = out.join("controllers_formation_error.png");
        render_controllers_figure(&path, &formation, scenario.metrics.switch)
            .context("rendering the controllers' figure")?;
        files.push(path);
    }
    let mut doc = SummaryDoc::with_controllers(&scenario.name, &results);
    doc.followers_input = inputs.clone();
    let path = out.join("summary.json");
    std::fs::write(&path, doc.to_json() + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(ControllersOutput {
        results,
        inputs,
        files,
    })
}

/// One figure of every controller's and predictor's formation error over time
/// (`controllers_formation_error.png`: how much of it the predictor and how much the
/// controller makes).
pub fn render_controllers_figure(
    path: &Path,
    formation: &[(String, Vec<(f64, f64)>)],
    switch: f64,
) -> Result<(), crate::plot::PlotError> {
    let series = formation
        .iter()
        .map(|(label, points)| Series::new(label.clone(), points.iter().copied(), Some(1e-6)))
        .collect();
    let fig = Figure::errors_over_time(
        "Formation error by followers' controller and predictor",
        "|eps(t)| [m], followers stacked",
        series,
        switch,
    );
    crate::plot::render_png(path, &fig, 1400, 800)
}

/// The controllers `gcs simulate --controller` asks for: those given, or by default every
/// one (`sta`, `implicit-sta`, `stock-rover`, `px4-rover`).
pub fn controller_choices(choice: &[ControllerChoice]) -> Vec<ControllerChoice> {
    if !choice.is_empty() {
        return choice.to_vec();
    }
    vehicle_sim::ControllerKind::ALL
        .into_iter()
        .map(ControllerChoice::All)
        .collect()
}
