//! End-to-end tests of the `link-emu` binary: a real process, real sockets
//! and a real pseudo-terminal, and its fault counters (the `STATS` line)
//! reconciled with what a receiver saw.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, UdpSocket};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use proto::address::Endpoint;
use proto::contract::{Heartbeat, TargetSetpoint, VehicleMode, VehicleStatus};
use proto::frame::{encode_v2, FrameParser, ParserStats, RawFrame};
use proto::MavMessage;

const WAIT: Duration = Duration::from_secs(10);

struct Emu {
    child: Child,
    a: Endpoint,
    b: Endpoint,
    /// Lines of stdout after READY.
    lines: mpsc::Receiver<String>,
}

impl Emu {
    fn spawn(args: &[&str]) -> Emu {
        let mut child = Command::new(env!("CARGO_BIN_EXE_link-emu"))
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn link-emu");
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = mpsc::channel();
        // Keep reading after READY: the STATS line comes at the end.
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { return };
                if tx.send(line).is_err() {
                    return;
                }
            }
        });
        let line = rx.recv_timeout(WAIT).expect("READY line in time");
        let rest = line.trim_end().strip_prefix("READY a=").expect(&line);
        let (a, b) = rest.split_once(" b=").expect(&line);
        Emu {
            child,
            a: a.parse().unwrap(),
            b: b.parse().unwrap(),
            lines: rx,
        }
    }

    /// Stop with SIGTERM, check the exit status, and return the JSON of
    /// the `STATS` line.
    fn stop(mut self) -> String {
        let pid = self.child.id().to_string();
        let ok = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
        assert!(ok.success());
        let deadline = Instant::now() + WAIT;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                assert!(status.success(), "link-emu exited with {status}");
                let line = self.lines.recv_timeout(WAIT).expect("STATS line");
                return line.strip_prefix("STATS ").expect(&line).to_string();
            }
            assert!(
                Instant::now() < deadline,
                "link-emu did not stop on SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Emu {
    fn drop(&mut self) {
        // Only reached on a failed test: do not leave the process behind.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn addr(e: &Endpoint) -> SocketAddr {
    let (_, port) = e.host_port().unwrap();
    SocketAddr::from(([127, 0, 0, 1], port))
}

fn socket() -> UdpSocket {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    s
}

/// The first message of the next datagram on `s`, if one comes within the
/// socket's read timeout.
fn recv_one(s: &UdpSocket) -> Option<MavMessage> {
    let mut buf = [0u8; 2048];
    let n = s.recv(&mut buf).ok()?;
    let mut p = FrameParser::new();
    p.push(&buf[..n]);
    p.finish().first()?.decode().ok()
}

/// The setpoints among the frames of one datagram.
fn setpoints(datagram: &[u8]) -> Vec<TargetSetpoint> {
    let mut p = FrameParser::new();
    p.push(datagram);
    let frames = p.finish();
    frames
        .iter()
        .filter_map(|f| TargetSetpoint::decode(&f.decode().ok()?).ok())
        .collect()
}

fn setpoint(i: u32) -> MavMessage {
    TargetSetpoint {
        time_of_validity_ms: i,
        target_system: 1,
        position: [i as f64, 0.0],
        velocity: [0.0, 0.0],
    }
    .encode()
}

#[test]
fn udp_frames_arrive_after_the_delay_in_order() {
    let emu = Emu::spawn(&[
        "--a",
        "udpin:127.0.0.1:0",
        "--b",
        "udpin:127.0.0.1:0",
        "--delay-down",
        "0.1",
    ]);
    let gcs = socket();
    let vehicle = socket();
    let (a, b) = (addr(&emu.a), addr(&emu.b));
    // Both sides speak so the emulator learns their addresses.
    gcs.send_to(&encode_v2(&Heartbeat::Gcs.encode(), 255, 190, 0), a)
        .unwrap();
    let vhb = Heartbeat::Vehicle(VehicleStatus::formation(VehicleMode::Holding)).encode();
    // The emulator may release the vehicle's first frame before it has
    // learnt the ground station's address; repeat until one gets through.
    let deadline = Instant::now() + WAIT;
    loop {
        vehicle.send_to(&encode_v2(&vhb, 1, 1, 0), b).unwrap();
        if recv_one(&gcs).is_some() {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "no heartbeat through the emulator"
        );
    }

    const N: u32 = 200;
    let rx_sock = vehicle.try_clone().unwrap();
    let receiver = std::thread::spawn(move || {
        let mut got = Vec::new();
        let deadline = Instant::now() + WAIT;
        let mut buf = [0u8; 2048];
        while got.len() < N as usize && Instant::now() < deadline {
            if let Ok(n) = rx_sock.recv(&mut buf) {
                let at = Instant::now();
                for sp in setpoints(&buf[..n]) {
                    got.push((sp.time_of_validity_ms, at));
                }
            }
        }
        got
    });
    let mut sent = Vec::new();
    for i in 0..N {
        sent.push(Instant::now());
        gcs.send_to(&encode_v2(&setpoint(i), 255, 190, i as u8), a)
            .unwrap();
        std::thread::sleep(Duration::from_millis(1));
    }
    let got = receiver.join().unwrap();
    assert_eq!(got.len(), N as usize, "all frames arrive");
    let order: Vec<u32> = got.iter().map(|g| g.0).collect();
    assert_eq!(order, (0..N).collect::<Vec<_>>(), "in order");
    let delays: Vec<Duration> = got.iter().map(|(i, at)| *at - sent[*i as usize]).collect();
    let mut sorted = delays.clone();
    sorted.sort();
    let (min, p50, p95, max) = (
        sorted[0],
        sorted[sorted.len() / 2],
        sorted[sorted.len() * 95 / 100],
        sorted[sorted.len() - 1],
    );
    eprintln!("delay over {N} frames: min {min:?}, p50 {p50:?}, p95 {p95:?}, max {max:?}");
    let ms = Duration::from_millis;
    assert!(min >= ms(100), "never early: {min:?}");
    assert!(p50 <= ms(102), "typically within 2 ms: {p50:?}");
    assert!(p95 <= ms(105), "nearly always within 5 ms: {p95:?}");
    // A shared two-core machine can stall any process now and then; a
    // stall is not a drift, which the percentiles above would show.
    assert!(max <= ms(150), "no frame held back: {max:?}");
    emu.stop();
}

#[test]
fn udp_to_serial_over_a_pty() {
    let (mut master, slave) = serialport::TTYPort::pair().unwrap();
    let path = serialport::SerialPort::name(&slave).unwrap();
    // link-emu locks the slave itself; the master keeps the pty alive.
    drop(slave);
    let b = format!("serial:{path}:115200");
    let emu = Emu::spawn(&["--a", "udpin:127.0.0.1:0", "--b", &b, "--delay-up", "0.02"]);
    assert_eq!(emu.b.to_string(), b);
    let gcs = socket();
    let a = addr(&emu.a);
    gcs.send_to(&encode_v2(&Heartbeat::Gcs.encode(), 255, 190, 0), a)
        .unwrap();
    // Vehicle -> ground station, through the serial side.
    let vhb = Heartbeat::Vehicle(VehicleStatus::formation(VehicleMode::Tracking)).encode();
    let t0 = Instant::now();
    // Resend until the emulator has learnt the ground station's address.
    let got = loop {
        master.write_all(&encode_v2(&vhb, 1, 1, 0)).unwrap();
        if let Some(m) = recv_one(&gcs) {
            break m;
        }
        assert!(t0.elapsed() < WAIT, "no heartbeat through the emulator");
    };
    assert_eq!(got, vhb);
    assert!(t0.elapsed() >= Duration::from_millis(20));
    // Ground station -> vehicle: the frame comes out of the pty byte-exact.
    let sp = encode_v2(&setpoint(7), 255, 190, 1);
    gcs.send_to(&sp, a).unwrap();
    serialport::SerialPort::set_timeout(&mut master, WAIT).unwrap();
    let mut p = FrameParser::new();
    let mut buf = [0u8; 512];
    let deadline = Instant::now() + WAIT;
    let frame = loop {
        assert!(Instant::now() < deadline, "setpoint did not arrive");
        let n = master.read(&mut buf).unwrap();
        p.push(&buf[..n]);
        if let Some(f) = p.by_ref().find(|f| f.msgid() != 0) {
            break f;
        }
    };
    assert_eq!(frame.bytes(), &sp[..]);
    emu.stop();
}

/// The counter `key` of direction `dir` in the STATS JSON. Its shape is
/// fixed (two flat objects of integers), so a search is enough.
fn stat(json: &str, dir: &str, key: &str) -> u64 {
    let start = json.find(&format!("\"{dir}\":{{")).expect(dir);
    let obj = &json[start..];
    let obj = &obj[..obj.find('}').unwrap()];
    let k = format!("\"{key}\":");
    let i = obj.find(&k).unwrap_or_else(|| panic!("no {key} in {json}")) + k.len();
    obj[i..]
        .split(|c: char| !c.is_ascii_digit())
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

/// What the vehicle saw of one faulty run.
struct Seen {
    datagrams: u64,
    /// Setpoint numbers of the datagrams that are one valid frame.
    valid: Vec<u32>,
    /// Datagrams that are not one valid frame.
    invalid: u64,
    /// A fresh parser per datagram, as a UDP transport does, summed.
    parser: ParserStats,
    stats: String,
}

/// Send `n` setpoints down through an emulator with `faults` and collect
/// what reaches the vehicle plus the emulator's STATS.
fn faulty_run(n: u32, faults: &[&str]) -> Seen {
    let mut args = vec![
        "--a",
        "udpin:127.0.0.1:0",
        "--b",
        "udpin:127.0.0.1:0",
        "--delay-down",
        "0.02",
    ];
    args.extend_from_slice(faults);
    let emu = Emu::spawn(&args);
    let gcs = socket();
    let vehicle = socket();
    let (a, b) = (addr(&emu.a), addr(&emu.b));
    // Only the vehicle speaks before the count, and upwards, so the down
    // direction sees exactly the n setpoints. The emulator learns the
    // vehicle's address on receipt; the pause covers that, and the STATS
    // check of `undelivered` below would catch it if it did not.
    let vhb = Heartbeat::Vehicle(VehicleStatus::formation(VehicleMode::Holding)).encode();
    vehicle.send_to(&encode_v2(&vhb, 1, 1, 0), b).unwrap();
    std::thread::sleep(Duration::from_millis(200));

    let done = Arc::new(AtomicBool::new(false));
    let rx_done = done.clone();
    let rx_sock = vehicle.try_clone().unwrap();
    let receiver = std::thread::spawn(move || {
        let mut seen = Seen {
            datagrams: 0,
            valid: Vec::new(),
            invalid: 0,
            parser: ParserStats::default(),
            stats: String::new(),
        };
        let mut buf = [0u8; 2048];
        let deadline = Instant::now() + WAIT;
        let mut last = Instant::now();
        // Until everything is sent and the line has been quiet for well
        // over the delay.
        while Instant::now() < deadline {
            let Ok(n) = rx_sock.recv(&mut buf) else {
                if rx_done.load(Ordering::Relaxed) && last.elapsed() > Duration::from_millis(300) {
                    break;
                }
                continue;
            };
            last = Instant::now();
            seen.datagrams += 1;
            let d = &buf[..n];
            let mut p = FrameParser::new();
            p.push(d);
            p.finish();
            seen.parser.add(&p.stats());
            match RawFrame::parse(d).ok().and_then(|f| f.decode().ok()) {
                Some(m) => {
                    seen.valid
                        .push(TargetSetpoint::decode(&m).unwrap().time_of_validity_ms);
                }
                None => seen.invalid += 1,
            }
        }
        seen
    });
    for i in 0..n {
        gcs.send_to(&encode_v2(&setpoint(i), 255, 190, i as u8), a)
            .unwrap();
        std::thread::sleep(Duration::from_micros(500));
    }
    done.store(true, Ordering::Relaxed);
    let mut seen = receiver.join().unwrap();
    seen.stats = emu.stop();
    seen
}

#[test]
fn loss_and_corruption_counters_account_for_every_frame() {
    const N: u32 = 1000;
    let faults = ["--loss-down", "30", "--corrupt-down", "5", "--seed", "7"];
    let seen = faulty_run(N, &faults);
    let st = |k| stat(&seen.stats, "down", k);
    eprintln!(
        "STATS {}\nvehicle: {} datagrams, {} valid, {} invalid, parser {:?}",
        seen.stats,
        seen.datagrams,
        seen.valid.len(),
        seen.invalid,
        seen.parser
    );
    // The emulator took in every frame and nothing is left over.
    assert_eq!(st("received"), N as u64);
    assert_eq!((st("pending"), st("undelivered")), (0, 0));
    // Each frame was released or dropped for one reason.
    assert_eq!(
        st("received") + st("duplicated"),
        st("released") + st("dropped_random")
    );
    assert_eq!(
        (st("dropped_burst"), st("dropped_outage"), st("duplicated")),
        (0, 0, 0)
    );
    assert_eq!((st("reordered"), st("jittered")), (0, 0));
    // 30 % of 1000 within 4 sigma (sigma = 14.5).
    let lost = st("dropped_random") as f64;
    assert!((lost - 300.0).abs() <= 4.0 * 14.5, "lost {lost}");
    // Every released frame reached the vehicle as one datagram; the
    // corrupted ones, and only they, fail validation. A flipped bit in the
    // bytes the X.25 CRC covers is always caught; in the start marker (0xFD
    // never becomes 0xFE in one bit) or the flags it breaks the framing; in
    // the length or message id it is caught unless a 1-in-65536 checksum
    // coincidence, which with this fixed seed either happens every run or
    // never (docs/faults.md).
    assert_eq!(seen.datagrams, st("released"));
    assert!(st("corrupted") > 0);
    assert_eq!(seen.invalid, st("corrupted"));
    assert_eq!(seen.valid.len() as u64, st("released") - st("corrupted"));
    // The receiver's parser agrees: no corrupted datagram yielded a frame
    // (not even from a stray start marker inside it), and it rejected some
    // candidate, mostly by CRC.
    assert_eq!(seen.parser.frames_ok, seen.valid.len() as u64);
    assert!(seen.parser.bad_crc > 0);
    // No jitter or reordering: order kept, each frame at most once.
    assert!(seen.valid.windows(2).all(|w| w[0] < w[1]));

    // The same seed and traffic give the same faults end to end.
    let again = faulty_run(N, &faults);
    assert_eq!(again.stats, seen.stats);
    assert_eq!(again.valid, seen.valid);
}

/// A parent that dies closes the read end of link-emu's stdout; SIGTERM
/// must still stop it with status 0, the STATS line going to the log.
#[test]
fn sigterm_after_stdout_closed_exits_zero() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_link-emu"))
        .args(["--a", "udpin:127.0.0.1:0", "--b", "udpin:127.0.0.1:0"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn link-emu");
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = stdout.read_line(&mut line);
        let _ = tx.send(line);
        // Dropping the reader closes the pipe's only read end.
    });
    let ready = rx.recv_timeout(WAIT).expect("READY line in time");
    assert!(ready.starts_with("READY "), "{ready}");
    // The reader thread has dropped the pipe once it sent the line; give it
    // a moment to do so.
    std::thread::sleep(Duration::from_millis(100));
    let mut stderr = child.stderr.take().unwrap();
    let log = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stderr.read_to_string(&mut s);
        s
    });
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    let deadline = Instant::now() + WAIT;
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("link-emu did not stop on SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let log = log.join().unwrap();
    assert!(status.success(), "link-emu exited with {status}: {log}");
    assert!(
        log.contains("STATS {"),
        "the STATS line is not in the log: {log}"
    );
}

/// Run link-emu with `args`, expecting it to refuse them; returns stderr.
fn refused(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_link-emu"))
        .args(["--a", "udpin:127.0.0.1:0", "--b", "udpin:127.0.0.1:0"])
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run link-emu");
    assert!(!out.status.success(), "{args:?} accepted");
    assert!(out.stdout.is_empty(), "no READY for {args:?}");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn bad_fault_values_are_refused_naming_the_flag_and_range() {
    let e = refused(&["--loss-down", "150"]);
    assert!(e.contains("--loss-down") && e.contains("0..=100"), "{e}");
    let e = refused(&["--corrupt-up=-1"]);
    assert!(e.contains("--corrupt-up") && e.contains("0..=100"), "{e}");
    let e = refused(&["--jitter-down=-0.1"]);
    assert!(e.contains("--jitter-down") && e.contains(">= 0"), "{e}");
    let e = refused(&["--outage-down", "7-5"]);
    assert!(e.contains("--outage-down") && e.contains("before"), "{e}");
    let e = refused(&["--ge-up", "1,2,300"]);
    assert!(
        e.contains("--ge-up") && e.contains("1-h") && e.contains("0..=100"),
        "{e}"
    );
    let e = refused(&["--delay-up", "x"]);
    assert!(e.contains("--delay-up"), "{e}");
}
