//! Real PX4 firmware in the loop: PX4's SITL with its SIH simulator (the Ackermann rover,
//! airframe 10045), started as a user starts it. The firmware is never part of this
//! repository: it is found through [`PX4_ENV`] (a folder with `bin/px4` and `etc/`) or at
//! [`PX4_DEFAULT`], and a test that needs it and does not find it says so and passes without
//! running ([`px4_or_skip`]).
//!
//! Every instance runs in a scratch folder of its own, at a free instance number (each takes
//! the UDP ports 18570 + N, 14580 + N, 14280 + N, 13030 + N, 19450 + N and
//! `/tmp/px4-sock-N`), with a copy of the SITL's `etc/` in which the ground-station link of
//! `init.d-posix/px4-rc.mavlink` sends to the UDP port in `MAV_0_REMOTE_PRT`
//! (`mavlink start -o p:MAV_0_REMOTE_PRT`, PX4's own way to take a port from a parameter)
//! instead of 14550, so that tests and instances never share a port. It is stopped by its PID
//! (SIGTERM, then SIGKILL) when dropped, and its socket and lock files removed.

use super::Proc;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// The environment variable that names the PX4 SITL folder.
pub const PX4_ENV: &str = "FORMATION_PX4_SITL";
/// Where the PX4 SITL is looked for when the variable is not set.
pub const PX4_DEFAULT: &str = "/opt/px4-sitl";
/// PX4's SIH Ackermann rover.
pub const AIRFRAME: &str = "10045";

/// The line of `px4-rc.mavlink` that starts the ground-station link (to 14550 by default).
const GCS_LINK: &str = "mavlink start -x -u $udp_gcs_port_local -r 4000000 -f";

/// The PX4 SITL folder, if it has `bin/px4` and `etc/init.d-posix/px4-rc.mavlink`.
pub fn px4_sitl() -> Result<PathBuf, String> {
    let dir = std::env::var_os(PX4_ENV)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(PX4_DEFAULT));
    if !dir.join("bin/px4").is_file() {
        return Err(format!(
            "no PX4 SITL at {} (set {PX4_ENV} to a folder with bin/px4 and etc/, or put one \
             at {PX4_DEFAULT})",
            dir.display()
        ));
    }
    if !dir.join("etc/init.d-posix/px4-rc.mavlink").is_file() {
        return Err(format!(
            "{} has no etc/init.d-posix/px4-rc.mavlink",
            dir.display()
        ));
    }
    Ok(dir)
}

/// The PX4 SITL folder, or None after printing why `test` does not run.
pub fn px4_or_skip(test: &str) -> Option<PathBuf> {
    match px4_sitl() {
        Ok(found) => Some(found),
        Err(why) => {
            eprintln!("skipping {test}: {why}");
            None
        }
    }
}

/// The UDP ports instance `n` binds.
fn instance_ports(n: u32) -> [u32; 5] {
    [18570 + n, 14580 + n, 14280 + n, 13030 + n, 19450 + n]
}

/// The next free instance number: from a base that depends on the process id, skipping one
/// whose socket or lock file exists or one of whose ports is taken.
fn next_instance() -> u32 {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    for _ in 0..200 {
        let k = NEXT.fetch_add(1, Ordering::SeqCst);
        let n = 10 + (std::process::id() % 40) * 5 + k % 200;
        let files_free = !Path::new(&format!("/tmp/px4-sock-{n}")).exists()
            && !Path::new(&format!("/tmp/px4_lock-{n}")).exists();
        let ports_free = instance_ports(n)
            .iter()
            .all(|p| std::net::UdpSocket::bind(("0.0.0.0", *p as u16)).is_ok());
        if files_free && ports_free {
            return n;
        }
    }
    panic!("no free PX4 instance number");
}

/// How to start one.
#[derive(Debug, Clone)]
pub struct Px4Spec {
    /// `MAV_SYS_ID`.
    pub sysid: u8,
    /// Its home (`PX4_HOME_LAT`, `_LON`, `_ALT`): latitude, longitude [deg], altitude [m].
    pub home: [f64; 3],
    /// Its ground-station link sends to this UDP port on loopback.
    pub gcs_port: u16,
    /// Parameters on top of the airframe's (`PX4_PARAM_<NAME>=<value>`).
    pub params: Vec<(String, String)>,
}

/// One running PX4 SITL instance.
pub struct Px4 {
    /// The process (`px4` itself: stopped by its PID).
    pub proc: Proc,
    /// Its MAVLink system id.
    pub sysid: u8,
    /// Its instance number (`-i`).
    pub instance: u32,
    /// The UDP port its ground-station link listens on (18570 + instance).
    pub gcs_link_port: u16,
    /// Its scratch folder.
    pub dir: PathBuf,
    /// When it was started.
    pub started: Instant,
}

impl Px4 {
    /// Starts the SITL in `firmware` ([`px4_sitl`]) as `spec` says, in `dir/px4-<sysid>`
    /// (made afresh).
    pub fn start(firmware: &Path, dir: &Path, spec: &Px4Spec) -> Px4 {
        let work = dir.join(format!("px4-{}", spec.sysid));
        let _ = std::fs::remove_dir_all(&work);
        std::fs::create_dir_all(&work).expect("PX4 folder");
        let etc = work.join("etc");
        copy_dir(&firmware.join("etc"), &etc);
        let rc = etc.join("init.d-posix/px4-rc.mavlink");
        let text = std::fs::read_to_string(&rc).expect("px4-rc.mavlink");
        assert!(
            text.contains(GCS_LINK),
            "{} no longer starts its GCS link with `{GCS_LINK}`",
            rc.display()
        );
        let text = text.replacen(GCS_LINK, &format!("{GCS_LINK} -o p:MAV_0_REMOTE_PRT"), 1);
        std::fs::write(&rc, text).expect("px4-rc.mavlink");
        let root = work.join("root");
        std::fs::create_dir_all(&root).expect("PX4 root");
        let instance = next_instance();
        let [lat, lon, alt] = spec.home;
        let mut cmd = Command::new(firmware.join("bin/px4"));
        cmd.current_dir(&root)
            .env("PX4_SYS_AUTOSTART", AIRFRAME)
            .env("PX4_SIMULATOR", "sihsim")
            .env("PX4_HOME_LAT", format!("{lat:.8}"))
            .env("PX4_HOME_LON", format!("{lon:.8}"))
            .env("PX4_HOME_ALT", format!("{alt:.2}"))
            .env("PX4_PARAM_MAV_SYS_ID", spec.sysid.to_string())
            .env("PX4_PARAM_MAV_0_REMOTE_PRT", spec.gcs_port.to_string());
        for (name, value) in &spec.params {
            cmd.env(format!("PX4_PARAM_{name}"), value);
        }
        cmd.args(["-i", &instance.to_string(), "-d", "-w"])
            .arg(&root)
            .arg(&etc);
        let proc = Proc::spawn(
            &format!("px4 {}", spec.sysid),
            cmd,
            &work.join("stderr.log"),
        );
        Px4 {
            proc,
            sysid: spec.sysid,
            instance,
            gcs_link_port: (18570 + instance) as u16,
            dir: work,
            started: Instant::now(),
        }
    }

    /// True while it runs.
    pub fn running(&mut self) -> bool {
        matches!(self.proc.child.try_wait(), Ok(None))
    }
}

impl Drop for Px4 {
    fn drop(&mut self) {
        if self.running() {
            self.proc.signal(libc::SIGTERM);
            if self.proc.wait(Duration::from_secs(5)).is_none() {
                self.proc.signal(libc::SIGKILL);
                let _ = self.proc.wait(Duration::from_secs(5));
            }
        }
        let n = self.instance;
        let _ = std::fs::remove_file(format!("/tmp/px4-sock-{n}"));
        let _ = std::fs::remove_file(format!("/tmp/px4_lock-{n}"));
    }
}

/// Copies the folder `from` to `to` (files and folders; symbolic links as the files they
/// point to).
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("copy of etc");
    for entry in std::fs::read_dir(from).expect("read etc") {
        let entry = entry.expect("etc entry");
        let path = entry.path();
        let dest = to.join(entry.file_name());
        if path.is_dir() {
            copy_dir(&path, &dest);
        } else {
            std::fs::copy(&path, &dest).expect("copy an etc file");
        }
    }
}

/// The HEARTBEATs of system `sysid` on a UDP socket: (seconds since `since`, custom mode,
/// armed), read until `until` holds for one or `timeout` passes.
pub fn heartbeats_until(
    socket: &std::net::UdpSocket,
    sysid: u8,
    since: Instant,
    timeout: Duration,
    mut until: impl FnMut(u32, bool) -> bool,
) -> Vec<(f64, u32, bool)> {
    use proto::dialect::MavModeFlag;
    use proto::frame::FrameParser;
    use proto::MavMessage;
    socket
        .set_read_timeout(Some(Duration::from_millis(100)))
        .expect("read timeout");
    let start = Instant::now();
    let mut parser = FrameParser::new();
    let mut seen = Vec::new();
    let mut buf = [0u8; 4096];
    while start.elapsed() < timeout {
        let Ok(n) = socket.recv(&mut buf) else {
            continue;
        };
        parser.push(&buf[..n]);
        while let Some(frame) = parser.next_frame() {
            if frame.sysid() != sysid || frame.msgid() != 0 {
                continue;
            }
            if let Ok(MavMessage::HEARTBEAT(h)) = frame.decode() {
                let armed = h
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                seen.push((since.elapsed().as_secs_f64(), h.custom_mode, armed));
                if until(h.custom_mode, armed) {
                    return seen;
                }
            }
        }
    }
    seen
}
