//! What a standard tool sees of a real `vehicle-sim` process: pymavlink (not our MAVLink code)
//! listens on 127.0.0.1 with an ephemeral port and records every message. The map streams
//! arrive at their default rates on the millisecond grid, the contract's four at 50 Hz, and
//! GLOBAL_POSITION_INT puts the vehicle at its LOCAL_POSITION_NED about the `--home` given.
//! Every wait is bounded.

mod common;

use common::*;
use proto::rover::Home;
use std::collections::HashMap;
use std::process::Command;
use std::time::Duration;

/// Seconds of the vehicle's clock recorded.
const RECORD_S: u64 = 3;

/// Runs one vehicle against pymavlink and returns the listener's JSON report.
fn listen(home: Option<&str>, name: &str) -> serde_json::Value {
    let dir = scratch(name);
    let mut py = Command::new(python_with_peers());
    py.arg(root().join("tests/tools/listen_streams.py"))
        .arg(RECORD_S.to_string());
    let mut listener = Proc::spawn("listen_streams.py", py, &dir.join("listener.log"));
    let port = listener.line_with("PORT", Duration::from_secs(30));
    let port = port.trim_start_matches("PORT").trim();
    let mut cmd = Command::new(bin("vehicle-sim"));
    cmd.args(["--system-id", "2", "--connect"])
        .arg(format!("udpout:127.0.0.1:{port}"));
    if let Some(home) = home {
        cmd.arg(format!("--home={home}"));
    }
    let mut vehicle = Proc::spawn("vehicle-sim", cmd, &dir.join("vehicle.log"));
    vehicle.ready_line(Duration::from_secs(30));
    let report = listener.line_with("{", Duration::from_secs(RECORD_S + 30));
    vehicle.stop_for_stats();
    serde_json::from_str(&report).expect("the listener prints JSON")
}

fn times(report: &serde_json::Value) -> HashMap<String, Vec<u64>> {
    serde_json::from_value(report["times"].clone()).expect("times per message type")
}

#[test]
fn pymavlink_sees_the_streams_at_their_rates_on_the_grid() {
    let report = listen(None, "streams-rates");
    let times = times(&report);
    assert!(!times.contains_key("BAD_DATA"), "pymavlink refused frames");
    // (message, interval [ms]): every message on its grid, and as many as the recorded span
    // of the vehicle's clock holds.
    for (name, every) in [
        ("LOCAL_POSITION_NED", 20),
        ("ATTITUDE", 20),
        ("POSITION_TARGET_LOCAL_NED", 20),
        ("DEBUG_VECT", 20),
        ("GLOBAL_POSITION_INT", 100),
        ("GPS_RAW_INT", 200),
    ] {
        let t = times
            .get(name)
            .unwrap_or_else(|| panic!("no {name} in {:?}", times.keys()));
        assert!(
            t.iter().all(|ms| ms % every == 0),
            "{name} off its grid: {t:?}"
        );
        let span = t.last().unwrap() - t.first().unwrap();
        assert_eq!(
            t.len() as u64,
            span / every + 1,
            "{name}: one every {every} ms, none missing, none twice"
        );
        assert!(
            span + every > RECORD_S * 1000 - every,
            "{name}: only {span} ms recorded"
        );
    }
    // VFR_HUD and SYS_STATUS carry no time: as many as the span of the contract's clock
    // holds, from its first sample (t = 0, when every stream is due) to its last.
    let span = times["LOCAL_POSITION_NED"].last().unwrap() - times["LOCAL_POSITION_NED"][0];
    for (name, every) in [("VFR_HUD", 250), ("SYS_STATUS", 1000)] {
        let n = report["counts"][name].as_u64().unwrap_or(0);
        assert_eq!(
            n,
            span / every + 1,
            "{name}: one every {every} ms over {span} ms"
        );
    }
    assert!(
        !times.contains_key("HOME_POSITION"),
        "HOME_POSITION is on request"
    );
    assert!(
        !times.contains_key("AUTOPILOT_VERSION"),
        "AUTOPILOT_VERSION is on request"
    );

    // On the map where the local position says, about the default (SITL) home.
    let [gpi, local] = [&report["pair"][0], &report["pair"][1]];
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k}: {v}"));
    let (lat, lon) = Home::SITL.to_geodetic(f(local, "x"), f(local, "y"));
    assert!((f(gpi, "lat") - lat * 1e7).abs() <= 1.0, "{gpi} vs {local}");
    assert!((f(gpi, "lon") - lon * 1e7).abs() <= 1.0, "{gpi} vs {local}");
    assert_eq!((f(gpi, "alt"), f(gpi, "relative_alt")), (584_000.0, 0.0));
    // The paper's follower 2 holds at (-1, 1), heading about 0.3 rad (17 degrees).
    assert!(f(gpi, "lat") < -353_632_610.0 && f(gpi, "lon") > 1_491_652_300.0);
    let yaw_cdeg = f(&report["pair"][2], "yaw").to_degrees().rem_euclid(360.0) * 100.0;
    assert!(
        (f(gpi, "hdg") - yaw_cdeg).abs() <= 1.0,
        "hdg {gpi} vs yaw {yaw_cdeg}"
    );
    assert!(
        (1500.0..2000.0).contains(&yaw_cdeg),
        "heading {yaw_cdeg} cdeg"
    );
    let gps = &report["last"]["GPS_RAW_INT"];
    assert_eq!(
        (f(gps, "fix_type"), f(gps, "satellites_visible")),
        (3.0, 10.0)
    );
    let hud = f(&report["last"]["VFR_HUD"], "heading");
    assert!(
        (hud * 100.0 - yaw_cdeg).abs() <= 100.0,
        "VFR_HUD heading {hud}"
    );
}

#[test]
fn the_home_flag_moves_the_vehicle_on_the_map() {
    let report = listen(Some("47.397742,8.545594,488"), "streams-home");
    let [gpi, local] = [&report["pair"][0], &report["pair"][1]];
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k}: {v}"));
    let home = Home::new(47.397742, 8.545594, 488.0).unwrap();
    let (lat, lon) = home.to_geodetic(f(local, "x"), f(local, "y"));
    assert!((f(gpi, "lat") - lat * 1e7).abs() <= 1.0, "{gpi} vs {local}");
    assert!((f(gpi, "lon") - lon * 1e7).abs() <= 1.0, "{gpi} vs {local}");
    assert_eq!(f(gpi, "alt"), 488_000.0);

    // A bad home is refused with a message that says why, before anything runs.
    for (bad, says) in [
        ("91,0", "latitude 91"),
        ("0,200", "longitude 200"),
        ("0,0,nan", "altitude NaN"),
        ("1;2", "LAT,LON"),
    ] {
        let mut cmd = Command::new(bin("vehicle-sim"));
        cmd.args(["--connect", "udpout:127.0.0.1:9"])
            .arg(format!("--home={bad}"));
        let out = run_with_timeout(cmd, Duration::from_secs(30));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "--home {bad} was taken");
        assert!(
            err.contains("--home") && err.contains(says),
            "--home {bad}: {err}"
        );
    }
}
