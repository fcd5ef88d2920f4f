//! `gcs` refuses bad command lines with a message that says what is allowed.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// `gcs ARGS`, run to its end with no input.
fn gcs(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gcs"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("gcs runs")
}

/// The stderr of `gcs ARGS`, which must fail.
#[track_caller]
fn refused(args: &[&str]) -> String {
    let out = gcs(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !out.status.success(),
        "`gcs {}` succeeded: {err}",
        args.join(" ")
    );
    err
}

/// `configs/paper.toml` with its first `from` (which it must have) replaced by `to`, written
/// as `name` into `dir`.
fn paper_with(dir: &Path, name: &str, from: &str, to: &str) -> PathBuf {
    let paper = common::paper_text();
    assert!(paper.contains(from), "configs/paper.toml has no {from:?}");
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, paper.replacen(from, to, 1)).unwrap();
    path
}

#[test]
fn run_refuses_vehicles_the_scenario_does_not_have() {
    let err = refused(&["run", "--vehicle", "7=udpin:127.0.0.1:0"]);
    assert!(
        err.contains("system id 7") && err.contains("[1, 2, 3]"),
        "{err}"
    );
}

#[test]
fn run_refuses_the_broadcast_id_and_bad_addresses() {
    let err = refused(&["run", "--vehicle", "0=udpin:127.0.0.1:0"]);
    assert!(err.contains("broadcast"), "{err}");
    let err = refused(&["run", "--vehicle", "2=udp:1.2.3.4"]);
    assert!(err.contains("udpout:HOST:PORT"), "{err}");
}

#[test]
fn a_rate_that_does_not_divide_the_delay_is_refused() {
    let err = refused(&["run", "--rate", "33", "--vehicle", "1=udpin:127.0.0.1:0"]);
    assert!(err.contains("whole number of setpoint periods"), "{err}");
}

#[test]
fn link_fault_flags_need_the_network_world_and_valid_values() {
    let err = refused(&["simulate", "--loss-down", "3"]);
    assert!(err.contains("need --network"), "{err}");
    let err = refused(&["simulate", "--network", "--loss-down", "300"]);
    assert!(
        err.contains("--loss-down") && err.contains("0..=100"),
        "{err}"
    );
}

#[test]
fn gcs_up_refuses_a_follower_link_table_it_cannot_emulate() {
    let dir = common::scratch("cli", "own-link");
    let config = paper_with(
        &dir,
        "own-link.toml",
        "initial = [-1.0, 1.0, 0.0, 0.0, 0.3]",
        "initial = [-1.0, 1.0, 0.0, 0.0, 0.3]\nlink = { loss-down = 5 }",
    );
    let err = refused(&[
        "up",
        config.to_str().unwrap(),
        "--out",
        dir.join("out").to_str().unwrap(),
    ]);
    assert!(
        err.contains("followers[0] has a link table of its own"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn run_checks_its_options_before_it_prints_ready() {
    for args in [
        vec!["--rate", "0"],
        vec!["--system-id", "2"],
        vec!["--signing-key", "/nonexistent/k.key"],
    ] {
        let mut all = vec!["run", "--vehicle", "1=udpin:127.0.0.1:0"];
        all.extend(&args);
        let err = refused(&all);
        assert!(!err.contains("READY"), "{args:?}: {err}");
    }
    let err = refused(&["run", "--rate", "0", "--vehicle", "1=udpin:127.0.0.1:0"]);
    assert!(err.contains("--rate"), "{err}");
    let err = refused(&[
        "run",
        "--system-id",
        "2",
        "--vehicle",
        "1=udpin:127.0.0.1:0",
    ]);
    assert!(err.contains("--system-id 2"), "{err}");
}

#[test]
fn os_errors_are_printed_once() {
    for args in [
        vec!["simulate", "/nonexistent/s.toml"],
        vec![
            "simulate",
            "--network",
            "--signing-key",
            "/nonexistent/k.key",
        ],
        vec![
            "run",
            "--signing-key",
            "/nonexistent/k.key",
            "--vehicle",
            "1=udpin:127.0.0.1:0",
        ],
    ] {
        let err = refused(&args);
        assert!(err.contains("/nonexistent/"), "{args:?}: {err}");
        assert_eq!(err.matches("os error 2").count(), 1, "{args:?}: {err}");
    }
}

#[test]
fn a_gain_in_range_that_makes_the_formation_run_away_exits_4_and_says_why() {
    // k1 = 1e4 is within the allowed gains, and sends the paper's robots tens of metres off
    // on virtual time; on the message path each vehicle's runaway failsafe holds it instead.
    let dir = common::scratch("cli", "diverged");
    let config = paper_with(&dir, "k1.toml", "k1 = [100.0, 100.0]", "k1 = [1e4, 100.0]");
    // `gcs simulate` of it with `args`, into `dir/name`: it must exit 4. Its folder and stderr.
    let diverged = |name: &str, args: &[&str]| {
        let out = dir.join(name);
        let mut all = vec!["simulate", config.to_str().unwrap()];
        all.extend(args);
        all.extend(["--out", out.to_str().unwrap()]);
        let done = gcs(&all);
        let err = String::from_utf8_lossy(&done.stderr).into_owned();
        assert_eq!(done.status.code(), Some(4), "{err}");
        (out, err)
    };
    let (out, err) = diverged("virtual", &["--controller", "sta"]);
    assert!(
        err.contains("diverged") && err.contains("this scenario allows"),
        "{err}"
    );
    assert!(
        out.join("summary.json").exists(),
        "the files are written all the same"
    );
    let (out, err) = diverged("network", &["--network", "--predictor", "robust"]);
    assert!(err.contains("said: Diverged ("), "{err}");
    let events = common::events(&out);
    assert!(
        events.contains("text sysid=2 CRITICAL: Diverged ("),
        "{events}"
    );
    let vehicles: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("vehicles.json")).unwrap()).unwrap();
    assert!(vehicles["diverged"].is_string(), "{}", vehicles["diverged"]);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_unsigned_run_off_loopback_is_warned_about_at_start() {
    use std::io::{BufRead, BufReader};
    let dir = common::scratch("cli", "exposed");
    let mut child = Command::new(env!("CARGO_BIN_EXE_gcs"))
        .args([
            "run",
            "--vehicle",
            "1=udpin:0.0.0.0:0",
            "--vehicle",
            "2=udpin:127.0.0.1:0",
            "--vehicle",
            "3=udpin:127.0.0.1:0",
            "--out",
        ])
        .arg(&dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("gcs runs");
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    let mut seen = Vec::new();
    let warning = loop {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        match rx.recv_timeout(left) {
            Ok(l) if l.contains("WARNING: unsigned MAVLink off loopback") => break Some(l),
            Ok(l) => seen.push(l),
            Err(_) => break None,
        }
    };
    let _ = child.kill();
    let _ = child.wait();
    std::fs::remove_dir_all(&dir).ok();
    let warning = warning.unwrap_or_else(|| panic!("no warning: {seen:?}"));
    assert!(
        warning.contains("udpin:0.0.0.0:0") && !warning.contains("127.0.0.1"),
        "{warning}"
    );
}
