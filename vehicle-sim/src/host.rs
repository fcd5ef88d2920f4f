//! `vehicle-sim --host SYSID=FILE ...`: many simulated robots in one process, each with its
//! own system id, vehicle file and transport (its own UDP socket to `--connect`), all stepped
//! by one control thread against 1 ms deadlines. A machine's process count and wake-ups then
//! no longer grow with the fleet: a hundred vehicles are one process, one deadline loop and
//! one receive thread (the tokio runtime's), instead of a hundred of each.
//!
//! Each vehicle is the same [`VehicleNode`](vehicle_sim::node::VehicleNode) a single
//! `vehicle-sim` runs, with the shared options (`--gcs-system-id`, `--signing-key`, `--home`,
//! rates, ...), so it answers and times everything exactly as a process of its own would.
//! The READY line lists the system ids; at exit each vehicle prints its own `STATS` line.

use super::{lock, print_ready, print_stats, runtime_config, shared_node, vehicle_config};
use super::{Args, SharedNode, Uplink};
use anyhow::{bail, Context};
use proto::clock::unix_micros_now;
use proto::transport::Transport;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Most vehicles one process hosts.
pub const MAX_HOSTED: usize = 253;
/// Most steps one vehicle catches up in one pass of the loop, so a late vehicle cannot starve
/// the others.
const CATCH_UP: usize = 50;

/// Parses `SYSID=FILE`.
pub fn parse_hosted(s: &str) -> Result<(u8, PathBuf), String> {
    let (id, file) = s
        .split_once('=')
        .ok_or_else(|| format!("expected SYSID=FILE, got {s:?}"))?;
    let id: u8 = id
        .parse()
        .map_err(|_| format!("system id must be 1..=254, got {id:?}"))?;
    Ok((id, PathBuf::from(file)))
}

/// One hosted vehicle.
struct Hosted {
    id: u8,
    node: SharedNode,
    uplink: Uplink,
    /// Its boot: vehicle i boots i mod 20 ms after the first, so their 50 Hz telemetry
    /// spreads over the period instead of leaving in one burst of the whole fleet.
    start: Instant,
}

/// The boot stagger of hosted vehicle `i` [ms].
fn stagger_ms(i: usize) -> u64 {
    (i % 20) as u64
}

/// The deadline loop over every hosted vehicle: sleeps until the earliest one's next step,
/// then steps every vehicle that is due (catching up step by step, at most [`CATCH_UP`] per
/// pass), so simulated time never drifts from wall time.
fn host_loop(vehicles: &[Hosted], stop: &AtomicBool, start: Instant) {
    let mut out = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        let deadline = vehicles
            .iter()
            .map(|v| v.start + Duration::from_secs_f64(lock(&v.node).time()))
            .min()
            .unwrap_or(start);
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
        for v in vehicles {
            let now = Instant::now()
                .saturating_duration_since(v.start)
                .as_secs_f64();
            let mut n = lock(&v.node);
            for _ in 0..CATCH_UP {
                if n.time() > now {
                    break;
                }
                n.step(unix_micros_now(), &mut out);
                v.uplink.send_all(&out);
                out.clear();
            }
        }
    }
}

/// Runs every vehicle of `--host` until SIGTERM or Ctrl-C.
pub async fn run_hosted(args: &Args) -> anyhow::Result<()> {
    if args.hosted.len() > MAX_HOSTED {
        bail!(
            "--host: at most {MAX_HOSTED} vehicles per process, got {}",
            args.hosted.len()
        );
    }
    if args.vehicle.is_some() {
        bail!("--vehicle and --host exclude each other: give each hosted vehicle's file in --host SYSID=FILE");
    }
    let runtime = runtime_config(args)?;
    let signing_key = args.signing_key()?;
    args.clock_skew()?;
    let mut seen = Vec::new();
    let mut prepared = Vec::new();
    for (id, path) in &args.hosted {
        if *id == 0 || *id == args.gcs_system_id || seen.contains(id) {
            bail!(
                "--host {id}={}: each hosted vehicle needs a system id of its own, 1..=254, not \
                 the ground station's ({})",
                path.display(),
                args.gcs_system_id
            );
        }
        seen.push(*id);
        let (vehicle, place) = vehicle_config(args, Some(path))?;
        let cfg = args.node_config(*id, signing_key.clone(), runtime, place)?;
        let transport = Transport::open(&args.connect)
            .await
            .with_context(|| format!("opening {} for vehicle {id}", args.connect))?;
        prepared.push((*id, vehicle, cfg, transport));
    }
    let ids: Vec<String> = seen.iter().map(|id| id.to_string()).collect();
    let (n, ids, to) = (ids.len(), ids.join(","), &args.connect);
    print_ready(format_args!("sysids={ids} count={n} endpoint={to}"));
    let start = Instant::now();
    let stop = Arc::new(AtomicBool::new(false));
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let mut vehicles = Vec::new();
    let mut receivers = Vec::new();
    for (i, (id, vehicle, cfg, mut transport)) in prepared.into_iter().enumerate() {
        let start = start + Duration::from_millis(stagger_ms(i));
        let node = shared_node(&vehicle, &cfg);
        let uplink = Uplink::new(transport.sender(), cfg.signing_key.is_some());
        let (n, up, mut stop_rx) = (node.clone(), uplink.clone(), stop_rx.clone());
        receivers.push(tokio::spawn(async move {
            let result: anyhow::Result<()> = loop {
                tokio::select! {
                    _ = stop_rx.changed() => break Ok(()),
                    r = transport.recv() => {
                        let (frame, from) = match r {
                            Ok(f) => f,
                            Err(e) => break Err(e).context("receiving"),
                        };
                        let now = Instant::now().saturating_duration_since(start).as_secs_f64();
                        up.deliver(&n, now, &frame, from);
                    }
                }
            };
            (transport, result)
        }));
        vehicles.push(Hosted {
            id,
            node,
            uplink,
            start,
        });
    }
    let vehicles = Arc::new(vehicles);
    let control = {
        let (vehicles, stop) = (vehicles.clone(), stop.clone());
        std::thread::Builder::new()
            .name("host-control".into())
            .spawn(move || host_loop(&vehicles, &stop, start))?
    };
    tracing::info!(vehicles = vehicles.len(), endpoint = %args.connect, "hosted vehicles running");
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let result: anyhow::Result<()> = tokio::select! {
        _ = term.recv() => Ok(()),
        r = tokio::signal::ctrl_c() => r.map_err(Into::into),
    };
    let _ = stop_tx.send(true);
    stop.store(true, Ordering::Relaxed);
    let _ = control.join();
    for (v, handle) in vehicles.iter().zip(receivers) {
        match handle.await {
            Ok((transport, r)) => {
                if let Err(e) = r {
                    tracing::warn!("vehicle {}: {e:#}", v.id);
                }
                print_stats(v.id, &transport, &lock(&v.node));
            }
            Err(e) => tracing::warn!("vehicle {}: receive task failed: {e}", v.id),
        }
    }
    result
}
