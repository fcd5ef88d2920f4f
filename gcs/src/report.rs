//! What a run leaves behind: the per-step trace ([`station::metrics::Trace`]) as CSV, the
//! summary as JSON and as a table, and the paper's figures as PNG (Fig. 5 top and bottom, Figs. 6-7). Used by `gcs simulate` and, from
//! received telemetry, by the networked runtime.

use crate::plot::{render_png, Figure, Marker, PlotError, Series};
use serde::Serialize;
use station::chatter::InputSummary;
use station::metrics::{Summary, Trace};
use station::predictor::PredictorKind;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What `gcs simulate` produced.
#[derive(Debug)]
pub struct SimulateOutput {
    /// Metrics per predictor, in run order.
    pub results: Vec<(PredictorKind, Summary)>,
    /// Each follower's chattering measure per predictor, in run order.
    pub inputs: Vec<(PredictorKind, Vec<InputSummary>)>,
    /// Files written.
    pub files: Vec<PathBuf>,
    /// The formation error over time (followers stacked, as `formation_error.png` draws it)
    /// per predictor; empty for the streamed large fleets.
    pub formation: Vec<(PredictorKind, Vec<(f64, f64)>)>,
}

/// The JSON document `gcs simulate --json` prints and every run writes as `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct SummaryDoc {
    /// Scenario name.
    pub scenario: String,
    /// Metrics per predictor name.
    pub predictors: BTreeMap<String, Summary>,
    /// With several controllers (`gcs simulate`): metrics per controller name, then per
    /// predictor name; `predictors` are then the first controller's.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub controllers: BTreeMap<String, BTreeMap<String, Summary>>,
    /// With several controllers (`gcs simulate`): each follower's chattering measure, in
    /// follower order, per controller and predictor name.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub followers_input: BTreeMap<String, BTreeMap<String, Vec<InputSummary>>>,
}

impl SummaryDoc {
    /// A document from per-predictor results.
    pub fn new(scenario: &str, results: &[(PredictorKind, Summary)]) -> Self {
        Self {
            scenario: scenario.to_string(),
            predictors: results
                .iter()
                .map(|(k, s)| (k.name().to_string(), *s))
                .collect(),
            controllers: BTreeMap::new(),
            followers_input: BTreeMap::new(),
        }
    }

    /// A document from per-controller, per-predictor results; `predictors` are the first
    /// controller's.
    pub fn with_controllers(scenario: &str, results: &[(String, PredictorKind, Summary)]) -> Self {
        let first = results.first().map(|(c, _, _)| c.clone());
        let mut doc = Self::new(
            scenario,
            &results
                .iter()
                .filter(|(c, _, _)| Some(c) == first.as_ref())
                .map(|(_, k, s)| (*k, *s))
                .collect::<Vec<_>>(),
        );
        for (c, k, s) in results {
            doc.controllers
                .entry(c.clone())
                .or_default()
                .insert(k.name().to_string(), *s);
        }
        doc
    }

    /// Pretty JSON text.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("summary serializes")
    }
}

/// The prediction and formation error columns of one row of the summary tables.
fn error_columns(m: &Summary) -> String {
    format!(
        "{:>10.6} {:>10.6} {:>10.6} {:>10.6} {:>12.6} {:>12.6}",
        m.prediction_rms,
        m.prediction_max,
        m.formation_rms,
        m.formation_max,
        m.formation_rms_before_switch,
        m.formation_rms_after_switch
    )
}

/// A readable table of the summary, one row per predictor.
pub fn summary_table(scenario: &str, results: &[(PredictorKind, Summary)]) -> String {
    let mut s = format!(
        "scenario {scenario}: prediction error |zeta_o(t) - zeta_bar_o(t - r)|, formation error |p_i - p_o - L_i| [m]\n"
    );
    s.push_str(&format!(
        "{:<17} {:>10} {:>10} {:>10} {:>10} {:>12} {:>12}\n",
        "predictor", "pred rms", "pred max", "form rms", "form max", "form before", "form after"
    ));
    for (k, m) in results {
        s.push_str(&format!("{:<17} {}\n", k.name(), error_columns(m)));
    }
    s
}

/// The table of [`summary_table`] with the controller as a first column and the chattering
/// measure (the worst follower's total variation of force and torque per second) after the
/// formation error.
pub fn controller_table(scenario: &str, results: &[(String, PredictorKind, Summary)]) -> String {
    let mut s = format!(
        "scenario {scenario}: prediction error |zeta_o(t) - zeta_bar_o(t - r)|, formation error |p_i - p_o - L_i| [m], \
         followers' input total variation per second (worst follower) [N/s, N m/s]\n"
    );
    s.push_str(&format!(
        "{:<13} {:<17} {:>10} {:>10} {:>10} {:>10} {:>12} {:>12} {:>11} {:>11}\n",
        "controller",
        "predictor",
        "pred rms",
        "pred max",
        "form rms",
        "form max",
        "form before",
        "form after",
        "tv force",
        "tv torque"
    ));
    for (c, k, m) in results {
        s.push_str(&format!(
            "{:<13} {:<17} {} {:>11.4} {:>11.6}\n",
            c,
            k.name(),
            error_columns(m),
            m.input.force_tv_per_s,
            m.input.torque_tv_per_s,
        ));
    }
    s
}

/// Lowest value drawn on the log-scale error plots.
const LOG_FLOOR: f64 = 1e-5;

/// Renders the figures for `traces` into `dir` and returns the files written:
/// `prediction_error.png` and `formation_error.png` comparing every predictor (Fig. 5), and
/// `trajectories_<predictor>.png` for each (Figs. 6-7), the robots' positions at `switch` marked.
pub fn render_figures(
    dir: &Path,
    traces: &[(PredictorKind, &Trace)],
    switch: f64,
) -> Result<Vec<PathBuf>, PlotError> {
    let mut written = Vec::new();
    let comparison = |title: &str, y: &str, f: &dyn Fn(&Trace) -> Vec<(f64, f64)>| {
        // The CSV keeps the exact numbers; the figure floors them (`Series::new`).
        let series = traces
            .iter()
            .map(|(k, t)| Series::new(k.name(), f(t), Some(LOG_FLOOR)))
            .collect();
        Figure::errors_over_time(title, y, series, switch)
    };
    let fig = comparison(
        "Leader prediction error (Fig. 5 top)",
        "|zeta_o(t) - zeta_bar_o(t-r)|",
        &|t: &Trace| t.rows.iter().map(|r| (r.t, r.prediction_error)).collect(),
    );
    let path = dir.join("prediction_error.png");
    render_png(&path, &fig, 1200, 700)?;
    written.push(path);
    let fig = comparison(
        "Formation error (Fig. 5 bottom)",
        "|eps(t)| [m], followers stacked",
        &|t: &Trace| t.global_formation_error(),
    );
    let path = dir.join("formation_error.png");
    render_png(&path, &fig, 1200, 700)?;
    written.push(path);

    for (kind, trace) in traces {
        let n = trace.rows.first().map_or(0, |r| r.followers.len());
        let mut series = vec![Series::new(
            "leader",
            trace.rows.iter().map(|r| (r.leader[0], r.leader[1])),
            None,
        )];
        for i in 0..n {
            series.push(Series::new(
                format!("follower {}", i + 1),
                trace
                    .rows
                    .iter()
                    .map(|r| (r.followers[i].zeta[0], r.followers[i].zeta[1])),
                None,
            ));
        }
        let mut markers = Vec::new();
        if let Some(r) = trace.rows.iter().find(|r| r.t >= switch) {
            markers.push(Marker {
                label: format!("leader @ {switch} s"),
                x: r.leader[0],
                y: r.leader[1],
            });
            for (i, f) in r.followers.iter().enumerate() {
                markers.push(Marker {
                    label: format!("f{} @ {switch} s", i + 1),
                    x: f.zeta[0],
                    y: f.zeta[1],
                });
            }
        }
        let fig = Figure::paths(
            format!("Trajectories, {} predictor (Figs. 6-7)", kind.name()),
            series,
            markers,
        );
        let path = dir.join(format!("trajectories_{}.png", kind.name()));
        render_png(&path, &fig, 1000, 900)?;
        written.push(path);
    }
    Ok(written)
}
