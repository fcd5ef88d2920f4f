//! The `gcs` command: parses arguments, sets up logging and hands over to the library.

use anyhow::Context;
use clap::{Parser, Subcommand};
use gcs::report::{summary_table, SummaryDoc};
use gcs::{PredictorKind, Scenario};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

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
        #[arg(long, default_value = "out/simulate")]
        out: PathBuf,
        /// Print one JSON object instead of the table.
        #[arg(long)]
        json: bool,
    },
}

fn load(config: Option<&Path>) -> anyhow::Result<Scenario> {
    match config {
        Some(p) => Ok(Scenario::load(p)?),
        None => Ok(Scenario::paper()),
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Simulate {
            config,
            predictor,
            out,
            json,
        } => {
            let scenario = load(config.as_deref())?;
            let kinds: Vec<_> = match predictor {
                Some(k) => vec![k],
                None => PredictorKind::ALL.to_vec(),
            };
            let output = gcs::simulate::run_simulate(&scenario, &kinds, &out)
                .with_context(|| format!("simulating scenario {}", scenario.name))?;
            if json {
                println!(
                    "{}",
                    SummaryDoc::new(&scenario.name, &output.results).to_json()
                );
            } else {
                print!("{}", summary_table(&scenario.name, &output.results));
                println!("wrote {} files to {}", output.files.len(), out.display());
            }
        }
    }
    Ok(())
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
        Err(e) => {
            eprintln!("gcs: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
