//! `vehicle-sim`: one simulated robot as a process. It runs the plant and the super-twisting
//! controller in real time on a fixed internal step, tracks the newest setpoint from the
//! ground station and reports telemetry, over any transport address (`udpout:`, `udpin:`,
//! `serial:` ...).
//!
//! Threads: the tokio runtime receives and answers (TIMESYNC) frames; a dedicated control thread
//! runs the 1 kHz loop against deadlines on the monotonic clock (std's sleep is precise to tens
//! of microseconds, tokio's timers only to a millisecond), catching up step by step when late
//! so simulated time never drifts from wall time.

use anyhow::{bail, Context};
use clap::Parser;
use proto::address::Endpoint;
use proto::contract::{
    timesync_reply, Heartbeat, TargetSetpoint, GCS_SYSTEM_ID, VEHICLE_COMPONENT_ID,
};
use proto::signing::{Framer, Signer, SigningKey, Verifier};
use proto::tlog::unix_micros_now;
use proto::transport::{Dest, Transport, TransportSender};
use proto::MavMessage;
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};
use vehicle_sim::inbox::{Command, VehicleInbox};
use vehicle_sim::{
    paper_robot, RuntimeConfig, SetpointOutcome, VehicleConfig, VehicleFile, VehicleRuntime,
};

/// Run one simulated robot.
#[derive(Debug, Parser)]
#[command(name = "vehicle-sim", version)]
struct Args {
    /// This vehicle's MAVLink system id.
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
    #[arg(long, default_value_t = 50.0)]
    telemetry_rate: f64,
    /// Coast along the last setpoint once it is older than this [s].
    #[arg(long, default_value_t = 0.1)]
    coast_after: f64,
    /// Brake and hold once the last setpoint is older than this [s].
    #[arg(long, default_value_t = 1.0)]
    hold_after: f64,
    /// MAVLink 2 signing key file (64 hex digits, or a passphrase hashed with SHA-256 as
    /// MAVProxy does). With it, outgoing frames are signed and only correctly signed frames
    /// are obeyed.
    #[arg(long)]
    signing_key: Option<PathBuf>,
    /// Signing link id of this vehicle's outgoing frames.
    #[arg(long, default_value_t = 0)]
    link_id: u8,
}

fn vehicle_config(args: &Args) -> anyhow::Result<VehicleConfig> {
    if let Some(path) = &args.vehicle {
        return Ok(VehicleFile::load(path)?);
    }
    match args.system_id {
        1..=3 => Ok(paper_robot(args.system_id as usize - 1).expect("paper robot")),
        id => bail!("no --vehicle file given and system id {id} is not one of the paper scenario's (1, 2, 3)"),
    }
}

fn check_positive(name: &str, v: f64) -> anyhow::Result<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        bail!("--{name} must be a finite number > 0, got {v}")
    }
}

/// Sends messages with one sequence counter and signing stream shared by both threads.
#[derive(Clone)]
struct Outbox {
    sender: TransportSender,
    framer: Arc<Mutex<Framer>>,
    /// Where the last authentic ground-station frame came from: where to send on `udpin`
    /// (`udpout`, `tcpout` and serial have their one peer anyway).
    ground: Arc<Mutex<Option<SocketAddr>>>,
}

impl Outbox {
    fn send(&self, msg: &MavMessage) {
        let frame = self
            .framer
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .frame(msg, unix_micros_now());
        let ground = *self.ground.lock().unwrap_or_else(|e| e.into_inner());
        if let Err(e) = self.sender.send_to(&frame, Dest::Peers(ground.as_slice())) {
            tracing::debug!("send failed: {e}");
        }
    }
}

fn control_loop(
    mut rt: VehicleRuntime,
    outbox: Outbox,
    setpoints: mpsc::Receiver<(Instant, TargetSetpoint)>,
    stop: Arc<AtomicBool>,
    start: Instant,
    stale: Arc<AtomicU64>,
) {
    let mut next_heartbeat = 0.0;
    let mut reported_mode = rt.mode();
    while !stop.load(Ordering::Relaxed) {
        let deadline = start + Duration::from_secs_f64(rt.time());
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
        while let Ok((at, sp)) = setpoints.try_recv() {
            let local = at.saturating_duration_since(start).as_secs_f64();
            if rt.on_setpoint(local, sp) == SetpointOutcome::Stale {
                stale.fetch_add(1, Ordering::Relaxed);
            }
        }
        // Telemetry of the state at the step's start, so time_boot_ms matches the state.
        if let Some(tel) = rt.telemetry() {
            for msg in tel.encode() {
                outbox.send(&msg);
            }
        }
        // A heartbeat once a second, and at once when the mode changes, so the ground station
        // sees coasting and holding as they start.
        if rt.time() >= next_heartbeat || rt.mode() != reported_mode {
            if rt.time() >= next_heartbeat {
                next_heartbeat += 1.0;
            }
            reported_mode = rt.mode();
            outbox.send(&Heartbeat::Vehicle(reported_mode).encode());
        }
        rt.step();
    }
}

async fn run(args: Args) -> anyhow::Result<()> {
    let vehicle = vehicle_config(&args)?;
    let cfg = RuntimeConfig {
        step: check_positive("step", args.step)?,
        telemetry_period: 1.0 / check_positive("telemetry-rate", args.telemetry_rate)?,
        coast_after: check_positive("coast-after", args.coast_after)?,
        hold_after: check_positive("hold-after", args.hold_after)?,
    };
    let key = match &args.signing_key {
        Some(path) => {
            Some(SigningKey::load(path).with_context(|| "loading the signing key".to_string())?)
        }
        None => None,
    };
    let mut transport = Transport::open(&args.connect)
        .await
        .with_context(|| format!("opening {}", args.connect))?;
    {
        let mut out = std::io::stdout().lock();
        writeln!(
            out,
            "READY sysid={} endpoint={} local={}",
            args.system_id,
            transport.endpoint(),
            transport
                .local_addr()
                .map_or("-".to_string(), |a| a.to_string())
        )?;
        out.flush()?;
    }
    let start = Instant::now();
    let signer = key.clone().map(|k| Signer::new(k, args.link_id));
    let outbox = Outbox {
        sender: transport.sender(),
        framer: Arc::new(Mutex::new(Framer::new(
            args.system_id,
            VEHICLE_COMPONENT_ID,
            signer,
        ))),
        ground: Arc::default(),
    };
    let mut inbox = VehicleInbox::new(
        args.system_id,
        args.gcs_system_id,
        key.map(|k| Verifier::new(k, false)),
    );
    let stop = Arc::new(AtomicBool::new(false));
    let stale = Arc::new(AtomicU64::new(0));
    let (tx, rx) = mpsc::channel();
    let control = {
        let (outbox, stop, stale) = (outbox.clone(), stop.clone(), stale.clone());
        let rt = VehicleRuntime::new(&vehicle, cfg);
        std::thread::Builder::new()
            .name("control".into())
            .spawn(move || control_loop(rt, outbox, rx, stop, start, stale))?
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
                let command = inbox.accept(&frame, unix_micros_now());
                // Answer only where authentic ground-station frames come from, so a forged
                // frame cannot redirect this vehicle's telemetry.
                if let (Some(_), Some(addr)) = (&command, from) {
                    *outbox.ground.lock().unwrap_or_else(|e| e.into_inner()) = Some(addr);
                }
                match command {
                    Some(Command::Setpoint(sp)) => {
                        let _ = tx.send((Instant::now(), sp));
                    }
                    Some(Command::Timesync(msg)) => {
                        let now_ns = start.elapsed().as_nanos() as i64 + 1;
                        if let Some(reply) = timesync_reply(&msg, now_ns) {
                            outbox.send(&reply);
                        }
                    }
                    Some(Command::Nothing) | None => {}
                }
            }
        }
    };
    stop.store(true, Ordering::Relaxed);
    let _ = control.join();
    let parser = transport.stats().parser;
    let mut drops = inbox.drops;
    drops.stale = stale.load(Ordering::Relaxed);
    // One machine-readable line, so whoever started the vehicle can account for every frame.
    let stats = serde_json::json!({
        "sysid": args.system_id,
        "frames_ok": parser.frames_ok,
        "bad_crc": parser.bad_crc,
        "unknown_msgid": parser.unknown_msgid,
        "bytes_discarded": parser.bytes_discarded,
        "setpoints": inbox.setpoints,
        "drops": drops,
    });
    tracing::info!("vehicle stopped: {stats}");
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "STATS {stats}");
    let _ = out.flush();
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
