//! End-to-end tests of the `link-emu` binary: a real process, real sockets
//! and a real pseudo-terminal.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, UdpSocket};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use proto::address::Endpoint;
use proto::contract::{Heartbeat, TargetSetpoint, VehicleMode};
use proto::frame::{encode_v2, FrameParser};
use proto::MavMessage;

const WAIT: Duration = Duration::from_secs(10);

struct Emu {
    child: Child,
    a: Endpoint,
    b: Endpoint,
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
        std::thread::spawn(move || {
            let mut line = String::new();
            let _ = BufReader::new(stdout).read_line(&mut line);
            let _ = tx.send(line);
        });
        let line = rx.recv_timeout(WAIT).expect("READY line in time");
        let rest = line.trim_end().strip_prefix("READY a=").expect(&line);
        let (a, b) = rest.split_once(" b=").expect(&line);
        Emu {
            child,
            a: a.parse().unwrap(),
            b: b.parse().unwrap(),
        }
    }

    fn stop(mut self) {
        let pid = self.child.id().to_string();
        let ok = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
        assert!(ok.success());
        let deadline = Instant::now() + WAIT;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                assert!(status.success(), "link-emu exited with {status}");
                return;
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
    let vhb = Heartbeat::Vehicle(VehicleMode::Holding).encode();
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
                let mut p = FrameParser::new();
                p.push(&buf[..n]);
                for f in p.finish() {
                    if let Ok(m) = f.decode() {
                        if let Ok(sp) = TargetSetpoint::decode(&m) {
                            got.push((sp.time_of_validity_ms, at));
                        }
                    }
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
    let vhb = Heartbeat::Vehicle(VehicleMode::Tracking).encode();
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
