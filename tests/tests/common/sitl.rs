//! Real autopilot firmware in the loop: ArduPilot Rover's software-in-the-loop build
//! (`ardurover`), started as a user starts it (docs/rovers.md, "On the real firmware"). The
//! firmware is never part of this repository: it is found through [`ARDUROVER_ENV`] or at
//! [`ARDUROVER_DEFAULT`], and a test that needs it and does not find it says so and passes
//! without running ([`ardurover_or_skip`]), as the browser tests do without Chromium.
//!
//! Every instance runs in a scratch folder of its own (`--wipe`: from the defaults, with
//! `eeprom.bin` and `logs/` kept there), with the two defaults files of ArduPilot's own launcher
//! for the skid-steered rover (`rover.parm`, `rover-skid.parm` from ArduPilot's
//! `Tools/autotest/default_params/`, looked for beside the binary), SERIAL0 sent to the UDP
//! address the test gives (`udpclient:`), and is killed by its PID when dropped.

use super::{root, Proc};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// The environment variable that names the `ardurover` binary.
pub const ARDUROVER_ENV: &str = "FORMATION_ARDUROVER";
/// Where `ardurover` is looked for when the variable is not set.
pub const ARDUROVER_DEFAULT: &str = "/opt/sitl/ardurover";

/// The `ardurover` binary and the folder of its defaults files, if both are there.
pub fn ardurover() -> Result<(PathBuf, PathBuf), String> {
    let path = std::env::var_os(ARDUROVER_ENV)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(ARDUROVER_DEFAULT));
    if !path.is_file() {
        return Err(format!(
            "no ArduPilot Rover SITL binary at {} (set {ARDUROVER_ENV}, or put it at \
             {ARDUROVER_DEFAULT}; docs/rovers.md says how to get one)",
            path.display()
        ));
    }
    // Beside the binary, else the steering folder's copy next to the repository.
    let beside = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let shared = root().join("../shared/sitl");
    let defaults = [beside, shared]
        .into_iter()
        .find(|d| d.join("rover.parm").is_file() && d.join("rover-skid.parm").is_file())
        .ok_or_else(|| {
            format!(
                "{} has no rover.parm and rover-skid.parm beside it (ArduPilot's \
                 Tools/autotest/default_params/)",
                path.display()
            )
        })?;
    Ok((path, defaults))
}

/// The `ardurover` binary and its defaults folder, or None after printing why `test` does
/// not run.
pub fn ardurover_or_skip(test: &str) -> Option<(PathBuf, PathBuf)> {
    match ardurover() {
        Ok(found) => Some(found),
        Err(why) => {
            eprintln!("skipping {test}: {why}");
            None
        }
    }
}

/// ArduPilot's defaults files for the skid-steered rover in `dir`, in the order its launcher
/// loads them.
pub fn skid_defaults(dir: &Path) -> String {
    format!(
        "{},{}",
        dir.join("rover.parm").display(),
        dir.join("rover-skid.parm").display()
    )
}

/// A geodetic point [deg, deg, m] `north`, `east` metres from `home`, on a local tangent
/// plane (WGS84 metres per degree at that latitude: millimetres over a few hundred metres).
pub fn offset_geodetic(home: [f64; 3], north: f64, east: f64) -> [f64; 3] {
    let phi = home[0].to_radians();
    let m_lat = 111_132.92 - 559.82 * (2.0 * phi).cos() + 1.175 * (4.0 * phi).cos();
    let m_lon = 111_412.84 * phi.cos() - 93.5 * (3.0 * phi).cos();
    [home[0] + north / m_lat, home[1] + east / m_lon, home[2]]
}

/// The next SITL instance number: each takes the TCP and UDP ports 5760 + 10 N upwards, so
/// two instances (of this process or another test run) must not share one. Numbers are
/// handed out from a base that depends on the process id, and one whose TCP ports are taken
/// is skipped.
fn next_instance() -> u32 {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    loop {
        let k = NEXT.fetch_add(1, Ordering::SeqCst);
        let n = 100 + (std::process::id() % 200) * 20 + k % 20;
        let free = (0..4)
            .all(|i| std::net::TcpListener::bind(("0.0.0.0", (5760 + 10 * n + i) as u16)).is_ok());
        if free {
            return n;
        }
    }
}

/// One running `ardurover`.
pub struct Ardurover {
    /// The process (killed when dropped).
    pub proc: Proc,
    /// Its MAVLink system id.
    pub sysid: u8,
    /// Its instance number (`-I`).
    pub instance: u32,
    /// Its scratch folder.
    pub dir: PathBuf,
    /// When it was started.
    pub started: Instant,
}

/// How to start one.
#[derive(Debug, Clone)]
pub struct RoverSpec {
    /// `--sysid`.
    pub sysid: u8,
    /// `--home`: latitude, longitude [deg], altitude [m], yaw [deg from north].
    pub home: [f64; 4],
    /// SERIAL0 goes to this UDP port on loopback (`udpclient:`).
    pub serial0_port: u16,
    /// SERIAL1 goes to this UDP port on loopback, if given (a second ground-control link, as
    /// a pilot's tool would have); otherwise it is off.
    pub serial1_port: Option<u16>,
    /// Parameters on top of the defaults (`NAME VALUE` lines of a third defaults file).
    pub params: Vec<(String, f64)>,
}

impl Ardurover {
    /// Starts `firmware` (the binary and its defaults folder, [`ardurover`]) as `spec` says,
    /// in `dir/rover-<sysid>` (made afresh).
    pub fn start(firmware: &(PathBuf, PathBuf), dir: &Path, spec: &RoverSpec) -> Ardurover {
        let (bin, defaults_dir) = firmware;
        let work = dir.join(format!("rover-{}", spec.sysid));
        let _ = std::fs::remove_dir_all(&work);
        std::fs::create_dir_all(&work).expect("SITL folder");
        let mut defaults = skid_defaults(defaults_dir);
        if !spec.params.is_empty() {
            let extra = work.join("extra.parm");
            let text: String = spec
                .params
                .iter()
                .map(|(n, v)| format!("{n} {v}\n"))
                .collect();
            std::fs::write(&extra, text).expect("extra params");
            defaults = format!("{defaults},{}", extra.display());
        }
        let instance = next_instance();
        let [lat, lon, alt, yaw] = spec.home;
        let mut cmd = Command::new(bin);
        cmd.current_dir(&work)
            .args(["--model", "rover-skid", "--speedup", "1", "--wipe"])
            .args(["--defaults", &defaults])
            .args(["--sysid", &spec.sysid.to_string()])
            .args(["-I", &instance.to_string()])
            .arg(format!("--home={lat:.8},{lon:.8},{alt:.2},{yaw:.2}"))
            .args([
                "--serial0",
                &format!("udpclient:127.0.0.1:{}", spec.serial0_port),
            ]);
        match spec.serial1_port {
            Some(p) => cmd.args(["--serial1", &format!("udpclient:127.0.0.1:{p}")]),
            None => cmd.args(["--serial1", "none"]),
        };
        cmd.args(["--serial2", "none"]);
        let proc = Proc::spawn(
            &format!("ardurover {}", spec.sysid),
            cmd,
            &work.join("stderr.log"),
        );
        Ardurover {
            proc,
            sysid: spec.sysid,
            instance,
            dir: work,
            started: Instant::now(),
        }
    }

    /// True while it runs.
    pub fn running(&mut self) -> bool {
        matches!(self.proc.child.try_wait(), Ok(None))
    }
}

/// Waits until `check` holds, polling every 100 ms, at most `timeout`; returns whether it did.
pub fn wait_until(timeout: Duration, mut check: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if check() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    check()
}

/// A free UDP port on loopback (bound and released: the caller binds it again at once).
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .expect("a free UDP port")
}

/// A MAVLink peer of our own on a loopback UDP port: it reads what a firmware sends to that
/// port and answers the address it came from (the test's hand on a vehicle: a pilot's tool on
/// its second serial port, or a listener where a ground station was).
pub struct MavUdp {
    socket: std::net::UdpSocket,
    peer: Option<std::net::SocketAddr>,
    parser: proto::frame::FrameParser,
    seq: u8,
    /// The system id it sends as.
    pub sysid: u8,
}

impl MavUdp {
    /// Binds 127.0.0.1:`port`, sending as `sysid`.
    pub fn bind(port: u16, sysid: u8) -> MavUdp {
        let socket = std::net::UdpSocket::bind(("127.0.0.1", port))
            .unwrap_or_else(|e| panic!("binding 127.0.0.1:{port}: {e}"));
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .expect("read timeout");
        MavUdp {
            socket,
            peer: None,
            parser: proto::frame::FrameParser::new(),
            seq: 0,
            sysid,
        }
    }

    /// Every message that arrives until `until`, with its time since `t0`: (t, sysid, msg).
    pub fn receive_until(
        &mut self,
        t0: Instant,
        until: Instant,
    ) -> Vec<(f64, u8, proto::MavMessage)> {
        let mut out = Vec::new();
        let mut buf = [0u8; 2048];
        while Instant::now() < until {
            if let Ok((n, from)) = self.socket.recv_from(&mut buf) {
                self.peer = Some(from);
                self.parser.push(&buf[..n]);
                while let Some(f) = self.parser.next_frame() {
                    if let Ok(m) = f.decode() {
                        out.push((t0.elapsed().as_secs_f64(), f.sysid(), m));
                    }
                }
            }
        }
        out
    }

    /// Sends `msg` to the peer last heard (nothing before one was).
    pub fn send(&mut self, msg: &proto::MavMessage) {
        if let Some(peer) = self.peer {
            let bytes = proto::frame::encode_v2(msg, self.sysid, 190, self.seq);
            self.seq = self.seq.wrapping_add(1);
            let _ = self.socket.send_to(&bytes, peer);
        }
    }
}

/// COMMAND_LONG `command` with `params` to component 1 of `target`.
pub fn command_long(
    target: u8,
    command: proto::dialect::MavCmd,
    params: [f32; 7],
) -> proto::MavMessage {
    proto::MavMessage::COMMAND_LONG(proto::dialect::COMMAND_LONG_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        param5: params[4],
        param6: params[5],
        param7: params[6],
        command,
        target_system: target,
        target_component: 1,
        confirmation: 0,
    })
}

/// The (time, custom_mode, armed) of every HEARTBEAT from `sysid` in `msgs`.
pub fn modes_of(msgs: &[(f64, u8, proto::MavMessage)], sysid: u8) -> Vec<(f64, u32, bool)> {
    msgs.iter()
        .filter(|(_, id, _)| *id == sysid)
        .filter_map(|(t, _, m)| match m {
            proto::MavMessage::HEARTBEAT(h) => Some((
                *t,
                h.custom_mode,
                h.base_mode
                    .contains(proto::dialect::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            )),
            _ => None,
        })
        .collect()
}

/// How fast a firmware's clock ran against the wall in a `.tlog` of ours: the span of the
/// `time_boot_ms` of system `sysid`'s GLOBAL_POSITION_INT over the span of their log stamps
/// (1.0 is real time). None with fewer than two such samples a second apart.
pub fn clock_rate(tlog: &Path, sysid: u8) -> Option<f64> {
    let reader = proto::tlog::TlogReader::open(tlog).ok()?;
    let mut first = None;
    let mut last = None;
    for record in reader.flatten() {
        if record.frame.header().system_id != u32::from(sysid) {
            continue;
        }
        if let Ok(proto::MavMessage::GLOBAL_POSITION_INT(d)) = record.frame.decode() {
            let sample = (
                record.unix_micros as f64 * 1e-6,
                f64::from(d.time_boot_ms) * 1e-3,
            );
            first.get_or_insert(sample);
            last = Some(sample);
        }
    }
    let ((w0, b0), (w1, b1)) = (first?, last?);
    (w1 - w0 >= 1.0).then(|| (b1 - b0) / (w1 - w0))
}

/// A firmware's clock this much slower than the wall (a SITL the machine starved: a shared
/// machine's steal time ran PX4's 15 % slow in one CI run) and its run says nothing about the
/// firmware's control: its vehicle drives slower than our leader. Comparisons of its formation
/// error with the network world's are then printed, not asserted.
pub const SLOW_CLOCK: f64 = 0.98;

/// Whether the firmware `sysid` of `tlog` ran at real time (within [`SLOW_CLOCK`]); if not,
/// says so for `what`.
pub fn ran_in_real_time(tlog: &Path, sysid: u8, what: &str) -> bool {
    match clock_rate(tlog, sysid) {
        Some(rate) if rate >= SLOW_CLOCK => true,
        Some(rate) => {
            eprintln!(
                "{what}: the firmware's clock ran at {rate:.3} of real time (the machine starved \
                 it; at least {SLOW_CLOCK} needed): its comparison with the network world is \
                 printed, not asserted"
            );
            false
        }
        None => {
            eprintln!(
                "{what}: no clock samples of system {sysid} in {}",
                tlog.display()
            );
            false
        }
    }
}
