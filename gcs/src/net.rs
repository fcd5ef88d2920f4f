//! The networked ground station in real time: the I/O shell around [`StationDriver`]. It
//! opens the outputs and the transports (one per address, each serving any number of vehicles,
//! routed by the driver's router), runs one receive task per transport, loops until the
//! scenario ends or a shutdown signal comes (sleeping until the driver's next deadline or the
//! next frame), and writes the reports. Everything it decides comes from the driver and the
//! core; it only moves bytes, keeps time and writes files.

use crate::controls::{Command, Controls, OperatorAction};
use crate::driver::{DriverConfig, Outbound, StationDriver};
pub use crate::outputs::{status_table, NetOutcome, VehicleReport};
use crate::outputs::{LinkStats, RunOutputs};
use anyhow::Context;
use futures_util::FutureExt;
use proto::address::Endpoint;
use proto::clock::unix_micros_now;
use proto::frame::RawFrame;
use proto::transport::{Dest, Transport, TransportSender, TransportStats};
use station::config::Scenario;
use station::router::Dest as RouteDest;
use std::future::Future;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// How a networked run is set up.
#[derive(Debug, Clone)]
pub struct NetConfig {
    /// The ground station: scenario, predictor, identity, timing, key.
    pub driver: DriverConfig,
    /// Output folder for the tlog, CSVs, summary and figures.
    pub out: PathBuf,
    /// Copy every frame, both directions, to these endpoints, and relay the commands and
    /// parameter requests that tools there send to the vehicles they address.
    pub forward: Vec<Endpoint>,
    /// The live web view to publish snapshots to (`--http`), if any.
    pub view: Option<crate::view::LiveView>,
}

/// A transport with the vehicles it is known to serve.
pub struct Attachment {
    /// The open transport.
    pub transport: Transport,
    /// System ids reached through it from the start (more are learnt from traffic).
    pub vehicles: Vec<u8>,
}

/// Frames received but not yet taken by the loop, across every transport; beyond this the
/// receive tasks wait and the operating system's socket buffers take the rest.
const RECEIVE_QUEUE_FRAMES: usize = 4096;

/// A received frame: its transport, its arrival instant, the frame and where it came from.
type Received = (usize, Instant, RawFrame, Option<SocketAddr>);

/// The receive side of the shell: one task per transport, and the counters they keep.
struct Receivers {
    rx: mpsc::Receiver<Received>,
    stats: Vec<Arc<Mutex<TransportStats>>>,
    endpoints: Vec<String>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Receivers {
    fn spawn(transports: Vec<Transport>) -> Self {
        let (tx, rx) = mpsc::channel::<Received>(RECEIVE_QUEUE_FRAMES);
        let endpoints = transports
            .iter()
            .map(|t| t.endpoint().to_string())
            .collect();
        let stats: Vec<_> = transports
            .iter()
            .map(|_| Arc::new(Mutex::new(TransportStats::default())))
            .collect();
        let tasks = transports
            .into_iter()
            .enumerate()
            .map(|(i, mut transport)| {
                let (tx, st) = (tx.clone(), stats[i].clone());
                tokio::spawn(async move {
                    // The counters are also taken twice a second without a frame: a socket
                    // that only strangers write to returns none, yet counts them (`foreign`).
                    let mut refresh = tokio::time::interval(Duration::from_millis(500));
                    loop {
                        let r = tokio::select! {
                            r = transport.recv() => r,
                            _ = refresh.tick() => {
                                *st.lock().unwrap_or_else(|e| e.into_inner()) = transport.stats();
                                continue;
                            }
                        };
                        *st.lock().unwrap_or_else(|e| e.into_inner()) = transport.stats();
                        match r {
                            Ok((frame, from)) => {
                                if tx.send((i, Instant::now(), frame, from)).await.is_err() {
                                    break;
                                }
                            }
                            Err(e) => {
                                tracing::warn!("transport {i} closed: {e}");
                                break;
                            }
                        }
                    }
                })
            })
            .collect();
        Self {
            rx,
            stats,
            endpoints,
            tasks,
        }
    }

    fn link_stats(&self) -> Vec<LinkStats> {
        self.endpoints
            .iter()
            .cloned()
            .zip(
                self.stats
                    .iter()
                    .map(|s| *s.lock().unwrap_or_else(|e| e.into_inner())),
            )
            .collect()
    }
}

impl Drop for Receivers {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

/// Opens the forwarding targets and returns them with a tap that copies every logged frame
/// to each (a target that is not listening must not stop the formation). The targets are
/// received from too: tools there send commands and parameter requests back.
async fn open_forwards(
    endpoints: &[Endpoint],
) -> anyhow::Result<(Vec<Transport>, crate::outputs::FrameTap)> {
    let mut transports = Vec::new();
    for ep in endpoints {
        transports.push(
            Transport::open(ep)
                .await
                .with_context(|| format!("opening forward target {ep}"))?,
        );
    }
    let senders: Vec<TransportSender> = transports.iter().map(Transport::sender).collect();
    let tap = Box::new(move |bytes: &[u8]| {
        for s in &senders {
            let _ = s.send_to(bytes, Dest::Remote);
        }
    });
    Ok((transports, tap))
}

/// Sends one frame where the driver says. A send error is counted by the transport; the
/// formation goes on.
fn send(senders: &[TransportSender], o: &Outbound) {
    let dest = match &o.dest {
        RouteDest::Remote => Dest::Remote,
        RouteDest::Peer(addr) => Dest::peer(addr),
    };
    let _ = senders[o.link].send_to(&o.bytes, dest);
}

/// Runs the formation over `attachments` until the scenario ends, `shutdown` completes or
/// the operator quits, taking the operator's commands from `controls` as they come. Logs are
/// flushed at least once a second and on every way out.
pub async fn run(
    cfg: NetConfig,
    attachments: Vec<Attachment>,
    shutdown: impl Future<Output = ()>,
    mut controls: Controls,
) -> anyhow::Result<NetOutcome> {
    let mut outputs = RunOutputs::create(&cfg.out, cfg.driver.scenario.followers.len())?;
    let (forwards, tap) = open_forwards(&cfg.forward).await?;
    outputs.set_tap(tap);
    let links: Vec<Vec<u8>> = attachments.iter().map(|a| a.vehicles.clone()).collect();
    let mut driver = StationDriver::new(&cfg.driver, &links, outputs);
    let senders: Vec<TransportSender> = attachments.iter().map(|a| a.transport.sender()).collect();
    // The forward endpoints are received from too, after the vehicles' links: link indices
    // from `vehicle_links` on are tools.
    let vehicle_links = attachments.len();
    let mut receivers = Receivers::spawn(
        attachments
            .into_iter()
            .map(|a| a.transport)
            .chain(forwards)
            .collect(),
    );

    let mut view = cfg.view.as_ref().map(|v| v.publisher(&cfg.driver.scenario));
    let clock = Instant::now();
    let secs = |at: Instant| at.saturating_duration_since(clock).as_secs_f64();
    tokio::pin!(shutdown);
    let mut interrupted = false;
    // A panic in the loop is caught here, so that the exit HOLD below still goes out.
    let looped = std::panic::AssertUnwindSafe(async {
        loop {
            let now = secs(Instant::now());
            if driver.phase_over(now) {
                return Ok(());
            }
            for o in driver.poll(now, unix_micros_now(), || receivers.link_stats())? {
                send(&senders, &o);
            }
            // A swap into a watch channel at most every 50 ms: the web side never blocks this.
            if let Some(v) = &mut view {
                v.publish(now, driver.station());
            }
            // Sleep until the driver's next deadline (tokio's timer is ~1 ms, plenty for
            // 50 Hz setpoints whose times are computed, not measured) or the next frame.
            let wake = clock + Duration::from_secs_f64(driver.next_deadline().max(0.0));
            tokio::select! {
                _ = &mut shutdown => { interrupted = true; return Ok(()); }
                command = controls.recv() => {
                    driver.operate(secs(Instant::now()), command)?;
                    if command == Command::Act(OperatorAction::Quit) {
                        interrupted = true;
                        return Ok(());
                    }
                }
                _ = tokio::time::sleep_until(wake.into()) => {}
                got = receivers.rx.recv() => {
                    let Some(first) = got else { anyhow::bail!("every transport closed") };
                    let mut batch = vec![first];
                    while let Ok(more) = receivers.rx.try_recv() {
                        batch.push(more);
                    }
                    driver.note_backlog(batch.len());
                    for (link, at, frame, from) in batch {
                        if link >= vehicle_links {
                            for o in driver.from_tool(unix_micros_now(), &frame)? {
                                send(&senders, &o);
                            }
                            continue;
                        }
                        driver.receive(secs(at), unix_micros_now(), link, &frame, from)?;
                    }
                }
            }
        }
    })
    .catch_unwind()
    .await;
    let result: anyhow::Result<()> = looped.unwrap_or_else(|panic| {
        let what = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "?".into());
        Err(anyhow::anyhow!("the control loop panicked: {what}"))
    });
    // The run is over, however it ended: every vehicle is put in HOLD, with a bounded wait
    // for the answers. An error that ended the loop does not skip this.
    if let Err(e) = &result {
        tracing::error!("the run failed ({e:#}): holding every vehicle before exiting");
    }
    // The terminal is given back before the reports are printed.
    drop(controls);
    let held = hold_on_exit(&mut driver, &senders, &mut receivers, vehicle_links, clock).await;
    let result = result.and(held);
    if let Some(mut v) = view.take() {
        v.finish(secs(Instant::now()), driver.station());
    }
    // Whatever happened above, the logs are flushed and the reports attempted before the
    // error (if any) is returned: an error exit keeps what can be kept.
    let flushed = driver.flush();
    let stats = receivers.link_stats();
    drop(receivers);
    let now = secs(Instant::now());
    let finished = driver.finish(now, &stats, serde_json::Map::new(), interrupted);
    result?;
    flushed?;
    finished
}

/// The exit: HOLD to every vehicle, retried, taking in the answers, until each answered or
/// the commander's wait (a couple of seconds) is over.
async fn hold_on_exit(
    driver: &mut StationDriver,
    senders: &[TransportSender],
    receivers: &mut Receivers,
    vehicle_links: usize,
    clock: Instant,
) -> anyhow::Result<()> {
    let secs = |at: Instant| at.saturating_duration_since(clock).as_secs_f64();
    driver.begin_exit(secs(Instant::now()))?;
    loop {
        let now = secs(Instant::now());
        for o in driver.poll(now, unix_micros_now(), Vec::new)? {
            send(senders, &o);
        }
        if driver.phase_over(now) {
            return Ok(());
        }
        let wake = clock + Duration::from_secs_f64(driver.next_deadline().clamp(0.0, 1e6));
        tokio::select! {
            _ = tokio::time::sleep_until(wake.into()) => {}
            got = receivers.rx.recv() => {
                let Some(first) = got else { return Ok(()) };
                let mut batch = vec![first];
                while let Ok(more) = receivers.rx.try_recv() {
                    batch.push(more);
                }
                // Tools are not relayed to during the exit: the vehicles are being stopped.
                for (link, at, frame, from) in batch.into_iter().filter(|r| r.0 < vehicle_links) {
                    driver.receive(secs(at), unix_micros_now(), link, &frame, from)?;
                }
            }
        }
    }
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
    let mut files = Vec::new();
    for r in scenario.robots() {
        let path = dir.join(format!("vehicle-{}.toml", r.system_id));
        let mut file = vehicle_sim::VehicleFile::from(&r.vehicle);
        // A stock follower is spawned as `vehicle-sim`'s profile of its autopilot, so the
        // ground station commands it in the numbers it answers to.
        if let Some(f) = scenario
            .followers
            .iter()
            .find(|f| f.robot.system_id == r.system_id)
        {
            file.autopilot = f.autopilot;
        }
        let text = file.to_toml();
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
        files.push((r.system_id, path));
    }
    Ok(files)
}
