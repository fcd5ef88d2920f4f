//! `gcs` refuses bad command lines with a message that says what is allowed.

use std::process::{Command, Stdio};

fn run(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_gcs"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("gcs runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn run_refuses_vehicles_the_scenario_does_not_have() {
    let (ok, err) = run(&["run", "--vehicle", "7=udpin:127.0.0.1:0"]);
    assert!(!ok);
    assert!(
        err.contains("system id 7") && err.contains("[1, 2, 3]"),
        "{err}"
    );
}

#[test]
fn run_refuses_the_broadcast_id_and_bad_addresses() {
    let (ok, err) = run(&["run", "--vehicle", "0=udpin:127.0.0.1:0"]);
    assert!(!ok && err.contains("broadcast"), "{err}");
    let (ok, err) = run(&["run", "--vehicle", "2=udp:1.2.3.4"]);
    assert!(!ok && err.contains("udpout:HOST:PORT"), "{err}");
}

#[test]
fn a_rate_that_does_not_divide_the_delay_is_refused() {
    let (ok, err) = run(&["run", "--rate", "33", "--vehicle", "1=udpin:127.0.0.1:0"]);
    assert!(!ok);
    assert!(err.contains("whole number of setpoint periods"), "{err}");
}

#[test]
fn link_fault_flags_need_the_network_world_and_valid_values() {
    let (ok, err) = run(&["simulate", "--loss-down", "3"]);
    assert!(!ok && err.contains("need --network"), "{err}");
    let (ok, err) = run(&["simulate", "--network", "--loss-down", "300"]);
    assert!(
        !ok && err.contains("--loss-down") && err.contains("0..=100"),
        "{err}"
    );
}

#[test]
fn gcs_up_refuses_a_follower_link_table_it_cannot_emulate() {
    let dir = std::env::temp_dir().join(format!("formation-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let paper = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/paper.toml"
    ))
    .unwrap();
    let config = dir.join("own-link.toml");
    let text = paper.replacen(
        "initial = [-1.0, 1.0, 0.0, 0.0, 0.3]",
        "initial = [-1.0, 1.0, 0.0, 0.0, 0.3]\nlink = { loss-down = 5 }",
        1,
    );
    assert_ne!(text, paper);
    std::fs::write(&config, text).unwrap();
    let (ok, err) = run(&[
        "up",
        config.to_str().unwrap(),
        "--out",
        dir.join("out").to_str().unwrap(),
    ]);
    assert!(
        !ok && err.contains("followers[0] has a link table of its own"),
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
        let (ok, err) = run(&all);
        assert!(!ok, "{args:?}: {err}");
        assert!(!err.contains("READY"), "{args:?}: {err}");
    }
    let (_, err) = run(&["run", "--rate", "0", "--vehicle", "1=udpin:127.0.0.1:0"]);
    assert!(err.contains("--rate"), "{err}");
    let (_, err) = run(&[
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
        let (ok, err) = run(&args);
        assert!(!ok && err.contains("/nonexistent/"), "{args:?}: {err}");
        assert_eq!(err.matches("os error 2").count(), 1, "{args:?}: {err}");
    }
}
