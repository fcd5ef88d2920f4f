//! `gcs up` (spawns the fleet and runs it in real time) and `gcs run` (attaches to vehicles
//! that run elsewhere).

use crate::cmd::shared::*;
use anyhow::{bail, Context};
use gcs::controls::Controls;
use gcs::launch::{ready_field, sibling_binary, spawn_ready, Fleet};
use gcs::net::{self, Attachment};
use proto::address::Endpoint;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

pub(crate) async fn up(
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
    // A vehicle-sim's way to the station: where it sends, the station's id, the home point and
    // the key, which travels as the path of its file, never as text on a command line.
    let connect_args = |port: u16| -> Vec<String> {
        let mut args: Vec<String> = vec![
            "--connect".into(),
            format!("udpout:127.0.0.1:{port}"),
            "--gcs-system-id".into(),
            net_args.system_id.to_string(),
            format!("--home={}", scenario.home),
        ];
        if let Some(key) = &net_args.signing_key {
            args.extend(["--signing-key".into(), key.display().to_string()]);
        }
        args
    };
    // A vehicle-sim named `name`, its log in logs/<name>.log.
    let spawn_vehicle = |name: String, args: &[String]| {
        spawn_ready(
            &name,
            &vehicle_bin,
            args,
            &out.join(format!("logs/{name}.log")),
            timeout,
        )
    };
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
            let mut args = connect_args(link_port);
            args.extend(hosts);
            fleet
                .children
                .push(spawn_vehicle(format!("vehicle-host-{h}"), &args)?);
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
        ];
        args.extend(connect_args(port));
        fleet
            .children
            .push(spawn_vehicle(format!("vehicle-{sysid}"), &args)?);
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
    let predictor = cfg.driver.predictor;
    let outcome = net::run(cfg, attachments, shutdown_signal(), Controls::start()).await;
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

pub(crate) async fn attach(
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
    let predictor = cfg.driver.predictor;
    let outcome = net::run(cfg, attachments, shutdown_signal(), Controls::start()).await?;
    report(&outcome, &scenario.name, predictor, net_args.json);
    overload_verdict(&outcome)
}
