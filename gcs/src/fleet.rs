//! Child processes of `gcs up`: the link emulator and one `vehicle-sim` per robot, started on
//! loopback with ephemeral ports. Each child reports readiness with one `READY ...` line on
//! stdout; its stderr goes to a log file in the output folder. Children are asked to exit with
//! SIGTERM, killed if they do not, and get SIGTERM from the kernel if the ground station itself
//! dies (PR_SET_PDEATHSIG), so none is ever orphaned.

use anyhow::{bail, Context};
use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// A running child process.
pub struct ChildProcess {
    /// Name for logs.
    pub name: String,
    /// The process.
    pub child: Child,
    /// Its READY line.
    pub ready: String,
}

/// Finds a sibling binary of the running executable (cargo puts all of a workspace's binaries
/// in one folder). Under `cargo run -p gcs` the other packages' binaries may not be built yet;
/// then they are built once with the same profile, so `cargo run -p gcs -- up` is all it takes.
pub fn sibling_binary(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the gcs executable")?;
    let dir = exe.parent().context("gcs executable has no folder")?;
    let path = dir.join(name);
    if path.exists() {
        return Ok(path);
    }
    if let (Ok(cargo), Ok(manifest)) = (std::env::var("CARGO"), std::env::var("CARGO_MANIFEST_DIR"))
    {
        let workspace = Path::new(&manifest).join("../Cargo.toml");
        let mut cmd = Command::new(cargo);
        cmd.args([
            "build",
            "--bins",
            "-p",
            "vehicle-sim",
            "-p",
            "link-emu",
            "--manifest-path",
        ])
        .arg(&workspace);
        if dir.file_name().is_some_and(|d| d == "release") {
            cmd.arg("--release");
        }
        tracing::info!("building the vehicle and link emulator binaries");
        let status = cmd.status().context("running cargo build")?;
        if status.success() && path.exists() {
            return Ok(path);
        }
    }
    bail!(
        "{} not found next to {} (build the workspace: cargo build --release --workspace)",
        name,
        exe.display()
    )
}

/// Starts `program` with `args`, stderr to `log`, and waits (at most `timeout`) for its READY line.
pub fn spawn_ready(
    name: &str,
    program: &Path,
    args: &[String],
    log: &Path,
    timeout: Duration,
) -> anyhow::Result<ChildProcess> {
    let log_file =
        std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
    let mut cmd = Command::new(program);
    cmd.args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(log_file);
    // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut child = cmd
        .spawn()
        .with_context(|| format!("starting {}", program.display()))?;
    let stdout = child.stdout.take().expect("piped stdout");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut lines = BufReader::new(stdout).lines();
        let first = lines.next();
        let _ = tx.send(first);
        // Keep draining so the child never blocks on a full pipe.
        for _ in lines {}
    });
    match rx.recv_timeout(timeout) {
        Ok(Some(Ok(line))) if line.starts_with("READY") => Ok(ChildProcess {
            name: name.to_string(),
            child,
            ready: line,
        }),
        other => {
            let _ = child.kill();
            let _ = child.wait();
            let log_text = std::fs::read_to_string(log).unwrap_or_default();
            bail!(
                "{name} did not report READY ({other:?}); its log {}:\n{log_text}",
                log.display()
            )
        }
    }
}

/// The value of `key=` in a READY line.
pub fn ready_field<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    line.split_whitespace()
        .find_map(|w| w.strip_prefix(key).and_then(|r| r.strip_prefix('=')))
}

/// Stops every child: SIGTERM, then up to `grace` to exit, then SIGKILL. Always reaps.
pub fn stop_all(children: &mut [ChildProcess], grace: Duration) {
    for c in children.iter() {
        // SAFETY: sending a signal to a child we own and have not reaped.
        unsafe {
            libc::kill(c.child.id() as libc::pid_t, libc::SIGTERM);
        }
    }
    let deadline = Instant::now() + grace;
    for c in children.iter_mut() {
        loop {
            match c.child.try_wait() {
                Ok(Some(_)) => break,
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(10))
                }
                _ => {
                    tracing::warn!("{} did not stop in time; killing it", c.name);
                    let _ = c.child.kill();
                    let _ = c.child.wait();
                    break;
                }
            }
        }
    }
}

/// Children that are stopped when dropped, on every way out of `gcs up`.
pub struct Fleet {
    /// The children, in start order.
    pub children: Vec<ChildProcess>,
}

impl Drop for Fleet {
    fn drop(&mut self) {
        stop_all(&mut self.children, Duration::from_secs(3));
    }
}
