//! The `gcs` command: parses arguments, sets up logging and hands over to the library.
//!
//! - `gcs simulate [CONFIG]`: the scenario on virtual time, every predictor side by side.
//! - `gcs up [CONFIG]`: the main job: spawns the link emulator and one vehicle-sim per robot on
//!   loopback and runs the formation over real MAVLink in real time.
//! - `gcs run --vehicle SYSID=ADDRESS ...`: manages vehicles that already run elsewhere.

use anyhow::{bail, Context};
use clap::{Args, Parser, Subcommand};
use gcs::driver::DriverConfig;
use gcs::fleet::{ready_field, sibling_binary, spawn_ready, Fleet};
use gcs::net::{self, Attachment, NetConfig, NetOutcome};
use gcs::netsim::{NetWorld, NetWorldConfig};
use gcs::report::{summary_table, SummaryDoc};
use link_emu::cli::FaultFlags;
use proto::address::Endpoint;
use proto::contract::{GCS_SYSTEM_ID, TARGET_RATE_HZ};
use proto::signing::SigningKey;
use station::ground::StationConfig;
use station::{PredictorKind, Scenario};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

/// `println!` that never panics: a parent that stopped reading (a closed pipe) must not turn
/// a finished run into a crash; what cannot be printed is lost, the files keep it.
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

/// `print!` that never panics (see `say!`).
macro_rules! say_raw {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout(), $($t)*);
    }};
}

/// `eprintln!` that never panics (see `say!`).
macro_rules! tell {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($t)*);
    }};
}

const DEFAULT_SIMULATE_OUT: &str = "out/simulate";

#[derive(Parser)]
#[command(
    name = "gcs",
    version,
    about = "Ground station of the formation manager"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Options shared by the networked commands.
#[derive(Args)]
struct NetArgs {
    /// Predictor to run (default: the config's `predictor`).
    #[arg(long)]
    predictor: Option<PredictorKind>,
    /// Print the summary as one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Copy every frame to this endpoint too, e.g. udpout:127.0.0.1:14550 (repeatable).
    #[arg(long)]
    forward: Vec<Endpoint>,
    /// The ground station's MAVLink system id.
    #[arg(long, default_value_t = GCS_SYSTEM_ID)]
    system_id: u8,
    /// Setpoint rate [Hz].
    #[arg(long, default_value_t = TARGET_RATE_HZ)]
    rate: f64,
    /// Do not print the status table once a second.
    #[arg(long)]
    quiet: bool,
    /// How long a stock follower whose firmware refuses to arm for a reason that passes with
    /// time (pre-arm checks, EKF not ready after a cold boot) is tried again [s]; the formation
    /// waits for it as long.
    #[arg(long, default_value_t = station::commander::ARM_TIMEOUT, value_name = "S")]
    arm_timeout: f64,
    /// The stock followers' own failsafe for a lost ground station, through the parameter
    /// protocol: `enable` reads it and turns ArduPilot's FS_GCS_ENABLE on where it is off,
    /// `check` only reads and reports it, `off` leaves it alone.
    #[arg(long, default_value = "enable", value_name = "enable|check|off")]
    gcs_failsafe: station::failsafe::FailsafePolicy,
    /// MAVLink 2 signing key file: 64 hex digits, or a passphrase hashed with SHA-256 as
    /// MAVProxy does. Everything sent is signed; unsigned, wrongly signed, replayed and
    /// MAVLink 1 frames are dropped and counted. `gcs up` hands the same file to its vehicles.
    #[arg(long)]
    signing_key: Option<PathBuf>,
    #[command(flatten)]
    http: gcs::view::HttpArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario on virtual time, compare predictors, write CSV, JSON and plots.
    Simulate {
        /// Scenario file (default: the paper scenario compiled into the binary).
        config: Option<PathBuf>,
        /// Run only this predictor (none, kinematic, standard, robust, robust-kinematic).
        #[arg(long)]
        predictor: Option<PredictorKind>,
        /// Output folder.
        #[arg(long, default_value = DEFAULT_SIMULATE_OUT)]
        out: PathBuf,
        /// Print one JSON object instead of the table.
        #[arg(long)]
        json: bool,
        /// Run these controllers, comma-separated (sta, implicit-sta, stock-rover, px4-rover;
        /// stock-rover and px4-rover on the followers only), or each robot's own from the
        /// scenario file (scenario); default every one without --network. With --network: without this flag the
        /// scenario file's `controller` settings apply; with it, each controller is run (with
        /// --predictor or every predictor of the scenario) and one table printed.
        #[arg(long, alias = "controllers", value_parser = parse_controller_choice, value_delimiter = ',')]
        controller: Vec<gcs::simulate::ControllerChoice>,
        /// Run the whole message path on virtual time: the ground station, the vehicles and
        /// the link emulator's delay and faults, exchanging real MAVLink frames, with the
        /// outputs of `gcs up` (default output folder `out/simulate-network`).
        #[arg(long)]
        network: bool,
        /// With --network: MAVLink 2 signing key file for the ground station and every
        /// vehicle, as `gcs up --signing-key`.
        #[arg(long, requires = "network")]
        signing_key: Option<PathBuf>,
        /// With --network: the link emulator's options (`link-emu`'s flags), laid over the
        /// scenario file's `[link]` table and every follower's own link table.
        #[command(flatten, next_help_heading = "Link faults (with --network)")]
        faults: Box<FaultFlags>,
    },
    /// Spawn the link emulator and every vehicle on loopback and run the formation in real time.
    Up {
        /// Scenario file (default: the paper scenario compiled into the binary).
        config: Option<PathBuf>,
        /// Output folder (tlog, CSV, summary, figures, child logs).
        #[arg(long, default_value = "out/up")]
        out: PathBuf,
        /// The leader runs elsewhere (a rover on its own autopilot, a MAVLink process) and
        /// is reached at this address, e.g. udpin:0.0.0.0:14550: nothing is spawned for it,
        /// and frames to and from it are routed by its system id. Prints `READY leader=...`
        /// on stderr once open (with port 0, the port taken).
        #[arg(long, value_name = "ADDRESS")]
        leader: Option<Endpoint>,
        #[command(flatten)]
        net: NetArgs,
    },
    /// Run a scenario over a grid of parameters on virtual time, in parallel: one table
    /// (sweep.csv, sweep.json), each predictor's delay margin and figures (gcs/src/sweep.rs).
    #[command(args_conflicts_with_subcommands = true)]
    Sweep {
        #[command(subcommand)]
        merge: Option<SweepCommand>,
        #[command(flatten)]
        args: Box<SweepArgs>,
    },
    /// Manage vehicles that already run elsewhere (other machines, serial radios).
    Run {
        /// Scenario file (default: the paper scenario compiled into the binary).
        #[arg(long)]
        config: Option<PathBuf>,
        /// A vehicle and where to reach it, SYSID=ADDRESS (repeatable). Vehicles sharing one
        /// address share one transport, routed by system id.
        #[arg(long = "vehicle", value_parser = parse_vehicle, required = true)]
        vehicles: Vec<(u8, Endpoint)>,
        /// Where the leader is reached: the same as `--vehicle LEADER_ID=ADDRESS`.
        #[arg(long, value_name = "ADDRESS")]
        leader: Option<Endpoint>,
        /// Output folder.
        #[arg(long, default_value = "out/run")]
        out: PathBuf,
        /// Start after this many seconds even if not every vehicle is up.
        #[arg(long, default_value_t = 10.0)]
        wait: f64,
        #[command(flatten)]
        net: NetArgs,
    },
    /// Serve the web view of a finished run's folder (gcs up, gcs run, gcs simulate, gcs
    /// simulate --network), with a time slider. Read-only; stops on Ctrl-C.
    View {
        /// The run's output folder.
        dir: PathBuf,
        /// The scenario the run used: its followers' slots, switches and metrics window
        /// (without it, the paper's window and each follower's tracked target).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Where to serve it (port 0: any free port; the URL is printed).
        #[arg(long, default_value = "127.0.0.1:0", value_name = "ADDR")]
        http: String,
        /// Allow --http on an address other than loopback.
        #[arg(long)]
        http_public: bool,
    },
}

/// `gcs sweep merge`.
#[derive(Subcommand)]
enum SweepCommand {
    /// Merge the outputs of a sweep's shards into the table of the whole sweep.
    Merge {
        /// The shards' output folders.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Output folder of the merged sweep.
        #[arg(long, default_value = "out/sweep")]
        out: PathBuf,
    },
}

/// `gcs sweep`'s grid and options. Lists are `a,b,c` or `start:stop:step` (ends included).
#[derive(Args)]
struct SweepArgs {
    /// Scenario file (default: the paper scenario compiled into the binary).
    config: Option<PathBuf>,
    /// Delays r [s] (default: the scenario's).
    #[arg(long)]
    delay: Option<String>,
    /// Predictors, comma-separated, or `all` (default all five).
    #[arg(long, default_value = "all")]
    predictor: String,
    /// Super-twisting gain k1 of both axes of every robot (default: the scenario's, which
    /// must then be equal on both axes).
    #[arg(long)]
    k1: Option<String>,
    /// Super-twisting gain k2, as --k1.
    #[arg(long)]
    k2: Option<String>,
    /// Scales of every robot's disturbance amplitudes (default 1).
    #[arg(long, default_value = "1")]
    disturbance: String,
    /// Seeds of the followers' starts; 0 is the scenario's own (default 0).
    #[arg(long, default_value = "0")]
    seed: String,
    /// A seed's largest shift of a follower's start [m, and rad for its heading].
    #[arg(long, default_value_t = 0.2)]
    jitter: f64,
    /// Delay margin threshold on formation_rms_after_switch [m].
    #[arg(long, default_value_t = 0.05)]
    threshold: f64,
    /// Run only shard K of N (K in 1..=N): the points numbered K - 1 modulo N.
    #[arg(long)]
    shard: Option<String>,
    /// Worker threads (default: the machine's cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Output folder.
    #[arg(long, default_value = "out/sweep")]
    out: PathBuf,
    /// Print the sweep's JSON instead of the margins.
    #[arg(long)]
    json: bool,
}

fn sweep(merge: Option<SweepCommand>, a: SweepArgs) -> anyhow::Result<()> {
    use gcs::sweep::{self as sw, Grid, SweepRequest};
    let (doc, out) = match merge {
        Some(SweepCommand::Merge { dirs, out }) => (sw::merge(&dirs, &out)?.0, out),
        None => {
            let scenario = load(a.config.as_deref())?;
            let gains = scenario.leader.vehicle.gains;
            let same = |flag: &str, v: [f64; 2]| -> anyhow::Result<Vec<f64>> {
                if v[0] != v[1] {
                    bail!("{flag}: the scenario's gains differ per axis ({v:?}); give {flag}");
                }
                Ok(vec![v[0]])
            };
            let predictor = if a.predictor == "all" {
                PredictorKind::ALL.to_vec()
            } else {
                a.predictor
                    .split(',')
                    .map(|p| p.trim().parse::<PredictorKind>())
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|e| anyhow::anyhow!("--predictor: {e}"))?
            };
            let grid = Grid {
                delay: match &a.delay {
                    Some(t) => sw::parse_list("--delay", t)?,
                    None => vec![scenario.delay],
                },
                predictor,
                k1: match &a.k1 {
                    Some(t) => sw::parse_list("--k1", t)?,
                    None => same("--k1", gains.k1)?,
                },
                k2: match &a.k2 {
                    Some(t) => sw::parse_list("--k2", t)?,
                    None => same("--k2", gains.k2)?,
                },
                disturbance: sw::parse_list("--disturbance", &a.disturbance)?,
                seed: sw::parse_list("--seed", &a.seed)?
                    .into_iter()
                    .map(|v| {
                        if v >= 0.0 && v.fract() == 0.0 && v < 2f64.powi(53) {
                            Ok(v as u64)
                        } else {
                            Err(anyhow::anyhow!("--seed: {v} must be a whole number >= 0"))
                        }
                    })
                    .collect::<anyhow::Result<_>>()?,
                jitter: a.jitter,
            };
            if a.threads == Some(0) {
                bail!("--threads: must be at least 1");
            }
            let req = SweepRequest {
                grid,
                threshold: a.threshold,
                shard: a.shard.as_deref().map(sw::parse_shard).transpose()?,
                threads: a.threads.unwrap_or_else(gcs::fleetsim::threads),
            };
            (sw::run_sweep(&scenario, &req, &a.out)?.0, a.out)
        }
    };
    if a.json {
        say!(
            "{}",
            serde_json::to_string_pretty(&doc).expect("serializes")
        );
    } else {
        if doc.shard.is_none() {
            say_raw!("{}", sw::margin_table(&doc));
        }
        say!(
            "wrote {} rows{} to {}",
            doc.rows.len(),
            doc.shard
                .as_ref()
                .map_or(String::new(), |s| format!(" (shard {s})")),
            out.display()
        );
    }
    Ok(())
}

fn parse_vehicle(s: &str) -> Result<(u8, Endpoint), String> {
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

fn load(config: Option<&Path>) -> anyhow::Result<Scenario> {
    match config {
        Some(p) => Ok(Scenario::load(p)?),
        None => Ok(Scenario::paper()),
    }
}

/// Completes on Ctrl-C or SIGTERM.
async fn shutdown_signal() {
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

fn net_config(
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
    let robots: Vec<u8> = scenario.robots().map(|r| r.system_id).collect();
    if net.system_id == 0 || robots.contains(&net.system_id) {
        bail!(
            "--system-id {} must be 1..=255 and not a robot's (the scenario's are {robots:?})",
            net.system_id
        );
    }
    let period = 1.0 / net.rate;
    let steps = scenario.delay / period;
    if (steps - steps.round()).abs() > 1e-6 {
        bail!(
            "the delay {} s must be a whole number of setpoint periods (1 / --rate = {period} s)",
            scenario.delay
        );
    }
    let predictor = net.predictor.unwrap_or(scenario.predictor);
    scenario.check_predictor(predictor)?;
    Ok(NetConfig {
        predictor,
        scenario,
        station: StationConfig {
            system_id: net.system_id,
            setpoint_period: period,
            arm_timeout: net.arm_timeout,
            failsafe: net.gcs_failsafe,
            ..StationConfig::default()
        },
        out,
        forward: net.forward.clone(),
        wait,
        status: !net.quiet,
        signing_key: match &net.signing_key {
            Some(p) => Some(SigningKey::load(p).context("loading the signing key")?),
            None => None,
        },
        view: None,
    })
}

/// Starts the live web view when `--http` asks for it: `cfg` publishes to it, the returned
/// server serves it until dropped. Prints `VIEW url=...` on stderr.
async fn start_view(
    net: &NetArgs,
    cfg: &mut NetConfig,
) -> anyhow::Result<Option<gcs::view::server::Server>> {
    let Some(addr) = net.http.addr()? else {
        return Ok(None);
    };
    let live = gcs::view::LiveView::new(gcs::view::RunInfo::live(&cfg.scenario, cfg.predictor));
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
fn off_machine(e: &Endpoint) -> bool {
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
fn warn_if_exposed<'a>(endpoints: impl IntoIterator<Item = &'a Endpoint>, signed: bool) {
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

fn report(outcome: &NetOutcome, cfg_name: &str, predictor: PredictorKind, json: bool) {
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

async fn up(
    config: Option<PathBuf>,
    out: PathBuf,
    leader_at: Option<Endpoint>,
    net_args: NetArgs,
) -> anyhow::Result<()> {
    let scenario = load(config.as_deref())?;
    scenario.check_wire()?;
    if scenario.external.is_some() && leader_at.is_none() {
        bail!(
            "scenario `{}` has an external leader (`[leader] external = true`): nothing is \
             spawned for it, so say where it connects with --leader ADDRESS (e.g. \
             udpin:0.0.0.0:14550, serial:/dev/ttyUSB0:57600)",
            scenario.name
        );
    }
    warn_if_exposed(
        leader_at.iter().chain(&net_args.forward),
        net_args.signing_key.is_some(),
    );
    let (wall0, cpu0) = (std::time::Instant::now(), gcs::hosting::cpu_seconds());
    // One emulator carries every follower's link, with the scenario's `[link]` options.
    if let Some((i, _)) = scenario
        .followers
        .iter()
        .enumerate()
        .find(|(_, f)| f.link != scenario.link)
    {
        bail!(
            "followers[{i}] has a link table of its own, but `gcs up` runs one link emulator for \
             every follower; use `gcs simulate --network`, or `gcs run` with one `link-emu` per \
             follower"
        );
    }
    let mut cfg = net_config(
        scenario.clone(),
        &net_args,
        out.clone(),
        Duration::from_secs(10),
    )?;
    let _view = start_view(&net_args, &mut cfg).await?;
    std::fs::create_dir_all(out.join("logs"))
        .with_context(|| format!("creating {}", out.display()))?;
    let gcs_transport = net::open(&"udpin:127.0.0.1:0".parse()?).await?;
    let gcs_port = gcs_transport
        .local_addr()
        .context("gcs socket has no address")?
        .port();
    // A leader that runs elsewhere gets a transport of its own at the address given.
    let leader_transport = match &leader_at {
        Some(ep) => {
            let t = net::open(ep).await.context("--leader")?;
            tell!("READY leader={}", t.endpoint());
            Some(t)
        }
        None => None,
    };
    let mut files = net::write_vehicle_files(&scenario, &out.join("vehicles"))?;
    if scenario.external.is_some() {
        // No plant of ours runs for an external leader: no vehicle file either.
        if let Some(i) = files
            .iter()
            .position(|(id, _)| *id == scenario.leader.system_id)
        {
            let (_, path) = files.remove(i);
            let _ = std::fs::remove_file(path);
        }
    }
    let vehicle_bin = sibling_binary("vehicle-sim")?;
    let link_bin = sibling_binary("link-emu")?;
    let timeout = Duration::from_secs(10);
    let mut fleet = Fleet {
        children: Vec::new(),
    };
    let mut link_args = vec![
        "--a".into(),
        format!("udpout:127.0.0.1:{gcs_port}"),
        "--b".into(),
        "udpin:127.0.0.1:0".into(),
        "--delay-down".into(),
        scenario.delay.to_string(),
    ];
    link_args.extend(scenario.link.to_args());
    let link = spawn_ready(
        "link-emu",
        &link_bin,
        &link_args,
        &out.join("logs/link-emu.log"),
        timeout,
    )?;
    let link_b = ready_field(&link.ready, "b")
        .context("link-emu READY line has no b=")?
        .to_string();
    let link_port = link_b
        .parse::<Endpoint>()?
        .host_port()
        .map(|(_, p)| p)
        .context("link-emu b side has no port")?;
    fleet.children.push(link);
    // Large fleets: the followers in `vehicle-sim --host` processes (gcs/src/hosting.rs).
    let hosted = scenario.followers.len() > gcs::hosting::HOSTED_ABOVE;
    let leader_id = scenario.leader.system_id;
    if hosted {
        let followers: Vec<_> = files
            .iter()
            .filter(|(id, _)| *id != leader_id)
            .cloned()
            .collect();
        for (h, hosts) in gcs::hosting::host_groups(&followers)
            .into_iter()
            .enumerate()
        {
            let mut args: Vec<String> = vec![
                "--connect".into(),
                format!("udpout:127.0.0.1:{link_port}"),
                "--gcs-system-id".into(),
                net_args.system_id.to_string(),
                format!("--home={}", scenario.home),
            ];
            if let Some(key) = &net_args.signing_key {
                args.extend(["--signing-key".into(), key.display().to_string()]);
            }
            args.extend(hosts);
            let child = spawn_ready(
                &format!("vehicle-host-{h}"),
                &vehicle_bin,
                &args,
                &out.join(format!("logs/vehicle-host-{h}.log")),
                timeout,
            )?;
            fleet.children.push(child);
        }
    }
    for (sysid, file) in &files {
        if (hosted && *sysid != leader_id) || (leader_transport.is_some() && *sysid == leader_id) {
            continue;
        }
        // The leader's own target is not delayed in this setting; followers get theirs through
        // the link emulator.
        let port = if *sysid == scenario.leader.system_id {
            gcs_port
        } else {
            link_port
        };
        let mut args: Vec<String> = vec![
            "--system-id".into(),
            sysid.to_string(),
            "--vehicle".into(),
            file.display().to_string(),
            "--connect".into(),
            format!("udpout:127.0.0.1:{port}"),
            "--gcs-system-id".into(),
            net_args.system_id.to_string(),
        ];
        args.push(format!("--home={}", scenario.home));
        // The key travels as the path of its file, never as text on a command line.
        if let Some(key) = &net_args.signing_key {
            args.extend(["--signing-key".into(), key.display().to_string()]);
        }
        let child = spawn_ready(
            &format!("vehicle-{sysid}"),
            &vehicle_bin,
            &args,
            &out.join(format!("logs/vehicle-{sysid}.log")),
            timeout,
        )?;
        fleet.children.push(child);
    }
    tracing::info!(gcs = %gcs_transport.endpoint(), link = %link_b, "fleet started");
    let mut ids: Vec<u8> = files.iter().map(|(id, _)| *id).collect();
    let mut attachments = Vec::new();
    if let Some(transport) = leader_transport {
        ids.retain(|id| *id != leader_id);
        attachments.push(Attachment {
            transport,
            vehicles: vec![leader_id],
        });
    }
    attachments.insert(
        0,
        Attachment {
            transport: gcs_transport,
            vehicles: ids,
        },
    );
    let predictor = cfg.predictor;
    let outcome = net::run(cfg, attachments, shutdown_signal()).await;
    let (wall, cpu) = (wall0.elapsed().as_secs_f64(), gcs::hosting::cpu_seconds());
    drop(fleet);
    let outcome = outcome?;
    report(&outcome, &scenario.name, predictor, net_args.json);
    if let (Some(c0), Some(c1)) = (cpu0, cpu) {
        let robots = files.len();
        tell!(
            "gcs: ground-station CPU {:.2} s over {wall:.1} s: {:.2} % of a core, {:.3} % per vehicle ({robots} vehicles)",
            c1 - c0,
            100.0 * (c1 - c0) / wall,
            100.0 * (c1 - c0) / wall / robots as f64
        );
    }
    overload_verdict(&outcome)
}

async fn attach(
    config: Option<PathBuf>,
    mut vehicles: Vec<(u8, Endpoint)>,
    leader_at: Option<Endpoint>,
    out: PathBuf,
    wait: f64,
    net_args: NetArgs,
) -> anyhow::Result<()> {
    let scenario = load(config.as_deref())?;
    scenario.check_wire()?;
    if !(wait.is_finite() && wait >= 0.0) {
        bail!("--wait must be a number of seconds >= 0, got {wait}");
    }
    warn_if_exposed(
        vehicles
            .iter()
            .map(|(_, e)| e)
            .chain(&leader_at)
            .chain(&net_args.forward),
        net_args.signing_key.is_some(),
    );
    // Every option is checked before a transport opens or READY is printed.
    let mut cfg = net_config(
        scenario.clone(),
        &net_args,
        out,
        Duration::from_secs_f64(wait),
    )?;
    let _view = start_view(&net_args, &mut cfg).await?;
    let known: Vec<u8> = scenario.robots().map(|r| r.system_id).collect();
    let leader_id = scenario.leader.system_id;
    if let Some(ep) = leader_at {
        if vehicles.iter().any(|(id, _)| *id == leader_id) {
            bail!("--leader and --vehicle {leader_id}=... both say where the leader (system id {leader_id}) is; give one");
        }
        vehicles.push((leader_id, ep));
    }
    if scenario.external.is_some() && !vehicles.iter().any(|(id, _)| *id == leader_id) {
        bail!(
            "scenario `{}` has an external leader (`[leader] external = true`): say where it \
             is with --leader ADDRESS (or --vehicle {leader_id}=ADDRESS)",
            scenario.name
        );
    }
    let mut by_address: BTreeMap<String, (Endpoint, Vec<u8>)> = BTreeMap::new();
    for (id, ep) in vehicles {
        if !known.contains(&id) {
            bail!("--vehicle {id}=...: system id {id} is not in the scenario (its robots are {known:?})");
        }
        by_address
            .entry(ep.to_string())
            .or_insert_with(|| (ep.clone(), Vec::new()))
            .1
            .push(id);
    }
    let mut attachments = Vec::new();
    for (_, (ep, ids)) in by_address {
        attachments.push(Attachment {
            transport: net::open(&ep).await?,
            vehicles: ids,
        });
    }
    let ready: Vec<String> = attachments
        .iter()
        .map(|a| a.transport.endpoint().to_string())
        .collect();
    tell!("READY endpoints={}", ready.join(","));
    let predictor = cfg.predictor;
    let outcome = net::run(cfg, attachments, shutdown_signal()).await?;
    report(&outcome, &scenario.name, predictor, net_args.json);
    overload_verdict(&outcome)
}

/// The exit code of a run that finished but was degraded by overload (documented in the
/// README): its outputs are complete, its numbers not to be trusted.
const EXIT_DEGRADED: u8 = 3;

/// A run whose formation diverged: a follower's formation error went past the bound its
/// scenario implies (`station::metrics::divergence_bound`). Its outputs are complete.
#[derive(Debug, thiserror::Error)]
#[error("the formation diverged: {0}")]
struct Diverged(String);

/// Exit code of a run whose formation diverged ([`Diverged`]).
const EXIT_DIVERGED: u8 = 4;

/// Why a finished run exits non-zero without a failure of its own.
#[derive(Debug, thiserror::Error)]
#[error(
    "the run was degraded by overload: {late} of {ticks} ticks ran more than two setpoint \
     periods late (at most {max_ms:.0} ms) or a vehicle fell behind; see the loop line of the \
     status and vehicles.json"
)]
struct Degraded {
    late: u64,
    ticks: u64,
    max_ms: f64,
}

fn overload_verdict(outcome: &NetOutcome) -> anyhow::Result<()> {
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

fn parse_controller_choice(s: &str) -> Result<gcs::simulate::ControllerChoice, String> {
    s.parse()
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Simulate {
            config,
            predictor,
            out,
            json,
            network: true,
            signing_key,
            faults,
            controller,
        } if !controller.is_empty() => simulate_network_controllers(
            config,
            predictor,
            &controller,
            out,
            json,
            signing_key,
            &faults,
        ),
        Command::Simulate {
            config,
            predictor,
            out,
            json,
            network: true,
            signing_key,
            faults,
            ..
        } => simulate_network(config, predictor, out, json, signing_key, &faults),
        Command::Simulate {
            config,
            predictor,
            out,
            json,
            network: false,
            faults,
            controller,
            ..
        } => {
            if *faults != FaultFlags::default() {
                bail!("the link fault flags act on the message path: they need --network");
            }
            let scenario = load(config.as_deref())?;
            scenario.check_simulated()?;
            station::delay::check_constant(&scenario)?;
            let kinds: Vec<_> = match predictor {
                Some(k) => vec![k],
                None => scenario.simulate_predictors.clone(),
            };
            let controllers = gcs::simulate::controller_choices(&controller);
            let output =
                gcs::simulate::run_simulate_controllers(&scenario, &controllers, &kinds, &out)
                    .with_context(|| format!("simulating scenario {}", scenario.name))?;
            if json {
                let mut doc = SummaryDoc::with_controllers(&scenario.name, &output.results);
                doc.followers_input = output.inputs;
                say!("{}", doc.to_json());
            } else {
                say_raw!(
                    "{}",
                    gcs::report::controller_table(&scenario.name, &output.results)
                );
                say!("wrote {} files to {}", output.files.len(), out.display());
            }
            // A formation past the bound its scenario implies has diverged, whatever the
            // parameters allowed: the files are written, the exit says so. (A NaN maximum is
            // a run too short to measure; a state that is not finite was refused above.)
            if let Some(bound) = station::metrics::divergence_bound(&scenario) {
                let worst = output
                    .results
                    .iter()
                    .filter(|(_, _, m)| m.formation_max > bound)
                    .map(|(c, k, m)| format!("{c}/{}: {:.3e} m", k.name(), m.formation_max))
                    .collect::<Vec<_>>();
                if !worst.is_empty() {
                    return Err(Diverged(format!(
                        "formation error past the {bound:.1} m this scenario allows: {}",
                        worst.join(", ")
                    ))
                    .into());
                }
            }
            Ok(())
        }
        Command::Up {
            config,
            out,
            leader,
            net,
        } => tokio_runtime()?.block_on(up(config, out, leader, net)),
        Command::Sweep { merge, args } => sweep(merge, *args),
        Command::Run {
            config,
            vehicles,
            leader,
            out,
            wait,
            net,
        } => tokio_runtime()?.block_on(attach(config, vehicles, leader, out, wait, net)),
        Command::View {
            dir,
            config,
            http,
            http_public,
        } => {
            let scenario = config.as_deref().map(Scenario::load).transpose()?;
            let addr = gcs::view::listen_addr(&http, http_public)?;
            let (info, replay) = gcs::view::replay::load(&dir, scenario.as_ref())
                .with_context(|| format!("reading the run in {}", dir.display()))?;
            let json = serde_json::to_string(&replay)?;
            tokio_runtime()?.block_on(async {
                let server = gcs::view::server::serve_replay(
                    addr,
                    &info,
                    json,
                    gcs::view::server::Limits::default(),
                )
                .await?;
                tell!("VIEW url={}", server.url());
                shutdown_signal().await;
                Ok(())
            })
        }
    }
}

/// What `gcs simulate --network` runs on: the scenario with the fault flags applied to its
/// links, the signing key and the output folder (`out/simulate-network` by default).
fn network_setup(
    config: Option<PathBuf>,
    signing_key: Option<PathBuf>,
    faults: &FaultFlags,
    out: PathBuf,
) -> anyhow::Result<(Scenario, Option<SigningKey>, PathBuf)> {
    let mut scenario = load(config.as_deref())?;
    scenario.check_wire()?;
    for spec in std::iter::once(&mut scenario.link)
        .chain(scenario.followers.iter_mut().map(|f| &mut f.link))
    {
        faults.apply(spec);
        spec.resolve().context("the link options")?;
    }
    let signing_key = match signing_key {
        Some(p) => Some(SigningKey::load(&p).context("loading the signing key")?),
        None => None,
    };
    let out = if out == Path::new(DEFAULT_SIMULATE_OUT) {
        PathBuf::from("out/simulate-network")
    } else {
        out
    };
    Ok((scenario, signing_key, out))
}

fn simulate_network(
    config: Option<PathBuf>,
    predictor: Option<PredictorKind>,
    out: PathBuf,
    json: bool,
    signing_key: Option<PathBuf>,
    faults: &FaultFlags,
) -> anyhow::Result<()> {
    let (scenario, signing_key, out) = network_setup(config, signing_key, faults, out)?;
    let predictor = predictor.unwrap_or(scenario.predictor);
    let driver = DriverConfig {
        predictor,
        station: StationConfig::default(),
        signing_key,
        wait: 10.0,
        status: false,
        scenario: scenario.clone(),
    };
    let cfg = NetWorldConfig::for_scenario(driver, out)?;
    let outcome = NetWorld::simulate(&cfg)
        .with_context(|| format!("simulating scenario {} on the network world", scenario.name))?;
    report(&outcome.net, &scenario.name, predictor, json);
    if let Some(what) = &outcome.net.diverged {
        return Err(Diverged(format!("{what} (see events.log and vehicles.json)")).into());
    }
    Ok(())
}

/// `gcs simulate --network --controller A,B`: the network world once per controller and
/// predictor (each run's outputs in OUT/<controller>/<predictor>), one table of them all.
fn simulate_network_controllers(
    config: Option<PathBuf>,
    predictor: Option<PredictorKind>,
    controllers: &[gcs::simulate::ControllerChoice],
    out: PathBuf,
    json: bool,
    signing_key: Option<PathBuf>,
    faults: &FaultFlags,
) -> anyhow::Result<()> {
    let (scenario, signing_key, out) = network_setup(config, signing_key, faults, out)?;
    let predictors = match predictor {
        Some(p) => vec![p],
        None => scenario.simulate_predictors.clone(),
    };
    let mut results = Vec::new();
    let mut diverged = Vec::new();
    for c in controllers {
        let s = c.apply(&scenario);
        for &p in &predictors {
            let driver = DriverConfig {
                predictor: p,
                station: StationConfig::default(),
                signing_key: signing_key.clone(),
                wait: 10.0,
                status: false,
                scenario: s.clone(),
            };
            let cfg = NetWorldConfig::for_scenario(driver, out.join(c.name()).join(p.name()))?;
            let outcome = NetWorld::simulate(&cfg).with_context(|| {
                format!(
                    "simulating scenario {} on the network world, controller {}, predictor {}",
                    scenario.name,
                    c.name(),
                    p.name()
                )
            })?;
            if outcome.net.interrupted {
                tell!("gcs: stopped before the end of the scenario; outputs cover the run so far");
            }
            if let Some(what) = &outcome.net.diverged {
                diverged.push(format!("{}/{}: {what}", c.name(), p.name()));
            }
            results.push((c.name().to_string(), p, outcome.net.summary));
        }
    }
    if json {
        say!(
            "{}",
            SummaryDoc::with_controllers(&scenario.name, &results).to_json()
        );
    } else {
        say_raw!(
            "{}",
            gcs::report::controller_table(&scenario.name, &results)
        );
        say!("wrote the runs to {}", out.display());
    }
    if !diverged.is_empty() {
        return Err(Diverged(diverged.join("; ")).into());
    }
    Ok(())
}

fn tokio_runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting tokio")
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.downcast_ref::<Degraded>().is_some() => {
            tell!("gcs: warning: {e:#}");
            ExitCode::from(EXIT_DEGRADED)
        }
        Err(e) if e.downcast_ref::<Diverged>().is_some() => {
            tell!("gcs: error: {e:#}");
            ExitCode::from(EXIT_DIVERGED)
        }
        Err(e) => {
            tell!("gcs: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
