//! `link-emu`: relays MAVLink frames between a ground-station side (`--a`)
//! and a vehicle side (`--b`) with a constant delay each way and, per
//! direction, the faults of `docs/faults.md` (loss, bursty loss, jitter,
//! duplication, reordering, corruption, outages), reproducible from `--seed`.
//!
//! On startup it prints exactly one line to stdout,
//! `READY a=<endpoint> b=<endpoint>`, with the real ports where 0 was asked
//! for, so a parent process can connect to it. Logs go to stderr. On SIGTERM
//! or SIGINT it stops, prints one line `STATS {json}` with the counters of
//! both directions ([`RelayStats::stats_line`]) and exits with status 0.

use std::io::Write;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use link_emu::link::{FaultConfig, GilbertElliott, Outage};
use link_emu::relay::{Relay, RelayConfig, RelayStats};
use proto::address::Endpoint;

/// Relay MAVLink between two endpoints with an emulated delay and faults.
/// Percentages are 0..=100, times are seconds >= 0; every `-down` option
/// applies a -> b and has an `-up` twin for b -> a.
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
    #[arg(long, default_value = "0", value_parser = seconds, value_name = "SECONDS")]
    delay_down: Duration,
    /// One-way delay b -> a in seconds.
    #[arg(long, default_value = "0", value_parser = seconds, value_name = "SECONDS")]
    delay_up: Duration,
    /// Seed of every fault decision; the same seed and traffic give the
    /// same faults.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    down: DownFaults,
    #[command(flatten)]
    up: UpFaults,
}

/// Declares the fault options of one direction, so both sides are spelt
/// once and cannot drift apart. (`help = concat!(..)` rather than doc
/// comments, which clap reads before `concat!` expands.)
macro_rules! fault_args {
    ($name:ident, $dir:literal, $loss:ident, $ge:ident, $jitter:ident, $jitter_reorder:ident,
     $duplicate:ident, $reorder:ident, $corrupt:ident, $outage:ident, $during:ident) => {
        #[derive(Debug, clap::Args)]
        struct $name {
            #[arg(long, help = concat!("Independent loss ", $dir, ", percent (netem `loss`)."), default_value = "0", value_parser = percent, value_name = "PERCENT")]
            $loss: f64,
            #[arg(long, help = concat!("Gilbert-Elliott bursty loss ", $dir, ": p,r[,1-h[,1-k]] in percent (netem `loss gemodel`); 1-h defaults to 100, 1-k to 0."), value_parser = gilbert_elliott, value_name = "P,R,1-H,1-K")]
            $ge: Option<GilbertElliott>,
            #[arg(long, help = concat!("Jitter ", $dir, ": extra delay uniform in [-J, +J] seconds (netem `delay D J distribution uniform`)."), default_value = "0", value_parser = seconds, value_name = "SECONDS")]
            $jitter: Duration,
            #[arg(long, help = concat!("Let jitter ", $dir, " reorder frames, as netem does; by default order is kept."))]
            $jitter_reorder: bool,
            #[arg(long, help = concat!("Duplication ", $dir, ", percent: the frame is released twice (netem `duplicate`)."), default_value = "0", value_parser = percent, value_name = "PERCENT")]
            $duplicate: f64,
            #[arg(long, help = concat!("Reordering ", $dir, ", percent: the frame skips delay and jitter and overtakes those waiting (netem `reorder P% gap 1`)."), default_value = "0", value_parser = percent, value_name = "PERCENT")]
            $reorder: f64,
            #[arg(long, help = concat!("Corruption ", $dir, ", percent: one random bit of one random byte is flipped (netem `corrupt`)."), default_value = "0", value_parser = percent, value_name = "PERCENT")]
            $corrupt: f64,
            #[arg(long, help = concat!("Outage ", $dir, ": T1-T2 in seconds since start; frames arriving in [T1, T2) are dropped. Repeatable."), value_parser = outage, value_name = "T1-T2")]
            $outage: Vec<Outage>,
            #[arg(long, help = concat!("Apply the random faults ", $dir, " only to frames arriving in [T1, T2) seconds since start; outside, only the delay (and outages) apply."), value_parser = outage, value_name = "T1-T2")]
            $during: Option<Outage>,
        }

        impl $name {
            fn config(&self) -> FaultConfig {
                FaultConfig {
                    loss: self.$loss,
                    gilbert_elliott: self.$ge,
                    jitter: self.$jitter,
                    jitter_reorder: self.$jitter_reorder,
                    duplicate: self.$duplicate,
                    reorder: self.$reorder,
                    corrupt: self.$corrupt,
                    outages: self.$outage.clone(),
                    active: self.$during.clone(),
                }
            }
        }
    };
}

fault_args!(
    DownFaults,
    "a -> b",
    loss_down,
    ge_down,
    jitter_down,
    jitter_reorder_down,
    duplicate_down,
    reorder_down,
    corrupt_down,
    outage_down,
    faults_during_down
);
fault_args!(
    UpFaults,
    "b -> a",
    loss_up,
    ge_up,
    jitter_up,
    jitter_reorder_up,
    duplicate_up,
    reorder_up,
    corrupt_up,
    outage_up,
    faults_during_up
);

// The parsers below return a message that clap prints after
// "invalid value 'X' for '--flag <VALUE>':", so every error names its flag.

fn number(s: &str) -> Result<f64, String> {
    s.trim()
        .parse::<f64>()
        .map_err(|_| format!("'{s}' is not a number"))
}

fn percent(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if !(0.0..=100.0).contains(&v) {
        return Err(format!("must be a percentage in 0..=100, got {v}"));
    }
    Ok(v)
}

fn seconds_f64(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if !v.is_finite() || v < 0.0 {
        return Err(format!("must be a number of seconds >= 0, got {v}"));
    }
    Ok(v)
}

fn seconds(s: &str) -> Result<Duration, String> {
    Duration::try_from_secs_f64(seconds_f64(s)?).map_err(|e| e.to_string())
}

fn gilbert_elliott(s: &str) -> Result<GilbertElliott, String> {
    let parts: Vec<&str> = s.split(',').collect();
    if !(2..=4).contains(&parts.len()) {
        return Err(format!(
            "expected p,r[,1-h[,1-k]] (2 to 4 percentages in 0..=100), got {} values",
            parts.len()
        ));
    }
    let mut v = [0.0, 0.0, 100.0, 0.0];
    for (i, p) in parts.iter().enumerate() {
        let name = ["p", "r", "1-h", "1-k"][i];
        v[i] = percent(p).map_err(|e| format!("{name} {e}"))?;
    }
    Ok(GilbertElliott {
        p: v[0],
        r: v[1],
        loss_bad: v[2],
        loss_good: v[3],
    })
}

fn outage(s: &str) -> Result<Outage, String> {
    let (a, b) = s
        .split_once('-')
        .ok_or_else(|| format!("expected T1-T2 in seconds, e.g. 5.0-7.0, got '{s}'"))?;
    let (start, end) = (seconds(a)?, seconds(b)?);
    if start >= end {
        return Err(format!(
            "T1 must be before T2, got {}-{}",
            start.as_secs_f64(),
            end.as_secs_f64()
        ));
    }
    Ok(Outage { start, end })
}

fn print_line(line: &str) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{line}")?;
    out.flush()?;
    Ok(())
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
        delay_down: args.delay_down,
        delay_up: args.delay_up,
        faults_down: args.down.config(),
        faults_up: args.up.config(),
        seed: args.seed,
    };
    let relay = Relay::start(cfg.clone())
        .await
        .context("starting the relay")?;
    print_line(&relay.ready_line())?;
    tracing::info!(
        a = %relay.a(),
        b = %relay.b(),
        down = ?cfg.delay_down,
        up = ?cfg.delay_up,
        seed = cfg.seed,
        faults_down = ?cfg.faults_down,
        faults_up = ?cfg.faults_up,
        "relaying"
    );
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    tokio::select! {
        _ = term.recv() => tracing::info!("SIGTERM"),
        r = tokio::signal::ctrl_c() => { r?; tracing::info!("SIGINT") }
    }
    // Final counters come after the release threads have stopped, so they
    // no longer move.
    let stats: RelayStats = relay.shutdown();
    tracing::info!(
        down_released = stats.down.released,
        down_undelivered = stats.down.undelivered,
        up_released = stats.up.released,
        up_undelivered = stats.up.undelivered,
        "stopping"
    );
    print_line(&stats.stats_line())?;
    Ok(())
}
