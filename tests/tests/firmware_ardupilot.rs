//! The real ArduPilot Rover firmware in the loop: unmodified `ardurover` SITL instances
//! (`rover-skid`, a differential drive) as stock followers of `gcs run`, behind `link-emu`,
//! started from a cold boot as a user powers a rover up, with our own `vehicle-sim` leader.
//! The firmware is not part of this repository; without it (tests/tests/common/sitl.rs says
//! where it is looked for) every test here prints why and passes without running.
//!
//! What each test holds the firmware to is what the ground station promises its users
//! (docs/rovers.md, "On the real firmware"): armed in GUIDED with no help within 10 s of the
//! firmware becoming armable, positions at 10 Hz or more, the formation on the paper circle
//! within 0.05 m RMS after the switch, and our network world's `ardupilot-rover` profile
//! predicting the firmware's formation error within 1.2x, on the paper scenario and on a
//! rover-sized one for every predictor reported.

mod common;

use common::sitl::*;
use common::*;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// The scenario's home, ArduPilot SITL's: every follower's SITL starts at its initial
/// position about it.
const HOME: [f64; 3] = [-35.363261, 149.165230, 584.0];

/// A cold boot to armed takes about 43 s; a scenario of 30-40 s follows.
const RUN_LIMIT: Duration = Duration::from_secs(200);

/// The whole test's processes: the station, the link emulator, our leader and the rovers,
/// killed on drop.
struct Fleet {
    gcs: Proc,
    _link: Proc,
    _leader: Proc,
    rovers: Vec<Ardurover>,
    /// The station's UDP port.
    port: u16,
    /// Where the rovers send (the link emulator's vehicle side).
    link_port: u16,
}

/// The ArduPilot followers of a scenario: (system id, initial x, y [m], heading [rad]).
fn ardupilot_followers(scenario: &str) -> Vec<(u8, f64, f64, f64)> {
    let doc: toml::Value = toml::from_str(scenario).expect("scenario TOML");
    doc["followers"]
        .as_array()
        .expect("followers")
        .iter()
        .filter(|f| f.get("autopilot").and_then(|a| a.as_str()) == Some("ardupilot-rover"))
        .map(|f| {
            let i = f["initial"].as_array().expect("initial");
            let x = |k: usize| {
                i[k].as_float()
                    .or(i[k].as_integer().map(|v| v as f64))
                    .unwrap()
            };
            (f["system_id"].as_integer().unwrap() as u8, x(0), x(1), x(4))
        })
        .collect()
}

/// `gcs run` on 127.0.0.1:`port` for `ids`, outputs in `dir/out`.
fn start_gcs(dir: &Path, config: &Path, port: u16, ids: &[u8], extra: &[&str]) -> Proc {
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["run", "--quiet", "--json", "--wait", "10", "--config"])
        .arg(config)
        .arg("--out")
        .arg(dir.join("out"));
    for id in ids {
        cmd.args(["--vehicle", &format!("{id}=udpin:127.0.0.1:{port}")]);
    }
    cmd.args(extra);
    let log = dir.join("gcs.log");
    let p = Proc::spawn("gcs run", cmd, &log);
    wait_for_line_in_file(&log, "READY", Duration::from_secs(20));
    p
}

/// Starts the fleet of `scenario` (written to `dir/scenario.toml`): the station, a link
/// emulator with the scenario's delay down to the followers, our leader (system id 1,
/// straight to the station) and one `ardurover` per ArduPilot follower at its initial pose
/// (the caller starts any of ours, on `link_port`), each with
/// `params` on top of the defaults (by system id) and, where `serial1` names a port, its
/// second serial port sent there.
fn start(
    firmware: &(PathBuf, PathBuf),
    dir: &Path,
    scenario: &str,
    delay: f64,
    gcs_extra: &[&str],
    params: &[(u8, Vec<(String, f64)>)],
    serial1: &[(u8, u16)],
) -> Fleet {
    let config = dir.join("scenario.toml");
    std::fs::write(&config, scenario).unwrap();
    let port = free_udp_port();
    let doc: toml::Value = toml::from_str(scenario).expect("scenario TOML");
    let ids: Vec<u8> = std::iter::once(1)
        .chain(
            doc["followers"]
                .as_array()
                .expect("followers")
                .iter()
                .map(|f| f["system_id"].as_integer().unwrap() as u8),
        )
        .collect();
    let gcs = start_gcs(dir, &config, port, &ids, gcs_extra);
    let delay = delay.to_string();
    let (link, b) = link_emu(
        &format!("udpout:127.0.0.1:{port}"),
        "udpin:127.0.0.1:0",
        dir,
        "link-emu",
        &["--delay-down", &delay],
    );
    let link_port = port_of(&b);
    let leader = vehicle(1, &format!("udpout:127.0.0.1:{port}"), dir, &[]);
    let rovers = ardupilot_followers(scenario)
        .into_iter()
        .map(|(id, x, y, th)| {
            let [lat, lon, alt] = offset_geodetic(HOME, x, y);
            let spec = RoverSpec {
                sysid: id,
                home: [lat, lon, alt, th.to_degrees()],
                serial0_port: link_port,
                serial1_port: serial1.iter().find(|s| s.0 == id).map(|s| s.1),
                params: params
                    .iter()
                    .find(|p| p.0 == id)
                    .map(|p| p.1.clone())
                    .unwrap_or_default(),
            };
            Ardurover::start(firmware, dir, &spec)
        })
        .collect();
    Fleet {
        gcs,
        _link: link,
        _leader: leader,
        rovers,
        port,
        link_port,
    }
}

/// Waits for the station to finish; its exit status must be 0.
fn finish(fleet: &mut Fleet, dir: &Path) {
    let status = fleet.gcs.wait(RUN_LIMIT).unwrap_or_else(|| {
        panic!(
            "gcs run did not finish within {RUN_LIMIT:?}; events:\n{}",
            std::fs::read_to_string(dir.join("out/events.log")).unwrap_or_default()
        )
    });
    assert!(
        status.success(),
        "gcs run exited {status}:\n{}",
        std::fs::read_to_string(dir.join("gcs.log")).unwrap_or_default()
    );
}

/// The formation error after the switch (summary.json) of a run's output folder.
fn after_switch(out: &Path) -> f64 {
    let s = read_json(&out.join("summary.json"));
    let p = s["predictors"]
        .as_object()
        .unwrap()
        .values()
        .next()
        .unwrap();
    p["formation_rms_after_switch"].as_f64().unwrap()
}

/// The same scenario on the network world (our `ardupilot-rover` profile for every stock
/// follower), with `predictor`: its formation error after the switch.
fn network_world(dir: &Path, config: &Path, predictor: Option<&str>) -> f64 {
    let out = dir.join(format!("net-{}", predictor.unwrap_or("default")));
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["simulate", "--network"])
        .arg(config)
        .arg("--out")
        .arg(&out)
        .arg("--json");
    if let Some(p) = predictor {
        cmd.args(["--predictor", p]);
    }
    let o = run_with_timeout(cmd, Duration::from_secs(120));
    assert!(
        o.status.success(),
        "gcs simulate --network: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    after_switch(&out)
}

/// The first event at or after `from` whose text contains `what`: its station time.
fn event_at(log: &str, what: &str) -> Option<f64> {
    log.lines()
        .filter(|l| l.contains(what))
        .filter_map(|l| l.split_whitespace().next()?.parse::<f64>().ok())
        .next()
}

/// The paper scenario with its followers on ArduPilot Rover.
fn paper_on_ardupilot() -> String {
    let text = std::fs::read_to_string(root().join("configs/paper.toml")).unwrap();
    let text = text
        .replace(
            "system_id = 2\n",
            "system_id = 2\nautopilot = \"ardupilot-rover\"\n",
        )
        .replace(
            "system_id = 3\n",
            "system_id = 3\nautopilot = \"ardupilot-rover\"\n",
        );
    assert_eq!(text.matches("ardupilot-rover").count(), 2);
    text
}

#[test]
fn two_ardupilot_followers_from_a_cold_boot_hold_the_paper_formation_and_hold_when_the_station_dies(
) {
    let Some(firmware) = ardurover_or_skip("the ArduPilot cold-boot formation test") else {
        return;
    };
    let dir = scratch("fw-paper");
    let scenario = paper_on_ardupilot();
    let mut fleet = start(&firmware, &dir, &scenario, 0.4, &[], &[], &[]);
    finish(&mut fleet, &dir);
    let out = dir.join("out");
    let log = std::fs::read_to_string(out.join("events.log")).unwrap();
    let vehicles = read_json(&out.join("vehicles.json"));
    for id in [2u8, 3] {
        let v = &vehicles["vehicles"][id.to_string()];
        let c = &v["command"];
        assert_eq!(c["phase"], "ready", "{c}\n{log}");
        // Armed with no help within 10 s of the firmware saying its EKF is active (what makes
        // it armable: "AHRS: EKF3 active" is the last check to pass, measured).
        let ekf = event_at(&log, &format!("text sysid={id} INFO: AHRS: EKF3 active"))
            .unwrap_or_else(|| panic!("no EKF3 active from {id}\n{log}"));
        let ready = c["ready_at"].as_f64().unwrap();
        eprintln!(
            "follower {id}: EKF3 active at {ekf:.2} s, armed in GUIDED at {ready:.2} s ({:.2} s later), {} tries",
            ready - ekf,
            c["attempts"]
        );
        assert!(ready - ekf < 10.0, "armed {ready} vs EKF {ekf}");
        assert!(
            log.contains(&format!("command sysid={id} arm not yet: FAILED")),
            "{log}"
        );
        // Positions at the rate negotiated, 10 Hz or more.
        let s = &v["streams"];
        let gpi = s["delivered"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["message"] == "GLOBAL_POSITION_INT")
            .unwrap();
        let hz = gpi["mean_hz"].as_f64().unwrap();
        eprintln!(
            "follower {id}: GLOBAL_POSITION_INT granted {} Hz, delivered {hz:.2} Hz",
            s["granted"][0]
        );
        assert!(hz >= 10.0, "{s}");
        // Its own failsafe for a lost station was read and turned on.
        let fs = &v["failsafe"];
        eprintln!("follower {id}: failsafe {fs}");
        assert_eq!(fs["values"]["FS_GCS_ENABLE"], 1.0, "{fs}\n{log}");
    }
    let firmware_after = after_switch(&out);
    let profile_after = network_world(&dir, &dir.join("scenario.toml"), None);
    eprintln!(
        "paper circle, robust predictor, formation error after the switch: firmware {firmware_after:.4} m, \
         profile (network world) {profile_after:.4} m, ratio {:.2}",
        firmware_after / profile_after
    );
    let tlog = out.join("telemetry.tlog");
    if [2, 3]
        .iter()
        .all(|&id| ran_in_real_time(&tlog, id, "paper circle"))
    {
        assert!(firmware_after <= 0.05, "{firmware_after}");
        let ratio = firmware_after / profile_after;
        assert!((1.0 / 1.2..=1.2).contains(&ratio), "ratio {ratio}");
    }

    // The same rovers, now warm (armed in HOLD where the exit left them): a second station
    // on the same port takes them back into GUIDED, and is killed with SIGKILL mid-run.
    let long = scenario.replace("duration = 30.0", "duration = 120.0");
    std::fs::write(dir.join("scenario-long.toml"), &long).unwrap();
    let dir2 = dir.join("kill");
    std::fs::create_dir_all(&dir2).unwrap();
    let mut gcs2 = start_gcs(
        &dir2,
        &dir.join("scenario-long.toml"),
        fleet.port,
        &[1, 2, 3],
        &[],
    );
    wait_for_scenario_time(
        &dir2.join("out/formation.csv"),
        5.0,
        Duration::from_secs(60),
    );
    gcs2.signal(libc::SIGKILL);
    let killed = Instant::now();
    gcs2.wait(Duration::from_secs(10)).expect("killed");
    // Where the station was, the test listens: the rovers' frames still come through the
    // link emulator.
    let mut ear = MavUdp::bind(fleet.port, 251);
    let heard = ear.receive_until(killed, killed + Duration::from_secs(12));
    for id in [2u8, 3] {
        let modes = modes_of(&heard, id);
        let hold = modes
            .iter()
            .find(|(_, m, _)| *m == proto::autopilot::ardupilot_rover::HOLD)
            .unwrap_or_else(|| panic!("follower {id} never held: {modes:?}"));
        let texts: Vec<String> = heard
            .iter()
            .filter(|(_, s, _)| *s == id)
            .filter_map(|(t, _, m)| match m {
                proto::MavMessage::STATUSTEXT(d) => {
                    Some(format!("{t:.2} {}", d.text.to_str().unwrap_or("")))
                }
                _ => None,
            })
            .collect();
        eprintln!(
            "follower {id}: station killed, HOLD shown {:.2} s later (armed {}); its texts {texts:?}",
            hold.0, hold.2
        );
        // FS_GCS_TIMEOUT 5 s + FS_TIMEOUT 1.5 s after the last heartbeat that reached it,
        // which left the station up to 1 s before the kill and took 0.4 s on the link.
        assert!(hold.0 <= 5.0 + 1.5 + 1.5, "{modes:?}");
        assert!(hold.2, "still armed, holding");
    }
    for r in &mut fleet.rovers {
        assert!(r.running(), "rover {} still running", r.sysid);
    }
    let _ = fleet.link_port;
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn on_a_rover_sized_circle_the_firmware_shows_what_prediction_buys_and_the_profile_predicts_it() {
    let Some(firmware) = ardurover_or_skip("the ArduPilot rover-sized circle test") else {
        return;
    };
    let config = root().join("configs/rover-circle.toml");
    let scenario = std::fs::read_to_string(&config).unwrap();
    let delay = 0.5;
    assert!(scenario.contains("delay = 0.5"));
    // One cold boot per predictor, all at once (each rover starts at its initial pose).
    let predictors = ["none", "kinematic", "robust-kinematic"];
    let base = scratch("fw-rover");
    let mut runs: Vec<(&str, PathBuf, Fleet)> = predictors
        .iter()
        .map(|p| {
            let dir = base.join(p);
            std::fs::create_dir_all(&dir).unwrap();
            let fleet = start(
                &firmware,
                &dir,
                &scenario,
                delay,
                &["--predictor", p],
                &[],
                &[],
            );
            (*p, dir, fleet)
        })
        .collect();
    let mut table = Vec::new();
    for (p, dir, fleet) in &mut runs {
        finish(fleet, dir);
        let fw = after_switch(&dir.join("out"));
        let net = network_world(dir, &dir.join("scenario.toml"), Some(p));
        eprintln!(
            "rover circle, {p}: firmware {fw:.4} m, profile {net:.4} m, ratio {:.2}",
            fw / net
        );
        let tlog = dir.join("out/telemetry.tlog");
        let real_time = [2, 3]
            .iter()
            .all(|&id| ran_in_real_time(&tlog, id, &format!("rover circle, {p}")));
        table.push((*p, fw, net, real_time));
    }
    // Within 1.2x for every predictor, down to the centimetre of `robust-kinematic`, where
    // the profile draws what the firmware's estimator does (docs/rovers.md).
    for (p, fw, net, _) in table.iter().filter(|t| t.3) {
        let ratio = fw / net;
        assert!(
            (1.0 / 1.2..=1.2).contains(&ratio),
            "{p}: ratio {ratio} ({table:?})"
        );
    }
    // The prediction's benefit on the firmware: either predictor well below none.
    let fw = |p: &str| table.iter().find(|t| t.0 == p).unwrap().1;
    assert!(fw("kinematic") < 0.5 * fw("none"), "{table:?}");
    assert!(fw("robust-kinematic") < 0.5 * fw("none"), "{table:?}");
    let _ = std::fs::remove_dir_all(&base);
}

/// A scenario of four followers (offsets a metre apart) on the paper's circle, followers 2, 4
/// and 5 on ArduPilot Rover and 3 ours (the paper's third robot, as `vehicle-sim --system-id
/// 3` runs it), for `duration` seconds.
fn four_followers(duration: f64) -> String {
    let paper = std::fs::read_to_string(root().join("configs/paper.toml")).unwrap();
    let head = &paper[..paper.find("[[followers]]").unwrap()];
    let head = head.replace("duration = 30.0", &format!("duration = {duration:.1}"));
    let mut text = head.replace(
        "switch = 15.0            # [s] formation switch\nafter_switch_from = 17.0 # [s]",
        &format!("switch = {duration:.1}\nafter_switch_from = {duration:.1}"),
    );
    for (id, autopilot, off, th) in [
        (2, "ardupilot-rover", [-1.0, 1.0], 0.0),
        (3, "formation", [-1.0, -1.0], -0.3),
        (4, "ardupilot-rover", [-2.0, 1.0], 0.0),
        (5, "ardupilot-rover", [-2.0, -1.0], 0.0),
    ] {
        text += &format!(
            "[[followers]]\nsystem_id = {id}\nautopilot = \"{autopilot}\"\n\
             initial = [{}, {}, 0.0, 0.0, {th}]\n\
             formation = [{{ at = 0.0, offset = [{}, {}] }}]\n\n",
            off[0], off[1], off[0], off[1]
        );
    }
    text
}

#[test]
fn a_rover_that_never_arms_one_that_reboots_and_one_taken_out_of_guided_are_reported_and_the_rest_go_on(
) {
    let Some(firmware) = ardurover_or_skip("the ArduPilot bad-input test") else {
        return;
    };
    let dir = scratch("fw-faults");
    let scenario = four_followers(60.0);
    // Follower 2 fails a parameter check it cannot pass by waiting (WP_SPEED 0); 4 and 5 get
    // a second serial port to a tool of the test's (a pilot's ground station).
    let (tool4, tool5) = (free_udp_port(), free_udp_port());
    let mut fleet = start(
        &firmware,
        &dir,
        &scenario,
        0.4,
        &[],
        &[(2, vec![("WP_SPEED".to_string(), 0.0)])],
        &[(4, tool4), (5, tool5)],
    );
    // Our own follower 3 goes through the same link emulator.
    let _ours = vehicle(
        3,
        &format!("udpout:127.0.0.1:{}", fleet.link_port),
        &dir,
        &[],
    );
    let mut pilot4 = MavUdp::bind(tool4, 250);
    let mut pilot5 = MavUdp::bind(tool5, 250);
    let csv = dir.join("out/formation.csv");
    wait_for_scenario_time(&csv, 10.0, Duration::from_secs(120));
    // Follower 4 reboots mid-run (forced while armed, as ArduPilot asks: param6 20190226).
    let t0 = Instant::now();
    pilot4.receive_until(t0, t0 + Duration::from_millis(500));
    pilot4.send(&command_long(
        4,
        proto::dialect::MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
        [1.0, 0.0, 0.0, 0.0, 0.0, 20190226.0, 0.0],
    ));
    wait_for_scenario_time(&csv, 15.0, Duration::from_secs(60));
    // Follower 5's pilot switches it to MANUAL.
    pilot5.receive_until(t0, Instant::now() + Duration::from_millis(500));
    pilot5.send(&command_long(
        5,
        proto::dialect::MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    ));
    finish(&mut fleet, &dir);
    let out = dir.join("out");
    let log = std::fs::read_to_string(out.join("events.log")).unwrap();
    let vehicles = read_json(&out.join("vehicles.json"));
    let command = |id: u8| vehicles["vehicles"][id.to_string()]["command"].clone();
    // 2: refused at once, in the firmware's own words, as one that will not pass.
    let c2 = command(2);
    eprintln!("follower 2: {c2}");
    assert_eq!(c2["phase"], "refused", "{c2}\n{log}");
    assert_eq!(c2["refusal"], "will not pass", "{c2}");
    let why = c2["reason"].as_str().unwrap_or_default().to_string();
    assert!(why.contains("WP_SPEED"), "{why}");
    assert!(
        log.contains(&format!("command sysid=2 REFUSED arm: FAILED \"{why}\"")),
        "{log}"
    );
    assert_eq!(c2["ready_at"], Value::Null, "never armed");
    // 4: its restart seen, reported, and it was armed again once it could be.
    let restarted = event_at(&log, "restarted sysid=4").expect("restart reported");
    let armed: Vec<f64> = log
        .lines()
        .filter(|l| l.contains("command sysid=4 armed in its mode"))
        .filter_map(|l| l.split_whitespace().next()?.parse().ok())
        .collect();
    eprintln!("follower 4: restarted at {restarted:.2} s, armed at {armed:?}");
    assert!(armed.len() >= 2 && armed[1] > restarted, "{log}");
    assert!(
        log.lines()
            .filter(|l| l.contains("text sysid=4 INFO: ArduPilot Ready"))
            .count()
            >= 2,
        "its boot's own words after the reboot: {log}"
    );
    // 5: the pilot's MANUAL reported, not undone.
    let took = event_at(
        &log,
        "command sysid=5 changed by an operator to ardupilot-rover MANUAL",
    )
    .expect("takeover reported");
    eprintln!("follower 5: taken over at {took:.2} s");
    assert_eq!(command(5)["phase"], "operator", "{log}");
    // The others went on: ours (3) held its slot; nothing was lost from the logs.
    let rows = formation_rows(&csv);
    let last_t = rows.last().unwrap().0;
    assert!(last_t > 59.0, "the trace runs to the end: {last_t}");
    let ours: Vec<f64> = rows
        .iter()
        .filter(|(t, _)| *t >= 10.0)
        .map(|(_, e)| e[1])
        .collect();
    let rms = (ours.iter().map(|e| e * e).sum::<f64>() / ours.len() as f64).sqrt();
    eprintln!("follower 3 (ours): formation error over t >= 10 s {rms:.4} m");
    assert!(rms < 0.05, "{rms}");
    let report = pymavlink_tlog(&out.join("telemetry.tlog"));
    assert_eq!(report["bad"], 0, "{report}");
    assert_eq!(report["monotonic"], true, "{report}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_real_ardupilot_rover_leads_our_followers_nearly_as_well_as_our_own_leader() {
    let Some(firmware) = ardurover_or_skip("the ArduPilot external-leader test") else {
        return;
    };
    let dir = scratch("fw-leader");
    // The leader drives a 5 m circle at 0.5 m/s in GUIDED, commanded by the test (a person's
    // or its own autopilot's driving, as far as the ground station can tell).
    let (speed, rate) = (0.5f32, 0.1f32);
    let radius = f64::from(speed / rate);
    let leader_port = free_udp_port();
    let tool = free_udp_port();
    let mut leader = Ardurover::start(
        &firmware,
        &dir,
        &RoverSpec {
            sysid: 1,
            home: [HOME[0], HOME[1], HOME[2], 0.0],
            serial0_port: leader_port,
            serial1_port: Some(tool),
            params: Vec::new(),
        },
    );
    let mut hand = MavUdp::bind(tool, 250);
    let t0 = Instant::now();
    use proto::dialect::MavCmd;
    let mut armed = false;
    while !armed && t0.elapsed() < Duration::from_secs(120) {
        let heard = hand.receive_until(t0, Instant::now() + Duration::from_millis(1000));
        armed = modes_of(&heard, 1).iter().any(|(_, m, a)| *m == 15 && *a);
        hand.send(&command_long(
            1,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 15.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ));
        hand.send(&command_long(
            1,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ));
    }
    assert!(armed, "the leader rover did not arm");
    eprintln!(
        "leader armed in GUIDED {:.1} s after its start",
        t0.elapsed().as_secs_f64()
    );
    let drive = proto::MavMessage::SET_POSITION_TARGET_LOCAL_NED(
        proto::dialect::SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: 0,
            x: 0.0,
            y: 0.0,
            z: 0.0,
            vx: speed,
            vy: 0.0,
            vz: 0.0,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: 0.0,
            yaw_rate: rate,
            type_mask: proto::dialect::PositionTargetTypemask::from_bits_retain(
                proto::autopilot::ardupilot_rover::TURN_RATE_TYPE_MASK,
            ),
            target_system: 1,
            target_component: 1,
            coordinate_frame: proto::dialect::MavFrame::MAV_FRAME_LOCAL_NED,
        },
    );
    // Drives on a thread of its own at 10 Hz for the whole run.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let driver = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                hand.send(&drive);
                hand.receive_until(Instant::now(), Instant::now() + Duration::from_millis(100));
            }
        })
    };
    // Settled on its circle before the formation starts.
    std::thread::sleep(Duration::from_secs(8));
    let followers_scenario = |leader: &str, name: &str| {
        let text = format!(
            r#"name = "{name}"
predictor = "kinematic"
home = [{}, {}, {}]

[time]
step = 0.001
duration = 40.0

[link]
delay = 0.4

[metrics]
from = 15.0
switch = 40.0
after_switch_from = 40.0

[leader]
system_id = 1
{leader}

[[followers]]
system_id = 2
initial = [-1.0, 1.0, 0.0, 0.0, 0.0]
formation = [{{ at = 0.0, offset = [-1.0, 1.0] }}]

[[followers]]
system_id = 3
initial = [-1.0, -1.0, 0.0, 0.0, 0.0]
formation = [{{ at = 0.0, offset = [-1.0, -1.0] }}]
"#,
            HOME[0], HOME[1], HOME[2]
        );
        let path = dir.join(format!("{name}.toml"));
        std::fs::write(&path, text).unwrap();
        path
    };
    let run = |config: &Path, sub: &str, leader_at: Option<u16>| -> f64 {
        let d = dir.join(sub);
        std::fs::create_dir_all(&d).unwrap();
        let port = leader_at.unwrap_or_else(free_udp_port);
        let mut gcs = start_gcs(&d, config, port, &[1, 2, 3], &[]);
        let (_link, b) = link_emu(
            &format!("udpout:127.0.0.1:{port}"),
            "udpin:127.0.0.1:0",
            &d,
            "link-emu",
            &["--delay-down", "0.4"],
        );
        let _own = leader_at
            .is_none()
            .then(|| vehicle(1, &format!("udpout:127.0.0.1:{port}"), &d, &[]));
        let _f2 = vehicle(2, &format!("udpout:127.0.0.1:{}", port_of(&b)), &d, &[]);
        let _f3 = vehicle(3, &format!("udpout:127.0.0.1:{}", port_of(&b)), &d, &[]);
        let status = gcs
            .wait(Duration::from_secs(100))
            .expect("gcs run finished");
        assert!(status.success(), "{sub}: gcs run exited {status}");
        let mut cmd = Command::new(python_with_peers());
        cmd.arg(root().join("tests/peers/formation_from_tlog.py"))
            .arg(d.join("out/telemetry.tlog"))
            .arg(config)
            .args(["--from", "15", "--to", "40"]);
        let o = run_with_timeout(cmd, Duration::from_secs(120));
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let doc: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        eprintln!("{sub}: {doc}");
        doc["pooled_rms"].as_f64().expect("pooled_rms")
    };
    let foreign = followers_scenario("external = true\nposition = \"global\"", "foreign");
    let own = followers_scenario(
        &format!("reference = {{ kind = \"circle\", radius = {radius}, speed = {speed} }}"),
        "own",
    );
    // Both at once: the same followers behind the same link, one run led by the rover, the
    // other by our own leader on the same circle.
    let (foreign_rms, own_rms) = std::thread::scope(|s| {
        let own_run = s.spawn(|| run(&own, "own", None));
        let f = run(&foreign, "foreign", Some(leader_port));
        (f, own_run.join().expect("own-leader run"))
    });
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    driver.join().unwrap();
    assert!(leader.running());
    eprintln!(
        "formation error from the tlogs over 15..40 s: ArduPilot leader {foreign_rms:.4} m, \
         our own leader on the same circle {own_rms:.4} m, ratio {:.2}",
        foreign_rms / own_rms
    );
    assert!(foreign_rms < 0.1, "{foreign_rms}");
    assert!(foreign_rms <= 2.0 * own_rms, "{foreign_rms} vs {own_rms}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The `QGC WPL 110` file's waypoints (NAV_WAYPOINT items after the home), read here by
/// column: (lat, lon).
fn waypoints_of(file: &Path) -> Vec<(f64, f64)> {
    std::fs::read_to_string(file)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split_whitespace().collect::<Vec<_>>())
        .filter(|f| f.len() == 12 && f[0] != "0" && f[3] == "16")
        .map(|f| (f[8].parse().unwrap(), f[9].parse().unwrap()))
        .collect()
}

/// The positions (north, east about `HOME`) that `sysid` sent in GLOBAL_POSITION_INT, from a
/// tlog.
fn track_of(tlog: &Path, sysid: u8) -> Vec<(f64, f64)> {
    let home = proto::rover::Home::new(HOME[0], HOME[1], HOME[2]).unwrap();
    proto::tlog::TlogReader::open(tlog)
        .unwrap()
        .filter_map(Result::ok)
        .filter(|r| r.frame.sysid() == sysid)
        .filter_map(|r| match r.frame.decode() {
            Ok(proto::MavMessage::GLOBAL_POSITION_INT(p)) => {
                Some(home.to_local(f64::from(p.lat) * 1e-7, f64::from(p.lon) * 1e-7))
            }
            _ => None,
        })
        .collect()
}

/// The waypoints of a mission file, read here apart from the station's parser: a `QGC WPL
/// 110` file by column, a QGroundControl `.plan` by its JSON (NAV_WAYPOINT items): (lat, lon).
fn mission_waypoints(file: &Path) -> Vec<(f64, f64)> {
    if file.extension().is_some_and(|e| e == "plan") {
        let doc: Value = serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap();
        return doc["mission"]["items"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|i| i["command"] == 16)
            .map(|i| {
                (
                    i["params"][4].as_f64().unwrap(),
                    i["params"][5].as_f64().unwrap(),
                )
            })
            .collect();
    }
    waypoints_of(file)
}

#[test]
fn an_ardupilot_leader_gets_its_mission_drives_it_in_auto_and_our_followers_form_up_behind_it() {
    let Some(firmware) = ardurover_or_skip("the ArduPilot leader-mission test") else {
        return;
    };
    // Both file formats, each on a firmware of its own, at once.
    let cases: Vec<_> = ["rectangle.waypoints", "zigzag.plan"]
        .into_iter()
        .map(|file| {
            let firmware = firmware.clone();
            std::thread::spawn(move || leader_mission(&firmware, file))
        })
        .collect();
    for c in cases {
        if let Err(e) = c.join() {
            std::panic::resume_unwind(e);
        }
    }
}

/// An ArduPilot Rover leader given `configs/missions/<file>` drives it in AUTO, our two
/// followers behind it.
fn leader_mission(firmware: &(PathBuf, PathBuf), file: &str) {
    let dir = scratch(&format!("fw-mission-{file}"));
    let mission = root().join("configs/missions").join(file);
    // Waypoints are reached within WP_RADIUS (default 2 m): 0.5 m here, so that passing near
    // them says the rover drove the mission's corners, not just towards them.
    let wp_radius = 0.5;
    let leader_port = free_udp_port();
    let mut leader = Ardurover::start(
        firmware,
        &dir,
        &RoverSpec {
            sysid: 1,
            home: [HOME[0], HOME[1], HOME[2], 0.0],
            serial0_port: leader_port,
            serial1_port: None,
            params: vec![("WP_RADIUS".into(), wp_radius)],
        },
    );
    let config = dir.join("scenario.toml");
    std::fs::write(
        &config,
        format!(
            r#"name = "fw-mission"
predictor = "kinematic"
home = [{}, {}, {}]

[time]
step = 0.001
duration = 50.0

[link]
delay = 0.4

[metrics]
from = 10.0
switch = 50.0
after_switch_from = 50.0

[leader]
system_id = 1
external = true
mission = {{ file = "{}", speed = 1.0 }}

[[followers]]
system_id = 2
initial = [-1.5, 1.5, 0.0, 0.0, 0.0]
formation = [{{ at = 0.0, offset = [-1.5, 1.5] }}]

[[followers]]
system_id = 3
initial = [-1.5, -1.5, 0.0, 0.0, 0.0]
formation = [{{ at = 0.0, offset = [-1.5, -1.5] }}]
"#,
            HOME[0],
            HOME[1],
            HOME[2],
            mission.display()
        ),
    )
    .unwrap();
    let mut gcs = start_gcs(&dir, &config, leader_port, &[1, 2, 3], &[]);
    let (_link, b) = link_emu(
        &format!("udpout:127.0.0.1:{leader_port}"),
        "udpin:127.0.0.1:0",
        &dir,
        "link-emu",
        &["--delay-down", "0.4"],
    );
    let _f2 = vehicle(2, &format!("udpout:127.0.0.1:{}", port_of(&b)), &dir, &[]);
    let _f3 = vehicle(3, &format!("udpout:127.0.0.1:{}", port_of(&b)), &dir, &[]);
    let status = gcs.wait(RUN_LIMIT).expect("gcs run finished");
    let events = std::fs::read_to_string(dir.join("out/events.log")).unwrap_or_default();
    assert!(status.success(), "gcs run exited {status}:\n{events}");
    assert!(leader.running());
    let uploaded = event_at(&events, "mission sysid=1 mission upload ACCEPTED")
        .unwrap_or_else(|| panic!("no accepted upload:\n{events}"));
    let driving = event_at(&events, "armed in AUTO")
        .unwrap_or_else(|| panic!("the leader never drove its mission:\n{events}"));
    let begun = event_at(&events, "begin").unwrap();
    eprintln!(
        "{file}: mission accepted at {uploaded:.1} s, the leader armed in AUTO at {driving:.1} s, the \
         formation began at {begun:.1} s (station time)"
    );
    assert!(
        begun >= driving,
        "the formation began before the leader drove"
    );
    let track = track_of(&dir.join("out/telemetry.tlog"), 1);
    let home = proto::rover::Home::new(HOME[0], HOME[1], HOME[2]).unwrap();
    let wanted = mission_waypoints(&mission);
    let misses: Vec<f64> = wanted
        .iter()
        .map(|&(lat, lon)| {
            let w = home.to_local(lat, lon);
            track
                .iter()
                .map(|p| (p.0 - w.0).hypot(p.1 - w.1))
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    eprintln!(
        "{file}: the leader passed its waypoints at {misses:.2?} m ({} positions)",
        track.len()
    );
    assert!(misses.len() >= 4, "{file}: {} waypoints", misses.len());
    assert!(
        misses.iter().all(|m| *m < wp_radius + 0.5),
        "{misses:?} (WP_RADIUS {wp_radius} m)"
    );
    let mut cmd = Command::new(python_with_peers());
    cmd.arg(root().join("tests/peers/formation_from_tlog.py"))
        .arg(dir.join("out/telemetry.tlog"))
        .arg(&config)
        .args(["--from", "10", "--to", "50"]);
    let o = run_with_timeout(cmd, Duration::from_secs(120));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let doc: Value = serde_json::from_slice(&o.stdout).unwrap();
    let rms = doc["pooled_rms"].as_f64().expect("pooled_rms");
    let summary = read_json(&dir.join("out/summary.json"));
    eprintln!(
        "{file}: formation error behind the ArduPilot leader's mission over 10..50 s: {rms:.4} m from \
         the tlog; the station's summary: {}",
        summary["predictors"]
    );
    assert!(rms.is_finite() && rms < 0.5, "{rms}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_fenced_ardupilot_follower_driven_at_its_fence_after_the_station_dies_stops_at_it() {
    let Some(firmware) = ardurover_or_skip("the ArduPilot fence test") else {
        return;
    };
    let dir = scratch("fw-fence");
    // A 16 m square about home, 1 m margin; the follower 2 m behind our leader, which holds
    // at home. After the station is killed, the test drives the follower north at 1 m/s:
    // 10 m to the fence's north edge, then 15 s more towards it.
    let (north_edge, margin) = (8.0, 1.0);
    let scenario = format!(
        r#"name = "fw-fence"
predictor = "robust"
home = [{}, {}, {}]

[time]
step = 0.001
duration = 120.0

[link]
delay = 0.2

[fence]
polygon = [[-8.0, -8.0], [-8.0, 8.0], [{north_edge}, 8.0], [{north_edge}, -8.0]]
margin = {margin}

[leader]
system_id = 1
reference = {{ kind = "hold", position = [0.0, 0.0] }}

[[followers]]
system_id = 2
autopilot = "ardupilot-rover"
initial = [-2.0, 0.0, 0.0, 0.0, 0.0]
formation = [{{ at = 0.0, offset = [-2.0, 0.0] }}]
"#,
        HOME[0], HOME[1], HOME[2]
    );
    let tool = free_udp_port();
    let mut fleet = start(&firmware, &dir, &scenario, 0.2, &[], &[], &[(2, tool)]);
    let events = dir.join("out/events.log");
    let armed = wait_until(Duration::from_secs(120), || {
        let log = std::fs::read_to_string(&events).unwrap_or_default();
        log.contains("mission sysid=2 fence uploaded and enabled")
            && log.contains("command sysid=2 armed in its mode")
    });
    let log = std::fs::read_to_string(&events).unwrap_or_default();
    assert!(
        armed,
        "the fence was not set up and the follower armed:\n{log}"
    );
    let enabled = event_at(&log, "fence uploaded and enabled").unwrap();
    let guided = event_at(&log, "command sysid=2 armed in its mode").unwrap();
    assert!(
        enabled <= guided,
        "armed before its fence was enabled:\n{log}"
    );
    for p in [
        "FENCE_TYPE = 4",
        "FENCE_ACTION = 2",
        "FENCE_MARGIN = 1",
        "FENCE_ENABLE = 1",
    ] {
        assert!(log.contains(&format!("fence {p} confirmed")), "{p}:\n{log}");
    }
    fleet.gcs.signal(libc::SIGKILL);
    assert!(fleet.gcs.wait(Duration::from_secs(5)).is_some());
    // Something else drives it now: a tool on its second serial port, as the ground station
    // (system id 255, so its GCS failsafe keeps quiet), velocity targets north in GUIDED.
    let mut hand = MavUdp::bind(tool, 255);
    let t0 = Instant::now();
    let mut heard = hand.receive_until(t0, t0 + Duration::from_millis(1500));
    hand.send(&command_long(
        2,
        proto::dialect::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [33.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    ));
    let north = proto::MavMessage::SET_POSITION_TARGET_LOCAL_NED(
        proto::dialect::SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: 0,
            x: 0.0,
            y: 0.0,
            z: 0.0,
            vx: 1.0,
            vy: 0.0,
            vz: 0.0,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: 0.0,
            yaw_rate: 0.0,
            type_mask: proto::dialect::PositionTargetTypemask::from_bits_retain(
                proto::autopilot::ardupilot_rover::VELOCITY_TYPE_MASK,
            ),
            target_system: 2,
            target_component: 1,
            coordinate_frame: proto::dialect::MavFrame::MAV_FRAME_LOCAL_NED,
        },
    );
    let mut next_beat = Instant::now();
    while t0.elapsed() < Duration::from_secs(27) {
        if Instant::now() >= next_beat {
            next_beat += Duration::from_secs(1);
            hand.send(&proto::contract::Heartbeat::Gcs.encode());
        }
        hand.send(&north);
        heard.extend(hand.receive_until(t0, Instant::now() + Duration::from_millis(100)));
    }
    assert!(fleet.rovers[0].running());
    let home = proto::rover::Home::new(HOME[0], HOME[1], HOME[2]).unwrap();
    let track: Vec<(f64, f64, f64)> = heard
        .iter()
        .filter(|(_, id, _)| *id == 2)
        .filter_map(|(t, _, m)| match m {
            proto::MavMessage::GLOBAL_POSITION_INT(p) => {
                let (x, y) = home.to_local(f64::from(p.lat) * 1e-7, f64::from(p.lon) * 1e-7);
                Some((*t, x, y))
            }
            _ => None,
        })
        .collect();
    let texts: Vec<String> = heard
        .iter()
        .filter(|(_, id, _)| *id == 2)
        .filter_map(|(t, _, m)| match m {
            proto::MavMessage::STATUSTEXT(s) => Some(format!(
                "{t:.1} {}",
                String::from_utf8_lossy(&s.text.to_vec()).trim_end_matches('\0')
            )),
            _ => None,
        })
        .collect();
    let modes = modes_of(&heard, 2);
    let mut changes: Vec<(f64, u32, bool)> = Vec::new();
    for m in modes {
        if changes.last().is_none_or(|c| (c.1, c.2) != (m.1, m.2)) {
            changes.push(m);
        }
    }
    assert!(track.len() > 100, "{} positions", track.len());
    let first = track[0];
    let last = *track.last().unwrap();
    let furthest = track.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    eprintln!(
        "driven north from ({:.2}, {:.2}): furthest north {furthest:.2} m, final ({:.2}, {:.2}) \
         (the fence's north edge at {north_edge} m, margin {margin} m); modes {changes:?}; \
         texts {texts:?}",
        first.1, first.2, last.1, last.2
    );
    // It moved towards the fence and stopped at it: no further than 0.5 m past its edge
    // (what braking from 1 m/s after a breach would take), and not more than 0.5 m short of
    // the margin (so the fence, not something else, stopped it).
    assert!(
        furthest >= north_edge - margin - 0.5,
        "stopped short of the fence: {furthest}"
    );
    let moving = track
        .iter()
        .rev()
        .take_while(|p| p.0 > last.0 - 3.0)
        .map(|p| (p.1 - last.1).hypot(p.2 - last.2))
        .fold(0.0, f64::max);
    assert!(moving < 0.1, "still moving: {moving} m in its last 3 s");
    assert!(
        last.1 <= north_edge + 0.5 && furthest <= north_edge + 0.5,
        "past the fence: final {last:?}, furthest {furthest}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
