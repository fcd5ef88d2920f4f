//! `vehicle-sim`: one simulated robot as a process. It runs the plant and the super-twisting
//! controller in real time on a fixed internal step, tracks the newest setpoint from the
//! ground station and reports telemetry, over any transport address (`udpout:`, `udpin:`,
//! `serial:` ...).
//!
//! Everything the vehicle decides is in [`VehicleNode`]; this shell only moves bytes and keeps
//! time. Threads: the tokio runtime receives frames and hands them to the node; a dedicated
//! control thread runs the 1 kHz loop against deadlines on the monotonic clock (std's sleep is
//! precise to tens of microseconds, tokio's timers only to a millisecond), catching up step by
//! step when late so simulated time never drifts from wall time.

use anyhow::{bail, Context};
use clap::Parser;
use proto::address::Endpoint;
use proto::autopilot::Autopilot;
use proto::clock::unix_micros_now;
use proto::contract::{GCS_SYSTEM_ID, TELEMETRY_RATE_HZ};
use proto::frame::RawFrame;
use proto::rover::Home;
use proto::signing::SigningKey;
use proto::transport::{Dest, Transport, TransportSender};
use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use vehicle_sim::node::{NodeConfig, VehicleNode, DEFAULT_CLOCK_SKEW};
use vehicle_sim::stock::{FaultOn, Faults, Takeover};
use vehicle_sim::{paper_robot, ControllerKind, RuntimeConfig, VehicleConfig, VehicleFile};

mod host;

/// Run one simulated robot.
#[derive(Debug, Parser)]
#[command(name = "vehicle-sim", version)]
struct Args {
    /// This vehicle's MAVLink system id, 1..=254 and not the ground station's (0 is the
    /// broadcast id).
    #[arg(long, default_value_t = 1)]
    system_id: u8,
    /// Where to speak MAVLink: udpout:HOST:PORT (to a ground station or link emulator),
    /// udpin:HOST:PORT, serial:PATH:BAUD, tcpout:HOST:PORT.
    #[arg(long)]
    connect: Endpoint,
    /// Vehicle file (plant, controller, disturbance, initial state). Without it, system ids
    /// 1, 2 and 3 are the paper scenario's leader and followers.
    #[arg(long)]
    vehicle: Option<PathBuf>,
    /// Accept setpoints only from this system id.
    #[arg(long, default_value_t = GCS_SYSTEM_ID)]
    gcs_system_id: u8,
    /// Internal control and integration step [s].
    #[arg(long, default_value_t = 0.001)]
    step: f64,
    /// Telemetry rate [Hz].
    #[arg(long, default_value_t = TELEMETRY_RATE_HZ)]
    telemetry_rate: f64,
    /// Coast along the last setpoint once it is older than this [s].
    #[arg(long, default_value_t = 0.1)]
    coast_after: f64,
    /// Brake and hold once the last setpoint is older than this [s] (at least --coast-after).
    #[arg(long, default_value_t = 1.0)]
    hold_after: f64,
    /// MAVLink 2 signing key file (64 hex digits, or a passphrase hashed with SHA-256 as
    /// MAVProxy does). With it, outgoing frames are signed and only correctly signed frames
    /// are obeyed.
    #[arg(long)]
    signing_key: Option<PathBuf>,
    /// With signing: how far the ground station's clock may lag this vehicle's [s]; signed
    /// frames stamped before this vehicle started, less this, are refused as too old.
    #[arg(long, default_value_t = DEFAULT_CLOCK_SKEW)]
    clock_skew: f64,
    /// Signing link id of this vehicle's outgoing frames.
    #[arg(long, default_value_t = 0)]
    link_id: u8,
    /// Boot armed in FORMATION, following setpoints at once, instead of disarmed in HOLD
    /// waiting for the ground station (or an operator) to arm it.
    #[arg(long)]
    autostart: bool,
    /// Also obey commands and parameter messages from this system id (MAVProxy,
    /// QGroundControl, a MAVSDK program; repeatable). Setpoints stay the ground station's.
    #[arg(long = "operator", value_name = "ID")]
    operators: Vec<u8>,
    /// Geodetic home of the local frame (x north, y east), for GLOBAL_POSITION_INT and
    /// HOME_POSITION: LAT,LON[,ALT] in degrees (WGS84) and metres above mean sea level,
    /// latitude in [-90, 90], longitude in [-180, 180], altitude in [-1000, 10000] (default
    /// 584). Overrides the vehicle file's `home`; default ArduPilot SITL's
    /// -35.363261,149.165230,584.
    #[arg(long, allow_hyphen_values = true)]
    home: Option<Home>,
    /// Host this vehicle in this process (repeatable, at most 253): SYSID=FILE, each with its
    /// own socket to --connect, all stepped by one 1 kHz loop (src/host.rs). Replaces
    /// --system-id and --vehicle; the other options apply to every hosted vehicle.
    #[arg(long = "host", value_name = "SYSID=FILE", value_parser = host::parse_hosted)]
    hosted: Vec<(u8, PathBuf)>,
    /// Discretization of the super-twisting law: `sta` (explicit Euler, the paper's) or
    /// `implicit-sta` (implicit Euler, chattering-free). Overrides the vehicle file's
    /// `controller`; default the file's, else `sta`.
    #[arg(long)]
    controller: Option<ControllerKind>,
    /// Which autopilot to behave as: `formation` (ours), `ardupilot-rover` (a stock
    /// ArduPilot Rover in GUIDED) or `px4` (a PX4 rover in Offboard); the stock ones drive with
    /// their firmware's law, `stock-rover` and `px4-rover` (src/stock.rs). Overrides the
    /// vehicle file's `autopilot`; default the file's, else `formation`.
    #[arg(long)]
    autopilot: Option<Autopilot>,
    /// For tests: answer DENIED to arming (`arm`) or mode changes (`mode`), changing nothing
    /// (repeatable).
    #[arg(long, value_name = "arm|mode")]
    refuse: Vec<FaultOn>,
    /// For tests: answer ACCEPTED to arming (`arm`) or mode changes (`mode`) but change
    /// nothing (repeatable).
    #[arg(long, value_name = "arm|mode")]
    ack_only: Vec<FaultOn>,
    /// For tests: a pilot switches to MANUAL (our own profile: HOLD) at AT seconds of the
    /// vehicle's clock and, with BACK, back to GUIDED / OFFBOARD (FORMATION) at BACK.
    #[arg(long, value_name = "AT[:BACK]")]
    takeover: Option<Takeover>,
    /// A stock profile: its arming checks pass this many seconds after boot (default: as its
    /// firmware was measured, 41.1 s for ardupilot-rover, whose boot stages come no later
    /// than this; 0: at once). Refused arming answers FAILED with the firmware's reason.
    #[arg(long, value_name = "S")]
    armable_after: Option<f64>,
}

impl Args {
    /// `--armable-after`, checked.
    fn armable_after(&self) -> anyhow::Result<Option<f64>> {
        match self.armable_after {
            Some(a) if !(a.is_finite() && (0.0..=3600.0).contains(&a)) => {
                bail!("--armable-after must be a number of seconds in [0, 3600], got {a}")
            }
            a => Ok(a),
        }
    }

    /// `--signing-key`, loaded.
    fn signing_key(&self) -> anyhow::Result<Option<SigningKey>> {
        let load = |path| SigningKey::load(path).context("loading the signing key");
        self.signing_key.as_ref().map(load).transpose()
    }

    /// `--clock-skew`, checked.
    fn clock_skew(&self) -> anyhow::Result<f64> {
        let skew = self.clock_skew;
        if !(skew.is_finite() && skew >= 0.0) {
            bail!("--clock-skew must be a finite number >= 0, got {skew}");
        }
        Ok(skew)
    }

    /// Vehicle `system_id`'s node: the options every vehicle shares, checked.
    fn node_config(
        &self,
        system_id: u8,
        signing_key: Option<SigningKey>,
        runtime: RuntimeConfig,
        (home, autopilot): (Home, Autopilot),
    ) -> anyhow::Result<NodeConfig> {
        Ok(NodeConfig {
            system_id,
            gcs_system_id: self.gcs_system_id,
            signing_key,
            link_id: self.link_id,
            runtime,
            home,
            clock_skew: self.clock_skew()?,
            autostart: self.autostart,
            operators: self.operators.clone(),
            autopilot,
            faults: Faults {
                refuse: self.refuse.clone(),
                ack_only: self.ack_only.clone(),
                takeover: self.takeover,
            },
            armable_after: self.armable_after()?,
        })
    }
}

/// The robot, its home and its autopilot: from vehicle file `path` when given, else the paper
/// scenario's robot for the system id; `--controller`, `--home` and `--autopilot` win over the
/// file's.
fn vehicle_config(
    args: &Args,
    path: Option<&Path>,
) -> anyhow::Result<(VehicleConfig, (Home, Autopilot))> {
    let (mut vehicle, home, autopilot) = match path {
        Some(path) => {
            let file = VehicleFile::read(path)?;
            let home = match args.home {
                Some(home) => home,
                None => file.home(path)?.unwrap_or_default(),
            };
            (file.check(path)?, home, file.autopilot)
        }
        None => match args.system_id {
            1..=3 => (
                paper_robot(args.system_id as usize - 1).expect("paper robot"),
                args.home.unwrap_or_default(),
                Autopilot::default(),
            ),
            id => bail!("no --vehicle file given and system id {id} is not one of the paper scenario's (1, 2, 3)"),
        },
    };
    if let Some(kind) = args.controller {
        vehicle.controller = kind;
    }
    Ok((vehicle, (home, args.autopilot.unwrap_or(autopilot))))
}

fn check_positive(name: &str, v: f64) -> anyhow::Result<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        bail!("--{name} must be a finite number > 0, got {v}")
    }
}

/// The node, shared by the control thread (steps) and the receive loop (frames).
type SharedNode = Arc<Mutex<VehicleNode>>;

/// A node booted now (its wall-clock start the present).
fn shared_node(vehicle: &VehicleConfig, cfg: &NodeConfig) -> SharedNode {
    let node = VehicleNode::new(vehicle, cfg, unix_micros_now());
    Arc::new(Mutex::new(node))
}

fn lock(node: &SharedNode) -> std::sync::MutexGuard<'_, VehicleNode> {
    node.lock().unwrap_or_else(|e| e.into_inner())
}

/// Where the vehicle's frames go: on `udpin`, to where the last authentic ground-station
/// frame came from and to where each operator's last authentic frame came from (`udpout`,
/// `tcpout` and serial have their one peer anyway). At most one address per allowed system
/// id, so the table is bounded by the allow-list.
#[derive(Clone)]
struct Uplink {
    sender: TransportSender,
    peers: Arc<Mutex<Peers>>,
}

/// The addresses answered: the ground station's first, then the operators' by system id.
/// The ground station's address moves only once the old one has been silent for
/// [`proto::route::ROUTE_SILENCE`], or for a signed frame: a stranger sending in its name
/// alongside it does not take the vehicle's telemetry.
#[derive(Default)]
struct Peers {
    /// The ground station's address and when it last spoke [s, the vehicle's clock].
    ground: Option<(SocketAddr, f64)>,
    /// Whether the vehicle checks signatures (every authentic frame is then signed).
    signed: bool,
    /// Frames from a second ground-station address while the first was live.
    conflicts: u64,
    operators: std::collections::BTreeMap<u8, SocketAddr>,
    all: Vec<SocketAddr>,
}

impl Peers {
    fn rebuild(&mut self) {
        self.all = self.ground.iter().map(|(a, _)| *a).collect();
        for a in self.operators.values() {
            if !self.all.contains(a) {
                self.all.push(*a);
            }
        }
    }
}

impl Uplink {
    /// Frames out through `sender`, answering nobody until an authentic frame arrives;
    /// `signed` when the vehicle checks signatures.
    fn new(sender: TransportSender, signed: bool) -> Self {
        Self {
            sender,
            peers: Arc::new(Mutex::new(Peers {
                signed,
                ..Peers::default()
            })),
        }
    }

    /// Hands a received frame to the node at `now` (its clock) and sends its replies. Answers
    /// only where authentic ground-station or operator frames come from, so a forged frame
    /// cannot redirect this vehicle's telemetry.
    fn deliver(&self, node: &SharedNode, now: f64, frame: &RawFrame, from: Option<SocketAddr>) {
        let mut n = lock(node);
        let received = n.on_frame(now, frame, unix_micros_now());
        if let (true, Some(addr)) = (received.authentic, from) {
            self.answer_to(addr, now);
        }
        if let (Some(sysid), Some(addr)) = (received.operator, from) {
            self.answer_operator(sysid, addr);
        }
        self.send_all(&received.replies);
    }

    fn send_all(&self, frames: &[Vec<u8>]) {
        let peers = self.peers.lock().unwrap_or_else(|e| e.into_inner());
        for f in frames {
            if let Err(e) = self.sender.send_to(f, Dest::Peers(&peers.all)) {
                tracing::debug!("send failed: {e}");
            }
        }
    }

    fn answer_to(&self, addr: SocketAddr, now: f64) {
        let mut peers = self.peers.lock().unwrap_or_else(|e| e.into_inner());
        match proto::route::decide(peers.ground, addr, now, peers.signed) {
            Err(live) => {
                peers.conflicts += 1;
                if peers.conflicts == 1 {
                    tracing::warn!(%addr, %live, "a second address speaks as the ground station while its own is live: not answered");
                }
            }
            Ok(old) => {
                peers.ground = Some((addr, now));
                if old != Some(addr) {
                    peers.rebuild();
                }
            }
        }
    }

    fn answer_operator(&self, sysid: u8, addr: SocketAddr) {
        let mut peers = self.peers.lock().unwrap_or_else(|e| e.into_inner());
        if peers.operators.get(&sysid) != Some(&addr) {
            peers.operators.insert(sysid, addr);
            peers.rebuild();
        }
    }
}

/// The 1 kHz loop: each step runs at its deadline on the monotonic clock, catching up step by
/// step when late, so simulated time never drifts from wall time.
fn control_loop(node: SharedNode, uplink: Uplink, stop: Arc<AtomicBool>, start: Instant) {
    let mut out = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        let deadline = start + Duration::from_secs_f64(lock(&node).time());
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
        // Sent before the node is let go, so frames leave in the order of their sequence
        // numbers even when the receive loop answers a TIMESYNC meanwhile.
        let mut n = lock(&node);
        n.step(unix_micros_now(), &mut out);
        uplink.send_all(&out);
        drop(n);
        out.clear();
    }
}

fn runtime_config(args: &Args) -> anyhow::Result<RuntimeConfig> {
    let coast_after = check_positive("coast-after", args.coast_after)?;
    let hold_after = check_positive("hold-after", args.hold_after)?;
    if hold_after < coast_after {
        bail!("--hold-after ({hold_after} s) must be at least --coast-after ({coast_after} s)");
    }
    Ok(RuntimeConfig {
        step: check_positive("step", args.step)?,
        telemetry_period: 1.0 / check_positive("telemetry-rate", args.telemetry_rate)?,
        coast_after,
        hold_after,
    })
}

/// This vehicle's and its ground station's ids: neither the broadcast id 0, and not equal.
fn check_ids(args: &Args) -> anyhow::Result<()> {
    if args.system_id == 0 {
        bail!("--system-id 0 is the broadcast id; use 1..=254");
    }
    if args.gcs_system_id == 0 {
        bail!("--gcs-system-id 0 is the broadcast id; use 1..=255");
    }
    if args.system_id == args.gcs_system_id {
        bail!(
            "--system-id {} is the ground station's (--gcs-system-id); use another id",
            args.system_id
        );
    }
    for &op in &args.operators {
        if op == 0 || op == args.system_id {
            bail!(
                "--operator {op}: an operator needs a system id of its own, not 0 (broadcast) nor this vehicle's ({})",
                args.system_id
            );
        }
    }
    Ok(())
}

/// The READY line whoever started the vehicle waits for. A closed stdout is no reason to
/// stop a vehicle (nobody is reading), so a failed write is logged, not fatal.
fn print_ready(line: std::fmt::Arguments) {
    let mut out = std::io::stdout().lock();
    if let Err(e) = writeln!(out, "READY {line}").and_then(|()| out.flush()) {
        tracing::warn!("READY line not written: {e}");
    }
}

/// One machine-readable line at exit, so whoever started the vehicle can account for every
/// frame.
fn print_stats(system_id: u8, transport: &Transport, node: &VehicleNode) {
    let transport_stats = transport.stats();
    let parser = transport_stats.parser;
    let stats = serde_json::json!({
        "sysid": system_id,
        "frames_ok": parser.frames_ok,
        "bad_crc": parser.bad_crc,
        "unknown_msgid": parser.unknown_msgid,
        "bytes_discarded": parser.bytes_discarded,
        "kernel_drops": transport_stats.kernel_drops,
        "setpoints": node.setpoints(),
        "early": node.early(),
        "gcs_restarts": node.gcs_restarts(),
        "drops": node.drops(),
        "status": node.status().label(),
        "commands": node.commands(),
        "params": node.params(),
    });
    tracing::info!("vehicle stopped: {stats}");
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "STATS {stats}");
    let _ = out.flush();
}

async fn run(args: Args) -> anyhow::Result<()> {
    if !args.hosted.is_empty() {
        return host::run_hosted(&args).await;
    }
    check_ids(&args)?;
    let runtime = runtime_config(&args)?;
    let (vehicle, place) = vehicle_config(&args, args.vehicle.as_deref())?;
    let cfg = args.node_config(args.system_id, args.signing_key()?, runtime, place)?;
    let mut transport = Transport::open(&args.connect)
        .await
        .with_context(|| format!("opening {}", args.connect))?;
    let (id, endpoint) = (args.system_id, transport.endpoint());
    let local = transport.local_addr().map(|a| a.to_string());
    let local = local.as_deref().unwrap_or("-");
    print_ready(format_args!("sysid={id} endpoint={endpoint} local={local}"));
    let start = Instant::now();
    let node = shared_node(&vehicle, &cfg);
    let uplink = Uplink::new(transport.sender(), args.signing_key.is_some());
    let stop = Arc::new(AtomicBool::new(false));
    let control = {
        let (node, uplink, stop) = (node.clone(), uplink.clone(), stop.clone());
        std::thread::Builder::new()
            .name("control".into())
            .spawn(move || control_loop(node, uplink, stop, start))?
    };
    tracing::info!(sysid = args.system_id, endpoint = %args.connect, signing = args.signing_key.is_some(), "vehicle running");

    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let result: anyhow::Result<()> = loop {
        tokio::select! {
            _ = term.recv() => break Ok(()),
            r = tokio::signal::ctrl_c() => break r.map_err(Into::into),
            r = transport.recv() => {
                let (frame, from) = match r {
                    Ok(f) => f,
                    Err(e) => break Err(e).context("receiving"),
                };
                uplink.deliver(&node, start.elapsed().as_secs_f64(), &frame, from);
            }
        }
    };
    stop.store(true, Ordering::Relaxed);
    let _ = control.join();
    print_stats(args.system_id, &transport, &lock(&node));
    result
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("vehicle-sim: error: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    match runtime.block_on(run(args)) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("vehicle-sim: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
