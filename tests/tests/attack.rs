//! An attacker on the same machine (a pymavlink process) sends setpoints straight to a
//! follower's socket. With signing on, unsigned, wrongly signed, replayed and MAVLink 1
//! setpoints are all refused and counted one by one, and the formation does not move. Without
//! signing, setpoints from a system id other than the ground station's are refused too.

mod common;

use common::*;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

const DURATION: f64 = 20.0;
const COUNT: usize = 1000;

fn attack(port: u16, mode: &str, tlog: &Path) {
    let mut cmd = Command::new(python_with_pymavlink());
    cmd.arg(root().join("tests/tools/attacker.py"))
        .args([
            "127.0.0.1",
            &port.to_string(),
            "2",
            mode,
            &COUNT.to_string(),
        ])
        .arg(tlog);
    let out = run_with_timeout(cmd, Duration::from_secs(60));
    assert!(
        out.status.success(),
        "attacker {mode} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("attacker prints JSON");
    assert_eq!(report["sent"], COUNT, "{report}");
}

/// Runs the scenario, and the attack `modes` on follower 2's socket once the formation has
/// formed; returns follower 2's STATS and its worst formation error once formed.
fn run(name: &str, signing: bool, modes: &[&str]) -> (serde_json::Value, f64) {
    let dir = scratch(name);
    let config = paper_with_duration(&dir, DURATION);
    let key = dir.join("key.txt");
    std::fs::write(&key, "formation attack test\n").unwrap();
    let key_args: Vec<String> = if signing {
        vec!["--signing-key".into(), key.display().to_string()]
    } else {
        vec![]
    };
    let key_args: Vec<&str> = key_args.iter().map(String::as_str).collect();
    let (mut gcs, port) = gcs_run(&dir, &config, 10.0, &key_args);
    let gcs_addr = format!("udpout:127.0.0.1:{port}");
    let mut leader = vehicle(1, &gcs_addr, &dir, &key_args);
    // The attacker aims at the socket the victim speaks from.
    let delay = ["--delay-down", "0.4"];
    let (_emu2, b2) = link_emu(&gcs_addr, "udpin:127.0.0.1:0", &dir, "link-2", &delay);
    let (_emu3, b3) = link_emu(&gcs_addr, "udpin:127.0.0.1:0", &dir, "link-3", &delay);
    let mut cmd = Command::new(bin("vehicle-sim"));
    cmd.args([
        "--system-id",
        "2",
        "--connect",
        &format!("udpout:127.0.0.1:{}", port_of(&b2)),
    ])
    .args(&key_args);
    let mut victim = Proc::spawn("vehicle 2", cmd, &dir.join("vehicle-2.log"));
    let victim_port = port_of(&field(&victim.ready_line(Duration::from_secs(10)), "local"));
    let mut f3 = vehicle(
        3,
        &format!("udpout:127.0.0.1:{}", port_of(&b3)),
        &dir,
        &key_args,
    );

    // Attack once the formation has formed (t > 4 s) and the log holds signed setpoints.
    let csv = dir.join("out/formation.csv");
    wait_for_scenario_time(&csv, 4.0, Duration::from_secs(30));
    for mode in modes {
        attack(victim_port, mode, &dir.join("out/telemetry.tlog"));
    }
    let status = gcs
        .wait(Duration::from_secs(90))
        .expect("gcs run did not finish");
    assert!(
        status.success(),
        "{}",
        std::fs::read_to_string(dir.join("gcs.log")).unwrap()
    );
    let stats = victim.stop_for_stats();
    f3.stop_for_stats();
    leader.stop_for_stats();
    let worst = formation_rows(&csv)
        .iter()
        .filter(|(t, _)| *t >= 4.0 && !(15.0..17.5).contains(t))
        .map(|(_, e)| e[0])
        .fold(0.0, f64::max);
    let _ = std::fs::remove_dir_all(dir);
    (stats, worst)
}

#[test]
fn signed_vehicle_refuses_and_counts_every_forged_setpoint() {
    let (stats, worst) = run(
        "attack-signed",
        true,
        &["unsigned", "wrongkey", "replay", "mavlink1"],
    );
    let d = &stats["drops"];
    let count = COUNT as u64;
    assert_eq!(d["unsigned"], count, "{stats}");
    assert_eq!(d["bad_signature"], count, "{stats}");
    assert_eq!(d["replay"], count, "{stats}");
    assert_eq!(d["mavlink1"], count, "{stats}");
    assert_eq!(d["wrong_sender"], 0, "{stats}");
    // Undisturbed: as close to its slot as without any attack (fault matrix baseline 0.034 m).
    assert!(
        worst < 0.06,
        "the formation moved: follower 2 off by {worst} m; {stats}"
    );
}

#[test]
fn unsigned_vehicle_refuses_setpoints_from_another_system_id() {
    let (stats, worst) = run("attack-wrongid", false, &["wrongid"]);
    assert_eq!(stats["drops"]["wrong_sender"], COUNT as u64, "{stats}");
    assert!(
        worst < 0.06,
        "the formation moved: follower 2 off by {worst} m; {stats}"
    );
}
