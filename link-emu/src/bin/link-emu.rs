//! `link-emu`: relays MAVLink frames between a ground-station side (`--a`)
//! and a vehicle side (`--b`) with a constant delay each way and, per
//! direction, the faults of `docs/faults.md` (loss, bursty loss, jitter,
//! duplication, reordering, corruption, outages), reproducible from `--seed`.
//!
//! On startup it prints exactly one line to stdout,
//! `READY a=<endpoint> b=<endpoint>`, with the real ports where 0 was asked
//! for, so a parent process can connect to it. Logs go to stderr. On SIGTERM
//! or SIGINT it stops, prints one line `STATS {json}` with the counters of
//! both directions ([`RelayStats::stats_line`]) and exits with status 0,
//! also when stdout has gone (the parent died): then the line goes to the
//! log on stderr instead.

use std::io::Write;

use anyhow::Context;
use clap::Parser;
use link_emu::cli::{self, FaultFlags};
use link_emu::relay::{Relay, RelayStats};
use link_emu::spec::LinkSpec;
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
    #[arg(long, default_value = "0", value_parser = cli::seconds, value_name = "SECONDS")]
    delay_down: f64,
    /// `--delay-up`, `--seed` and the faults of both directions, declared
    /// once in the library for every program that takes them.
    #[command(flatten)]
    faults: FaultFlags,
}

impl Args {
    /// The options in the vocabulary a scenario file uses, so both are
    /// checked and turned into fault configs by the same code. Flags not
    /// given stay unset and take [`LinkSpec::resolve`]'s defaults.
    fn spec(&self) -> LinkSpec {
        let mut spec = LinkSpec {
            delay_down: Some(self.delay_down),
            ..LinkSpec::default()
        };
        self.faults.apply(&mut spec);
        spec
    }
}

/// Print one line to stdout for the parent. A parent that has gone (a
/// closed pipe: EPIPE, since Rust ignores SIGPIPE) or any other write error
/// must not change how the relay runs or exits, so the failure is logged with
/// the line instead, and the caller goes on.
fn print_line(line: &str) {
    let mut out = std::io::stdout().lock();
    if let Err(e) = writeln!(out, "{line}").and_then(|()| out.flush()) {
        tracing::warn!("stdout is gone ({e}): {line}");
    }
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
    let cfg = args
        .spec()
        .resolve()
        .context("checking the options")?
        .relay_config(args.a, args.b);
    let relay = Relay::start(cfg.clone())
        .await
        .context("starting the relay")?;
    print_line(&relay.ready_line());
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
    print_line(&stats.stats_line());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse<S: AsRef<str>>(flags: &[S]) -> Result<Args, clap::Error> {
        let base = [
            "link-emu",
            "--a",
            "udpin:127.0.0.1:0",
            "--b",
            "udpin:127.0.0.1:0",
        ];
        Args::try_parse_from(
            base.into_iter()
                .map(String::from)
                .chain(flags.iter().map(|f| f.as_ref().to_string())),
        )
    }

    /// Every key, both directions different.
    const FILE: &str = r#"
        delay-down = 0.4
        delay-up = 0.05
        seed = 42
        loss-down = 10
        ge-down = "1,25,100,0"
        jitter-down = 0.02
        jitter-reorder-down = true
        duplicate-down = 2.5
        reorder-down = 1
        corrupt-down = 5
        outage-down = ["5-7", "9.5-10"]
        faults-during-down = "4-19"
        loss-up = 0.5
        ge-up = "5,30"
        jitter-up = 0.001
        duplicate-up = 100
        corrupt-up = 0.125
        outage-up = ["1-2"]
        faults-during-up = "0-60"
    "#;

    #[test]
    fn a_scenario_file_and_the_flags_give_the_same_link() {
        let file: LinkSpec = toml::from_str(FILE).unwrap();
        // As a user types them.
        let flags = [
            "--delay-down",
            "0.4",
            "--delay-up",
            "0.05",
            "--seed",
            "42",
            "--loss-down",
            "10",
            "--ge-down",
            "1,25,100,0",
            "--jitter-down",
            "0.02",
            "--jitter-reorder-down",
            "--duplicate-down",
            "2.5",
            "--reorder-down",
            "1",
            "--corrupt-down",
            "5",
            "--outage-down",
            "5-7",
            "--outage-down",
            "9.5-10",
            "--faults-during-down",
            "4-19",
            "--loss-up",
            "0.5",
            "--ge-up",
            "5,30",
            "--jitter-up",
            "0.001",
            "--duplicate-up",
            "100",
            "--corrupt-up",
            "0.125",
            "--outage-up",
            "1-2",
            "--faults-during-up",
            "0-60",
        ];
        let cli = parse(&flags).unwrap().spec().resolve().unwrap();
        assert_eq!(cli, file.resolve().unwrap());
        assert!(!cli.faults_down.is_none() && !cli.faults_up.is_none());
        // And with nothing given, the defaults agree too.
        let none: [&str; 0] = [];
        assert_eq!(
            parse(&none).unwrap().spec().resolve(),
            LinkSpec::default().resolve()
        );
    }

    #[test]
    fn to_args_round_trips_through_the_command_line() {
        let file: LinkSpec = toml::from_str(FILE).unwrap();
        let back = parse(&file.to_args()).unwrap().spec();
        assert_eq!(back.resolve(), file.resolve());
        // Numbers survive bit for bit, windows and the model as written.
        let odd = LinkSpec {
            delay_down: Some(0.1 + 0.2),
            loss_up: Some(100.0 / 3.0),
            jitter_up: Some(1e-9),
            outage_up: vec!["0.1-0.30000000000000004".into()],
            ..LinkSpec::default()
        };
        let back = parse(&odd.to_args()).unwrap().spec();
        assert_eq!(
            (
                back.delay_down,
                back.loss_up,
                back.jitter_up,
                &back.outage_up
            ),
            (odd.delay_down, odd.loss_up, odd.jitter_up, &odd.outage_up)
        );
        assert_eq!(back.resolve(), odd.resolve());
    }

    #[test]
    fn a_bad_value_reads_the_same_as_a_flag_and_as_a_key() {
        for (flag, value, line) in [
            ("--loss-down", "130", "loss-down = 130"),
            ("--corrupt-up", "-1", "corrupt-up = -1"),
            ("--delay-up", "-0.5", "delay-up = -0.5"),
            ("--jitter-down", "inf", "jitter-down = inf"),
            ("--ge-up", "1,2,300", r#"ge-up = "1,2,300""#),
            ("--outage-down", "7-5", r#"outage-down = ["7-5"]"#),
            ("--faults-during-up", "5", r#"faults-during-up = "5""#),
        ] {
            let cli = parse(&[format!("{flag}={value}")]).unwrap_err().to_string();
            let file = toml::from_str::<LinkSpec>(line)
                .unwrap()
                .resolve()
                .unwrap_err();
            assert_eq!(file.field, flag[2..]);
            let want = format!("invalid value '{value}' for '{flag} <");
            assert!(cli.contains(&want), "{cli}");
            assert!(
                cli.contains(&format!(">': {}\n", file.error)),
                "{cli} / {file}"
            );
        }
    }
}
