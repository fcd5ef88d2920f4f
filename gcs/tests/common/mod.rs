//! What the network-world tests share: a scratch folder per test, the world's configuration
//! and the readers of a run's outcome, formation CSV and event log.

#![allow(dead_code)]

use gcs::driver::DriverConfig;
use gcs::netsim::{LinkFaults, NetWorldConfig, NetWorldOutcome};
use station::commander::VehicleCommand;
use station::{PredictorKind, Scenario};
use std::path::{Path, PathBuf};
use vehicle_sim::RuntimeConfig;

/// An empty folder of this process for the test `name` of the suite `suite`.
pub fn scratch(suite: &str, name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("formation-{suite}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// The text of `configs/paper.toml`, the paper's scenario.
pub fn paper_text() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/paper.toml"))
        .expect("configs/paper.toml")
}

/// A network world of `scenario` on `predictor`, the default station and vehicles, with
/// `follower_links` (none: the scenario's links), writing into `out`.
pub fn net_config(
    out: PathBuf,
    scenario: Scenario,
    predictor: PredictorKind,
    follower_links: Vec<LinkFaults>,
) -> NetWorldConfig {
    NetWorldConfig {
        driver: DriverConfig::simulated(scenario, predictor),
        runtime: RuntimeConfig::default(),
        follower_links,
        out,
    }
}

/// `(t, [e_f1, e_f2, ...])` for every row of the formation CSV in `dir`.
pub fn formation_rows(dir: &Path) -> Vec<(f64, Vec<f64>)> {
    let text = std::fs::read_to_string(dir.join("formation.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let cols: Vec<usize> = header
        .iter()
        .enumerate()
        .filter(|(_, h)| h.ends_with("_formation_error"))
        .map(|(i, _)| i)
        .collect();
    lines
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            (v[0], cols.iter().map(|&c| v[c]).collect())
        })
        .collect()
}

/// The run's events.log in `dir`.
pub fn events(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("events.log")).unwrap()
}

/// Station time of the first line of `log` (an events.log) that contains `what`.
pub fn first_event(log: &str, what: &str) -> f64 {
    log.lines()
        .find(|l| l.contains(what))
        .and_then(|l| l.split_whitespace().next()?.parse::<f64>().ok())
        .unwrap_or_else(|| panic!("no `{what}` in\n{log}"))
}

/// The command handshake of vehicle `id` in the outcome `o`.
pub fn command(o: &NetWorldOutcome, id: u8) -> &VehicleCommand {
    o.net.vehicles[&id]
        .command
        .as_ref()
        .unwrap_or_else(|| panic!("vehicle {id} has no command handshake"))
}

/// The station times of the event-log lines in `dir` that `pick` picks.
pub fn event_times(dir: &Path, pick: impl Fn(&str) -> bool) -> Vec<f64> {
    events(dir)
        .lines()
        .filter(|l| pick(l))
        .filter_map(|l| l.split_whitespace().next()?.parse().ok())
        .collect()
}
