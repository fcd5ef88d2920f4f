//! A real ground-control tool that is not ours, MAVProxy (PyPI), on `gcs up --forward`: it sees
//! every vehicle, `param fetch` on one returns the parameter list, and its `mode` and `arm`
//! commands reach the vehicle (relayed by the ground station) and are acknowledged. MAVProxy
//! runs headless with its console on a pipe; every wait is bounded.

mod common;

use common::*;
use std::io::{BufRead, Write};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// MAVProxy with its stdin and stdout on pipes, its lines collected on a thread.
struct MavProxy {
    child: std::process::Child,
    lines: mpsc::Receiver<String>,
    seen: Vec<String>,
}

impl MavProxy {
    fn start(port: u16, dir: &std::path::Path) -> MavProxy {
        let python = python_with_peers();
        let mut child = Command::new(&python)
            .args(["-m", "MAVProxy.mavproxy", "--master"])
            .arg(format!("udpin:127.0.0.1:{port}"))
            // No state files, no GUI; the modules the test talks to. Without the ftp module,
            // `param fetch` uses the parameter protocol (PARAM_REQUEST_LIST).
            .args([
                "--no-state",
                "--default-modules",
                "link,param,mode,arm,cmdlong",
            ])
            .env("PYTHONUNBUFFERED", "1")
            .current_dir(dir)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("starting MAVProxy");
        let (tx, lines) = mpsc::channel();
        for out in [
            Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
            Box::new(child.stderr.take().unwrap()),
        ] {
            let tx = tx.clone();
            std::thread::spawn(move || {
                for line in std::io::BufReader::new(out).lines() {
                    let Ok(line) = line else { break };
                    if tx.send(line).is_err() {
                        break;
                    }
                }
            });
        }
        MavProxy {
            child,
            lines,
            seen: Vec::new(),
        }
    }

    fn send(&mut self, command: &str) {
        let stdin = self.child.stdin.as_mut().expect("stdin");
        writeln!(stdin, "{command}").expect("writing to MAVProxy");
        stdin.flush().unwrap();
    }

    /// Waits (at most `timeout`) for a line containing `needle`, returning it.
    fn wait_for(&mut self, needle: &str, timeout: Duration) -> String {
        if let Some(l) = self.seen.iter().find(|l| l.contains(needle)) {
            return l.clone();
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(l) => {
                    self.seen.push(l.clone());
                    if l.contains(needle) {
                        return l;
                    }
                }
                Err(_) => panic!(
                    "MAVProxy printed no line with {needle:?} within {timeout:?}; it printed:\n{}",
                    self.seen.join("\n")
                ),
            }
        }
    }

    /// Forgets the lines seen so far, so the next wait needs a new one.
    fn forget(&mut self) {
        while let Ok(l) = self.lines.try_recv() {
            self.seen.push(l);
        }
        self.seen.clear();
    }
}

impl Drop for MavProxy {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn mavproxy_through_forward_sees_every_vehicle_fetches_parameters_and_commands_one() {
    let dir = scratch("mavproxy");
    let out = dir.join("out");
    let config = paper_with_duration(&dir, 60.0);
    // A free port for MAVProxy to listen on (its `udpin`), found by binding port 0.
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut mav = MavProxy::start(port, &dir);
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--quiet", "--forward"])
        .arg(format!("udpout:127.0.0.1:{port}"))
        .arg(&config)
        .arg("--out")
        .arg(&out);
    let mut gcs = Proc::spawn("gcs up", cmd, &dir.join("gcs.log"));
    let t = Duration::from_secs(30);
    for id in 1..=3 {
        mav.wait_for(&format!("Detected vehicle {id}:1"), t);
    }
    // The station armed the fleet by itself before the tool says anything.
    let events = || std::fs::read_to_string(out.join("events.log")).unwrap_or_default();
    let start = Instant::now();
    while !(1..=3).all(|id| events().contains(&format!("command sysid={id} armed in FORMATION"))) {
        assert!(
            start.elapsed() < t,
            "the fleet was not armed:\n{}",
            events()
        );
        std::thread::sleep(Duration::from_millis(100));
    }

    mav.send("vehicle 2");
    mav.wait_for("Set vehicle 2", t);
    mav.send("param fetch");
    let got = mav.wait_for("Received ", t);
    let count: u32 = got
        .split_whitespace()
        .nth(1)
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count in {got:?}"));
    assert!(count >= 11, "only {count} parameters: {got}");
    mav.send("param show STA_K1_1");
    mav.wait_for("STA_K1_1", t);

    mav.forget();
    mav.send("mode HOLD");
    mav.wait_for("Got COMMAND_ACK: DO_SET_MODE: ACCEPTED", t);
    // The vehicle itself went to HOLD, and the station reports the operator, not undoing it.
    let start = Instant::now();
    while !events().contains("command sysid=2 changed by an operator to hold") {
        assert!(start.elapsed() < t, "vehicle 2 not in HOLD:\n{}", events());
        std::thread::sleep(Duration::from_millis(100));
    }
    mav.forget();
    mav.send("arm throttle");
    mav.wait_for("Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", t);
    mav.send("mode GUIDED");
    mav.wait_for("Got COMMAND_ACK: DO_SET_MODE: ACCEPTED", t);

    gcs.signal(libc::SIGTERM);
    gcs.wait_ok(t, &dir.join("gcs.log"));
    let vehicles = read_json(&out.join("vehicles.json"));
    let tools = &vehicles["tools"];
    assert!(
        tools["relayed_by_message"]["COMMAND_LONG"].as_u64() >= Some(3)
            && tools["relayed_by_message"]["PARAM_REQUEST_LIST"].as_u64() >= Some(1)
            && tools["relayed_by_target"]["2"].as_u64() >= Some(4),
        "{tools}"
    );
    // MAVProxy's heartbeats and stream requests went nowhere, counted.
    assert!(
        tools["not_relayed_by_msgid"]["0"].as_u64() > Some(0),
        "{tools}"
    );
    assert!(
        events().contains("command sysid=2 back armed in FORMATION"),
        "{}",
        events()
    );
    drop(mav);
    let _ = std::fs::remove_dir_all(dir);
}
