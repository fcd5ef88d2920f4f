//! The networked ground station: the I/O shell around [`GroundStation`]. It owns the
//! transports (one per address, each serving any number of vehicles routed by system id with a
//! [`PeerTable`] learnt from the frames the core accepted), the telemetry log (`.tlog`, every frame sent and received), the formation CSV, the event log,
//! telemetry forwarding and the once-a-second status table. Everything it decides comes from
//! the core; it only moves bytes, keeps time and writes files.

use crate::config::Scenario;
use crate::ground::{Drops, GroundStation, LinkState, Outgoing, Role, StationConfig, StationEvent};
use crate::metrics::Summary;
use crate::predictor::PredictorKind;
use crate::report::{render_figures, write_csv_header, SummaryDoc, Trace};
use anyhow::Context;
use proto::address::Endpoint;
use proto::contract::GCS_COMPONENT_ID;
use proto::frame::RawFrame;
use proto::route::PeerTable;
use proto::signing::{Framer, Signer, SigningKey, Verifier};
use proto::tlog::{unix_micros_now, TlogWriter};
use proto::transport::{Dest, Transport, TransportSender, TransportStats};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::future::Future;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// How a networked run is set up.
#[derive(Debug, Clone)]
pub struct NetConfig {
    /// The scenario.
    pub scenario: Scenario,
    /// Predictor to run.
    pub predictor: PredictorKind,
    /// Identity and timing.
    pub station: StationConfig,
    /// Output folder for the tlog, CSVs, summary and figures.
    pub out: PathBuf,
    /// Copy every frame, both directions, to these endpoints.
    pub forward: Vec<Endpoint>,
    /// Start the scenario after this long even if not every vehicle is up.
    pub wait: Duration,
    /// Print the status table to stderr once a second.
    pub status: bool,
    /// MAVLink 2 signing key: sign everything sent, accept only correctly signed frames.
    pub signing_key: Option<SigningKey>,
}

/// A transport with the vehicles it is known to serve.
pub struct Attachment {
    /// The open transport.
    pub transport: Transport,
    /// System ids reached through it from the start (more are learnt from traffic).
    pub vehicles: Vec<u8>,
}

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
    /// Frames claiming its id that were dropped, by reason.
    pub drops: Drops,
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
    /// Files written.
    pub files: Vec<PathBuf>,
}

/// Frames and bytes written to the telemetry log and forwarded.
struct Logs {
    tlog: TlogWriter<File>,
    csv: BufWriter<File>,
    events: BufWriter<File>,
    forward: Vec<TransportSender>,
}

impl Logs {
    fn frame(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        self.tlog
            .write(unix_micros_now(), bytes)
            .context("writing the tlog")?;
        for f in &self.forward {
            // A forwarding target that is not listening must not stop the formation.
            let _ = f.send_to(bytes, Dest::Remote);
        }
        Ok(())
    }

    fn flush(&mut self) -> anyhow::Result<()> {
        self.tlog.flush().context("flushing the tlog")?;
        self.csv.flush().context("flushing the formation CSV")?;
        self.events.flush().context("flushing the event log")?;
        Ok(())
    }
}

/// One line of every drop counter: per vehicle, unattributed, and per transport.
fn drops_line(station: &GroundStation, links: &[(String, TransportStats)]) -> String {
    let mut parts: Vec<String> = station
        .vehicles()
        .iter()
        .map(|(id, v)| format!("sysid={id}[{}]", v.drops.describe()))
        .collect();
    parts.push(format!("unattributed[{}]", station.unattributed.describe()));
    for (ep, st) in links {
        parts.push(format!(
            "{ep}[bad_crc={} discarded_bytes={} unknown_msgid={}]",
            st.parser.bad_crc, st.parser.bytes_discarded, st.parser.unknown_msgid
        ));
    }
    parts.join(" ")
}

fn role_name(role: Role) -> String {
    match role {
        Role::Leader => "leader".to_string(),
        Role::Follower(i) => format!("follower{}", i + 1),
    }
}

/// The status table, as printed once a second: per vehicle its link, mode, message rate,
/// measured round trip, formation error and dropped frames; then the per-transport parser
/// counters and the drops that name no vehicle.
pub fn status_table(
    station: &GroundStation,
    now: f64,
    transports: &[(String, TransportStats)],
) -> String {
    let t = station
        .scenario_time(now)
        .map_or("waiting for vehicles".to_string(), |t| {
            format!("t = {t:6.2} s")
        });
    let mut s = format!(
        "{t}  predictor {}\n{:<6} {:<10} {:<8} {:<9} {:>8} {:>9} {:>12}  drops\n",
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
        let mode = v
            .mode
            .map_or("-".to_string(), |m| format!("{m:?}").to_lowercase());
        let rtt = v.rtt.map_or("-".to_string(), |r| format!("{:.1}", r * 1e3));
        let err = match v.role {
            Role::Follower(i) => station
                .latest_formation_error(i)
                .map_or("-".to_string(), |e| format!("{e:.4}")),
            Role::Leader => "-".to_string(),
        };
        s.push_str(&format!(
            "{:<6} {:<10} {:<8} {:<9} {:>8.1} {:>9} {:>12}  {}\n",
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
    for (ep, st) in transports {
        s.push_str(&format!(
            "link {ep}: frames {} bad_crc {} discarded bytes {} no_route {} queue_full {}\n",
            st.parser.frames_ok,
            st.parser.bad_crc,
            st.parser.bytes_discarded,
            st.no_route,
            st.queue_full
        ));
    }
    s.push_str(&format!(
        "unattributed drops: {}\n",
        station.unattributed.describe()
    ));
    s
}

/// Runs the formation over `attachments` until the scenario ends or `shutdown` completes.
/// Logs are flushed at least once a second and on every way out.
pub async fn run(
    cfg: NetConfig,
    attachments: Vec<Attachment>,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<NetOutcome> {
    let out = &cfg.out;
    std::fs::create_dir_all(out)
        .with_context(|| format!("creating output folder {}", out.display()))?;
    let create = |name: &str| -> anyhow::Result<BufWriter<File>> {
        let p = out.join(name);
        Ok(BufWriter::new(
            File::create(&p).with_context(|| format!("creating {}", p.display()))?,
        ))
    };
    let mut forward = Vec::new();
    let mut forward_transports = Vec::new();
    for ep in &cfg.forward {
        let t = Transport::open(ep)
            .await
            .with_context(|| format!("opening forward target {ep}"))?;
        forward.push(t.sender());
        forward_transports.push(t);
    }
    let tlog_path = out.join("telemetry.tlog");
    let mut logs = Logs {
        tlog: TlogWriter::create(&tlog_path)
            .with_context(|| format!("creating {}", tlog_path.display()))?,
        csv: create("formation.csv")?,
        events: create("events.log")?,
        forward,
    };
    write_csv_header(&mut logs.csv, cfg.scenario.followers.len())?;

    let mut station = GroundStation::new(&cfg.scenario, cfg.predictor, cfg.station);
    let signer = cfg.signing_key.clone().map(|k| Signer::new(k, 0));
    let mut framer = Framer::new(cfg.station.system_id, GCS_COMPONENT_ID, signer);
    if let Some(k) = &cfg.signing_key {
        station.set_verifier(Verifier::new(k.clone(), false));
    }
    let endpoints: Vec<String> = attachments
        .iter()
        .map(|a| a.transport.endpoint().to_string())
        .collect();
    let configured: HashMap<u8, usize> = attachments
        .iter()
        .enumerate()
        .flat_map(|(i, a)| a.vehicles.iter().map(move |v| (*v, i)))
        .collect();
    let senders: Vec<TransportSender> = attachments.iter().map(|a| a.transport.sender()).collect();
    // Which transport reaches each vehicle: as configured, then as last heard from.
    let mut route = configured.clone();
    // Per transport, where each vehicle speaks from: learnt only from frames the core accepted
    // (signature and all), so a forged frame cannot redirect a vehicle's traffic.
    let mut peers = vec![PeerTable::new(); attachments.len()];
    let stats: Vec<Arc<Mutex<TransportStats>>> = attachments
        .iter()
        .map(|_| Arc::new(Mutex::new(TransportStats::default())))
        .collect();

    // One receive task per transport; frames arrive here stamped with their arrival instant.
    type Received = (usize, Instant, RawFrame, Option<std::net::SocketAddr>);
    let (tx, mut rx) = mpsc::unbounded_channel::<Received>();
    let mut tasks = Vec::new();
    for (i, a) in attachments.into_iter().enumerate() {
        let tx = tx.clone();
        let st = stats[i].clone();
        let mut transport = a.transport;
        tasks.push(tokio::spawn(async move {
            loop {
                let r = transport.recv().await;
                *st.lock().unwrap_or_else(|e| e.into_inner()) = transport.stats();
                match r {
                    Ok((frame, from)) => {
                        if tx.send((i, Instant::now(), frame, from)).is_err() {
                            break;
                        }
                    }
                    Err(e) => {
                        tracing::warn!("transport {i} closed: {e}");
                        break;
                    }
                }
            }
        }));
    }
    drop(tx);

    let clock = Instant::now();
    let secs = |at: Instant| at.saturating_duration_since(clock).as_secs_f64();
    let mut next_second = 1.0;
    let mut written_rows = 0usize;
    let mut logged_drops = String::new();
    tokio::pin!(shutdown);
    let mut interrupted = false;

    let result: anyhow::Result<()> = async {
        loop {
            let now = secs(Instant::now());
            if station.scenario_time(now).is_none()
                && (station.all_up() || now >= cfg.wait.as_secs_f64())
            {
                if !station.all_up() {
                    tracing::warn!(
                        "starting without every vehicle up after waiting {:?}",
                        cfg.wait
                    );
                }
                station.begin(now);
                writeln!(
                    logs.events,
                    "{now:.3} begin predictor={}",
                    station.predictor()
                )?;
            }
            if station.finished(now) {
                break;
            }
            let outs = station.poll(now);
            send_all(outs, &mut framer, &mut logs, &senders, &route, &peers)?;
            for (at, ev) in station.take_events() {
                let line = match ev {
                    StationEvent::Joined(id) => format!("{at:.3} joined sysid={id}"),
                    StationEvent::Lost(id) => format!("{at:.3} lost sysid={id}"),
                    StationEvent::Returned(id) => format!("{at:.3} returned sysid={id}"),
                    StationEvent::Restarted(id) => format!("{at:.3} restarted sysid={id}"),
                    StationEvent::Mode(id, m) => {
                        format!(
                            "{at:.3} mode sysid={id} {}",
                            format!("{m:?}").to_lowercase()
                        )
                    }
                    StationEvent::LeaderStale => {
                        format!("{at:.3} leader stale: followers get no setpoints")
                    }
                    StationEvent::LeaderFresh => format!("{at:.3} leader fresh again"),
                };
                tracing::info!("{line}");
                writeln!(logs.events, "{line}")?;
            }
            let rows = &station.trace().rows;
            for r in &rows[written_rows..] {
                r.write_csv(&mut logs.csv)?;
            }
            written_rows = rows.len();
            if now >= next_second {
                next_second += 1.0;
                logs.flush()?;
                let link_stats: Vec<(String, TransportStats)> = endpoints
                    .iter()
                    .cloned()
                    .zip(
                        stats
                            .iter()
                            .map(|s| *s.lock().unwrap_or_else(|e| e.into_inner())),
                    )
                    .collect();
                // Drop counters go to the log whenever they change, so a crash loses at most
                // the last second of them too.
                let drops = drops_line(&station, &link_stats);
                if drops != logged_drops {
                    writeln!(logs.events, "{now:.3} drops {drops}")?;
                    logged_drops = drops;
                }
                if cfg.status {
                    eprint!("{}", status_table(&station, now, &link_stats));
                }
            }
            // Sleep until the next tick is due or a frame arrives (tokio's timer is ~1 ms,
            // plenty for 50 Hz setpoints whose times are computed, not measured).
            let wake = tokio::time::sleep(Duration::from_millis(2));
            tokio::select! {
                _ = &mut shutdown => { interrupted = true; break; }
                _ = wake => {}
                got = rx.recv() => {
                    let Some(first) = got else { anyhow::bail!("every transport closed") };
                    let mut batch = vec![first];
                    while let Ok(more) = rx.try_recv() {
                        batch.push(more);
                    }
                    for (i, at, frame, from) in batch {
                        // Logged as received, signature and all, whatever happens next.
                        logs.frame(frame.bytes())?;
                        let sysid = frame.sysid();
                        if configured.get(&sysid).is_some_and(|&c| c != i) {
                            station.count_wrong_sender(sysid);
                            continue;
                        }
                        if station.handle_frame(secs(at), &frame, unix_micros_now()) {
                            route.insert(sysid, i);
                            if let Some(addr) = from {
                                peers[i].learn(sysid, addr);
                            }
                        }
                    }
                }
            }
        }
        Ok(())
    }
    .await;

    for t in &tasks {
        t.abort();
    }
    // Whatever happened above, the logs are flushed before anything else can fail.
    let flushed = logs.flush();
    result?;
    flushed?;
    drop(forward_transports);

    let now = secs(Instant::now());
    let summary = station.summary();
    let vehicles: BTreeMap<u8, VehicleReport> = station
        .vehicles()
        .iter()
        .map(|(id, v)| {
            let state = if v.state() == LinkState::Up
                && v.last_heartbeat
                    .is_some_and(|h| now - h > cfg.station.lost_after)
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
                    drops: v.drops,
                },
            )
        })
        .collect();
    let mut files = vec![tlog_path, out.join("formation.csv"), out.join("events.log")];
    let doc = SummaryDoc::new(&cfg.scenario.name, &[(cfg.predictor, summary)]);
    let path = out.join("summary.json");
    std::fs::write(&path, doc.to_json() + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    files.push(path);
    let path = out.join("vehicles.json");
    let link_stats: Vec<_> = stats
        .iter()
        .map(|s| *s.lock().unwrap_or_else(|e| e.into_inner()))
        .collect();
    let doc = serde_json::json!({
        "vehicles": vehicles,
        "unattributed_drops": station.unattributed,
        "bad_crc": link_stats.iter().map(|s| s.parser.bad_crc).sum::<u64>(),
        "frames_received": link_stats.iter().map(|s| s.parser.frames_ok).sum::<u64>(),
        "transports": endpoints.iter().zip(&link_stats).map(|(ep, s)| serde_json::json!({
            "endpoint": ep,
            "frames_ok": s.parser.frames_ok,
            "bad_crc": s.parser.bad_crc,
            "unknown_msgid": s.parser.unknown_msgid,
            "bytes_discarded": s.parser.bytes_discarded,
            "mavlink1": s.parser.mavlink1,
            "no_route": s.no_route,
            "queue_full": s.queue_full,
        })).collect::<Vec<_>>(),
    });
    std::fs::write(&path, serde_json::to_string_pretty(&doc)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    files.push(path);
    let trace: &Trace = station.trace();
    if !trace.rows.is_empty() {
        files.extend(
            render_figures(out, &[(cfg.predictor, trace)], cfg.scenario.metrics.switch)
                .context("rendering figures")?,
        );
    }
    Ok(NetOutcome {
        summary,
        vehicles,
        interrupted,
        files,
    })
}

/// Frames, logs and sends `outs`: broadcasts to every transport, the rest to the transport
/// that reaches their target (or, for a vehicle not heard from yet, to every transport); on
/// each, to where its peer table says the target speaks from (the fixed peer of `udpout` and
/// serial whatever the table says).
fn send_all(
    outs: Vec<Outgoing>,
    framer: &mut Framer,
    logs: &mut Logs,
    senders: &[TransportSender],
    route: &HashMap<u8, usize>,
    peers: &[PeerTable],
) -> anyhow::Result<()> {
    for o in outs {
        let bytes = framer.frame(&o.message, unix_micros_now());
        logs.frame(&bytes)?;
        let targets: Vec<usize> = match route.get(&o.target_system) {
            Some(&i) if o.target_system != 0 => vec![i],
            _ => (0..senders.len()).collect(),
        };
        for i in targets {
            let to = peers[i].route(o.target_system);
            // A send error, or no known peer, is counted by the transport; the formation goes on.
            let _ = senders[i].send_to(&bytes, Dest::Peers(&to));
        }
    }
    Ok(())
}

/// Opens `endpoint` for the ground station.
pub async fn open(endpoint: &Endpoint) -> anyhow::Result<Transport> {
    Transport::open(endpoint)
        .await
        .with_context(|| format!("opening {endpoint}"))
}

/// Writes one vehicle file per robot of `scenario` into `dir`, returning (sysid, path).
pub fn write_vehicle_files(scenario: &Scenario, dir: &Path) -> anyhow::Result<Vec<(u8, PathBuf)>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let robots =
        std::iter::once(&scenario.leader).chain(scenario.followers.iter().map(|f| &f.robot));
    let mut files = Vec::new();
    for r in robots {
        let path = dir.join(format!("vehicle-{}.toml", r.system_id));
        let text = vehicle_sim::VehicleFile::from(&r.vehicle).to_toml();
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
        files.push((r.system_id, path));
    }
    Ok(files)
}
