//! Benchmark of the link emulator's relay on loopback UDP: how far actual
//! release times fall from the configured delay (p50, p99) over 10^4
//! messages, the same for jittered releases, how many messages per second it
//! relays, and what the fault decisions of the pure core cost per frame.

use std::net::{SocketAddr, UdpSocket};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use link_emu::link::{DirectionConfig, FaultConfig, FaultyLine, GilbertElliott, Outage};
use link_emu::relay::{percentile, Relay, RelayConfig};
use proto::contract::{Heartbeat, TargetSetpoint};
use proto::frame::{encode_v2, FrameParser};

const N: usize = 10_000;

fn addr(e: &proto::address::Endpoint) -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], e.host_port().unwrap().1))
}

fn frame(i: u32) -> Vec<u8> {
    let m = TargetSetpoint {
        time_of_validity_ms: i,
        target_system: 1,
        position: [0.0, 0.0],
        velocity: [0.0, 0.0],
    }
    .encode();
    encode_v2(&m, 255, 190, i as u8)
}

/// Run one pass: send N setpoints `gap` apart through a relay delaying
/// `delay`, return (arrival - send - delay) per message in ns, the relay's
/// own lateness samples, and the wall time from first send to last arrival.
fn pass(
    rt: &tokio::runtime::Runtime,
    delay: Duration,
    gap: Duration,
    faults_down: FaultConfig,
) -> (Vec<i64>, Vec<u64>, Duration, usize) {
    let relay = rt
        .block_on(Relay::start(RelayConfig {
            delay_down: delay,
            faults_down,
            ..RelayConfig::new(
                "udpin:127.0.0.1:0".parse().unwrap(),
                "udpin:127.0.0.1:0".parse().unwrap(),
            )
        }))
        .unwrap();
    let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
    let vehicle = UdpSocket::bind("127.0.0.1:0").unwrap();
    vehicle
        .set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    gcs.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let (a, b) = (addr(relay.a()), addr(relay.b()));
    gcs.send_to(&encode_v2(&Heartbeat::Gcs.encode(), 255, 190, 0), a)
        .unwrap();
    let mut buf = [0u8; 2048];
    // The relay may release the vehicle's first frame before it has learnt
    // the ground station's address; repeat until one gets through.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        vehicle
            .send_to(&encode_v2(&Heartbeat::Gcs.encode(), 1, 1, 0), b)
            .unwrap();
        if gcs.recv(&mut buf).is_ok() {
            break;
        }
        assert!(Instant::now() < deadline, "relay did not come up");
    }
    // Drain the ground station's heartbeat, which reaches the vehicle after `delay`.
    vehicle
        .set_read_timeout(Some(delay + Duration::from_millis(100)))
        .unwrap();
    let _ = vehicle.recv(&mut buf);
    vehicle
        .set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();

    let (tx, rx) = mpsc::channel();
    let rx_sock = vehicle.try_clone().unwrap();
    let receiver = std::thread::spawn(move || {
        let mut got = vec![None; N];
        let mut count = 0;
        let mut buf = [0u8; 2048];
        while count < N {
            let Ok(n) = rx_sock.recv(&mut buf) else { break };
            let at = Instant::now();
            let mut p = FrameParser::new();
            p.push(&buf[..n]);
            let messages = p.finish().into_iter().filter_map(|f| f.decode().ok());
            for sp in messages.filter_map(|m| TargetSetpoint::decode(&m).ok()) {
                let i = sp.time_of_validity_ms as usize;
                if i < N && got[i].is_none() {
                    got[i] = Some(at);
                    count += 1;
                }
            }
        }
        let _ = tx.send(got);
    });
    let frames: Vec<Vec<u8>> = (0..N as u32).map(frame).collect();
    let mut sent = Vec::with_capacity(N);
    let start = Instant::now();
    for (i, f) in frames.iter().enumerate() {
        // Sleep to just before the send slot, then spin: sleeping alone
        // would not hit sub-ms gaps, spinning alone would take a core from
        // the relay on a small machine.
        let slot = start + gap * i as u32;
        let now = Instant::now();
        if slot > now + Duration::from_micros(300) {
            std::thread::sleep(slot - now - Duration::from_micros(200));
        }
        while Instant::now() < slot {
            std::hint::spin_loop();
        }
        sent.push(Instant::now());
        gcs.send_to(f, a).unwrap();
    }
    let got = rx.recv_timeout(Duration::from_secs(60)).unwrap();
    receiver.join().unwrap();
    let last = got.iter().flatten().max().copied().unwrap_or(start);
    let errors: Vec<i64> = got
        .iter()
        .zip(&sent)
        .filter_map(|(g, s)| g.map(|at| (at - *s).as_nanos() as i64 - delay.as_nanos() as i64))
        .collect();
    let lateness = relay.down_stats().lateness_ns;
    let received = errors.len();
    relay.shutdown();
    (errors, lateness, last - start, received)
}

fn pct_i(v: &[i64], p: f64) -> i64 {
    if v.is_empty() {
        return 0;
    }
    let mut s = v.to_vec();
    s.sort_unstable();
    s[(((p / 100.0) * (s.len() as f64 - 1.0)).round() as usize).min(s.len() - 1)]
}

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();

    let delay = Duration::from_millis(50);
    let (err, late, _, got) = pass(&rt, delay, Duration::from_millis(1), FaultConfig::default());
    println!("link-emu release timing: {N} messages at 1 kHz, delay {delay:?}, {got} received");
    println!(
        "  end-to-end error (arrival - send - delay): p50 {:.1} us, p99 {:.1} us, max {:.1} us",
        pct_i(&err, 50.0) as f64 / 1e3,
        pct_i(&err, 99.0) as f64 / 1e3,
        err.iter().max().copied().unwrap_or(0) as f64 / 1e3
    );
    print_lateness(&late);

    // Jittered releases go through the same deadline thread, so they should
    // be as punctual against their own (jittered) due times.
    let jitter = FaultConfig {
        jitter: Duration::from_millis(10),
        ..FaultConfig::default()
    };
    let (_, late, _, got) = pass(&rt, delay, Duration::from_millis(1), jitter);
    println!("link-emu jittered release timing: {N} messages at 1 kHz, delay {delay:?} +- 10 ms, {got} received");
    print_lateness(&late);

    let (_, _, wall, got) = pass(
        &rt,
        Duration::ZERO,
        Duration::from_micros(10),
        FaultConfig::default(),
    );
    println!(
        "link-emu throughput: {got}/{N} messages offered at 100 kHz in {:.3} s = {:.0} messages/s",
        wall.as_secs_f64(),
        got as f64 / wall.as_secs_f64()
    );

    core_cost();
}

/// The relay's own release lateness samples (ns): p50, p99 and max in us.
fn print_lateness(late: &[u64]) {
    println!(
        "  relay release lateness (release - due):     p50 {:.1} us, p99 {:.1} us, max {:.1} us",
        percentile(late, 50.0) as f64 / 1e3,
        percentile(late, 99.0) as f64 / 1e3,
        late.iter().max().copied().unwrap_or(0) as f64 / 1e3
    );
}

/// Push and release 10^6 frames through a line with every fault enabled,
/// on virtual time: the cost of the decisions alone, without sockets.
fn core_cost() {
    const M: u32 = 1_000_000;
    let faults = FaultConfig {
        loss: 5.0,
        gilbert_elliott: Some(GilbertElliott {
            p: 1.0,
            r: 25.0,
            loss_bad: 100.0,
            loss_good: 0.0,
        }),
        jitter: Duration::from_millis(5),
        jitter_reorder: false,
        duplicate: 2.0,
        reorder: 2.0,
        corrupt: 1.0,
        outages: vec![Outage {
            start: Duration::from_secs(100),
            end: Duration::from_secs(101),
        }],
        active: None,
        delay_profile: None,
    };
    let cfg = DirectionConfig {
        delay: Duration::from_millis(50),
        baud: None,
    };
    let mut line = FaultyLine::new(cfg, faults, 1).unwrap();
    let bytes = frame(0);
    let start = Instant::now();
    let step = Duration::from_micros(100);
    for i in 0..M {
        let now = step * i;
        line.push(now, bytes.clone());
        while line.pop_due(now).is_some() {}
    }
    while line.pop_due(Duration::MAX).is_some() {}
    let wall = start.elapsed();
    let s = line.stats();
    println!(
        "fault core: {M} frames with every fault on in {:.3} s = {:.0} ns/frame ({} released, {} dropped)",
        wall.as_secs_f64(),
        wall.as_nanos() as f64 / M as f64,
        s.released,
        s.dropped_random + s.dropped_burst + s.dropped_outage
    );
}
