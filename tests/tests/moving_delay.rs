//! A link delay that moves, in real time: `gcs up` with its link emulator stepping the
//! followers' downlink delay from 0.4 s to 0.8 s at 10 s, and the ground station measuring each
//! follower's delay (`link.delay = "measured"`). The formation after the switch stays within
//! 1.5x of the constant-0.4 s network-world run, and clear of the run whose horizon stays
//! fixed at 0.4 s. The network-world comparison of all three is `gcs/tests/moving_delay.rs`.

mod common;

use common::*;
use std::process::Command;
use std::time::Duration;

/// The predictor that predicts well over 0.8 s too (docs/control.md).
const PREDICTOR: &str = "robust-kinematic";

fn after_switch(stdout: &[u8], what: &str) -> f64 {
    let doc: serde_json::Value = serde_json::from_slice(stdout)
        .unwrap_or_else(|e| panic!("{what}: one JSON object expected ({e})"));
    doc["predictors"][PREDICTOR]["formation_rms_after_switch"]
        .as_f64()
        .unwrap_or_else(|| panic!("{what}: no formation_rms_after_switch in {doc}"))
}

fn gcs(args: &[&str], config: &str, out: &std::path::Path, what: &str) -> f64 {
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(args)
        .arg(root().join("configs").join(config))
        .args(["--json", "--predictor", PREDICTOR, "--out"])
        .arg(out);
    let o = run_with_timeout(cmd, Duration::from_secs(90));
    assert!(
        o.status.success(),
        "{what} failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    after_switch(&o.stdout, what)
}

#[test]
fn gcs_up_measures_a_delay_step_and_holds_the_formation() {
    let dir = scratch("moving-delay-up");
    let live = gcs(
        &["up", "--quiet"],
        "delay-step-measured.toml",
        &dir.join("up"),
        "gcs up (measured)",
    );
    let vehicles = read_json(&dir.join("up/vehicles.json"));
    for id in ["2", "3"] {
        let m = &vehicles["measured_delay"][id];
        let horizon = m["horizon"].as_f64().unwrap_or_else(|| panic!("{m}"));
        // The link's 0.8 s plus what the real sockets and the 20 ms tick add.
        assert!(
            (0.78..0.86).contains(&horizon),
            "follower {id}: measured horizon {horizon} s, link 0.8 s: {m}"
        );
    }
    let constant = gcs(
        &["simulate", "--network"],
        "paper.toml",
        &dir.join("constant"),
        "network world (constant 0.4 s)",
    );
    let fixed = gcs(
        &["simulate", "--network"],
        "delay-step-fixed.toml",
        &dir.join("fixed"),
        "network world (step, horizon fixed at 0.4 s)",
    );
    // Measured once: 0.016913 m live (gcs up), 0.013803 m constant, 0.073389 m fixed.
    assert!(
        live < 1.5 * constant,
        "live measured-horizon run {live} m vs constant-delay run {constant} m"
    );
    assert!(
        2.0 * live < fixed,
        "live measured-horizon run {live} m is not clear of the fixed horizon's {fixed} m"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
