//! What the subcommands share: the network options, loading a scenario, the station's
//! configuration from them, the web view, the report, the exit codes and the runtime.

use anyhow::{bail, Context};
use clap::Args;
use gcs::driver::DriverConfig;
use gcs::net::{NetConfig, NetOutcome};
use gcs::report::{summary_table, SummaryDoc};
use proto::address::Endpoint;
use proto::contract::{GCS_SYSTEM_ID, TARGET_RATE_HZ};
use proto::signing::SigningKey;
use station::ground::StationConfig;
use station::{PredictorKind, Scenario};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Options shared by the networked commands.
#[derive(Args)]
pub(crate) struct NetArgs {
    /// Predictor to run (default: the config's `predictor`).
    #[arg(long)]
    pub(crate) predictor: Option<PredictorKind>,
    /// Print the summary as one JSON object instead of the table.
    #[arg(long)]
    pub(crate) json: bool,
    /// Copy every frame to this endpoint too, e.g. udpout:127.0.0.1:14550 (repeatable).
    #[arg(long)]
    pub(crate) forward: Vec<Endpoint>,
    /// The ground station's MAVLink system id.
    #[arg(long, default_value_t = GCS_SYSTEM_ID)]
    pub(crate) system_id: u8,
    /// Setpoint rate [Hz].
    #[arg(long, default_value_t = TARGET_RATE_HZ)]
    pub(crate) rate: f64,
    /// Do not print the status table once a second.
    #[arg(long)]
    pub(crate) quiet: bool,
    /// How long a stock follower whose firmware refuses to arm for a reason that passes with
    /// time (pre-arm checks, EKF not ready after a cold boot) is tried again [s]; the formation
    /// waits for it as long.
    #[arg(long, default_value_t = station::commander::ARM_TIMEOUT, value_name = "S")]
    pub(crate) arm_timeout: f64,
    /// The stock followers' own failsafe for a lost ground station, through the parameter
    /// protocol: `enable` reads it and turns ArduPilot's FS_GCS_ENABLE on where it is off,
    /// `check` only reads and reports it, `off` leaves it alone.
    #[arg(long, default_value = "enable", value_name = "enable|check|off")]
    pub(crate) gcs_failsafe: station::failsafe::FailsafePolicy,
    /// MAVLink 2 signing key file: 64 hex digits, or a passphrase hashed with SHA-256 as
    /// MAVProxy does. Everything sent is signed; unsigned, wrongly signed, replayed and
    /// MAVLink 1 frames are dropped and counted. `gcs up` hands the same file to its vehicles.
    #[arg(long)]
    pub(crate) signing_key: Option<PathBuf>,
    #[command(flatten)]
    pub(crate) http: gcs::view::HttpArgs,
}

pub(crate) fn parse_vehicle(s: &str) -> Result<(u8, Endpoint), String> {
    let (id, addr) = s
        .split_once('=')
        .ok_or_else(|| format!("expected SYSID=ADDRESS, got {s:?}"))?;
    let id: u8 = id
        .parse()
        .map_err(|_| format!("system id must be 1..=255, got {id:?}"))?;
    if id == 0 {
        return Err("system id 0 is the broadcast id; use 1..=255".into());
    }
    let ep = addr.parse::<Endpoint>().map_err(|e| e.to_string())?;
    Ok((id, ep))
}

pub(crate) fn load(config: Option<&Path>) -> anyhow::Result<Scenario> {
    match config {
        Some(p) => Ok(Scenario::load(p)?),
        None => Ok(Scenario::paper()),
    }
}

/// Completes on Ctrl-C or SIGTERM.
pub(crate) async fn shutdown_signal() {
    let mut term = match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
        Ok(t) => t,
        Err(e) => {
            tracing::warn!("cannot listen for SIGTERM: {e}");
            let _ = tokio::signal::ctrl_c().await;
            return;
        }
    };
    tokio::select! {
        _ = term.recv() => tracing::info!("SIGTERM: stopping"),
        _ = tokio::signal::ctrl_c() => tracing::info!("SIGINT: stopping"),
    }
}

pub(crate) fn net_config(
    scenario: Scenario,
    net: &NetArgs,
    out: PathBuf,
    wait: Duration,
) -> anyhow::Result<NetConfig> {
    if !(net.rate.is_finite() && net.rate > 0.0) {
        bail!("--rate must be a finite number > 0, got {}", net.rate);
    }
    if !(net.arm_timeout.is_finite() && (0.0..=3600.0).contains(&net.arm_timeout)) {
        bail!(
            "--arm-timeout must be a number of seconds in [0, 3600], got {}",
            net.arm_timeout
        );
    }
    let mut driver = DriverConfig {
        predictor: net.predictor.unwrap_or(scenario.predictor),
        scenario,
        station: StationConfig {
            system_id: net.system_id,
            setpoint_period: 1.0 / net.rate,
            arm_timeout: net.arm_timeout,
            failsafe: net.gcs_failsafe,
            ..StationConfig::default()
        },
        signing_key: None,
        wait: wait.as_secs_f64(),
        status: !net.quiet,
    };
    driver.check()?;
    if let Some(p) = &net.signing_key {
        driver.signing_key = Some(SigningKey::load(p).context("loading the signing key")?);
    }
    Ok(NetConfig {
        driver,
        out,
        forward: net.forward.clone(),
        view: None,
    })
}

/// Starts the live web view when `--http` asks for it: `cfg` publishes to it, the returned
/// server serves it until dropped. Prints `VIEW url=...` on stderr.
pub(crate) async fn start_view(
    net: &NetArgs,
    cfg: &mut NetConfig,
) -> anyhow::Result<Option<gcs::view::server::Server>> {
    let Some(addr) = net.http.addr()? else {
        return Ok(None);
    };
    let mut info = gcs::view::RunInfo::live(&cfg.driver.scenario, cfg.driver.predictor);
    info.tiles = net.http.tiles()?.map(|t| t.template().to_string());
    let live = gcs::view::LiveView::new(info);
    let server = gcs::view::server::serve_live(
        addr,
        live.info(),
        live.subscribe(),
        gcs::view::server::Limits::default(),
    )
    .await?;
    tell!("VIEW url={}", server.url());
    gcs::view::tty::set_note(format!("web view: {}", server.url()));
    cfg.view = Some(live);
    Ok(Some(server))
}

/// True when `e` listens on or sends to an address off this machine (a host name other than
/// `localhost` counts as off it).
pub(crate) fn off_machine(e: &Endpoint) -> bool {
    let Some((host, _)) = e.host_port() else {
        return false;
    };
    let h = host.trim_start_matches('[').trim_end_matches(']');
    match h.parse::<std::net::IpAddr>() {
        Ok(ip) => !ip.is_loopback(),
        Err(_) => !h.eq_ignore_ascii_case("localhost"),
    }
}

/// An unsigned run on an address off this machine is warned about, at start and on the
/// status screen: anyone who reaches it can command the fleet (docs/security.md).
pub(crate) fn warn_if_exposed<'a>(endpoints: impl IntoIterator<Item = &'a Endpoint>, signed: bool) {
    if signed {
        return;
    }
    let exposed: Vec<String> = endpoints
        .into_iter()
        .filter(|e| off_machine(e))
        .map(|e| e.to_string())
        .collect();
    if exposed.is_empty() {
        return;
    }
    let line = format!(
        "WARNING: unsigned MAVLink off loopback ({}): anyone who can reach it can command, \
         re-route or mislead the fleet; give --signing-key (docs/security.md)",
        exposed.join(", ")
    );
    tell!("gcs: {line}");
    gcs::view::tty::set_note(line);
}

pub(crate) fn report(outcome: &NetOutcome, cfg_name: &str, predictor: PredictorKind, json: bool) {
    if outcome.interrupted {
        tell!("gcs: stopped before the end of the scenario; outputs cover the run so far");
    }
    let results = [(predictor, outcome.summary)];
    if json {
        say!("{}", SummaryDoc::new(cfg_name, &results).to_json());
    } else {
        say_raw!("{}", summary_table(cfg_name, &results));
        for (id, v) in &outcome.vehicles {
            let rtt = v
                .rtt_mean
                .map_or("-".to_string(), |r| format!("{:.1} ms", r * 1e3));
            let command = v.command.as_ref().map_or("-".to_string(), |c| {
                let exit = c.exit.map_or(String::new(), |e| {
                    format!(
                        ", exit HOLD {}",
                        serde_json::json!(e).as_str().unwrap_or("?")
                    )
                });
                format!("{} after {} tries{exit}", c.phase.name(), c.attempts)
            });
            say!(
                "sysid {id:>3} {:<10} link {:<7} received {:>7}  mean rtt {rtt}  command {command}",
                v.role,
                v.link,
                v.received
            );
        }
    }
}

/// The exit code of a run that finished but was degraded by overload (documented in the
/// README): its outputs are complete, its numbers not to be trusted.
pub(crate) const EXIT_DEGRADED: u8 = 3;

/// A run whose formation diverged: a follower's formation error went past the bound its
/// scenario implies (`station::metrics::divergence_bound`). Its outputs are complete.
#[derive(Debug, thiserror::Error)]
#[error("the formation diverged: {0}")]
pub(crate) struct Diverged(pub(crate) String);

/// Exit code of a run whose formation diverged ([`Diverged`]).
pub(crate) const EXIT_DIVERGED: u8 = 4;

/// Why a finished run exits non-zero without a failure of its own.
#[derive(Debug, thiserror::Error)]
#[error(
    "the run was degraded by overload: {late} of {ticks} ticks ran more than two setpoint \
     periods late (at most {max_ms:.0} ms) or a vehicle fell behind; see the loop line of the \
     status and vehicles.json"
)]
pub(crate) struct Degraded {
    pub(crate) late: u64,
    pub(crate) ticks: u64,
    pub(crate) max_ms: f64,
}

pub(crate) fn overload_verdict(outcome: &NetOutcome) -> anyhow::Result<()> {
    if let Some(what) = &outcome.diverged {
        return Err(Diverged(format!("{what} (see events.log and vehicles.json)")).into());
    }
    if !outcome.stopped_files.is_empty() {
        bail!(
            "the run went on, but these files stopped being written: {} (every vehicle was \
             put in HOLD at the end; summary.json and vehicles.json were written)",
            outcome.stopped_files.join("; ")
        );
    }
    if outcome.degraded {
        return Err(Degraded {
            late: outcome.load.late_ticks,
            ticks: outcome.load.ticks,
            max_ms: outcome.load.max_lateness * 1e3,
        }
        .into());
    }
    Ok(())
}

pub(crate) fn tokio_runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting tokio")
}
