//! `gcs sweep` and `gcs sweep merge`: the parameter grid on virtual time.

use crate::cmd::shared::*;
use anyhow::bail;
use clap::{Args, Subcommand};
use station::PredictorKind;
use std::path::PathBuf;

/// `gcs sweep merge`.
#[derive(Subcommand)]
pub(crate) enum SweepCommand {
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
pub(crate) struct SweepArgs {
    /// Scenario file (default: the paper scenario compiled into the binary).
    pub(crate) config: Option<PathBuf>,
    /// Delays r [s] (default: the scenario's).
    #[arg(long)]
    pub(crate) delay: Option<String>,
    /// Predictors, comma-separated, or `all` (default all five).
    #[arg(long, default_value = "all")]
    pub(crate) predictor: String,
    /// Super-twisting gain k1 of both axes of every robot (default: the scenario's, which
    /// must then be equal on both axes).
    #[arg(long)]
    pub(crate) k1: Option<String>,
    /// Super-twisting gain k2, as --k1.
    #[arg(long)]
    pub(crate) k2: Option<String>,
    /// Scales of every robot's disturbance amplitudes (default 1).
    #[arg(long, default_value = "1")]
    pub(crate) disturbance: String,
    /// Seeds of the followers' starts; 0 is the scenario's own (default 0).
    #[arg(long, default_value = "0")]
    pub(crate) seed: String,
    /// A seed's largest shift of a follower's start [m, and rad for its heading].
    #[arg(long, default_value_t = 0.2)]
    pub(crate) jitter: f64,
    /// Delay margin threshold on formation_rms_after_switch [m].
    #[arg(long, default_value_t = 0.05)]
    pub(crate) threshold: f64,
    /// Run only shard K of N (K in 1..=N): the points numbered K - 1 modulo N.
    #[arg(long)]
    pub(crate) shard: Option<String>,
    /// Worker threads (default: the machine's cores).
    #[arg(long)]
    pub(crate) threads: Option<usize>,
    /// Output folder.
    #[arg(long, default_value = "out/sweep")]
    pub(crate) out: PathBuf,
    /// Print the sweep's JSON instead of the margins.
    #[arg(long)]
    pub(crate) json: bool,
}

pub(crate) fn sweep(merge: Option<SweepCommand>, a: SweepArgs) -> anyhow::Result<()> {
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
