//! A leader that is not ours leads, in real time: `tests/peers/foreign_leader.py`, a pymavlink
//! process that publishes only HEARTBEAT (an ArduPilot rover in AUTO), GLOBAL_POSITION_INT and
//! ATTITUDE of a rover driving a circle, at 10 Hz with 0-50 ms send jitter and its own clock,
//! is followed by two vehicle-sim followers through a 0.4 s link (`gcs up --leader`: the link
//! emulator and the followers are spawned, nothing for the leader). The formation error is
//! computed from the tlog by `tests/peers/formation_from_tlog.py` (pymavlink, apart from the
//! ground station's own metrics) and must be within 1.5x of the same scenario with our own
//! leader driving the same circle, computed the same way; both with the kinematic predictor.
//! Two 25 s runs in real time: about a minute.
//!
//! Measured (debug build, this 2-core machine under load), pooled RMS over 8..25 s from the
//! tlogs, 4 runs: our own leader 0.0305-0.0308 m, the foreign leader 0.0293-0.0295 m, ratio
//! 0.95-0.97. Our own leader's result was bimodal (0.017 or 0.043 m) while its telemetry
//! reported one step of its controller's chattering turn rate (docs/protocol.md, the contract).

mod common;

use common::foreign::*;
use common::*;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

// Both leaders drive the foreign leader's circle ([`RADIUS`] at [`SPEED`] about the home):
// ours by the reference `kind = "circle"` with its default centre (0, R), from the home
// heading north.

/// Scenario length [s] and the start of the window the error is taken over (after the
/// followers have closed on the leader, wherever it was on its circle at t = 0).
const DURATION: f64 = 25.0;
const FROM: f64 = 8.0;

/// The scenario, the same for both runs but for the leader.
fn scenario(dir: &Path, name: &str, leader: &str) -> PathBuf {
    external_scenario(dir, name, DURATION, FROM, leader)
}

/// The formation error from the tlog, computed apart from the ground station.
fn tlog_formation(out: &Path, scenario: &Path) -> serde_json::Value {
    let mut cmd = Command::new(python_with_peers());
    cmd.arg(root().join("tests/peers/formation_from_tlog.py"))
        .arg(out.join("telemetry.tlog"))
        .arg(scenario)
        .args(["--from", &FROM.to_string(), "--to", &DURATION.to_string()]);
    let o = run_with_timeout(cmd, Duration::from_secs(120));
    assert!(
        o.status.success(),
        "formation_from_tlog.py: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("formation_from_tlog.py prints JSON")
}

/// The pooled RMS, after checking that both followers were measured over the whole window.
fn pooled(doc: &serde_json::Value, what: &str) -> f64 {
    let want = 0.8 * 50.0 * (DURATION - FROM);
    for id in ["2", "3"] {
        let f = &doc["followers"][id];
        let n = f["samples"].as_f64().unwrap_or(0.0);
        assert!(
            n >= want,
            "{what}: follower {id} has {n} samples, want >= {want}: {doc}"
        );
    }
    doc["pooled_rms"]
        .as_f64()
        .unwrap_or_else(|| panic!("{what}: no pooled_rms: {doc}"))
}

/// Waits for `gcs up` to finish (bounded) and checks it succeeded.
fn finished(gcs: &mut Proc, log: &Path, what: &str) {
    let status = gcs
        .wait(Duration::from_secs_f64(DURATION + 60.0))
        .unwrap_or_else(|| panic!("{what} did not finish"));
    assert!(
        status.success(),
        "{what} exited with {status}:\n{}",
        std::fs::read_to_string(log).unwrap_or_default()
    );
}

/// The `READY leader=...` line of a `gcs up --leader`, failing at once if it exited first.
fn leader_ready(gcs: &mut Proc, log: &Path) -> String {
    let start = std::time::Instant::now();
    while start.elapsed() < Duration::from_secs(20) {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if let Some(l) = text.lines().find(|l| l.starts_with("READY leader=")) {
            return l.to_string();
        }
        if let Some(status) = gcs.child.try_wait().expect("try_wait") {
            panic!("gcs up --leader exited with {status} before READY:\n{text}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("gcs up --leader printed no READY leader= line within 20 s");
}

#[test]
fn an_external_leader_needs_to_be_told_where_it_connects() {
    let dir = scratch("external-leader-flags");
    let ext = scenario(&dir, "foreign", "external = true");
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--quiet"])
        .arg(&ext)
        .arg("--out")
        .arg(dir.join("up"));
    let o = run_with_timeout(cmd, Duration::from_secs(30));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("external leader") && err.contains("--leader ADDRESS"),
        "{err}"
    );
    assert!(
        !dir.join("up/logs/link-emu.log").exists(),
        "nothing is spawned"
    );
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["run", "--quiet", "--wait", "0", "--config"])
        .arg(&ext)
        .args(["--vehicle", "2=udpin:127.0.0.1:0", "--out"])
        .arg(dir.join("run"));
    let o = run_with_timeout(cmd, Duration::from_secs(30));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("--leader ADDRESS (or --vehicle 1=ADDRESS)"),
        "{err}"
    );
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["run", "--quiet", "--wait", "0", "--config"])
        .arg(&ext)
        .args(["--vehicle", "1=udpin:127.0.0.1:0"])
        .args(["--leader", "udpin:127.0.0.1:0", "--out"])
        .arg(dir.join("run"));
    let o = run_with_timeout(cmd, Duration::from_secs(30));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("give one"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_leader_that_is_not_ours_leads_as_well_as_our_own() {
    let dir = scratch("external-leader");

    // Our own leader on the circle, spawned by gcs up as always.
    let own = scenario(
        &dir,
        "own-leader",
        &format!(r#"reference = {{ kind = "circle", radius = {RADIUS}, speed = {SPEED} }}"#),
    );
    let own_log = dir.join("gcs-own.log");
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--quiet", "--json", "--predictor", "kinematic"])
        .arg(&own)
        .arg("--out")
        .arg(dir.join("own"));
    let mut gcs = Proc::spawn("gcs up (own leader)", cmd, &own_log);
    finished(&mut gcs, &own_log, "gcs up (own leader)");
    let own_doc = tlog_formation(&dir.join("own"), &own);

    // The foreign leader: gcs up spawns the link emulator and the followers only, and says
    // where the leader is to connect.
    let ext = scenario(
        &dir,
        "foreign-leader",
        "external = true\nposition = \"global\"",
    );
    let ext_log = dir.join("gcs-ext.log");
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--quiet", "--json", "--predictor", "kinematic"])
        .args(["--leader", "udpin:127.0.0.1:0"])
        .arg(&ext)
        .arg("--out")
        .arg(dir.join("ext"));
    let mut gcs = Proc::spawn("gcs up (foreign leader)", cmd, &ext_log);
    let ready = leader_ready(&mut gcs, &ext_log);
    let port = port_of(&field(&ready, "leader"));
    let mut leader = foreign_leader(
        port,
        &format!("0,{RADIUS}"),
        DURATION + 60.0,
        &dir,
        "foreign-leader",
    );
    finished(&mut gcs, &ext_log, "gcs up (foreign leader)");
    let stats = leader.stop_for_stats();
    let ext_doc = tlog_formation(&dir.join("ext"), &ext);

    let (own_rms, ext_rms) = (
        pooled(&own_doc, "own leader"),
        pooled(&ext_doc, "foreign leader"),
    );
    eprintln!("own leader:     {own_doc}");
    eprintln!("foreign leader: {ext_doc}");
    eprintln!("foreign leader's own counters: {stats}");
    for run in ["own", "ext"] {
        let doc = read_json(&dir.join(run).join("summary.json"));
        let m = &doc["predictors"]["kinematic"]["formation_rms"];
        eprintln!("({run}: the ground station's own formation_rms over its window: {m} m)");
    }
    eprintln!(
        "formation rms from the tlogs over {FROM}..{DURATION} s: own leader {own_rms:.4} m, \
         foreign leader {ext_rms:.4} m, ratio {:.2}",
        ext_rms / own_rms
    );

    // The foreign leader was what it should be: 10 Hz, its samples arriving 0-50 ms old.
    let lead = &ext_doc["leader"];
    let rate = lead["rate_hz"].as_f64().expect("leader rate");
    assert!(
        (9.5..10.5).contains(&rate),
        "foreign leader at {rate} Hz: {lead}"
    );
    let p50 = lead["age_at_arrival_ms_p50"].as_f64().expect("ages");
    let max = lead["age_at_arrival_ms_max"].as_f64().expect("ages");
    assert!(
        (10.0..40.0).contains(&p50) && max < 100.0,
        "the leader's send jitter is not what was asked: {lead}"
    );
    // It got no setpoints and no commands but stream requests (and TIMESYNC, which any
    // MAVLink node may answer or ignore).
    for (msg, n) in ext_doc["to_leader"].as_object().expect("to_leader") {
        assert!(
            [
                "COMMAND_LONG:511",
                "COMMAND_LONG:512",
                "REQUEST_DATA_STREAM",
                "TIMESYNC"
            ]
            .contains(&msg.as_str()),
            "the ground station sent the foreign leader {n} {msg}: {ext_doc}"
        );
    }
    assert_eq!(stats["other_commands"], 0, "{stats}");

    assert!(
        ext_rms <= 1.5 * own_rms,
        "formation error with the foreign leader {ext_rms} m, with our own {own_rms} m"
    );
    // And in absolute terms: a tenth of the 0.5 m offsets.
    assert!(
        ext_rms < 0.05,
        "formation error with the foreign leader {ext_rms} m"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
