//! The link emulator's I/O shell: relays whole MAVLink frames between side
//! `a` (the ground station) and side `b` (the vehicles) through one
//! [`FaultyLine`] per direction, so loss, duplication, corruption, jitter,
//! reordering and outages act on whole frames and routing still sees each
//! frame's original target.
//!
//! The relay routes, the transports do not: each side keeps a [`PeerTable`]
//! learnt from every frame received on it, and a frame released towards a
//! side goes to the peer its target system was last heard from there, or to
//! every known peer for a broadcast (target 0). On a side with one fixed
//! peer (`udpout`, `tcpout`, serial) everything goes to that peer.
//!
//! Frames are received on the tokio runtime, stamped on arrival, and handed
//! to a dedicated thread per direction that releases them. tokio timers have
//! about 1 ms granularity, so each thread sleeps until about 1 ms before the
//! next deadline and then yields in a loop until it. Deadlines come from the
//! arrival stamps, never from the previous release, so timing does not drift.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc as std_mpsc;
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::link::{
    Direction, DirectionConfig, FaultConfig, FaultError, FaultStats, FaultyLine, Packet,
};
use proto::address::Endpoint;
use proto::route::{Learnt, PeerTable};
use proto::transport::{Dest, Transport, TransportError, TransportSender};

/// How long before a deadline the release thread stops sleeping and starts
/// yielding, to absorb the OS's sleep overshoot.
const SPIN_WINDOW: Duration = Duration::from_millis(1);
/// How often an idle release thread checks for shutdown.
const IDLE_POLL: Duration = Duration::from_millis(50);

/// What to relay and how.
#[derive(Debug, Clone)]
pub struct RelayConfig {
    /// Ground-station side.
    pub a: Endpoint,
    /// Vehicle side.
    pub b: Endpoint,
    /// Delay a → b.
    pub delay_down: Duration,
    /// Delay b → a.
    pub delay_up: Duration,
    /// Faults a → b.
    pub faults_down: FaultConfig,
    /// Faults b → a.
    pub faults_up: FaultConfig,
    /// Seed of every fault decision; each direction derives its own
    /// generator from it with [`Direction::seed`].
    pub seed: u64,
}

impl RelayConfig {
    /// A fault-free relay between `a` and `b` with no delay, seed 1.
    pub fn new(a: Endpoint, b: Endpoint) -> Self {
        RelayConfig {
            a,
            b,
            delay_down: Duration::ZERO,
            delay_up: Duration::ZERO,
            faults_down: FaultConfig::default(),
            faults_up: FaultConfig::default(),
            seed: 1,
        }
    }
}

/// Why a relay did not start.
#[derive(Debug, thiserror::Error)]
pub enum RelayError {
    /// A side could not be opened.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The faults of a direction are invalid.
    #[error("faults {direction}")]
    Faults {
        /// `down` or `up`.
        direction: &'static str,
        /// What is wrong.
        source: FaultError,
    },
}

/// Counters and release timing of one direction.
#[derive(Debug, Clone, Default)]
pub struct DirectionStats {
    /// Frames released to the far side (copies included).
    pub released: u64,
    /// Frames released but not delivered (no known peer for the target, a
    /// full writer queue, or the write failed).
    pub undelivered: u64,
    /// Frames in the line, not yet released (at shutdown: dropped with it).
    pub pending: u64,
    /// Datagrams the operating system dropped on the receiving socket before
    /// the emulator read them (its buffer was full): losses that are not the
    /// emulated faults' (UDP on Linux; see `TransportStats::kernel_drops`).
    pub kernel_drops: u64,
    /// Datagrams the receiving `udpout` dropped unread because they came from an address
    /// other than its peer (see `TransportStats::foreign`).
    pub foreign: u64,
    /// Frames dropped unrelayed because they spoke for a system whose address on this side
    /// was still live from another address (a stranger claiming its id; see
    /// `proto::route::Learnt::Conflict`).
    pub conflicts: u64,
    /// Systems whose address on this side moved after the old one fell silent.
    pub moves: u64,
    /// What the faults did; `faults.released == released`.
    pub faults: FaultStats,
    /// How late each release was against its due time, in nanoseconds (the
    /// first `MAX_LATENESS_SAMPLES` releases).
    pub lateness_ns: Vec<u64>,
}

/// Releases whose lateness is kept for statistics.
pub const MAX_LATENESS_SAMPLES: usize = 1_000_000;

/// The counters of both directions.
#[derive(Debug, Clone, Default)]
pub struct RelayStats {
    /// a → b.
    pub down: DirectionStats,
    /// b → a.
    pub up: DirectionStats,
}

impl RelayStats {
    /// The line `link-emu` prints on stopping: `STATS ` and one JSON object,
    /// `{"down":{..},"up":{..}}`, each with the keys `received`,
    /// `released`, `undelivered`, `pending`, `kernel_drops`, `foreign`, `conflicts`,
    /// `moves`, `dropped_random`,
    /// `dropped_burst`, `dropped_outage`, `duplicated`, `reordered`,
    /// `corrupted`, `jittered` (integers). Written by hand because the
    /// shape is fixed and small.
    pub fn stats_line(&self) -> String {
        let dir = |d: &DirectionStats| {
            let mut f = vec![
                ("received", d.faults.received),
                ("released", d.released),
                ("undelivered", d.undelivered),
                ("pending", d.pending),
                ("kernel_drops", d.kernel_drops),
                ("foreign", d.foreign),
                ("conflicts", d.conflicts),
                ("moves", d.moves),
            ];
            f.extend(d.faults.fields().into_iter().skip(2));
            let body: Vec<String> = f.iter().map(|(k, v)| format!("\"{k}\":{v}")).collect();
            format!("{{{}}}", body.join(","))
        };
        format!(
            "STATS {{\"down\":{},\"up\":{}}}",
            dir(&self.down),
            dir(&self.up)
        )
    }
}

/// State shared between the runtime, the release threads and the [`Relay`].
type Shared<T> = Arc<Mutex<T>>;

/// `m` locked, also after a thread panicked holding it: what it guards stays usable.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A running relay.
#[derive(Debug)]
pub struct Relay {
    a: Endpoint,
    b: Endpoint,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    down: Shared<DirectionStats>,
    up: Shared<DirectionStats>,
    peers_a: Shared<PeerTable>,
    peers_b: Shared<PeerTable>,
}

impl Relay {
    /// Open both sides and start relaying. Must run inside a tokio runtime.
    pub async fn start(cfg: RelayConfig) -> Result<Relay, RelayError> {
        // Pseudo-terminals ignore the baud rate, so a serial side paces both
        // directions to it as a real line would.
        let baud = cfg.b.baud().or(cfg.a.baud());
        // Check the faults before opening anything, so a bad configuration
        // leaves no socket behind.
        let line = |dir: Direction, delay, faults: &FaultConfig| {
            FaultyLine::new(
                DirectionConfig { delay, baud },
                faults.clone(),
                dir.seed(cfg.seed),
            )
            .map_err(|source| RelayError::Faults {
                direction: dir.name(),
                source,
            })
        };
        let down_line = line(Direction::Down, cfg.delay_down, &cfg.faults_down)?;
        let up_line = line(Direction::Up, cfg.delay_up, &cfg.faults_up)?;
        let ta = Transport::open(&cfg.a).await?;
        let tb = Transport::open(&cfg.b).await?;
        let origin = Instant::now();
        let stop = Arc::new(AtomicBool::new(false));
        let down = Arc::new(Mutex::new(DirectionStats::default()));
        let up = Arc::new(Mutex::new(DirectionStats::default()));
        let (a, b) = (ta.endpoint(), tb.endpoint());
        let (down_tx, down_rx) = std_mpsc::channel();
        let (up_tx, up_rx) = std_mpsc::channel();
        let peers_a = Arc::new(Mutex::new(PeerTable::new()));
        let peers_b = Arc::new(Mutex::new(PeerTable::new()));
        // A release thread: what `line` releases goes out on `to`, routed by `peers`.
        let release = |name: &str, rx, line, to: &Transport, peers: &Shared<PeerTable>, stats| {
            let out = Side {
                out: to.sender(),
                peers: peers.clone(),
            };
            let stop = stop.clone();
            std::thread::Builder::new()
                .name(name.to_string())
                .spawn(move || release_loop(rx, line, out, origin, stop, stats))
                .expect("spawning a release thread")
        };
        let threads = vec![
            release("emu-down", down_rx, down_line, &tb, &peers_b, down.clone()),
            release("emu-up", up_rx, up_line, &ta, &peers_a, up.clone()),
        ];
        let tasks = vec![
            tokio::spawn(receive(
                "a",
                ta,
                peers_a.clone(),
                down_tx,
                origin,
                down.clone(),
            )),
            tokio::spawn(receive("b", tb, peers_b.clone(), up_tx, origin, up.clone())),
        ];
        Ok(Relay {
            a,
            b,
            stop,
            threads,
            tasks,
            down,
            up,
            peers_a,
            peers_b,
        })
    }

    /// Systems known on side a and on side b. Each side learns one address
    /// per system id, so neither exceeds 256 however many addresses speak;
    /// the transports keep nothing per UDP source either.
    pub fn known_peers(&self) -> (usize, usize) {
        (lock(&self.peers_a).len(), lock(&self.peers_b).len())
    }

    /// Side a as opened (real port where 0 was asked for).
    pub fn a(&self) -> &Endpoint {
        &self.a
    }

    /// Side b as opened (real port where 0 was asked for).
    pub fn b(&self) -> &Endpoint {
        &self.b
    }

    /// The line `link-emu` prints on startup: `READY a=<endpoint> b=<endpoint>`.
    pub fn ready_line(&self) -> String {
        format!("READY a={} b={}", self.a, self.b)
    }

    /// Counters of a → b.
    pub fn down_stats(&self) -> DirectionStats {
        lock(&self.down).clone()
    }

    /// Counters of b → a.
    pub fn up_stats(&self) -> DirectionStats {
        lock(&self.up).clone()
    }

    /// Counters of both directions.
    pub fn stats(&self) -> RelayStats {
        RelayStats {
            down: self.down_stats(),
            up: self.up_stats(),
        }
    }

    /// Stop relaying and wait for the release threads. Frames still in
    /// flight are dropped, as on a link that is switched off; the returned
    /// counters are final and count them as `pending`.
    pub fn shutdown(mut self) -> RelayStats {
        self.stop_all();
        self.stats()
    }

    fn stop_all(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.tasks.drain(..) {
            t.abort();
        }
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.stop_all();
    }
}

/// Where a direction's released frames go: one side's transport and the
/// peers learnt on that side.
struct Side {
    out: TransportSender,
    peers: Shared<PeerTable>,
}

impl Side {
    /// Send `packet` to where its target was last heard from (every known
    /// peer for a broadcast); true when at least one peer got it.
    fn deliver(&self, packet: &Packet) -> bool {
        let to = lock(&self.peers).route(packet.target_system);
        matches!(self.out.send_to(&packet.bytes, Dest::Peers(&to)), Ok(n) if n > 0)
    }
}

/// Receive on one side: learn where each system speaks from, stamp the
/// frame and hand it to the direction leaving this side.
async fn receive(
    side: &'static str,
    mut t: Transport,
    peers: Shared<PeerTable>,
    out: std_mpsc::Sender<(Duration, Packet)>,
    origin: Instant,
    stats: Shared<DirectionStats>,
) {
    let (mut kernel_drops, mut foreign) = (0, 0);
    // Each stranger is named once per system it claims, not once per frame.
    let mut named = std::collections::HashSet::new();
    loop {
        match t.recv().await {
            Ok((frame, from)) => {
                // Stamp first: the delay counts from arrival.
                let now = origin.elapsed();
                let ts = t.stats();
                if (ts.kernel_drops, ts.foreign) != (kernel_drops, foreign) {
                    (kernel_drops, foreign) = (ts.kernel_drops, ts.foreign);
                    let mut s = lock(&stats);
                    (s.kernel_drops, s.foreign) = (kernel_drops, foreign);
                }
                if let Some(addr) = from {
                    let sysid = frame.sysid();
                    let learnt = lock(&peers).learn(sysid, addr, now.as_secs_f64());
                    match learnt {
                        Learnt::Conflict { live } => {
                            lock(&stats).conflicts += 1;
                            if named.len() < 1024 && named.insert((sysid, addr)) {
                                tracing::warn!(
                                    side,
                                    sysid,
                                    %addr,
                                    %live,
                                    "a second address speaks for a live system: its frames \
                                     are dropped"
                                );
                            }
                            continue;
                        }
                        Learnt::Moved { from } => {
                            lock(&stats).moves += 1;
                            tracing::info!(side, sysid, %from, to = %addr, "system moved");
                        }
                        Learnt::New | Learnt::Same => {}
                    }
                }
                tracing::trace!(
                    side,
                    sysid = frame.sysid(),
                    msgid = frame.msgid(),
                    ?from,
                    "frame in"
                );
                let packet = Packet {
                    target_system: frame.target_system(),
                    bytes: frame.into_bytes(),
                };
                if out.send((now, packet)).is_err() {
                    return;
                }
            }
            Err(TransportError::Closed) => {
                tracing::warn!(side, "transport closed");
                return;
            }
            Err(e) => {
                // A transient socket error must not end the link.
                tracing::warn!(side, "receive failed: {e}");
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        }
    }
}

fn release_loop(
    rx: std_mpsc::Receiver<(Duration, Packet)>,
    mut line: FaultyLine,
    out: Side,
    origin: Instant,
    stop: Arc<AtomicBool>,
    stats: Shared<DirectionStats>,
) {
    let mut inputs_open = true;
    // Publishing the fault counters after every change keeps them exact for
    // a reader at any moment, at the cost of an uncontended lock.
    let publish = |s: &mut DirectionStats, line: &FaultyLine| {
        s.faults = line.stats();
        s.pending = line.len() as u64;
    };
    while !stop.load(Ordering::Relaxed) {
        // Release everything due.
        while let Some(r) = line.pop_due(origin.elapsed()) {
            let delivered = out.deliver(&r.packet);
            let late = origin.elapsed().saturating_sub(r.due).as_nanos() as u64;
            let mut s = lock(&stats);
            s.released += 1;
            if !delivered {
                s.undelivered += 1;
            }
            if s.lateness_ns.len() < MAX_LATENESS_SAMPLES {
                s.lateness_ns.push(late);
            }
            publish(&mut s, &line);
        }
        // Take in arrivals until the next deadline is close.
        let wait = match line.next_due() {
            Some(due) => due.saturating_sub(origin.elapsed()),
            None if inputs_open => IDLE_POLL,
            None => break,
        };
        if wait > SPIN_WINDOW {
            let sleep = wait - SPIN_WINDOW;
            if inputs_open {
                match rx.recv_timeout(sleep) {
                    Ok((t, p)) => {
                        line.push(t, p);
                        publish(&mut lock(&stats), &line);
                    }
                    Err(std_mpsc::RecvTimeoutError::Timeout) => {}
                    Err(std_mpsc::RecvTimeoutError::Disconnected) => inputs_open = false,
                }
            } else {
                std::thread::sleep(sleep);
            }
        } else {
            while let Ok((t, p)) = rx.try_recv() {
                line.push(t, p);
                publish(&mut lock(&stats), &line);
            }
            // Close to the deadline: yield until it rather than sleep, since
            // a sleep may overshoot by the timer slack.
            if let Some(due) = line.next_due() {
                while origin.elapsed() < due {
                    std::thread::yield_now();
                }
            }
        }
    }
    // Frames the receivers had already handed over count as received (and
    // pending), so the final counters cover everything the relay took in.
    while let Ok((t, p)) = rx.try_recv() {
        line.push(t, p);
    }
    publish(&mut lock(&stats), &line);
}

/// Percentile (0..=100) of `samples` by nearest rank; 0 for no samples.
pub fn percentile(samples: &[u64], pct: f64) -> u64 {
    if samples.is_empty() {
        return 0;
    }
    let mut v = samples.to_vec();
    v.sort_unstable();
    let rank = ((pct / 100.0) * (v.len() as f64 - 1.0)).round() as usize;
    v[rank.min(v.len() - 1)]
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::dialect::TIMESYNC_DATA;
    use proto::frame::encode_v2;
    use proto::MavMessage;
    use tokio::time::timeout;

    #[test]
    fn percentile_by_nearest_rank() {
        let v: Vec<u64> = (1..=100).collect();
        assert_eq!(percentile(&v, 50.0), 51);
        assert_eq!(percentile(&v, 99.0), 99);
        assert_eq!(percentile(&v, 100.0), 100);
        assert_eq!(percentile(&[], 50.0), 0);
    }

    #[test]
    fn stats_line_is_one_json_object_with_fixed_keys() {
        let mut st = RelayStats::default();
        st.down.released = 7;
        st.down.faults.received = 9;
        st.down.faults.dropped_random = 2;
        st.up.pending = 1;
        st.up.faults.corrupted = 3;
        assert_eq!(
            st.stats_line(),
            "STATS {\"down\":{\"received\":9,\"released\":7,\"undelivered\":0,\"pending\":0,\
             \"kernel_drops\":0,\"foreign\":0,\"conflicts\":0,\"moves\":0,\"dropped_random\":2,\"dropped_burst\":0,\"dropped_outage\":0,\"duplicated\":0,\
             \"reordered\":0,\"corrupted\":0,\"jittered\":0},\
             \"up\":{\"received\":0,\"released\":0,\"undelivered\":0,\"pending\":1,\
             \"kernel_drops\":0,\"foreign\":0,\"conflicts\":0,\"moves\":0,\"dropped_random\":0,\"dropped_burst\":0,\"dropped_outage\":0,\"duplicated\":0,\
             \"reordered\":0,\"corrupted\":3,\"jittered\":0}}"
        );
    }

    #[tokio::test]
    async fn bad_faults_are_refused_before_opening_anything() {
        let mut cfg = RelayConfig::new(
            "udpin:127.0.0.1:0".parse().unwrap(),
            "udpin:127.0.0.1:0".parse().unwrap(),
        );
        cfg.faults_up.duplicate = 150.0;
        let e = Relay::start(cfg).await.unwrap_err();
        assert!(
            matches!(
                e,
                RelayError::Faults {
                    direction: "up",
                    ..
                }
            ),
            "{e}"
        );
        // The cause is the error's source, printed once in its chain.
        let source = std::error::Error::source(&e).map(ToString::to_string);
        assert_eq!(
            (e.to_string(), source.as_deref()),
            (
                "faults up".to_string(),
                Some("duplicate must be a percentage in 0..=100, got 150")
            )
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn frames_from_thousands_of_addresses_leave_bounded_state() {
        let relay = Relay::start(RelayConfig::new(
            "udpin:127.0.0.1:0".parse().unwrap(),
            "udpin:127.0.0.1:0".parse().unwrap(),
        ))
        .await
        .unwrap();
        let (_, port) = relay.a().host_port().unwrap();
        let to = std::net::SocketAddr::from(([127, 0, 0, 1], port));
        // 3000 sources, each its own port, with system ids wrapping round.
        let n = 3000u64;
        let seen = |r: &Relay| {
            let d = r.down_stats();
            d.faults.received + d.conflicts
        };
        for i in 0..n {
            let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
            let hb = proto::contract::Heartbeat::Gcs.encode();
            sock.send_to(&encode_v2(&hb, (i % 256) as u8, 190, 0), to)
                .unwrap();
            if i % 64 == 63 {
                // Let the relay keep up so the kernel drops nothing.
                let waited = Instant::now();
                while seen(&relay) < i + 1 {
                    assert!(waited.elapsed() < Duration::from_secs(5), "relay stalled");
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
            }
        }
        let waited = Instant::now();
        while seen(&relay) < n {
            assert!(waited.elapsed() < Duration::from_secs(5), "relay stalled");
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        assert_eq!(relay.known_peers(), (256, 0));
        // The first speaker of each id keeps it: the other 2744, each claiming an id whose
        // address is live, are conflicts, dropped unrelayed.
        let d = relay.down_stats();
        assert_eq!((d.faults.received, d.conflicts), (256, n - 256));
        relay.shutdown();
    }

    #[tokio::test]
    async fn relays_both_ways_with_delay_and_routing() {
        let relay = Relay::start(RelayConfig {
            delay_down: Duration::from_millis(30),
            delay_up: Duration::from_millis(20),
            ..RelayConfig::new(
                "udpin:127.0.0.1:0".parse().unwrap(),
                "udpin:127.0.0.1:0".parse().unwrap(),
            )
        })
        .await
        .unwrap();
        let to = |e: &Endpoint| {
            let (_, port) = e.host_port().unwrap();
            format!("udpout:127.0.0.1:{port}")
                .parse::<Endpoint>()
                .unwrap()
        };
        let mut gcs = Transport::open(&to(relay.a())).await.unwrap();
        let mut v1 = Transport::open(&to(relay.b())).await.unwrap();
        let mut v2 = Transport::open(&to(relay.b())).await.unwrap();
        let msg = |tc1| {
            MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1,
                ts1: 1,
                ..Default::default()
            })
        };
        // Everyone speaks first so the relay learns where they are. The
        // heartbeat is routed at release time, by when the vehicles are known.
        let hb = proto::contract::Heartbeat::Gcs.encode();
        gcs.send_to(&encode_v2(&hb, 255, 190, 0), Dest::Remote)
            .unwrap();
        v1.send_to(&encode_v2(&msg(1), 1, 1, 0), Dest::Remote)
            .unwrap();
        v2.send_to(&encode_v2(&msg(2), 2, 1, 0), Dest::Remote)
            .unwrap();
        let t0 = Instant::now();
        for _ in 0..2 {
            timeout(Duration::from_secs(5), gcs.recv())
                .await
                .unwrap()
                .unwrap();
        }
        assert!(t0.elapsed() >= Duration::from_millis(19));
        for v in [&mut v1, &mut v2] {
            let (f, _) = timeout(Duration::from_secs(5), v.recv())
                .await
                .unwrap()
                .unwrap();
            assert_eq!(f.decode().unwrap(), hb);
        }

        // A setpoint for vehicle 2 reaches only vehicle 2.
        let sp = proto::contract::TargetSetpoint {
            time_of_validity_ms: 5,
            target_system: 2,
            position: [1.0, 2.0],
            velocity: [0.0, 0.0],
        }
        .encode();
        let t1 = Instant::now();
        gcs.send_to(&encode_v2(&sp, 255, 190, 0), Dest::Remote)
            .unwrap();
        let (f, _) = timeout(Duration::from_secs(5), v2.recv())
            .await
            .unwrap()
            .unwrap();
        assert!(t1.elapsed() >= Duration::from_millis(30));
        assert_eq!(f.decode().unwrap(), sp);
        // A heartbeat (broadcast) reaches both; vehicle 1 never saw the setpoint.
        gcs.send_to(&encode_v2(&hb, 255, 190, 1), Dest::Remote)
            .unwrap();
        let (f1, _) = timeout(Duration::from_secs(5), v1.recv())
            .await
            .unwrap()
            .unwrap();
        let (f2, _) = timeout(Duration::from_secs(5), v2.recv())
            .await
            .unwrap()
            .unwrap();
        assert_eq!(f1.decode().unwrap(), hb);
        assert_eq!(f2.decode().unwrap(), hb);
        // The release thread counts a frame just after sending it: give it a moment.
        let counted = Instant::now();
        while relay.down_stats().released < 3 && counted.elapsed() < Duration::from_secs(5) {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        assert_eq!(relay.down_stats().released, 3);
        assert_eq!(relay.down_stats().undelivered, 0);
        let st = relay.shutdown();
        assert_eq!(st.down.faults.received, 3);
        assert_eq!(st.down.faults.released, 3);
        assert_eq!((st.up.faults.received, st.up.released), (2, 2));
    }
}
