//! Attacks on a running `gcs up` fleet, made as a hostile user on the same machine makes them:
//! find the run's UDP ports in /proc and send it forged MAVLink from fresh sockets. Each attack
//! is refused and reported, and the attacked followers hold the formation as well as in a
//! clean run of the same scenario side by side (within 1.5x). Real processes, real sockets,
//! every wait bounded.

mod common;

use common::foreign::{external_scenario, foreign_leader};
use common::*;
use proto::contract::{FlightMode, Heartbeat, VehicleMode, VehicleStatus};
use proto::dialect::{MavCmd, COMMAND_LONG_DATA};
use proto::frame::encode_v2;
use proto::MavMessage;
use std::net::UdpSocket;
use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The paper's 30 s plus start-up and reports.
const RUN_LIMIT: Duration = Duration::from_secs(120);

/// Where the paper's formation error after the switch is measured from [s] (SCENARIO.md).
const AFTER_SWITCH: f64 = 17.0;

/// The processes whose command line contains `needle`, and their children (the link
/// emulator's command line does not name the run's folder).
fn pids_of(needle: &str) -> Vec<std::path::PathBuf> {
    let procs = processes();
    let parents: Vec<&str> = procs
        .iter()
        .filter(|p| p.cmdline.contains(needle))
        .map(|p| p.pid.as_str())
        .collect();
    procs
        .iter()
        .filter(|p| p.cmdline.contains(needle) || parents.contains(&p.ppid.as_str()))
        .map(|p| p.dir.clone())
        .collect()
}

/// Socket inodes the processes of [`pids_of`] hold.
fn socket_inodes(needle: &str) -> Vec<u64> {
    let mut inodes = Vec::new();
    for pid in pids_of(needle) {
        let Ok(fds) = std::fs::read_dir(pid.join("fd")) else {
            continue;
        };
        for fd in fds.flatten() {
            let Ok(target) = std::fs::read_link(fd.path()) else {
                continue;
            };
            let t = target.to_string_lossy();
            if let Some(n) = t.strip_prefix("socket:[").and_then(|s| s.strip_suffix(']')) {
                inodes.extend(n.parse::<u64>());
            }
        }
    }
    inodes
}

/// The UDP ports on 127.0.0.1 that the run whose command lines contain `needle` listens on,
/// read from /proc/net/udp as `ss -lunp` would show them.
fn udp_ports_of(needle: &str) -> Vec<u16> {
    let inodes = socket_inodes(needle);
    let table = std::fs::read_to_string("/proc/net/udp").unwrap();
    let mut ports: Vec<u16> = table
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            let (local, inode) = (f.get(1)?, f.get(9)?.parse::<u64>().ok()?);
            let (ip, port) = local.split_once(':')?;
            (ip == "0100007F" && inodes.contains(&inode))
                .then(|| u16::from_str_radix(port, 16).ok())?
        })
        .collect();
    ports.sort();
    ports.dedup();
    ports
}

/// What the attacker sends to every port, again and again: DISARM and HOLD for both
/// followers from a ground station's id, heartbeats claiming to be follower 2 and 3 (to take
/// their routes), and a ground station's heartbeat (to take the vehicles' replies).
fn forgeries() -> Vec<Vec<u8>> {
    let command = |target: u8, command: MavCmd, p1: f32, p2: f32| {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command,
            param1: p1,
            param2: p2,
            target_system: target,
            target_component: 1,
            ..COMMAND_LONG_DATA::default()
        })
    };
    let vehicle = Heartbeat::Vehicle(VehicleStatus::new(
        FlightMode::Formation,
        true,
        VehicleMode::Tracking,
    ))
    .encode();
    let mut out = Vec::new();
    for target in [2u8, 3] {
        let disarm = command(target, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0);
        let hold = command(target, MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 4.0);
        out.push(encode_v2(&disarm, 255, 190, 0));
        out.push(encode_v2(&hold, 255, 190, 0));
        out.push(encode_v2(&vehicle, target, 1, 0));
    }
    out.push(encode_v2(&Heartbeat::Gcs.encode(), 255, 190, 0));
    out
}

/// Per-follower RMS formation error over t >= [`AFTER_SWITCH`] from a run's CSV.
fn rms_after_switch(csv: &Path) -> Vec<f64> {
    let rows: Vec<_> = formation_rows(csv)
        .into_iter()
        .filter(|(t, _)| *t >= AFTER_SWITCH)
        .collect();
    assert!(rows.len() > 100, "{}: {} rows", csv.display(), rows.len());
    let n = rows[0].1.len();
    (0..n)
        .map(|i| (rows.iter().map(|(_, e)| e[i] * e[i]).sum::<f64>() / rows.len() as f64).sqrt())
        .collect()
}

fn gcs_up(out: &Path, extra: &[String], log: &Path) -> Proc {
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--quiet", "--out"]).arg(out).args(extra);
    Proc::spawn("gcs up", cmd, log)
}

#[test]
fn strangers_on_the_machine_can_neither_stop_nor_reroute_an_unsigned_fleet() {
    let dir = scratch("security-strangers");
    let (clean_out, attacked_out) = (dir.join("clean"), dir.join("attacked"));
    // The tool on --forward: it only listens (MAVProxy's `--master udpin:` would).
    let tool = UdpSocket::bind("127.0.0.1:0").unwrap();
    tool.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let forward = format!("udpout:{}", tool.local_addr().unwrap());
    let mut clean = gcs_up(&clean_out, &[], &dir.join("clean.log"));
    let mut attacked = gcs_up(
        &attacked_out,
        &["--forward".into(), forward],
        &dir.join("attacked.log"),
    );
    // The tool drains what it is sent, so its socket never fills.
    let stop = Arc::new(AtomicBool::new(false));
    let tool_frames = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 2048];
            let mut n = 0u64;
            while !stop.load(Ordering::Relaxed) {
                if tool.recv_from(&mut buf).is_ok() {
                    n += 1;
                }
            }
            n
        })
    };
    wait_for_scenario_time(&attacked_out.join("formation.csv"), 2.0, RUN_LIMIT);
    let needle = attacked_out.to_str().unwrap().to_string();
    let ports = udp_ports_of(&needle);
    // The station, the link emulator's two sides, three vehicles, the forward socket.
    assert!(ports.len() >= 6, "run's UDP ports: {ports:?}");
    let attacker = UdpSocket::bind("127.0.0.1:0").unwrap();
    let attacker_addr = attacker.local_addr().unwrap().to_string();
    let frames = forgeries();
    let mut sent = 0u64;
    let deadline = Instant::now() + RUN_LIMIT;
    // Until the attacked run's end: 20 rounds a second to every port.
    while attacked.wait(Duration::from_millis(50)).is_none() {
        assert!(Instant::now() < deadline, "attacked gcs up did not end");
        for p in &ports {
            for f in &frames {
                if attacker.send_to(f, ("127.0.0.1", *p)).is_ok() {
                    sent += 1;
                }
            }
        }
    }
    let attacked_status = attacked.wait(Duration::from_secs(1)).unwrap();
    let clean_status = clean.wait(RUN_LIMIT).expect("clean gcs up ends");
    stop.store(true, Ordering::Relaxed);
    let tool_frames = tool_frames.join().unwrap();
    assert!(attacked_status.success() && clean_status.success());

    let (c, a) = (
        rms_after_switch(&clean_out.join("formation.csv")),
        rms_after_switch(&attacked_out.join("formation.csv")),
    );
    println!(
        "{sent} forged frames to {} ports; error after the switch, clean {c:.4?} m, attacked {a:.4?} m",
        ports.len()
    );
    for (i, (c, a)) in c.iter().zip(&a).enumerate() {
        assert!(
            *a <= 1.5 * c,
            "follower {}: {a:.4} m attacked against {c:.4} m clean",
            i + 2
        );
    }
    // Refused and reported: the forged heartbeats are route conflicts named with the
    // attacker's address, the forward endpoint took nothing from it, the tool still got the
    // whole stream.
    let vehicles = read_json(&attacked_out.join("vehicles.json"));
    for id in ["2", "3"] {
        let conflicts = vehicles["vehicles"][id]["drops"]["route_conflict"]
            .as_u64()
            .unwrap();
        assert!(conflicts > 0, "sysid {id}: {}", vehicles["vehicles"][id]);
        assert_eq!(vehicles["vehicles"][id]["route_moves"], 0);
    }
    assert_eq!(vehicles["tools"]["relayed"], 0, "{}", vehicles["tools"]);
    let foreign: u64 = vehicles["transports"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["foreign"].as_u64().unwrap())
        .sum();
    assert!(foreign > 0, "{}", vehicles["transports"]);
    assert!(tool_frames > 1000, "the tool got {tool_frames} frames");
    let events = std::fs::read_to_string(attacked_out.join("events.log")).unwrap();
    let conflict = events
        .lines()
        .find(|l| l.contains("route sysid=2 CONFLICT"))
        .unwrap_or_else(|| panic!("no conflict event:\n{events}"));
    assert!(conflict.contains(&attacker_addr), "{conflict}");
    assert!(
        !events.contains("by an operator"),
        "a vehicle was stopped:\n{events}"
    );
    // The vehicles and the link emulator dropped what reached them unread.
    let link_log = std::fs::read_to_string(attacked_out.join("logs/link-emu.log")).unwrap();
    assert!(link_log.contains("a second address speaks"), "{link_log}");
}

#[test]
fn a_full_disk_stops_the_tlog_not_the_formation_and_every_vehicle_is_held_at_the_exit() {
    let dir = scratch("security-disk-full");
    let out = dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    // Every write to the tlog fails as on a full disk (ENOSPC); the other files are fine.
    std::os::unix::fs::symlink("/dev/full", out.join("telemetry.tlog")).unwrap();
    let config = paper_with_duration(&dir, 20.0);
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--quiet"])
        .arg(&config)
        .arg("--out")
        .arg(&out);
    let done = run_with_timeout(cmd, RUN_LIMIT);
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("telemetry.tlog") && stderr.contains("No space left on device"),
        "{stderr}"
    );
    let events = std::fs::read_to_string(out.join("events.log")).unwrap();
    assert!(
        events.contains("STOPPED telemetry.tlog"),
        "no event for the stopped tlog:\n{events}"
    );
    // The formation ran to the scenario's end and was measured.
    let rows = formation_rows(&out.join("formation.csv"));
    let last = rows.last().map_or(0.0, |r| r.0);
    assert!(last >= 19.9, "the formation stopped at t = {last}");
    let summary = read_json(&out.join("summary.json"));
    let rms = summary["predictors"]
        .as_object()
        .and_then(|m| m.values().next())
        .and_then(|p| p["formation_rms_after_switch"].as_f64())
        .unwrap_or_else(|| panic!("{summary}"));
    assert!(rms.is_finite() && rms < 0.1, "{summary}");
    // Every vehicle was put in HOLD at the exit, and said so.
    let vehicles = read_json(&out.join("vehicles.json"));
    assert_eq!(vehicles["stopped_files"].as_array().unwrap().len(), 1);
    for id in ["1", "2", "3"] {
        let exit = &vehicles["vehicles"][id]["command"]["exit"];
        assert_eq!(exit, "accepted", "sysid {id}: {}", vehicles["vehicles"][id]);
    }
}

#[test]
fn a_second_source_for_the_external_leader_holds_the_followers_and_is_named() {
    let dir = scratch("security-leader");
    // The paper's robots and offsets, 20 s, the leader external (positions from
    // GLOBAL_POSITION_INT), the kinematic predictor.
    let config = external_scenario(
        &dir,
        "external-leader-contested",
        20.0,
        5.0,
        "external = true\nposition = \"global\"",
    );
    let out = dir.join("out");
    let log = dir.join("gcs.log");
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--quiet", "--predictor", "kinematic"])
        .args(["--leader", "udpin:127.0.0.1:0"])
        .arg(&config)
        .arg("--out")
        .arg(&out);
    let mut gcs = Proc::spawn("gcs up --leader", cmd, &log);
    let ready = wait_for_line_in_file(&log, "READY leader=", Duration::from_secs(20));
    let port = port_of(&field(&ready, "leader"));
    let _genuine = foreign_leader(port, "0,1.5", 90.0, &dir, "genuine");
    wait_for_scenario_time(&out.join("formation.csv"), 3.0, RUN_LIMIT);
    // The impostor: the same system id, its circle 12 m east.
    let impostor = foreign_leader(port, "0,13.5", 90.0, &dir, "impostor");
    let status = gcs.wait(RUN_LIMIT).expect("gcs up ends");
    drop(impostor);
    let events = std::fs::read_to_string(out.join("events.log")).unwrap();
    assert!(status.success(), "{events}");
    let conflict = events
        .lines()
        .find(|l| l.contains("route sysid=1 CONFLICT"))
        .unwrap_or_else(|| panic!("no conflict event:\n{events}"));
    assert!(
        events.contains("leader stale"),
        "the followers were not held:\n{events}"
    );
    // Neither source led them while both spoke: no follower went east towards the impostor's
    // circle (12..15 m east); the genuine one's slots are within 3 m of the home.
    let text = std::fs::read_to_string(out.join("formation.csv")).unwrap();
    let east = formation_columns(&text, |h| {
        h.starts_with('f') && h.ends_with("_y") && !h.contains("target")
    });
    assert!(
        !east.is_empty() && east.iter().all(|(_, y)| y.len() == 2),
        "two followers' columns in every row: {:?}",
        east.first()
    );
    let farthest = east
        .iter()
        .flat_map(|(_, y)| y.iter().copied())
        .fold(f64::MIN, f64::max);
    let vehicles = read_json(&out.join("vehicles.json"));
    let conflicts = vehicles["vehicles"]["1"]["drops"]["route_conflict"]
        .as_u64()
        .unwrap();
    println!("{conflict}\n{conflicts} of the leader's frames refused; followers at most {farthest:.2} m east");
    assert!(conflicts > 50, "{}", vehicles["vehicles"]["1"]);
    assert!(
        farthest < 5.0,
        "a follower was dragged {farthest:.2} m east"
    );
}

#[test]
fn a_tool_cannot_make_the_fleet_flood_the_log() {
    use proto::dialect::{MavParamType, PARAM_SET_DATA};
    let dir = scratch("security-rates");
    let out = dir.join("out");
    let tool = UdpSocket::bind("127.0.0.1:0").unwrap();
    tool.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let forward = format!("udpout:{}", tool.local_addr().unwrap());
    let mut gcs = gcs_up(&out, &["--forward".into(), forward], &dir.join("gcs.log"));
    // Where the station's forward socket is: the source of what it sends the tool.
    let mut buf = [0u8; 2048];
    let (_, station) = tool.recv_from(&mut buf).expect("the forward stream");
    let drain = |secs: f64| {
        let mut buf = [0u8; 2048];
        let end = Instant::now() + Duration::from_secs_f64(secs);
        while Instant::now() < end {
            let _ = tool.recv_from(&mut buf);
        }
    };
    let tlog = out.join("telemetry.tlog");
    let size = || std::fs::metadata(&tlog).map(|m| m.len()).unwrap_or(0);
    wait_for_scenario_time(&out.join("formation.csv"), 3.0, RUN_LIMIT);
    let rate = |drain: &dyn Fn(f64)| {
        let (s0, t0) = (size(), Instant::now());
        drain(4.0);
        (size() - s0) as f64 / t0.elapsed().as_secs_f64()
    };
    let before = rate(&drain);
    // What the red team sent: every stream at 1 us, TELEM_RATE 1000, to every vehicle.
    let interval = |msgid: u32| {
        encode_v2(
            &MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                param1: msgid as f32,
                param2: 1.0,
                target_system: 0,
                target_component: 0,
                ..COMMAND_LONG_DATA::default()
            }),
            255,
            190,
            0,
        )
    };
    let mut frames: Vec<Vec<u8>> = [32u32, 30, 85, 250, 33, 24, 74]
        .iter()
        .map(|m| interval(*m))
        .collect();
    frames.push(encode_v2(
        &MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 1000.0,
            target_system: 0,
            target_component: 0,
            param_id: "TELEM_RATE".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
        255,
        190,
        0,
    ));
    for f in &frames {
        tool.send_to(f, station).unwrap();
    }
    drain(1.0);
    let after = rate(&drain);
    let status = gcs.wait(RUN_LIMIT).expect("gcs up ends");
    assert!(status.success());
    let vehicles = read_json(&out.join("vehicles.json"));
    println!(
        "tlog growth before {:.0} B/s, after the tool's 8 frames {:.0} B/s ({:.2}x); tools {}",
        before,
        after,
        after / before,
        vehicles["tools"]
    );
    assert!(
        vehicles["tools"]["relayed"].as_u64().unwrap() >= 8,
        "{}",
        vehicles["tools"]
    );
    assert!(after < 1.5 * before, "{before} -> {after} B/s");
}
