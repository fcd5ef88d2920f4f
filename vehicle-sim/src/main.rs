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
use proto::frame::FrameEncoder;
use proto::transport::{Transport, TransportSender};
use proto::MavMessage;
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};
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
}

/// Frames dropped on receipt, by reason.
#[derive(Debug, Default)]
struct Drops {
    wrong_sender: AtomicU64,
    not_for_us: AtomicU64,
    stale: AtomicU64,
    bad_setpoint: AtomicU64,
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

/// Sends messages with one sequence counter shared by both threads.
#[derive(Clone)]
struct Outbox {
    sender: TransportSender,
    encoder: Arc<Mutex<FrameEncoder>>,
}

impl Outbox {
    fn send(&self, msg: &MavMessage) {
        let frame = self
            .encoder
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .encode(msg);
        if let Err(e) = self.sender.send(&frame, 0) {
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
    drops: Arc<Drops>,
) {
    let mut next_heartbeat = 0.0;
    while !stop.load(Ordering::Relaxed) {
        let deadline = start + Duration::from_secs_f64(rt.time());
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
        while let Ok((at, sp)) = setpoints.try_recv() {
            let local = at.saturating_duration_since(start).as_secs_f64();
            if rt.on_setpoint(local, sp) == SetpointOutcome::Stale {
                drops.stale.fetch_add(1, Ordering::Relaxed);
            }
        }
        // Telemetry of the state at the step's start, so time_boot_ms matches the state.
        if let Some(tel) = rt.telemetry() {
            for msg in tel.encode() {
                outbox.send(&msg);
            }
        }
        if rt.time() >= next_heartbeat {
            next_heartbeat += 1.0;
            outbox.send(&Heartbeat::Vehicle(rt.mode()).encode());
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
    let mut transport = Transport::open(&args.connect)
        .await
        .with_context(|| format!("opening {}", args.connect))?;
    {
        let mut out = std::io::stdout().lock();
        writeln!(
            out,
            "READY sysid={} endpoint={}",
            args.system_id,
            transport.endpoint()
        )?;
        out.flush()?;
    }
    let start = Instant::now();
    let outbox = Outbox {
        sender: transport.sender(),
        encoder: Arc::new(Mutex::new(FrameEncoder::new(
            args.system_id,
            VEHICLE_COMPONENT_ID,
        ))),
    };
    let stop = Arc::new(AtomicBool::new(false));
    let drops = Arc::new(Drops::default());
    let (tx, rx) = mpsc::channel();
    let control = {
        let (outbox, stop, drops) = (outbox.clone(), stop.clone(), drops.clone());
        let rt = VehicleRuntime::new(&vehicle, cfg);
        std::thread::Builder::new()
            .name("control".into())
            .spawn(move || control_loop(rt, outbox, rx, stop, start, drops))?
    };
    tracing::info!(sysid = args.system_id, endpoint = %args.connect, "vehicle running");

    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let own = args.system_id;
    let result: anyhow::Result<()> = loop {
        tokio::select! {
            _ = term.recv() => break Ok(()),
            r = tokio::signal::ctrl_c() => break r.map_err(Into::into),
            r = transport.recv() => {
                let (frame, _) = match r {
                    Ok(f) => f,
                    Err(e) => break Err(e).context("receiving"),
                };
                let Ok(msg) = frame.decode() else { continue };
                if frame.sysid() != args.gcs_system_id {
                    drops.wrong_sender.fetch_add(1, Ordering::Relaxed);
                    continue;
                }
                match &msg {
                    MavMessage::SET_POSITION_TARGET_LOCAL_NED(_) => match TargetSetpoint::decode(&msg) {
                        Ok(sp) if sp.target_system == own => {
                            let _ = tx.send((Instant::now(), sp));
                        }
                        Ok(_) => { drops.not_for_us.fetch_add(1, Ordering::Relaxed); }
                        Err(_) => { drops.bad_setpoint.fetch_add(1, Ordering::Relaxed); }
                    },
                    MavMessage::TIMESYNC(_) => {
                        let now_ns = start.elapsed().as_nanos() as i64 + 1;
                        if let Some(reply) = timesync_reply(&msg, now_ns) {
                            outbox.send(&reply);
                        }
                    }
                    _ => {}
                }
            }
        }
    };
    stop.store(true, Ordering::Relaxed);
    let _ = control.join();
    let stats = transport.stats();
    tracing::info!(
        frames_ok = stats.parser.frames_ok,
        bad_crc = stats.parser.bad_crc,
        wrong_sender = drops.wrong_sender.load(Ordering::Relaxed),
        not_for_us = drops.not_for_us.load(Ordering::Relaxed),
        stale = drops.stale.load(Ordering::Relaxed),
        bad_setpoint = drops.bad_setpoint.load(Ordering::Relaxed),
        "vehicle stopped"
    );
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
