//! Mission files as the leader's path: the shipped `.waypoints` and `.plan` scenarios drive
//! our own leader through their waypoints (`gcs simulate`, and on the network world), the
//! waypoints read by another tool's reader (pymavlink's `mavwp` for the waypoints file, plain
//! JSON for the plan), and a bad mission file is refused before anything runs.

mod common;

use common::{bin, python_with_peers, read_json, root, run_with_timeout, scratch};
use proto::rover::Home;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(120);

/// The NAV_WAYPOINT items of a `QGC WPL 110` file as pymavlink reads it: (lat, lon).
fn waypoints_by_pymavlink(file: &Path) -> Vec<(f64, f64)> {
    let script = "import sys, json\nfrom pymavlink import mavwp\nw = mavwp.MAVWPLoader()\n\
                  w.load(sys.argv[1])\nprint(json.dumps([[p.x, p.y] for p in \
                  (w.wp(i) for i in range(w.count())) if p.command == 16 and p.seq > 0]))";
    let mut cmd = Command::new(python_with_peers());
    cmd.args(["-c", script]).arg(file);
    let o = run_with_timeout(cmd, Duration::from_secs(60));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Vec<[f64; 2]> = serde_json::from_slice(&o.stdout).unwrap();
    v.into_iter().map(|p| (p[0], p[1])).collect()
}

/// The NAV_WAYPOINT items of a `.plan`: (lat, lon).
fn waypoints_of_plan(file: &Path) -> Vec<(f64, f64)> {
    let doc = read_json(file);
    doc["mission"]["items"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|i| i["command"] == 16)
        .map(|i| {
            let p = i["params"].as_array().unwrap();
            (p[4].as_f64().unwrap(), p[5].as_f64().unwrap())
        })
        .collect()
}

/// The leader's positions of a trace CSV.
fn leader_track(trace: &Path) -> Vec<(f64, f64)> {
    let text = std::fs::read_to_string(trace).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let x = header.iter().position(|h| *h == "leader_x").unwrap();
    let y = header.iter().position(|h| *h == "leader_y").unwrap();
    lines
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|v| v.parse().unwrap()).collect();
            (f[x], f[y])
        })
        .collect()
}

/// How close the track comes to a point [m].
fn closest(track: &[(f64, f64)], p: (f64, f64)) -> f64 {
    track
        .iter()
        .map(|q| (q.0 - p.0).hypot(q.1 - p.1))
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn a_waypoints_file_and_a_plan_drive_our_leader_through_their_waypoints() {
    let home = Home::SITL;
    for (config, mission, waypoints) in [
        (
            "configs/mission-rectangle.toml",
            "configs/missions/rectangle.waypoints",
            waypoints_by_pymavlink(&root().join("configs/missions/rectangle.waypoints")),
        ),
        (
            "configs/mission-zigzag.toml",
            "configs/missions/zigzag.plan",
            waypoints_of_plan(&root().join("configs/missions/zigzag.plan")),
        ),
    ] {
        assert!(waypoints.len() >= 4, "{mission}: {waypoints:?}");
        let dir = scratch(&format!("mission-{}", waypoints.len()));
        // Run from another folder: the mission file is found next to the scenario file.
        let mut cmd = Command::new(bin("gcs"));
        cmd.current_dir(&dir)
            .args(["simulate", "--predictor", "kinematic", "--json", "--out"])
            .arg(dir.join("out"))
            .arg(root().join(config));
        let o = run_with_timeout(cmd, LIMIT);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let track = leader_track(&dir.join("out/trace_kinematic.csv"));
        let local: Vec<(f64, f64)> = waypoints
            .iter()
            .map(|&(lat, lon)| home.to_local(lat, lon))
            .collect();
        let misses: Vec<f64> = local.iter().map(|&p| closest(&track, p)).collect();
        let last = *track.last().unwrap();
        let end = *local.last().unwrap();
        let at_end = (last.0 - end.0).hypot(last.1 - end.1);
        eprintln!(
            "{mission}: the leader passes its {} waypoints at {misses:.3?} m, ends {at_end:.3} m \
             from the last",
            local.len()
        );
        assert!(misses.iter().all(|m| *m < 0.3), "{mission}: {misses:?}");
        assert!(at_end < 0.1, "{mission}: {at_end}");
        let doc: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let rms = doc["predictors"]["kinematic"]["formation_rms"]
            .as_f64()
            .unwrap();
        assert!(rms < 0.5, "{mission}: formation rms {rms}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn mission_scenarios_run_on_the_network_world() {
    for config in [
        "configs/mission-rectangle.toml",
        "configs/mission-zigzag.toml",
    ] {
        let dir = scratch("mission-net");
        let mut cmd = Command::new(bin("gcs"));
        cmd.args(["simulate", "--network", "--json", "--out"])
            .arg(dir.join("out"))
            .arg(root().join(config));
        let o = run_with_timeout(cmd, LIMIT);
        assert!(
            o.status.success(),
            "{config}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let doc: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let rms = doc["predictors"]["kinematic"]["formation_rms"]
            .as_f64()
            .unwrap();
        eprintln!("{config} on the network world: formation rms {rms:.4} m");
        assert!(rms < 0.5, "{config}: {rms}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn a_bad_mission_file_is_refused_naming_it_and_its_line_before_anything_runs() {
    let dir = scratch("mission-bad");
    let scenario = std::fs::read_to_string(root().join("configs/mission-rectangle.toml"))
        .unwrap()
        .replace("missions/rectangle.waypoints", "bad.waypoints");
    std::fs::write(dir.join("scenario.toml"), scenario).unwrap();
    let good =
        std::fs::read_to_string(root().join("configs/missions/rectangle.waypoints")).unwrap();
    let bad = good.replacen("-35.36315284", "-135.36315284", 1);
    assert_ne!(good, bad);
    std::fs::write(dir.join("bad.waypoints"), bad).unwrap();
    let out = dir.join("out");
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["simulate", "--out"])
        .arg(&out)
        .arg(dir.join("scenario.toml"));
    let o = run_with_timeout(cmd, LIMIT);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    let file = dir.join("bad.waypoints");
    assert!(
        err.contains(&format!("{}: field `line 4, lat`", file.display()))
            && err.contains("[-90, 90]")
            && err.contains("leader.reference.file"),
        "{err}"
    );
    assert!(!out.exists(), "nothing is written for a refused scenario");
    std::fs::remove_file(&file).unwrap();
    let o = run_with_timeout(
        {
            let mut c = Command::new(bin("gcs"));
            c.args(["simulate", "--out"])
                .arg(&out)
                .arg(dir.join("scenario.toml"));
            c
        },
        LIMIT,
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success()
            && err.contains("field `leader.reference.file`")
            && err.contains("cannot read the mission file"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_leader_that_answers_no_mission_upload_is_given_up_after_the_bounded_retries() {
    // The network world's foreign leader (an ArduPilot Rover heartbeat on a circle) speaks no
    // mission protocol: the count goes unanswered, is sent 5 times 1.5 s apart, the upload
    // is given up and the formation begins without it.
    let dir = scratch("mission-unanswered");
    let scenario = std::fs::read_to_string(root().join("configs/mission-zigzag.toml"))
        .unwrap()
        .replace(
            r#"reference = { kind = "mission", file = "missions/zigzag.plan", speed = 1.0 }"#,
            &format!(
                "external = true\nmission = {{ file = \"{}\", speed = 1.0 }}",
                root().join("configs/missions/zigzag.plan").display()
            ),
        );
    assert!(scenario.contains("external = true"));
    std::fs::write(dir.join("s.toml"), scenario).unwrap();
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["simulate", "--network", "--json", "--out"])
        .arg(dir.join("out"))
        .arg(dir.join("s.toml"));
    let o = run_with_timeout(cmd, LIMIT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let log = std::fs::read_to_string(dir.join("out/events.log")).unwrap();
    let at = |what: &str| -> f64 {
        log.lines()
            .find(|l| l.contains(what))
            .unwrap_or_else(|| panic!("no `{what}`:\n{log}"))
            .split_whitespace()
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    let started = at("mission sysid=1 mission upload: 6 items");
    let given_up = at("mission sysid=1 mission upload NO ANSWER after the count");
    assert!(log.contains("mission GIVEN UP"), "{log}");
    let begun = at("begin predictor=");
    eprintln!(
        "upload begun at {started:.3} s, given up at {given_up:.3} s, formation at {begun:.3} s"
    );
    assert!(
        (given_up - started - 7.5).abs() < 0.1,
        "{started} {given_up}"
    );
    assert!(begun >= given_up && begun < given_up + 1.0, "{begun}");
    let _ = std::fs::remove_dir_all(&dir);
}
