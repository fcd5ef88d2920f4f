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
