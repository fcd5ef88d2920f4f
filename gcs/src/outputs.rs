//! The files a networked run writes, whether in real time (`gcs up`, `gcs run`) or in the
//! network world on virtual time (`gcs simulate --network`): the telemetry log (`.tlog`, every
//! frame sent and received), the formation CSV, the event log while the run goes, and at the
//! end `summary.json`, `vehicles.json` and the figures. Also the once-a-second status table.
//! Times come in from the caller: the tlog's timestamps are whatever clock the shell runs on.

use crate::report::{render_figures, SummaryDoc};
use anyhow::Context;
use proto::tlog::TlogWriter;
use proto::transport::TransportStats;
use serde::Serialize;
use station::commander::{CommandEvent, ExitResult, HoldCause, Phase, VehicleCommand};
use station::config::Scenario;
use station::ground::{GroundStation, StationEvent};
use station::load::LoopLoad;
use station::metrics::write_csv_header;
use station::metrics::Summary;
use station::predictor::PredictorKind;
use station::vehicles::{Drops, LinkState, Role, TelemetryLag};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Per-vehicle figures at the end of a run.
#[derive(Debug, Clone, Serialize)]
pub struct VehicleReport {
    /// Role in the formation.
    pub role: String,
    /// Link state at the end.
    pub link: String,
    /// Messages received.
    pub received: u64,
    /// Receive rate over the last second [msg/s].
    pub rate: f64,
    /// Last measured round-trip delay [s] (TIMESYNC), null if never measured.
    pub rtt: Option<f64>,
    /// Mean of all round-trip measurements [s].
    pub rtt_mean: Option<f64>,
    /// Number of round-trip measurements.
    pub rtt_samples: u64,
    /// Times it came back after being lost.
    pub reconnects: u64,
    /// Times its route moved to a new address after the old one fell silent.
    pub route_moves: u64,
    /// Frames claiming its id that were dropped, by reason.
    pub drops: Drops,
    /// How far its telemetry fell behind its own clock [s].
    pub lag: TelemetryLag,
    /// The command handshake: phase, tries, last answer, the exit's HOLD.
    pub command: Option<VehicleCommand>,
    /// A vehicle on standard telemetry (external leader, stock follower): samples taken and
    /// refused by reason ([`station::external`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gates: Option<station::external::GateCounters>,
    /// Its stream requests: what it is asked for and how it answered.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub streams: Option<station::streams::VehicleStreams>,
    /// A stock follower's failsafe parameters, as read and set ([`station::failsafe`]).
    pub failsafe: Option<station::failsafe::VehicleFailsafe>,
}

/// What a networked run produced.
#[derive(Debug)]
pub struct NetOutcome {
    /// Metrics computed from telemetry.
    pub summary: Summary,
    /// Per-vehicle figures by system id.
    pub vehicles: BTreeMap<u8, VehicleReport>,
    /// True when the run was stopped before the scenario's end.
    pub interrupted: bool,
    /// How well the ground station kept up.
    pub load: LoopLoad,
    /// True when overload degraded the run (see [`GroundStation::degraded`]).
    pub degraded: bool,
    /// Files written.
    pub files: Vec<PathBuf>,
    /// Files that stopped being written during the run, with why (a full disk): the run went
    /// on without them.
    pub stopped_files: Vec<String>,
    /// Whether a follower's formation error went past the bound the scenario implies, and
    /// which, how far, when ([`GroundStation::diverged`]).
    pub diverged: Option<String>,
}

/// A link's counters as the reports show them: its name (the endpoint) and its stats.
pub type LinkStats = (String, TransportStats);

/// Called with every frame logged (e.g. to forward the whole stream to another tool).
pub type FrameTap = Box<dyn FnMut(&[u8]) + Send>;

/// The files written while a run goes. A file whose write fails (a full disk, a device
/// error) is stopped, not the run: the failure is logged once (in `events.log` when that still
/// takes lines), the control goes on, and the end-of-run reports are still attempted
/// ([`RunOutputs::stopped`]).
pub struct RunOutputs {
    dir: PathBuf,
    tlog: TlogWriter<File>,
    csv: BufWriter<File>,
    events: BufWriter<File>,
    tap: Option<FrameTap>,
    written_rows: usize,
    logged_drops: String,
    /// Why each stopped file stopped, by [`Sink`].
    stopped: [Option<String>; 3],
}

/// The files [`RunOutputs`] writes as the run goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sink {
    Tlog = 0,
    Csv = 1,
    Events = 2,
}

impl Sink {
    fn file(self) -> &'static str {
        match self {
            Sink::Tlog => "telemetry.tlog",
            Sink::Csv => "formation.csv",
            Sink::Events => "events.log",
        }
    }
}

impl std::fmt::Debug for RunOutputs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunOutputs")
            .field("dir", &self.dir)
            .finish_non_exhaustive()
    }
}

impl RunOutputs {
    /// Creates `dir` and the files of a run of `followers` followers in it.
    pub fn create(dir: &Path, followers: usize) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating output folder {}", dir.display()))?;
        let create = |name: &str| -> anyhow::Result<BufWriter<File>> {
            let p = dir.join(name);
            Ok(BufWriter::new(
                File::create(&p).with_context(|| format!("creating {}", p.display()))?,
            ))
        };
        let tlog_path = dir.join("telemetry.tlog");
        let mut out = Self {
            dir: dir.to_path_buf(),
            tlog: TlogWriter::create(&tlog_path)
                .with_context(|| format!("creating {}", tlog_path.display()))?,
            csv: create("formation.csv")?,
            events: create("events.log")?,
            tap: None,
            written_rows: 0,
            logged_drops: String::new(),
            stopped: [None, None, None],
        };
        write_csv_header(&mut out.csv, followers)?;
        Ok(out)
    }

    fn live(&self, sink: Sink) -> bool {
        self.stopped[sink as usize].is_none()
    }

    /// Takes the outcome of a write to `sink`: a failure stops that file, once, with an event.
    fn check(&mut self, sink: Sink, r: std::io::Result<()>) {
        let Err(e) = r else { return };
        if !self.live(sink) {
            return;
        }
        let why = format!("{}: {e}", sink.file());
        tracing::error!("{why}: the file is stopped, the run goes on");
        self.stopped[sink as usize] = Some(why.clone());
        if sink != Sink::Events {
            let r = writeln!(self.events, "STOPPED {why}; the run goes on without it")
                .and_then(|()| self.events.flush());
            self.check(Sink::Events, r);
        }
    }

    /// The files stopped so far, each with why.
    pub fn stopped(&self) -> Vec<String> {
        self.stopped.iter().flatten().cloned().collect()
    }

    /// Hands every logged frame to `tap` too.
    pub fn set_tap(&mut self, tap: FrameTap) {
        self.tap = Some(tap);
    }

    /// Logs one frame, sent or received, at `unix_micros`.
    pub fn frame(&mut self, unix_micros: u64, bytes: &[u8]) -> anyhow::Result<()> {
        self.log_frame(unix_micros, bytes)?;
        if let Some(tap) = &mut self.tap {
            tap(bytes);
        }
        Ok(())
    }

    /// Logs one frame in the tlog only, not handing it to the tap.
    pub fn log_frame(&mut self, unix_micros: u64, bytes: &[u8]) -> anyhow::Result<()> {
        if self.live(Sink::Tlog) {
            let r = self.tlog.write(unix_micros, bytes);
            self.check(Sink::Tlog, r);
        }
        Ok(())
    }

    /// One line of the event log.
    pub fn event(&mut self, line: &str) -> anyhow::Result<()> {
        if self.live(Sink::Events) {
            let r = writeln!(self.events, "{line}");
            self.check(Sink::Events, r);
        }
        Ok(())
    }

    /// Logs the station's new events and appends its new trace rows to the CSV.
    pub fn record(&mut self, station: &mut GroundStation) -> anyhow::Result<()> {
        for (at, ev) in station.take_events() {
            let line = event_line(at, &ev);
            tracing::info!("{line}");
            self.event(&line)?;
        }
        let rows = &station.trace().rows;
        if self.live(Sink::Csv) {
            let mut r = Ok(());
            for row in &rows[self.written_rows..] {
                r = row.write_csv(&mut self.csv);
                if r.is_err() {
                    break;
                }
            }
            self.check(Sink::Csv, r);
        }
        self.written_rows = rows.len();
        Ok(())
    }

    /// Writes the drop counters to the event log when they changed, so a crash loses at most
    /// the last second of them too.
    pub fn drops(
        &mut self,
        now: f64,
        station: &GroundStation,
        links: &[LinkStats],
    ) -> anyhow::Result<()> {
        let drops = drops_line(station, links);
        if drops != self.logged_drops {
            self.event(&format!("{now:.3} drops {drops}"))?;
            self.logged_drops = drops;
        }
        Ok(())
    }

    /// Pushes everything written so far to the files (those still written).
    pub fn flush(&mut self) -> anyhow::Result<()> {
        if self.live(Sink::Tlog) {
            let r = self.tlog.flush();
            self.check(Sink::Tlog, r);
        }
        if self.live(Sink::Csv) {
            let r = self.csv.flush();
            self.check(Sink::Csv, r);
        }
        if self.live(Sink::Events) {
            let r = self.events.flush();
            self.check(Sink::Events, r);
        }
        Ok(())
    }

    /// Flushes and writes the end-of-run reports: `summary.json`, `vehicles.json` (with
    /// `extra` merged in at the top level, e.g. the network world's vehicle-side counters)
    /// and the figures.
    pub fn finish(
        mut self,
        station: &GroundStation,
        now: f64,
        lost_after: f64,
        links: &[LinkStats],
        extra: serde_json::Map<String, serde_json::Value>,
        interrupted: bool,
    ) -> anyhow::Result<NetOutcome> {
        self.flush()?;
        let dir = self.dir.clone();
        let scenario: &Scenario = station.scenario();
        let predictor: PredictorKind = station.predictor();
        let summary = station.summary();
        let vehicles = vehicle_reports(station, now, lost_after);
        let mut files = vec![
            dir.join("telemetry.tlog"),
            dir.join("formation.csv"),
            dir.join("events.log"),
        ];
        let doc = SummaryDoc::new(&scenario.name, &[(predictor, summary)]);
        let path = dir.join("summary.json");
        std::fs::write(&path, doc.to_json() + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
        files.push(path);
        let mut doc = vehicles_doc(station, &vehicles, links);
        doc.extend(extra);
        doc.insert("stopped_files".into(), serde_json::json!(self.stopped()));
        let path = dir.join("vehicles.json");
        std::fs::write(&path, serde_json::to_string_pretty(&doc)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
        files.push(path);
        let trace = station.trace();
        if !trace.rows.is_empty() {
            files.extend(
                render_figures(&dir, &[(predictor, trace)], scenario.metrics.switch)
                    .context("rendering figures")?,
            );
        }
        Ok(NetOutcome {
            summary,
            vehicles,
            interrupted,
            load: station.load(),
            degraded: station.degraded(),
            files,
            stopped_files: self.stopped(),
            diverged: diverged_note(station),
        })
    }
}

/// One sentence on the run's divergence, if it diverged.
fn diverged_note(station: &GroundStation) -> Option<String> {
    station.diverged().map(str::to_string)
}

/// The event log's line for `ev` at station time `at`.
fn event_line(at: f64, ev: &StationEvent) -> String {
    match ev {
        StationEvent::Joined(id) => format!("{at:.3} joined sysid={id}"),
        StationEvent::SeparationWarning(a, b, d) => {
            format!("{at:.3} separation WARNING sysid={a} and sysid={b} {d:.3} m apart")
        }
        StationEvent::SeparationClear(a, b) => {
            format!("{at:.3} separation sysid={a} and sysid={b} apart again")
        }
        StationEvent::SeparationHold(a, b, d) => format!(
            "{at:.3} separation HOLD sysid={a} and sysid={b} {d:.3} m apart, below the hard limit: both held"
        ),
        StationEvent::SeparationRelease(a, b) => format!(
            "{at:.3} separation release sysid={a} and sysid={b}: apart, or their targets lead them apart"
        ),
        StationEvent::FenceClamp(id, from, to) => format!(
            "{at:.3} fence sysid={id} target ({:.3}, {:.3}) outside the allowed region: clamped to ({:.3}, {:.3})",
            from[0], from[1], to[0], to[1]
        ),
        StationEvent::FenceClear(id) => {
            format!("{at:.3} fence sysid={id} targets inside the allowed region again")
        }
        StationEvent::FenceOutside(id, p) => format!(
            "{at:.3} fence sysid={id} OUTSIDE the fence at ({:.3}, {:.3}): held",
            p[0], p[1]
        ),
        StationEvent::FenceInside(id) => {
            format!("{at:.3} fence sysid={id} back in the allowed region: released")
        }
        StationEvent::Operator(action) => format!("{at:.3} operator {}", action.label()),
        StationEvent::Lost(id) => format!("{at:.3} lost sysid={id}"),
        StationEvent::Returned(id) => format!("{at:.3} returned sysid={id}"),
        StationEvent::Restarted(id) => format!("{at:.3} restarted sysid={id}"),
        StationEvent::Mode(id, m) => format!("{at:.3} mode sysid={id} {}", m.label()),
        StationEvent::StockMode(id, m) => format!("{at:.3} mode sysid={id} {}", m.label()),
        StationEvent::LeaderStale => {
            format!("{at:.3} leader stale: followers get no setpoints")
        }
        StationEvent::LeaderFresh => format!("{at:.3} leader fresh again"),
        StationEvent::Gated(id, gate, unlogged) => format!(
            "{at:.3} gate sysid={id} refusing its samples: {} (each counted in its drops){}",
            gate.name(),
            if *unlogged > 0 {
                format!("; {unlogged} refused since the last gate line")
            } else {
                String::new()
            }
        ),
        StationEvent::Anchored(id, None) => format!("{at:.3} track sysid={id} first sample"),
        StationEvent::Anchored(id, Some(gate)) => format!(
            "{at:.3} track sysid={id} started again from samples gated as {} that agree",
            gate.name()
        ),
        StationEvent::Failsafe(id, e) => {
            use station::failsafe::FailsafeEvent as F;
            let what = match e {
                F::Read(values) => {
                    let v: Vec<String> = values.iter().map(|(n, x)| format!("{n}={x}")).collect();
                    format!("read {}", v.join(" "))
                }
                F::Set(n, before, after) => {
                    format!("set {n} {before} -> {after}: the vehicle holds by itself if the station is lost")
                }
                F::Disabled(n) => format!(
                    "WARNING {n} is 0: if the ground station is lost the vehicle does not hold by itself (left so: --gcs-failsafe check)"
                ),
                F::NoAnswer(names) => format!("NO ANSWER for {}", names.join(", ")),
            };
            format!("{at:.3} failsafe sysid={id} {what}")
        }
        StationEvent::Text(id, severity, text) => {
            let level = format!("{severity:?}");
            let level = level.strip_prefix("MAV_SEVERITY_").unwrap_or(&level);
            format!("{at:.3} text sysid={id} {level}: {text}")
        }
        StationEvent::Diverged(id, error, bound) => format!(
            "{at:.3} DIVERGED sysid={id}: formation error {error:.3e} m, past the {bound:.1} m \
             this scenario allows; the run is marked diverged"
        ),
        StationEvent::WrongAutopilot(id, said, want) => format!(
            "{at:.3} heartbeat sysid={id} is {}'s, but the scenario has it as {}: its \
             heartbeats are not taken (check `autopilot` in the scenario)",
            said.name(),
            want.name()
        ),
        StationEvent::RouteMoved(id, from, to) => {
            format!("{at:.3} route sysid={id} moved from {from} to {to} (the old fell silent)")
        }
        StationEvent::RouteConflict(id, live, other) => format!(
            "{at:.3} route sysid={id} CONFLICT: {other} speaks for it while {live} is live; \
             its frames are dropped (each counted as route_conflict)"
        ),
        StationEvent::PreArm(id, ok) => format!(
            "{at:.3} prearm sysid={id} SYS_STATUS says its pre-arm checks {}",
            if *ok { "pass" } else { "fail" }
        ),
        StationEvent::Streams(id, e) => {
            use station::streams::message_name;
            use station::streams::StreamEvent;
            let what = match e {
                StreamEvent::Done(n, granted) => {
                    let rates: Vec<String> = granted
                        .iter()
                        .map(|(m, g)| match g {
                            Some(hz) => format!("{} {hz} Hz", message_name(*m)),
                            None => format!("{} refused", message_name(*m)),
                        })
                        .collect();
                    format!("SET_MESSAGE_INTERVAL accepted for {n}: {}", rates.join(", "))
                }
                StreamEvent::Lowered(msg, from, to, result) => format!(
                    "SET_MESSAGE_INTERVAL for {} at {from} Hz refused: {result}; asking {to} Hz",
                    message_name(*msg)
                ),
                StreamEvent::Refused(msg, result) => format!(
                    "SET_MESSAGE_INTERVAL for {} refused: {result} down to {} Hz; left at its own rate",
                    message_name(*msg),
                    station::streams::MIN_STREAM_RATE
                ),
                StreamEvent::Short(msg, got, granted) => format!(
                    "{} arrives at {got:.1} Hz, granted {granted} Hz: asking again",
                    message_name(*msg)
                ),
                StreamEvent::Fallback(why) => {
                    format!("SET_MESSAGE_INTERVAL {why}: REQUEST_DATA_STREAM instead")
                }
            };
            format!("{at:.3} streams sysid={id} {what}")
        }
        StationEvent::Mission(id, e) => {
            use station::mission::{type_name, FenceEvent, LeaderEvent, MissionEvent, UploadEvent};
            let upload = |u: &UploadEvent| match u {
                UploadEvent::Started(t, n) => format!("{} upload: {n} items", type_name(*t)),
                UploadEvent::Accepted(t, n, sent) => {
                    format!("{} upload ACCEPTED: {n} items ({sent} sent)", type_name(*t))
                }
                UploadEvent::Refused(t, r) => format!("{} upload REFUSED: {r}", type_name(*t)),
                UploadEvent::TimedOut(t, last) => format!(
                    "{} upload NO ANSWER after {}",
                    type_name(*t),
                    last.map_or("the count".to_string(), |s| format!("item {s}"))
                ),
            };
            let what = match e {
                MissionEvent::Leader(LeaderEvent::Upload(u)) => upload(u),
                MissionEvent::Leader(LeaderEvent::Answer(which, result)) => {
                    format!("{which}: {result}")
                }
                MissionEvent::Leader(LeaderEvent::ModeLost(mode)) => {
                    format!("left AUTO for custom mode {mode} before it was armed: AUTO again")
                }
                MissionEvent::Leader(LeaderEvent::Driving(secs)) => {
                    format!("armed in AUTO {secs:.1} s after the upload began: driving its mission")
                }
                MissionEvent::Leader(LeaderEvent::Failed(why)) => {
                    format!("mission GIVEN UP: {why}")
                }
                MissionEvent::Fence(FenceEvent::Upload(u)) => upload(u),
                MissionEvent::Fence(FenceEvent::Set(name, value)) => {
                    format!("fence {name} = {value} confirmed")
                }
                MissionEvent::Fence(FenceEvent::Enabled) => {
                    "fence uploaded and enabled (polygon, action Hold)".to_string()
                }
                MissionEvent::Fence(FenceEvent::Failed(why)) => {
                    format!("fence NOT SET: {why}; armed without it")
                }
            };
            format!("{at:.3} mission sysid={id} {what}")
        }
        StationEvent::Command(id, e) => {
            let what = match e {
                CommandEvent::Ready(n) => {
                    format!("armed in FORMATION after {n} tries")
                }
                CommandEvent::Following(n) => {
                    format!("armed in its mode (GUIDED / OFFBOARD) after {n} tries")
                }
                CommandEvent::Refused(order, result) => {
                    format!("REFUSED {}: {result}", order.name())
                }
                CommandEvent::NotYet(order, result, reason) => format!(
                    "{} not yet: {result}{}; its checks should pass with time, tried again \
                     for up to the arming timeout",
                    order.name(),
                    quoted(reason.as_deref())
                ),
                CommandEvent::WillNotPass(order, result, reason) => format!(
                    "REFUSED {}: {result} \"{reason}\"; will not pass by waiting, not tried again",
                    order.name()
                ),
                CommandEvent::TimedOut(order, secs, reason) => format!(
                    "REFUSED {}: still not ready after {secs:.1} s{}; not tried again",
                    order.name(),
                    quoted(reason.as_deref())
                ),
                CommandEvent::NoAnswer(n) => {
                    format!("NO ANSWER to mode/arm after {n} tries (still trying)")
                }
                CommandEvent::Operator(s) => format!(
                    "changed by an operator to {}: reported, not undone",
                    s.label()
                ),
                CommandEvent::Rejoined => "back armed in FORMATION".to_string(),
                CommandEvent::HandedBack => {
                    "handed back: armed in its mode, commanded again".into()
                }
                CommandEvent::Unconfirmed(order) => format!(
                    "UNCONFIRMED {}: acknowledged, never shown by the heartbeat; not commanded",
                    order.name()
                ),
                CommandEvent::ModeLost(s) => format!(
                    "left its mode before it was armed (now {}): asked again",
                    s.label()
                ),
                CommandEvent::Held(HoldCause::Leader) => "leader lost: commanded HOLD".to_string(),
                CommandEvent::Held(cause) => format!("held ({}): commanded HOLD", cause.name()),
                CommandEvent::Released(cause) => {
                    format!("released ({}), still held for another cause", cause.name())
                }
                CommandEvent::Resumed(HoldCause::Leader) => {
                    "leader fresh: commanded back into its mode".to_string()
                }
                CommandEvent::Resumed(cause) => {
                    format!("released ({}): commanded back into its mode", cause.name())
                }
                CommandEvent::Disarmed(how) => format!("disarmed ({how})"),
                CommandEvent::Exit(ExitResult::Accepted) => "exit HOLD acknowledged".into(),
                CommandEvent::Exit(ExitResult::Refused) => "exit HOLD REFUSED".into(),
                CommandEvent::Exit(ExitResult::NoAnswer)
                | CommandEvent::Exit(ExitResult::Pending) => "exit HOLD NO ANSWER".into(),
            };
            format!("{at:.3} command sysid={id} {what}")
        }
    }
}

/// ` "text"` for a firmware's reason, nothing without one.
fn quoted(reason: Option<&str>) -> String {
    reason.map_or(String::new(), |r| format!(" \"{r}\""))
}

/// Per-vehicle figures at station time `now`; a vehicle silent for longer than `lost_after`
/// counts as lost even if no check has run since.
fn vehicle_reports(
    station: &GroundStation,
    now: f64,
    lost_after: f64,
) -> BTreeMap<u8, VehicleReport> {
    station
        .vehicles()
        .iter()
        .map(|(id, v)| {
            let state = if v.state() == LinkState::Up
                && v.last_heartbeat.is_some_and(|h| now - h > lost_after)
            {
                LinkState::Lost
            } else {
                v.state()
            };
            (
                *id,
                VehicleReport {
                    role: role_name(v.role),
                    link: state.name().to_string(),
                    received: v.received,
                    rate: v.rate,
                    rtt: v.rtt,
                    rtt_mean: (v.rtt_count > 0).then(|| v.rtt_sum / v.rtt_count as f64),
                    rtt_samples: v.rtt_count,
                    reconnects: v.reconnects,
                    route_moves: v.route_moves,
                    drops: v.drops,
                    lag: v.lag,
                    command: station.commander().vehicles().get(id).cloned(),
                    gates: station
                        .standard_telemetry()
                        .find(|(i, _)| i == id)
                        .map(|(_, a)| a.counters),
                    streams: station.stream_requests().vehicles().get(id).cloned(),
                    failsafe: station.failsafe_checks().vehicles().get(id).cloned(),
                },
            )
        })
        .collect()
}

/// The `vehicles.json` document.
fn vehicles_doc(
    station: &GroundStation,
    vehicles: &BTreeMap<u8, VehicleReport>,
    links: &[LinkStats],
) -> serde_json::Map<String, serde_json::Value> {
    let doc = serde_json::json!({
        "vehicles": vehicles,
        "loop": station.load(),
        "degraded": station.degraded(),
        "diverged": diverged_note(station),
        "unattributed_drops": station.unattributed,
        "bad_crc": links.iter().map(|(_, s)| s.parser.bad_crc).sum::<u64>(),
        "frames_received": links.iter().map(|(_, s)| s.parser.frames_ok).sum::<u64>(),
        "transports": links.iter().map(|(ep, s)| serde_json::json!({
            "endpoint": ep,
            "frames_ok": s.parser.frames_ok,
            "bad_crc": s.parser.bad_crc,
            "unknown_msgid": s.parser.unknown_msgid,
            "bytes_discarded": s.parser.bytes_discarded,
            "mavlink1": s.parser.mavlink1,
            "no_route": s.no_route,
            "queue_full": s.queue_full,
            "streams_refused": s.streams_refused,
            "streams_expired": s.streams_expired,
            "kernel_drops": s.kernel_drops,
            "foreign": s.foreign,
        })).collect::<Vec<_>>(),
    });
    match doc {
        serde_json::Value::Object(mut m) => {
            if let Some(measured) = station.measured() {
                m.insert("measured_delay".into(), measured.report());
            }
            m
        }
        _ => unreachable!("a JSON object literal"),
    }
}

/// One line of every drop counter: per vehicle, unattributed, and per link.
fn drops_line(station: &GroundStation, links: &[LinkStats]) -> String {
    let mut parts: Vec<String> = station
        .vehicles()
        .iter()
        .map(|(id, v)| format!("sysid={id}[{}]", v.drops.describe()))
        .collect();
    parts.push(format!("unattributed[{}]", station.unattributed.describe()));
    for (ep, st) in links {
        parts.push(format!(
            "{ep}[bad_crc={} discarded_bytes={} unknown_msgid={} kernel_drops={}]",
            st.parser.bad_crc, st.parser.bytes_discarded, st.parser.unknown_msgid, st.kernel_drops
        ));
    }
    parts.join(" ")
}

/// A role as the reports spell it.
pub fn role_name(role: Role) -> String {
    match role {
        Role::Leader => "leader".to_string(),
        Role::Follower(i) => format!("follower{}", i + 1),
    }
}

/// The status table's mode column: what the heartbeat says, and how the command handshake
/// stands unless it is done (`disarmed arming#2`, `hold REFUSED`, `disarmed NO ANSWER#5`,
/// `hold operator`), or how the exit's HOLD went.
pub fn mode_cell(label: &str, command: Option<&VehicleCommand>) -> String {
    let Some(c) = command else {
        return label.to_string();
    };
    let suffix = match (c.exit, c.phase) {
        (Some(ExitResult::Pending), _) => format!(" exit#{}", c.exit_attempts),
        (Some(ExitResult::Accepted), _) => " exit-ok".to_string(),
        (Some(ExitResult::Refused), _) => " exit-REFUSED".to_string(),
        (Some(ExitResult::NoAnswer), _) => " exit-NO-ANSWER".to_string(),
        (None, Phase::Waiting | Phase::Ready) => String::new(),
        (None, Phase::Commanding) => format!(" arming#{}", c.attempts),
        (None, Phase::PreArm) => format!(" pre-arm#{}", c.attempts),
        (None, Phase::Refused) => " REFUSED".to_string(),
        (None, Phase::NoAnswer) => format!(" NO-ANSWER#{}", c.attempts),
        (None, Phase::Operator) => " operator".to_string(),
        (None, Phase::Unconfirmed) => " UNCONFIRMED".to_string(),
        (None, Phase::Held) => {
            let why: Vec<&str> = c.holds.iter().map(|h| h.name()).collect();
            format!(" held({})", why.join(","))
        }
    };
    format!("{label}{suffix}")
}

/// What the status table's `stock` lines and the web view's note say of vehicle `id` on
/// standard telemetry: the rate each wanted message really arrives at (and was granted at),
/// what its SYS_STATUS says of its pre-arm checks, and its firmware's own words for a refusal
/// or a "not now". Empty for a vehicle that needs no stream requests (ours).
pub fn vehicle_note(station: &GroundStation, id: u8) -> String {
    let Some(v) = station.stream_requests().vehicles().get(&id) else {
        return String::new();
    };
    let mut parts: Vec<String> = v
        .delivered
        .iter()
        .zip(&v.granted)
        .map(|(r, g)| {
            let granted = g.map_or("-".to_string(), |g| format!("{g}"));
            format!("{} {:.1} Hz (granted {granted})", r.message, r.recent_hz)
        })
        .collect();
    match station.vehicles().get(&id).and_then(|e| e.prearm) {
        Some(true) => parts.push("pre-arm checks pass".into()),
        Some(false) => parts.push("pre-arm checks fail".into()),
        None => {}
    }
    if let Some(c) = station.commander().vehicles().get(&id) {
        if let Some(r) = &c.reason {
            parts.push(match c.refusal {
                Some(station::commander::Refusal::WillNotPass) => format!("will not pass: {r}"),
                _ => format!("firmware: {r}"),
            });
        }
    }
    parts.join("; ")
}

/// The status table's separation line: the closest pair now, from the positions the ground
/// station knows, and the smallest separation of the run so far.
pub fn separation_line(station: &GroundStation) -> String {
    let now = match station.separation_now() {
        Some((a, b, d)) => format!("{d:.3} m (sysid {a}-{b})"),
        None => "- (fewer than two positions known)".to_string(),
    };
    let run = station.summary().separation;
    let smallest = match run.sysids {
        Some([a, b]) if run.min.is_finite() => {
            format!(
                "smallest {:.3} m at t = {:.2} s (sysid {a}-{b})",
                run.min, run.t
            )
        }
        _ => "smallest -".to_string(),
    };
    let c = station.safety_counts();
    let (warned, held) = station.separation_pairs();
    let pairs = |p: &[(u8, u8)]| {
        p.iter()
            .map(|(a, b)| format!("{a}-{b}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let mut line = format!("separation: now {now}, {smallest}");
    if station.scenario().safety.is_some() {
        line += &format!(
            "; warnings {} (now {}), holds {} (held {})",
            c.separation_warnings,
            if warned.is_empty() {
                "-".into()
            } else {
                pairs(&warned)
            },
            c.separation_holds,
            if held.is_empty() {
                "-".into()
            } else {
                pairs(&held)
            },
        );
    }
    if station.scenario().fence.is_some() {
        line += &format!(
            "; fence clamps {}, withheld {}, outside {}",
            c.fence_clamps, c.fence_withheld, c.fence_holds
        );
    }
    line + "\n"
}

/// The status table, as printed once a second: per vehicle its link, mode, message rate,
/// measured round trip, formation error and dropped frames; then the separation between the
/// vehicles, the per-link parser counters and the drops that name no vehicle.
pub fn status_table(station: &GroundStation, now: f64, links: &[LinkStats]) -> String {
    let t = station
        .scenario_time(now)
        .map_or("waiting for vehicles".to_string(), |t| {
            format!("t = {t:6.2} s")
        });
    let mut s = format!(
        "{t}  predictor {}\n{:<6} {:<10} {:<8} {:<22} {:>8} {:>9} {:>12}  drops\n",
        station.predictor(),
        "sysid",
        "role",
        "link",
        "mode",
        "msg/s",
        "rtt [ms]",
        "form err [m]"
    );
    for (id, v) in station.vehicles() {
        let mode = mode_cell(&v.mode_label(), station.commander().vehicles().get(id));
        let rtt = v.rtt.map_or("-".to_string(), |r| format!("{:.1}", r * 1e3));
        let err = match v.role {
            Role::Follower(i) => station
                .latest_formation_error(i)
                .map_or("-".to_string(), |e| format!("{e:.4}")),
            Role::Leader => "-".to_string(),
        };
        s.push_str(&format!(
            "{:<6} {:<10} {:<8} {:<22} {:>8.1} {:>9} {:>12}  {}\n",
            id,
            role_name(v.role),
            v.state().name(),
            mode,
            v.rate,
            rtt,
            err,
            v.drops.describe()
        ));
    }
    for id in station.stream_requests().vehicles().keys() {
        s.push_str(&format!("stock {id}: {}\n", vehicle_note(station, *id)));
    }
    s.push_str(&separation_line(station));
    for (ep, st) in links {
        let mut extra = String::new();
        if st.streams_refused + st.streams_expired > 0 {
            extra += &format!(
                " streams refused {} expired {}",
                st.streams_refused, st.streams_expired
            );
        }
        if st.kernel_drops > 0 {
            extra += &format!(" kernel_drops {}", st.kernel_drops);
        }
        if st.foreign > 0 {
            extra += &format!(" foreign {}", st.foreign);
        }
        s.push_str(&format!(
            "link {ep}: frames {} bad_crc {} discarded bytes {} no_route {} queue_full {}{extra}\n",
            st.parser.frames_ok,
            st.parser.bad_crc,
            st.parser.bytes_discarded,
            st.no_route,
            st.queue_full,
        ));
    }
    s.push_str(&format!(
        "unattributed drops: {}\n",
        station.unattributed.describe()
    ));
    let load = station.load();
    s.push_str(&format!(
        "loop: ticks late {}/{}, lateness p50 {:.1} / p99 {:.1} / max {:.1} ms, receive backlog max {}; vehicle lag max {:.1} ms{}\n",
        load.late_ticks,
        load.ticks,
        load.lateness_p50 * 1e3,
        load.lateness_p99 * 1e3,
        load.max_lateness * 1e3,
        load.max_backlog,
        station.max_vehicle_lag() * 1e3,
        if station.degraded() {
            "  CANNOT KEEP UP"
        } else {
            ""
        }
    ));
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::contract::{Heartbeat, VehicleMode, VehicleStatus, VehicleTelemetry};
    use station::ground::StationConfig;
    use station::predictor::PredictorKind;

    #[test]
    fn the_status_table_shows_the_separation_its_warnings_and_holds() {
        let text = station::config::PAPER_TOML.to_string()
            + "[safety]\nmin_separation = 0.5\nhard_separation = 0.3\n";
        let scenario = Scenario::from_toml_str(&text, Path::new("s.toml")).unwrap();
        let mut g = GroundStation::new(&scenario, PredictorKind::Robust, StationConfig::default());
        let heartbeat =
            Heartbeat::Vehicle(VehicleStatus::formation(VehicleMode::Tracking)).encode();
        // Followers 2 and 3 0.2 m apart, each on the other's side of its slot (2's is to the
        // left, y = 0.5; 3's to the right): going for them closes the gap. The leader is far
        // from both.
        for (id, p) in [(1u8, [5.0, 0.0]), (2, [-0.5, -0.1]), (3, [-0.5, 0.1])] {
            g.handle_message(0.0, id, &heartbeat);
            for m in (VehicleTelemetry {
                time_boot_ms: 10,
                position: p,
                ..VehicleTelemetry::default()
            })
            .encode()
            {
                g.handle_message(0.0, id, &m);
            }
        }
        g.begin(0.0);
        g.poll(0.0);
        let (a, b, d) = g.separation_now().expect("positions known");
        assert_eq!((a, b), (2, 3));
        assert!((d - 0.2).abs() < 1e-6, "{d} (f32 on the wire)");
        let table = status_table(&g, 0.0, &[]);
        let line = table
            .lines()
            .find(|l| l.starts_with("separation:"))
            .expect("a separation line");
        assert!(
            line.contains("now 0.200 m (sysid 2-3)")
                && line.contains("warnings 1 (now 2-3)")
                && line.contains("holds 1 (held 2-3)"),
            "{line}"
        );
        for id in [2, 3] {
            let c = &g.commander().vehicles()[&id];
            assert!(
                c.holds.contains(&HoldCause::Separation),
                "{id}: {:?}",
                c.holds
            );
        }
        assert!(!g.commander().vehicles()[&1]
            .holds
            .contains(&HoldCause::Separation));
    }
}
