//! The ground station's safety checks over the whole message path, on virtual time
//! (`gcs simulate --network`: the real driver, vehicle nodes and link faults core, exchanging
//! MAVLink frames; deterministic): two followers driven at each other are held by the hard
//! separation limit before they meet, and released when their slots lead them apart; a
//! fence that cuts the formation's path keeps every setpoint in the telemetry log inside its
//! allowed region, and a vehicle outside it is held. The hard limit once more in real time
//! (`gcs up`, about 21 s).

mod common;

use common::*;
use proto::tlog::TlogReader;
use proto::MavMessage;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// A 20 s scenario on virtual time, with its outputs.
const RUN_LIMIT: Duration = Duration::from_secs(60);

/// The paper scenario's head (robots, controller, 0.4 s delay, the leader on its circle) for
/// `duration` seconds, with `extra` tables, and `followers`.
fn scenario(dir: &Path, duration: f64, extra: &str, followers: &str) -> PathBuf {
    let text = std::fs::read_to_string(root().join("configs/paper.toml")).expect("paper.toml");
    let head = text.split("[[followers]]").next().unwrap().replacen(
        "duration = 30.0",
        &format!("duration = {duration:.1}"),
        1,
    );
    let path = dir.join("scenario.toml");
    std::fs::write(&path, format!("{head}{extra}\n{followers}")).unwrap();
    path
}

/// Follower `id` starting at its first offset (about the leader's start at the origin)
/// with offsets `formation`.
fn follower(id: u8, start: [f64; 2], formation: &str) -> String {
    format!(
        "[[followers]]\nsystem_id = {id}\ninitial = [{}, {}, 0.0, 0.0, 0.0]\n\
         disturbance = {{ kind = \"paper\", index = {} }}\nformation = {formation}\n\n",
        start[0],
        start[1],
        1 + (id as usize) % 2
    )
}

/// Runs `gcs simulate --network` of `config` into `out`; its summary (robust predictor) and
/// its event log.
fn run(config: &Path, out: &Path) -> (serde_json::Value, String) {
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["simulate", "--network", "--json", "--predictor", "robust"])
        .arg(config)
        .arg("--out")
        .arg(out);
    let o = run_with_timeout(cmd, RUN_LIMIT);
    assert!(
        o.status.success(),
        "gcs simulate --network failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let doc: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    let events = std::fs::read_to_string(out.join("events.log")).expect("events.log");
    (doc["predictors"]["robust"].clone(), events)
}

fn smallest(summary: &serde_json::Value) -> f64 {
    summary["separation"]["min"]
        .as_f64()
        .unwrap_or_else(|| panic!("no separation in {summary}"))
}

/// The two followers swap sides over 12 s from t = 5 s: their slots meet at t = 11 s.
fn swapping() -> String {
    follower(
        2,
        [-0.8, 0.6],
        "[{ at = 0.0, offset = [-0.8, 0.6] }, { at = 5.0, offset = [-0.8, -0.6], transition = 12.0 }]",
    ) + &follower(
        3,
        [-0.8, -0.6],
        "[{ at = 0.0, offset = [-0.8, -0.6] }, { at = 5.0, offset = [-0.8, 0.6], transition = 12.0 }]",
    )
}

const SAFETY: &str = "[safety]\nmin_separation = 0.5\nhard_separation = 0.3\n";

#[test]
fn two_followers_driven_at_each_other_are_held_before_they_meet() {
    let dir = scratch("safety-swap");
    let (bare, safe) = (dir.join("bare"), dir.join("safe"));
    std::fs::create_dir_all(&bare).unwrap();
    std::fs::create_dir_all(&safe).unwrap();
    let without = scenario(&bare, 20.0, "", &swapping());
    let with = scenario(&safe, 20.0, SAFETY, &swapping());
    let other = std::thread::spawn(move || run(&without, &bare.join("out")));
    let (summary, events) = run(&with, &safe.join("out"));
    let (bare_summary, _) = other.join().unwrap();
    // Without the limit they meet (measured: 0.0014 m at t = 11.0 s).
    let met = smallest(&bare_summary);
    assert!(met < 0.02, "without [safety]: {bare_summary}");
    // With it: warned at 0.5 m, both held below 0.3 m. The HOLD reaches them with the
    // setpoints already in flight, 0.4 s later; their slots close at up to 2 x 1.875 x 1.2 m
    // / 12 s = 0.375 m/s, so they stop about 0.3 - 0.4 x 0.375 = 0.15 m apart (measured
    // 0.148 m at t = 10.62 s).
    let kept = smallest(&summary);
    assert!(kept > 0.1, "with [safety]: {summary}");
    assert_eq!(summary["separation"]["sysids"], serde_json::json!([2, 3]));
    assert!(
        events.contains("separation WARNING sysid=2 and sysid=3"),
        "{events}"
    );
    assert!(
        events.contains("separation HOLD sysid=2 and sysid=3"),
        "{events}"
    );
    for id in [2, 3] {
        assert!(
            events.contains(&format!(
                "command sysid={id} held (separation): commanded HOLD"
            )),
            "{events}"
        );
    }
    // They would have to pass each other: never released.
    assert!(!events.contains("separation release"), "{events}");
    assert_eq!(summary["safety"]["separation_holds"], 1);
    // No setpoint reaches a held follower's log after its hold (the ground station's frames
    // are logged as sent).
    let held_at = events
        .lines()
        .find(|l| l.contains("separation HOLD"))
        .and_then(|l| l.split_whitespace().next())
        .and_then(|t| t.parse::<f64>().ok())
        .expect("hold time");
    let late = setpoints(&safe.join("out/telemetry.tlog"))
        .into_iter()
        .filter(|s| (s.0 == 2 || s.0 == 3) && s.1 > held_at + 1e-6)
        .count();
    assert_eq!(late, 0, "setpoints to held followers after {held_at}");
}

#[test]
fn a_held_pair_goes_on_when_its_slots_lead_it_apart() {
    let dir = scratch("safety-release");
    // The slots close to 0.2 m apart by t = 9 s and open again from t = 10 s.
    let followers = follower(
        2,
        [-0.8, 0.6],
        "[{ at = 0.0, offset = [-0.8, 0.6] }, { at = 5.0, offset = [-0.8, 0.1], transition = 4.0 }, { at = 10.0, offset = [-0.8, 0.6], transition = 4.0 }]",
    ) + &follower(
        3,
        [-0.8, -0.6],
        "[{ at = 0.0, offset = [-0.8, -0.6] }, { at = 5.0, offset = [-0.8, -0.1], transition = 4.0 }, { at = 10.0, offset = [-0.8, -0.6], transition = 4.0 }]",
    );
    let config = scenario(&dir, 20.0, SAFETY, &followers);
    let (summary, events) = run(&config, &dir.join("out"));
    assert!(
        events.contains("separation HOLD sysid=2 and sysid=3"),
        "{events}"
    );
    assert!(
        events.contains("separation release sysid=2 and sysid=3"),
        "{events}"
    );
    for id in [2, 3] {
        assert!(
            events.contains(&format!(
                "command sysid={id} released (separation): commanded back into its mode"
            )),
            "{id} not commanded back:\n{events}"
        );
    }
    // Held once, released once: no hold and release every tick while the pair opens.
    assert_eq!(summary["safety"]["separation_holds"], 1, "{events}");
    assert_eq!(events.matches("separation release").count(), 1, "{events}");
    assert!(smallest(&summary) > 0.1, "{summary}");
    // Back in formation by the end: the last row's formation errors.
    let rows = formation_rows(&dir.join("out/formation.csv"));
    let (t, last) = rows.last().expect("rows");
    assert!(
        *t > 19.0 && last.iter().all(|e| *e < 0.1),
        "t {t}: {last:?}"
    );
}

/// The network world's virtual wall clock at its time 0 (`gcs::netsim::EPOCH_UNIX_MICROS`):
/// its tlog's timestamps are this plus the virtual time, the ground station's clock.
const EPOCH_UNIX_MICROS: u64 = 1_767_225_600_000_000;

/// Every SET_POSITION_TARGET_LOCAL_NED the ground station (255) logged: (target system,
/// station time [s], x, y).
fn setpoints(tlog: &Path) -> Vec<(u8, f64, f64, f64)> {
    let mut out = Vec::new();
    for rec in TlogReader::open(tlog).expect("tlog") {
        let rec = rec.expect("tlog record");
        if rec.frame.sysid() != 255 {
            continue;
        }
        if let Ok(MavMessage::SET_POSITION_TARGET_LOCAL_NED(d)) = rec.frame.decode() {
            out.push((
                d.target_system,
                (rec.unix_micros - EPOCH_UNIX_MICROS) as f64 * 1e-6,
                f64::from(d.x),
                f64::from(d.y),
            ));
        }
    }
    out
}

/// The fence: x north in [-3, 0.5], y east in [-3, 3], margin 0.2 m. The leader's circle
/// (centre (0, 1), radius 1) and the formation about it reach x = 1: the fence cuts them.
const FENCE: &str =
    "[fence]\npolygon = [[-3.0, -3.0], [0.5, -3.0], [0.5, 3.0], [-3.0, 3.0]]\nmargin = 0.2\n";

/// In the fence's allowed region: inside, at least the margin (less the fence's 1 mm of
/// rounding, and the f32 of the wire) from every edge.
fn allowed(x: f64, y: f64) -> bool {
    let slack = 1e-3 + 1e-6;
    (-2.8 - slack..=0.3 + slack).contains(&x) && (-2.8 - slack..=2.8 + slack).contains(&y)
}

#[test]
fn a_fence_that_cuts_the_path_keeps_every_setpoint_inside_and_holds_a_vehicle_outside() {
    let dir = scratch("safety-fence");
    let (bare, fenced) = (dir.join("bare"), dir.join("fenced"));
    std::fs::create_dir_all(&bare).unwrap();
    std::fs::create_dir_all(&fenced).unwrap();
    // Follower 3 starts outside the polygon, at x = 1.5.
    let followers = follower(
        2,
        [-0.5, 0.5],
        "[{ at = 0.0, offset = [-0.5, 0.5] }, { at = 10.0, offset = [0.0, 0.6] }]",
    ) + &follower(
        3,
        [1.5, -0.5],
        "[{ at = 0.0, offset = [-0.5, -0.5] }, { at = 10.0, offset = [0.0, -0.6] }]",
    );
    let without = scenario(&bare, 20.0, "", &followers);
    let with = scenario(&fenced, 20.0, FENCE, &followers);
    let other = std::thread::spawn(move || run(&without, &bare.join("out")));
    let (summary, events) = run(&with, &fenced.join("out"));
    let (bare_summary, _) = other.join().unwrap();
    // Without the fence the leader's and followers' setpoints go beyond it.
    let outside = setpoints(&dir.join("bare/out/telemetry.tlog"))
        .into_iter()
        .filter(|s| !allowed(s.2, s.3))
        .count();
    assert!(
        outside > 100,
        "only {outside} setpoints beyond x = 0.3: {bare_summary}"
    );
    // With it, none: every setpoint in the log is in the allowed region.
    let sent = setpoints(&fenced.join("out/telemetry.tlog"));
    assert!(sent.len() > 1000, "only {} setpoints", sent.len());
    let bad: Vec<_> = sent.iter().filter(|s| !allowed(s.2, s.3)).collect();
    assert!(
        bad.is_empty(),
        "{} setpoints outside, e.g. {:?}",
        bad.len(),
        bad.first()
    );
    // The clamps are counted and logged, the leader's among them.
    assert!(
        summary["safety"]["fence_clamps"].as_u64().unwrap() > 100,
        "{summary}"
    );
    assert!(events.contains("fence sysid=1 target"), "{events}");
    // Follower 3, outside, is held from the start and never sent a setpoint.
    assert!(events.contains("fence sysid=3 OUTSIDE"), "{events}");
    assert!(
        events.contains("command sysid=3 held (fence): commanded HOLD"),
        "{events}"
    );
    assert_eq!(summary["safety"]["fence_holds"], 1, "{summary}");
    assert_eq!(sent.iter().filter(|s| s.0 == 3).count(), 0);
    assert!(sent.iter().any(|s| s.0 == 2));
}

#[test]
fn in_real_time_the_hard_limit_holds_the_pair_as_on_virtual_time() {
    // The same swap under `gcs up`: real processes, real UDP, the link emulator's 0.4 s.
    let dir = scratch("safety-up");
    let config = scenario(&dir, 20.0, SAFETY, &swapping());
    let out = dir.join("out");
    let mut cmd = Command::new(bin("gcs"));
    cmd.arg("up")
        .arg(&config)
        .args(["--quiet", "--json", "--predictor", "robust", "--out"])
        .arg(&out);
    let o = run_with_timeout(cmd, Duration::from_secs(90));
    // Exit 3 (overload on a loaded machine) still writes complete outputs.
    assert!(
        matches!(o.status.code(), Some(0) | Some(3)),
        "gcs up failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let doc: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    let summary = &doc["predictors"]["robust"];
    let events = std::fs::read_to_string(out.join("events.log")).expect("events.log");
    assert!(
        events.contains("separation HOLD sysid=2 and sysid=3"),
        "{events}"
    );
    // Measured once: 0.1475 m at t = 10.62 s (0.148 m on virtual time).
    assert!(smallest(summary) > 0.1, "{summary}");
}
