//! Child processes of `gcs up`: the link emulator and one `vehicle-sim` per robot, started on
//! loopback with ephemeral ports. Each child reports readiness with one `READY ...` line on
//! stdout; its stderr goes to a log file in the output folder. Children are asked to exit with
//! SIGTERM, killed if they do not, and get SIGTERM from the kernel if the ground station itself
//! dies (PR_SET_PDEATHSIG), so none is ever orphaned. Each runs in a process group of its own,
//! so a Ctrl-C meant for the ground station does not stop the vehicles before it has put them
//! in HOLD.

use anyhow::{bail, Context};
use nix::sys::prctl::set_pdeathsig;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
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
        .stderr(log_file)
        // A process group of its own: Ctrl-C in the terminal reaches the ground station only,
        // which puts the vehicles in HOLD before it stops them.
        .process_group(0);
    let die_with_parent = || set_pdeathsig(Signal::SIGTERM).map_err(std::io::Error::from);
    // SAFETY: the hook runs in the child between fork and exec, where only async-signal-safe
    // calls are allowed; it makes one prctl(2) system call and allocates nothing.
    unsafe { cmd.pre_exec(die_with_parent) };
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
        // The pid still names our child: it is not reaped yet, so it cannot have been reused.
        // Should the signal fail, the loop below still kills and reaps the child.
        if let Ok(pid) = i32::try_from(c.child.id()) {
            let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::ExitStatusExt;

    #[test]
    fn child_reports_ready_and_stops_on_sigterm() {
        let dir = std::env::temp_dir().join(format!("gcs-fleet-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let args = [
            "-c".to_string(),
            "echo READY x=1; exec sleep 30".to_string(),
        ];
        let child = spawn_ready(
            "sleeper",
            Path::new("/bin/sh"),
            &args,
            &dir.join("sleeper.log"),
            Duration::from_secs(10),
        )
        .unwrap();
        assert_eq!(ready_field(&child.ready, "x"), Some("1"));
        let mut children = vec![child];
        stop_all(&mut children, Duration::from_secs(5));
        let status = children[0].child.try_wait().unwrap().expect("reaped");
        assert_eq!(status.signal(), Some(Signal::SIGTERM as i32), "{status:?}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
