//! Fleets through the real binaries: a generated fleet under `gcs up` runs its followers in a
//! `vehicle-sim --host` process and holds the formation; a fleet beyond the system-id space
//! and bad sweep flags are refused with the file or flag and what is allowed.

mod common;

use common::{bin, root, run_with_timeout, scratch};
use std::process::Command;
use std::time::Duration;

/// The paper scenario's shared sections, `duration` long, with `fleet` for its followers.
fn fleet_scenario(dir: &std::path::Path, duration: f64, fleet: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(root().join("configs/paper.toml")).expect("paper.toml");
    let head = text.split("[[followers]]").next().unwrap();
    let path = dir.join("fleet.toml");
    std::fs::write(
        &path,
        head.replacen("duration = 30.0", &format!("duration = {duration:.1}"), 1)
            .replacen("switch = 15.0", "switch = 3.0", 1)
            .replacen("after_switch_from = 17.0", "after_switch_from = 4.0", 1)
            + fleet,
    )
    .unwrap();
    path
}

#[test]
fn a_generated_fleet_under_gcs_up_runs_hosted_and_holds_the_formation() {
    let dir = scratch("scale-up");
    let cfg = fleet_scenario(
        &dir,
        6.0,
        "[fleet]\ncount = 12\nspacing = 0.3\nshapes = [{ at = 0.0, shape = \"wedge\" }, { at = 3.0, shape = \"line\", spacing = 0.4, transition = 1.0 }]\n",
    );
    let out = dir.join("out");
    let mut cmd = Command::new(bin("gcs"));
    cmd.arg("up")
        .arg(&cfg)
        .args(["--quiet", "--json", "--out"])
        .arg(&out);
    let o = run_with_timeout(cmd, Duration::from_secs(90));
    let stderr = String::from_utf8_lossy(&o.stderr);
    // Exit 3 (overload on a loaded machine) still writes complete outputs.
    assert!(
        matches!(o.status.code(), Some(0) | Some(3)),
        "gcs up failed: {stderr}"
    );
    assert!(
        out.join("logs/vehicle-host-0.log").exists(),
        "followers ran in a hosting process"
    );
    assert!(
        !out.join("logs/vehicle-2.log").exists(),
        "no process of its own per follower"
    );
    assert!(stderr.contains("ground-station CPU"), "{stderr}");
    let events = std::fs::read_to_string(out.join("events.log")).unwrap();
    assert!(
        !events.contains(" lost "),
        "a vehicle was marked lost:\n{events}"
    );
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).expect("summary JSON");
    let after = summary["predictors"]["robust"]["formation_rms_after_switch"]
        .as_f64()
        .expect("a number");
    assert!(after < 0.1, "formation error after the switch {after}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_fleet_without_system_ids_is_refused_on_the_wire_only() {
    let dir = scratch("scale-ids");
    let cfg = fleet_scenario(
        &dir,
        0.5,
        "[fleet]\ncount = 300\nshapes = [{ at = 0.0, shape = \"grid\" }]\n",
    );
    for args in [vec!["up"], vec!["simulate", "--network"]] {
        let mut cmd = Command::new(bin("gcs"));
        cmd.args(&args).arg(&cfg);
        let o = run_with_timeout(cmd, Duration::from_secs(30));
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {e}");
        assert!(
            e.contains("fleet.toml")
                && e.contains("`fleet.count`")
                && e.contains("at most 253 followers"),
            "{args:?}: {e}"
        );
    }
    let mut cmd = Command::new(bin("gcs"));
    cmd.arg("simulate")
        .arg(&cfg)
        .args(["--predictor", "robust", "--out"])
        .arg(dir.join("sim"));
    let o = run_with_timeout(cmd, Duration::from_secs(60));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_sweep_flags_are_refused_by_name() {
    for (args, says) in [
        (vec!["--shard", "4/3"], "--shard"),
        (vec!["--shard", "0/3"], "1 <= K <= N"),
        (vec!["--delay", "0:2:0"], "--delay"),
        (vec!["--delay", ""], "no values"),
        (vec!["--k1", "nan"], "--k1"),
        (vec!["--delay", "0.0005"], "whole number"),
        (vec!["--threshold", "0"], "--threshold"),
        (vec!["--predictor", "magic"], "--predictor"),
    ] {
        let mut cmd = Command::new(bin("gcs"));
        cmd.arg("sweep")
            .args(&args)
            .args(["--out", "/nonexistent/never"]);
        let o = run_with_timeout(cmd, Duration::from_secs(30));
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {e}");
        assert!(e.contains(says), "{args:?}: {e}");
    }
}
