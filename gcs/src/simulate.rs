//! `gcs simulate`: runs a scenario on virtual time for one or every predictor and writes the
//! trace CSVs, the summary and the figures into an output folder.

use crate::config::Scenario;
use crate::metrics::{FollowerRow, Summary, Trace, TraceRow};
use crate::predictor::PredictorKind;
use crate::report::{render_figures, SummaryDoc};
use crate::world::World;
use anyhow::Context;
use std::path::{Path, PathBuf};

/// Runs `scenario` with `kind` and records every step.
pub fn simulate(scenario: &Scenario, kind: PredictorKind) -> (Summary, Trace) {
    let mut trace = Trace {
        rows: Vec::with_capacity(scenario.steps),
    };
    let summary = World::new(scenario, kind).run(|v| {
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
        });
    });
    (summary, trace)
}

/// True when every state and target in `row` is a finite number.
fn row_is_finite(row: &TraceRow) -> bool {
    row.leader.iter().all(|v| v.is_finite())
        && row
            .followers
            .iter()
            .all(|f| f.zeta.iter().chain(f.target.iter()).all(|v| v.is_finite()))
}

/// What `gcs simulate` produced.
#[derive(Debug)]
pub struct SimulateOutput {
    /// Metrics per predictor, in run order.
    pub results: Vec<(PredictorKind, Summary)>,
    /// Files written.
    pub files: Vec<PathBuf>,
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
    for &kind in kinds {
        let (summary, trace) = simulate(scenario, kind);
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
    Ok(SimulateOutput { results, files })
}
