//! A client that is not ours: MAVSDK (PyPI `mavsdk`, MAVSDK's C++ MAVLink implementation
//! behind ctypes) against a real `vehicle-sim` process over UDP. The script
//! (`tests/tools/mavsdk_client.py`) does the talking; this test starts the vehicle, hands the
//! script the port, and checks its report and the vehicle's own counters.

mod common;

use common::{bin, field, port_of, python_with_peers, run_with_timeout, scratch, Proc};
use std::process::Command;
use std::time::Duration;

/// Every parameter, in index order (docs/protocol.md, "Parameters").
const PARAMS: [&str; 11] = [
    "STA_K1_1",
    "STA_K1_2",
    "STA_K2_1",
    "STA_K2_2",
    "STA_LAMBDA_1",
    "STA_LAMBDA_2",
    "NOM_MASS",
    "NOM_INERTIA",
    "FS_COAST",
    "FS_HOLD",
    "TELEM_RATE",
];

/// A home other than the default (ArduPilot SITL's), so the mapping about it is what is
/// tested: PX4 SITL's, in Zurich.
const HOME: &str = "47.397742,8.545594";

/// MAVSDK's own system id as a ground station (MAVSDK's default for
/// `ComponentType.GROUND_STATION`); the script reports it and the test checks it.
const MAVSDK_SYSTEM_ID: u8 = 245;

/// A vehicle away from the origin, heading 0.5 rad, pushed by a constant disturbance that
/// would move it if the brakes did not hold.
const VEHICLE: &str = r#"
lambda = [1.0, 1.0]
initial = [3.0, -2.0, 0.0, 0.0, 0.5]

[plant]
mass = 0.2
inertia = 6.89e-5
hand = 0.045

[nominal]
mass = 0.16
inertia = 1.2e-4
hand = 0.045

[gains]
k1 = [100.0, 100.0]
k2 = [100.0, 100.0]

[disturbance]
kind = "constant"
force = 0.01
torque = 1e-6
"#;

#[test]
fn mavsdk_discovers_maps_arms_and_tunes_a_vehicle() {
    let python = python_with_peers();
    let dir = scratch("mavsdk");
    let file = dir.join("vehicle.toml");
    std::fs::write(&file, VEHICLE).unwrap();
    let mut cmd = Command::new(bin("vehicle-sim"));
    cmd.args(["--system-id", "7", "--connect", "udpin:127.0.0.1:0"])
        .arg("--vehicle")
        .arg(&file)
        .args(["--operator", &MAVSDK_SYSTEM_ID.to_string()])
        .arg(format!("--home={HOME}"));
    let mut vehicle = Proc::spawn("vehicle 7", cmd, &dir.join("vehicle-7.log"));
    let ready = vehicle.ready_line(Duration::from_secs(10));
    let port = port_of(&field(&ready, "local"));

    let mut script = Command::new(python);
    script
        .arg(common::root().join("tests/tools/mavsdk_client.py"))
        .args(["--port", &port.to_string()])
        .arg(format!("--home={HOME}"))
        .args(["--names", &PARAMS.join(",")]);
    let out = run_with_timeout(script, Duration::from_secs(180));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "MAVSDK client failed:\n{stderr}");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("client report is not JSON ({e}):\n{stderr}"));

    assert_eq!(
        report["own_system_id"], MAVSDK_SYSTEM_ID,
        "MAVSDK's system id is not the operator id given to the vehicle"
    );
    assert_eq!(report["system_id"], 7);
    assert_eq!(report["autopilot"], true);
    let pos = &report["position"];
    let f = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
    assert!(f(&pos["error_m"]) < 0.1, "{pos}");
    let home_lat: f64 = HOME.split(',').next().unwrap().parse().unwrap();
    assert!(
        (f(&pos["lat"]) - home_lat).abs() < 1e-3,
        "not about the home given: {pos}"
    );
    assert!(
        (f(&pos["north"]) - 3.0).abs() < 1e-3 && (f(&pos["east"]) + 2.0).abs() < 1e-3,
        "local position {pos}"
    );
    let heading = f(&pos["heading_deg"]);
    assert!(
        (heading - 0.5f64.to_degrees()).abs() < 0.1,
        "heading {heading} deg, expected {}",
        0.5f64.to_degrees()
    );
    assert_eq!(report["moved_disarmed_at_boot_m"][0], 0.0);
    assert_eq!(report["moved_disarmed_m"][0], 0.0);
    let params = report["params"].as_object().expect("params");
    assert_eq!(params.len(), PARAMS.len());
    assert_eq!(report["sta_k1_1"]["read_back"], 150.0);
    assert_eq!(report["refused_set"]["value_after"], 150.0);

    // The vehicle's own account: arm and disarm accepted, the set taken, the refusal counted.
    let stats = vehicle.stop_for_stats();
    let n = |path: &[&str]| {
        path.iter()
            .fold(&stats, |v, k| &v[*k])
            .as_u64()
            .unwrap_or_else(|| panic!("no {path:?} in {stats}"))
    };
    assert!(n(&["commands", "accepted"]) >= 2, "{stats}");
    assert!(n(&["params", "sets"]) >= 1, "{stats}");
    assert!(n(&["params", "refused_range"]) >= 1, "{stats}");
    assert_eq!(n(&["drops", "wrong_sender"]), 0, "{stats}");
    assert_eq!(stats["status"], "disarmed");
}
