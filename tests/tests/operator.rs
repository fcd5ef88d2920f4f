//! The operator's controls of `gcs up` on a real terminal (a pseudo-terminal pair): the keys
//! shown on the status screen, `h` holds every vehicle (each stops within 0.5 s plus its link
//! delay, measured from the telemetry in the tlog), `r` resumes (the formation is back within
//! 1.5 times its settling time at the start), `q` quits cleanly and gives the terminal back;
//! each step an event in the log, on the screen and in the web view. Without a terminal the
//! same through SIGUSR1 / SIGUSR2.

mod common;

use common::*;
use proto::tlog::TlogReader;
use proto::MavMessage;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::os::fd::{FromRawFd, OwnedFd};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Below this every follower counts as formed [m] (the paper scenario: a few mm once formed,
/// 0.5-0.7 m off at the start).
const FORMED: f64 = 0.05;

/// Below this a vehicle counts as stopped [m/s] (the paper's vehicles move at about 0.2 m/s).
const STOPPED: f64 = 0.02;

/// The paper scenario's link delay to the followers [s] (none to the leader under `gcs up`).
const DELAY: f64 = 0.4;

/// A pseudo-terminal: the master end read on a thread into `screen`, written to by `key`.
struct Pty {
    master: std::fs::File,
    slave: OwnedFd,
    screen: Arc<Mutex<Vec<u8>>>,
}

impl Pty {
    fn open() -> Pty {
        let (mut master, mut slave) = (0, 0);
        // SAFETY: openpty writes two fds; no name buffer, default settings and size.
        let rc = unsafe {
            libc::openpty(
                &mut master,
                &mut slave,
                std::ptr::null_mut(),
                std::ptr::null(),
                std::ptr::null(),
            )
        };
        assert_eq!(rc, 0, "openpty failed");
        // SAFETY: both fds were just opened and are ours alone.
        let (master, slave) = unsafe {
            (
                std::fs::File::from_raw_fd(master),
                OwnedFd::from_raw_fd(slave),
            )
        };
        let screen = Arc::new(Mutex::new(Vec::new()));
        let mut reader = master.try_clone().unwrap();
        let into = screen.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 8192];
            // EIO once the last process holding the slave exits.
            while let Ok(n) = reader.read(&mut buf) {
                if n == 0 {
                    break;
                }
                into.lock().unwrap().extend_from_slice(&buf[..n]);
            }
        });
        Pty {
            master,
            slave,
            screen,
        }
    }

    fn stdio(&self) -> Stdio {
        Stdio::from(self.slave.try_clone().unwrap())
    }

    /// Types `bytes`, returning the wall-clock time [unix µs] just before.
    fn key(&mut self, bytes: &[u8]) -> u64 {
        let at = unix_micros();
        self.master.write_all(bytes).unwrap();
        at
    }

    fn text(&self) -> String {
        String::from_utf8_lossy(&self.screen.lock().unwrap()).into_owned()
    }

    /// Waits until the screen shows `what` (at most `timeout`).
    fn wait_for(&self, what: &str, timeout: Duration) {
        let start = Instant::now();
        while !self.text().contains(what) {
            assert!(
                start.elapsed() < timeout,
                "the screen never showed `{what}` within {timeout:?}:\n{}",
                tail(&self.text())
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The slave's local flags now (ECHO, ICANON: given back after the run).
    fn local_flags(&self) -> libc::tcflag_t {
        use std::os::fd::AsRawFd;
        // SAFETY: termios is plain data, the fd is ours.
        unsafe {
            let mut t: libc::termios = std::mem::zeroed();
            assert_eq!(libc::tcgetattr(self.slave.as_raw_fd(), &mut t), 0);
            t.c_lflag
        }
    }
}

fn tail(s: &str) -> String {
    s.chars()
        .rev()
        .take(3000)
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect()
}

fn unix_micros() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

/// Every vehicle's speed over time from LOCAL_POSITION_NED in `tlog`: (arrival [unix µs],
/// sysid, speed [m/s]).
fn speeds(tlog: &Path) -> Vec<(u64, u8, f64)> {
    let mut out = Vec::new();
    for r in TlogReader::open(tlog).unwrap() {
        let r = r.unwrap();
        if let Ok(MavMessage::LOCAL_POSITION_NED(p)) = r.frame.decode() {
            out.push((
                r.unix_micros,
                r.frame.sysid(),
                f64::from(p.vx).hypot(f64::from(p.vy)),
            ));
        }
    }
    out
}

/// How long after `from` [unix µs] vehicle `id` stopped for good (until `to`) [s]: the first
/// sample from which its speed stays below [`STOPPED`].
fn stopped_after(speeds: &[(u64, u8, f64)], id: u8, from: u64, to: u64) -> f64 {
    let window: Vec<_> = speeds
        .iter()
        .filter(|(t, s, _)| *s == id && *t >= from && *t < to)
        .collect();
    assert!(
        window.len() > 20,
        "sysid {id}: {} samples while held",
        window.len()
    );
    let at = match window.iter().rposition(|(_, _, v)| *v >= STOPPED) {
        None => window[0].0,
        Some(k) if k + 1 < window.len() => window[k + 1].0,
        Some(_) => panic!("sysid {id} still moving at the end of the hold"),
    };
    (at - from) as f64 * 1e-6
}

/// The first scenario time in `[from, to)` from which every follower stays formed until `to`.
fn formed_from(rows: &[(f64, Vec<f64>)], from: f64, to: f64) -> f64 {
    let window: Vec<_> = rows.iter().filter(|(t, _)| *t >= from && *t < to).collect();
    match window
        .iter()
        .rposition(|(_, e)| e.iter().any(|e| *e >= FORMED))
    {
        None => from,
        Some(k) if k + 1 < window.len() => window[k + 1].0,
        Some(_) => f64::INFINITY,
    }
}

/// The live view's snapshot as JSON.
fn snapshot(url: &str) -> serde_json::Value {
    let addr = url.trim_start_matches("http://").trim_end_matches('/');
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(
        s,
        "GET /api/snapshot HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut text = String::new();
    let _ = s.read_to_string(&mut text);
    let body = text.split("\r\n\r\n").nth(1).unwrap_or_default();
    serde_json::from_str(body).unwrap_or_else(|e| panic!("snapshot not JSON ({e}): {text}"))
}

#[test]
fn on_a_terminal_hold_all_stops_the_fleet_resume_forms_it_again_and_q_quits() {
    let dir = scratch("operator-pty");
    let config = paper_with_duration(&dir, 20.0);
    let out = dir.join("out");
    let mut pty = Pty::open();
    let before = pty.local_flags();
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--http", "127.0.0.1:0", "--out"])
        .arg(&out)
        .arg(&config)
        .stdin(pty.stdio())
        .stdout(pty.stdio())
        .stderr(pty.stdio());
    // As a shell starts it: in a session of its own whose controlling terminal is the pty,
    // in the foreground.
    // SAFETY: setsid and ioctl are async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        use std::os::unix::process::CommandExt;
        cmd.pre_exec(|| {
            if libc::setsid() < 0 || libc::ioctl(0, libc::TIOCSCTTY, 0) < 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut child = Reaped(cmd.spawn().expect("gcs up"));
    // The keys are on the screen, and the scenario runs.
    pty.wait_for("keys: h hold all", Duration::from_secs(60));
    pty.wait_for("VIEW url=", Duration::from_secs(5));
    let text = pty.text();
    let url = field(
        text.lines().find(|l| l.contains("VIEW url=")).unwrap(),
        "url",
    );
    let csv = out.join("formation.csv");
    wait_for_scenario_time(&csv, 6.0, Duration::from_secs(60));
    let hold_at = pty.key(b"h");
    pty.wait_for("PAUSED", Duration::from_secs(5));
    std::thread::sleep(Duration::from_secs(3));
    let snap = snapshot(&url);
    assert_eq!(snap["paused"], true, "{snap}");
    assert_eq!(
        snap["operator"][0]["action"]["action"], "hold_all",
        "{snap}"
    );
    let resume_at = pty.key(b"r");
    // Paused near t = 6 s: 5 s of scenario after the resume.
    let paused_t = formation_rows_if_any(&csv).last().unwrap().0;
    wait_for_scenario_time(&csv, paused_t + 5.0, Duration::from_secs(30));
    pty.key(b"q");
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.0.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "q did not end the run:\n{}",
            tail(&pty.text())
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(
        status.success(),
        "gcs up after q: {status}\n{}",
        tail(&pty.text())
    );
    // The terminal is given back as it was.
    assert_eq!(pty.local_flags(), before, "terminal modes not restored");

    // Every vehicle stopped within 0.5 s plus its link delay.
    let speeds = speeds(&out.join("telemetry.tlog"));
    for id in [1u8, 2, 3] {
        let link = if id == 1 { 0.0 } else { DELAY };
        let took = stopped_after(&speeds, id, hold_at, resume_at);
        eprintln!("sysid {id}: stopped {took:.3} s after the key (link {link} s)");
        assert!(took <= 0.5 + link, "sysid {id} took {took:.3} s to stop");
    }
    // The formation is back within 1.5 x its settling time at the start.
    let rows = formation_rows(&csv);
    let settle = formed_from(&rows, 0.0, paused_t);
    let again = formed_from(&rows, paused_t + 0.05, f64::INFINITY) - paused_t;
    eprintln!("formed {settle:.2} s after the start, {again:.2} s after the resume");
    assert!(
        settle.is_finite() && settle > 0.1,
        "settling at the start: {settle}"
    );
    assert!(
        again <= 1.5 * settle,
        "formed {again:.2} s after the resume (start {settle:.2} s)"
    );
    // Each step an event.
    let log = std::fs::read_to_string(out.join("events.log")).unwrap();
    for what in ["operator hold all", "operator resume", "operator quit"] {
        assert!(log.contains(what), "no `{what}` in\n{log}");
    }
}

#[test]
fn without_a_terminal_sigusr1_holds_and_sigusr2_resumes() {
    let dir = scratch("operator-signals");
    let config = paper_with_duration(&dir, 12.0);
    let out = dir.join("out");
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--quiet", "--json", "--out"])
        .arg(&out)
        .arg(&config);
    let log = dir.join("gcs.log");
    let mut p = Proc::spawn("gcs up", cmd, &log);
    let csv = out.join("formation.csv");
    wait_for_scenario_time(&csv, 3.0, Duration::from_secs(60));
    p.signal(libc::SIGUSR1);
    let held = Instant::now();
    while !std::fs::read_to_string(out.join("events.log"))
        .unwrap_or_default()
        .contains("operator hold all")
    {
        assert!(
            held.elapsed() < Duration::from_secs(5),
            "SIGUSR1 was not taken"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_secs(1));
    let paused_t = formation_rows_if_any(&csv).last().unwrap().0;
    std::thread::sleep(Duration::from_secs(1));
    let still = formation_rows_if_any(&csv).last().unwrap().0;
    assert!(
        (still - paused_t).abs() < 1e-9,
        "the clock ran on while held: {paused_t} -> {still}"
    );
    p.signal(libc::SIGUSR2);
    // The run goes on to its end (12 s of scenario) and exits by itself.
    p.wait_ok(Duration::from_secs(40), &log);
    let events = std::fs::read_to_string(out.join("events.log")).unwrap();
    assert!(events.contains("operator resume"), "{events}");
    let rows = formation_rows(&csv);
    assert!((rows.last().unwrap().0 - 12.0).abs() < 0.05, "ran its 12 s");
}

/// A child killed and reaped on the way out of a failed test.
struct Reaped(std::process::Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}
