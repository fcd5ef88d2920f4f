//! `gcs simulate`: on virtual time, and with `--network` the whole message path.

use crate::cmd::shared::*;
use anyhow::Context;
use gcs::driver::DriverConfig;
use gcs::netsim::{NetWorld, NetWorldConfig};
use gcs::report::SummaryDoc;
use link_emu::cli::FaultFlags;
use proto::signing::SigningKey;
use station::{PredictorKind, Scenario};
use std::path::{Path, PathBuf};

/// `gcs simulate`'s default output folder (`--out`).
pub(crate) const DEFAULT_SIMULATE_OUT: &str = "out/simulate";

/// What `gcs simulate --network` runs on: the scenario with the fault flags applied to its
/// links, the signing key and the output folder (`out/simulate-network` by default).
pub(crate) fn network_setup(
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

pub(crate) fn simulate_network(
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
        signing_key,
        ..DriverConfig::simulated(scenario.clone(), predictor)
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
pub(crate) fn simulate_network_controllers(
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
                signing_key: signing_key.clone(),
                ..DriverConfig::simulated(s.clone(), p)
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

/// `gcs simulate` on virtual time: every predictor and controller asked for, the table or
/// the JSON, the files; a formation past its scenario's bound is an error after the files.
pub(crate) fn simulate(
    config: Option<PathBuf>,
    predictor: Option<PredictorKind>,
    out: PathBuf,
    json: bool,
    faults: &FaultFlags,
    controller: &[gcs::simulate::ControllerChoice],
) -> anyhow::Result<()> {
    if *faults != FaultFlags::default() {
        anyhow::bail!("the link fault flags act on the message path: they need --network");
    }
    let scenario = load(config.as_deref())?;
    scenario.check_simulated()?;
    station::delay::check_constant(&scenario)?;
    let kinds: Vec<_> = match predictor {
        Some(k) => vec![k],
        None => scenario.simulate_predictors.clone(),
    };
    let controllers = gcs::simulate::controller_choices(controller);
    let output = gcs::simulate::run_simulate_controllers(&scenario, &controllers, &kinds, &out)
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
