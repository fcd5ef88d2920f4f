//! Helpers for black-box tests: find (or build) the real binaries, run them with a timeout,
//! make scratch folders. Every wait here is bounded.

#![allow(dead_code)]

pub mod foreign;
pub mod px4;
pub mod sitl;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// The folder cargo puts this profile's binaries in (the test executable lives in `deps/`
/// below it).
fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    exe.parent()
        .and_then(Path::parent)
        .expect("target dir")
        .to_path_buf()
}

/// Path of a workspace binary. `cargo test --workspace` builds them all; when a single crate's
/// tests run alone they may be missing, so they are built once here.
pub fn bin(name: &str) -> PathBuf {
    static BUILT: OnceLock<()> = OnceLock::new();
    let path = bin_dir().join(name);
    if !path.exists() {
        BUILT.get_or_init(|| {
            let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
            let mut cmd = Command::new(cargo);
            cmd.args([
                "build",
                "--bins",
                "-p",
                "gcs",
                "-p",
                "vehicle-sim",
                "-p",
                "link-emu",
            ]);
            if !cfg!(debug_assertions) {
                cmd.arg("--release");
            }
            let status = cmd.status().expect("running cargo build");
            assert!(status.success(), "cargo build of the binaries failed");
        });
    }
    assert!(path.exists(), "binary {} not found", path.display());
    path
}

/// A fresh, empty scratch folder unique to this test.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("formation-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// Runs `cmd` to completion, killing it after `timeout`.
pub fn run_with_timeout(mut cmd: Command, timeout: Duration) -> Output {
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let start = Instant::now();
    loop {
        match child.try_wait().expect("try_wait") {
            Some(_) => return child.wait_with_output().expect("output"),
            None if start.elapsed() > timeout => {
                let _ = child.kill();
                let out = child.wait_with_output().expect("output");
                panic!(
                    "command timed out after {timeout:?}; stderr:\n{}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            None => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("root")
        .to_path_buf()
}

/// The Python packages the tests use as peers that are not ours: pymavlink (tlogs and
/// frames), mavsdk (MAVSDK's C++ core, `mavsdk.rs`) and MAVProxy (`mavproxy.rs`).
pub const PYTHON_PEERS: [&str; 3] = ["pymavlink", "mavsdk", "MAVProxy"];

/// A Python interpreter that has every package of [`PYTHON_PEERS`]: the system's `python3`
/// when it has them, otherwise a virtual environment under `target/` where they are installed
/// once from PyPI, so the test command works on a fresh machine.
pub fn python_with_peers() -> PathBuf {
    static PYTHON: OnceLock<PathBuf> = OnceLock::new();
    PYTHON
        .get_or_init(|| {
            let imports = format!("import {}", PYTHON_PEERS.join(", "));
            let has = |py: &Path| {
                Command::new(py)
                    .args(["-c", &imports])
                    .stdout(Stdio::null())
                    .stderr(Stdio::null())
                    .status()
                    .is_ok_and(|s| s.success())
            };
            let system = PathBuf::from("python3");
            if has(&system) {
                return system;
            }
            let venv = root().join("target/python-peers-venv");
            let python = venv.join("bin/python3");
            if !has(&python) {
                let step = |cmd: &mut Command, what: &str| {
                    let out = run_with_timeout(
                        std::mem::replace(cmd, Command::new("true")),
                        Duration::from_secs(600),
                    );
                    assert!(
                        out.status.success(),
                        "{what} failed: {}",
                        String::from_utf8_lossy(&out.stderr)
                    );
                };
                step(
                    Command::new("python3").args(["-m", "venv"]).arg(&venv),
                    "creating a venv for the Python peers",
                );
                step(
                    Command::new(&python)
                        .args([
                            "-m",
                            "pip",
                            "install",
                            "--quiet",
                            "--disable-pip-version-check",
                        ])
                        .args(PYTHON_PEERS),
                    "installing the Python peers",
                );
            }
            python
        })
        .clone()
}

/// Parses a `.tlog` with pymavlink (tests/tools/check_tlog.py) and returns its JSON report.
pub fn pymavlink_tlog(path: &Path) -> serde_json::Value {
    let script = root().join("tests/tools/check_tlog.py");
    let mut cmd = Command::new(python_with_peers());
    cmd.arg(script).arg(path);
    let out = run_with_timeout(cmd, Duration::from_secs(120));
    assert!(
        out.status.success(),
        "pymavlink could not read {}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("check_tlog.py prints JSON")
}

/// A child process that is killed and reaped when dropped, so a failing test leaves nothing.
/// Its stdout is read on a thread; lines are kept so READY and STATS can be waited for.
pub struct Proc {
    /// The process.
    pub child: std::process::Child,
    /// What it is, for messages.
    pub name: String,
    lines: std::sync::mpsc::Receiver<String>,
}

impl Proc {
    /// Starts `cmd` with stdout piped and stderr to `log`.
    pub fn spawn(name: &str, mut cmd: Command, log: &Path) -> Proc {
        use std::io::BufRead;
        let log = std::fs::File::create(log).expect("log file");
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        let stdout = child.stdout.take().expect("piped stdout");
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Proc {
            child,
            name: name.to_string(),
            lines,
        }
    }

    /// The next stdout line starting with `prefix` (at most `timeout`).
    pub fn line_with(&mut self, prefix: &str, timeout: Duration) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(l) if l.starts_with(prefix) => return l,
                Ok(_) => {}
                Err(_) => panic!("{} printed no {prefix} line within {timeout:?}", self.name),
            }
        }
    }

    /// The READY line (at most `timeout`).
    pub fn ready_line(&mut self, timeout: Duration) -> String {
        self.line_with("READY", timeout)
    }

    /// Stops the process with SIGTERM and returns the JSON of its `STATS` line.
    pub fn stop_for_stats(&mut self) -> serde_json::Value {
        assert!(
            self.child.try_wait().expect("try_wait").is_none(),
            "{} died before the end",
            self.name
        );
        self.signal(libc::SIGTERM);
        let line = self.line_with("STATS", Duration::from_secs(10));
        let status = self
            .wait(Duration::from_secs(10))
            .unwrap_or_else(|| panic!("{} did not exit", self.name));
        assert!(status.success(), "{} exited with {status}", self.name);
        serde_json::from_str(line.trim_start_matches("STATS").trim()).expect("STATS is JSON")
    }

    /// Sends `signal` to the process.
    pub fn signal(&self, signal: i32) {
        // SAFETY: signalling our own, not yet reaped child.
        unsafe {
            libc::kill(self.child.id() as i32, signal);
        }
    }

    /// Waits for exit (at most `timeout`) and checks it succeeded; the failure message has
    /// the process's `log`.
    pub fn wait_ok(&mut self, timeout: Duration, log: &Path) -> std::process::ExitStatus {
        let status = self
            .wait(timeout)
            .unwrap_or_else(|| panic!("{} did not finish within {timeout:?}", self.name));
        assert!(
            status.success(),
            "{} exited with {status}:\n{}",
            self.name,
            std::fs::read_to_string(log).unwrap_or_default()
        );
        status
    }

    /// Waits for exit, at most `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let start = Instant::now();
        while start.elapsed() < timeout {
            if let Some(s) = self.child.try_wait().expect("try_wait") {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// Reads lines from `r` on a thread until one starts with `prefix`, at most `timeout`; keeps
/// draining afterwards so the writer never blocks.
pub fn first_line_with(
    r: impl std::io::Read + Send + 'static,
    prefix: &str,
    timeout: Duration,
) -> Option<String> {
    use std::io::BufRead;
    let (tx, rx) = std::sync::mpsc::channel();
    let prefix = prefix.to_string();
    std::thread::spawn(move || {
        let mut sent = false;
        for line in std::io::BufReader::new(r).lines() {
            let Ok(line) = line else { break };
            if !sent && line.starts_with(&prefix) {
                let _ = tx.send(line);
                sent = true;
            }
        }
    });
    rx.recv_timeout(timeout).ok()
}

/// The value of `key=` in a READY line.
pub fn field(line: &str, key: &str) -> String {
    line.split_whitespace()
        .find_map(|w| w.strip_prefix(key).and_then(|r| r.strip_prefix('=')))
        .unwrap_or_else(|| panic!("no {key}= in {line:?}"))
        .to_string()
}

/// The port of an address string such as `udpin:127.0.0.1:40000`.
pub fn port_of(endpoint: &str) -> u16 {
    endpoint
        .rsplit(':')
        .next()
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no port in {endpoint}"))
}

/// Reads a JSON file.
pub fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Waits until a line starting with `prefix` appears in the file at `path` (at most `timeout`).
pub fn wait_for_line_in_file(path: &Path, prefix: &str, timeout: Duration) -> String {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if let Ok(text) = std::fs::read_to_string(path) {
            if let Some(l) = text.lines().find(|l| l.starts_with(prefix)) {
                return l.to_string();
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!(
        "no line starting with {prefix:?} in {} after {timeout:?}",
        path.display()
    );
}

/// The paper scenario with the duration cut to `duration` seconds, written into `dir`.
pub fn paper_with_duration(dir: &Path, duration: f64) -> PathBuf {
    let text = std::fs::read_to_string(root().join("configs/paper.toml")).expect("paper.toml");
    assert!(text.contains("duration = 30.0"));
    let path = dir.join("scenario.toml");
    std::fs::write(
        &path,
        text.replacen("duration = 30.0", &format!("duration = {duration:.1}"), 1),
    )
    .unwrap();
    path
}

/// Rows of a formation CSV as (t, per-follower formation errors).
pub fn formation_rows(path: &Path) -> Vec<(f64, Vec<f64>)> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    parse_formation_rows(&text)
}

/// [`formation_rows`] of CSV text.
fn parse_formation_rows(text: &str) -> Vec<(f64, Vec<f64>)> {
    formation_columns(text, |h| h.ends_with("_formation_error"))
}

/// The rows of a formation CSV's text: each row's time and its values in the columns whose
/// header `pick` takes, in order.
pub fn formation_columns(text: &str, pick: impl Fn(&str) -> bool) -> Vec<(f64, Vec<f64>)> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let cols: Vec<usize> = header
        .iter()
        .enumerate()
        .filter(|(_, h)| pick(h))
        .map(|(i, _)| i)
        .collect();
    lines
        .filter(|l| !l.is_empty())
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|v| v.parse().expect("number")).collect();
            (f[0], cols.iter().map(|&i| f[i]).collect())
        })
        .collect()
}

/// One running process as /proc shows it.
pub struct ProcInfo {
    /// Its /proc folder.
    pub dir: PathBuf,
    /// Its pid.
    pub pid: String,
    /// Its parent's pid.
    pub ppid: String,
    /// Its command line, the arguments joined by spaces.
    pub cmdline: String,
}

/// Every process this user can see (the ones that vanish while read are skipped).
pub fn processes() -> Vec<ProcInfo> {
    std::fs::read_dir("/proc")
        .expect("/proc")
        .flatten()
        .filter_map(|e| {
            let pid = e.file_name().to_string_lossy().into_owned();
            if !pid.chars().all(|c| c.is_ascii_digit()) {
                return None;
            }
            let cmdline = std::fs::read(e.path().join("cmdline")).ok()?;
            // The parent's pid: the field after the parenthesised name and the state.
            let stat = std::fs::read_to_string(e.path().join("stat")).ok()?;
            let ppid = stat
                .rsplit_once(')')?
                .1
                .split_whitespace()
                .nth(1)?
                .to_string();
            Some(ProcInfo {
                dir: e.path(),
                pid,
                ppid,
                cmdline: String::from_utf8_lossy(&cmdline).replace('\0', " "),
            })
        })
        .collect()
}

/// Starts a `vehicle-sim` (it boots disarmed in HOLD; the ground station arms it) and waits
/// for its READY line.
pub fn vehicle(sysid: u8, connect: &str, dir: &Path, extra: &[&str]) -> Proc {
    let mut cmd = Command::new(bin("vehicle-sim"));
    cmd.args(["--system-id", &sysid.to_string(), "--connect", connect])
        .args(extra);
    let mut p = Proc::spawn(
        &format!("vehicle {sysid}"),
        cmd,
        &dir.join(format!("vehicle-{sysid}.log")),
    );
    p.ready_line(Duration::from_secs(10));
    p
}

/// Starts a `link-emu` between `a` and `b` with `args` (delays, faults); returns it and its
/// actual b endpoint.
pub fn link_emu(a: &str, b: &str, dir: &Path, name: &str, args: &[&str]) -> (Proc, String) {
    let mut cmd = Command::new(bin("link-emu"));
    cmd.args(["--a", a, "--b", b]).args(args);
    let mut p = Proc::spawn(name, cmd, &dir.join(format!("{name}.log")));
    let ready = p.ready_line(Duration::from_secs(10));
    (p, field(&ready, "b"))
}

/// `gcs run` on one udpin socket for every vehicle, outputs in `dir/out`; returns it and its
/// port.
pub fn gcs_run(dir: &Path, config: &Path, wait: f64, extra: &[&str]) -> (Proc, u16) {
    let mut cmd = Command::new(bin("gcs"));
    cmd.args([
        "run",
        "--quiet",
        "--json",
        "--wait",
        &wait.to_string(),
        "--config",
    ])
    .arg(config)
    .arg("--out")
    .arg(dir.join("out"));
    for id in 1..=3 {
        cmd.args(["--vehicle", &format!("{id}=udpin:127.0.0.1:0")]);
    }
    cmd.args(extra);
    let log = dir.join("gcs.log");
    let p = Proc::spawn("gcs run", cmd, &log);
    let ready = wait_for_line_in_file(&log, "READY", Duration::from_secs(20));
    let port = port_of(&field(&ready, "endpoints"));
    (p, port)
}

/// Like [`formation_rows`], but empty while the file does not exist or has no rows yet, and
/// ignoring a last row that is still being written.
pub fn formation_rows_if_any(path: &Path) -> Vec<(f64, Vec<f64>)> {
    match std::fs::read_to_string(path) {
        Ok(text) if text.lines().count() > 1 => {
            parse_formation_rows(&text[..text.rfind('\n').map_or(0, |i| i + 1)])
        }
        _ => Vec::new(),
    }
}

/// Waits until the formation CSV at `path` has a row at scenario time `t` or later.
pub fn wait_for_scenario_time(path: &Path, t: f64, timeout: Duration) {
    let start = Instant::now();
    while formation_rows_if_any(path)
        .last()
        .is_none_or(|(row_t, _)| *row_t < t)
    {
        assert!(
            start.elapsed() < timeout,
            "{} never reached t = {t} s within {timeout:?}",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}
