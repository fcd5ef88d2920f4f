//! The `gcs` command: parses arguments, sets up logging and hands over to the library.
//!
//! - `gcs simulate [CONFIG]`: the scenario on virtual time, every predictor side by side.
//! - `gcs up [CONFIG]`: the main job: spawns the link emulator and one vehicle-sim per robot on
//!   loopback and runs the formation over real MAVLink in real time.
//! - `gcs run --vehicle SYSID=ADDRESS ...`: manages vehicles that already run elsewhere.

use clap::{Parser, Subcommand};
use link_emu::cli::FaultFlags;
use proto::address::Endpoint;
use station::PredictorKind;
use std::path::PathBuf;
use std::process::ExitCode;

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

mod cmd {
    pub mod shared;
    pub mod simulate;
    pub mod sweep;
    pub mod up;
    pub mod view;
}
use cmd::shared::*;
use cmd::simulate::*;
use cmd::sweep::*;
use cmd::up::*;
use cmd::view::*;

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
    /// simulate --network) or of a telemetry log (.tlog) of any tool, with a time slider.
    /// Read-only; stops on Ctrl-C.
    View {
        /// The run's output folder, or a .tlog file (MAVProxy's, QGroundControl's, a SITL's,
        /// ours).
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
        /// Draw map tiles under the vehicles, from this XYZ (slippy map, Web Mercator) URL
        /// template, e.g. http://127.0.0.1:8081/{z}/{x}/{y}.png. Without it no tile server is
        /// contacted.
        #[arg(long, value_name = "URL_TEMPLATE")]
        tiles: Option<String>,
    },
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
            network,
            signing_key,
            faults,
            controller,
        } => {
            if !network {
                simulate(config, predictor, out, json, &faults, &controller)
            } else if controller.is_empty() {
                simulate_network(config, predictor, out, json, signing_key, &faults)
            } else {
                simulate_network_controllers(
                    config,
                    predictor,
                    &controller,
                    out,
                    json,
                    signing_key,
                    &faults,
                )
            }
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
            tiles,
        } => view(
            &dir,
            config.as_deref(),
            &http,
            http_public,
            tiles.as_deref(),
        ),
    }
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
