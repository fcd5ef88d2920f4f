//! The formation over real MAVLink: real processes (gcs, link-emu, vehicle-sim), real UDP
//! sockets on 127.0.0.1 with ephemeral ports, a real pseudo-terminal pair for the serial link,
//! and the telemetry log checked with pymavlink. Every wait is bounded.

mod common;

use common::*;
use proto::contract::TELEMETRY_MESSAGES;
use proto::tlog::TlogReader;
use std::collections::HashMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

/// A whole 30 s scenario plus start-up and output writing.
const RUN_LIMIT: Duration = Duration::from_secs(90);

/// The paper's link: 0.4 s down, nothing up.
const DELAY: &[&str] = &["--delay-down", "0.4", "--delay-up", "0"];

fn gcs_up(out: &Path, predictor: &str) -> std::process::Output {
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--quiet", "--json", "--predictor", predictor, "--out"])
        .arg(out);
    run_with_timeout(cmd, RUN_LIMIT)
}

fn summary_of(stdout: &[u8], predictor: &str) -> serde_json::Value {
    let doc: serde_json::Value =
        serde_json::from_slice(stdout).expect("gcs up --json prints one JSON object");
    doc["predictors"][predictor].clone()
}

fn metric(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

#[test]
fn paper_scenario_over_udp_holds_the_formation_and_robust_beats_none() {
    let (dir_r, dir_n, dir_s) = (
        scratch("udp-robust"),
        scratch("udp-none"),
        scratch("udp-sim"),
    );
    // Both networked runs at once: each has its own processes and ephemeral ports.
    let none = {
        let d = dir_n.clone();
        std::thread::spawn(move || gcs_up(&d, "none"))
    };
    let robust = gcs_up(&dir_r, "robust");
    let none = none.join().unwrap();
    for (o, name) in [(&robust, "robust"), (&none, "none")] {
        assert!(
            o.status.success(),
            "gcs up ({name}) failed:\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let net_robust = summary_of(&robust.stdout, "robust");
    let net_none = summary_of(&none.stdout, "none");

    let mut sim = Command::new(bin("gcs"));
    sim.args(["simulate", "--json", "--predictor", "robust", "--out"])
        .arg(&dir_s);
    let sim = run_with_timeout(sim, RUN_LIMIT);
    assert!(sim.status.success());
    let sim_robust = summary_of(&sim.stdout, "robust");
    let mut world = Command::new(bin("gcs"));
    world
        .args([
            "simulate",
            "--network",
            "--json",
            "--predictor",
            "robust",
            "--out",
        ])
        .arg(dir_s.join("network"));
    let world = run_with_timeout(world, RUN_LIMIT);
    assert!(world.status.success());
    let world_robust = summary_of(&world.stdout, "robust");

    // Reached and held: after the switch the followers sit within centimetres of their slots.
    let after = metric(&net_robust, "formation_rms_after_switch");
    let before = metric(&net_robust, "formation_rms_before_switch");
    assert!(
        after < 0.05 && before < 0.05,
        "formation not held: {net_robust}"
    );
    // Same order as the virtual-time run (measured ratio 0.95; asserted within 2x).
    let ratio = after / metric(&sim_robust, "formation_rms_after_switch");
    assert!(
        (0.5..2.0).contains(&ratio),
        "network/simulation ratio {ratio}: {net_robust} vs {sim_robust}"
    );
    // The network world on virtual time runs the same message path: it agrees with the
    // real-time run within 10% (measured: 0.0180 m real time in 2 runs, 0.0181 m network world).
    let ratio = after / metric(&world_robust, "formation_rms_after_switch");
    assert!(
        (0.9..1.1).contains(&ratio),
        "real time / network world ratio {ratio}: {net_robust} vs {world_robust}"
    );
    // The predictor matters over the network too.
    assert!(
        after < metric(&net_none, "formation_rms_after_switch"),
        "robust {net_robust} does not beat none {net_none}"
    );
    assert!(metric(&net_robust, "prediction_rms") < metric(&net_none, "prediction_rms"));

    // Measured delay: TIMESYNC round trip through the emulator (0.4 s down, 0 up) within 15 ms.
    let vehicles = read_json(&dir_r.join("vehicles.json"));
    for (id, expected) in [("1", 0.0), ("2", 0.4), ("3", 0.4)] {
        let v = &vehicles["vehicles"][id];
        let rtt = v["rtt_mean"]
            .as_f64()
            .unwrap_or_else(|| panic!("no rtt for {id}: {v}"));
        assert!(
            (rtt - expected).abs() < 0.015,
            "sysid {id}: measured {rtt} s, configured {expected} s"
        );
        assert!(v["rtt_samples"].as_u64().unwrap() >= 20, "{v}");
        assert_eq!(v["link"], "up");
    }
    assert_eq!(vehicles["bad_crc"], 0);

    // The telemetry log opens in pymavlink with every message of the contract, in time order.
    let tlog = dir_r.join("telemetry.tlog");
    let report = pymavlink_tlog(&tlog);
    assert_eq!(report["monotonic"], true, "{report}");
    assert_eq!(report["bad"], 0, "{report}");
    let kinds = ["HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED"]
        .into_iter()
        .chain(TELEMETRY_MESSAGES)
        .chain(["TIMESYNC"]);
    for kind in kinds {
        let n = report["types"][kind].as_u64().unwrap_or(0);
        assert!(n > 20, "{kind}: {n} in {report}");
    }
    // 50 Hz telemetry from each of 3 vehicles over ~30 s: about 1500 samples each.
    let pos = report["types"]["LOCAL_POSITION_NED"].as_u64().unwrap();
    assert!(
        (4000..5500).contains(&pos),
        "LOCAL_POSITION_NED count {pos}"
    );

    // Order kept end to end: each vehicle's frames reach the log with consecutive sequence
    // numbers (the followers' pass through the emulator).
    let mut last_seq: HashMap<u8, u8> = HashMap::new();
    let mut gaps = 0;
    for rec in TlogReader::open(&tlog).unwrap() {
        let rec = rec.expect("tlog record");
        let id = rec.frame.sysid();
        if id == 255 {
            continue;
        }
        if let Some(prev) = last_seq.insert(id, rec.frame.seq()) {
            if rec.frame.seq() != prev.wrapping_add(1) {
                gaps += 1;
            }
        }
    }
    assert_eq!(gaps, 0, "frames out of order or missing");
    for d in [dir_r, dir_n, dir_s] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// Two pseudo-terminal pairs whose masters are bridged, so the two slave paths behave as the
/// two ends of one serial cable. Both slaves are put in raw mode at once so nothing written
/// before a process opens its end is echoed or translated.
struct SerialCable {
    paths: [String; 2],
    _slaves: [i32; 2],
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl SerialCable {
    fn new() -> SerialCable {
        let mut masters = [0; 2];
        let mut slaves = [0; 2];
        let mut paths = [String::new(), String::new()];
        for i in 0..2 {
            let mut name = [0 as libc::c_char; 128];
            // SAFETY: openpty writes two fds and a NUL-terminated name into our buffers.
            let rc = unsafe {
                libc::openpty(
                    &mut masters[i],
                    &mut slaves[i],
                    name.as_mut_ptr(),
                    std::ptr::null(),
                    std::ptr::null(),
                )
            };
            assert_eq!(rc, 0, "openpty failed");
            // SAFETY: termios is plain data; the fd is ours.
            unsafe {
                let mut t: libc::termios = std::mem::zeroed();
                assert_eq!(libc::tcgetattr(slaves[i], &mut t), 0);
                libc::cfmakeraw(&mut t);
                assert_eq!(libc::tcsetattr(slaves[i], libc::TCSANOW, &t), 0);
            }
            // SAFETY: name is NUL-terminated by openpty.
            paths[i] = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }
                .to_string_lossy()
                .into_owned();
        }
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        for (from, to) in [(masters[0], masters[1]), (masters[1], masters[0])] {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut buf = [0u8; 4096];
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    let mut pfd = libc::pollfd {
                        fd: from,
                        events: libc::POLLIN,
                        revents: 0,
                    };
                    // SAFETY: one valid pollfd.
                    if unsafe { libc::poll(&mut pfd, 1, 100) } <= 0 {
                        continue;
                    }
                    // SAFETY: reading into our buffer from our fd.
                    let n = unsafe { libc::read(from, buf.as_mut_ptr().cast(), buf.len()) };
                    if n <= 0 {
                        // EIO while no process holds the slave open; wait for one.
                        std::thread::sleep(Duration::from_millis(10));
                        continue;
                    }
                    let mut off = 0;
                    while off < n as usize {
                        // SAFETY: writing our buffer's filled part to our fd.
                        let w = unsafe {
                            libc::write(to, buf[off..].as_ptr().cast(), n as usize - off)
                        };
                        if w <= 0 {
                            break;
                        }
                        off += w as usize;
                    }
                }
            });
        }
        SerialCable {
            paths,
            _slaves: slaves,
            stop,
        }
    }
}

impl Drop for SerialCable {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

#[test]
fn one_follower_on_a_serial_link_holds_the_formation() {
    let dir = scratch("serial");
    let config = paper_with_duration(&dir, 22.0);
    let cable = SerialCable::new();
    let (mut gcs, port) = gcs_run(&dir, &config, 10.0, &[]);
    let gcs_addr = format!("udpout:127.0.0.1:{port}");
    let _leader = vehicle(1, &gcs_addr, &dir, &[]);
    let (_emu_udp, b) = link_emu(&gcs_addr, "udpin:127.0.0.1:0", &dir, "link-udp", DELAY);
    let _f2 = vehicle(2, &format!("udpout:127.0.0.1:{}", port_of(&b)), &dir, &[]);
    // 115200 baud carries 25 Hz telemetry (about 5 kB/s) and 50 Hz setpoints with room to spare.
    let serial_a = format!("serial:{}:115200", cable.paths[0]);
    let serial_b = format!("serial:{}:115200", cable.paths[1]);
    let (_emu_serial, _) = link_emu(&gcs_addr, &serial_a, &dir, "link-serial", DELAY);
    let _f3 = vehicle(3, &serial_b, &dir, &["--telemetry-rate", "25"]);

    gcs.wait_ok(RUN_LIMIT, &dir.join("gcs.log"));
    let rows = formation_rows(&dir.join("out/formation.csv"));
    let held: Vec<&(f64, Vec<f64>)> = rows.iter().filter(|(t, _)| *t >= 17.0).collect();
    assert!(
        held.len() > 200,
        "only {} rows after the switch",
        held.len()
    );
    for i in 0..2 {
        let worst = held.iter().map(|(_, e)| e[i]).fold(0.0, f64::max);
        assert!(
            worst < 0.08,
            "follower {} (serial: {}) error up to {worst} m after the switch",
            i + 1,
            i == 1
        );
    }
    let vehicles = read_json(&dir.join("out/vehicles.json"));
    let rtt = vehicles["vehicles"]["3"]["rtt_mean"]
        .as_f64()
        .expect("serial follower rtt");
    // Serial airtime at 115200 baud adds a few milliseconds to the emulated 0.4 s.
    assert!((0.39..0.43).contains(&rtt), "serial follower rtt {rtt}");
    assert_eq!(vehicles["bad_crc"], 0, "{vehicles}");
    let _ = std::fs::remove_dir_all(dir);
}

/// Processes whose command line mentions `needle` (our scratch folder is unique per test).
fn processes_mentioning(needle: &str) -> Vec<String> {
    processes()
        .into_iter()
        .filter(|p| p.cmdline.contains(needle))
        .map(|p| format!("{}: {}", p.pid, p.cmdline))
        .collect()
}

#[test]
fn sigterm_stops_every_child_and_leaves_complete_logs() {
    let dir = scratch("sigterm");
    let out = dir.join("out");
    // A watcher, as QGroundControl or MAVProxy would listen, fed by --forward.
    let watcher = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    watcher
        .set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    let forward = format!("udpout:{}", watcher.local_addr().unwrap());
    // Read as the frames come, so the socket buffer never overflows; stops once the stream
    // has been quiet for half a second after the run.
    let watching = std::thread::spawn(move || {
        let mut parser = proto::frame::FrameParser::new();
        let mut buf = [0u8; 2048];
        let mut started = false;
        let begun = Instant::now();
        loop {
            match watcher.recv(&mut buf) {
                Ok(len) => {
                    started = true;
                    parser.push(&buf[..len]);
                }
                Err(_) if started || begun.elapsed() > Duration::from_secs(60) => break,
                Err(_) => {}
            }
        }
        parser
    });
    let mut cmd = Command::new(bin("gcs"));
    cmd.args(["up", "--quiet", "--forward", &forward, "--out"])
        .arg(&out);
    let mut gcs = Proc::spawn("gcs up", cmd, &dir.join("gcs.log"));
    // Wait until the formation is running (rows in the CSV), then stop it.
    let start = Instant::now();
    let csv = out.join("formation.csv");
    while std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count()) < 50 {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "gcs up never started the formation"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let children = processes_mentioning(out.to_str().unwrap());
    assert!(
        children.len() >= 4,
        "expected link-emu and 3 vehicles, found {children:?}"
    );
    gcs.signal(libc::SIGTERM);
    gcs.wait_ok(Duration::from_secs(15), &dir.join("gcs.log"));
    let left: Vec<String> = processes_mentioning(out.to_str().unwrap())
        .into_iter()
        .filter(|p| !p.contains("gcs up"))
        .collect();
    assert!(left.is_empty(), "children left running: {left:?}");

    // The log is complete: it parses to the end with no cut frame, in Rust and in pymavlink.
    let tlog = out.join("telemetry.tlog");
    let mut reader = TlogReader::open(&tlog).unwrap();
    let mut n = 0;
    for rec in reader.by_ref() {
        rec.expect("record");
        n += 1;
    }
    assert!(!reader.truncated(), "tlog ends mid-frame");
    assert!(n > 100, "only {n} frames");
    let report = pymavlink_tlog(&tlog);
    assert_eq!(report["messages"].as_u64().unwrap(), n as u64, "{report}");
    assert!(out.join("summary.json").exists() && out.join("formation_error.png").exists());

    // The watcher saw the whole stream: both directions, every vehicle.
    let mut parser = watching.join().unwrap();
    let mut seen: HashMap<(u8, u32), u64> = HashMap::new();
    let mut forwarded = 0;
    while let Some(f) = parser.next_frame() {
        *seen.entry((f.sysid(), f.msgid())).or_default() += 1;
        forwarded += 1;
    }
    for (sysid, msgid, what) in [
        (255, 84, "setpoints"),
        (255, 0, "gcs heartbeat"),
        (1, 32, "leader position"),
        (3, 32, "follower position"),
    ] {
        assert!(
            seen.get(&(sysid, msgid)).copied().unwrap_or(0) > 0,
            "no {what} forwarded: {seen:?}"
        );
    }
    // Everything logged went to the watcher too (loopback UDP may drop a few under load).
    assert!(
        forwarded as f64 >= 0.95 * n as f64,
        "forwarded {forwarded} of {n} frames"
    );
    let _ = std::fs::remove_dir_all(dir);
}
