//! Looking at a formation: the live web view served by `gcs up` / `gcs run --http ADDR`, the
//! replay of a finished run's folder (`gcs view DIR`), and the terminal status that redraws in
//! place.
//!
//! The control loop owns a [`Publisher`]: at most every [`PUBLISH_PERIOD`] it copies what the
//! status table shows (per vehicle: role, link, mode, round trip, rate, drops, formation error;
//! the leader, its prediction, each follower's slot) into a [`Snapshot`] and swaps it into a
//! `tokio::sync::watch` channel. That is all the loop does: it never waits for the web side and
//! never serializes. The server ([`server`]) turns each new snapshot into JSON once and hands
//! the latest to every stream; a slow client only ever sees the latest, and one that stops
//! reading is cut off. Nothing the server accepts can reach a vehicle: it answers GET (and HEAD)
//! only, and it holds no sender of frames.

pub mod map;
pub mod replay;
pub mod server;
pub mod tlog;
pub mod tty;

use crate::outputs::{mode_cell, role_name};
use serde::Serialize;
use station::ground::GroundStation;
use station::metrics::{Summary, TraceRow};
use station::predictor::PredictorKind;
use station::vehicles::Role;
use station::Scenario;
use std::net::SocketAddr;
use std::sync::Arc;
use tokio::sync::watch;

/// How often the control loop publishes a snapshot at most [s] (20 Hz).
pub const PUBLISH_PERIOD: f64 = 0.05;

/// The run a page shows, fixed for its whole length.
#[derive(Debug, Clone, Serialize)]
pub struct RunInfo {
    /// `live` (a running ground station) or `replay` (a finished run's folder, a tlog).
    pub mode: &'static str,
    /// What is shown: `station` (a ground station's own run, live or its folder) or `tlog`
    /// (a telemetry log of any tool).
    pub source: &'static str,
    /// Scenario name.
    pub scenario: String,
    /// The predictors shown (one for a networked run, every one `gcs simulate` ran).
    pub predictors: Vec<String>,
    /// The delay r [s].
    pub delay: Option<f64>,
    /// The scenario's length [s].
    pub duration: Option<f64>,
    /// Times at which a follower's offset starts to change [s], first offsets excluded.
    pub switches: Vec<f64>,
    /// Start of the metrics' window [s]: errors before it are shown but not in the RMS.
    pub metrics_from: f64,
    /// Number of followers.
    pub followers: usize,
    /// The folder (or file) a replay reads.
    pub dir: Option<String>,
    /// The first row is the formation's leader (false for a tlog without its scenario).
    pub leader: bool,
    /// Latitude and longitude [deg] of the local frame's origin, when known: the scenario's
    /// `home`, or a tlog's first home.
    pub home: Option<[f64; 2]>,
    /// The map tiles' URL template (`--tiles`), if any.
    pub tiles: Option<String>,
}

impl RunInfo {
    /// The live view of `scenario` run with `predictor`.
    pub fn live(scenario: &Scenario, predictor: PredictorKind) -> Self {
        Self {
            mode: "live",
            scenario: scenario.name.clone(),
            predictors: vec![predictor.name().to_string()],
            delay: Some(scenario.delay),
            duration: Some(scenario.steps as f64 * scenario.dt),
            switches: switch_times(scenario),
            metrics_from: scenario.metrics.from,
            followers: scenario.followers.len(),
            dir: None,
            source: "station",
            leader: true,
            home: Some([scenario.home.lat(), scenario.home.lon()]),
            tiles: None,
        }
    }
}

/// Every time a follower's offset starts to change, in order, without repeats.
pub fn switch_times(scenario: &Scenario) -> Vec<f64> {
    let mut at: Vec<f64> = scenario
        .followers
        .iter()
        .flat_map(|f| f.schedule.changes().iter().skip(1).map(|c| c.at))
        .collect();
    at.sort_by(f64::total_cmp);
    at.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    at
}

/// One vehicle as the page's table and field show it.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct VehicleView {
    /// System id.
    pub sysid: u8,
    /// `leader`, `follower1`, ...
    pub role: String,
    /// Link state: `waiting`, `up`, `lost`, ...
    pub link: String,
    /// The status table's mode cell.
    pub mode: String,
    /// A vehicle on standard telemetry: the rate its position really arrives at, what its
    /// SYS_STATUS says of its pre-arm checks, and its firmware's own words for a refusal
    /// (empty for ours).
    pub note: String,
    /// Latest round trip [ms] (TIMESYNC).
    pub rtt_ms: Option<f64>,
    /// Messages per second.
    pub rate: f64,
    /// Messages received.
    pub received: u64,
    /// Frames claiming its id that were dropped.
    pub drops: u64,
    /// How far its telemetry is behind its own clock [ms].
    pub lag_ms: f64,
    /// Position (x, y) [m].
    pub pos: Option<[f64; 2]>,
    /// A follower's slot, leader position plus its offset L_i(t) [m].
    pub slot: Option<[f64; 2]>,
    /// The target the follower tracks (the prediction that landed plus L_i) [m].
    pub target: Option<[f64; 2]>,
    /// Latest formation error |p_i - p_o - L_i| [m].
    pub formation_error: Option<f64>,
    /// RMS of its formation error over the metrics' window so far [m].
    pub formation_rms: Option<f64>,
    /// Samples in that RMS.
    pub samples: u64,
}

/// The closest pair of vehicles now.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct SeparationView {
    /// Their system ids.
    pub sysids: [u8; 2],
    /// Their distance [m].
    pub distance: f64,
}

/// How well the ground station keeps up, as the status table's `loop` line.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Default)]
pub struct LoadView {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks more than two setpoint periods late.
    pub late_ticks: u64,
    /// Largest lateness of a tick [ms].
    pub max_lateness_ms: f64,
    /// Largest receive backlog [frames].
    pub max_backlog: u64,
    /// Largest vehicle telemetry lag [ms].
    pub vehicle_lag_max_ms: f64,
    /// Overload degrades the run.
    pub degraded: bool,
}

/// What the page shows at one moment of a live run.
#[derive(Debug, Clone, Serialize, PartialEq, Default)]
pub struct Snapshot {
    /// Counts the snapshots published.
    pub seq: u64,
    /// Scenario time [s] of the sample shown (the latest row of `formation.csv`); none while
    /// waiting for the vehicles.
    pub t: Option<f64>,
    /// The run is over: this is the last snapshot, its summary the run's.
    pub finished: bool,
    /// The leader's zeta `[x, y, vx, vy]`.
    pub leader: Option<[f64; 4]>,
    /// Where the predictor says the leader will be at t + r (what is being sent now).
    pub prediction: Option<[f64; 2]>,
    /// The prediction that lands now, `zeta_bar_o(t - r)` (x, y).
    pub arrived: Option<[f64; 2]>,
    /// `|zeta_o(t) - zeta_bar_o(t - r)|`.
    pub prediction_error: Option<f64>,
    /// `|eps(t)|`, every follower's formation error stacked (Fig. 5 bottom) [m].
    pub formation_error: Option<f64>,
    /// The metrics so far, as `summary.json` will have them at the end.
    pub summary: Option<Summary>,
    /// The closest pair of vehicles at the last tick, from the positions the ground station
    /// knows: their system ids and distance [m] (the run's smallest is in `summary`).
    pub separation: Option<SeparationView>,
    /// The loop's lateness.
    pub load: LoadView,
    /// Leader first, then the followers in the scenario's order.
    pub vehicles: Vec<VehicleView>,
    /// The operator paused the scenario's clock (hold all).
    pub paused: bool,
    /// The operator's last actions (at most [`OPERATOR_SHOWN`]), oldest first.
    pub operator: Vec<OperatorView>,
}

/// How many of the operator's actions a snapshot carries.
pub const OPERATOR_SHOWN: usize = 20;

/// One of the operator's actions as the page shows it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct OperatorView {
    /// Station time [s].
    pub at: f64,
    /// The action (`hold_all`, `hold` with its `sysid`, ...).
    pub action: station::ground::OperatorAction,
    /// Its words, as in the event log.
    pub label: String,
}

/// The live view's channel: the control loop's side.
#[derive(Clone)]
pub struct LiveView {
    info: Arc<RunInfo>,
    tx: Arc<watch::Sender<Arc<Snapshot>>>,
}

impl std::fmt::Debug for LiveView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveView")
            .field("scenario", &self.info.scenario)
            .finish_non_exhaustive()
    }
}

impl LiveView {
    /// A channel for a live run described by `info`.
    pub fn new(info: RunInfo) -> Self {
        Self {
            info: Arc::new(info),
            tx: Arc::new(watch::Sender::new(Arc::new(Snapshot::default()))),
        }
    }

    /// What the run is.
    pub fn info(&self) -> &RunInfo {
        &self.info
    }

    /// A receiver of the latest snapshot.
    pub fn subscribe(&self) -> watch::Receiver<Arc<Snapshot>> {
        self.tx.subscribe()
    }

    /// Publishes `snapshot` as the latest: a swap, never waiting for the web side.
    pub fn send(&self, snapshot: Snapshot) {
        self.tx.send_replace(Arc::new(snapshot));
    }

    /// The control loop's publisher.
    pub fn publisher(&self, scenario: &Scenario) -> Publisher {
        Publisher {
            tx: self.tx.clone(),
            next: 0.0,
            seq: 0,
            rows_seen: 0,
            from: scenario.metrics.from,
            rms: vec![(0.0, 0); scenario.followers.len()],
        }
    }
}

/// Publishes snapshots from the control loop: cheap, never blocking.
#[derive(Debug)]
pub struct Publisher {
    tx: Arc<watch::Sender<Arc<Snapshot>>>,
    next: f64,
    seq: u64,
    rows_seen: usize,
    from: f64,
    /// Per follower: sum of squared formation errors and count, over the metrics' window.
    rms: Vec<(f64, u64)>,
}

impl Publisher {
    /// Publishes a snapshot of `station` at station time `now` if [`PUBLISH_PERIOD`] has gone
    /// by since the last one.
    pub fn publish(&mut self, now: f64, station: &GroundStation) {
        if now < self.next {
            return;
        }
        // On the period's own grid, so ticks every 20 ms give every 50 ms, not every 60 ms.
        self.next = (self.next + PUBLISH_PERIOD).max(now);
        self.send(now, station, false);
    }

    /// Publishes the last snapshot: the run is over.
    pub fn finish(&mut self, now: f64, station: &GroundStation) {
        self.send(now, station, true);
    }

    fn send(&mut self, now: f64, station: &GroundStation, finished: bool) {
        let snapshot = self.snapshot(now, station, finished);
        // `send_replace` stores the value whether or not anyone is subscribed, and never waits.
        self.tx.send_replace(Arc::new(snapshot));
    }

    /// The snapshot of `station` at `now`.
    pub fn snapshot(&mut self, now: f64, station: &GroundStation, finished: bool) -> Snapshot {
        self.seq += 1;
        let rows = &station.trace().rows;
        for r in &rows[self.rows_seen.min(rows.len())..] {
            if r.t >= self.from {
                for (acc, f) in self.rms.iter_mut().zip(&r.followers) {
                    acc.0 += f.formation_error * f.formation_error;
                    acc.1 += 1;
                }
            }
        }
        self.rows_seen = rows.len();
        let row = rows.last();
        // The time of the sample shown (a trace row), else the scenario's clock.
        let t = row.map(|r| r.t).or(station.scenario_time(now));
        let formation = station.formation();
        let leader = row.map(|r| r.leader);
        let mut vehicles = Vec::with_capacity(station.vehicles().len());
        for (id, v) in station.vehicles() {
            let telemetry_pos = v.telemetry.map(|(_, tel)| tel.position);
            let mut view = VehicleView {
                sysid: *id,
                role: role_name(v.role),
                link: v.state().name().to_string(),
                mode: mode_cell(&v.mode_label(), station.commander().vehicles().get(id)),
                note: crate::outputs::vehicle_note(station, *id),
                rtt_ms: v.rtt.map(|r| r * 1e3),
                rate: v.rate,
                received: v.received,
                drops: v.drops.total(),
                lag_ms: v.lag.now * 1e3,
                pos: telemetry_pos,
                ..VehicleView::default()
            };
            match v.role {
                Role::Leader => {
                    if let Some(l) = leader {
                        view.pos = Some([l[0], l[1]]);
                    }
                }
                Role::Follower(i) => {
                    if let Some(f) = row.and_then(|r| r.followers.get(i)) {
                        view.pos = Some([f.zeta[0], f.zeta[1]]);
                        view.target = Some([f.target[0], f.target[1]]);
                        view.formation_error = Some(f.formation_error);
                    }
                    if let (Some(l), Some(r)) = (leader, row) {
                        let off = formation.offset(i, r.t);
                        view.slot = Some([l[0] + off[0], l[1] + off[1]]);
                    }
                    if let Some(&(sum, n)) = self.rms.get(i) {
                        view.samples = n;
                        view.formation_rms = (n > 0).then(|| (sum / n as f64).sqrt());
                    }
                }
            }
            vehicles.push(view);
        }
        // Leader first, followers in the scenario's order (the station keys them by id).
        vehicles.sort_by_key(|v| match station.vehicles()[&v.sysid].role {
            Role::Leader => 0,
            Role::Follower(i) => i + 1,
        });
        let load = station.load();
        let p = formation.prediction();
        Snapshot {
            seq: self.seq,
            t,
            finished,
            leader: leader.map(|l| [l[0], l[1], l[2], l[3]]),
            prediction: row.map(|_| [p[0], p[1]]),
            arrived: row.map(|r| [r.prediction[0], r.prediction[1]]),
            prediction_error: row.map(|r| r.prediction_error),
            formation_error: row.map(TraceRow::stacked_error),
            summary: (self.rms.iter().any(|r| r.1 > 0)).then(|| station.summary()),
            separation: station
                .separation_now()
                .map(|(a, b, distance)| SeparationView {
                    sysids: [a, b],
                    distance,
                }),
            load: LoadView {
                ticks: load.ticks,
                late_ticks: load.late_ticks,
                max_lateness_ms: load.max_lateness * 1e3,
                max_backlog: load.max_backlog,
                vehicle_lag_max_ms: station.max_vehicle_lag() * 1e3,
                degraded: station.degraded(),
            },
            vehicles,
            paused: station.paused(),
            operator: {
                let log = station.operator_log();
                log[log.len().saturating_sub(OPERATOR_SHOWN)..]
                    .iter()
                    .map(|&(at, action)| OperatorView {
                        at,
                        action,
                        label: action.label(),
                    })
                    .collect()
            },
        }
    }
}

/// Where the view listens, from `--http ADDR` and `--http-public`.
#[derive(Debug, Clone, clap::Args, Default)]
pub struct HttpArgs {
    /// Serve the live web view on this address, e.g. 127.0.0.1:8080 (port 0: any free port;
    /// the URL is printed). Read-only: nothing on it can command a vehicle.
    #[arg(long, value_name = "ADDR")]
    pub http: Option<String>,
    /// Allow --http on an address other than loopback (anyone who reaches it sees the fleet).
    #[arg(long, requires = "http")]
    pub http_public: bool,
    /// Draw map tiles under the vehicles, from this XYZ (slippy map, Web Mercator) URL
    /// template, e.g. http://127.0.0.1:8081/{z}/{x}/{y}.png. Without it no tile server is
    /// contacted.
    #[arg(long, requires = "http", value_name = "URL_TEMPLATE")]
    pub tiles: Option<String>,
}

impl HttpArgs {
    /// The address to listen on, if any, checked: loopback unless `--http-public`.
    pub fn addr(&self) -> anyhow::Result<Option<SocketAddr>> {
        self.http
            .as_deref()
            .map(|a| listen_addr(a, self.http_public))
            .transpose()
    }

    /// `--tiles`, checked ([`map::Tiles::parse`]).
    pub fn tiles(&self) -> anyhow::Result<Option<map::Tiles>> {
        self.tiles.as_deref().map(map::Tiles::parse).transpose()
    }
}

/// Parses `text` (`HOST:PORT`, `:PORT` or `PORT`, host defaulting to 127.0.0.1) and refuses an
/// address that is not loopback unless `public`.
pub fn listen_addr(text: &str, public: bool) -> anyhow::Result<SocketAddr> {
    let t = text.trim();
    let full = if t.parse::<u16>().is_ok() {
        format!("127.0.0.1:{t}")
    } else if let Some(port) = t.strip_prefix(':') {
        format!("127.0.0.1:{port}")
    } else {
        t.replace("localhost:", "127.0.0.1:")
    };
    let addr: SocketAddr = full.parse().map_err(|_| {
        anyhow::anyhow!(
            "--http {text:?}: expected HOST:PORT with an IP address, e.g. 127.0.0.1:8080"
        )
    })?;
    if !addr.ip().is_loopback() && !public {
        anyhow::bail!(
            "--http {addr} is not a loopback address: anyone who can reach it would see the \
             fleet; add --http-public to serve it there anyway"
        );
    }
    Ok(addr)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_by_default_public_only_when_asked() {
        assert_eq!(
            listen_addr("0", false).unwrap(),
            "127.0.0.1:0".parse().unwrap()
        );
        assert_eq!(
            listen_addr(":8080", false).unwrap(),
            "127.0.0.1:8080".parse().unwrap()
        );
        assert_eq!(
            listen_addr("localhost:9", false).unwrap(),
            "127.0.0.1:9".parse().unwrap()
        );
        assert!(listen_addr("[::1]:0", false).is_ok());
        let e = listen_addr("0.0.0.0:8080", false).unwrap_err().to_string();
        assert!(e.contains("--http-public"), "{e}");
        assert!(listen_addr("0.0.0.0:8080", true).is_ok());
        assert!(listen_addr("example:80", true).is_err());
        assert!(listen_addr("127.0.0.1", false).is_err());
    }

    #[test]
    fn switches_of_the_paper_scenario() {
        let s = Scenario::paper();
        let at = switch_times(&s);
        assert_eq!(at, vec![s.metrics.switch]);
    }
}
