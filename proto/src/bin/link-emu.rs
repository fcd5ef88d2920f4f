//! `link-emu`: relays MAVLink frames between a ground-station side (`--a`)
//! and a vehicle side (`--b`) with a constant delay each way.
//!
//! On startup it prints exactly one line to stdout,
//! `READY a=<endpoint> b=<endpoint>`, with the real ports where 0 was asked
//! for, so a parent process can connect to it. Logs go to stderr. It exits
//! cleanly on SIGTERM or SIGINT.

use std::io::Write;
use std::time::Duration;

use anyhow::{bail, Context};
use clap::Parser;
use proto::address::Endpoint;
use proto::relay::{Relay, RelayConfig};

/// Relay MAVLink between two endpoints with an emulated delay.
#[derive(Debug, Parser)]
#[command(name = "link-emu", version)]
struct Args {
    /// Ground-station side, e.g. udpin:127.0.0.1:0 or udpout:127.0.0.1:14550.
    #[arg(long)]
    a: Endpoint,
    /// Vehicle side, e.g. udpin:127.0.0.1:0 or serial:/dev/pts/3:57600.
    #[arg(long)]
    b: Endpoint,
    /// One-way delay a -> b in seconds.
    #[arg(long, default_value_t = 0.0)]
    delay_down: f64,
    /// One-way delay b -> a in seconds.
    #[arg(long, default_value_t = 0.0)]
    delay_up: f64,
}

fn seconds(name: &str, s: f64) -> anyhow::Result<Duration> {
    if !s.is_finite() || s < 0.0 {
        bail!("--{name} must be a non-negative number of seconds, got {s}");
    }
    Ok(Duration::from_secs_f64(s))
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let args = Args::parse();
    let cfg = RelayConfig {
        a: args.a,
        b: args.b,
        delay_down: seconds("delay-down", args.delay_down)?,
        delay_up: seconds("delay-up", args.delay_up)?,
    };
    let relay = Relay::start(cfg.clone())
        .await
        .context("starting the relay")?;
    {
        let mut out = std::io::stdout().lock();
        writeln!(out, "{}", relay.ready_line())?;
        out.flush()?;
    }
    tracing::info!(
        a = %relay.a(),
        b = %relay.b(),
        down = ?cfg.delay_down,
        up = ?cfg.delay_up,
        "relaying"
    );
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    tokio::select! {
        _ = term.recv() => tracing::info!("SIGTERM"),
        r = tokio::signal::ctrl_c() => { r?; tracing::info!("SIGINT") }
    }
    let (down, up) = (relay.down_stats(), relay.up_stats());
    tracing::info!(
        down_released = down.released,
        down_undelivered = down.undelivered,
        up_released = up.released,
        up_undelivered = up.undelivered,
        "stopping"
    );
    relay.shutdown();
    Ok(())
}
