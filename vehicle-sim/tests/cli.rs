//! `vehicle-sim` refuses bad input with a message that says what is wrong and what is allowed.

use std::process::{Command, Stdio};

fn run(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_vehicle-sim"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("vehicle-sim runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs `vehicle-sim` with `args` and a `--connect` address, expecting it to refuse them
/// with a message saying each of `saying`; returns its stderr.
fn refused(args: &[&str], saying: &[&str]) -> String {
    let all: Vec<&str> = args
        .iter()
        .copied()
        .chain(["--connect", "udpout:127.0.0.1:9"])
        .collect();
    let (ok, err) = run(&all);
    assert!(!ok, "{args:?} accepted: {err}");
    for s in saying {
        assert!(err.contains(s), "{args:?}: no {s:?} in {err}");
    }
    err
}

/// A fresh scratch directory named `name` and this process's id.
fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Paper robot 1's vehicle file.
fn paper_file() -> vehicle_sim::VehicleFile {
    vehicle_sim::VehicleFile::from(&vehicle_sim::paper_robot(1).unwrap())
}

#[test]
fn an_unknown_controller_is_refused_with_the_allowed_ones() {
    refused(
        &["--controller", "twisting"],
        &["--controller", "sta, implicit-sta"],
    );
}

#[test]
fn a_bad_address_names_the_grammar() {
    let (ok, err) = run(&["--connect", "udp:127.0.0.1:5"]);
    assert!(!ok);
    assert!(
        err.contains("udpin:HOST:PORT") && err.contains("serial:PATH:BAUD"),
        "{err}"
    );
}

#[test]
fn without_a_file_only_the_paper_robots_exist() {
    refused(&["--system-id", "9"], &["system id 9", "--vehicle"]);
}

#[test]
fn a_bad_vehicle_file_names_file_and_field() {
    let dir = scratch("vehicle-cli");
    let good = paper_file().to_toml();
    for (name, text, needle) in [
        (
            "neg.toml",
            good.replacen("mass = 0.2", "mass = -0.2", 1),
            "plant.mass",
        ),
        (
            "unknown.toml",
            good.replacen("[plant]", "[plant]\nweight = 1.0", 1),
            "weight",
        ),
        (
            "home.toml",
            format!("home = [95.0, 0.0]\n{good}"),
            "field `home`: latitude 95",
        ),
    ] {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let path = path.to_str().unwrap();
        refused(&["--vehicle", path], &[path, needle]);
    }
    let missing = dir.join("missing.key");
    refused(
        &["--signing-key", missing.to_str().unwrap()],
        &["missing.key"],
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn the_broadcast_and_ground_station_ids_are_refused() {
    for (args, needle) in [
        (vec!["--system-id", "0"], "--system-id 0"),
        (vec!["--system-id", "255"], "ground station"),
        (
            vec!["--system-id", "7", "--gcs-system-id", "7"],
            "ground station",
        ),
    ] {
        let err = refused(&args, &[needle]);
        assert!(!err.contains("READY"), "{err}");
    }
}

#[test]
fn hold_after_below_coast_after_is_refused() {
    refused(
        &["--coast-after", "0.5", "--hold-after", "0.2"],
        &["--hold-after", "--coast-after"],
    );
}

#[test]
fn os_errors_are_printed_once() {
    for flag in ["--signing-key", "--vehicle"] {
        let err = refused(&[flag, "/nonexistent/x"], &["/nonexistent/x"]);
        assert_eq!(err.matches("os error 2").count(), 1, "{flag}: {err}");
    }
}

#[test]
fn a_vehicle_file_with_huge_values_or_wrong_lengths_is_refused() {
    let dir = scratch("vehicle-cli-huge");
    let good = paper_file().to_toml();
    for (name, from, to, needle) in [
        (
            "k1.toml",
            "k1 = [100.0, 100.0]",
            "k1 = [1e308, 100.0]",
            "gains.k1[0]",
        ),
        (
            "len.toml",
            "lambda = [1.0, 1.0]",
            "lambda = [1.0, 1.0, 1.0]",
            "exactly 2 numbers",
        ),
    ] {
        assert!(good.contains(from), "fixture: {from} in {good}");
        let path = dir.join(name);
        std::fs::write(&path, good.replacen(from, to, 1)).unwrap();
        refused(&["--vehicle", path.to_str().unwrap()], &[needle]);
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// A parent that stopped reading before the READY line closes the pipe's read end: the
/// vehicle still runs (heartbeats keep coming) and SIGTERM still stops it with status 0.
#[test]
fn a_closed_stdout_stops_nothing() {
    use std::time::{Duration, Instant};
    let sink = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    sink.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let port = sink.local_addr().unwrap().port();
    let mut child = Command::new(env!("CARGO_BIN_EXE_vehicle-sim"))
        .args(["--connect", &format!("udpout:127.0.0.1:{port}")])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("vehicle-sim runs");
    drop(child.stdout.take());
    // Frames for two seconds after it started: it did not stop at the READY line.
    let start = Instant::now();
    let mut buf = [0u8; 512];
    let mut late_frames = 0;
    while start.elapsed() < Duration::from_secs(10) && late_frames < 10 {
        if sink.recv(&mut buf).is_ok() && start.elapsed() > Duration::from_secs(2) {
            late_frames += 1;
        }
    }
    assert!(child.try_wait().unwrap().is_none(), "it exited");
    assert_eq!(late_frames, 10);
    let pid = child.id() as i32;
    assert!(Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status()
        .unwrap()
        .success());
    let deadline = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < deadline, "no exit on SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "{status}");
}

#[test]
fn an_operator_needs_an_id_of_its_own() {
    for id in ["0", "2"] {
        refused(
            &["--system-id", "2", "--operator", id],
            &[&format!("--operator {id}")],
        );
    }
}

#[test]
fn unknown_autopilots_and_bad_fault_flags_are_refused_with_what_is_allowed() {
    let cases: [(&[&str], &[&str]); 4] = [
        (
            &["--autopilot", "ardupilot"],
            &["--autopilot", "ardupilot-rover, px4"],
        ),
        (&["--refuse", "fly"], &["--refuse", "arm, mode"]),
        (&["--ack-only", "disarm"], &["--ack-only", "arm, mode"]),
        (
            &["--takeover", "8:5"],
            &["--takeover", "BACK must come after AT"],
        ),
    ];
    for (args, wanted) in cases {
        refused(args, wanted);
    }
}

#[test]
fn a_vehicle_file_names_its_autopilot() {
    let dir = scratch("vehicle-sim-autopilot");
    let file = paper_file();
    let good = dir.join("px4.toml");
    std::fs::write(&good, format!("autopilot = \"px4\"\n{}", file.to_toml())).unwrap();
    let read = vehicle_sim::VehicleFile::read(&good).unwrap();
    assert_eq!(read.autopilot, proto::autopilot::Autopilot::Px4);
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, format!("autopilot = \"apm\"\n{}", file.to_toml())).unwrap();
    let args = ["--vehicle", bad.to_str().unwrap(), "--system-id", "2"];
    refused(&args, &["bad.toml", "autopilot"]);
    let _ = std::fs::remove_dir_all(&dir);
}
